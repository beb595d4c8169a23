"""What one airspace's episode did, step by step: the ``FlightLog`` of the rollout engine.

Per UAV: return, distance flown, flight time and collision kinds; per airspace: conflicts and
losses of separation (``jaxuam.evaluation.separation``) and whether a neighbour grid overflowed.
``take_uavs`` and ``put_uavs`` move a log to fewer UAV slots and back (``jaxuam.evaluation.compaction``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxuam.airspace import neighbours as nb
from jaxuam.airspace.sensing import obstacle_positions
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvLimits
from jaxuam.evaluation import separation
from jaxuam.evaluation.separation import PairLog, PartnerLog, empty_pairs, pair_step

PER_UAV = ("episode_return", "flown_m", "flight_steps", "collided_uav", "collided_obstacle")
"""The fields of ``FlightLog`` with a UAV axis."""


@struct.dataclass
class FlightLog:
    """What one airspace's episode did, per UAV (U,) unless noted.

    Attributes:
        episode_return: summed reward.
        flown_m: distance flown, metres.
        flight_steps: steps flown.
        collided_uav: its collision involved another UAV.
        collided_obstacle: its collision involved a static or dynamic obstacle.
        pairs: conflicts and losses of separation between UAVs (``jaxuam.evaluation.separation``).
        neighbour_overflow: () bool, a neighbour grid overflowed at some step of the episode
            (``jaxuam.airspace.neighbours``): its results may have missed a neighbour.
    """

    episode_return: jax.Array
    flown_m: jax.Array
    flight_steps: jax.Array
    collided_uav: jax.Array
    collided_obstacle: jax.Array
    pairs: PairLog | PartnerLog
    neighbour_overflow: jax.Array


def empty_log(n_uavs: int, limits: EnvLimits | None = None) -> FlightLog:
    """The log of one airspace before its first step (``limits``: its neighbour grids)."""
    zb = jnp.zeros((n_uavs,), bool)
    return FlightLog(
        episode_return=jnp.zeros((n_uavs,), jnp.float32), flown_m=jnp.zeros((n_uavs,), jnp.float32),
        flight_steps=jnp.zeros((n_uavs,), jnp.int32), collided_uav=zb, collided_obstacle=zb,
        pairs=empty_pairs(n_uavs, None if limits is None else limits.neighbours),
        neighbour_overflow=jnp.zeros((), bool),
    )


def update_log(log: FlightLog, before: AirspaceState, after: AirspaceState, reward: jax.Array,
               info: dict, limits: EnvLimits | None = None, far_grid: bool = True) -> FlightLog:
    """The log of one airspace after the step ``before -> after`` (``limits``: its grids).

    ``far_grid``: the controller may have read the far grid (``control.base.reads_far_grid``),
    so its overflow is checked too.
    """
    grid = None if limits is None else limits.neighbours
    extent = None if limits is None else limits.extent_m
    flying = before.flying
    pairs = pair_step(log.pairs, after.pos, after.vel, flying, extent, grid)
    overflow = log.neighbour_overflow | info["neighbour_overflow"]
    if grid is not None:  # the pair log's own grid, and the far grid of the controllers
        overflow = overflow | pairs.overflow
    if grid is not None and far_grid:
        pos, on = obstacle_positions(before)
        overflow = overflow | nb.overflowed(
            before.pos, pos, on, grid.far_m, limits.extent_m, grid.far_slots, flying)
    dx = after.pos[:, 0] - before.pos[:, 0]
    dy = after.pos[:, 1] - before.pos[:, 1]
    return FlightLog(
        episode_return=log.episode_return + reward,
        flown_m=log.flown_m + jnp.where(flying, jnp.sqrt(dx * dx + dy * dy), 0.0),
        flight_steps=log.flight_steps + flying.astype(jnp.int32),
        collided_uav=log.collided_uav | info["collided_uav"],
        collided_obstacle=log.collided_obstacle | info["collided_static"] | info["collided_dynamic"],
        pairs=pairs,
        neighbour_overflow=overflow,
    )


def take_uavs(log: FlightLog, idx: jax.Array, in_play: jax.Array) -> FlightLog:
    """The log of the UAV slots ``idx`` (u,) of one airspace (``separation.take_uavs``)."""
    return log.replace(pairs=separation.take_uavs(log.pairs, idx, in_play),
                       **{f: getattr(log, f)[idx] for f in PER_UAV})


def put_uavs(full: FlightLog, idx: jax.Array, small: FlightLog) -> FlightLog:
    """``small`` (``take_uavs(full, idx, ...)`` flown on) back in ``full``'s U slots."""
    return small.replace(pairs=separation.put_uavs(full.pairs, idx, small.pairs),
                         **{f: getattr(full, f).at[idx].set(getattr(small, f)) for f in PER_UAV})
