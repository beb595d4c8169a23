"""Kinematics of UAVs and the back-and-forth motion of dynamic obstacles.

Integration scheme (one step of ``dt_s``, acceleration held constant during the step):

    a  = clip(action, -1, 1) * max_accel_mps2          per axis (paper Eq. 4: +-0.3 g each)
    v' = v + a dt, then its norm clipped to max_speed_mps   (paper: at most 70 m/s)
    x' = x + (v + v') / 2 * dt                          (trapezoidal: exact for constant a
                                                         whenever the speed cap is not hit)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuam.airspace.geometry import norm
from jaxuam.config import Physics


def sanitize_action(action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Clip actions to [-1, 1]; a UAV whose action has a NaN or infinite component gets zero.

    Returns (clean action (U, 2), bad (U,) bool: the action was NaN or infinite).
    """
    bad = ~(jnp.isfinite(action[..., 0]) & jnp.isfinite(action[..., 1]))
    clean = jnp.where(bad[..., None], 0.0, jnp.clip(action, -1.0, 1.0))
    return clean.astype(jnp.float32), bad


def integrate_uavs(
    pos: jax.Array, vel: jax.Array, action: jax.Array, moving: jax.Array, physics: Physics
) -> tuple[jax.Array, jax.Array]:
    """Advance UAVs one step. ``action`` is clean, in [-1, 1]; UAVs with ``moving`` False stay put.

    Returns (pos' (U, 2) m, vel' (U, 2) m/s).
    """
    accel = action * physics.max_accel_mps2
    v_new = vel + accel * physics.dt_s
    speed = norm(v_new)
    scale = jnp.where(
        speed > physics.max_speed_mps, physics.max_speed_mps / jnp.maximum(speed, 1e-6), 1.0
    )
    v_new = v_new * scale[..., None]
    p_new = pos + 0.5 * (vel + v_new) * physics.dt_s
    m = moving[..., None]
    return jnp.where(m, p_new, pos), jnp.where(m, v_new, vel)


def move_dynamic(
    offset: jax.Array, direction: jax.Array, speed: jax.Array, half_path: jax.Array,
    physics: Physics,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Advance dynamic obstacles along their paths, turning back at either end.

    An obstacle that would pass an end by ``e`` metres is reflected to ``e`` metres before it and
    its direction flips (``validate`` ensures at most one turn per step).

    Returns (offset' (D,) m, direction' (D,) +-1, turn offset (D,) m, turn fraction (D,)): where
    and at what fraction of the step the obstacle turned back; offset' and 1 if it did not.
    """
    raw = offset + direction * speed * physics.dt_s
    over = jnp.abs(raw) > half_path
    reflected = jnp.sign(raw) * (2.0 * half_path - jnp.abs(raw))
    new_offset = jnp.where(over, reflected, raw)
    turn_offset = jnp.where(over, jnp.sign(raw) * half_path, new_offset)
    travel = jnp.maximum(speed * physics.dt_s, 1e-6)
    turn_frac = jnp.where(over, jnp.clip(jnp.abs(turn_offset - offset) / travel, 0.0, 1.0), 1.0)
    return new_offset, jnp.where(over, -direction, direction), turn_offset, turn_frac
