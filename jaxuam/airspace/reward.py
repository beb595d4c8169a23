"""The paper's two reward compositions: Eq. 5 (no obstacles) and Eq. 8 (obstacles and PPZs).

The destination term is the distance term (Eq. 6), the dot-product term (Eq. 7) or, beyond the
paper, the progress term (the distance gained toward the destination, in units of the longest
possible step) or the route term (a time cost per step; the trainer adds the potential of the
planner's route, ``jaxuam.training.shaping``), chosen by ``RewardParams.kind``. Eq. 8 adds the
collision and PPZ-entry penalties (R3, R4) and the dot-product terms that penalise moving toward
the nearest obstacle (R6) and PPZ (R7). Without obstacles and PPZs, R3, R4, R6 and R7 are zero
and Eq. 8 equals Eq. 5, so the environment always uses Eq. 8. Constants and the reasoning for
their values are in ``config.RewardParams``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuam.airspace.events import Events
from jaxuam.airspace.geometry import dot as vdot
from jaxuam.airspace.geometry import norm, unit
from jaxuam.airspace.sensing import Sensed
from jaxuam.config import REWARD_KINDS, RewardParams


def dot_term(e_dest: jax.Array, e_move: jax.Array, rp: RewardParams) -> jax.Array:
    """Eq. 7: ``alpha dot - beta`` if ``dot > threshold`` else ``gamma dot - beta``.

    ``dot = e_F . e_d``: unit vector to the destination (start of step) times unit displacement.
    A UAV that does not move has ``e_d = 0``, so ``dot = 0`` and the term is ``-beta``.
    """
    dot = vdot(e_dest, e_move)
    return jnp.where(dot > rp.dot_threshold, rp.dot_alpha * dot, rp.dot_gamma * dot) - rp.dot_beta


def distance_term(dist_to_dest_m: jax.Array, rp: RewardParams) -> jax.Array:
    """Eq. 6: ``beta exp(-alpha D_F) - beta`` with ``D_F`` the distance to the destination (m)."""
    return rp.dist_beta * jnp.exp(-rp.dist_alpha_per_m * dist_to_dest_m) - rp.dist_beta


def progress_term(dist0_m: jax.Array, dist1_m: jax.Array, max_step_m: jax.Array,
                  rp: RewardParams) -> jax.Array:
    """Beyond the paper: ``(D_F before - D_F after) / max_step - beta``.

    ``max_step_m`` is the longest step (maximum speed times the time step, m): a step at full speed
    straight at the destination earns ``1 - beta``. The sum over a flight telescopes to the trip
    length in steps, so a detour costs what it lengthens the flight and flying slower earns less per
    step; Eq. 7 pays a well-aimed step the same at any speed.
    """
    return (dist0_m - dist1_m) / max_step_m - rp.progress_beta


def destination_term(pos0: jax.Array, pos1: jax.Array, e_move: jax.Array, dest: jax.Array,
                     max_step_m: jax.Array, rp: RewardParams) -> jax.Array:
    """The destination term of Eq. 5 / R5 of Eq. 8, per UAV: Eq. 7, Eq. 6 or progress by ``rp.kind``.

    ``pos0`` / ``pos1`` are the positions before / after the step (m), ``e_move`` the unit
    displacement of the step, ``max_step_m`` the longest possible step (m).
    """
    dist0, dist1 = norm(dest - pos0), norm(dest - pos1)
    dot = dot_term(unit(dest - pos0), e_move, rp)
    dist = distance_term(dist1, rp)
    progress = progress_term(dist0, dist1, max_step_m, rp)
    route = jnp.full_like(dot, -rp.route_time_cost)
    return jnp.select([rp.kind == REWARD_KINDS["dot"], rp.kind == REWARD_KINDS["distance"],
                       rp.kind == REWARD_KINDS["route"]], [dot, dist, route], progress)


def reward_eq5(events: Events, dest_term: jax.Array, rp: RewardParams) -> jax.Array:
    """Eq. 5: ``T_reach R1 + T_exit R2 + R3_t`` (R3_t is the destination term)."""
    return events.arrived * rp.r_arrive + events.exited * rp.r_exit + dest_term


def reward_eq8(events: Events, dest_term: jax.Array, sensed: Sensed, e_move: jax.Array,
               rp: RewardParams) -> jax.Array:
    """Eq. 8: Eq. 5 plus ``T_collision R3 + T_PPZ R4 + R6 + R7`` (R6, R7: not for the route term).

    R6 / R7 = ``-w closeness max(e_toward . e_d, 0)``: negative when moving toward the nearest
    obstacle / PPZ, zero when moving away, scaled by how close it is (``sensed`` after the move).
    """
    toward_obstacle = jnp.maximum(vdot(sensed.toward_obstacle, e_move), 0.0)
    paid = jnp.where(rp.kind == REWARD_KINDS["route"], 0.0, 1.0)  # route: its potential instead
    r6 = -paid * rp.w_obstacle * sensed.obstacle_closeness * toward_obstacle
    r7 = -paid * rp.w_ppz * sensed.ppz_closeness * jnp.maximum(vdot(sensed.toward_ppz, e_move), 0.0)
    return (
        reward_eq5(events, dest_term, rp)
        + events.collided * rp.r_collide
        + events.entered_ppz * rp.r_ppz
        + r6
        + r7
    )
