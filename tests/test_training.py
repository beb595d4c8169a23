"""The training loop and driver: bootstrapping, run files, determinism, resume, sharding, divergence,
and a short run that must learn.

Every ``train()`` call here uses ``small_config()`` (2 seeds x 8 airspaces, (16, 16) networks); only
``steps``, ``seed`` and data (params) change, so with the persistent compilation cache the run
programs compile once for the whole module.
"""

from __future__ import annotations

import csv
import functools
import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import (
    ROOT,
    SMALL_CLI_ARGS,
    SMALL_DDPG_FLAG,
    compilation_cache_dir,
    finish_small_run,
    free_port,
    patch_stage,
    quiet,
    read_metrics,
    small_config,
    start_small_run,
    subprocess_env,
    trees_equal,
)

import jaxuam.runtime.runio as runio
import jaxuam.training.driver as driver
from jaxuam.agents.networks import Actor, PolicyNet
from jaxuam.agents.replay import init_buffer
from jaxuam.airspace.stages import make_stage
from jaxuam.airspace.state import ABSENT, ARRIVED
from jaxuam.config import ACTION_SIZE
from jaxuam.evaluation.rollout import make_rollout
from jaxuam.evaluation.tally import OUTCOMES
from jaxuam.runtime.folder import FolderError
from jaxuam.runtime.runio import RunError, load_checkpoint, load_policy, save_checkpoint, save_policy
from jaxuam.runtime.sizing import TooLargeError, replay_bytes
from jaxuam.training import mixture
from jaxuam.training.config import TrainConfig
from jaxuam.training.driver import TrainingDivergedError, train
from jaxuam.training.evaluate import evaluate
from jaxuam.training.loop import make_train
from jaxuam.training.mixture import single_group

OBS_SIZE = make_stage("free")[0].obs_size

RUN_FILES = tuple(f for f in driver.RUN_FILES if f != "reward_comparison.png")  # one reward


@pytest.fixture(scope="module", autouse=True)
def _compilation_cache():
    compilation_cache_dir()


@functools.cache
def _template_shapes():
    cfg = small_config()
    groups = driver.build_groups(cfg)
    init, _, _ = driver.make_program(cfg, groups)
    keys = jnp.zeros((cfg.seeds, 2), jnp.uint32)
    tables = tuple(g.table for g in groups)
    return jax.eval_shape(jax.vmap(init, in_axes=(0, None)), keys, tables)


def ts_template():
    """Zeros shaped like the (2-lane) TrainState of ``small_config()``: a checkpoint template."""
    return jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), _template_shapes())


def run(out, **changes) -> dict:
    return train(small_config(**changes), out, log=quiet)


@pytest.fixture(scope="module")
def run_a(tmp_path_factory):
    """The reference run: 3 chunks of 200 steps, 2 seeds."""
    out = tmp_path_factory.mktemp("run_a")
    return out, run(out)


# ------------------------------------------------------------------------ configuration ------

def test_train_config_json_round_trip():
    cfg = small_config(seed=3, reward="distance")
    again = TrainConfig.from_json(json.loads(json.dumps(cfg.to_json())))
    assert again == cfg
    assert isinstance(again.ddpg.hidden, tuple)


def test_replay_bytes_is_what_the_buffer_holds():
    cfg = small_config()
    one = sum(x.nbytes for x in jax.tree_util.tree_leaves(
        init_buffer(cfg.ddpg.buffer_size, OBS_SIZE, ACTION_SIZE).data))
    assert replay_bytes(cfg.ddpg.buffer_size, OBS_SIZE, 1) == one
    assert replay_bytes(cfg.ddpg.buffer_size, OBS_SIZE, 3) == 3 * one
    labelled = sum(x.nbytes for x in jax.tree_util.tree_leaves(
        init_buffer(cfg.ddpg.buffer_size, OBS_SIZE, ACTION_SIZE, labels=True).data))
    assert replay_bytes(cfg.ddpg.buffer_size, OBS_SIZE, 1, labels=True) == labelled > one


