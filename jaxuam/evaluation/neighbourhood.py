"""Which pair path an airspace flies, dense or neighbour grids, and how large the grids are.

Every pair computation reaches a bounded distance (the reaches below, from the model's numbers),
so a grid whose cell is at least that reach gives the dense path's results
(``jaxuam.airspace.neighbours``). The grids pay once each UAV's candidates are fewer than the
entities a dense pair check touches: ``pick_neighbours`` turns them on for airspaces of at least
``NEIGHBOURS_MIN_UAVS`` UAV slots whose far-grid candidates are at most ``NEIGHBOURS_MAX_SHARE``
of the entities (both measured with ``benchmarks/bench_scaling.py``, ``docs/benchmarks.md``,
"Scaling with N").

Slots per strip are sized from the mean density of entities with a margin for clustering
(``_slots``), and on a map from its densest strip of its own obstacles
(``densest_fixed_strip``); a run whose grid overflowed anyway is flown again with
``OVERFLOW_FACTOR`` times the slots (the sweep does: ``jaxuam.sweep.run``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxuam.airspace.neighbours import (
    STRIPS,
    environment_reach_m,
    fastest_mps,
    grid_shape,
    largest_zone_m,
)
from jaxuam.config import EnvLimits, EnvParams, NeighbourLimits
from jaxuam.control.apf import APF_INFLUENCE_OBSTACLE_M
from jaxuam.control.mvp import MVP_LOOKAHEAD_S, MVP_PZ_FACTOR_OBSTACLE
from jaxuam.evaluation.separation import conflict_reach_m

NEIGHBOURS_MIN_UAVS = 1024
"""Fewest UAV slots for which neighbour grids are considered. Measured (``bench_scaling.py``, 50
UAVs and 34 obstacles per 100 km², ``docs/benchmarks.md``): per UAV-step, dense against grids,
straight 4.71 against 8.71 us at N = 1000, 7.86 against 9.78 at 1500, 10.69 against 9.46 at
2000; MVP 11.83 against 14.61 at 1000, 20.10 against 18.16 at 1500, 26.65 against 21.54 at
2000: a gathered candidate costs several dense checks on XLA's CPU backend. A class's
controllers share one path: from 1,024 slots the costly resolving controllers (MVP, the
planner) are near or past their crossover, while straight flight pays up to 1.8x (at 1,000)
until about 1,800."""

NEIGHBOURS_MAX_SHARE = 0.35
"""Neighbour grids are used only where a UAV's far-grid candidates are at most this share of the
entities (UAVs, static and dynamic obstacles) that a dense check touches (0.26 at N = 1500
above, 0.40 at 1000)."""

REACH_MARGIN_M = 1.0
"""A cell is this much wider than the reach it serves, metres (float rounding at cell edges)."""

LOS_SLOTS = 8
"""Open LoS events kept per UAV in the separation log (``NeighbourLimits.los_slots``)."""

OVERFLOW_FACTOR = 2
"""Slots are multiplied by this when a run is flown again after an overflow."""

SLOT_ALIGN = 8
"""Slots per strip are rounded up to a multiple of this."""


def near_reach_m(params: EnvParams, limits: EnvLimits) -> float:
    """The farthest the near grid's computations look, metres.

    The environment's own (``neighbours.environment_reach_m``: sensing, a collision within one
    step) and APF's influence beyond a zone.
    """
    zone = largest_zone_m(params, limits)
    return max(environment_reach_m(params, limits), APF_INFLUENCE_OBSTACLE_M + zone)


def far_reach_m(params: EnvParams, limits: EnvLimits) -> float:
    """The farthest the far grid's computations look, metres.

    MVP's conflicts: a protected zone entered within its look-ahead, closing at most at the
    fastest UAV's speed plus the fastest mover's.
    """
    closing = float(params.physics.max_speed_mps) + fastest_mps(params, limits)
    return MVP_PZ_FACTOR_OBSTACLE * largest_zone_m(params, limits) + closing * MVP_LOOKAHEAD_S


def _entities(limits: EnvLimits) -> int:
    """UAVs, static and dynamic obstacles of one airspace (the entities a dense check touches)."""
    return limits.max_uavs + limits.max_static + limits.max_dynamic


def _slots(entities: int, limits: EnvLimits, cell_m: float) -> int:
    """Slots per strip of three cells for ``entities`` spread over the airspace.

    ``2 m + 4 sqrt(m) + 8`` for a mean count of ``m`` over the area inside the edge margin
    (where origins and destinations lie): a Poisson count four deviations up, twice as dense,
    for the clustering of traffic (measured: 74 UAVs in a strip of mean 28 over the whole
    area, planner, N = 400); never more than all the entities; rounded up to ``SLOT_ALIGN``.
    """
    w, h = (max(side - 2.0 * limits.edge_margin_m, cell_m) for side in limits.extent_m)
    mean = entities * min(3.0 * cell_m * cell_m, w * h) / (w * h)
    want = min(2.0 * mean + 4.0 * math.sqrt(mean) + 8.0, float(entities))
    return SLOT_ALIGN * math.ceil(want / SLOT_ALIGN)


def densest_fixed_strip(limits: EnvLimits, cell_m: float) -> int:
    """The most of a map's own obstacles one strip of three ``cell_m`` cells can hold.

    A map's static obstacles sit where the map puts them, often crowded (a city centre's towers),
    so the mean density undercounts their strips: this bins them as the grid does and counts
    every strip, plus the map's dynamic obstacles (they may be anywhere along their paths).
    0 without a map.
    """
    scene = limits.scene
    if scene is None:
        return 0
    if not scene.static:
        return len(scene.dyn_a)
    nx, ny = grid_shape(cell_m, limits.extent_m)
    pos = np.asarray(scene.static, np.float64)
    cx = np.clip(np.floor(pos[:, 0] / cell_m), 0, nx - 1).astype(int)
    cy = np.clip(np.floor(pos[:, 1] / cell_m), 0, ny - 1).astype(int)
    counts = np.zeros((ny, nx + 2), int)
    np.add.at(counts, (cy, cx + 1), 1)
    strips = counts[:, :-2] + counts[:, 1:-1] + counts[:, 2:]  # columns c-1, c, c+1
    return int(strips.max()) + len(scene.dyn_a)


def _obstacle_slots(limits: EnvLimits, cell_m: float) -> int:
    """Slots per strip for every entity: ``_slots`` of the mean, or of a map's densest strip.

    On a map, the most of its own obstacles in one strip (``densest_fixed_strip``) plus the
    slots the other entities need at their mean density, if that is more.
    """
    every = _entities(limits)
    fixed = 0 if limits.scene is None else len(limits.scene.static) + len(limits.scene.dyn_a)
    densest = densest_fixed_strip(limits, cell_m)
    if not densest:
        return _slots(every, limits, cell_m)
    crowded = densest + _slots(every - fixed, limits, cell_m)
    return max(_slots(every, limits, cell_m), SLOT_ALIGN * math.ceil(crowded / SLOT_ALIGN))


def grids_for(limits: EnvLimits, params: EnvParams) -> NeighbourLimits:
    """The neighbour grids of ``limits`` for the model's numbers ``params`` (always built)."""
    near = near_reach_m(params, limits) + REACH_MARGIN_M
    far = far_reach_m(params, limits) + REACH_MARGIN_M
    conflict = conflict_reach_m(float(params.physics.max_speed_mps)) + REACH_MARGIN_M
    return NeighbourLimits(
        near_m=near, far_m=far, conflict_m=conflict, near_slots=_obstacle_slots(limits, near),
        far_slots=_obstacle_slots(limits, far),
        conflict_slots=_slots(limits.max_uavs, limits, conflict), los_slots=LOS_SLOTS)


