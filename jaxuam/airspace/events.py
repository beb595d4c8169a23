"""Per-UAV events of one step: collision, PPZ entry, exit, arrival and time-out; first event wins.

All distance checks are swept: each body moves in a straight line during the step and the check
uses the separation at closest approach (``geometry.closest_approach``), so a UAV at 70 m/s cannot
tunnel through a 50 m safety zone or skip over its 100 m arrival circle between samples.

* collision: closest approach < a static obstacle's radius (``static_radius_m``) or
  ``obstacle_safety_m`` to an active dynamic obstacle, or to another UAV flying at the start of
  the step (both UAVs of such a pair collide);
* PPZ entry: closest approach < its radius (``ppz_radius_m``) to an active PPZ centre;
* exit: the end-of-step position is outside ``[0, width] x [0, height]`` (``extent_m``);
* arrival: closest approach < ``arrival_radius_m`` to the destination;
* time-out: the step count reaches ``max_steps`` (a truncation, not a termination); a UAV still
  waiting to depart (``WAITING``, on a map) or holding to land (``HOLDING``) then ends
  ``TIMED_OUT`` too, with no event.

A dynamic obstacle that turns back during the step is checked on both legs: start -> path end and
path end -> end position, each against the matching part of the UAV's step.

When several happen in the same step, the first in that list (safety first) decides the status.
A UAV that is not flying at the start of the step has no events: ended UAVs are frozen and are no
longer obstacles to others.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxuam.airspace import neighbours as nb
from jaxuam.airspace.geometry import closest_approach, closest_approach_sq
from jaxuam.airspace.state import (
    ARRIVED,
    COLLIDED,
    ENTERED_PPZ,
    EXITED,
    FLYING,
    HOLDING,
    TIMED_OUT,
    WAITING,
)
from jaxuam.config import EnvParams, NeighbourLimits


@struct.dataclass
class Events:
    """Events of one step, per UAV (U,), each only for UAVs flying at the start of the step.

    ``collided_*`` split a collision by what was hit; ``status`` is the status after the step.
    ``min_uav_separation_m`` is the closest approach to any other flying UAV (inf if none).
    ``overflow`` (scalar): a neighbour grid's strip held more entities than its slots.
    """

    arrived: jax.Array
    collided: jax.Array
    collided_static: jax.Array
    collided_dynamic: jax.Array
    collided_uav: jax.Array
    entered_ppz: jax.Array
    exited: jax.Array
    timed_out: jax.Array
    status: jax.Array
    min_uav_separation_m: jax.Array
    overflow: jax.Array


def _any_within(rel0: jax.Array, rel1: jax.Array, mask: jax.Array, radius: jax.Array) -> jax.Array:
    """(U,) whether any masked entity comes within ``radius``; rel* are (U, K, 2)."""
    return jnp.any((closest_approach_sq(rel0, rel1) < radius * radius) & mask, axis=-1)


def detect(
    status: jax.Array,
    pos0: jax.Array,
    pos1: jax.Array,
    dest: jax.Array,
    static_pos: jax.Array,
    static_active: jax.Array,
    static_radius_m: jax.Array,
    dyn_pos0: jax.Array,
    dyn_turn_pos: jax.Array,
    dyn_turn_frac: jax.Array,
    dyn_pos1: jax.Array,
    dyn_active: jax.Array,
    ppz_pos: jax.Array,
    ppz_active: jax.Array,
    ppz_radius_m: jax.Array,
    time1: jax.Array,
    extent_m: tuple[float, float],
    params: EnvParams,
    neighbours: NeighbourLimits | None = None,
) -> Events:
    """Detect this step's events and the resulting status.

    Args:
        status: (U,) status at the start of the step.
        pos0, pos1: (U, 2) UAV positions at the start and the end of the step (m).
        dest: (U, 2) destinations (m).
        static_pos, static_active, static_radius_m: static obstacles (S, 2), mask (S,) and
            safety radii (S,) m.
        dyn_pos0, dyn_pos1, dyn_active: dynamic obstacles at the start / end (D, 2), mask (D,).
        dyn_turn_pos, dyn_turn_frac: where (D, 2) and at what fraction of the step (D,) each
            dynamic obstacle turned back (``dyn_pos1`` and 1 when it did not).
        ppz_pos, ppz_active, ppz_radius_m: PPZ centres (P, 2), mask (P,) and safety radii (P,) m.
        time1: step count after this step.
        extent_m: (east, north) extent of the airspace (m).
        params: the model's numbers.
        neighbours: the neighbour grids (``EnvLimits.neighbours``): obstacles and UAVs are then
            checked among each UAV's near-grid candidates (``_near_hits``), with the same
            results; ``min_uav_separation_m`` is then inf beyond the near grid's cell.
    """
    ph = params.physics
    flying = status == FLYING
    n = pos0.shape[0]
    safety = ph.obstacle_safety_m
    hits = _near_hits if neighbours is not None else _dense_hits
    hit_static, hit_dyn, min_sep, overflow = hits(
        pos0, pos1, flying, static_pos, static_active, static_radius_m, dyn_pos0, dyn_turn_pos,
        dyn_turn_frac, dyn_pos1, dyn_active, safety, extent_m, neighbours)
    hit_uav = min_sep < safety
    ppz = _any_within(
        ppz_pos[None] - pos0[:, None], ppz_pos[None] - pos1[:, None], ppz_active[None],
        ppz_radius_m[None],
    )
    x1, y1 = pos1[..., 0], pos1[..., 1]
    out = (x1 < 0.0) | (x1 > extent_m[0]) | (y1 < 0.0) | (y1 > extent_m[1])
    arrived = closest_approach(dest - pos0, dest - pos1) < ph.arrival_radius_m
    timed_out = jnp.broadcast_to(time1 >= ph.max_steps, (n,))
    return _first_event(status, flying, hit_static, hit_dyn, hit_uav, ppz, out, arrived, timed_out,
                        min_sep).replace(overflow=overflow)


def _dynamic_hits(pos0, pos1, dyn_pos0, dyn_turn_pos, dyn_turn_frac, dyn_pos1, dyn_active,
                  safety) -> jax.Array:
    """(U,) whether a UAV came within ``safety`` of an active dynamic obstacle during the step.

    Two legs: [0, turn] and [turn, 1] of the step; the UAV's position at the turn is linear.
    """
    pos_turn = pos0[:, None] + dyn_turn_frac[None, :, None] * (pos1 - pos0)[:, None]  # (U, D, 2)
    rel_turn = dyn_turn_pos[None] - pos_turn
    return _any_within(dyn_pos0[None] - pos0[:, None], rel_turn, dyn_active[None], safety) | (
        _any_within(rel_turn, dyn_pos1[None] - pos1[:, None], dyn_active[None], safety)
    )


def _min_uav_separation(pos0: jax.Array, pos1: jax.Array, flying: jax.Array) -> jax.Array:
    """(U,) closest approach to another UAV flying at the start of the step, m (inf if none)."""
    n = pos0.shape[0]
    pair_sq = closest_approach_sq(pos0[None] - pos0[:, None], pos1[None] - pos1[:, None])  # (U, U)
    pair_on = flying[None, :] & flying[:, None] & ~jnp.eye(n, dtype=bool)
    return jnp.sqrt(jnp.min(jnp.where(pair_on, pair_sq, jnp.inf), axis=-1, initial=jnp.inf))


def _dense_hits(pos0, pos1, flying, static_pos, static_active, static_radius_m, dyn_pos0,
                dyn_turn_pos, dyn_turn_frac, dyn_pos1, dyn_active, safety, extent_m,
                neighbours: None) -> tuple[jax.Array, ...]:
    """``(hit_static, hit_dyn, min_sep, overflow)`` of ``detect``: every UAV against everything."""
    del extent_m, neighbours
    hit_static = _any_within(
        static_pos[None] - pos0[:, None], static_pos[None] - pos1[:, None],
        static_active[None], static_radius_m[None],
    )
    hit_dyn = _dynamic_hits(pos0, pos1, dyn_pos0, dyn_turn_pos, dyn_turn_frac, dyn_pos1,
                            dyn_active, safety)
    return hit_static, hit_dyn, _min_uav_separation(pos0, pos1, flying), jnp.zeros((), bool)


def _near_hits(pos0, pos1, flying, static_pos, static_active, static_radius_m, dyn_pos0,
               dyn_turn_pos, dyn_turn_frac, dyn_pos1, dyn_active, safety, extent_m,
               neighbours: NeighbourLimits) -> tuple[jax.Array, ...]:
    """``(hit_static, hit_dyn, min_sep, overflow)`` of ``detect`` among near-grid candidates.

    The grid holds static obstacles, dynamic obstacles and flying UAVs at the start of the step
    (in that index order). Each kind is checked with the dense path's own arithmetic
    (a static obstacle start to end, a dynamic one on both legs, a UAV pair start to end), so
    the results are the same wherever the grid's cell (at least the 50 m zone plus two steps at
    full speed) does not overflow.
    """
    n_s, n_d, n = static_pos.shape[0], dyn_pos0.shape[0], pos0.shape[0]
    start = jnp.concatenate([static_pos, dyn_pos0, pos0])
    ent_on = jnp.concatenate([static_active, dyn_active, flying], axis=0)
    cand = nb.candidates(pos0, start, ent_on, neighbours.near_m, extent_m,
                         neighbours.near_slots, flying)
    # Each entity's start, turn and end positions (m), turn fraction and radius (m), gathered
    # one by one (separate gathers fuse into the arithmetic on XLA's CPU backend).
    turn = nb.take(jnp.concatenate([static_pos, dyn_turn_pos, pos1]), cand)
    end = nb.take(jnp.concatenate([static_pos, dyn_pos1, pos1]), cand)
    frac = nb.take(jnp.concatenate([jnp.ones((n_s,)), dyn_turn_frac, jnp.ones((n,))]), cand)
    radius = nb.take(jnp.concatenate([static_radius_m, jnp.full((n_d + n,), safety)]), cand)
    start = nb.take(start, cand)
    is_dyn = (cand.idx >= n_s) & (cand.idx < n_s + n_d)
    is_uav = cand.idx >= n_s + n_d
    p0, p1 = pos0[:, None], pos1[:, None]
    rel_turn = turn - (p0 + frac[..., None] * (p1 - p0))
    rel_end = end - p1
    # Static and UAV: start to end; dynamic: start to turn, then turn to end.
    first = closest_approach_sq(start - p0, jnp.where(is_dyn[..., None], rel_turn, rel_end))
    second = closest_approach_sq(rel_turn, rel_end)
    r2 = radius * radius
    hit = cand.real & (first < r2)
    hit_static = jnp.any(hit & (cand.idx < n_s), axis=-1)
    hit_dyn = jnp.any((hit | (cand.real & (second < r2))) & is_dyn, axis=-1)
    other = cand.real & is_uav & (cand.idx != (n_s + n_d + jnp.arange(n))[:, None])
    min_sep = jnp.sqrt(jnp.min(jnp.where(other, first, jnp.inf), axis=-1, initial=jnp.inf))
    return hit_static, hit_dyn, min_sep, cand.overflow


def _first_event(status, flying, hit_static, hit_dyn, hit_uav, ppz, out, arrived, timed_out_at,
                 min_sep) -> Events:
    """The first event of each flying UAV decides (collision > PPZ > exit > arrival > time-out)."""
    collided = flying & (hit_static | hit_dyn | hit_uav)
    ppz = flying & ~collided & ppz
    out = flying & ~collided & ~ppz & out
    arrived = flying & ~collided & ~ppz & ~out & arrived
    timed_out = flying & ~collided & ~ppz & ~out & ~arrived & timed_out_at
    never_left = ((status == WAITING) | (status == HOLDING)) & timed_out_at
    new_status = jnp.select(
        [collided, ppz, out, arrived, timed_out | never_left],
        [COLLIDED, ENTERED_PPZ, EXITED, ARRIVED, TIMED_OUT],
        default=status,
    ).astype(jnp.int32)
    return Events(
        arrived=arrived,
        collided=collided,
        collided_static=collided & hit_static,
        collided_dynamic=collided & hit_dyn,
        collided_uav=collided & hit_uav,
        entered_ppz=ppz,
        exited=out,
        timed_out=timed_out,
        status=new_status,
        min_uav_separation_m=jnp.where(flying, min_sep, jnp.inf),
        overflow=jnp.zeros((), bool),
    )
