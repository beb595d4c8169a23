"""Separation between UAVs, as air traffic management counts it: conflicts, losses, severity.

Per pair of flying UAVs, after every step:

* a **conflict** is a predicted loss of separation: flying on at their current velocities, the
  two come closer than ``LOS_SEPARATION_M`` within ``CONFLICT_LOOKAHEAD_S`` (state-based
  detection, as BlueSky's; a pair already in a loss of separation is in conflict too);
* a **loss of separation** (LoS) is a distance below ``LOS_SEPARATION_M`` now;
* the **severity** of a LoS event is its deepest intrusion, ``1 - d_min / LOS_SEPARATION_M``
  (0 at the edge of the protected zone, 1 at a zero distance).

Each is counted once per pair-event: a pair that stays in conflict (or in LoS) for many steps
counts once, and again only after it has left and come back. With dense pairs (``PairLog``) the
pairs are the upper triangle of (U, U) arrays, so memory grows as U^2 (4 MB of pair state per
1000-UAV airspace). With neighbour grids (``PartnerLog``) the pairs are each UAV's candidates in
a grid of UAVs whose cell is at least ``conflict_reach_m``; the last step's conflicts and losses
are recomputed from its positions and velocities, and each UAV keeps only its open LoS events
(at most ``los_slots``): the same pair-events, counted the same way, in O(U) memory.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxuam.airspace import neighbours as nb
from jaxuam.config import CONFLICT_LOOKAHEAD_S, LOS_SEPARATION_M, NeighbourLimits


@struct.dataclass
class PairLog:
    """Separation bookkeeping of one airspace.

    Attributes:
        in_conflict: (U, U) bool, pairs (upper triangle) in conflict after the last step.
        in_los: (U, U) bool, pairs in loss of separation after the last step.
        los_depth: (U, U) float32, deepest intrusion so far of each open LoS event (else 0).
        conflicts: () int32, conflict pair-events.
        los_events: () int32, LoS pair-events.
        severity_sum: () float32, summed severity of the LoS events that have closed.
        severity_max: () float32, the worst severity of any LoS event so far (open ones too).
    """

    in_conflict: jax.Array
    in_los: jax.Array
    los_depth: jax.Array
    conflicts: jax.Array
    los_events: jax.Array
    severity_sum: jax.Array
    severity_max: jax.Array


@struct.dataclass
class PartnerLog:
    """Separation bookkeeping of one airspace with neighbour grids, L = ``los_slots``.

    Whether a pair was in conflict (or in LoS) after the last step is a function of that step's
    positions and velocities, so they are kept (``last_*``) and the test is recomputed for this
    step's candidate pairs: no (U, U) state. Only the depth of an open LoS event needs memory.

    Attributes:
        last_pos, last_vel: (U, 2) positions (m) and velocities (m/s) after the last step.
        last_flying: (U,) bool, the UAVs that flew the last step (none before the first).
        partner: (U, L) int32, the UAVs after each UAV (in slot order) it is in LoS with after
            the last step, ascending; U in unused slots.
        los_depth: (U, L) float32, the deepest intrusion so far of each of those LoS events.
        conflicts, los_events, severity_sum, severity_max: as ``PairLog``'s.
        overflow: () bool, a UAV was in LoS with more than L UAVs after it, or a strip of the
            grid held more than its slots: counts may then miss pair-events.
    """

    last_pos: jax.Array
    last_vel: jax.Array
    last_flying: jax.Array
    partner: jax.Array
    los_depth: jax.Array
    conflicts: jax.Array
    los_events: jax.Array
    severity_sum: jax.Array
    severity_max: jax.Array
    overflow: jax.Array

    @property
    def in_los(self) -> jax.Array:
        """(..., U, L) bool: the slots that hold an open LoS event (unused slots hold U)."""
        return self.partner < self.partner.shape[-2]


def conflict_reach_m(max_speed_mps: float) -> float:
    """How near a pair must be now to be in conflict within the look-ahead, metres.

    Two UAVs close at most at twice ``max_speed_mps``.
    """
    return LOS_SEPARATION_M + 2.0 * max_speed_mps * CONFLICT_LOOKAHEAD_S


def empty_pairs(n_uavs: int, neighbours: NeighbourLimits | None = None) -> PairLog | PartnerLog:
    """The pair log of one airspace before its first step (``PartnerLog`` with neighbours)."""
    if neighbours is not None:
        n, slots = n_uavs, neighbours.los_slots
        zero2 = jnp.zeros((n, 2), jnp.float32)
        return PartnerLog(
            last_pos=zero2, last_vel=zero2, last_flying=jnp.zeros((n,), bool),
            partner=jnp.full((n, slots), n, jnp.int32),
            los_depth=jnp.zeros((n, slots), jnp.float32), conflicts=jnp.zeros((), jnp.int32),
            los_events=jnp.zeros((), jnp.int32), severity_sum=jnp.zeros((), jnp.float32),
            severity_max=jnp.zeros((), jnp.float32), overflow=jnp.zeros((), bool))
    zb = jnp.zeros((n_uavs, n_uavs), bool)
    return PairLog(
        in_conflict=zb, in_los=zb, los_depth=jnp.zeros((n_uavs, n_uavs), jnp.float32),
        conflicts=jnp.zeros((), jnp.int32), los_events=jnp.zeros((), jnp.int32),
        severity_sum=jnp.zeros((), jnp.float32), severity_max=jnp.zeros((), jnp.float32),
    )


def _pairwise(pos: jax.Array, vel: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(U, U) squared distances now, and at the closest approach within the look-ahead (m^2).

    From positions (m) and velocities (m/s), each pair flying on straight.
    """
    rx = pos[None, :, 0] - pos[:, None, 0]
    ry = pos[None, :, 1] - pos[:, None, 1]
    vx = vel[None, :, 0] - vel[:, None, 0]
    vy = vel[None, :, 1] - vel[:, None, 1]
    v2 = vx * vx + vy * vy
    t_cpa = jnp.clip(-(rx * vx + ry * vy) / jnp.maximum(v2, 1e-9), 0.0, CONFLICT_LOOKAHEAD_S)
    cx, cy = rx + vx * t_cpa, ry + vy * t_cpa
    return rx * rx + ry * ry, cx * cx + cy * cy


