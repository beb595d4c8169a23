"""``mvp_radar``: BlueSky's MVP resolving only against what the pilot's radar senses.

The learned pilot sees the 8 nearest obstacles or other UAVs whose zone is within 2 km and the 3
nearest PPZs within 2 km of their boundary (the ``radar`` layout, ``airspace.radar``). This
controller is ``mvp`` (full knowledge, BlueSky's) with exactly that information: the radar's own
selection (``radar.pick_obstacles``, ``radar.pick_ppzs``) picks the intruders, and ``mvp.resolve``
resolves against them with their true positions, velocities and radii. It is the baseline the
pilot is judged against at equal information.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuam.airspace.radar import RADAR_SLOTS, pick_obstacles, pick_ppzs
from jaxuam.airspace.sensing import obstacle_positions, obstacle_radii, obstacle_velocities
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvLimits, EnvParams
from jaxuam.control.base import register_stateless
from jaxuam.control.guidance import Intruders, nominal_velocity, track
from jaxuam.control.mvp import resolve


def radar_intruders(state: AirspaceState, params: EnvParams, limits: EnvLimits) -> Intruders:
    """The entities of the radar layout's slots as MVP's intruders, (U, 8 + 3) each.

    Obstacle and UAV slots first, then PPZ slots; an empty slot is masked out.
    """
    n_s, n_d = state.static_pos.shape[0], state.dyn_pos.shape[0]
    seen = pick_obstacles(state, params, limits, RADAR_SLOTS["k_obstacles"])
    zones = pick_ppzs(state, params, limits, RADAR_SLOTS["k_ppz"])
    pos, _ = obstacle_positions(state)
    vel = obstacle_velocities(state)
    radius = obstacle_radii(state, params)

    def at(values: jax.Array, index: jax.Array) -> jax.Array:  # (E, ...) at (U, k) entities
        return values[index] if values.shape[0] else jnp.zeros(index.shape + values.shape[1:])

    o_pos, o_vel, p_pos = at(pos, seen.entity), at(vel, seen.entity), at(state.ppz_pos, zones.entity)
    rows = zones.entity.shape
    return Intruders(
        rx=jnp.concatenate([o_pos[..., 0], p_pos[..., 0]], axis=1) - state.pos[:, 0:1],
        ry=jnp.concatenate([o_pos[..., 1], p_pos[..., 1]], axis=1) - state.pos[:, 1:2],
        wx=jnp.concatenate([o_vel[..., 0], jnp.zeros(rows)], axis=1),
        wy=jnp.concatenate([o_vel[..., 1], jnp.zeros(rows)], axis=1),
        radius=jnp.concatenate([at(radius, seen.entity), at(state.ppz_radius_m, zones.entity)],
                               axis=1),
        is_ppz=jnp.concatenate([jnp.zeros(seen.entity.shape, bool), jnp.ones(rows, bool)], axis=1),
        is_uav=jnp.concatenate([seen.entity >= n_s + n_d, jnp.zeros(rows, bool)], axis=1),
        fixed=jnp.concatenate([seen.entity < n_s, jnp.ones(rows, bool)], axis=1),
        mask=jnp.concatenate([seen.real, zones.real], axis=1),
    )


def mvp_radar(state: AirspaceState, obs: jax.Array, params: EnvParams,
              limits: EnvLimits | None = None) -> jax.Array:
    """MVP (``mvp.resolve``) against the radar's view only (``radar_intruders``)."""
    del obs
    if limits is None:
        raise ValueError("mvp_radar needs the airspace's limits (the radar's extent and grids)")
    nx, ny = nominal_velocity(state, params)
    vx, vy = resolve(params, nx, ny, radar_intruders(state, params, limits))
    return track(state, params, vx, vy)


register_stateless(mvp_radar, name="mvp_radar", colour="tab:purple", rank=3, far_grid=False,
                   description="MVP against the pilot's radar view only (8 nearest obstacles or "
                   "UAVs, 3 PPZs, within 2 km): MVP at equal information")
