"""Neighbour grids: candidates hold every neighbour, overflows are reported, and every pair
computation gives the dense path's results through them (issue 21)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_walk

from jaxuam.airspace import neighbours as nb
from jaxuam.airspace import validation
from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.stages import make_stage
from jaxuam.config import NeighbourLimits
from jaxuam.control import make_controller
from jaxuam.control.apf import apf
from jaxuam.control.base import reads_far_grid
from jaxuam.control.mvp import mvp
from jaxuam.control.mvp_radar import mvp_radar
from jaxuam.evaluation import compaction, flightlog, neighbourhood, separation
from jaxuam.evaluation.rollout import fly, reset_airspaces
from jaxuam.evaluation.tally import outcome_arrays

SIDE_M = 20_000.0
N_UAVS = 120


@pytest.fixture(scope="module")
def airspace():
    """Limits (dense), the same with grids, params and two reset airspaces of 120 UAVs."""
    limits, params = make_stage(
        "swarm", limits_overrides={"max_uavs": N_UAVS, "max_static": 120, "max_dynamic": 16,
                                   "area_m": SIDE_M},
        scenario_overrides={"n_uavs": N_UAVS, "n_static": 120, "n_dynamic": 16,
                            "uniform_placement": 1})
    grids = neighbourhood.grids_for(limits, params)
    start = jax.jit(lambda k: reset_airspaces(limits, k, params))(
        jax.random.split(jax.random.PRNGKey(3), 2))
    return limits, dataclasses.replace(limits, neighbours=grids), params, start


def _one(start, b: int = 0):
    state = jax.tree_util.tree_map(lambda x: x[b], start)
    vel = jax.random.normal(jax.random.PRNGKey(b), state.vel.shape) * 40.0
    return state.replace(vel=vel)


def test_candidates_hold_every_entity_within_a_cell():
    rng = np.random.default_rng(0)
    ent = rng.uniform(0, 10_000, (300, 2)).astype(np.float32)
    on = rng.uniform(size=300) < 0.8
    query = rng.uniform(0, 10_000, (50, 2)).astype(np.float32)
    cell = 1000.0
    c = nb.candidates(jnp.asarray(query), jnp.asarray(ent), jnp.asarray(on), cell,
                      (10_000.0, 10_000.0), 24)
    assert not bool(c.overflow)
    idx, real = np.asarray(c.idx), np.asarray(c.real)
    for q in range(50):
        got = idx[q][real[q]]
        assert len(set(got)) == len(got), "an entity listed twice"
        assert on[got].all()
        near = np.flatnonzero(on & np.all(np.abs(ent - query[q]) < cell, axis=1))
        assert set(near) <= set(got)


def test_an_overfull_strip_is_an_overflow():
    ent = jnp.asarray(np.full((10, 2), 500.0, np.float32))
    on = jnp.ones((10,), bool)
    query = jnp.asarray([[700.0, 700.0], [9_500.0, 9_500.0]], jnp.float32)
    args = (query, ent, on, 1000.0, (10_000.0, 10_000.0))
    assert bool(nb.candidates(*args, 4).overflow)
    assert bool(nb.overflowed(*args, 4))
    assert not bool(nb.candidates(*args, 10).overflow)
    # A query that is off does not count (the far one sees nothing anyway).
    assert not bool(nb.candidates(*args, 4, query_on=jnp.asarray([False, True])).overflow)


@pytest.mark.parametrize("layout", ["paper", "radar"])
def test_a_step_is_the_same_through_the_grids(airspace, layout):
    dense, grid, params, start = airspace
    state = _one(start)
    action = jax.random.uniform(jax.random.PRNGKey(9), state.pos.shape, minval=-1, maxval=1)
    out = []
    for limits in (dense, grid):
        env = AirspaceEnv(dataclasses.replace(limits, obs_layout=layout))
        out.append(jax.jit(lambda s, a, env=env: env.step(None, s, a, params))(state, action))
    (obs_d, st_d, rew_d, *_, info_d), (obs_g, st_g, rew_g, *_, info_g) = out
    # The same entities and the same arithmetic; XLA may fuse (and contract to FMA) the two
    # programs differently, so values agree to float32 rounding, decisions exactly.
    np.testing.assert_allclose(np.asarray(obs_g), np.asarray(obs_d), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(st_d.status), np.asarray(st_g.status))
    np.testing.assert_allclose(np.asarray(rew_g), np.asarray(rew_d), rtol=0, atol=1e-6)
    for key in ("collided_uav", "collided_static", "collided_dynamic", "arrived"):
        np.testing.assert_array_equal(np.asarray(info_d[key]), np.asarray(info_g[key]))
    sep_d, sep_g = np.asarray(info_d["min_uav_separation_m"]), np.asarray(info_g["min_uav_separation_m"])
    near = sep_d < grid.neighbours.near_m  # beyond the near grid's cell the grid reads inf
    np.testing.assert_allclose(sep_g[near], sep_d[near], rtol=1e-6)
    assert np.isinf(sep_g[~near]).all()
    assert not bool(info_g["neighbour_overflow"])
    assert np.any(np.asarray(obs_d)[:, 8:] != 0) if layout == "radar" else True


def test_the_baselines_act_the_same_through_the_grids(airspace):
    dense, grid, params, start = airspace
    state = _one(start, 1)
    for fn in (mvp, apf, mvp_radar):
        a_d = jax.jit(lambda s, fn=fn: fn(s, None, params, dense))(state)
        a_g = jax.jit(lambda s, fn=fn: fn(s, None, params, grid))(state)
        np.testing.assert_allclose(np.asarray(a_g), np.asarray(a_d), rtol=0, atol=1e-5)


def test_the_far_grid_is_checked_for_the_controllers_that_read_it(airspace):
    _, grid, params, start = airspace
    state = _one(start)
    # A far grid of 8 slots per strip overflows among 120 UAVs and 136 obstacles; the other
    # grids have room.
    limits = dataclasses.replace(grid, neighbours=dataclasses.replace(
        grid.neighbours, far_slots=neighbourhood.SLOT_ALIGN))
    step = jax.jit(lambda s: AirspaceEnv(limits).step(None, s, jnp.zeros_like(s.pos), params))
    _, after, reward, _, _, info = step(state)
    assert not bool(info["neighbour_overflow"])
    log = flightlog.empty_log(N_UAVS, limits)
    for controller, overflows in (("mvp", True), ("planner", True), ("straight", False),
                                  ("apf", False)):
        far = reads_far_grid(make_controller(controller)[0])
        logged = flightlog.update_log(log, state, after, reward, info, limits, far)
        assert bool(logged.neighbour_overflow) == overflows, controller


def test_the_separation_log_counts_the_same_events():
    side = 4000.0
    grids = NeighbourLimits(near_m=2051.0, far_m=5701.0, conflict_m=4351.0, near_slots=64,
                            far_slots=64, conflict_slots=64, los_slots=8)
    d, p = separation.empty_pairs(60), separation.empty_pairs(60, grids)
    step_d = jax.jit(separation.pair_step)
    step_p = jax.jit(lambda log, a, b, c: separation.pair_step(log, a, b, c, (side, side), grids))
    for pos, vel, flying in random_walk(60, side, 60, 0, {30: 10}):
        d, p = step_d(d, pos, vel, flying), step_p(p, pos, vel, flying)
        assert int(d.conflicts) == int(p.conflicts)
        assert int(d.los_events) == int(p.los_events)
        np.testing.assert_allclose(float(separation.total_severity(p)),
                                   float(separation.total_severity(d)), rtol=1e-5)
        assert float(d.severity_max) == float(p.severity_max)
    assert int(d.los_events) > 20 and not bool(p.overflow)


def test_too_many_losses_at_once_are_an_overflow():
    grids = NeighbourLimits(near_m=2051.0, far_m=5701.0, conflict_m=4351.0, near_slots=8,
                            far_slots=8, conflict_slots=8, los_slots=2)
    pos = jnp.asarray([[1000.0, 1000.0], [1010.0, 1000.0], [1020.0, 1000.0], [1030.0, 1000.0]])
    log = separation.pair_step(separation.empty_pairs(4, grids), pos, jnp.zeros_like(pos),
                               jnp.ones((4,), bool), (5000.0, 5000.0), grids)
    assert bool(log.overflow)  # UAV 0 is in LoS with 3 UAVs after it, 2 slots


@pytest.mark.parametrize("name", ["straight", "mvp"])
def test_a_rollout_is_the_same_through_the_grids(airspace, name):
    dense, grid, params, start = airspace
    ctrl, weights = make_controller(name)
    outs = []
    for limits in (dense, grid):
        flown = jax.jit(lambda s, lim=limits: fly(lim, ctrl, weights, None, params, start=s,
                                                  max_steps=120))(start)
        outs.append(jax.tree_util.tree_map(np.asarray, outcome_arrays(flown)))
    d, g = outs
    assert not g["neighbour_overflow"].any()
    for key in ("status", "collided_uav", "collided_obstacle", "flight_steps", "conflicts",
                "los_events"):
        np.testing.assert_array_equal(d[key], g[key])
    # Sums run in another order through the grids (MVP's resolutions, the severities): floats
    # agree to rounding.
    for key in ("flown_m", "episode_return", "los_severity_sum"):
        np.testing.assert_allclose(g[key], d[key], rtol=1e-4, atol=1e-2)
    assert d["conflicts"].sum() > 0


def test_grids_are_picked_for_large_airspaces_only():
    small, params = make_stage("swarm", limits_overrides={"max_uavs": 64})
    assert neighbourhood.pick_neighbours(small, params).neighbours is None
    big, params = make_stage("swarm", limits_overrides={"max_uavs": 4000, "max_static": 2400,
                                                        "max_dynamic": 320, "area_m": 89_443.0})
    grids = neighbourhood.pick_neighbours(big, params).neighbours
    assert grids is not None and grids.far_m > neighbourhood.far_reach_m(params, big)
    assert neighbourhood.pick_neighbours(big, params, 2).neighbours.far_slots == 2 * grids.far_slots
    narrow = dataclasses.replace(big, neighbours=dataclasses.replace(grids, far_m=1000.0))
    with pytest.raises(ValueError, match="far_m"):
        neighbourhood.check_neighbours(narrow, params)


def test_a_sweep_that_overflows_is_flown_again_with_more_slots(monkeypatch, capsys):
    from jaxuam.sweep import spec as sweep_spec
    from jaxuam.sweep.cli import pair_paths
    from jaxuam.sweep.run import run_batch

    spec = sweep_spec.SweepSpec(ns=(40,), densities=sweep_spec.zip_densities((60,), (4,), (0,)),
                                controllers=("straight",), episodes=2, area_m=20_000.0)
    # About the grids: no UAV stages, whose extra compiles would double the test's time.
    monkeypatch.setattr(compaction, "UAV_COMPACT_MIN_SLOTS", 10**9)
    _, dense, _ = run_batch(spec, {})
    assert pair_paths(spec) == {"40": "dense"}
    # Grids for every class, with strips of 8 slots: too few for 40 UAVs and 64 obstacles.
    monkeypatch.setattr(neighbourhood, "NEIGHBOURS_MIN_UAVS", 1)
    monkeypatch.setattr(neighbourhood, "NEIGHBOURS_MAX_SHARE", float("inf"))
    monkeypatch.setattr(neighbourhood, "_slots", lambda *_: neighbourhood.SLOT_ALIGN)
    _, grid, timing = run_batch(spec, {})
    said = capsys.readouterr().err
    assert "neighbour grids overflowed" in said and "again with 2x the slots" in said
    # Every overflowed airspace is flown again, each controller's one for it (one here).
    assert timing["grid_redone"] and all(v >= 1 for v in timing["grid_redone"].values())
    assert pair_paths(spec)["40"]["far_slots"] == neighbourhood.SLOT_ALIGN
    for key in ("status", "flight_steps", "conflicts", "los_events", "collided_uav"):
        np.testing.assert_array_equal(grid[key], dense[key])


def test_the_estimate_counts_candidates_not_every_entity_on_grids():
    from jaxuam.runtime import sizing

    per_uav = []
    for n, side in ((2000, 63_246.0), (4000, 89_443.0)):
        limits, params = make_stage("swarm", limits_overrides={
            "max_uavs": n, "max_static": round(0.3 * (side / 1000) ** 2), "area_m": side})
        dense = sizing.checked_entities(limits)
        grid = sizing.checked_entities(neighbourhood.pick_neighbours(limits, params))
        assert dense == sizing.entity_slots(limits) and grid < dense
        per_uav.append(grid)
    assert per_uav[0] == pytest.approx(per_uav[1], rel=0.1)  # flat in N at a fixed density


def test_a_grid_narrower_than_the_models_reach_is_refused_before_compiling():
    """Two UAVs 180 m apart closing head-on collide within one step; 100 m cells would miss it."""
    limits, params = make_stage("swarm")
    grids = neighbourhood.grids_for(limits, params)
    narrow = dataclasses.replace(limits, neighbours=dataclasses.replace(grids, near_m=100.0))
    with pytest.raises(ValueError, match="near_m = 100 m is narrower than the 2050 m that sensing"):
        validation.validate(narrow, params)
    validation.validate(dataclasses.replace(limits, neighbours=grids), params)


def _tie_airspace(layout: str):
    """UAV 1 exactly between UAVs 0 (630 m east) and 2 (630 m west), across a near-grid cell
    border, so that the grid lists UAV 2 before UAV 0."""
    limits, params = make_stage("swarm", limits_overrides={"max_uavs": 3, "max_static": 0,
                                                           "max_dynamic": 0, "obs_layout": layout},
                                scenario_overrides={"n_uavs": 3, "n_static": 0, "n_dynamic": 0})
    grid = dataclasses.replace(limits, neighbours=neighbourhood.grids_for(limits, params))
    border = 3 * grid.neighbours.near_m
    x = np.float32(border + 250.0)
    state = jax.jit(AirspaceEnv(limits).reset)(jax.random.PRNGKey(0), params)[1]
    pos = np.array([[x + 630.0, 5000.0], [x, 5000.0], [x - 630.0, 5000.0]], np.float32)
    return limits, grid, params, state.replace(pos=jnp.asarray(pos), vel=jnp.zeros((3, 2)))


@pytest.mark.parametrize("layout", ["paper", "radar"])
def test_exact_distance_ties_go_to_the_lower_entity_on_both_paths(layout):
    limits, grid, params, state = _tie_airspace(layout)
    obs = [np.asarray(jax.jit(AirspaceEnv(lim).observe)(state, params)) for lim in (limits, grid)]
    np.testing.assert_allclose(obs[1], obs[0], atol=1e-6)
    if layout == "paper":  # UAV 1's nearest obstacle is UAV 0, to its east
        assert obs[0][1, 2] > 0.3 and obs[0][1, 3] == 0.0
    else:  # slot 0 holds UAV 0 (east), slot 1 UAV 2 (west); the destination frame turns them
        from jaxuam.airspace import radar
        slots = obs[0][1, radar.RADAR_LAYOUT.slices["obstacles"]].reshape(-1, 7)
        c, s = (float(v[1]) for v in radar.destination_frame(state))
        assert c * slots[0, 0] + -s * slots[0, 1] > 0 > c * slots[1, 0] + -s * slots[1, 1]


def test_a_maps_grid_slots_hold_its_densest_strip_of_obstacles():
    from jaxuam.maps.geojson import read_map
    from jaxuam.sweep import spec as sweep_spec

    city = read_map(str(Path(__file__).parents[1] / "examples" / "city.geojson"))
    spec = sweep_spec.SweepSpec(ns=(160,), densities=(sweep_spec.Density(0, 0, 0),),
                                controllers=("mvp",),
                                **sweep_spec.airspace_fields(city, "city.geojson", None))
    grids = neighbourhood.grids_for(spec.limits, sweep_spec.base_params(spec))
    densest = neighbourhood.densest_fixed_strip(spec.limits, grids.near_m)
    assert densest > 32  # the mean density's 32 slots would overflow there
    assert grids.near_slots >= densest
    assert grids.far_slots >= neighbourhood.densest_fixed_strip(spec.limits, grids.far_m)