def pair_step(log: PairLog | PartnerLog, pos: jax.Array, vel: jax.Array, flying: jax.Array,
              extent_m: tuple[float, float] | None = None,
              neighbours: NeighbourLimits | None = None) -> PairLog | PartnerLog:
    """The pair log after a step.

    ``pos`` (U, 2) m and ``vel`` (U, 2) m/s after the step; ``flying`` (U,) the UAVs that flew it;
    a ``PartnerLog`` needs the airspace's ``extent_m`` and its ``neighbours``.
    """
    if isinstance(log, PartnerLog):
        return _partner_step(log, pos, vel, flying, extent_m, neighbours)
    n = pos.shape[0]
    d2, cpa2 = _pairwise(pos, vel)
    pair = flying[:, None] & flying[None, :] & jnp.triu(jnp.ones((n, n), bool), k=1)
    s2 = LOS_SEPARATION_M**2
    los = (d2 < s2) & pair
    conflict = ((cpa2 < s2) | los) & pair
    depth_now = jnp.where(los, 1.0 - jnp.sqrt(d2) / LOS_SEPARATION_M, 0.0)
    depth = jnp.where(los, jnp.maximum(jnp.where(log.in_los, log.los_depth, 0.0), depth_now), 0.0)
    closed = log.in_los & ~los
    return PairLog(
        in_conflict=conflict, in_los=los, los_depth=depth.astype(jnp.float32),
        conflicts=log.conflicts + jnp.sum(conflict & ~log.in_conflict, dtype=jnp.int32),
        los_events=log.los_events + jnp.sum(los & ~log.in_los, dtype=jnp.int32),
        severity_sum=log.severity_sum + jnp.sum(jnp.where(closed, log.los_depth, 0.0)),
        severity_max=jnp.maximum(log.severity_max, jnp.max(depth, initial=0.0)),
    )


