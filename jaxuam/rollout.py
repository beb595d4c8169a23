"""Closed-loop episodes of a controller in many airspaces at once: one jitted ``while_loop``.

The loop stops as soon as no UAV in any airspace is flying (or after ``max_steps``), so short
episodes do not pay for 800 steps. Per-UAV outcome counts are accumulated inside the loop.
"""

from __future__ import annotations

from collections.abc import Callable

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


def _make(limits: EnvLimits, controller, n_airspaces: int):
    """A jitted ``rollout(key, params, extra)``; ``controller(state, obs, params, extra)``."""
    env = AirspaceEnv(limits)
    v_reset = jax.vmap(env.reset, in_axes=(0, None))
    v_step = jax.vmap(env.step, in_axes=(None, 0, 0, None))
    v_ctrl = jax.vmap(controller, in_axes=(0, 0, None, None))

    @jax.jit
    def rollout(key: jax.Array, params: EnvParams, extra) -> RolloutResult:
        obs, state = v_reset(jax.random.split(key, n_airspaces), params)
        zeros = jnp.zeros((n_airspaces, limits.max_uavs))

        def cond(carry):
            _, state, _, _, t = carry
            return (t < params.physics.max_steps) & jnp.any(state.flying)

        def body(carry):
            obs, state, ret, hit_uav, t = carry
            action = v_ctrl(state, obs, params, extra)
            obs, state, reward, _, _, info = v_step(key, state, action, params)
            return obs, state, ret + reward, hit_uav | info["collided_uav"], t + 1

        _, state, ret, hit_uav, t = jax.lax.while_loop(
            cond, body, (obs, state, zeros, zeros.astype(bool), jnp.zeros((), jnp.int32))
        )
        return RolloutResult(state=state, episode_return=ret, collided_uav=hit_uav, steps=t)

    return rollout


def make_rollout(limits: EnvLimits, controller: Controller, n_airspaces: int):
    """Build a jitted ``rollout(key, params) -> RolloutResult`` over ``n_airspaces`` airspaces."""
    fn = _make(limits, lambda state, obs, params, _: controller(state, obs, params), n_airspaces)
    return lambda key, params: fn(key, params, None)


def make_policy_rollout(limits: EnvLimits, act: Callable, n_airspaces: int):
    """Build a jitted ``rollout(key, params, policy_params)`` for a network policy.

    ``act(policy_params, obs)`` maps observations (U, 8) to actions; the parameters are a traced
    argument, so one compiled rollout serves every policy of the same architecture.
    """
    return _make(limits, lambda state, obs, params, pp: act(pp, obs), n_airspaces)
