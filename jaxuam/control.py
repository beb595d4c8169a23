"""Controllers: functions ``(state, obs, params) -> action`` with actions in [-1, 1]^2 per UAV.

Every controller shares this signature and the environment's limits (the action is scaled to
+-0.3 g per axis and the speed capped at 70 m/s by the environment itself):

* ``straight``: no avoidance at all (the floor);
* ``apf``: an artificial potential field, attracted by the destination and repelled by obstacles,
  other UAVs and PPZs;
* ``mvp``: state-based conflict detection with a look-ahead and the Modified Voltage Potential
  resolution (BlueSky's default), back on course after the closest point of approach;
* ``make_ddpg_controller``: the trained actor network (the paper's method).

The baselines see the whole state (positions and velocities of everything), as a ground
station with surveillance would; the DDPG policy sees only its 8-value observation.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvParams

Controller = Callable[[AirspaceState, jax.Array, EnvParams], jax.Array]

BRAKE_FRACTION = 0.7
"""Share of the 0.3 g acceleration the straight controller plans to brake with (a margin)."""


def straight(state: AirspaceState, obs: jax.Array, params: EnvParams) -> jax.Array:
    """Fly straight at the destination and brake to arrive; ignores every obstacle and PPZ.

    Tracks the desired velocity ``e_F * min(v_max, sqrt(2 a_b D))`` (``D`` the distance to the
    destination, ``a_b`` = ``BRAKE_FRACTION`` x 0.3 g), the fastest speed that still stops in time.
    """
    del obs
    vx, vy = _nominal_velocity(state, params)
    return _track(state, params, vx, vy)


def _nominal_velocity(state: AirspaceState, params: EnvParams) -> tuple[jax.Array, jax.Array]:
    """(U,) x and y of the velocity straight at the destination that still brakes in time (m/s)."""
    ph = params.physics
    dx, dy = state.dest[:, 0] - state.pos[:, 0], state.dest[:, 1] - state.pos[:, 1]
    dist = jnp.sqrt(dx * dx + dy * dy)
    speed = jnp.minimum(ph.max_speed_mps, jnp.sqrt(2.0 * BRAKE_FRACTION * ph.max_accel_mps2 * dist))
    scale = speed / jnp.maximum(dist, _EPS_M)
    return dx * scale, dy * scale


def _track(state: AirspaceState, params: EnvParams, vx: jax.Array, vy: jax.Array) -> jax.Array:
    """(U, 2) action that reaches the desired velocity (capped at the speed limit) fastest."""
    ph = params.physics
    speed = jnp.sqrt(vx * vx + vy * vy)
    cap = jnp.minimum(1.0, ph.max_speed_mps / jnp.maximum(speed, _EPS_M))
    gain = 1.0 / (ph.max_accel_mps2 * ph.dt_s)
    ax = (vx * cap - state.vel[:, 0]) * gain
    ay = (vy * cap - state.vel[:, 1]) * gain
    return jnp.clip(jnp.stack([ax, ay], axis=-1), -1.0, 1.0)


_EPS_M = 1e-6


class _Intruders(NamedTuple):
    """Everything a UAV must avoid, as (U, K) arrays per component, K = U + S + D + P entities.

    ``rx, ry``: entity position minus UAV position (m); ``wx, wy``: entity velocity (m/s);
    ``radius``: (K,) its safety distance (m); ``is_ppz``: (K,) bool; ``mask``: (U, K) whether the
    entity is present and not the UAV itself.
    """

    rx: jax.Array
    ry: jax.Array
    wx: jax.Array
    wy: jax.Array
    radius: jax.Array
    is_ppz: jax.Array
    mask: jax.Array


def _intruders(state: AirspaceState, params: EnvParams) -> _Intruders:
    """Other UAVs (flying), static and dynamic obstacles and PPZs, relative to every UAV."""
    ph = params.physics
    n_uav, n_s, n_d, n_p = (
        state.pos.shape[0], state.static_pos.shape[0], state.dyn_pos.shape[0], state.ppz_pos.shape[0]
    )
    dyn_vel = (state.dyn_dir * state.dyn_speed)[:, None] * state.dyn_axis
    pos = jnp.concatenate([state.pos, state.static_pos, state.dyn_pos, state.ppz_pos], axis=0)
    vel = jnp.concatenate(
        [state.vel, jnp.zeros((n_s, 2)), dyn_vel, jnp.zeros((n_p, 2))], axis=0
    )
    present = jnp.concatenate(
        [state.flying, state.static_active, state.dyn_active, state.ppz_active], axis=0
    )
    is_ppz = jnp.arange(pos.shape[0]) >= n_uav + n_s + n_d
    radius = jnp.where(is_ppz, ph.ppz_safety_m, ph.obstacle_safety_m)
    not_self = ~jnp.eye(n_uav, pos.shape[0], dtype=bool)
    return _Intruders(
        rx=pos[None, :, 0] - state.pos[:, 0:1],
        ry=pos[None, :, 1] - state.pos[:, 1:2],
        wx=jnp.broadcast_to(vel[None, :, 0], (n_uav, pos.shape[0])),
        wy=jnp.broadcast_to(vel[None, :, 1], (n_uav, pos.shape[0])),
        radius=radius,
        is_ppz=is_ppz,
        mask=present[None, :] & not_self,
    )


# --- Artificial potential field ------------------------------------------------------------------

APF_INFLUENCE_OBSTACLE_M = 500.0
"""Beyond an obstacle's (or UAV's) 50 m safety zone, the range over which it repels, metres."""
APF_INFLUENCE_PPZ_M = 1500.0
"""Beyond a PPZ's 1 km safety zone, the range over which it repels, metres. Measured on 500
episodes: 500 m / 1500 m beat 300 m / 800 m on ppz (62% vs 56% success), dense (46% vs 42%) and
swarm (93% vs 91%)."""
APF_GAIN = 1.0
"""Repulsion strength relative to the unit attraction toward the destination."""
APF_TANGENT = 1.0
"""Share of each repulsion turned sideways (toward the destination's side) to slide around
an obstacle instead of stalling in front of it: plain potential fields have that local minimum."""
APF_MIN_GAP_M = 5.0
"""Gaps to a safety zone below this are treated as this (keeps the repulsion finite)."""


def apf(state: AirspaceState, obs: jax.Array, params: EnvParams) -> jax.Array:
    """Artificial potential field: head along attraction + repulsion, slow down when repelled.

    The attraction is the unit vector toward the destination. Every entity whose safety zone is
    within its influence range ``rho0`` (``APF_INFLUENCE_*``) pushes away with the magnitude
    ``APF_GAIN * (rho0 / gap - 1)``, ``gap`` the distance to its safety zone (infinite at the
    zone, 0 at the edge of influence), plus ``APF_TANGENT`` of that sideways. The desired speed is
    the straight controller's braking profile divided by ``1 + total repulsion``.
    """
    del obs
    it = _intruders(state, params)
    nx, ny = _nominal_velocity(state, params)
    nominal_speed = jnp.sqrt(nx * nx + ny * ny)
    ex, ey = nx / jnp.maximum(nominal_speed, _EPS_M), ny / jnp.maximum(nominal_speed, _EPS_M)
    dist = jnp.sqrt(it.rx * it.rx + it.ry * it.ry)
    gap = jnp.maximum(dist - it.radius, APF_MIN_GAP_M)
    rho0 = jnp.where(it.is_ppz, APF_INFLUENCE_PPZ_M, APF_INFLUENCE_OBSTACLE_M)
    push = jnp.where(it.mask & (gap < rho0), APF_GAIN * (rho0 / gap - 1.0), 0.0)
    # Unit vector away from the entity, and the sideways unit vector on the destination's side.
    inv = 1.0 / jnp.maximum(dist, _EPS_M)
    awx, awy = -it.rx * inv, -it.ry * inv
    side = jnp.where(-awy * ex[:, None] + awx * ey[:, None] >= 0.0, 1.0, -1.0)
    tx, ty = -awy * side, awx * side
    fx = ex + jnp.sum(push * (awx + APF_TANGENT * tx), axis=1)
    fy = ey + jnp.sum(push * (awy + APF_TANGENT * ty), axis=1)
    f = jnp.maximum(jnp.sqrt(fx * fx + fy * fy), _EPS_M)
    speed = nominal_speed / (1.0 + jnp.sum(push, axis=1))
    return _track(state, params, fx / f * speed, fy / f * speed)


# --- Modified Voltage Potential -------------------------------------------------------------------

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


def mvp(state: AirspaceState, obs: jax.Array, params: EnvParams) -> jax.Array:
    """State-based conflict detection and Modified Voltage Potential resolution (BlueSky's MVP).

    Detection: for every entity, the closest point of approach (CPA) of the UAV flying its
    nominal velocity (straight at the destination, braking to arrive) against the entity's
    current velocity. A conflict is a CPA inside the protected zone (``MVP_PZ_FACTOR_*`` times
    the safety distance) that is still ahead (``t_cpa > 0``) and is entered within
    ``MVP_LOOKAHEAD_S``.

    Resolution, as in BlueSky's ``MVP``: the velocity change that moves the CPA to the edge of the
    protected zone (times ``MVP_RESO_FACTOR``), along the miss vector, reached by ``t_cpa``; the
    changes of all conflicts add up and every UAV resolves fully (cooperative, no priority);
    obstacles and PPZs do not move out of the way.

    Resume: detection uses the nominal velocity, not the resolved one, so a conflict stays on
    until its CPA is passed and then the UAV turns back to the destination by itself; a pure
    function needs no resolution memory for that.
    """
    del obs
    it = _intruders(state, params)
    nx, ny = _nominal_velocity(state, params)
    vrx, vry = it.wx - nx[:, None], it.wy - ny[:, None]  # entity velocity relative to the UAV
    vrel2 = jnp.maximum(vrx * vrx + vry * vry, _EPS_M)
    t_cpa = -(it.rx * vrx + it.ry * vry) / vrel2
    cx, cy = it.rx + vrx * t_cpa, it.ry + vry * t_cpa  # entity relative position at the CPA
    d_cpa = jnp.sqrt(cx * cx + cy * cy)
    rpz = it.radius * jnp.where(it.is_ppz, MVP_PZ_FACTOR_PPZ, MVP_PZ_FACTOR_OBSTACLE)
    t_in = t_cpa - jnp.sqrt(jnp.maximum(rpz * rpz - d_cpa * d_cpa, 0.0) / vrel2)
    lookahead = jnp.where(it.is_ppz, MVP_LOOKAHEAD_PPZ_S, MVP_LOOKAHEAD_S)
    conflict = it.mask & (d_cpa < rpz) & (t_cpa > 0.0) & (t_in < lookahead)

    dist = jnp.maximum(jnp.sqrt(it.rx * it.rx + it.ry * it.ry), _EPS_M)
    head_on = d_cpa <= MVP_HEAD_ON_M
    cx = jnp.where(head_on, it.ry / dist * MVP_HEAD_ON_M, cx)
    cy = jnp.where(head_on, -it.rx / dist * MVP_HEAD_ON_M, cy)
    d_cpa = jnp.where(head_on, MVP_HEAD_ON_M, d_cpa)
    reach = rpz * MVP_RESO_FACTOR
    # BlueSky's correction when the entity is still outside the zone: the straight resolution
    # path would graze the zone, so aim at the tangent instead.
    outside = (reach < dist) & (d_cpa < dist)
    # cos(asin(a) - asin(b)) written without trigonometry (it runs for every pair, every step).
    a = jnp.clip(reach / dist, 0.0, 1.0)
    b = jnp.clip(d_cpa / dist, 0.0, 1.0)
    erratum = jnp.sqrt((1.0 - a * a) * (1.0 - b * b)) + a * b
    intrusion = jnp.where(outside, reach / jnp.maximum(erratum, _EPS_M), reach) - d_cpa
    k = jnp.where(conflict, intrusion / (jnp.maximum(jnp.abs(t_cpa), params.physics.dt_s) * d_cpa), 0.0)
    vx = nx - jnp.sum(k * cx, axis=1)
    vy = ny - jnp.sum(k * cy, axis=1)
    return _track(state, params, vx, vy)


def make_ddpg_controller(hidden: tuple[int, ...]):
    """Controller ``(state, obs, params, actor_params) -> action`` of a trained actor network.

    The actor parameters are an argument (not a closure) so one compiled rollout serves every
    policy of the same architecture.
    """
    from jaxuam.agents.networks import Actor

    actor = Actor(hidden=tuple(hidden))

    def ddpg(state: AirspaceState, obs: jax.Array, params: EnvParams, actor_params) -> jax.Array:
        del state, params
        return actor.apply(actor_params, obs)

    return ddpg


def random_uniform(key: jax.Array, n_uavs: int) -> jax.Array:
    """(n_uavs, 2) uniform random actions in [-1, 1] (the benchmark's and tests' controller)."""
    return jax.random.uniform(key, (n_uavs, 2), minval=-1.0, maxval=1.0)
