"""``mvp``: conflict detection and Modified Voltage Potential resolution (BlueSky's default).

State-based detection with a look-ahead; back on course after the closest point of approach.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvLimits, EnvParams
from jaxuam.control.base import register_stateless
from jaxuam.control.guidance import EPS_M, Intruders, intruders, nominal_velocity, track

MVP_LOOKAHEAD_S = 40.0
"""Conflict look-ahead for obstacles and UAVs, seconds: 2.8 km at 70 m/s, three times the
833 m braking distance."""
MVP_LOOKAHEAD_PPZ_S = 60.0
"""Conflict look-ahead for PPZs, seconds: a 1.1 km zone needs a wide turn (the turn radius at
70 m/s and 0.3 g is 1.7 km). Measured: 40, 60, 90 or 150 s change nothing on ``ppz``, where most
PPZ entries are a UAV sent into the gap between two overlapping zones whose resolutions cancel
(MVP sums the resolutions of all conflicts; it is a tactical method, not a route planner)."""
MVP_PZ_FACTOR_OBSTACLE = 2.0
"""Protected-zone radius over the 50 m safety distance for obstacles and UAVs (100 m)."""
MVP_PZ_FACTOR_PPZ = 1.1
"""Protected-zone radius over the 1 km PPZ safety distance (1.1 km)."""
MVP_RESO_FACTOR = 1.05
"""BlueSky's ``resofach``: resolve to 5% beyond the protected zone."""
MVP_HEAD_ON_M = 10.0
"""BlueSky's head-on guard: a miss distance under 10 m is resolved sideways, 10 m wide."""
MVP_MIN_TCPA_S = 1e-3
"""Guard of the resolution's division by ``|t_cpa|``, seconds. BlueSky divides by ``|t_cpa|``
itself; the guard only keeps a CPA reached exactly now finite (the speed cap of ``track`` then
bounds the command), so the two agree wherever ``|t_cpa|`` >= 1 ms."""
MVP_RESUME_AT_CPA = False
"""The project's own detection rule, off by default: a conflict ends at its closest point of
approach (``t_cpa > 0``) instead of when the intruder leaves the protected zone (BlueSky's
``t_out > 0``, resolved with ``|t_cpa|``). ``resolve(..., resume_at_cpa=True)`` applies it."""


def mvp(state: AirspaceState, obs: jax.Array, params: EnvParams,
        limits: EnvLimits | None = None) -> jax.Array:
    """State-based conflict detection and Modified Voltage Potential resolution (BlueSky's MVP).

    Flies ``resolve`` around the nominal velocity (straight at the destination, braking to
    arrive); with ``limits.neighbours`` against each UAV's far-grid candidates.
    """
    del obs
    nx, ny = nominal_velocity(state, params)
    vx, vy = resolve(params, nx, ny, intruders(state, params, limits, "far"))
    return track(state, params, vx, vy)


