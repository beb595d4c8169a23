"""One recorded episode: every UAV's position, velocity, acceleration and status at every step.

Used for the paper's time-series figures (8, 9, 12, 13); a ``lax.scan`` over the whole episode,
one airspace, so it is cheap next to a sweep.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvLimits, EnvParams


def record_episode(limits: EnvLimits, params: EnvParams, controller: Callable, key: jax.Array,
                   actor_params=None) -> dict[str, np.ndarray]:
    """Fly one airspace for ``max_steps`` with ``controller(state, obs, params, actor_params)``.

    Returns numpy arrays over time ``T = max_steps + 1`` (step 0 is the reset):
    ``pos``, ``vel`` (T, U, 2) in m and m/s, ``accel_mps2`` (T, U, 2) (the acceleration applied
    during the step that follows; zero after the end), ``status`` (T, U); and the static scene:
    ``origin``, ``dest``, ``static_pos``, ``ppz_pos`` with their ``*_active`` masks, and
    ``dyn_pos`` (T, D, 2).
    """
    env = AirspaceEnv(limits)
    steps = int(params.physics.max_steps)

    @jax.jit
    def run(key, params, actor_params):
        obs, state = env.reset(key, params)

        def body(carry, _):
            obs, state = carry
            action = controller(state, obs, params, actor_params)
            action = jnp.where(state.flying[:, None], jnp.clip(action, -1.0, 1.0), 0.0)
            obs, new, *_ = env.step(key, state, action, params)
            return (obs, new), (new.pos, new.vel, action, new.status, new.dyn_pos)

        _, (pos, vel, action, status, dyn) = jax.lax.scan(body, (obs, state), None, length=steps)
        return state, pos, vel, action, status, dyn

    state, pos, vel, action, status, dyn = jax.device_get(run(key, params, actor_params))
    s0: AirspaceState = state
    a_max = float(params.physics.max_accel_mps2)
    zeros = np.zeros_like(action[:1])
    return {
        "pos": np.concatenate([s0.pos[None], pos]),
        "vel": np.concatenate([s0.vel[None], vel]),
        "accel_mps2": np.concatenate([action, zeros]) * a_max,
        "status": np.concatenate([s0.status[None], status]),
        "dyn_pos": np.concatenate([s0.dyn_pos[None], dyn]),
        "origin": s0.origin, "dest": s0.dest,
        "static_pos": s0.static_pos, "static_active": s0.static_active,
        "dyn_active": s0.dyn_active,
        "ppz_pos": s0.ppz_pos, "ppz_active": s0.ppz_active,
        "dt_s": float(params.physics.dt_s),
        "area_m": float(limits.area_m),
        "ppz_safety_m": float(params.physics.ppz_safety_m),
    }
