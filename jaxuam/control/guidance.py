"""Guidance shared by the baselines: braking velocity, velocity tracking, intruders.

The braking velocity toward the destination, tracking a velocity through the action interface,
and every entity a UAV must avoid, relative to it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxuam.airspace import neighbours as nb
from jaxuam.airspace.sensing import obstacle_positions, obstacle_radii, obstacle_velocities
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvLimits, EnvParams

EPS_M = 1e-6
"""Distances below this count as zero, metres (guards divisions)."""

BRAKE_FRACTION = 0.7
"""Share of the 0.3 g acceleration the straight controller plans to brake with (a margin)."""


def nominal_velocity(state: AirspaceState, params: EnvParams) -> tuple[jax.Array, jax.Array]:
    """(U,) x and y of the velocity straight at the destination that still brakes in time (m/s)."""
    ph = params.physics
    dx, dy = state.dest[:, 0] - state.pos[:, 0], state.dest[:, 1] - state.pos[:, 1]
    dist = jnp.sqrt(dx * dx + dy * dy)
    speed = jnp.minimum(ph.max_speed_mps, jnp.sqrt(2.0 * BRAKE_FRACTION * ph.max_accel_mps2 * dist))
    scale = speed / jnp.maximum(dist, EPS_M)
    return dx * scale, dy * scale


def track(state: AirspaceState, params: EnvParams, vx: jax.Array, vy: jax.Array) -> jax.Array:
    """(U, 2) action that reaches the desired velocity (capped at the speed limit) fastest."""
    ph = params.physics
    speed = jnp.sqrt(vx * vx + vy * vy)
    cap = jnp.minimum(1.0, ph.max_speed_mps / jnp.maximum(speed, EPS_M))
    gain = 1.0 / (ph.max_accel_mps2 * ph.dt_s)
    ax = (vx * cap - state.vel[:, 0]) * gain
    ay = (vy * cap - state.vel[:, 1]) * gain
    return jnp.clip(jnp.stack([ax, ay], axis=-1), -1.0, 1.0)


class Intruders(NamedTuple):
    """Everything a UAV must avoid, as (U, K) arrays per component.

    With dense pairs K = U + S + D + P entities and ``radius``, ``is_ppz``, ``is_uav`` and
    ``fixed`` are (K,); among neighbour-grid candidates (``intruders(..., limits)``) K is the
    candidates plus the P PPZs and they are (U, K). ``rx, ry``: entity position minus UAV
    position (m); ``wx, wy``: entity velocity (m/s); ``radius``: its safety distance (m);
    ``is_ppz``, ``is_uav``: bool; ``fixed``: bool, a static obstacle or a PPZ; ``mask``: (U, K)
    whether the entity is present and not the UAV itself.
    """

    rx: jax.Array
    ry: jax.Array
    wx: jax.Array
    wy: jax.Array
    radius: jax.Array
    is_ppz: jax.Array
    is_uav: jax.Array
    fixed: jax.Array
    mask: jax.Array


def intruders(state: AirspaceState, params: EnvParams, limits: EnvLimits | None = None,
              reach: str = "far") -> Intruders:
    """Other UAVs (flying), static and dynamic obstacles and PPZs, relative to every UAV.

    With ``limits.neighbours`` the UAVs and obstacles are each UAV's candidates in the
    ``reach`` (``"near"`` or ``"far"``) neighbour grid, and the PPZs (few, fixed per map) all of
    them; otherwise (or without ``limits``) every entity.
    """
    grid = None if limits is None else limits.neighbours
    if grid is None:
        return _dense_intruders(state, params)
    n_uav, n_s, n_d = state.pos.shape[0], state.static_pos.shape[0], state.dyn_pos.shape[0]
    pos, on = obstacle_positions(state)  # static, dynamic, UAVs
    vel = obstacle_velocities(state)
    radius = obstacle_radii(state, params)
    cell, slots = (grid.far_m, grid.far_slots) if reach == "far" else (grid.near_m,
                                                                         grid.near_slots)
    cand = nb.candidates(state.pos, pos, on, cell, limits.extent_m, slots, state.flying)
    at, w = nb.take(pos, cand), nb.take(vel, cand)
    is_uav = cand.idx >= n_s + n_d
    own = cand.idx == (n_s + n_d + jnp.arange(n_uav))[:, None]
    n_p = state.ppz_pos.shape[0]
    rows = (n_uav, n_p)
    return Intruders(
        rx=jnp.concatenate([at[..., 0] - state.pos[:, 0:1],
                            state.ppz_pos[None, :, 0] - state.pos[:, 0:1]], axis=1),
        ry=jnp.concatenate([at[..., 1] - state.pos[:, 1:2],
                            state.ppz_pos[None, :, 1] - state.pos[:, 1:2]], axis=1),
        wx=jnp.concatenate([w[..., 0], jnp.zeros(rows)], axis=1),
        wy=jnp.concatenate([w[..., 1], jnp.zeros(rows)], axis=1),
        radius=jnp.concatenate([nb.take(radius, cand),
                                jnp.broadcast_to(state.ppz_radius_m, rows)], axis=1),
        is_ppz=jnp.concatenate([jnp.zeros(cand.idx.shape, bool), jnp.ones(rows, bool)], axis=1),
        is_uav=jnp.concatenate([is_uav, jnp.zeros(rows, bool)], axis=1),
        fixed=jnp.concatenate([cand.idx < n_s, jnp.ones(rows, bool)], axis=1),
        mask=jnp.concatenate([cand.real & ~own,
                              jnp.broadcast_to(state.ppz_active, rows)], axis=1),
    )


def _dense_intruders(state: AirspaceState, params: EnvParams) -> Intruders:
    """Every other flying UAV, every obstacle and PPZ, relative to every UAV."""
    ph = params.physics
    n_uav, n_s, n_d, n_p = (
        state.pos.shape[0], state.static_pos.shape[0], state.dyn_pos.shape[0], state.ppz_pos.shape[0]
    )
    pos = jnp.concatenate([state.pos, state.static_pos, state.dyn_pos, state.ppz_pos], axis=0)
    vel = jnp.concatenate(
        [state.vel, jnp.zeros((n_s, 2)), state.dyn_vel, jnp.zeros((n_p, 2))], axis=0
    )
    present = jnp.concatenate(
        [state.flying, state.static_active, state.dyn_active, state.ppz_active], axis=0
    )
    index = jnp.arange(pos.shape[0])
    is_ppz = index >= n_uav + n_s + n_d
    fixed = is_ppz | ((index >= n_uav) & (index < n_uav + n_s))
    radius = jnp.concatenate([jnp.full((n_uav,), ph.obstacle_safety_m), state.static_radius_m,
                              jnp.full((n_d,), ph.obstacle_safety_m), state.ppz_radius_m])
    not_self = ~jnp.eye(n_uav, pos.shape[0], dtype=bool)
    return Intruders(
        rx=pos[None, :, 0] - state.pos[:, 0:1],
        ry=pos[None, :, 1] - state.pos[:, 1:2],
        wx=jnp.broadcast_to(vel[None, :, 0], (n_uav, pos.shape[0])),
        wy=jnp.broadcast_to(vel[None, :, 1], (n_uav, pos.shape[0])),
        radius=radius,
        is_ppz=is_ppz,
        is_uav=index < n_uav,
        fixed=fixed,
        mask=present[None, :] & not_self,
    )
