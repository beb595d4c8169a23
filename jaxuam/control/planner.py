"""``planner``: a route around every zone, flown at the fastest safe speed, with MVP deconfliction.

The upper-bound controller, with full knowledge of the map. At the start of an episode every
UAV plans the shortest route (``routes``) around every zone of the map: PPZs inflated by
``ROUTE_MARGIN_PPZ_M``, static obstacles by ``ROUTE_MARGIN_OBSTACLE_M``, and the whole path of
every dynamic obstacle (``SWEEP_CIRCLES`` circles along it). One visibility graph per map serves
every UAV of the airspace.

In flight a UAV steers for the point ``PURSUIT_M`` ahead on its current leg (pure pursuit) at
the speed profile's speed: the speed limit, or less where it must brake to take a later corner
(``corner_speed``) or to arrive, braking at ``guidance.BRAKE_FRACTION`` x 0.3 g. A waypoint is
passed once the UAV is beyond the line through it square to the next leg (a corner is taken on
the outside, away from the zone it goes round). Other UAVs are resolved tactically around that
route velocity by MVP (``mvp.resolve``), every step, with the fixed zones close ahead on the
leg as a safety net.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.airspace.geometry import norm
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import TRAFFIC_VIEWS, EnvLimits, EnvParams
from jaxuam.control.base import Entry, Memory, register
from jaxuam.control.guidance import BRAKE_FRACTION, EPS_M, intruders, track
from jaxuam.control.mvp import resolve
from jaxuam.control.mvp_radar import radar_intruders
from jaxuam.control.routes import PAIR_TESTS_AT_ONCE, PAIR_TESTS_PER_PIECE, graph, plan

RING_PPZ = 12
"""Route-graph vertices around a PPZ (a route at most 3.5% longer than the exact tangent)."""

RING_OBSTACLE = 4
"""Route-graph vertices around an obstacle or a piece of a dynamic obstacle's path: a square,
whose corners stand 41% beyond the circle (at most ~100 m on these small zones). The graph costs
``V^3`` per map: 4 instead of 6 vertices made the planner's set-up 2.3x cheaper on a sweep map of
30 static and 4 dynamic obstacles, with the same success on 1000 ``dense`` and ``ppz`` episodes."""

ROUTE_MARGIN_PPZ_M = 120.0
"""A route passes at least the 1 km PPZ safety distance plus this, metres. It stays inside the
200 m endpoint clearance (with the polygon's 3.5%: 1159 m < 1200 m), so a route can always
leave its origin, and outside MVP's 1.1 km PPZ protected zone, so MVP does not fight it."""

ROUTE_MARGIN_OBSTACLE_M = 80.0
"""A route passes at least the 50 m obstacle safety distance plus this, metres (110 m: outside
MVP's 100 m protected zone)."""

OVERSHOOT_M = 40.0
"""Outward drift allowed when turning a corner, metres: a corner of turn angle ``theta`` is taken
at most at ``sqrt(a * OVERSHOOT_M / (1 - cos theta))`` (a turn of radius ``v^2 / a``)."""

SWEEP_CIRCLES = 5
"""Circles covering one dynamic obstacle's path (1 km at the default 500 m half path: circles
250 m apart of radius sqrt(110^2 + 125^2) = 167 m cover the path's 110 m margin)."""


def graph_size(limits: EnvLimits) -> tuple[int, int]:
    """(route-graph vertices V, circles C) of an airspace of ``limits``: every zone's ring."""
    v = (RING_PPZ * limits.max_ppz + RING_OBSTACLE * limits.max_static
         + RING_OBSTACLE * SWEEP_CIRCLES * limits.max_dynamic)
    return v, limits.max_ppz + limits.max_static + SWEEP_CIRCLES * limits.max_dynamic


def graph_bytes(limits: EnvLimits) -> int:
    """Memory of one airspace's route-graph set-up beyond the sweep's calibrated model, bytes.

    On a map of many zones (tested in pieces, ``routes.PAIR_TESTS_AT_ONCE``) the
    (V, V) distances and weights and one piece's tests; 0 below (measured: 100 airspaces of the
    example city's 880 vertices peaked at 1.05 GB RSS, JAX included).
    """
    v, circles = graph_size(limits)
    if v * (v - 1) // 2 * circles <= PAIR_TESTS_AT_ONCE:
        return 0
    return 8 * v * v + PAIR_TESTS_PER_PIECE


def routes_bytes(limits: EnvLimits, routes: int) -> int:
    """Memory of planning ``routes`` routes of one airspace, bytes (at most ``ROUTES_AT_ONCE``).

    A route tests the segments from its start and to its goal to every vertex against every
    circle, (V, C) each: ``ROUTE_TEST_BYTES`` per vertex and circle while it runs.
    """
    v, circles = graph_size(limits)
    return min(routes, ROUTES_AT_ONCE) * v * circles * ROUTE_TEST_BYTES


def setup_bytes(limits: EnvLimits, routes: int) -> int:
    """Memory of one airspace's route set-up while it runs, bytes: its graph and ``routes`` routes."""
    return graph_bytes(limits) + routes_bytes(limits, routes)


ROUTE_TEST_BYTES = 2
"""Bytes XLA holds per vertex and circle of one route being planned. The example city (880
vertices, 230 circles, two devices): XLA's figures of the planner's flight programs of its
classes of 25 and 200 slots, 1.37 and 10.4 GB, were this per route for ``INIT_BATCH`` airspaces
of all their UAVs at once on each device, within 5%; those of 50 and 100 slots (1.65 and 4.08
GB) were below it."""

ROUTES_AT_ONCE = 32
"""Routes of one airspace planned at once (``init``, ``init_flights``): a route's search holds
(V, C) tests while it runs (``routes_bytes``), so an airspace's 200 UAVs, or a sustained-demand
stream's thousands of flights, are planned this many at a time."""

PURSUIT_M = 150.0
"""The UAV steers for the point this far ahead along its current leg (pure pursuit), metres, so
that after a tactical manoeuvre or a corner it returns to the leg, which is clear of every zone."""

BORDER_M = 200.0
"""Route nodes stay this far inside the airspace, metres (corners drift outward by up to
``OVERSHOOT_M``)."""


def corner_speed(turn_cos: jax.Array, accel_mps2: jax.Array, max_speed_mps: jax.Array) -> jax.Array:
    """Fastest speed (m/s) to take a corner drifting at most ``OVERSHOOT_M`` outward.

    ``turn_cos`` is ``cos(theta)`` of the angle between the legs; the turn is at ``accel_mps2``.
    """
    bend = jnp.maximum(1.0 - turn_cos, 1e-6)
    return jnp.minimum(jnp.sqrt(accel_mps2 * OVERSHOOT_M / bend), max_speed_mps)


def _zones(state: AirspaceState, params: EnvParams) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Centres (Z, 2), route radii (Z,) and active (Z,) of every zone a route goes round.

    PPZs and static obstacles are one circle each; a dynamic obstacle's whole back-and-forth
    path is covered by ``SWEEP_CIRCLES`` circles along it, so that a route never meets it.
    """
    ph = params.physics
    along = jnp.linspace(-1.0, 1.0, SWEEP_CIRCLES)  # (k,) fractions of the half path
    sweep = (state.dyn_center[:, None, :] + along[None, :, None] * state.dyn_half_path[:, None, None]
             * state.dyn_axis[:, None, :])  # (D, k, 2)
    spacing = 2.0 * state.dyn_half_path / (SWEEP_CIRCLES - 1)  # (D,)
    sweep_r = jnp.sqrt((ph.obstacle_safety_m + ROUTE_MARGIN_OBSTACLE_M) ** 2 + (spacing / 2) ** 2)
    centres = jnp.concatenate([state.ppz_pos, state.static_pos, sweep.reshape(-1, 2)])
    radii = jnp.concatenate([
        state.ppz_radius_m + ROUTE_MARGIN_PPZ_M,
        state.static_radius_m + ROUTE_MARGIN_OBSTACLE_M,
        jnp.repeat(sweep_r, SWEEP_CIRCLES)])
    active = jnp.concatenate([state.ppz_active, state.static_active,
                              jnp.repeat(state.dyn_active, SWEEP_CIRCLES)])
    if centres.shape[0] == 0:  # a map without zones: one inactive circle keeps shapes non-empty
        return jnp.zeros((1, 2)), jnp.ones((1,)), jnp.zeros((1,), bool)
    return centres, radii, active


def _speed(pos: jax.Array, ahead: jax.Array, accel_mps2, max_speed_mps) -> jax.Array:
    """The speed profile (m/s) of one UAV at ``pos`` with the waypoints ``ahead`` (W, 2) to go.

    Braking (at ``accel_mps2``) in time for every corner ahead and to stop at the last waypoint.
    """
    points = jnp.concatenate([pos[None], ahead])  # (W + 1, 2)
    legs = points[1:] - points[:-1]  # (W, 2): leg j ends at waypoint j
    length = norm(legs)
    to_reach = jnp.cumsum(length)  # distance along the route to waypoint j
    d_in, d_out = legs[:-1], legs[1:]
    cos = jnp.sum(d_in * d_out, axis=-1) / jnp.maximum(norm(d_in) * norm(d_out), EPS_M)
    turning = (norm(d_in) > EPS_M) & (norm(d_out) > EPS_M)
    at_corner = jnp.where(turning, corner_speed(cos, accel_mps2, max_speed_mps), max_speed_mps)
    limit = jnp.concatenate([at_corner, jnp.zeros((1,))])  # stop at the last waypoint (goal)
    return jnp.minimum(jnp.min(jnp.sqrt(limit * limit + 2.0 * accel_mps2 * to_reach)),
                       max_speed_mps)


def pursuit_point(pos: jax.Array, start: jax.Array, end: jax.Array) -> jax.Array:
    """(U, 2) where to steer: ``PURSUIT_M`` beyond ``pos``'s projection on a leg (metres).

    The leg runs from ``start`` to ``end``; the point never lies beyond ``end``.
    """
    leg = end - start
    length = jnp.maximum(norm(leg), EPS_M)
    along = jnp.sum((pos - start) * leg, axis=-1) / length
    reach = jnp.clip(along + PURSUIT_M, 0.0, length)
    return start + (reach / length)[:, None] * leg


def advance(waypoints: jax.Array, nxt: jax.Array, pos: jax.Array) -> jax.Array:
    """(U,) the next waypoint of each UAV at ``pos`` (U, 2) on its route ``waypoints`` (U, W, 2).

    A waypoint is passed once the UAV is beyond the line through it square to the next leg; two
    short legs may be passed in one step.
    """
    last = waypoints.shape[1] - 1
    for _ in range(2):
        here = jnp.take_along_axis(waypoints, nxt[:, None, None], axis=1)[:, 0]
        after = jnp.take_along_axis(waypoints, jnp.minimum(nxt + 1, last)[:, None, None],
                                    axis=1)[:, 0]
        passed = jnp.sum((pos - here) * (after - here), axis=-1) > 0.0
        nxt = jnp.where(passed & (nxt < last), nxt + 1, nxt)
    return nxt


def route_to_go_m(waypoints: jax.Array, nxt: jax.Array, pos: jax.Array) -> jax.Array:
    """(U,) metres still to fly along each route: to the next waypoint, then leg by leg.

    ``waypoints`` (U, W, 2) end with the goal repeated, so the legs beyond it have length 0.
    """
    legs = norm(waypoints[:, 1:] - waypoints[:, :-1])  # (U, W - 1): leg j runs from waypoint j to j + 1
    beyond = jnp.arange(legs.shape[1])[None, :] >= nxt[:, None]
    here = jnp.take_along_axis(waypoints, nxt[:, None, None], axis=1)[:, 0]
    return norm(here - pos) + jnp.sum(jnp.where(beyond, legs, 0.0), axis=1)


@dataclass(frozen=True)
class Planner:
    """The route planner; ``limits`` (the airspace's size) is bound by the rollout engine.

    ``traffic``: ``"full"`` resolves every other UAV (and the fixed zones close ahead) by MVP;
    ``"radar"`` only those the pilot's radar shows (``mvp_radar.radar_intruders``), the learned
    pilot's information (the trainer's teacher with ``DDPGConfig.teacher_traffic``).
    """

    name: str = "planner"
    obs_layout: str | None = None
    limits: EnvLimits | None = None
    traffic: str = "full"

    def __post_init__(self) -> None:
        if self.traffic not in TRAFFIC_VIEWS:
            raise ValueError(f"traffic must be one of {', '.join(TRAFFIC_VIEWS)}, got "
                             f"{self.traffic!r}")

    @property
    def far_grid(self) -> bool:
        """Whether it reads the far neighbour grid: not with the radar's view."""
        return self.traffic == "full"

    def _bounds(self) -> tuple[float, np.ndarray]:
        if self.limits is None:
            raise ValueError("the planner needs the airspace's limits "
                             "(jaxuam.evaluation.rollout binds them)")
        return BORDER_M, np.asarray(self.limits.extent_m, np.float32) - BORDER_M

    def _graph(self, state: AirspaceState, params: EnvParams):
        """The map's route graph and its zones (centres, radii, active)."""
        lo, hi = self._bounds()
        centres, radii, active = _zones(state, params)
        n_ppz = state.ppz_pos.shape[0]
        rings = (RING_PPZ,) * n_ppz + (RING_OBSTACLE,) * (centres.shape[0] - n_ppz)
        return graph(centres, radii, active, rings, lo, hi), (centres, radii, active)

    def init(self, state: AirspaceState, params: EnvParams) -> Memory:
        """Plan every UAV's route: ``(waypoints (U, W, 2), next waypoint (U,))``."""
        return self.init_flights(state, params, state.origin, state.dest)

    def init_flights(self, state: AirspaceState, params: EnvParams, origin: jax.Array,
                     dest: jax.Array) -> Memory:
        """``init``'s memory for F flights (F, 2) m, planned ``ROUTES_AT_ONCE`` at a time.

        One graph for the map serves every flight; a route's search holds (V, C) numbers while
        it runs (``routes_bytes``), so not all the flights are planned at once.
        """
        g, zones = self._graph(state, params)
        waypoints = jax.lax.map(lambda od: plan(g, od[0], od[1], *zones).waypoints,
                                (origin, dest), batch_size=ROUTES_AT_ONCE)
        return waypoints, jnp.zeros(origin.shape[:1], jnp.int32)

    def act(self, weights, memory: Memory, state: AirspaceState, obs: jax.Array,
            params: EnvParams) -> tuple[jax.Array, Memory]:
        """Head for the next waypoint at the profile's speed, resolved by MVP."""
        del weights, obs
        waypoints, nxt = memory
        ph = params.physics
        last = waypoints.shape[1] - 1
        nxt = advance(waypoints, nxt, state.pos)
        # The waypoints still to fly, the next one first (the goal repeats at the end).
        order = jnp.minimum(nxt[:, None] + jnp.arange(last + 1)[None, :], last)  # (U, W)
        ahead = jnp.take_along_axis(waypoints, order[..., None], axis=1)
        accel = BRAKE_FRACTION * ph.max_accel_mps2
        speed = jax.vmap(_speed, in_axes=(0, 0, None, None))(state.pos, ahead, accel,
                                                             ph.max_speed_mps)
        previous = jnp.take_along_axis(waypoints, jnp.maximum(nxt - 1, 0)[:, None, None],
                                       axis=1)[:, 0]
        start = jnp.where((nxt == 0)[:, None], state.origin, previous)
        aim = pursuit_point(state.pos, start, ahead[:, 0])
        heading = aim - state.pos
        to_go = jnp.maximum(norm(ahead[:, 0] - state.pos), EPS_M)
        scale = speed / jnp.maximum(norm(heading), EPS_M)
        # The route velocity holds until the next waypoint: fixed zones beyond it are the
        # route's business, not a conflict of this leg; dynamic obstacles' paths are zones of
        # the route, so only other UAVs (and zones close ahead) are resolved tactically.
        horizon = to_go / jnp.maximum(speed, EPS_M)
        it = (intruders(state, params, self.limits) if self.traffic == "full"
              else radar_intruders(state, params, self.limits))
        it = it._replace(mask=it.mask & (it.fixed | it.is_uav))
        vx, vy = resolve(params, heading[:, 0] * scale, heading[:, 1] * scale, it, horizon)
        return track(state, params, vx, vy), (waypoints, nxt)


register(Entry("planner", lambda _policy: (Planner(), None),
               "shortest route around every zone + speed profile + MVP deconfliction (upper bound)",
               colour="tab:red", rank=4))
