"""The separation cost: what the trainer charges a UAV, every step, for other UAVs too close.

Beside the route's progress (``training.shaping``) the trainer can charge each flying UAV, after
every step, for every other UAV its radar shows (the ``obstacles`` slots with ``is_uav``, at
their true relative position and velocity), in reward units per step:

* ``los_cost x (1 - d / LOS_SEPARATION_M)`` for a UAV at ``d`` inside the 150 m protected zone
  (a loss of separation, weighted by its depth: 0 at the zone's edge, ``los_cost`` at contact);
* ``conflict_cost x (1 - d_cpa / LOS_SEPARATION_M)`` for a predicted conflict: flying on at
  their velocities the two come within ``d_cpa < LOS_SEPARATION_M`` in ``0 <= t_cpa <=
  CONFLICT_LOOKAHEAD_S`` (the state-based detection ``evaluation.separation`` counts; a pair in
  LoS is in conflict too).

Both depend only on the pair's distance and relative motion, so the two UAVs of a pair that
see each other pay the same (symmetric), and a collision's -50 is no longer the only traffic
signal: a conflict is paid from the moment it is predicted, up to 30 s before a collision. It
reads the pilot's own observation, so it needs a layout with radar slots (``radar``, ``route``).
Why and how large: ``docs/training.md``, "A pilot that keeps its separation".
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuam.airspace.radar import OBSTACLE_VALUES
from jaxuam.config import CONFLICT_LOOKAHEAD_S, LOS_SEPARATION_M, EnvParams
from jaxuam.layouts import ObsLayout


def has_uav_slots(layout: ObsLayout) -> bool:
    """Whether ``layout`` shows other UAVs in radar slots (the separation cost can read it)."""
    return any(ss.field == "obstacles" and ss.values == OBSTACLE_VALUES for ss in layout.sets)


def uav_neighbours(layout: ObsLayout, obs: jax.Array,
                   params: EnvParams) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(rel_pos_m, rel_vel_mps, is_uav)`` of the radar's obstacle slots of ``obs`` (..., size).

    Shapes (..., K, 2), (..., K, 2), (..., K); the frame is the observation's (distances and
    relative speeds do not depend on it).
    """
    (slots,) = [ss for ss in layout.sets if ss.field == "obstacles"]
    cut = layout.slices["obstacles"]
    v = obs[..., cut].reshape(obs.shape[:-1] + (slots.slots, len(OBSTACLE_VALUES)))
    col = {name: i for i, name in enumerate(OBSTACLE_VALUES)}
    ph, se = params.physics, params.sensing
    pos = v[..., [col["rel_x"], col["rel_y"]]] * (se.radar_range_m + ph.obstacle_safety_m)
    vel = v[..., [col["rel_vx"], col["rel_vy"]]] * (2.0 * ph.max_speed_mps)
    is_uav = (v[..., col["is_uav"]] > 0.5) & (v[..., col["present"]] > 0.5)
    return pos, vel, is_uav


def pair_costs(rel_pos_m: jax.Array, rel_vel_mps: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(los_depth, conflict_depth)`` of each neighbour, both in [0, 1] (see the module)."""
    d = jnp.linalg.norm(rel_pos_m, axis=-1)
    los = jnp.clip(1.0 - d / LOS_SEPARATION_M, 0.0, 1.0)
    vv = jnp.sum(rel_vel_mps * rel_vel_mps, axis=-1)
    t_cpa = jnp.clip(-jnp.sum(rel_pos_m * rel_vel_mps, axis=-1) / jnp.maximum(vv, 1e-6),
                     0.0, CONFLICT_LOOKAHEAD_S)
    d_cpa = jnp.linalg.norm(rel_pos_m + t_cpa[..., None] * rel_vel_mps, axis=-1)
    conflict = jnp.clip(1.0 - d_cpa / LOS_SEPARATION_M, 0.0, 1.0)
    return los, conflict


def separation_cost(layout: ObsLayout, obs: jax.Array, params: EnvParams, los_cost: float,
                    conflict_cost: float) -> jax.Array:
    """(...,) the cost (>= 0, reward units) of the UAVs whose observations are ``obs`` (..., size).

    The sum over the other UAVs in the radar's slots of ``los_cost x LoS depth + conflict_cost
    x conflict depth`` (``pair_costs``).
    """
    pos, vel, is_uav = uav_neighbours(layout, obs, params)
    los, conflict = pair_costs(pos, vel)
    return jnp.sum(jnp.where(is_uav, los_cost * los + conflict_cost * conflict, 0.0), axis=-1)
