"""Actor and critic MLPs (paper, DDPG steps 1-2: two hidden layers, 300 then 400 units)."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


class Actor(nn.Module):
    """Deterministic policy: observation (..., 8) -> action (..., 2) in [-1, 1] (tanh).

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
        # Small final weights: the initial policy outputs near-zero accelerations.
        init = nn.initializers.uniform(scale=3e-3)
        return jnp.tanh(nn.Dense(self.action_dim, kernel_init=init)(x))


class Critic(nn.Module):
    """Action value Q(s, a): observation (..., 8) and action (..., 2) -> (...,)."""

    hidden: Sequence[int] = (300, 400)

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """Return Q(obs, action)."""
        x = jnp.concatenate([obs, action], axis=-1)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(1)(x)[..., 0]
