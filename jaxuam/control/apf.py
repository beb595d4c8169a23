"""``apf``: an artificial potential field (attraction to the destination, repulsion from obstacles).

Other UAVs and PPZs repel too, with a sideways share that slides around an obstacle.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvLimits, EnvParams
from jaxuam.control.base import register_stateless
from jaxuam.control.guidance import EPS_M, intruders, nominal_velocity, track

APF_INFLUENCE_OBSTACLE_M = 500.0
"""Beyond an obstacle's (or UAV's) 50 m safety zone, the range over which it repels, metres."""
APF_INFLUENCE_PPZ_M = 1500.0
"""Beyond a PPZ's 1 km safety zone, the range over which it repels, metres. Measured on 500
episodes: 500 m / 1500 m beat 300 m / 800 m on ppz (62% vs 56% success), dense (46% vs 42%) and
swarm (93% vs 91%)."""
APF_GAIN = 1.0
"""Repulsion strength relative to the unit attraction toward the destination."""
APF_TANGENT = 1.0
"""Share of each repulsion turned sideways (toward the destination's side) to slide around
an obstacle instead of stalling in front of it: plain potential fields have that local minimum."""
APF_MIN_GAP_M = 5.0
"""Gaps to a safety zone below this are treated as this (keeps the repulsion finite)."""


def apf(state: AirspaceState, obs: jax.Array, params: EnvParams,
        limits: EnvLimits | None = None) -> jax.Array:
    """Artificial potential field: head along attraction + repulsion, slow down when repelled.

    The attraction is the unit vector toward the destination. Every entity whose safety zone is
    within its influence range ``rho0`` (``APF_INFLUENCE_*``) pushes away with the magnitude
    ``APF_GAIN * (rho0 / gap - 1)``, ``gap`` the distance to its safety zone (infinite at the
    zone, 0 at the edge of influence), plus ``APF_TANGENT`` of that sideways. The desired speed is
    the straight controller's braking profile divided by ``1 + total repulsion``.
    """
    del obs
    it = intruders(state, params, limits, "near")  # the near grid's cell covers every influence
    nx, ny = nominal_velocity(state, params)
    nominal_speed = jnp.sqrt(nx * nx + ny * ny)
    ex, ey = nx / jnp.maximum(nominal_speed, EPS_M), ny / jnp.maximum(nominal_speed, EPS_M)
    dist = jnp.sqrt(it.rx * it.rx + it.ry * it.ry)
    gap = jnp.maximum(dist - it.radius, APF_MIN_GAP_M)
    rho0 = jnp.where(it.is_ppz, APF_INFLUENCE_PPZ_M, APF_INFLUENCE_OBSTACLE_M)
    push = jnp.where(it.mask & (gap < rho0), APF_GAIN * (rho0 / gap - 1.0), 0.0)
    # Unit vector away from the entity, and the sideways unit vector on the destination's side.
    inv = 1.0 / jnp.maximum(dist, EPS_M)
    awx, awy = -it.rx * inv, -it.ry * inv
    side = jnp.where(-awy * ex[:, None] + awx * ey[:, None] >= 0.0, 1.0, -1.0)
    tx, ty = -awy * side, awx * side
    fx = ex + jnp.sum(push * (awx + APF_TANGENT * tx), axis=1)
    fy = ey + jnp.sum(push * (awy + APF_TANGENT * ty), axis=1)
    f = jnp.maximum(jnp.sqrt(fx * fx + fy * fy), EPS_M)
    speed = nominal_speed / (1.0 + jnp.sum(push, axis=1))
    return track(state, params, fx / f * speed, fy / f * speed)


register_stateless(apf, name="apf", colour="tab:orange", rank=2, far_grid=False,
                   description="artificial potential field (attraction + repulsion, sideways slide)")
