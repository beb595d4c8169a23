"""Several processes: the cluster from flags and environment, and a 2-process sweep equal to one."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import SMALL_SWEEP_ARGS, subprocess_env

from jaxuam.runtime import distributed

ROOT = Path(__file__).resolve().parents[1]
ARGS = [*SMALL_SWEEP_ARGS, "--controllers", "straight,mvp", "--no-figures"]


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


@pytest.mark.parametrize("timeout_s", ["1e300", "1e12", "nan", "0"])
def test_a_join_timeout_out_of_range_is_one_line_in_both_commands(clean_env, tmp_path, capsys,
                                                                   timeout_s):
    from jaxuam.sweep import cli as sweep_cli
    from jaxuam.training import cli as train_cli

    cluster = ["--coordinator", "localhost:1", "--num-processes", "2", "--process-id", "0",
               "--join-timeout-s", timeout_s]
    for main in (sweep_cli.main, train_cli.main):
        assert main(["--out", str(tmp_path / "x"), *cluster]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--join-timeout-s must be in (0, 86,400] seconds" in err[0], err
    assert not (tmp_path / "x").exists()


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


def _process(tmp_path, port: int, pid: int, *extra: str, processes: int = 2) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(ROOT / "sweep_capacity.py"), *ARGS, "--out", str(tmp_path / "run"),
         "--coordinator", f"localhost:{port}", "--num-processes", str(processes), "--process-id",
         str(pid), *extra], env=subprocess_env(1, share_cache=False), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, cwd=ROOT)


def test_a_taken_coordinator_port_is_one_line(tmp_path):
    import socket

    with socket.socket() as taken:
        taken.bind(("localhost", 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = _process(tmp_path, port, 0, "--join-timeout-s", "5")
        _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2 and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1 and f"port {port} on localhost cannot be used" in err
    assert not (tmp_path / "run").exists()


def test_a_taken_port_for_a_run_of_one_process_is_one_line_every_time(tmp_path, clean_env):
    # JAX's service, left to bind a taken port alone, crashed with a segmentation fault in 4 of
    # 6 runs: the port is tried before it, every time.
    import socket

    with socket.socket() as taken:
        taken.bind(("localhost", 0))
        taken.listen()
        port = taken.getsockname()[1]
        args = _args(coordinator=f"localhost:{port}", num_processes=1, process_id=0)
        for _ in range(20):
            with pytest.raises(distributed.JoinError, match=f"port {port} on localhost cannot"):
                distributed.join(args)
        proc = _process(tmp_path, port, 0, processes=1)
        _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2 and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1 and f"port {port} on localhost cannot be used" in err


@pytest.mark.parametrize("pid, message", [
    (0, "process(es) 1 of 2 did not join within 3 s"), (1, "process 0 did not answer")])
def test_a_partner_that_never_starts_is_named_in_one_line(tmp_path, pid, message):
    from conftest import free_port

    proc = _process(tmp_path, free_port(), pid, "--join-timeout-s", "3")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2 and message in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "run").exists()


def test_a_process_lost_mid_run_stops_the_other_at_once_in_one_line(tmp_path):
    import time

    from conftest import free_port

    from jaxuam.runtime.rendezvous import LOST_EXIT

    port = free_port()
    procs = [_process(tmp_path, port, pid) for pid in (0, 1)]
    first = procs[0].stdout.readline()  # printed once both have joined, before compiling
    assert first.startswith("sweep:"), procs[0].stderr.read()
    procs[1].kill()
    procs[1].wait()
    t0 = time.monotonic()
    _, err = procs[0].communicate(timeout=120)
    assert procs[0].returncode == LOST_EXIT and time.monotonic() - t0 < 30
    assert err.strip().splitlines()[-1].startswith("jaxuam: lost process 1 of the run"), err
    assert "Terminating process" not in err and "Traceback" not in err
    assert (tmp_path / "run" / "INCOMPLETE").exists()