def test_buffer_that_does_not_fit_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    out = tmp_path / "run"
    # 2 lanes x 20k transitions x 80 B = 3.2 MB against 3 MB "available".
    monkeypatch.setattr(driver, "available_memory_bytes", lambda: 3_000_000)
    with pytest.raises(TooLargeError, match="replay buffers need"):
        run(out)
    assert not out.exists()
    monkeypatch.undo()
    huge = small_config(ddpg=small_config().ddpg.replace(buffer_size=10**12))
    with pytest.raises(TooLargeError, match="lower the buffer"):
        train(huge, out, log=quiet)
    assert not out.exists()


def test_unwritable_output_folder_raises_a_folder_error(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(FolderError, match="cannot write"):
        run(blocker / "run")


def test_a_finished_run_is_never_silently_replaced(run_a, tmp_path):
    out, _ = run_a
    before = read_metrics(out / "metrics.csv")
    with pytest.raises(FolderError, match="already holds a run.*--overwrite.*--resume"):
        run(out)
    assert read_metrics(out / "metrics.csv") == before and not (out / "INCOMPLETE").exists()


# ------------------------------------------------------------------------ bootstrapping ------

@pytest.fixture(scope="module")
def timeout_run(tmp_path_factory):
    """One chunk of ``small_config()`` where episodes are 5 steps long (time-outs) and trips
    shorter than 6 km end at once (arrivals: terminations). Returns the state after the chunk
    (from the checkpoint) and the chunk's metric sums per lane (from metrics.csv)."""
    out = tmp_path_factory.mktemp("timeouts")
    with pytest.MonkeyPatch.context() as mp:
        patch_stage(mp, physics={"max_steps": 5, "arrival_radius_m": 6000.0})
        run(out, steps=200)
    ts, meta = load_checkpoint(out / "checkpoint.msgpack", ts_template())
    assert meta["chunks_done"] == 1
    sums = []
    for row in read_metrics(out / "metrics.csv"):
        n = int(row["episodes"])
        sums.append({"episodes": n, "updates": int(row["updates"]),
                     **{k: round(float(row[f"{k}_rate"]) * n) for k in OUTCOMES}})
    return ts, sums, out


def test_discount_is_gamma_when_flying_on_or_timed_out_and_zero_when_terminated(timeout_run):
    ts, sums, _ = timeout_run
    cfg = small_config()
    gamma = np.float32(cfg.ddpg.gamma)
    n = cfg.chunk_steps * cfg.n_envs  # one UAV per airspace, always flying (auto-reset)
    for lane, m in enumerate(sums):
        size, ptr = int(ts.buffer.size[lane]), int(ts.buffer.ptr[lane])
        assert size == ptr == n
        data = jax.tree_util.tree_map(lambda x, lane=lane: np.asarray(x[lane, :n]), ts.buffer.data)
        arrived, timed_out = m["arrived"], m["timed_out"]
        assert arrived > 50 and timed_out > 50, m
        assert m["episodes"] == arrived + timed_out  # no other outcome in 5 steps
        assert set(np.unique(data.discount).tolist()) == {0.0, float(gamma)}
        # Exactly the arrivals (reward R1 = 20 on top of a shaping term of at most 1) are terminal;
        # the time-outs, like every step that flies on, bootstrap with gamma.
        terminal = data.discount == 0.0
        assert terminal.sum() == arrived
        np.testing.assert_array_equal(terminal, data.reward > 10.0)
        assert np.all(data.reward[terminal] > 19.0) and np.all(data.reward[~terminal] < 1.0)
        # next_obs is the episode's own last observation (info["final_obs"]), never the first one
        # of the next episode: d_f moves by at most 70 m / 10 km per step, v by 0.3 g / 70 m/s.
        step = np.abs(data.next_obs - data.obs)
        assert step[:, :2].max() < 0.01 and step[:, 6:].max() < 0.05
        # No update ran (1600 transitions < learning_starts = 2000).
        assert m["updates"] == 0


def test_checkpoint_round_trip_and_bad_files(tmp_path, timeout_run):
    ts, _, _ = timeout_run
    path = tmp_path / "checkpoint.msgpack"
    meta = {"chunks_done": 1, "history": [{"chunk": 1, "success_rate": 0.25}]}
    save_checkpoint(path, ts, meta)
    template = ts_template()
    assert not trees_equal(template, ts)
    loaded, meta2 = load_checkpoint(path, template)
    assert trees_equal(loaded, ts) and meta2 == meta
    for a, b in zip(jax.tree_util.tree_leaves(loaded), jax.tree_util.tree_leaves(ts), strict=True):
        assert np.asarray(a).dtype == np.asarray(b).dtype
    assert not list(tmp_path.glob(".*.tmp"))  # atomic write leaves no temporary file
    # A live (jax) state round-trips as well.
    save_checkpoint(path, jax.tree_util.tree_map(jnp.asarray, ts), meta)
    assert trees_equal(load_checkpoint(path, template)[0], ts)

    # A template of another shape (a smaller buffer) is refused.
    small_buf = jax.tree_util.tree_map(lambda x: np.zeros((x.shape[0], 10) + x.shape[2:], x.dtype),
                                       template.buffer.data)
    wrong = template.replace(buffer=template.buffer.replace(data=small_buf))
    with pytest.raises(RunError, match="does not match"):
        load_checkpoint(path, wrong)
    # Corrupt, truncated, foreign and missing files are refused.
    good = path.read_bytes()
    for name, data in [("garbage", b"\x00not a checkpoint\xff" * 10), ("truncated", good[:1000]),
                       ("empty", b"")]:
        bad = tmp_path / f"{name}.msgpack"
        bad.write_bytes(data)
        with pytest.raises(RunError):
            load_checkpoint(bad, template)
    foreign = tmp_path / "foreign.msgpack"
    save_checkpoint(foreign, {"something": np.zeros(3)}, {})
    with pytest.raises(RunError):
        load_checkpoint(foreign, template)
    with pytest.raises(RunError, match="no checkpoint"):
        load_checkpoint(tmp_path / "missing.msgpack", template)


def test_policy_round_trip_and_bad_files(tmp_path):
    init = jax.jit(Actor(hidden=(16, 16)).init)
    params = init(jax.random.PRNGKey(0), jnp.zeros((1, OBS_SIZE)))
    template = init(jax.random.PRNGKey(1), jnp.zeros((1, OBS_SIZE)))
    save_policy(tmp_path, params, {"obs_size": OBS_SIZE, "action_size": ACTION_SIZE,
                                   "hidden": [16, 16]})
    loaded, meta = load_policy(tmp_path, template)
    assert trees_equal(loaded, params)
    assert meta["format"] == runio.POLICY_FORMAT and meta["hidden"] == [16, 16]
    loaded2, _ = load_policy(tmp_path / "policy.json", template)  # the file works too
    assert trees_equal(loaded2, params)
    other = jax.tree_util.tree_map(lambda x: np.zeros(x.shape[:-1] + (8,), x.dtype), template)
    with pytest.raises(RunError):
        load_policy(tmp_path, other)
    (tmp_path / "policy.msgpack").write_bytes(b"\x93garbage")
    with pytest.raises(RunError):
        load_policy(tmp_path, template)
    (tmp_path / "policy.msgpack").unlink()
    with pytest.raises(RunError, match="no policy.msgpack"):
        load_policy(tmp_path, template)
    (tmp_path / "policy.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(RunError, match="not a jaxuam policy"):
        load_policy(tmp_path, template)
    (tmp_path / "policy.json").write_text("{ not json")
    with pytest.raises(RunError):
        load_policy(tmp_path, template)


# --------------------------------------------------------------------------- the driver ------

def test_run_folder_contents(run_a):
    out, summary = run_a
    for name in RUN_FILES:
        assert (out / name).is_file(), name
    saved = json.loads((out / "config.json").read_text())
    assert TrainConfig.from_json(saved["train"]) == small_config() and saved["rewards"] == ["dot"]
    rows = read_metrics(out / "metrics.csv")
    assert [(r["chunk"], r["lane"], r["seed"]) for r in rows] == [
        (str(c), str(lane), str(lane)) for c in (1, 2, 3) for lane in (0, 1)]
    assert [r["parallel_steps"] for r in rows[::2]] == ["200", "400", "600"]
    assert [r["env_steps"] for r in rows[::2]] == ["1600", "3200", "4800"]  # x 8 airspaces
    # One UAV per airspace, always flying (auto-reset): every airspace-step is one transition.
    assert [r["uav_transitions"] for r in rows[::2]] == ["1600", "3200", "4800"]
    assert not (out / "INCOMPLETE").exists()
    # Updates start once 2000 transitions are stored: step 50 of chunk 2 (1600 + 8 * 50).
    assert [int(r["updates"]) for r in rows[::2]] == [0, (200 - 50 + 1) * 4, 200 * 4]
    for r in rows:
        rates = [float(r[f"{k}_rate"]) for k in OUTCOMES]
        assert all(0.0 <= x <= 1.0 for x in rates)
        if int(r["episodes"]):
            assert sum(rates) == pytest.approx(1.0)
    meta = json.loads((out / "policy.json").read_text())
    assert meta["obs_size"] == OBS_SIZE and meta["hidden"] == [16, 16]
    assert meta["obs_layout"] == "paper" and len(meta["obs_fields"]) == 4
    assert meta["lane"] == summary["best_lane"]
    ev = json.loads((out / "eval.json").read_text())
    assert [lane["seed"] for lane in ev["lanes"]] == [0, 1]
    for lane in ev["lanes"]:
        assert lane["uav_flights"] == 64 and sum(lane["counts"].values()) == 64
        lo, hi = lane["success_ci95"]
        assert 0.0 <= lo <= lane["success_rate"] <= hi <= 1.0


def test_same_seed_and_config_give_identical_runs(run_a, tmp_path):
    out_a, summary_a = run_a
    summary_b = run(tmp_path / "b")
    assert read_metrics(tmp_path / "b" / "metrics.csv") == read_metrics(out_a / "metrics.csv")
    assert (tmp_path / "b" / "policy.msgpack").read_bytes() == (out_a / "policy.msgpack").read_bytes()
    for la, lb in zip(summary_a["lanes"], summary_b["lanes"], strict=True):
        assert la["counts"] == lb["counts"] and la["mean_return"] == lb["mean_return"]
    # The two seeds of the run differ from each other (the comparison above is not vacuous).
    rows = read_metrics(out_a / "metrics.csv")
    # (In chunk 1 no episode of either seed has ended yet: compare chunks 2 and 3.)
    assert all(rows[i]["mean_return"] != rows[i + 1]["mean_return"] for i in range(2, 6, 2))


def test_resume_after_a_crash_equals_the_uninterrupted_run(run_a, tmp_path, monkeypatch):
    out_a, summary_a = run_a
    out = tmp_path / "b"
    real_write_csv = driver.write_csv
    calls = []

    def crash_on_second_chunk(path, rows):
        calls.append(len(rows))
        if len(calls) == 2:  # after the checkpoint of chunk 2, before its metrics.csv
            raise KeyboardInterrupt
        real_write_csv(path, rows)

    monkeypatch.setattr(driver, "write_csv", crash_on_second_chunk)
    with pytest.raises(KeyboardInterrupt):
        run(out)
    monkeypatch.setattr(driver, "write_csv", real_write_csv)
    assert (out / "INCOMPLETE").exists()
    assert [r["chunk"] for r in read_metrics(out / "metrics.csv")] == ["1", "1"]
    assert not (out / "eval.json").exists()

    messages = []
    summary_b = train(small_config(), out, resume=True, log=messages.append)
    assert any("resuming" in m and "after chunk 2/3" in m for m in messages), messages
    assert read_metrics(out / "metrics.csv") == read_metrics(out_a / "metrics.csv")
    assert [lane["success_rate"] for lane in summary_b["lanes"]] == [
        lane["success_rate"] for lane in summary_a["lanes"]]
    ev_a = json.loads((out_a / "eval.json").read_text())
    ev_b = json.loads((out / "eval.json").read_text())
    assert [lane["counts"] for lane in ev_b["lanes"]] == [lane["counts"] for lane in ev_a["lanes"]]
    assert (out / "policy.msgpack").read_bytes() == (out_a / "policy.msgpack").read_bytes()


def test_resume_without_a_checkpoint_raises_run_error(tmp_path):
    with pytest.raises(RunError, match="no checkpoint"):
        train(small_config(), tmp_path, resume=True, log=quiet)


# -------------------------------------------------------------------------- divergence -------

def test_infinite_loss_stops_training_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    # Rewards of order 1e30 are finite, but the squared TD error overflows float32 as soon as the
    # updates start (chunk 2; chunk 1 only fills the buffer).
    patch_stage(monkeypatch, reward={"dot_alpha": 1e30, "dot_gamma": 1e30})
    with pytest.raises(TrainingDivergedError, match="chunk 2"):
        run(tmp_path)
    rows = read_metrics(tmp_path / "metrics.csv")
    assert [r["chunk"] for r in rows] == ["1", "1"]
    assert all(np.isfinite(float(r[k])) for r in rows for k in ("critic_loss", "actor_loss"))
    ts, meta = load_checkpoint(tmp_path / "checkpoint.msgpack", ts_template())
    assert meta["chunks_done"] == 1 and len(meta["history"]) == 2
    assert np.all(np.asarray(ts.env_steps) == 200)
    assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(ts.agent))
    assert not (tmp_path / "eval.json").exists() and not (tmp_path / "policy.msgpack").exists()


# ----------------------------------------------------------------------------- learning ------

class RandomPilot:
    """Uniform random accelerations: a controller whose memory is its PRNG key, split every step."""

    name, obs_layout = "random", None

    def init(self, state, params):
        return jax.random.fold_in(jax.random.PRNGKey(7), jnp.sum(state.origin).astype(jnp.int32))

    def act(self, weights, memory, state, obs, params):
        key, sub = jax.random.split(memory)
        return jax.random.uniform(sub, state.pos.shape, minval=-1.0, maxval=1.0), key


def test_short_run_learns_to_reach_the_destination(tmp_path, monkeypatch):
    # An easy free stage: 5 s steps (a trip takes ~20 steps, so the arrival reward is not
    # discounted away), a 500 m arrival radius and 100-step episodes.
    patch_stage(monkeypatch, physics={"dt_s": 5.0, "arrival_radius_m": 500.0, "max_steps": 100})
    summary = run(tmp_path, steps=30 * 200)
    trained = [lane["success_rate"] for lane in summary["lanes"]]

    limits, params = mixture.make_stage("free")  # the patched, easy stage
    result = make_rollout(limits, RandomPilot())(jax.random.split(jax.random.PRNGKey(123), 256),
                                                 params)
    status = np.asarray(result.state.status)
    random_success = float((status == ARRIVED).sum() / (status != ABSENT).sum())
    untrained = evaluate(
        jax.jit(Actor(hidden=(16, 16)).init)(jax.random.PRNGKey(0), jnp.zeros((1, OBS_SIZE))),
        PolicyNet((16, 16)), "free", 64, seed=10_000)["success_rate"]
    assert random_success < 0.2 and untrained < 0.2, (random_success, untrained)
    for s in trained:
        assert s >= max(0.6, random_success + 0.4), (trained, random_success)
    # The training curve rose too.
    rows = read_metrics(tmp_path / "metrics.csv")
    early = np.mean([float(r["success_rate"]) for r in rows[:4]])
    late = np.mean([float(r["success_rate"]) for r in rows[-4:]])
    assert late > early + 0.3, (early, late)


# ---------------------------------------------------------------------------- sharding -------

@pytest.fixture(scope="module", autouse=True)
def _start_early(request):
    """Launch the session's two-device run with this module's first test, if a test needs it."""
    if any("two_device_run" in getattr(item, "fixturenames", ()) for item in request.session.items):
        request.getfixturevalue("two_device_run")


@pytest.fixture(scope="module")
def one_device_metrics(tmp_path_factory):
    """metrics.csv rows of ``small_config()`` on one device, in a subprocess compiled as the
    two-device run is (``start_small_run``)."""
    out = tmp_path_factory.mktemp("one_device")
    finish_small_run(start_small_run(out, 1, share_cache=True), 1)
    return read_metrics(out / "metrics.csv"), out


def _float_or_str(v: str):
    try:
        return float(v)
    except ValueError:
        return v


@pytest.mark.slow
def test_two_seeds_sharded_over_two_devices_match_one_device(two_device_run, one_device_metrics):
    one, one_dir = one_device_metrics
    two_dir = two_device_run()
    two = read_metrics(two_dir / "metrics.csv")
    assert [(r["chunk"], r["lane"], r["seed"]) for r in two] == [
        (r["chunk"], r["lane"], r["seed"]) for r in one]
    # Chunk 1 (exploration, environment, replay writes; no update yet) is bit for bit the same:
    # each seed got its own key, params and airspaces on its own device.
    assert two[:2] == one[:2]
    # Chunk 2 (the first 604 updates per seed): the same numbers up to float32 rounding.
    for r1, r2 in zip(one[2:4], two[2:4], strict=True):
        for k in r1:
            a, b = _float_or_str(r1[k]), _float_or_str(r2[k])
            if isinstance(a, float):
                assert b == pytest.approx(a, rel=1e-4, abs=1e-6), (k, a, b)
            else:
                assert a == b, k


@pytest.mark.slow
def test_two_seeds_sharded_over_two_devices_equal_one_device_bit_for_bit(two_device_run,
                                                                         one_device_metrics):
    one, one_dir = one_device_metrics
    two_dir = two_device_run()
    assert read_metrics(two_dir / "metrics.csv") == one
    assert (two_dir / "policy.msgpack").read_bytes() == (one_dir / "policy.msgpack").read_bytes()


def test_multi_uav_training_stores_every_flying_uav_and_no_absent_slot():
    """In ``swarm``/``traffic`` the UAVs share the policy: each flying UAV is one transition."""

    limits, params = make_stage("traffic", limits_overrides={"max_uavs": 4},
                                scenario_overrides={"n_uavs": 3})
    cfg = small_config(n_envs=2, chunk_steps=20, learning_starts=10**6, seeds=1)
    init, chunk = make_train(cfg, (single_group(limits, params, cfg.n_envs),))
    tables = (jax.tree_util.tree_map(lambda x: x[None], params),)
    ts = jax.jit(init)(jax.random.PRNGKey(0), tables)
    ts, metrics = jax.jit(chunk)(ts, tables)
    size = int(ts.buffer.size)
    # 2 airspaces x 3 UAVs x 20 steps, less the steps of UAVs that ended (and were reset) early.
    assert 0 < size <= 2 * 3 * 20
    assert size > 2 * 20  # more than one UAV per airspace was recorded
    data = jax.device_get(ts.buffer.data)
    written = data.obs[:size]
    # An absent slot observes all zeros; no written transition comes from one.
    assert np.all(np.any(written != 0.0, axis=-1))
    assert np.all(data.obs[size:] == 0.0)


def test_a_time_budget_stops_after_the_chunk_that_spends_it(run_a, tmp_path):
    out_a, _ = run_a
    summary = train(small_config(), tmp_path, log=quiet, max_train_s=0.0)
    rows = read_metrics(tmp_path / "metrics.csv")
    assert [r["chunk"] for r in rows] == ["1", "1"] and summary["parallel_steps"] == 200
    assert rows == read_metrics(out_a / "metrics.csv")[:2]  # the same first chunk as a full run
    assert (tmp_path / "policy.json").is_file() and (tmp_path / "last" / "policy.json").is_file()
    assert not (tmp_path / "INCOMPLETE").exists()


TRAIN = [*SMALL_CLI_ARGS, "--steps", "600", "--ddpg", SMALL_DDPG_FLAG]
"""``small_config()`` from the command line: the session's two-device run is its one process."""


def _train(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(ROOT / "train.py"), *TRAIN, "--out", str(out),
                             *extra], env=subprocess_env(1, share_cache=False, xla_defaults=True),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
def test_two_process_training_gives_the_metrics_of_one(tmp_path, two_device_run):
    port = free_port()
    procs = [_train(tmp_path / "two", "--coordinator", f"localhost:{port}", "--num-processes", "2",
                    "--process-id", str(i)) for i in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
    assert "on 2 device(s)" in outs[0][0]
    runs = {"one": two_device_run(), "two": tmp_path / "two"}
    rows = [list(csv.DictReader(open(runs[run] / "metrics.csv"))) for run in ("one", "two")]
    for a, b in zip(*rows, strict=True):
        a.pop("steps_per_s"), b.pop("steps_per_s")
        assert a == b
    evals = [json.loads((runs[run] / "eval.json").read_text()) for run in ("one", "two")]
    assert [e["lanes"] for e in evals[:1]] == [evals[1]["lanes"]]
    policy = [(runs[run] / "policy.msgpack").read_bytes() for run in ("one", "two")]
    assert policy[0] == policy[1]
    assert not (tmp_path / "two" / "INCOMPLETE").exists()
