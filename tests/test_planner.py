"""The route planner: shortest routes around circles, and the ``planner`` controller flying them."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.stages import make_stage
from jaxuam.airspace.state import ARRIVED
from jaxuam.control import make_controller
from jaxuam.control.planner import OVERSHOOT_M, Planner, corner_speed
from jaxuam.control.routes import clear, graph, plan
from jaxuam.evaluation.rollout import make_rollout
from jaxuam.evaluation.tally import tally_flown

AREA_M = 10_000.0


def _route(start, goal, centres, radii, rings=12):
    c, r = jnp.asarray(centres, jnp.float32), jnp.asarray(radii, jnp.float32)
    on = jnp.ones(r.shape, bool)
    g = graph(c, r, on, (rings,) * len(radii), 0.0, AREA_M)
    route = jax.jit(plan)(g, jnp.asarray(start, jnp.float32), jnp.asarray(goal, jnp.float32), c, r,
                          on)
    return route, c, r, on


def _legs_clear(start, route, c, r, on) -> bool:
    path = jnp.concatenate([jnp.asarray(start, jnp.float32)[None], route.waypoints])
    return bool(jnp.all(clear(path[:-1], path[1:], c, r, on)))


def test_route_round_one_circle_is_near_the_exact_tangent_route():
    start, goal, r = (2000.0, 5000.0), (8000.0, 5000.0), 1000.0
    route, c, rr, on = _route(start, goal, [(5000.0, 5000.0)], [r])
    d = 3000.0  # centre to either end
    exact = 2 * math.sqrt(d * d - r * r) + r * (math.pi - 2 * math.acos(r / d))
    assert exact <= float(route.length_m) <= exact * 1.01
    assert _legs_clear(start, route, c, rr, on)
    np.testing.assert_allclose(route.waypoints[-1], goal)


def test_route_round_overlapping_circles_and_straight_when_clear():
    start, goal = (2000.0, 5000.0), (8000.0, 5000.0)
    route, c, r, on = _route(start, goal, [(5000.0, 4500.0), (5000.0, 5800.0)], [1000.0, 1000.0])
    assert np.isfinite(float(route.length_m)) and _legs_clear(start, route, c, r, on)
    # Nothing in the way: the straight segment.
    route, *_ = _route(start, goal, [(5000.0, 8000.0)], [1000.0])
    assert float(route.length_m) == pytest.approx(6000.0)
    np.testing.assert_allclose(route.waypoints[0], goal)


def test_no_route_to_an_enclosed_goal():
    goal = (5000.0, 5000.0)
    ring = [(5000.0 + 700 * math.cos(a), 5000.0 + 700 * math.sin(a))
            for a in np.linspace(0, 2 * math.pi, 8, endpoint=False)]
    route, *_ = _route((1000.0, 1000.0), goal, ring, [400.0] * 8, rings=6)
    assert math.isinf(float(route.length_m))
    np.testing.assert_allclose(route.waypoints, np.broadcast_to(goal, route.waypoints.shape))


def test_corner_speed_limits_the_outward_drift():
    a, vmax = 2.0, 70.0
    assert float(corner_speed(jnp.float32(1.0), a, vmax)) == pytest.approx(vmax)  # straight on
    assert float(corner_speed(jnp.float32(0.0), a, vmax)) == pytest.approx(math.sqrt(a * OVERSHOOT_M))


def test_planner_needs_the_limits():
    limits, params = make_stage("crossing")
    _, state = jax.jit(AirspaceEnv(limits).reset)(jax.random.PRNGKey(0), params)
    with pytest.raises(ValueError, match="limits"):
        Planner().init(state, params)


@pytest.mark.parametrize("stage", ["ppz", "crossing"])
def test_planner_flies_round_the_zones(stage):
    limits, params = make_stage(stage)
    controller, weights = make_controller("planner")
    keys = jax.random.split(jax.random.PRNGKey(11), 64)
    flown = make_rollout(limits, controller)(keys, params, weights)
    assert tally_flown(flown, params)["ppz_entry"]["count"] == 0
    assert np.sum(np.asarray(flown.state.status)[:, 0] == ARRIVED) >= 63  # of 64
