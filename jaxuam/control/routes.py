"""Shortest routes around circular zones: a visibility graph over circumscribed polygons, in jit.

Every zone a route avoids is a circle (centre, radius). Each gets ``k`` vertices (its ring
size), the corners of the regular polygon circumscribing it (radius ``r / cos(pi / k)``), so
that the polygon's edges touch the circle from outside and a route along them never enters it.
The graph's nodes are those vertices (a vertex inside another circle or outside the airspace is
dropped); two nodes are joined when the segment between them stays outside every circle. One
graph, with its all-pairs shortest paths (Floyd-Warshall), serves every route of a map
(``graph``); the route from a start to a goal (``plan``) enters the graph at one node it sees
and leaves it at another, by the shortest such path, or is the straight segment when clear.

This is the tangent graph of the circles up to the polygon's resolution: with 12 vertices a
route is at most ``1 / cos(15 deg) - 1`` = 3.5% longer around a zone than the exact tangent
route, with 4 (a square) at most 41% (the planner uses it only around small zones). Every shape
is fixed (circles, ring sizes, waypoints), so a route is one static program that ``vmap`` runs for
every UAV of every airspace. A graph costs ``V^2 C / 2`` segment tests and ``V^3`` relaxations for
``V`` vertices and ``C`` circles, once per map; a route ``V^2``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.airspace.geometry import closest_approach_sq, norm

MAX_WAYPOINTS = 24
"""Waypoints of a route: the graph nodes it passes through, then the goal repeated (a route
round three PPZs on 12-gons passes at most about 20 nodes)."""

TOUCH_TOLERANCE_M = 0.5
"""A segment this close to a circle still counts as clear: polygon edges touch their circle."""


class Route(NamedTuple):
    """A planned route.

    Attributes:
        waypoints: (MAX_WAYPOINTS, 2) the nodes to fly through, metres, then the goal repeated.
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
                 active: jax.Array, lo_m: float, hi_m) -> jax.Array:
    """(V,) nodes of active circles, inside ``[lo_m, hi_m]`` per axis and outside every circle."""
    owner_on = active[owner]
    inside = jnp.all((nodes >= lo_m) & (nodes <= hi_m), axis=-1)
    gap = norm(nodes[:, None, :] - centres[None, :, :])  # (V, C)
    free = jnp.all((gap >= radii - TOUCH_TOLERANCE_M) | ~active, axis=-1)
    return owner_on & inside & free


def all_pairs(weights: jax.Array, valid: jax.Array) -> jax.Array:
    """Floyd-Warshall: (V, V) shortest distances through the graph of edge ``weights``.

    Only ``valid`` nodes (V,) are relaxed through, in index order (a node without edges changes
    nothing), so a map with few zones loops only over its own nodes. Distances only (no
    next-node table): ``next_node`` recovers a path's nodes from them.
    """
    order = jnp.argsort(~valid, stable=True).astype(jnp.int32)  # the valid nodes first
    n_valid = jnp.sum(valid, dtype=jnp.int32)

    def through(carry):
        i, dist = carry
        k = order[i]
        return i + 1, jnp.minimum(dist, dist[:, k, None] + dist[None, k, :])

    _, dist = jax.lax.while_loop(lambda c: c[0] < n_valid, through, (jnp.int32(0), weights))
    return dist


