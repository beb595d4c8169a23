"""Separation between UAVs, as air traffic management counts it: conflicts, losses, severity.

Per pair of flying UAVs, after every step:

* a **conflict** is a predicted loss of separation: flying on at their current velocities, the
  two come closer than ``LOS_SEPARATION_M`` within ``CONFLICT_LOOKAHEAD_S`` (state-based
  detection, as BlueSky's; a pair already in a loss of separation is in conflict too);
* a **loss of separation** (LoS) is a distance below ``LOS_SEPARATION_M`` now;
* the **severity** of a LoS event is its deepest intrusion, ``1 - d_min / LOS_SEPARATION_M``
  (0 at the edge of the protected zone, 1 at a zero distance).

Each is counted once per pair-event: a pair that stays in conflict (or in LoS) for many steps
counts once, and again only after it has left and come back. Pairs are the upper triangle of
(U, U) arrays, so memory grows as U^2 (4 MB of pair state per 1000-UAV airspace).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxuam.config import CONFLICT_LOOKAHEAD_S, LOS_SEPARATION_M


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


def empty_pairs(n_uavs: int) -> PairLog:
    """The pair log of one airspace before its first step."""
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


def pair_step(log: PairLog, pos: jax.Array, vel: jax.Array, flying: jax.Array) -> PairLog:
    """The pair log after a step.

    ``pos`` (U, 2) m and ``vel`` (U, 2) m/s after the step; ``flying`` (U,) the UAVs that flew it.
    """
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


def total_severity(log: PairLog) -> jax.Array:
    """() summed severity of every LoS event, the ones still open included."""
    return log.severity_sum + jnp.sum(jnp.where(log.in_los, log.los_depth, 0.0))
