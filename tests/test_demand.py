"""The sustained-demand sweep: Poisson streams, take-offs into free slots, the engine, the sweep."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import (
    ROOT,
    make_state,
    read_cells,
    subprocess_env,
)

from jaxuam.airspace.slots import DEPARTURE_WINDOW, take_off
from jaxuam.airspace.stages import make_stage
from jaxuam.airspace.state import ABSENT, ARRIVED, FLYING
from jaxuam.airspace.stream import NEVER, Stream, departure_steps
from jaxuam.config import FixedScene
from jaxuam.control import make_controller
from jaxuam.evaluation.demand import DemandTimes, fly_demand, measured
from jaxuam.evaluation.rollout import reset_airspaces
from jaxuam.sweep import cli as sweep_cli
from jaxuam.sweep.capacity import RULE

# ----------------------------------------------------------------------------- the stream ---


def test_a_poisson_stream_departs_at_its_rate_and_never_at_rate_zero():
    keys = jax.random.split(jax.random.PRNGKey(3), 200)
    steps, short = jax.vmap(departure_steps, in_axes=(0, None, None, None))(keys, 0.05, 1000, 200)
    counts = np.sum(np.asarray(steps) < NEVER, axis=1)
    # 50 expected per stream; the mean of 200 streams is within 4 standard errors (0.5).
    assert abs(counts.mean() - 50.0) < 2.0 and counts.var() == pytest.approx(50.0, rel=0.35)
    assert not np.any(short)
    s = np.asarray(steps[0])
    assert np.all(np.diff(s) >= 0) and s[s < NEVER].max() < 1000
    none, short0 = departure_steps(keys[0], 0.0, 1000, 20)
    assert np.all(np.asarray(none) == NEVER) and not bool(short0)
    _, too_few = departure_steps(keys[0], 0.05, 1000, 20)  # 50 expected, 20 slots
    assert bool(too_few)


# ------------------------------------------------------------------------------ take-offs ---


def _stream(origins, depart, dest_x=9000.0) -> Stream:
    o = jnp.asarray(origins, jnp.float32)
    return Stream(depart_step=jnp.asarray(depart, jnp.int32), origin=o,
                  dest=o.at[:, 0].set(dest_x), placed=jnp.ones(len(depart), bool),
                  short=jnp.zeros((), bool))


_TAKE_OFF = jax.jit(take_off)


def test_flights_of_one_origin_leave_in_order_one_per_step_and_wait_for_traffic():
    stream = _stream([(1000.0, 1000.0), (1000.0, 1000.0), (5000.0, 5000.0)], [0, 0, 0])
    state = make_state([], time=0)
    to = _TAKE_OFF(state, jnp.zeros(3, bool), jnp.full(3, -1), stream, jnp.zeros(3, bool))
    # The first and third leave (different origins); the second waits behind the first.
    assert np.asarray(to.taken).tolist() == [True, False, True]
    assert np.asarray(to.slot_flight).tolist() == [0, 2, -1]
    assert np.asarray(to.state.status).tolist() == [FLYING, FLYING, ABSENT]
    np.testing.assert_allclose(np.asarray(to.state.pos[1]), [5000.0, 5000.0])
    # A UAV flying toward the pad at 70 m/s from 1.5 km (there in 21 s < 30 s) holds the next
    # departure there, though it is outside 150 m now; one flying away does not.
    towards = make_state([{"pos": (2500.0, 1000.0), "vel": (-70.0, 0.0)}], time=1)
    away = make_state([{"pos": (2500.0, 1000.0), "vel": (70.0, 0.0)}], time=1)
    one = _stream([(1000.0, 1000.0)], [1])
    for state, goes in ((towards, False), (away, True)):
        to = _TAKE_OFF(state, jnp.array([True, False, False]), jnp.array([5, -1, -1]), one,
                       jnp.zeros(1, bool))
        assert bool(to.taken[0]) == goes


def test_a_flight_without_a_free_slot_waits_and_is_counted_never_dropped():
    busy = make_state([{"pos": (100.0 * i + 3000.0, 8000.0)} for i in range(3)], time=4)
    stream = _stream([(1000.0, 1000.0)], [2])
    flying = jnp.ones(3, bool)
    to = _TAKE_OFF(busy, flying, jnp.array([0, 1, 2]), stream, jnp.zeros(1, bool))
    assert not bool(to.taken[0]) and bool(to.no_slot[0])
    # A slot that ended this step is not free until the next one (its pair events close first).
    ended = busy.replace(status=busy.status.at[1].set(ARRIVED))
    to = _TAKE_OFF(ended, flying, jnp.array([0, 1, 2]), stream, jnp.zeros(1, bool))
    assert not bool(to.taken[0])
    to = _TAKE_OFF(ended, flying.at[1].set(False), jnp.array([0, 1, 2]), stream,
                   jnp.zeros(1, bool))
    assert bool(to.taken[0]) and int(to.slot_flight[1]) == 0
    # Not yet due: it stays on the ground.
    early = _stream([(1000.0, 1000.0)], [9])
    to = _TAKE_OFF(ended, flying.at[1].set(False), jnp.array([0, 1, 2]), early, jnp.zeros(1, bool))
    assert not bool(to.taken[0]) and not bool(to.no_slot[0])


def test_a_busy_origin_holds_only_its_own_flights_on_a_map_and_is_counted_elsewhere():
    # More flights due at a pad with traffic over it than the window holds, then one flight at
    # a clear origin 6 km away, with free slots.
    n = DEPARTURE_WINDOW + 1
    busy = (2000.0, 5000.0)
    stream = _stream([busy] * n + [(8000.0, 5000.0)], [0] * (n + 1), dest_x=5000.0)
    traffic = make_state([{"pos": (2050.0, 5000.0), "vel": (0.0, 10.0)}], time=1)
    args = (traffic, jnp.array([True, False, False]), jnp.array([n + 1, -1, -1]), stream,
            jnp.zeros(n + 1, bool))
    # On a map, each vertiport's first due flight is considered: the clear one leaves.
    scene = FixedScene(name="two ports", vertiports=(busy, (8000.0, 5000.0)), weights=(0.5, 0.5))
    to = jax.jit(take_off, static_argnums=5)(*args, scene)
    assert np.asarray(to.taken).tolist() == [False] * n + [True]
    assert not np.asarray(to.beyond_window).any()
    # On a random airspace, the window is full of the busy origin's flights: the clear one
    # waits, and the wait is counted, never silent.
    to = _TAKE_OFF(*args)
    assert not np.asarray(to.taken).any()
    assert np.asarray(to.beyond_window).tolist() == [False] * DEPARTURE_WINDOW + [True, True]


# ---------------------------------------------------------------------------- the engine ---

_TIMES = DemandTimes(warmup_steps=30, horizon_steps=180, max_flight_steps=800)
_FLIGHTS = 64


@pytest.fixture(scope="module")
def engine_run():
    """Straight flight on four small airspaces: demand 0 in the first, 1,500 flights/h in the
    others, six UAV slots (too few at times: overflow must wait, not vanish)."""
    limits, params = make_stage("swarm", limits_overrides={"max_uavs": 6, "max_static": 3,
                                                           "max_dynamic": 1},
                                scenario_overrides={"n_uavs": 1, "n_static": 3, "n_dynamic": 1,
                                                    "uniform_placement": 1})
    params = params.replace(scenario=params.scenario.replace(n_uavs=0))
    controller, weights = make_controller("straight")
    rate = jnp.array([0.0, 1500 / 3600, 1500 / 3600, 1500 / 3600], jnp.float32)

    @jax.jit
    def go(keys, skeys, rate):
        start = reset_airspaces(limits, keys, params)
        return fly_demand(limits, controller, weights, skeys, start, params, rate, _TIMES,
                          _FLIGHTS)

    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    flown = go(keys, jax.random.split(jax.random.PRNGKey(1), 4), rate)
    return jax.tree_util.tree_map(np.asarray, flown)


def test_demand_zero_flies_nothing(engine_run):
    s, f, w = engine_run.stream, engine_run.flights, engine_run.window
    assert np.all(s.depart_step[0] == NEVER) and np.all(f.released_step[0] == -1)
    assert w.uav_steps[0] == 0 and w.started[0] == 0 and w.conflicts[0] == 0
    assert np.all(engine_run.state.status[0] == ABSENT)


def test_started_flights_are_ended_or_airborne_at_the_horizon(engine_run):
    w = engine_run.window
    assert np.all(w.started == w.ended + w.airborne)
    assert w.started[1:].min() > 10  # about 45 due by the horizon


def test_no_slot_ever_holds_two_flights_and_every_flight_is_accounted_for(engine_run):
    f, s = engine_run.flights, engine_run.stream
    assert f.no_slot.any()  # six slots are too few at this demand: the test sees overflow
    for k in range(4):
        took = f.released_step[k] >= 0
        assert np.all(f.ended_step[k][took] >= f.released_step[k][took])
        for slot in range(6):
            on = np.flatnonzero(took & (f.slot[k] == slot))
            spans = sorted(zip(f.released_step[k][on], f.ended_step[k][on], strict=True))
            for (_, end), (start, _) in zip(spans, spans[1:], strict=False):
                assert end >= 0 and start > end  # the next flight takes off after it ended
        # Every measured flight ended (the run went on past the horizon until they did), and
        # took off at or after its departure step: ground delay is never negative.
        m = measured(engine_run.stream, _TIMES)[k]
        assert np.all(f.ended_step[k][m] >= 0) and np.all(f.status[k][m] != ABSENT)
        assert np.all(f.released_step[k][m] >= s.depart_step[k][m])
        assert np.all(f.flight_steps[k][m] == f.ended_step[k][m] - f.released_step[k][m])


# ----------------------------------------------------------------------------- the sweep ---

DEMAND_ARGS = ["--demand", "300,600", "--hours", "0.04", "--warmup", "0.01", "--episodes", "2",
               "--static", "3", "--dynamic", "1", "--no-figures", "--no-progress"]


@pytest.mark.parametrize("args, fragment", [
    (["--demand", "abc"], "--demand: cannot read 'abc'"),
    (["--demand", "500,250"], "ascending"),
    (["--demand=-5,10"], "> 0"),
    (["--demand", "0,500"], "0 flies nothing"),
    (["--demand", "500"], "--demand 500: a capacity is read off success against demand"),
    (["--demand", "10,20", "--map", str(ROOT / "examples" / "city.geojson"), "--static", "2"],
     "flies the map's own zones"),
    (["--demand", "500,1000", "--n", "1..4"], "--n and --flights size a burst sweep"),
    (["--demand", "500,1000", "--hours", "0"], "--hours must be > 0"),
    (["--demand", "500,1000", "--episodes", "1"], "--episodes must be >= 2"),
    (["--demand", "500,1000", "--placement", "trip"], "places obstacles uniformly"),
    (["--demand", "50000,100000"], "UAV slots per airspace"),
    (["--hours", "1"], "give --demand too"),
    (["--demand", "1,,2"], "an empty item between commas"),
    (["--demand", "500,1000", "--hours", "1e306"], "a run may fly at most 24 h"),
    (["--demand", "500,1000", "--warmup", "1e306"], "a run may fly at most 24 h"),
    (["--demand", "10,20", "--hours", "0.01", "--episodes", "2", "--static", "0", "--dynamic",
      "0"], "expects 0.2 measured flights per cell, fewer than 1"),
    (["--demand", "1e-300,1"], "fewer than 1: give more demand"),
])
def test_bad_demand_input_is_one_line_and_exit_2(capsys, tmp_path, args, fragment):
    code = sweep_cli.main([*args, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and fragment in err[0]
    assert not (tmp_path / "out").exists()


def test_a_cell_that_measured_no_flight_is_named_in_a_note():
    from jaxuam.sweep.demand.cli import warnings

    counts = dict.fromkeys(("no_slot", "beyond_window", "not_released", "stream_short",
                            "unfinished", "unplaced"), 0)
    rows = [{"controller": "mvp", "density": "0s0d0p", "demand_per_h_100km2": d,
             "measured_flights": n, **counts} for d, n in ((10.0, 0), (20.0, 3))]
    assert warnings(rows) == ["note: 1 cell(s) measured no flight, so no success and no part in "
                              "a capacity (mvp 0s0d0p at 10): a longer --hours or more "
                              "--episodes measures more"]


@pytest.fixture(scope="module")
def demand_sweep_one_device(tmp_path_factory):
    """The small demand sweep (straight and MVP) in this process, on one device."""
    from jaxuam.runtime.runio import write_csv
    from jaxuam.sweep.demand.cli import spec_from_args
    from jaxuam.sweep.demand.run import run_demand
    from jaxuam.sweep.demand.stats import cell_stats
    from jaxuam.sweep.stats import flat_row

    out = tmp_path_factory.mktemp("demand")
    args = sweep_cli.parser().parse_args([*DEMAND_ARGS, "--controllers", "straight,mvp"])
    spec = spec_from_args(args, sweep_cli.spec_from_args(args))
    rows, outs, _ = run_demand(spec, {}, jax.devices()[:1])
    write_csv(out / "cells.csv", [flat_row(r) for r in cell_stats(spec, rows, outs)])
    return out, spec, rows, outs


def test_every_controller_flies_the_same_streams(demand_sweep_one_device):
    _, spec, _, outs = demand_sweep_one_device
    a, b = outs[("straight", 600.0)], outs[("mvp", 600.0)]
    for name in ("depart_step", "origin", "dest", "placed", "placed_zones"):
        np.testing.assert_array_equal(a[name], b[name])
    assert not np.array_equal(a["ended_step"], b["ended_step"])  # they flew them differently


def test_a_demand_sweep_writes_sound_cells(demand_sweep_one_device):
    one_dir, _, _, _ = demand_sweep_one_device
    rows = read_cells(one_dir)
    assert len(rows) == 4
    for r in rows:
        outcomes = sum(float(r[k]) for k in ("success", "collision", "ppz_entry", "exit", "timeout"))
        assert outcomes == pytest.approx(1.0) and int(r["measured_flights"]) > 20
        assert float(r["ground_delay_mean_s"]) >= 0 and int(r["unfinished"]) == 0
        assert int(r["horizon_started"]) == int(r["horizon_ended"]) + int(r["horizon_airborne"])
        assert float(r["density_held_per_100km2"]) > 0


def _demand_script(out, n_devices: int):
    proc = subprocess.run([sys.executable, str(ROOT / "sweep_capacity.py"), *DEMAND_ARGS,
                           "--controllers", "mvp", "--out", str(out)],
                          env=subprocess_env(n_devices, shard_equal=True), capture_output=True,
                          text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert f"on {n_devices} device(s)" in proc.stdout and (out / "demand.json").exists()
    (entry,) = json.loads((out / "demand.json").read_text())["capacity"]["0.95"]
    assert entry["rule"] == RULE and entry["lo"] <= entry["value"] <= entry["hi"]
    assert {"above_range", "below_range", "lo_below_range", "hi_above_range"} <= set(entry)
    memory = json.loads((out / "demand.json").read_text())["memory"]
    assert memory["peak_rss_bytes"] > 0 and memory["estimated_bytes"] > 0
    assert re.search(r"peak memory [\d.]+ GiB \(estimated [\d.]+ GiB\)", proc.stdout)
    return read_cells(out)


@pytest.mark.slow
def test_one_and_two_devices_give_the_same_cells(tmp_path):
    # The commands' path end to end, compiled as the sweeps compared across devices are.
    assert _demand_script(tmp_path / "one", 1) == _demand_script(tmp_path / "two", 2)