def upper_pairs(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Static layout of the ``n (n - 1) / 2`` unordered pairs of ``n`` nodes.

    Returns the pairs' first and second nodes ``(P,)`` (``i < j``) and, per ordered pair, the
    index of its unordered pair ``(n, n)`` (the diagonal points at pair 0; mask it).
    """
    first, second = np.triu_indices(n, k=1)
    index = np.zeros((n, n), np.int32)
    index[first, second] = np.arange(first.size)
    index[second, first] = np.arange(first.size)
    return first.astype(np.int32), second.astype(np.int32), index


PAIR_TESTS_AT_ONCE = 2**22
"""Segment-circle tests ``graph`` makes in one piece at most; a map with more (a city's towers:
880 nodes, 230 circles, 90 million tests) is tested in pieces of ``PAIR_TESTS_PER_PIECE``, one
after the other. Every random airspace of the sweeps is below it (tested in one piece, as
before)."""

PAIR_TESTS_PER_PIECE = 2**18
"""Segment-circle tests of one piece: about 10 MB of temporaries per airspace, which ``vmap``
holds for every airspace of a batch at once (100 city airspaces: about 1 GB, not 40 GB)."""


def _clear_pairs(nodes: jax.Array, first: np.ndarray, second: np.ndarray, centres: jax.Array,
                 radii: jax.Array, active: jax.Array) -> jax.Array:
    """(P,) whether the segment of each node pair (``first``, ``second``) is clear."""
    n_pairs, n_circles = first.size, max(centres.shape[0], 1)
    if n_pairs * n_circles <= PAIR_TESTS_AT_ONCE:
        return clear(nodes[first], nodes[second], centres, radii, active)
    size = max(PAIR_TESTS_PER_PIECE // n_circles, 1)
    pad = -n_pairs % size
    pieces = np.stack([np.concatenate([first, np.zeros(pad, np.int32)]),
                       np.concatenate([second, np.zeros(pad, np.int32)])]).reshape(2, -1, size)
    out = jax.lax.map(lambda ij: clear(nodes[ij[0]], nodes[ij[1]], centres, radii, active),
                      jnp.asarray(pieces).transpose(1, 0, 2))
    return out.reshape(-1)[:n_pairs]


class Graph(NamedTuple):
    """The visibility graph of one map.

    Attributes:
        nodes: (V, 2) polygon vertices, metres.
        valid: (V,) nodes a route may use.
        weights: (V, V) edge lengths, metres (``inf``: no edge; 0 on the diagonal).
        dist: (V, V) shortest distances through the graph, metres (``inf``: no path).
    """

    nodes: jax.Array
    valid: jax.Array
    weights: jax.Array
    dist: jax.Array


def graph(centres: jax.Array, radii: jax.Array, active: jax.Array, ring_sizes: tuple[int, ...],
          lo_m: float, hi_m) -> Graph:
    """The visibility graph around the active circles.

    ``ring_sizes`` (static) gives each circle's vertex count; nodes must lie in
    ``[lo_m, hi_m]^2`` (inside the airspace). Each unordered pair of nodes is tested once.
    """
    nodes = ring_vertices(centres, radii, ring_sizes)
    n = nodes.shape[0]
    valid = _valid_nodes(nodes, ring_layout(ring_sizes)[0], centres, radii, active, lo_m, hi_m)
    first, second, index = upper_pairs(n)
    seen_pair = _clear_pairs(nodes, first, second, centres, radii, active)  # (P,)
    off_diagonal = ~np.eye(n, dtype=bool)
    seen = (seen_pair[index] if first.size else jnp.zeros((n, n), bool)) & off_diagonal
    seen = seen & valid[:, None] & valid[None, :]
    weights = jnp.where(seen, norm(nodes[:, None, :] - nodes[None, :, :]), jnp.inf)
    weights = jnp.where(off_diagonal, weights, 0.0)
    return Graph(nodes=nodes, valid=valid, weights=weights, dist=all_pairs(weights, valid))


def next_node(g: Graph, node: jax.Array, target: jax.Array) -> jax.Array:
    """() int32: the node after ``node`` on a shortest path from it to ``target`` through ``g``.

    The neighbour ``k`` minimising ``weights[node, k] + dist[k, target]`` (ties: the lower index).
    """
    hop = jnp.where(jnp.arange(g.nodes.shape[0]) == node, jnp.inf, g.weights[node])
    return jnp.argmin(hop + g.dist[:, target]).astype(jnp.int32)


def plan(g: Graph, start: jax.Array, goal: jax.Array, centres: jax.Array, radii: jax.Array,
         active: jax.Array) -> Route:
    """The shortest route from ``start`` to ``goal`` (metres) through ``g``, around the circles.

    Without any route the waypoints lead straight to the goal and ``length_m`` is ``inf``.
    """
    nodes, n = g.nodes, g.nodes.shape[0]
    inf = jnp.float32(jnp.inf)
    enter = jnp.where(g.valid & clear(start[None, :], nodes, centres, radii, active),
                      norm(nodes - start), inf)  # (V,): start -> first node
    leave = jnp.where(g.valid & clear(nodes, goal[None, :], centres, radii, active),
                      norm(nodes - goal), inf)  # (V,): last node -> goal
    # Through first node v and last node w: the best v from a plain min over w, then w for that
    # v alone (no (V, V) argmin per route).
    via = enter + jnp.min(g.dist + leave[None, :], axis=1)  # (V,)
    v = jnp.argmin(via)
    w = jnp.argmin(g.dist[v] + leave)
    direct = clear(start, goal, centres, radii, active)
    length = jnp.where(direct, norm(goal - start), via[v])
    # Node index n stands for the goal: a direct or impossible route goes straight there.
    first = jnp.where(direct | ~jnp.isfinite(length), n, v).astype(jnp.int32)
    points = jnp.concatenate([nodes, goal[None, :]])

    def follow(node, _):
        after = jnp.where(node == w, n, next_node(g, jnp.minimum(node, n - 1), w))
        return jnp.where(node == n, n, after).astype(jnp.int32), points[node]

    _, waypoints = jax.lax.scan(follow, first, None, length=MAX_WAYPOINTS)
    return Route(waypoints=waypoints, length_m=length)
