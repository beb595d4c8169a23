"""Controllers: functions ``(state, obs, params) -> action`` with actions in [-1, 1]^2 per UAV.

Every controller shares this signature and the environment's limits (the action is scaled to
+-0.3 g per axis and the speed capped at 70 m/s by the environment itself). The trained DDPG
policy and the avoidance baselines join here in later work; ``straight`` is the floor: no
avoidance at all.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from jaxuam.airspace.geometry import norm, unit
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvParams

Controller = Callable[[AirspaceState, jax.Array, EnvParams], jax.Array]

BRAKE_FRACTION = 0.7
"""Share of the 0.3 g acceleration the straight controller plans to brake with (a margin)."""


def straight(state: AirspaceState, obs: jax.Array, params: EnvParams) -> jax.Array:
    """Fly straight at the destination and brake to arrive; ignores every obstacle and PPZ.

    Tracks the desired velocity ``e_F * min(v_max, sqrt(2 a_b D))`` (``D`` the distance to the
    destination, ``a_b`` = ``BRAKE_FRACTION`` x 0.3 g), the fastest speed that still stops in time.
    """
    del obs
    ph = params.physics
    to_dest = state.dest - state.pos
    dist = norm(to_dest)
    speed = jnp.minimum(ph.max_speed_mps, jnp.sqrt(2.0 * BRAKE_FRACTION * ph.max_accel_mps2 * dist))
    v_des = unit(to_dest) * speed[..., None]
    return jnp.clip((v_des - state.vel) / (ph.max_accel_mps2 * ph.dt_s), -1.0, 1.0)


def random_uniform(key: jax.Array, n_uavs: int) -> jax.Array:
    """(n_uavs, 2) uniform random actions in [-1, 1] (the benchmark's and tests' controller)."""
    return jax.random.uniform(key, (n_uavs, 2), minval=-1.0, maxval=1.0)