def pick_neighbours(limits: EnvLimits, params: EnvParams, scale: int = 1) -> EnvLimits:
    """``limits`` with neighbour grids where they pay (module docstring), else dense pairs.

    ``scale``: multiply the slots by this (a run flown again after an overflow).
    """
    grids = grids_for(limits, params)
    use = (limits.max_uavs >= NEIGHBOURS_MIN_UAVS
           and STRIPS * grids.far_slots <= NEIGHBOURS_MAX_SHARE * _entities(limits))
    return dataclasses.replace(limits, neighbours=grids.scaled(scale) if use else None)


def check_neighbours(limits: EnvLimits, params: EnvParams) -> None:
    """``ValueError`` if ``limits``' grids are narrower than ``params``' reaches need."""
    grids = limits.neighbours
    if grids is None:
        return
    conflict = conflict_reach_m(float(params.physics.max_speed_mps))
    for name, cell, reach in (("near_m", grids.near_m, near_reach_m(params, limits)),
                              ("far_m", grids.far_m, far_reach_m(params, limits)),
                              ("conflict_m", grids.conflict_m, conflict)):
        if cell < reach:
            raise ValueError(f"the neighbour grid's {name} = {cell:g} m is narrower than the "
                             f"{reach:g} m the model's numbers reach; build it with "
                             "jaxuam.evaluation.neighbourhood.pick_neighbours")
