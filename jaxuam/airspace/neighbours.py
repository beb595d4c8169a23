"""Neighbour grids: each UAV's candidate entities, from cell lists of fixed capacity.

The cell lists of molecular dynamics (JAX-MD's ``partition``), with the fixed shapes ``jit``
needs. Entities (obstacles and UAVs) are binned by the square cell of side ``cell_m`` that holds
them and stable-sorted by cell (``cell = row * nx + column``), so the three cells of one row
around a UAV's column form one contiguous *strip* of the sorted order. A UAV's candidates are the
three strips of its row and the rows either side: ``3 * slots`` entity indices, each strip read
from its start for ``slots`` entries.

Exactness: every entity closer than ``cell_m`` to a UAV on both axes lies in one of those nine
cells, so a computation whose reach is at most ``cell_m`` sees every entity it would see with
dense pairs, unless a strip holds more than ``slots`` entities. That is an **overflow**: it is
reported (``Candidates.overflow``, ``overflowed``), never silent, and the run that trips it is
redone with more slots (``jaxuam.evaluation.neighbourhood``). Positions outside the airspace
are binned in its border cells (clipping brings entities nearer, so adjacency still holds).

The grid is rebuilt from the current positions wherever it is used (an argsort of the
entities: O(E log E)), so no skin is needed; the work per UAV is ``3 * slots`` candidates
however many UAVs the airspace holds.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

STRIPS = 3
"""Strips (rows of three cells) read per UAV: its own row and the rows either side."""


@struct.dataclass
class Candidates:
    """Each query's candidate entities, ``K = STRIPS * slots`` per query.

    Attributes:
        idx: (Q, K) int32 entity indices (0 where not real).
        real: (Q, K) bool, a candidate entity (present; its strip is read this far).
        overflow: () bool, a strip of a query that is on held more than ``slots`` entities.
    """

    idx: jax.Array
    real: jax.Array
    overflow: jax.Array


def grid_shape(cell_m: float, extent_m: tuple[float, float]) -> tuple[int, int]:
    """(columns, rows) of the grid of ``cell_m`` cells over the ``extent_m`` airspace (static)."""
    return (max(1, math.ceil(extent_m[0] / cell_m)), max(1, math.ceil(extent_m[1] / cell_m)))


def _cells(pos: jax.Array, cell_m: float, shape: tuple[int, int]) -> tuple[jax.Array, jax.Array]:
    """(column, row) int32 of each position (N, 2), clipped into the grid."""
    nx, ny = shape
    cx = jnp.clip(jnp.floor(pos[:, 0] / cell_m), 0, nx - 1).astype(jnp.int32)
    cy = jnp.clip(jnp.floor(pos[:, 1] / cell_m), 0, ny - 1).astype(jnp.int32)
    return cx, cy


def _strips(query_pos: jax.Array, ent_pos: jax.Array, ent_on: jax.Array, cell_m: float,
            extent_m: tuple[float, float]) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The entities sorted by cell, and each query's strips: (order (E,), start, count (Q, 3))."""
    shape = grid_shape(cell_m, extent_m)
    nx, ny = shape
    n_cells = nx * ny
    ex, ey = _cells(ent_pos, cell_m, shape)
    cell = jnp.where(ent_on, ey * nx + ex, n_cells)  # entities that are off sort last
    order = jnp.argsort(cell, stable=True).astype(jnp.int32)
    bounds = jnp.searchsorted(cell[order], jnp.arange(n_cells + 1, dtype=jnp.int32),
                              side="left").astype(jnp.int32)
    qx, qy = _cells(query_pos, cell_m, shape)
    rows = qy[:, None] + jnp.arange(-1, 2, dtype=jnp.int32)[None, :]  # (Q, 3)
    row_ok = (rows >= 0) & (rows < ny)
    rows = jnp.clip(rows, 0, ny - 1)
    first = rows * nx + jnp.maximum(qx - 1, 0)[:, None]
    last = rows * nx + jnp.minimum(qx + 1, nx - 1)[:, None] + 1
    start = bounds[first]
    count = jnp.where(row_ok, bounds[last] - start, 0)
    return order, start, count


