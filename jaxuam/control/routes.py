"""Shortest routes around circular zones: a visibility graph over circumscribed polygons, in jit.

Every zone a route avoids is a circle (centre, radius). Each gets ``k`` vertices (its ring
size), the corners of the regular polygon circumscribing it (radius ``r / cos(pi / k)``), so
that the polygon's edges touch the circle from outside and a route along them never enters it. The
graph's nodes are those vertices (a vertex inside another circle or outside the airspace is
dropped); two nodes are joined when the segment between them stays outside every circle. The
route from a start to a goal is the shortest path through the graph (Bellman-Ford toward the
goal, ``MAX_HOPS`` rounds), or the straight segment when that is clear.

This is the tangent graph of the circles up to the polygon's resolution: with 12 vertices a
route is at most ``1 / cos(15 deg) - 1`` = 3.5% longer around a zone than the exact tangent
route, with 6 at most 15.5% (only around small zones, where that is a few metres). Every shape
is fixed (circles, ring sizes, hops), so a route is one static program that ``vmap`` runs for
every UAV of every airspace. A graph costs ``V^2 C`` segment tests for ``V`` vertices and ``C``
circles, a route ``MAX_HOPS V^2`` relaxations.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.airspace.geometry import closest_approach_sq, norm

MAX_HOPS = 16
"""Bellman-Ford rounds: the most graph nodes a route passes through, plus one."""

TOUCH_TOLERANCE_M = 0.5
"""A segment this close to a circle still counts as clear: polygon edges touch their circle."""


class Route(NamedTuple):
    """A planned route.

    Attributes:
        waypoints: (MAX_HOPS + 2, 2) the nodes to fly through, metres, then the goal repeated.
        length_m: () its length, metres (``inf`` when no route avoids every zone).
    """

    waypoints: jax.Array
    length_m: jax.Array


def ring_layout(ring_sizes: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Static layout of the vertices: per vertex its circle, unit direction (2,) and reach factor.

    ``ring_sizes`` gives each circle's vertex count (>= 3).
    """
    owner = np.concatenate([np.full(k, i) for i, k in enumerate(ring_sizes)]).astype(np.int32)
    angle = np.concatenate([2.0 * np.pi * np.arange(k) / k for k in ring_sizes])
    factor = np.concatenate([np.full(k, 1.0 / np.cos(np.pi / k)) for k in ring_sizes])
    direction = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    return owner, direction.astype(np.float32), factor.astype(np.float32)


def ring_vertices(centres: jax.Array, radii: jax.Array, ring_sizes: tuple[int, ...]) -> jax.Array:
    """(V, 2) corners of the polygons circumscribing the circles (metres), V = sum(ring_sizes)."""
    owner, direction, factor = ring_layout(ring_sizes)
    return centres[owner] + (radii[owner] * factor)[:, None] * direction


def clear(a: jax.Array, b: jax.Array, centres: jax.Array, radii: jax.Array,
          active: jax.Array) -> jax.Array:
    """Whether segments ``a``-``b`` (..., 2) stay outside every active circle (...,) bool."""
    gap_sq = closest_approach_sq(a[..., None, :] - centres, b[..., None, :] - centres)  # (..., C)
    reach = radii - TOUCH_TOLERANCE_M
    return jnp.all((gap_sq >= reach * reach) | ~active, axis=-1)


def _valid_nodes(nodes: jax.Array, owner: np.ndarray, centres: jax.Array, radii: jax.Array,
                 active: jax.Array, lo_m: float, hi_m: float) -> jax.Array:
    """(V,) nodes of active circles, inside ``[lo_m, hi_m]^2`` and outside every circle."""
    owner_on = active[owner]
    inside = jnp.all((nodes >= lo_m) & (nodes <= hi_m), axis=-1)
    gap = norm(nodes[:, None, :] - centres[None, :, :])  # (V, C)
    free = jnp.all((gap >= radii - TOUCH_TOLERANCE_M) | ~active, axis=-1)
    return owner_on & inside & free


def _to_goal(weights: jax.Array, first: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Bellman-Ford toward the goal: (V,) cost to the goal and next node (V = the goal)."""
    n = weights.shape[0]

    def relax(carry, _):
        cost, nxt = carry
        via = weights + cost[None, :]  # (V, V): the edge v -> w, then w's route
        best_w = jnp.argmin(via, axis=1)
        best = jnp.min(via, axis=1)
        better = best < cost
        return (jnp.where(better, best, cost), jnp.where(better, best_w, nxt)), None

    start = (first, jnp.full((n,), n, jnp.int32))
    (cost, nxt), _ = jax.lax.scan(relax, start, None, length=MAX_HOPS)
    return cost, nxt


class Graph(NamedTuple):
    """The visibility graph of one map.

    Attributes:
        nodes: (V, 2) polygon vertices, metres.
        valid: (V,) nodes a route may use.
        weights: (V, V) edge lengths, metres (``inf`` where two nodes do not see each other).
    """

    nodes: jax.Array
    valid: jax.Array
    weights: jax.Array


def graph(centres: jax.Array, radii: jax.Array, active: jax.Array, ring_sizes: tuple[int, ...],
          lo_m: float, hi_m: float) -> Graph:
    """The visibility graph around the active circles.

    ``ring_sizes`` (static) gives each circle's vertex count; nodes must lie in
    ``[lo_m, hi_m]^2`` (inside the airspace).
    """
    nodes = ring_vertices(centres, radii, ring_sizes)
    valid = _valid_nodes(nodes, ring_layout(ring_sizes)[0], centres, radii, active, lo_m, hi_m)
    seen = clear(nodes[:, None, :], nodes[None, :, :], centres, radii, active)
    seen = seen & valid[:, None] & valid[None, :]
    weights = jnp.where(seen, norm(nodes[:, None, :] - nodes[None, :, :]), jnp.inf)
    return Graph(nodes=nodes, valid=valid, weights=weights)


def plan(g: Graph, start: jax.Array, goal: jax.Array, centres: jax.Array, radii: jax.Array,
         active: jax.Array) -> Route:
    """The shortest route from ``start`` to ``goal`` (metres) through ``g``, around the circles.

    Without any route the waypoints lead straight to the goal and ``length_m`` is ``inf``.
    """
    nodes, n = g.nodes, g.nodes.shape[0]
    inf = jnp.float32(jnp.inf)
    to_goal = jnp.where(g.valid & clear(nodes, goal[None, :], centres, radii, active),
                        norm(nodes - goal), inf)
    cost, nxt = _to_goal(g.weights, to_goal)
    from_start = jnp.where(g.valid & clear(start[None, :], nodes, centres, radii, active),
                           norm(nodes - start) + cost, inf)
    direct = clear(start, goal, centres, radii, active)
    first = jnp.where(direct, n, jnp.argmin(from_start))
    length = jnp.where(direct, norm(goal - start), jnp.min(from_start, initial=inf))
    first = jnp.where(jnp.isfinite(length), first, n)
    chain = jnp.concatenate([nxt, jnp.array([n], jnp.int32)])
    points = jnp.concatenate([nodes, goal[None, :]])

    def follow(node, _):
        return chain[node], points[node]

    _, waypoints = jax.lax.scan(follow, first.astype(jnp.int32), None, length=MAX_HOPS + 2)
    return Route(waypoints=waypoints, length_m=length)