def _events_among(pos, vel, flying, cand: nb.Candidates, pair: jax.Array,
                  ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(conflict, los, d2) of each UAV with its candidates (U, K), ``_pairwise``'s arithmetic.

    ``pos`` (m), ``vel`` (m/s) and ``flying`` of every UAV at one step; ``pair`` (U, K): the
    candidate is real and after the UAV in slot order. (Separate gathers fuse into the
    arithmetic on XLA's CPU backend; one packed gather measured 2-3x slower here.)
    """
    p, v = nb.take(pos, cand), nb.take(vel, cand)
    rx, ry = p[..., 0] - pos[:, None, 0], p[..., 1] - pos[:, None, 1]
    vx, vy = v[..., 0] - vel[:, None, 0], v[..., 1] - vel[:, None, 1]
    v2 = vx * vx + vy * vy
    t_cpa = jnp.clip(-(rx * vx + ry * vy) / jnp.maximum(v2, 1e-9), 0.0, CONFLICT_LOOKAHEAD_S)
    cx, cy = rx + vx * t_cpa, ry + vy * t_cpa
    d2, cpa2 = rx * rx + ry * ry, cx * cx + cy * cy
    pair = pair & flying[:, None] & nb.take(flying, cand)
    s2 = LOS_SEPARATION_M**2
    los = (d2 < s2) & pair
    return ((cpa2 < s2) | los) & pair, los, d2


def _partner_step(log: PartnerLog, pos, vel, flying, extent_m,
                  neighbours: NeighbourLimits) -> PartnerLog:
    """``pair_step`` of a ``PartnerLog``: the same events, the last step's state recomputed."""
    n, slots = pos.shape[0], neighbours.los_slots
    cand = nb.candidates(pos, pos, flying, neighbours.conflict_m, extent_m,
                         neighbours.conflict_slots, flying)
    after = cand.real & (cand.idx > jnp.arange(n)[:, None])
    conflict, los, d2 = _events_among(pos, vel, flying, cand, after)
    was_conflict, was_los, _ = _events_among(log.last_pos, log.last_vel, log.last_flying, cand,
                                             after)
    # Each UAV's LoS partners, lowest index first, in its L slots (float keys: XLA's CPU top_k is
    # ~20x slower on integers; slot indices < 2^24 are exact in float32).
    key = jnp.where(los, cand.idx, n).astype(jnp.float32)
    if key.shape[1] < slots:
        key = jnp.pad(key, ((0, 0), (0, slots - key.shape[1])), constant_values=n)
        d2 = jnp.pad(d2, ((0, 0), (0, slots - d2.shape[1])))
    neg, at = jax.lax.top_k(-key, slots)
    partner = (-neg).astype(jnp.int32)
    now_los = partner < n
    dist = jnp.sqrt(jnp.take_along_axis(d2, at, axis=1))
    same = (partner[:, :, None] == log.partner[:, None, :]) & now_los[:, :, None]  # (U, L, L)
    old_depth = jnp.max(jnp.where(same, log.los_depth[:, None, :], 0.0), axis=-1)
    depth_now = jnp.where(now_los, 1.0 - dist / LOS_SEPARATION_M, 0.0)
    depth = jnp.where(now_los, jnp.maximum(old_depth, depth_now), 0.0)
    closed = log.in_los & ~jnp.any(same, axis=1)  # an open event whose pair is not in LoS now
    overflow = cand.overflow | jnp.any(jnp.sum(los, axis=1) > slots)
    return PartnerLog(
        last_pos=pos, last_vel=vel, last_flying=flying, partner=partner,
        los_depth=depth.astype(jnp.float32),
        conflicts=log.conflicts + jnp.sum(conflict & ~was_conflict, dtype=jnp.int32),
        los_events=log.los_events + jnp.sum(los & ~was_los, dtype=jnp.int32),
        severity_sum=log.severity_sum + jnp.sum(jnp.where(closed, log.los_depth, 0.0)),
        severity_max=jnp.maximum(log.severity_max, jnp.max(depth, initial=0.0)),
        overflow=log.overflow | overflow,
    )


def total_severity(log: PairLog | PartnerLog) -> jax.Array:
    """() summed severity of every LoS event, the ones still open included."""
    return log.severity_sum + jnp.sum(jnp.where(log.in_los, log.los_depth, 0.0))


def take_uavs(log: PairLog | PartnerLog, idx: jax.Array, in_play: jax.Array,
              ) -> PairLog | PartnerLog:
    """The pair log of the UAV slots ``idx`` (u,) of one airspace, in that order.

    ``in_play`` (U,): the UAVs that may still fly. ``idx`` holds every one of them, first and in
    slot order (``compaction.in_play_first``), so the pairs keep their slot order. An open event
    of a UAV that will not fly again closes now, as it would at the next step.
    """
    if isinstance(log, PartnerLog):
        return _take_partners(log, idx, in_play)
    both = in_play[:, None] & in_play[None, :]
    closed = log.in_los & ~both
    block = (idx[:, None], idx[None, :])
    return log.replace(
        in_conflict=(log.in_conflict & both)[block], in_los=(log.in_los & both)[block],
        los_depth=jnp.where(both, log.los_depth, 0.0)[block],
        severity_sum=log.severity_sum + jnp.sum(jnp.where(closed, log.los_depth, 0.0)))


def _take_partners(log: PartnerLog, idx: jax.Array, in_play: jax.Array) -> PartnerLog:
    """``take_uavs`` of a ``PartnerLog``: its partners renumbered to the new slots."""
    n, u = log.partner.shape[0], idx.shape[0]
    open_ = log.in_los & in_play[:, None] & jnp.take(in_play, log.partner, mode="fill",
                                                     fill_value=False)
    closed = log.in_los & ~open_
    new_slot = jnp.full((n + 1,), u, jnp.int32).at[idx].set(jnp.arange(u, dtype=jnp.int32))
    partner = jnp.where(open_, new_slot[log.partner], u)
    return log.replace(
        last_pos=log.last_pos[idx], last_vel=log.last_vel[idx], last_flying=log.last_flying[idx],
        partner=partner[idx], los_depth=jnp.where(open_, log.los_depth, 0.0)[idx],
        severity_sum=log.severity_sum + jnp.sum(jnp.where(closed, log.los_depth, 0.0)))


def put_uavs(full: PairLog | PartnerLog, idx: jax.Array, small: PairLog | PartnerLog,
             ) -> PairLog | PartnerLog:
    """``small`` (``take_uavs(full, idx, ...)`` stepped on) back in ``full``'s U slots.

    Every pair event of a slot not in ``idx`` was closed by ``take_uavs``.
    """
    if isinstance(full, PartnerLog):
        n = full.partner.shape[0]
        old_slot = jnp.append(idx, n).astype(jnp.int32)  # small's unused slot -> full's
        return small.replace(  # the slots left out hold no open LoS event
            last_pos=full.last_pos.at[idx].set(small.last_pos),
            last_vel=full.last_vel.at[idx].set(small.last_vel),
            last_flying=full.last_flying.at[idx].set(small.last_flying),
            partner=jnp.full_like(full.partner, n).at[idx].set(old_slot[small.partner]),
            los_depth=jnp.zeros_like(full.los_depth).at[idx].set(small.los_depth))
    block = (idx[:, None], idx[None, :])
    return small.replace(**{
        f: jnp.zeros_like(getattr(full, f)).at[block].set(getattr(small, f))
        for f in ("in_conflict", "in_los", "los_depth")})
