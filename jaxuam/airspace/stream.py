"""Sustained demand: a Poisson stream of flights, each with its departure step and its endpoints.

The demand sweep (``jaxuam.evaluation.demand``) flies one stream per airspace instead of one
burst of N UAVs. Departures are a Poisson process of ``rate_per_step`` flights per step (the
gaps exponential), drawn from the airspace's key alone, so every controller flies the same
stream. A flight's origin and destination are drawn as the sweep's endpoints are: on a random
airspace the first of ``ORIGIN_CANDIDATES`` (``DESTINATION_CANDIDATES``) uniform points of the
usable square that is ``endpoint_clearance_m`` clear of every safety zone (a dynamic obstacle's
along its whole path), the destination also at least ``min_trip_m`` from the origin; on a map two
different vertiports
drawn by the map's demand weights. A flight without a clear candidate is not ``placed`` and never
departs (counted by the sweep).

``n_flights`` slots are static; a stream that would need more within ``horizon_steps`` says so
(``short``), never silently: the sweep sizes ``n_flights`` well above the expected count.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxuam.airspace.geometry import norm, point_segment_distance
from jaxuam.airspace.mapped import vertiport_endpoints
from jaxuam.airspace.scenario import usable_box
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvLimits, EnvParams

NEVER = 2**30
"""The departure step of a flight slot the stream does not use (beyond its horizon)."""

ORIGIN_CANDIDATES = 8
"""Uniform draws per origin: with the sweep's densest obstacles about 10% of the usable square is
within a zone's clearance, so all 8 miss with probability ~1e-8."""

DESTINATION_CANDIDATES = 32
"""Uniform draws per destination: from the centre of the default 9 km usable square only ~38%
of it is ``min_trip_m`` = 4 km away, so all 32 miss with probability ~2e-7 (8 missed 2%)."""


@struct.dataclass
class Stream:
    """One airspace's flights (F,), in departure order.

    Attributes:
        depart_step: the step from which the flight may take off (``NEVER``: not in the stream).
        origin, dest: (F, 2) its endpoints, metres.
        placed: its endpoints are clear of every zone (an unplaced flight never departs).
        short: () bool, the stream needed more than F flights within its horizon.
    """

    depart_step: jax.Array
    origin: jax.Array
    dest: jax.Array
    placed: jax.Array
    short: jax.Array

    @property
    def in_stream(self) -> jax.Array:
        """(F,) bool: flight slots the stream uses."""
        return self.depart_step < NEVER


def departure_steps(key: jax.Array, rate_per_step: jax.Array, horizon_steps: int,
                    n_flights: int) -> tuple[jax.Array, jax.Array]:
    """(F,) int32 departure steps of a Poisson stream, and whether F flights were too few.

    The k-th departure is at the sum of k exponential gaps of mean ``1 / rate_per_step`` steps;
    those at or after ``horizon_steps`` (and every one at rate 0) are ``NEVER``.
    """
    gaps = jax.random.exponential(key, (n_flights,)) / jnp.maximum(rate_per_step, 1e-12)
    times = jnp.cumsum(gaps)
    live = (times < horizon_steps) & (rate_per_step > 0)
    steps = jnp.where(live, jnp.floor(times), NEVER).astype(jnp.int32)
    return steps, live[-1]


def zone_clear(points: jax.Array, state: AirspaceState, params: EnvParams) -> jax.Array:
    """(...,) bool: ``points`` (..., 2) m are ``endpoint_clearance_m`` clear of every safety zone."""
    ph, margin = params.physics, params.scenario.endpoint_clearance_m
    p = points[..., None, :]
    static = (norm(p - state.static_pos) > state.static_radius_m + margin) | ~state.static_active
    half = state.dyn_half_path[:, None] * state.dyn_axis
    dyn_gap = point_segment_distance(p, state.dyn_center - half, state.dyn_center + half)
    dynamic = (dyn_gap > ph.obstacle_safety_m + margin) | ~state.dyn_active
    ppz = (norm(p - state.ppz_pos) > state.ppz_radius_m + margin) | ~state.ppz_active
    return jnp.all(static, -1) & jnp.all(dynamic, -1) & jnp.all(ppz, -1)


def _first(candidates: jax.Array, ok: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Per flight the first candidate (F, C, 2) where ``ok`` (F, C), and whether there was one."""
    first = jnp.argmax(ok, axis=1)
    return jnp.take_along_axis(candidates, first[:, None, None], axis=1)[:, 0], jnp.any(ok, axis=1)


def random_endpoints(key: jax.Array, state: AirspaceState, limits: EnvLimits, params: EnvParams,
                     n_flights: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(origins, dests (F, 2) m, placed (F,)): clear uniform endpoints (module docstring)."""
    lo, hi = usable_box(limits)
    k_o, k_d = jax.random.split(key)
    cand_o = jax.random.uniform(k_o, (n_flights, ORIGIN_CANDIDATES, 2), minval=lo, maxval=hi)
    cand_d = jax.random.uniform(k_d, (n_flights, DESTINATION_CANDIDATES, 2), minval=lo,
                                maxval=hi)
    origin, has_o = _first(cand_o, zone_clear(cand_o, state, params))
    far = norm(cand_d - origin[:, None, :]) >= params.scenario.min_trip_m
    dest, has_d = _first(cand_d, zone_clear(cand_d, state, params) & far)
    return origin, dest, has_o & has_d


def draw_stream(key: jax.Array, state: AirspaceState, limits: EnvLimits, params: EnvParams,
                rate_per_step: jax.Array, horizon_steps: int, n_flights: int) -> Stream:
    """The flights of one airspace ``state`` (its zones drawn), ``n_flights`` slots. Pure."""
    k_t, k_e = jax.random.split(key)
    steps, short = departure_steps(k_t, rate_per_step, horizon_steps, n_flights)
    if limits.scene is not None:
        origin, dest = vertiport_endpoints(k_e, limits.scene, n_flights)
        placed = jnp.ones((n_flights,), bool)
    else:
        origin, dest, placed = random_endpoints(k_e, state, limits, params, n_flights)
    return Stream(depart_step=steps, origin=origin.astype(jnp.float32),
                  dest=dest.astype(jnp.float32), placed=placed, short=short)
