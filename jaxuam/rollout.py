"""Closed-loop episodes of a controller in many airspaces at once: one jitted ``while_loop``.

The loop stops as soon as no UAV in any airspace is flying (or after ``max_steps``), so short
episodes do not pay for 800 steps. Per-UAV outcome counts are accumulated inside the loop.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvLimits, EnvParams
from jaxuam.control import Controller


@struct.dataclass
class RolloutResult:
    """End of a batch of episodes.

    Attributes:
        state: final ``AirspaceState`` of every airspace (batch axis first).
        episode_return: (B, U) summed reward per UAV.
        collided_uav: (B, U) the UAV's collision involved another UAV.
        steps: number of steps the loop ran (scalar).
    """

    state: AirspaceState
    episode_return: jax.Array
    collided_uav: jax.Array
    steps: jax.Array


def make_rollout(limits: EnvLimits, controller: Controller, n_airspaces: int):
    """Build a jitted ``rollout(key, params) -> RolloutResult`` over ``n_airspaces`` airspaces."""
    env = AirspaceEnv(limits)
    v_reset = jax.vmap(env.reset, in_axes=(0, None))
    v_step = jax.vmap(env.step, in_axes=(None, 0, 0, None))
    v_ctrl = jax.vmap(controller, in_axes=(0, 0, None))

    @jax.jit
    def rollout(key: jax.Array, params: EnvParams) -> RolloutResult:
        obs, state = v_reset(jax.random.split(key, n_airspaces), params)
        zeros = jnp.zeros((n_airspaces, limits.max_uavs))

        def cond(carry):
            _, state, _, _, t = carry
            return (t < params.physics.max_steps) & jnp.any(state.flying)

        def body(carry):
            obs, state, ret, hit_uav, t = carry
            action = v_ctrl(state, obs, params)
            obs, state, reward, _, _, info = v_step(key, state, action, params)
            return obs, state, ret + reward, hit_uav | info["collided_uav"], t + 1

        _, state, ret, hit_uav, t = jax.lax.while_loop(
            cond, body, (obs, state, zeros, zeros.astype(bool), jnp.zeros((), jnp.int32))
        )
        return RolloutResult(state=state, episode_return=ret, collided_uav=hit_uav, steps=t)

    return rollout
