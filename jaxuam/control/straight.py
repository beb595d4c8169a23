"""``straight``: fly straight at the destination and brake to arrive; no avoidance (the floor)."""

from __future__ import annotations

import jax

from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvLimits, EnvParams
from jaxuam.control.base import register_stateless
from jaxuam.control.guidance import nominal_velocity, track


def straight(state: AirspaceState, obs: jax.Array, params: EnvParams,
             limits: EnvLimits | None = None) -> jax.Array:
    """Fly straight at the destination and brake to arrive; ignores every obstacle and PPZ.

    Tracks the desired velocity ``e_F * min(v_max, sqrt(2 a_b D))`` (``D`` the distance to the
    destination, ``a_b`` = ``guidance.BRAKE_FRACTION`` x 0.3 g), the fastest speed that still
    stops in time.
    """
    del obs, limits
    vx, vy = nominal_velocity(state, params)
    return track(state, params, vx, vy)


register_stateless(straight, name="straight", colour="tab:gray", rank=1, far_grid=False,
                   description="straight at the destination, braking to arrive; no avoidance")