def candidates(query_pos: jax.Array, ent_pos: jax.Array, ent_on: jax.Array, cell_m: float,
               extent_m: tuple[float, float], slots: int,
               query_on: jax.Array | None = None) -> Candidates:
    """Each query's candidate entities from the grid of ``cell_m`` cells (module docstring).

    Args:
        query_pos: (Q, 2) positions of the UAVs asking, metres.
        ent_pos: (E, 2) entity positions, metres; ``ent_on`` (E,) bool, the entities that count.
        cell_m: cell side, metres (static; at least the reach of the computation).
        extent_m: (east, north) extent of the airspace, metres (static).
        slots: entities read per strip (static).
        query_on: (Q,) bool, the queries whose strips count toward the overflow (default all).

    Every entity that is on and within ``cell_m`` of a query on both axes is a candidate of it
    unless ``overflow``; candidates are in sorted order (strip by strip, cell by cell, and by
    entity index within a cell).
    """
    n_ent = ent_pos.shape[0]
    n_query = query_pos.shape[0]
    if n_ent == 0:
        empty = jnp.zeros((n_query, STRIPS * slots), jnp.int32)
        return Candidates(empty, empty.astype(bool), jnp.zeros((), bool))
    order, start, count = _strips(query_pos, ent_pos, ent_on, cell_m, extent_m)
    j = jnp.arange(slots, dtype=jnp.int32)
    at = start[..., None] + j  # (Q, 3, slots)
    real = j < count[..., None]
    idx = jnp.where(real, order[jnp.minimum(at, n_ent - 1)], 0)
    on = jnp.ones((n_query,), bool) if query_on is None else query_on
    overflow = jnp.any((count > slots) & on[:, None])
    return Candidates(idx.reshape(n_query, -1), real.reshape(n_query, -1), overflow)


def overflowed(query_pos: jax.Array, ent_pos: jax.Array, ent_on: jax.Array, cell_m: float,
               extent_m: tuple[float, float], slots: int,
               query_on: jax.Array | None = None) -> jax.Array:
    """() bool: whether ``candidates`` with these arguments would overflow (without building it)."""
    if ent_pos.shape[0] == 0:
        return jnp.zeros((), bool)
    _, _, count = _strips(query_pos, ent_pos, ent_on, cell_m, extent_m)
    on = jnp.ones(query_pos.shape[:1], bool) if query_on is None else query_on
    return jnp.any((count > slots) & on[:, None])


def largest_zone_m(params, limits) -> float:
    """The largest obstacle safety radius of the airspace, metres (a map's may be larger)."""
    radii = (limits.scene.static_radius_m if limits.scene is not None else ())
    return max((float(params.physics.obstacle_safety_m), *map(float, radii)))


def fastest_mps(params, limits) -> float:
    """The fastest mover of the airspace (UAV or dynamic obstacle), m/s."""
    ph = params.physics
    speeds = (limits.scene.dyn_speed_mps if limits.scene is not None else ())
    return max((float(ph.max_speed_mps), float(ph.dyn_speed_max_mps), *map(float, speeds)))


def environment_reach_m(params, limits) -> float:
    """The farthest the environment's own pair computations look through the near grid, metres.

    Sensing (radar range, or obstacle range, beyond a zone's edge) and a collision within one
    step (a zone plus both bodies' displacement). Concrete ``params`` (the largest of a batch).
    """
    ph, se = params.physics, params.sensing
    zone = largest_zone_m(params, limits)
    sensing = max(float(se.radar_range_m), float(se.obstacle_range_m)) + zone
    return max(sensing, zone + 2.0 * fastest_mps(params, limits) * float(ph.dt_s))


def take(values: jax.Array, cand: Candidates) -> jax.Array:
    """``values`` (E, ...) at each query's candidates: (Q, K, ...)."""
    if values.shape[0] == 0:
        return jnp.zeros(cand.idx.shape + values.shape[1:], values.dtype)
    return values[cand.idx]
