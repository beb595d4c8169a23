"""Several processes: the cluster from flags and environment, and a 2-process sweep equal to one."""

from __future__ import annotations

import argparse
import csv
import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import subprocess_env

from jaxuam.runtime import distributed

ROOT = Path(__file__).resolve().parents[1]
ARGS = ["--n", "1,4", "--static", "0,3", "--dynamic", "0,1", "--ppz", "0,1", "--episodes", "6",
        "--seed", "3", "--controllers", "straight,mvp", "--no-progress", "--no-figures"]


def _args(**kw) -> argparse.Namespace:
    return argparse.Namespace(**{"coordinator": None, "num_processes": None, "process_id": None,
                                 **kw})


@pytest.fixture
def clean_env(monkeypatch):
    for name in (distributed.ENV_COORDINATOR, distributed.ENV_NUM_PROCESSES,
                 distributed.ENV_PROCESS_ID):
        monkeypatch.delenv(name, raising=False)
    return monkeypatch


def test_cluster_from_flags_and_environment(clean_env):
    assert distributed.cluster_from(_args()) is None  # one process
    c = distributed.cluster_from(_args(coordinator="node1:1234", num_processes=4, process_id=3))
    assert c == distributed.Cluster("node1:1234", 4, 3)
    assert distributed.cluster_from(_args(coordinator="auto")) == distributed.Cluster(None, None, None)
    clean_env.setenv(distributed.ENV_COORDINATOR, "node2:99")
    clean_env.setenv(distributed.ENV_NUM_PROCESSES, "2")
    clean_env.setenv(distributed.ENV_PROCESS_ID, "1")
    assert distributed.cluster_from(_args()) == distributed.Cluster("node2:99", 2, 1)
    assert distributed.cluster_from(_args(process_id=0)).process_id == 0  # flags win


@pytest.mark.parametrize("kw, match", [
    ({"num_processes": 2, "process_id": 0}, "need --coordinator"),
    ({"coordinator": "node1"}, "HOST:PORT"),
    ({"coordinator": "node1:80", "num_processes": 2}, "needs --num-processes and --process-id"),
    ({"coordinator": "node1:80", "num_processes": 2, "process_id": 2}, r"in \[0, 1\]"),
])
def test_bad_cluster_is_refused(clean_env, kw, match):
    with pytest.raises(ValueError, match=match):
        distributed.cluster_from(_args(**kw))


def test_bad_cluster_flags_exit_2_before_compiling(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "sweep_capacity.py"), *ARGS, "--out",
                           str(tmp_path / "x"), "--process-id", "1"],
                          env=subprocess_env(1), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "need --coordinator" in proc.stderr


def test_coordinator_auto_outside_a_cluster_job_is_one_line(tmp_path):
    env = {k: v for k, v in subprocess_env(1).items()
           if not k.startswith(("SLURM_", "OMPI_", "KUBERNETES_"))}
    proc = subprocess.run([sys.executable, str(ROOT / "sweep_capacity.py"), *ARGS, "--out",
                           str(tmp_path / "x"), "--coordinator", "auto"],
                          env=env, capture_output=True, text=True, timeout=120)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[-1].startswith("sweep_capacity.py: error: --coordinator auto found no cluster job")
    assert not (tmp_path / "x").exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_two_processes_write_the_cells_of_one(tmp_path):
    one = subprocess.run([sys.executable, str(ROOT / "sweep_capacity.py"), *ARGS, "--out",
                          str(tmp_path / "one")], env=subprocess_env(1), capture_output=True,
                         text=True, timeout=600)
    assert one.returncode == 0, one.stderr
    port = _free_port()
    procs = [subprocess.Popen(
        [sys.executable, str(ROOT / "sweep_capacity.py"), *ARGS, "--out", str(tmp_path / "two"),
         "--coordinator", f"localhost:{port}", "--num-processes", "2", "--process-id", str(i)],
        env=subprocess_env(1, share_cache=False), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True) for i in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
    assert "2 device(s) in 2 process(es)" in outs[0][0]
    assert (tmp_path / "two" / "cells.csv").read_bytes() == (tmp_path / "one" / "cells.csv").read_bytes()


TRAIN = ["--stage", "free", "--steps", "200", "--seeds", "2", "--envs", "4", "--chunk-steps", "100",
         "--eval-episodes", "4", "--eval-every", "0", "--no-progress"]


def _train(out: Path, *extra: str, n_devices: int, share_cache: bool = True) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(ROOT / "train.py"), *TRAIN, "--out", str(out),
                             *extra], env=subprocess_env(n_devices, share_cache=share_cache),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_two_process_training_gives_the_metrics_of_one(tmp_path):
    one = _train(tmp_path / "one", n_devices=2)
    assert one.wait(timeout=600) == 0, one.stderr.read()[-2000:]
    port = _free_port()
    procs = [_train(tmp_path / "two", "--coordinator", f"localhost:{port}", "--num-processes", "2",
                    "--process-id", str(i), n_devices=1, share_cache=False) for i in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
    rows = [list(csv.DictReader(open(tmp_path / run / "metrics.csv"))) for run in ("one", "two")]
    for a, b in zip(*rows, strict=True):
        a.pop("steps_per_s"), b.pop("steps_per_s")
        assert a == b
    evals = [json.loads((tmp_path / run / "eval.json").read_text()) for run in ("one", "two")]
    assert [e["lanes"] for e in evals[:1]] == [evals[1]["lanes"]]
    policy = [(tmp_path / run / "policy.msgpack").read_bytes() for run in ("one", "two")]
    assert policy[0] == policy[1]
    assert not (tmp_path / "two" / "INCOMPLETE").exists()
