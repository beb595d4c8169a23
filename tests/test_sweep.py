"""The capacity sweep: parsing, statistics, capacity rule, batch layout, sharding, end to end."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SMALL_SWEEP_ARGS, free_port, read_cells, subprocess_env, sweep_script

from jaxuam.airspace.state import ABSENT, ARRIVED, COLLIDED
from jaxuam.control import controller_names
from jaxuam.evaluation.intervals import poisson_interval, wilson_interval
from jaxuam.runtime.runio import PRETRAINED_DIR
from jaxuam.sweep import batch as sweep_batch
from jaxuam.sweep import spec as sweep_spec
from jaxuam.sweep import stats
from jaxuam.sweep.cli import main

ROOT = Path(__file__).resolve().parents[1]

# ------------------------------------------------------------------------------ parsing --------


@pytest.mark.parametrize("spec, expected", [
    ("1..5", (1, 2, 3, 4, 5)),
    ("1..20:5", (1, 6, 11, 16)),
    ("1,2,5..7", (1, 2, 5, 6, 7)),
    ("7, 3,3", (3, 7)),
    ("4", (4,)),
])
def test_parse_int_list(spec, expected):
    assert sweep_spec.parse_int_list(spec, "--n", lo=1) == expected


def test_parse_int_list_keeps_order_for_densities():
    assert sweep_spec.parse_int_list("18,0,9,9", "--static", lo=0, keep_order=True) == (18, 0, 9, 9)


@pytest.mark.parametrize("spec, message", [
    ("20..1", "runs backwards"),
    ("0..5", "below the smallest"),
    ("a..b", "cannot read"),
    ("", "empty"),
    ("1..5:0", "step"),
    ("1,,2", "cannot read"),
    ("1.5", "cannot read"),
])
def test_parse_int_list_rejects(spec, message):
    with pytest.raises(ValueError, match=message):
        sweep_spec.parse_int_list(spec, "--n", lo=1)


def test_parse_area_and_densities():
    assert sweep_spec.parse_area_km("10x10") == 10_000.0
    assert sweep_spec.parse_area_km("20X20") == 20_000.0
    for bad in ("10x12", "ten", "0x0"):
        with pytest.raises(ValueError, match="--area"):
            sweep_spec.parse_area_km(bad)
    dens = sweep_spec.zip_densities((0, 9), (1,), (0,))
    assert [d.label for d in dens] == ["0s1d0p", "9s1d0p"]
    with pytest.raises(ValueError, match="equal length"):
        sweep_spec.zip_densities((0, 9), (0, 1, 2), (0,))


# ---------------------------------------------------------------------------- statistics ------


def test_wilson_against_known_values():
    # Published Wilson 95% intervals: 8/10 -> [0.4902, 0.9433]; 0/20 -> [0, 0.1611].
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    lo, hi = wilson_interval(0, 20)
    assert lo == 0.0 and hi == pytest.approx(0.1611, abs=1e-4)


@pytest.mark.parametrize("trials", [1, 3, 7, 10, 20, 37, 100, 1000, 4096])
def test_wilson_endpoints_are_exact_for_all_or_no_successes(trials):
    # In floating point centre - half for 0 successes comes out ~1e-17 for some n (3, 7, 100, ...)
    # and centre + half for n successes 0.9999999999999999 (n = 10); cells.csv would show those.
    lo, hi = wilson_interval(0, trials)
    assert lo == 0.0 and 0.0 < hi < 1.0
    lo, hi = wilson_interval(trials, trials)
    assert hi == 1.0 and 0.0 < lo < 1.0
    # The other ends are untouched: the interval for n successes mirrors the one for 0.
    assert lo == pytest.approx(1.0 - wilson_interval(0, trials)[1], abs=1e-15)


def test_poisson_interval_close_to_exact():
    # Exact (Garwood) 95% limits: 0 events -> [0, 3.689]; 10 -> [4.795, 18.39]; 100 -> [81.36, 121.6].
    for k, lo_x, hi_x in ((0, 0.0, 3.689), (10, 4.795, 18.39), (100, 81.36, 121.6)):
        lo, hi = poisson_interval(k, 2.0)  # per 2 hours
        assert lo == pytest.approx(lo_x / 2, rel=0.01, abs=1e-9)
        assert hi == pytest.approx(hi_x / 2, rel=0.01)
    assert poisson_interval(3, 0.0) == (0.0, math.inf)


# ------------------------------------------------------------------------------ the batch -----


def test_batch_layout_gives_every_controller_the_same_episodes():
    spec = sweep_spec.SweepSpec(ns=(1, 3, 17, 40),
                                densities=sweep_spec.zip_densities((0, 2), (0,), (0,)),
                                controllers=("ddpg", "mvp"), episodes=3)
    assert spec.uav_classes == (20, 40) and spec.uav_class(17) == 20 and spec.uav_class(21) == 40
    for n_dev in (1, 2):
        b = sweep_batch.build_batch(spec, n_dev)
        assert b.per_device * n_dev == len(b.cell)
        assert [g.max_uavs for g in b.classes] == [20, 40]
        cells = spec.cells()
        keys = {}
        for i in np.flatnonzero(b.valid):
            ctrl, dens, n = cells[b.cell[i]]
            keys.setdefault((dens, n, int(b.episode[i])), {})[ctrl] = tuple(b.keys[i])
            assert tuple(b.counts[i]) == (n, dens.static, dens.dynamic, dens.ppz)
        assert len(keys) == 4 * 2 * 3
        assert all(len(v) == 2 and v["ddpg"] == v["mvp"] for v in keys.values())
        # Slice g * 2 + c: group g's airspaces of controller c, all with N inside the class; row
        # by row both controllers of a group hold the same episodes (reset once for both).
        for g, uav_class in enumerate(b.classes):
            rows = [b.slice_rows(g * 2 + c) for c in range(2)]
            assert all(b.counts[r, 0].max() <= uav_class.max_uavs for r in rows)
            assert {cells[b.cell[i]][0] for i in rows[1]} == {"mvp"}
            np.testing.assert_array_equal(b.keys[rows[0]], b.keys[rows[1]])
            np.testing.assert_array_equal(b.counts[rows[0]], b.counts[rows[1]])
        assert sorted(np.concatenate([b.slice_rows(i) for i in range(4)])) == list(range(len(b.cell)))


def test_uav_classes_halve_down_to_the_smallest():
    def classes(ns):
        return sweep_spec.SweepSpec(ns=ns, densities=(), controllers=()).uav_classes

    assert classes(tuple(range(1, 65))) == (16, 32, 64)
    assert classes(tuple(range(1, 21))) == (20,)
    assert classes((1, 2, 5)) == (5,)
    assert classes((1000,)) == (1000,)
    assert classes((3, 1000)) == (16, 1000)
    assert classes((3, 40)) == (20, 40)


def test_a_cell_flies_the_same_in_its_own_uav_class_and_beside_a_larger_one():
    from jaxuam.sweep.run import run_batch

    dens = sweep_spec.zip_densities((3,), (1,), (0,))
    flown = {}
    for ns in ((2,), (2, 32)):
        spec = sweep_spec.SweepSpec(ns=ns, densities=dens, controllers=("straight",), episodes=4)
        batch, out, _ = run_batch(spec, {})
        assert [g.max_uavs for g in batch.classes] == ([2] if ns == (2,) else [16, 32])
        assert out["status"].shape[1] == max(ns)  # padded to the sweep's largest N
        rows = np.flatnonzero(batch.valid & (batch.counts[:, 0] == 2))
        rows = rows[np.argsort(batch.episode[rows])]
        flown[ns] = {k: out[k][rows][:, :2] for k in ("status", "flight_steps", "dest")}
        assert np.all(out["status"][rows][:, 2:] == ABSENT)
    for k in ("status", "flight_steps", "dest"):
        np.testing.assert_array_equal(flown[(2,)][k], flown[(2, 32)][k])


def test_cell_statistics_on_a_known_outcome():
    spec = sweep_spec.SweepSpec(ns=(2,), densities=(sweep_spec.Density(0, 0, 0),),
                                controllers=("straight",), episodes=2)
    batch = sweep_batch.build_batch(spec, 1)
    out = {
        "status": np.array([[ARRIVED, ARRIVED], [ARRIVED, COLLIDED]]),
        "collided_uav": np.array([[False, False], [False, True]]),
        "collided_obstacle": np.zeros((2, 2), bool),
        "flight_steps": np.array([[100, 200], [300, 400]]),
        "flown_m": np.array([[5000.0, 5000.0], [4100.0, 9000.0]], np.float32),
        "origin": np.zeros((2, 2, 2), np.float32),
        "dest": np.array([[[4100.0, 0.0], [0.0, 4100.0]], [[4100.0, 0.0], [0.0, 4100.0]]], np.float32),
        "conflicts": np.array([4, 4]),
        "los_events": np.array([1, 3]),
        "los_severity_sum": np.array([0.5, 0.7], np.float32),
        "los_severity_max": np.array([0.5, 0.3], np.float32),
        "placed": np.zeros((2, 3), np.int32),
        "steps": np.array([400, 400]),
    }
    (row,) = stats.cell_stats(spec, batch, out)
    assert row["uav_flights"] == 4 and row["success"]["rate"] == 0.75
    assert row["collision_uav"]["rate"] == 0.25 and row["collision_obstacle"]["rate"] == 0.0
    assert row["all_arrived"]["rate"] == 0.5
    assert row["flight_hours"] == pytest.approx(1000 / 3600)
    assert row["los_per_flight_hour"] == pytest.approx(4 / (1000 / 3600))
    # Straight-line distance minus the 100 m arrival radius over the distance flown, arrivals only.
    assert row["path_efficiency"] == pytest.approx(np.mean([0.8, 0.8, 4000 / 4100]), abs=1e-4)
    assert row["mean_flight_time_s"] == pytest.approx(200.0)
    assert row["ipr"]["rate"] == pytest.approx(4 / 8)  # 8 conflicts, 4 became losses
    assert row["los_severity_mean"] == pytest.approx(1.2 / 4)
    assert row["los_severity_max"] == pytest.approx(0.5)
    assert row["uavs_per_100km2"] == pytest.approx(2.0)  # 2 UAVs in 100 km^2
    assert row["dep"] == 0.0  # straight flight is its own "without resolution"
    lo, hi = row["success"]["ci95"]
    assert (lo, hi) == wilson_interval(3, 4)


def test_domino_effect_parameter_against_straight_flight():
    rows = [{"controller": c, "density": "a", "n_uavs": n, "conflicts": k}
            for c, n, k in (("straight", 5, 10), ("mvp", 5, 15), ("mvp", 9, 3), ("apf", 5, 4),
                            ("straight", 2, 0), ("mvp", 2, 1))]
    stats.add_domino_effect(rows)
    dep = {(r["controller"], r["n_uavs"]): r["dep"] for r in rows}
    assert dep[("mvp", 5)] == pytest.approx(0.5) and dep[("apf", 5)] == pytest.approx(-0.6)
    assert math.isnan(dep[("mvp", 9)]) and math.isnan(dep[("mvp", 2)])  # no baseline conflicts


# ------------------------------------------------------------------------ the shipped policy --


def test_shipped_policy_loads_and_is_documented():
    from conftest import make_state

    from jaxuam.control import make_controller
    from jaxuam.runtime.runio import load_policy_dir

    policy = load_policy_dir(PRETRAINED_DIR, "radar")
    assert policy.meta["obs_size"] == 73 and policy.meta["action_size"] == 2
    assert policy.obs_layout == "radar" and "destination frame" in policy.meta["action_layout"]
    controller, weights = make_controller("ddpg", policy)
    state = make_state([{"pos": (5000.0, 5000.0), "dest": (9000.0, 5000.0)}])
    out, _ = controller.act(weights, controller.init(None, None), state, jnp.zeros((3, 73)), None)
    # turned into the world frame, each axis may reach sqrt(2)
    assert out.shape == (3, 2) and np.all(np.abs(np.asarray(out)) <= np.sqrt(2.0) + 1e-6)
    provenance = (PRETRAINED_DIR / "PROVENANCE.md").read_text()
    assert "python train.py" in provenance


# ------------------------------------------------------------------------------ bad input -----


def _bad(capsys, *argv):
    rc = main(list(argv))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert len(err) == 1 and err[0].startswith("sweep_capacity.py: error:"), err
    return err[0]


@pytest.mark.parametrize("argv, message", [
    (["--n", "20..1"], "backwards"),
    (["--n", "0..5"], "below"),
    (["--n", "a..b"], "cannot read"),
    (["--n", ""], "empty"),
    (["--controllers", "ddpg,autopilot"], "unknown controller"),
    (["--n", "100"], "cannot be placed"),
    (["--ppz", "0,40", "--static", "0", "--dynamic", "0"], "density 0s0d40p cannot be placed"),
    (["--n", "29", "--ppz", "3", "--static", "0", "--dynamic", "0"], "left out over 256 resets"),
    (["--static", "0,9", "--dynamic", "0,1,2"], "equal length"),
    (["--area", "10x20"], "square"),
    (["--threshold", "1.5"], "--threshold must be in (0, 1), got 1.5"),
    (["--threshold", "0"], "--threshold must be in (0, 1), got 0.0"),
    (["--n", "7"], "--n 7: a capacity is read off success against N, so a sweep needs at least two"),
    (["--n", "5..5"], "at least two UAV counts"),
    (["--episodes", "0"], "episodes"),
    (["--episodes", "10000000"], "needs about"),
    (["--n", "1..3000000000"], "at most 10,000"),
    (["--area", "1000x1000", "--n", "99999,100000"], "needs about"),
    (["--seed", str(2**70)], "--seed must be in [0, 2147483647]"),
    (["--controllers", "straight,mvp", "--policy", "runs/x"], "none of the controllers"),
])
def test_bad_input_exits_2_with_one_line(capsys, tmp_path, argv, message):
    line = _bad(capsys, *argv, "--out", str(tmp_path / "out"))
    assert message in line


def test_missing_and_mismatched_policy(capsys, tmp_path):
    assert "no run folder" in _bad(capsys, "--policy", str(tmp_path / "nope"), "--out", str(tmp_path))
    run = tmp_path / "run"
    run.mkdir()
    meta = json.loads((PRETRAINED_DIR / "policy.json").read_text())
    (run / "policy.json").write_text(json.dumps({**meta, "obs_size": 6}))
    (run / "policy.msgpack").write_bytes((PRETRAINED_DIR / "policy.msgpack").read_bytes())
    assert "observations of size 6" in _bad(capsys, "--policy", str(run), "--out", str(tmp_path))
    (run / "policy.json").write_text(json.dumps(meta))
    (run / "policy.msgpack").write_bytes(b"not msgpack")
    assert "corrupt" in _bad(capsys, "--policy", str(run), "--out", str(tmp_path))


@pytest.mark.parametrize("changes, fragment", [
    ({"hidden": [-1, 128]}, "'hidden' widths must be integers in [1, 4096], got -1"),
    ({"hidden": [0]}, "'hidden' widths must be integers in [1, 4096], got 0"),
    ({"encoder_features": 0}, "'encoder_features' must be an integer in [1, 4096], got 0"),
])
def test_a_policy_whose_network_cannot_be_built_is_refused_in_one_line(capsys, tmp_path, changes,
                                                                      fragment):
    run = tmp_path / "run"
    run.mkdir()
    meta = json.loads((PRETRAINED_DIR / "policy.json").read_text())
    (run / "policy.json").write_text(json.dumps({**meta, **changes}))
    (run / "policy.msgpack").write_bytes((PRETRAINED_DIR / "policy.msgpack").read_bytes())
    line = _bad(capsys, "--policy", str(run), "--out", str(tmp_path / "out"))
    assert fragment in line and "policy.json does not describe a network" in line
    assert not (tmp_path / "out").exists()


def test_input_is_checked_before_joining_other_processes(capsys, tmp_path):
    # Were --n checked after joining, this would wait INIT_TIMEOUT_S for a second process.
    line = _bad(capsys, "--n", "0", "--coordinator", "localhost:1", "--num-processes", "2",
                "--process-id", "0", "--out", str(tmp_path / "out"))
    assert "--n" in line and "below" in line
    line = _bad(capsys, "--coordinator", "localhost:1", "--num-processes", "0", "--process-id", "0")
    assert line.endswith("--num-processes must be >= 1, got 0")


def test_unwritable_output_folder(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert "cannot write" in _bad(capsys, "--out", str(blocker / "sub"))


# ---------------------------------------------------------------------- end to end, sharded ---

@pytest.mark.slow
def test_two_devices_and_two_of_the_controllers_give_the_cells_of_one(tmp_path,
                                                                      small_sweep_one_device):
    # A cell's numbers depend neither on the device count nor on the other controllers.
    one_dir, one = small_sweep_one_device
    two = sweep_script(tmp_path / "two", 2, "--no-figures", "--controllers", "ddpg,planner")
    assert "on 1 device(s)" in one.stdout and "on 2 device(s)" in two.stdout

    def without_dep(rows):  # the domino effect needs straight flight in the sweep
        return [{k: v for k, v in r.items() if k != "dep"} for r in rows]

    subset = [r for r in read_cells(one_dir) if r["controller"] in ("ddpg", "planner")]
    assert without_dep(subset) == without_dep(read_cells(tmp_path / "two"))


def test_small_sweep_end_to_end(small_sweep_one_device):
    one_dir, one = small_sweep_one_device
    assert "on 1 device(s)" in one.stdout
    rows = read_cells(one_dir)
    assert len(rows) == 2 * 2 * len(controller_names())
    for r in rows:
        assert int(r["episodes"]) == 20 and int(r["uav_flights"]) == 20 * int(r["n_uavs"])
        outcomes = sum(float(r[k]) for k in ("success", "collision", "ppz_entry", "exit", "timeout"))
        assert outcomes == pytest.approx(1.0)
        assert float(r["success_lo"]) <= float(r["success"]) <= float(r["success_hi"])
        assert float(r["placed_static"]) == float(r["n_static"])  # 3 obstacles always fit
    summary = json.loads((one_dir / "sweep.json").read_text())
    assert {c["controller"] for c in summary["capacity"]["0.8"]} == set(controller_names())
    for entry in summary["capacity"]["0.95"]:
        assert entry["rule"] == summary["capacity_rule"]["rule"]
        assert 1 <= entry["lo"] <= entry["value"] <= entry["hi"] <= 4
        assert entry["above_range"] == (entry["label"].startswith(">="))
    assert "success_by_airspace" not in read_cells(one_dir)[0]  # cells.csv keeps its columns
    for name in ("fig08_crossing_distances", "fig09_crossing_speed_accel", "fig10_success",
                 "fig11_collision", "fig12_swarm_itineraries", "fig13_swarm_time_series"):
        assert (one_dir / f"{name}.png").stat().st_size > 10_000
    assert "capacity" in one.stdout and "mvp" in one.stdout


def test_a_second_identical_sweep_loads_every_program_and_gives_the_same_cells(
        tmp_path, small_sweep_one_device):
    import re

    one_dir, one = small_sweep_one_device
    again = sweep_script(tmp_path / "again", 1, "--no-figures")
    loaded, total = map(int, re.search(r"(\d+) of (\d+) programs loaded", again.stdout).groups())
    assert loaded == total > 0
    assert f"{total} of {total} programs kept from an earlier run" in again.stdout  # the estimate
    assert read_cells(tmp_path / "again") == read_cells(one_dir)
    programs = json.loads((tmp_path / "again" / "sweep.json").read_text())["programs"]
    assert all(p["loaded"] for p in programs) and len(programs) == total


def test_bad_sizes_are_refused_within_seconds(capsys, tmp_path):
    import time

    t0 = time.perf_counter()
    _bad(capsys, "--n", "1..3000000000", "--out", str(tmp_path / "a"))
    _bad(capsys, "--episodes", "10000000", "--out", str(tmp_path / "b"))
    _bad(capsys, "--area", "1000x1000", "--n", "99999,100000", "--out", str(tmp_path / "c"))
    assert time.perf_counter() - t0 < 30
    assert not any((tmp_path / d).exists() for d in "abc")


TINY = ["--n", "1,2", "--static", "0", "--dynamic", "0", "--episodes", "2", "--controllers",
        "straight", "--no-progress"]


def test_an_existing_sweep_is_replaced_only_with_overwrite(capsys, tmp_path):
    out = tmp_path / "sweep"
    assert main([*TINY, "--no-figures", "--out", str(out)]) == 0
    capsys.readouterr()
    first = (out / "cells.csv").read_text()
    assert not (out / "INCOMPLETE").exists()
    line = _bad(capsys, *TINY, "--seed", "5", "--out", str(out))
    assert "already holds a run" in line and "--overwrite" in line
    assert (out / "cells.csv").read_text() == first
    (out / "fig10_success.png").write_bytes(b"an old figure")
    assert main([*TINY, "--seed", "5", "--no-figures", "--overwrite", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["cells.csv", "sweep.json"]  # old figure gone


def _sweep_interrupted_in(monkeypatch, module, name: str, out) -> None:
    """Run the tiny sweep with ``module.name`` raising Ctrl-C; it exits with status 130."""

    def interrupted(*_args, **_kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(module, name, interrupted)
    assert main([*TINY, "--out", str(out)]) == 130


def test_interrupted_figures_leave_a_folder_marked_incomplete(capsys, tmp_path, monkeypatch):
    import jaxuam.sweep.cli as sweep_cli

    out = tmp_path / "sweep"
    _sweep_interrupted_in(monkeypatch, sweep_cli, "write_figures", out)
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("sweep_capacity.py: interrupted;")
    assert "INCOMPLETE" in err[-1] and "cells.csv" in err[-1] and "sweep.json" in err[-1]
    assert (out / "INCOMPLETE").exists() and (out / "cells.csv").exists()


def test_interrupt_before_anything_is_written_says_so(capsys, tmp_path, monkeypatch):
    import jaxuam.sweep.run as sweep_run

    out = tmp_path / "sweep"
    _sweep_interrupted_in(monkeypatch, sweep_run, "build_batch", out)
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"sweep_capacity.py: interrupted; nothing was written to {out}"
    assert not out.exists()  # as the message says: a rerun finds no run there
    out.mkdir()  # a folder that was there before stays (empty), and says so too
    _sweep_interrupted_in(monkeypatch, sweep_run, "build_batch", out)
    assert capsys.readouterr().err.strip().endswith(f"nothing was written to {out}")
    assert out.is_dir() and not any(out.iterdir())


def test_the_sweep_and_evaluate_give_the_same_numbers_for_one_policy():
    """The same policy on the same airspaces: the sweep's ddpg slice and ``evaluate``'s rollout."""
    from jaxuam.runtime.runio import load_policy_dir
    from jaxuam.sweep.run import run_batch, with_counts
    from jaxuam.training.evaluate import fly_policy

    spec = sweep_spec.SweepSpec(ns=(3,), densities=(sweep_spec.Density(2, 1, 0),),
                                controllers=("ddpg",), episodes=8, seed=11)
    policy = load_policy_dir(PRETRAINED_DIR)
    batch, out, _ = run_batch(spec, {"ddpg": policy}, jax.devices()[:1])
    (row,) = stats.cell_stats(spec, batch, out)
    valid = np.flatnonzero(batch.valid)
    params = with_counts(sweep_spec.base_params(spec), jnp.asarray(batch.counts[valid]))
    limits = dataclasses.replace(spec.limits, obs_layout=policy.obs_layout)
    evaluated = fly_policy(policy.params, policy.net, limits, params,
                           jnp.asarray(batch.keys[valid]))
    for key in ("success", "collision", "collision_uav", "timeout", "los_events", "flight_hours",
                "path_efficiency"):
        assert evaluated[key] == row[key], key
    assert row["uav_flights"] == 24


def test_policies_of_two_layouts_compare_in_one_sweep(capsys, tmp_path, monkeypatch):
    """``ddpg``, the same policy named by its folder, and a policy of another observation layout."""
    from test_sensing_reward import _no_ppz_layout

    from jaxuam.agents.networks import Actor
    from jaxuam.airspace import sensing
    from jaxuam.runtime.runio import POLICY_FORMAT, save_policy

    monkeypatch.setitem(sensing.OBS_LAYOUTS, "no_ppz", _no_ppz_layout()[0])
    other = tmp_path / "other"
    other.mkdir()
    params = Actor(hidden=(16, 16)).init(jax.random.PRNGKey(0), jnp.zeros((1, 6)))
    save_policy(other, params, {"format": POLICY_FORMAT, "obs_layout": "no_ppz", "obs_size": 6,
                                "action_size": 2, "hidden": [16, 16]})
    labels = ["ddpg", f"ddpg={PRETRAINED_DIR}", f"ddpg={other}"]
    out = tmp_path / "sweep"
    assert main(["--n", "1,2", "--static", "2", "--dynamic", "1", "--episodes", "4", "--controllers",
                 ",".join(labels), "--no-figures", "--no-progress", "--out", str(out)]) == 0
    rows = {r["controller"]: r for r in read_cells(out) if r["n_uavs"] == "2"}
    assert sorted(rows) == sorted(labels)
    same = {k: v for k, v in rows["ddpg"].items() if k != "controller"}
    assert same == {k: v for k, v in rows[labels[1]].items() if k != "controller"}
    assert int(rows[labels[2]]["uav_flights"]) == 8
    summary = json.loads((out / "sweep.json").read_text())
    assert set(summary["policies"]) == set(labels)
    line = _bad(capsys, "--controllers", f"mvp={other}", "--out", str(tmp_path / "bad"))
    assert "flies no trained policy" in line


# --------------------------------------------------------------------- several processes -----

TWO_PROCESS_ARGS = [*SMALL_SWEEP_ARGS, "--controllers", "straight,mvp", "--no-figures"]


@pytest.mark.slow
def test_two_processes_write_the_cells_of_one(tmp_path, small_sweep_one_device):
    # The one-process sweep flew every controller; the cells of straight and mvp (and mvp's
    # domino effect, measured against straight) do not depend on the others (test_sweep).
    one = [r for r in read_cells(small_sweep_one_device[0]) if r["controller"] in ("straight", "mvp")]
    port = free_port()
    procs = [subprocess.Popen(
        [sys.executable, str(ROOT / "sweep_capacity.py"), *TWO_PROCESS_ARGS, "--out",
         str(tmp_path / "two"),
         "--coordinator", f"localhost:{port}", "--num-processes", "2", "--process-id", str(i)],
        env=subprocess_env(1, share_cache=False, shard_equal=True), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True) for i in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
    assert "2 device(s) in 2 process(es)" in outs[0][0]
    assert read_cells(tmp_path / "two") == one


def test_cells_too_small_for_the_capacity_interval_get_a_note():
    from jaxuam.sweep.cli import undecidable

    rows = [{"uav_flights": 1000, "episodes": 50}, {"uav_flights": 40, "episodes": 2}]
    notes = undecidable(rows, {0.8: {}, 0.95: {}})
    assert len(notes) == 2
    assert "cell of 40 UAV flights cannot show 0.95" in notes[0]
    assert "cell of 2 airspace(s)" in notes[1] and "at least 20" in notes[1]
    assert undecidable([{"uav_flights": 1000, "episodes": 20}], {0.8: {}, 0.95: {}}) == []