def resolve(params: EnvParams, nx: jax.Array, ny: jax.Array, it: Intruders,
            fixed_horizon_s: jax.Array | None = None,
            resume_at_cpa: bool = MVP_RESUME_AT_CPA) -> tuple[jax.Array, jax.Array]:
    """(U,) x and y of the resolved velocity (m/s) around the nominal velocity ``nx, ny``.

    BlueSky's ``statebased`` detection and ``MVP`` resolution in 2-D; where this differs from
    BlueSky it says so (``MVP_MIN_TCPA_S``, ``resume_at_cpa``).

    Detection: for every entity of ``it``, the closest point of approach (CPA) of the UAV flying
    its nominal velocity against the entity's current velocity. A conflict is a CPA inside the
    protected zone (``MVP_PZ_FACTOR_*`` times the safety distance) that is entered within
    ``MVP_LOOKAHEAD_S`` (for fixed entities, static obstacles and PPZs, also within
    ``fixed_horizon_s`` (U,) when given: a nominal velocity that holds only until a route's next
    waypoint) and not yet left (``t_out > 0``; with ``resume_at_cpa``, the CPA still ahead).

    Resolution, as in BlueSky's ``MVP``: the velocity change that moves the CPA to the edge of the
    protected zone (times ``MVP_RESO_FACTOR``), along the miss vector, reached by ``|t_cpa|``; the
    changes of all conflicts add up and every UAV resolves fully (cooperative, no priority);
    obstacles and PPZs do not move out of the way. A miss distance under ``MVP_HEAD_ON_M`` is
    turned sideways; as in BlueSky, the intrusion is measured before that substitution, except in
    the tangent correction for an entity still outside the zone.

    Resume: detection uses the nominal velocity, not the resolved one, so a conflict stays on
    until it is over and then the UAV turns back to its nominal velocity by itself; a pure
    function needs no resolution memory for that.
    """
    vrx, vry = it.wx - nx[:, None], it.wy - ny[:, None]  # entity velocity relative to the UAV
    vrel2 = jnp.maximum(vrx * vrx + vry * vry, EPS_M)
    t_cpa = -(it.rx * vrx + it.ry * vry) / vrel2
    cx, cy = it.rx + vrx * t_cpa, it.ry + vry * t_cpa  # entity relative position at the CPA
    d_cpa = jnp.sqrt(cx * cx + cy * cy)
    rpz = it.radius * jnp.where(it.is_ppz, MVP_PZ_FACTOR_PPZ, MVP_PZ_FACTOR_OBSTACLE)
    t_half = jnp.sqrt(jnp.maximum(rpz * rpz - d_cpa * d_cpa, 0.0) / vrel2)  # half the crossing
    lookahead = jnp.where(it.is_ppz, MVP_LOOKAHEAD_PPZ_S, MVP_LOOKAHEAD_S)
    if fixed_horizon_s is not None:
        lookahead = jnp.where(it.fixed, jnp.minimum(lookahead, fixed_horizon_s[:, None]), lookahead)
    not_over = (t_cpa > 0.0) if resume_at_cpa else (t_cpa + t_half > 0.0)
    conflict = it.mask & (d_cpa < rpz) & not_over & (t_cpa - t_half < lookahead)

    reach = rpz * MVP_RESO_FACTOR
    intrusion_inside = reach - d_cpa  # BlueSky: before the head-on substitution below
    dist = jnp.maximum(jnp.sqrt(it.rx * it.rx + it.ry * it.ry), EPS_M)
    head_on = d_cpa <= MVP_HEAD_ON_M
    cx = jnp.where(head_on, it.ry / dist * MVP_HEAD_ON_M, cx)
    cy = jnp.where(head_on, -it.rx / dist * MVP_HEAD_ON_M, cy)
    d_cpa = jnp.where(head_on, MVP_HEAD_ON_M, d_cpa)
    # BlueSky's correction when the entity is still outside the zone: the straight resolution
    # path would graze the zone, so aim at the tangent instead.
    outside = (reach < dist) & (d_cpa < dist)
    # cos(asin(a) - asin(b)) written without trigonometry (it runs for every pair, every step).
    a = jnp.clip(reach / dist, 0.0, 1.0)
    b = jnp.clip(d_cpa / dist, 0.0, 1.0)
    erratum = jnp.sqrt((1.0 - a * a) * (1.0 - b * b)) + a * b
    intrusion = jnp.where(outside, reach / jnp.maximum(erratum, EPS_M) - d_cpa, intrusion_inside)
    k = jnp.where(conflict, intrusion / (jnp.maximum(jnp.abs(t_cpa), MVP_MIN_TCPA_S) * d_cpa), 0.0)
    return nx - jnp.sum(k * cx, axis=1), ny - jnp.sum(k * cy, axis=1)


register_stateless(mvp, name="mvp", colour="tab:green", rank=3,
                   description="conflict detection + Modified Voltage Potential resolution (BlueSky)")
