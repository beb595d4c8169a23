"""Vertiports that sequence: one operation per pad, arrivals held at their fix, holding counted."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuam.airspace import pads as pad_rules
from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.mapped import reset_on_map
from jaxuam.airspace.stages import make_stage
from jaxuam.airspace.state import ARRIVED, FLYING, HOLDING, WAITING
from jaxuam.config import EnvLimits, FixedScene
from jaxuam.control.mvp import mvp

SCENE = FixedScene(name="two pads", vertiports=((2000.0, 5000.0), (8000.0, 5000.0)),
                   weights=(0.5, 0.5), sequenced=True)
LIMITS = EnvLimits(max_uavs=8, scene=SCENE)
TAKEOFF = int(np.ceil(pad_rules.TAKEOFF_S))
LANDING = int(np.ceil(pad_rules.LANDING_S))


@pytest.fixture(scope="module")
def flown():
    """Eight UAVs shuttling between two sequenced pads, flown by MVP: every step recorded."""
    _, params = make_stage("swarm", limits_overrides={"max_uavs": 8},
                           scenario_overrides={"n_uavs": 8})
    env = AirspaceEnv(LIMITS)

    @jax.jit
    def step(state):
        action = jnp.where((state.status == FLYING)[:, None], mvp(state, None, params), 0.0)
        return env.step(None, state, action, params)[1]

    state = jax.jit(reset_on_map, static_argnums=1)(jax.random.PRNGKey(4), LIMITS, params)
    states = [state]
    while not bool(state.done) and len(states) < 2000:
        state = step(state)
        states.append(state)
    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *states)


def _port(points):
    ports = np.asarray(SCENE.vertiports)
    return np.argmin(np.linalg.norm(points[..., None, :] - ports, axis=-1), axis=-1)


def test_the_run_holds_and_every_uav_lands(flown):
    assert np.all(flown.status[-1] == ARRIVED)
    assert (flown.status == HOLDING).any()  # arrivals met a busy pad: the test sees holding


def test_a_pad_serves_one_operation_at_a_time(flown):
    status, pads = flown.status, flown.pads
    dest, origin = _port(flown.dest[0]), _port(flown.origin[0])
    for t in range(1, len(status)):
        before, now = status[t - 1], status[t]
        busy, inbound = pads.busy_until[t - 1], pads.inbound[t - 1]
        for u in np.flatnonzero((before == FLYING) & (now == ARRIVED)):
            p = dest[u]
            assert busy[p] <= t and inbound[p] == u  # only the UAV cleared to it lands on it
            assert pads.busy_until[t][p] == t + LANDING
        for u in np.flatnonzero((before == WAITING) & (now == FLYING)):
            p = origin[u]
            holds = (before == HOLDING) & (dest == p)
            assert busy[p] <= t and inbound[p] == -1 and not holds.any()
            assert pads.busy_until[t][p] == t + TAKEOFF
        cleared = pads.cleared[t] & (now == FLYING)
        for p in range(2):  # at most one UAV is cleared to a pad, and it is the pad's inbound
            assert np.sum(cleared & (dest == p)) <= 1
            assert pads.inbound[t][p] in (-1, *np.flatnonzero(cleared & (dest == p)))


def test_holders_leave_in_the_order_they_came_and_their_steps_add_up(flown):
    status, pads = flown.status, flown.pads
    dest = _port(flown.dest[0])
    for p in range(2):
        began, left = {}, []
        for t in range(1, len(status)):
            for u in np.flatnonzero((status[t] == HOLDING) & (status[t - 1] != HOLDING)):
                began[u] = t
                assert np.linalg.norm(flown.pos[t][u] - flown.dest[0][u]) > 150.0  # outside the zone
            left += [u for u in np.flatnonzero((status[t - 1] == HOLDING) & (status[t] == FLYING))
                     if dest[u] == p]
        order = sorted((u for u in began if dest[u] == p), key=lambda u: (began[u], u))
        assert left == order  # first come, first served
    # held_steps counts the steps each UAV began holding: one per step it was HOLDING before.
    held = np.sum(status[:-1] == HOLDING, axis=0)
    np.testing.assert_array_equal(pads.held_steps[-1], held)
    assert pads.held_steps[-1].sum() == np.sum(status[:-1] == HOLDING)
    # A held UAV does not move: it hovers at its fix until it is cleared.
    for t in range(1, len(status)):
        still = (status[t - 1] == HOLDING) & (status[t] == HOLDING)
        np.testing.assert_array_equal(flown.pos[t][still], flown.pos[t - 1][still])



def test_a_demand_stream_on_sequenced_pads_holds_and_accounts_for_every_flight():
    from jaxuam.control import make_controller
    from jaxuam.evaluation.demand import DemandTimes, fly_demand, measured
    from jaxuam.evaluation.rollout import reset_airspaces

    limits = EnvLimits(max_uavs=10, scene=SCENE)
    _, params = make_stage("swarm", limits_overrides={"max_uavs": 10},
                           scenario_overrides={"n_uavs": 1})
    params = params.replace(scenario=params.scenario.replace(n_uavs=0))
    controller, weights = make_controller("mvp")
    times = DemandTimes(warmup_steps=20, horizon_steps=300, max_flight_steps=800)

    @jax.jit
    def go(keys, skeys):
        start = reset_airspaces(limits, keys, params)
        rate = jnp.full((2,), 120 / 3600, jnp.float32)  # a pad's operations take ~30-60 s
        return fly_demand(limits, controller, weights, skeys, start, params, rate, times, 64)

    flown = jax.tree_util.tree_map(np.asarray, go(jax.random.split(jax.random.PRNGKey(2), 2),
                                                  jax.random.split(jax.random.PRNGKey(3), 2)))
    f, w = flown.flights, flown.window
    m = measured(flown.stream, times)
    assert np.all(f.ended_step[m] >= 0) and np.all(w.started == w.ended + w.airborne)
    assert f.held_steps[m].sum() > 0 and w.held_uav_steps.sum() > 0  # the pads made flights hold
    # A flight's time in the air is its flight and its holding, and it ended in its slot.
    took = f.released_step >= 0
    ended = f.ended_step >= 0
    span = f.ended_step - f.released_step
    np.testing.assert_array_equal(span[took & ended], (f.flight_steps + f.held_steps)[took & ended])


def test_a_map_cell_says_where_uavs_collided_who_held_and_who_never_left():
    from jaxuam.airspace.state import ABSENT, COLLIDED, TIMED_OUT
    from jaxuam.sweep.spec import Density, SweepSpec
    from jaxuam.sweep.stats import map_stats

    spec = SweepSpec(ns=(3,), densities=(Density(0, 0, 0),), controllers=("straight",),
                     scene=SCENE)
    status = np.array([[COLLIDED, COLLIDED, ARRIVED], [TIMED_OUT, ARRIVED, ABSENT]])
    out = {"status": status, "collided_uav": np.array([[True, True, False], [False] * 3]),
           "final_pos": np.array([[[2500.0, 5000.0], [5000.0, 5000.0], [8000.0, 5000.0]],
                                  [[0.0, 0.0]] * 3]),
           "held_steps": np.array([[0, 0, 40], [0, 20, 7]]),
           "takeoff_step": np.array([[0, 20, 40], [-1, 60, -1]])}
    row = map_stats(spec, out)
    assert row["collision_uav_within_1000m_of_port_share"] == 0.5  # 500 m from a pad, and 3 km
    assert row["collision_uav_within_500m_of_port_share"] == 0.0
    assert row["held_share"]["count"] == 2 and row["holding_mean_s"] == 30.0  # absent: not counted
    assert row["not_departed"]["count"] == 1
    assert row["ground_delay_mean_s"] == 30.0  # (0 + 20 + 40 + 60) / 4
