"""Small vector helpers shared by the simulator: norms, unit vectors, closest approach."""

from __future__ import annotations

import jax
import jax.numpy as jnp

_EPS = 1e-6


def norm(v: jax.Array) -> jax.Array:
    """Euclidean norm over the last axis (size 2)."""
    return jnp.sqrt(v[..., 0] ** 2 + v[..., 1] ** 2)


def dot(a: jax.Array, b: jax.Array) -> jax.Array:
    """Dot product over the last axis (size 2), written per component.

    XLA's CPU backend reduces a size-2 minor axis slowly; explicit components vectorise.
    """
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def unit(v: jax.Array) -> jax.Array:
    """``v / |v|`` over the last axis; the zero vector stays zero (never NaN)."""
    n = norm(v)
    safe = jnp.where(n > _EPS, n, 1.0)
    return jnp.where((n > _EPS)[..., None], v / safe[..., None], 0.0)


def perpendicular(v: jax.Array) -> jax.Array:
    """``v`` turned by +90 degrees."""
    return jnp.stack([-v[..., 1], v[..., 0]], axis=-1)


def closest_approach_sq(rel0: jax.Array, rel1: jax.Array) -> jax.Array:
    """Square of ``closest_approach`` (m^2): compare it with a squared radius to skip the sqrt."""
    dx, dy = rel1[..., 0] - rel0[..., 0], rel1[..., 1] - rel0[..., 1]
    x0, y0 = rel0[..., 0], rel0[..., 1]
    t = jnp.clip(-(x0 * dx + y0 * dy) / jnp.maximum(dx * dx + dy * dy, _EPS), 0.0, 1.0)
    cx, cy = x0 + t * dx, y0 + t * dy
    return cx * cx + cy * cy


def closest_approach(rel0: jax.Array, rel1: jax.Array) -> jax.Array:
    """Smallest ``|rel0 + t (rel1 - rel0)|`` over ``t`` in [0, 1].

    With ``rel`` the separation of two bodies at the start and the end of a step, this is their
    distance at closest approach when both move in straight lines during the step (a swept check:
    a fast UAV cannot pass through a 50 m safety zone between two samples).
    """
    return jnp.sqrt(closest_approach_sq(rel0, rel1))


def point_segment_distance(p: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    """Distance from point ``p`` to the segment ``a``-``b`` (broadcasting over leading axes)."""
    return closest_approach(a - p, b - p)


def as_model_zone(rx: jax.Array, ry: jax.Array, grow_m: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A zone's relative centre (rx, ry) moved ``grow_m`` nearer along the line of sight, metres.

    A map's zone of radius ``R`` is sensed as a zone of the model's radius ``R0`` whose boundary
    is as near along the line of sight: its centre ``grow_m = R - R0`` nearer. So a pilot that
    learnt zones of one radius reads the nearest edge of a larger one where it is. The centre
    stays at least a millimetre away (inside the zone an event has ended the flight).
    """
    d = jnp.sqrt(rx * rx + ry * ry)
    k = jnp.maximum(d - grow_m, 1e-3) / jnp.maximum(d, 1e-3)
    return rx * k, ry * k
