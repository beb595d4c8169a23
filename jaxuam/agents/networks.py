"""Actor and critic MLPs (paper, DDPG steps 1-2: two hidden layers, 300 then 400 units)."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

FINAL_INIT_SCALE = 3e-3
"""The actor's final-layer weights are drawn from U(-3e-3, 3e-3) (DDPG, Lillicrap et al. 2016)."""


def symmetric_uniform(scale: float = FINAL_INIT_SCALE) -> nn.initializers.Initializer:
    """Initializer drawing from U(-scale, scale), unlike ``nn.initializers.uniform``'s [0, scale)."""

    def init(key: jax.Array, shape, dtype=jnp.float32) -> jax.Array:
        return jax.random.uniform(key, shape, dtype, minval=-scale, maxval=scale)

    return init


class Actor(nn.Module):
    """Deterministic policy: observation (..., obs_size) -> action (..., 2) in [-1, 1] (tanh).

    The environment scales the action to +-0.3 g per axis (paper Eq. 4).
    """

    hidden: Sequence[int] = (300, 400)
    action_dim: int = 2

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        """Return the action for ``obs``."""
        x = obs
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        # Small final weights of both signs: the initial policy outputs near-zero accelerations.
        return jnp.tanh(nn.Dense(self.action_dim, kernel_init=symmetric_uniform())(x))


class Critic(nn.Module):
    """Action value Q(s, a): observation (..., obs_size) and action (..., 2) -> (...,)."""

    hidden: Sequence[int] = (300, 400)

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """Return Q(obs, action)."""
        x = jnp.concatenate([obs, action], axis=-1)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(1)(x)[..., 0]
