"""The smaller shapes a batch of episodes shrinks through as they end, and what each one keeps.

A rollout steps a batch of B airspaces of U UAV slots; a step costs the same whether a slot's UAV
flies or has ended. So the rollout engine (``jaxuam.evaluation.rollout``) runs through *stages*,
each a smaller (airspaces, UAV slots) shape: once the live airspaces, and the UAVs still in play
in each of them (flying or waiting to depart), fit the next stage, they are gathered into it,
the rest of the run is flown at that shape, and the results are put back in place.

* **Airspaces** are gathered live ones first (``live_first``): an airspace that has ended no
  longer steps.
* **UAV slots** are gathered per airspace, the UAVs in play first and in slot order
  (``in_play_first``). The slots left out hold UAVs that have ended for good, so they keep their
  state, log and memory as they are; their open pair events close when they are left out
  (``separation.take_uavs``). Each part of the carry moves through its own ``take_uavs`` /
  ``put_uavs`` (``airspace.state``, ``evaluation.flightlog``); a controller's memory has the UAV
  axis first in every leaf (``control.base``).

Each stage compiles another copy of the step, so the stages are few (``schedule``).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from jaxuam.config import EnvLimits

COMPACT_FACTORS = (2, 8)
"""The airspace stages of the sweep (classes of 32 slots or more) and the in-loop evaluation: a
batch shrinks to 1/2, then 1/8 of its airspaces once its live ones fit. More stages compile more
copies of the step; these two pay for themselves."""

UAV_COMPACT_FACTORS = (2, 4)
"""The UAV stages of the sweep: an airspace's slots shrink to 1/2, then 1/4, once the UAVs in play
of every live airspace fit. Over the 64-slot class of ``--n 1..64`` they cut each controller's
run time to 0.57-0.80 of the airspace stages' alone, for about 4 s more compile per controller
(``benchmarks/bench_compaction.py``)."""

SMALL_CLASS_FACTORS = ()
"""The sweep's airspace stages for a UAV class of fewer than ``UAV_COMPACT_MIN_SLOTS`` slots: none,
its step is cheap and every stage compiles another loop per controller. Measured on the default
sweep (classes of 4 and 20 slots, 6 controllers, this 2-core machine): stages (2, 8) -> (8,),
compile 114.0 -> 70.1 s, run 147.5 -> 155.5 s (commit 2a90858); (8,) -> none, quiet, fresh
caches, one run each, compile 106.9 -> 48.4 s, run 91.0 -> 114.0 s (issue 44: the first run is
what a newcomer meets); every cell byte-identical both times."""

UAV_COMPACT_MIN_SLOTS = 32
"""UAV classes of fewer slots are not compacted by the sweep: the step of a small class is mostly
its fixed cost, and each stage compiles another step (the default sweep's class of 20 keeps
its program)."""


@dataclass(frozen=True)
class Stage:
    """One shape of a compacted rollout: ``airspaces`` in the batch, ``uavs`` slots in each."""

    airspaces: int
    uavs: int


def schedule(n_airspaces: int, n_uavs: int, airspace_factors: tuple[int, ...] = (),
             uav_factors: tuple[int, ...] = ()) -> tuple[Stage, ...]:
    """The stages of a rollout of ``n_airspaces`` x ``n_uavs`` slots, the full shape first.

    The UAV stages (``ceil(U / f)`` slots, the whole batch) come first: when every UAV departs
    at the start, the UAVs in play thin out well before the last airspaces end. The airspace
    stages (``ceil(B / f)`` airspaces) follow at the narrowest UAV width. A stage that would not
    shrink is left out. A rollout moves to a stage only once it fits, in this order: an airspace
    that keeps many UAVs in play to the end (a map's departures) holds the later stages off.
    """
    stages = [Stage(n_airspaces, n_uavs)]
    for f in sorted(set(uav_factors)):
        width = -(-n_uavs // f)
        if width < stages[-1].uavs:
            stages.append(Stage(n_airspaces, width))
    for f in sorted(set(airspace_factors)):
        cap = -(-n_airspaces // f)
        if cap < stages[-1].airspaces:
            stages.append(Stage(cap, stages[-1].uavs))
    return tuple(stages)


def sweep_factors(limits: EnvLimits) -> tuple[int, ...]:
    """The airspace stages (``fly``'s ``compact``) the sweep flies a UAV class of ``limits`` in.

    ``COMPACT_FACTORS``, or ``SMALL_CLASS_FACTORS`` (none) below ``UAV_COMPACT_MIN_SLOTS`` slots.
    """
    return SMALL_CLASS_FACTORS if limits.max_uavs < UAV_COMPACT_MIN_SLOTS else COMPACT_FACTORS


def sweep_uav_factors(limits: EnvLimits) -> tuple[int, ...]:
    """The UAV stages (``fly``'s ``compact_uavs``) the sweep flies a UAV class of ``limits`` in.

    ``UAV_COMPACT_FACTORS`` from ``UAV_COMPACT_MIN_SLOTS`` slots; none on a map, whose UAVs
    depart through the episode.
    """
    if limits.scene is not None or limits.max_uavs < UAV_COMPACT_MIN_SLOTS:
        return ()
    return UAV_COMPACT_FACTORS


def fits(in_play: jax.Array, stage: Stage) -> jax.Array:
    """() bool: the airspaces with a UAV in play, and those UAVs, fit ``stage``.

    ``in_play`` (B, U): each airspace's UAVs flying or waiting to depart.
    """
    n_in = jnp.sum(in_play, axis=-1, dtype=jnp.int32)
    n_live = jnp.sum(n_in > 0, dtype=jnp.int32)
    return (n_live <= stage.airspaces) & (jnp.max(n_in, initial=0) <= stage.uavs)


def live_first(live: jax.Array, cap: int) -> jax.Array:
    """(cap,) airspace indices: the live ones (``live`` (B,)) first, in batch order."""
    return jnp.argsort(~live, stable=True)[:cap]


def in_play_first(in_play: jax.Array, width: int) -> jax.Array:
    """(width,) UAV slots of one airspace: those in play (``in_play`` (U,)) first, in slot order."""
    return jnp.argsort(~in_play, stable=True)[:width].astype(jnp.int32)


def take_rows(tree, idx: jax.Array):
    """Every leaf of ``tree`` at the rows ``idx`` of its first axis."""
    return jax.tree_util.tree_map(lambda x: x[idx], tree)


def put_rows(full, idx: jax.Array, small):
    """``full`` with the rows ``idx`` of every leaf's first axis set from ``small``."""
    return jax.tree_util.tree_map(lambda x, y: x.at[idx].set(y), full, small)
