"""Compaction: the stages a rollout shrinks through, and UAV slots gathered as UAVs end (issue 21).

A UAV-compacted rollout gives the full-width rollout's results: the same statuses, collisions,
flight steps and pair events, the floats to rounding (sums over fewer slots run in another order).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_walk

from jaxuam.airspace.stages import make_stage
from jaxuam.airspace.state import FLYING
from jaxuam.config import NeighbourLimits
from jaxuam.control import make_controller
from jaxuam.evaluation import compaction, neighbourhood, separation
from jaxuam.evaluation.compaction import Stage, schedule
from jaxuam.evaluation.rollout import fly, reset_airspaces
from jaxuam.evaluation.tally import outcome_arrays
from jaxuam.sweep import cli
from jaxuam.sweep.spec import SweepSpec, zip_densities

N_AIRSPACES, N_SLOTS = 4, 32
EXACT = ("status", "collided_uav", "collided_obstacle", "flight_steps", "conflicts", "los_events")


def test_the_schedule_shrinks_the_uav_slots_first_then_the_airspaces():
    assert schedule(100, 64, (2, 8), (2, 4)) == (
        Stage(100, 64), Stage(100, 32), Stage(100, 16), Stage(50, 16), Stage(13, 16))
    assert schedule(100, 64, (2, 8)) == (Stage(100, 64), Stage(50, 64), Stage(13, 64))
    assert schedule(1, 3, (2, 8), (2, 4)) == (Stage(1, 3), Stage(1, 2), Stage(1, 1))  # ceil


def test_fits_needs_both_the_airspaces_and_their_uavs_in_play():
    in_play = jnp.asarray([[True, True, False, False], [True, False, False, False],
                           [False] * 4])
    assert bool(compaction.fits(in_play, Stage(2, 2)))
    assert not bool(compaction.fits(in_play, Stage(1, 2)))  # two airspaces are live
    assert not bool(compaction.fits(in_play, Stage(2, 1)))  # one holds two UAVs in play
    np.testing.assert_array_equal(compaction.in_play_first(in_play[0], 3), [0, 1, 2])
    np.testing.assert_array_equal(compaction.in_play_first(jnp.asarray([False, True, False,
                                                                        True]), 2), [1, 3])


def test_the_sweep_compacts_large_classes_off_maps_only():
    spec = SweepSpec(ns=(1, 64), densities=zip_densities((0,), (0,), (0,)),
                     controllers=("straight",))
    assert compaction.sweep_uav_factors(spec.class_limits(64)) == compaction.UAV_COMPACT_FACTORS
    assert compaction.sweep_uav_factors(spec.class_limits(16)) == ()
    default = SweepSpec(ns=tuple(range(1, 21)), densities=spec.densities, controllers=("mvp",))
    assert compaction.sweep_uav_factors(default.class_limits(20)) == ()  # its program unchanged
    city = Path(__file__).resolve().parents[1] / "examples" / "city.geojson"
    on_map = cli.spec_from_args(cli.parser().parse_args(["--map", str(city), "--n", "1,64"]))
    assert on_map.scene is not None
    assert compaction.sweep_uav_factors(on_map.class_limits(64)) == ()  # departures go on


@pytest.mark.parametrize("grids", [None, NeighbourLimits(
    near_m=2051.0, far_m=5701.0, conflict_m=4351.0, near_slots=64, far_slots=64,
    conflict_slots=64, los_slots=8)], ids=["dense", "grids"])
def test_a_pair_log_taken_to_fewer_slots_counts_the_same_events(grids):
    """Stepped in full, or taken to the UAVs still flying at each quarter and put back at the
    end: the same conflicts, LoS events and severities."""
    n, side = 48, 3000.0
    step = jax.jit(lambda log, a, b, c: separation.pair_step(log, a, b, c, (side, side), grids))
    full = small = separation.empty_pairs(n, grids)
    keep, width, nested = jnp.arange(n), n, []
    ends = {t: n // 6 for t in (19, 39, 59, 79)}
    for t, (pos, vel, flying) in enumerate(random_walk(n, side, 80, 1, ends)):
        if t % 20 == 19:  # some of the UAVs that flew the last step have ended
            in_play = flying[keep]
            width = width - n // 6
            idx = compaction.in_play_first(in_play, width)
            nested.append((small, idx))
            small = separation.take_uavs(small, idx, in_play)
            keep = keep[idx]
        full = step(full, pos, vel, flying)
        small = step(small, pos[keep], vel[keep], flying[keep])
    while nested:
        outer, idx = nested.pop()
        small = separation.put_uavs(outer, idx, small)
    assert int(full.los_events) > 10
    assert int(small.conflicts) == int(full.conflicts)
    assert int(small.los_events) == int(full.los_events)
    assert float(small.severity_max) == float(full.severity_max)
    np.testing.assert_allclose(float(separation.total_severity(small)),
                               float(separation.total_severity(full)), rtol=1e-5)
    assert jax.tree_util.tree_structure(small) == jax.tree_util.tree_structure(full)


@dataclass(frozen=True)
class StepCounter:
    """Flies straight and counts, per UAV, the steps it was asked to act."""

    name: str = "counting"
    obs_layout: str | None = None
    shared: bool = False  # a memory without a UAV axis

    def init(self, state, params):
        return jnp.zeros(() if self.shared else state.status.shape, jnp.int32)

    def act(self, weights, memory, state, obs, params):
        straight, _ = make_controller("straight")
        action, _ = straight.act(None, (), state, obs, params)
        return action, memory + 1


@pytest.fixture(scope="module")
def airspaces():
    """Limits (32 slots), params and four reset airspaces of 20 to 32 UAVs, obstacles among them."""
    limits, params = make_stage(
        "swarm", limits_overrides={"max_uavs": N_SLOTS, "max_static": 15, "max_dynamic": 2},
        scenario_overrides={"n_uavs": N_SLOTS, "n_static": 15, "n_dynamic": 2,
                            "uniform_placement": 1})
    params = params.replace(scenario=params.scenario.replace(
        n_uavs=jnp.asarray([20, 24, 28, 32], jnp.int32)))
    start = jax.jit(lambda k: reset_airspaces(limits, k, params))(
        jax.random.split(jax.random.PRNGKey(5), N_AIRSPACES))
    return limits, params, start


# The rollouts compared here compile with XLA CPU's fusion emitters, as the commands compile them:
# the tests' loop emitters (conftest.TEST_XLA_FLAGS) round a few sums differently at another
# width, and the compacted rollout's exact results would then differ from the full width's.
FUSION_EMITTERS = {"xla_cpu_use_fusion_emitters": True}


def _outcomes(limits, params, start, controller, weights, compact_uavs):
    flown = jax.jit(lambda s: fly(limits, controller, weights, None, params, start=s,
                                  compact=(2,), compact_uavs=compact_uavs),
                    compiler_options=FUSION_EMITTERS)(start)
    return flown, jax.tree_util.tree_map(np.asarray, outcome_arrays(flown))


def test_landed_uavs_leave_their_slots_and_their_results_stay(airspaces):
    limits, params, start = airspaces
    full, a = _outcomes(limits, params, start, StepCounter(), None, ())
    small, b = _outcomes(limits, params, start, StepCounter(), None, (2, 4))
    for key in a:  # straight flight: every sum has the same terms
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    steps_full, steps_small = np.asarray(full.memory), np.asarray(small.memory)
    # At full width every slot acts every step of its batch; compacted, a UAV that has ended
    # stops acting once it is left out of the slots.
    assert (steps_small < steps_full).sum() > N_AIRSPACES * N_SLOTS // 2
    assert np.all(steps_small >= b["flight_steps"])
    assert (b["status"] != FLYING).all()


def test_a_controller_memory_without_a_uav_axis_is_refused(airspaces):
    limits, params, start = airspaces
    with pytest.raises(ValueError, match="no UAV axis"):
        _outcomes(limits, params, start, StepCounter(shared=True), None, (2,))


def test_a_compacted_rollout_gives_the_full_width_results(airspaces):
    limits, params, start = airspaces
    controller, weights = make_controller("planner")  # MVP's resolutions, and a memory
    _, a = _outcomes(limits, params, start, controller, weights, ())
    _, b = _outcomes(limits, params, start, controller, weights, (2, 4))
    for key in EXACT:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    for key in ("flown_m", "episode_return", "los_severity_sum"):
        np.testing.assert_allclose(b[key], a[key], rtol=1e-4, atol=1e-2, err_msg=key)
    assert a["conflicts"].sum() > 0


def test_a_compacted_rollout_through_the_grids_gives_the_full_width_results(airspaces):
    limits, params, start = airspaces
    limits = dataclasses.replace(limits, neighbours=neighbourhood.grids_for(limits, params))
    controller, weights = make_controller("straight")  # the pair log is a PartnerLog
    _, a = _outcomes(limits, params, start, controller, weights, ())
    _, b = _outcomes(limits, params, start, controller, weights, (2, 4))
    assert not a["neighbour_overflow"].any() and not b["neighbour_overflow"].any()
    for key in EXACT:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    np.testing.assert_allclose(b["los_severity_sum"], a["los_severity_sum"], rtol=1e-5, atol=1e-6)
    assert a["los_events"].sum() > 0
