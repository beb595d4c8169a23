"""DDPG (paper, Method: steps 1-15): agent state, action selection and one gradient update.

The critic minimises ``(r + discount * Q'(s', mu'(s')) - Q(s, a))^2`` (``discount`` is 0 on
termination, gamma otherwise: time-outs bootstrap); the actor ascends ``Q(s, mu(s))``; the target
networks follow ``theta' <- tau theta + (1 - tau) theta'`` (tau = 1: the targets are copies).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxuam.agents.networks import Actor, Critic
from jaxuam.agents.replay import Transition
from jaxuam.config import ACTION_SIZE


@dataclass(frozen=True)
class DDPGConfig:
    """Hyper-parameters of the learner (all static: they pick the compiled program).

    Attributes:
        hidden: hidden-layer widths of actor and critic (paper: 300, 400).
        gamma: discount factor (Table 1: 0.9).
        tau: soft target-update rate (Table 1 prints 1: targets are hard copies).
        lr_actor, lr_critic: Adam learning rates (Table 1: 5e-5, 5e-4).
        batch_size: transitions per gradient update.
        buffer_size: replay capacity in transitions (Table 1: 1e7).
        max_grad_norm: gradient-norm clip (0: none).
        exploration: "gaussian" (action noise) or "epsilon" (the paper's epsilon-greedy).
        noise_std: std of the Gaussian action noise, in action units ([-1, 1]).
        eps_start, eps_end, eps_decay_steps: epsilon-greedy schedule (linear, in env steps).
        updates_per_step: gradient updates after every parallel environment step.
    """

    hidden: tuple[int, ...] = (300, 400)
    gamma: float = 0.9
    tau: float = 1.0
    lr_actor: float = 5e-5
    lr_critic: float = 5e-4
    batch_size: int = 256
    buffer_size: int = 10_000_000
    max_grad_norm: float = 0.0
    exploration: str = "epsilon"
    noise_std: float = 0.2
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_decay_steps: int = 10_000
    updates_per_step: int = 1

    def __post_init__(self) -> None:
        for name in ("batch_size", "buffer_size", "eps_decay_steps", "updates_per_step"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        for name in ("gamma", "tau", "lr_actor", "lr_critic", "max_grad_norm", "noise_std",
                     "eps_start", "eps_end"):
            value = getattr(self, name)
            number = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not number or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        if not self.hidden or not all(isinstance(w, int) and w >= 1 for w in self.hidden):
            raise ValueError(f"hidden must be a list of layer widths >= 1, got {self.hidden!r}")
        if self.exploration not in ("gaussian", "epsilon"):
            raise ValueError(f"exploration must be 'gaussian' or 'epsilon', got {self.exploration!r}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")

    def replace(self, **changes) -> DDPGConfig:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


@struct.dataclass
class AgentState:
    """Online and target parameters and optimiser states."""

    actor: dict
    critic: dict
    target_actor: dict
    target_critic: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState


def _optimizer(lr: float, max_grad_norm: float) -> optax.GradientTransformation:
    adam = optax.adam(lr)
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), adam) if max_grad_norm else adam


class DDPG:
    """The learner: pure functions over ``AgentState`` for one ``DDPGConfig`` and observation size."""

    def __init__(self, config: DDPGConfig, obs_size: int):
        self.config, self.obs_size = config, obs_size
        self.actor = Actor(hidden=config.hidden, action_dim=ACTION_SIZE)
        self.critic = Critic(hidden=config.hidden)
        self.actor_tx = _optimizer(config.lr_actor, config.max_grad_norm)
        self.critic_tx = _optimizer(config.lr_critic, config.max_grad_norm)

    def init(self, key: jax.Array) -> AgentState:
        """Random online networks; targets start as copies (paper, step 3)."""
        k_a, k_c = jax.random.split(key)
        obs = jnp.zeros((1, self.obs_size))
        actor = self.actor.init(k_a, obs)
        critic = self.critic.init(k_c, obs, jnp.zeros((1, ACTION_SIZE)))
        return AgentState(
            actor=actor, critic=critic, target_actor=actor, target_critic=critic,
            actor_opt=self.actor_tx.init(actor), critic_opt=self.critic_tx.init(critic),
        )

    def act(self, actor_params: dict, obs: jax.Array) -> jax.Array:
        """Greedy action of the policy, in [-1, 1]."""
        return self.actor.apply(actor_params, obs)

    def explore(self, key: jax.Array, actor_params: dict, obs: jax.Array,
                env_steps: jax.Array) -> jax.Array:
        """Exploratory action: Gaussian noise, or a uniform random action with probability eps."""
        cfg = self.config
        greedy = self.act(actor_params, obs)
        k_noise, k_eps = jax.random.split(key)
        if cfg.exploration == "gaussian":
            noise = cfg.noise_std * jax.random.normal(k_noise, greedy.shape)
            return jnp.clip(greedy + noise, -1.0, 1.0)
        frac = jnp.clip(env_steps / cfg.eps_decay_steps, 0.0, 1.0)
        eps = cfg.eps_start + frac * (cfg.eps_end - cfg.eps_start)
        random_action = jax.random.uniform(k_noise, greedy.shape, minval=-1.0, maxval=1.0)
        take_random = jax.random.uniform(k_eps, greedy.shape[:-1] + (1,)) < eps
        return jnp.where(take_random, random_action, greedy)

    def update(self, state: AgentState, batch: Transition) -> tuple[AgentState, dict]:
        """One critic and one actor gradient step, then the target update.

        Returns (new state, metrics: critic_loss, actor_loss, q_mean).
        """
        cfg = self.config
        next_a = self.actor.apply(state.target_actor, batch.next_obs)
        next_q = self.critic.apply(state.target_critic, batch.next_obs, next_a)
        target = jax.lax.stop_gradient(batch.reward + batch.discount * next_q)

        def critic_loss(critic_params):
            q = self.critic.apply(critic_params, batch.obs, batch.action)
            return jnp.mean((q - target) ** 2), q

        (c_loss, q), c_grad = jax.value_and_grad(critic_loss, has_aux=True)(state.critic)
        c_upd, critic_opt = self.critic_tx.update(c_grad, state.critic_opt, state.critic)
        critic = optax.apply_updates(state.critic, c_upd)

        def actor_loss(actor_params):
            a = self.actor.apply(actor_params, batch.obs)
            return -jnp.mean(self.critic.apply(critic, batch.obs, a))

        a_loss, a_grad = jax.value_and_grad(actor_loss)(state.actor)
        a_upd, actor_opt = self.actor_tx.update(a_grad, state.actor_opt, state.actor)
        actor = optax.apply_updates(state.actor, a_upd)
        new = AgentState(
            actor=actor, critic=critic,
            target_actor=soft_update(state.target_actor, actor, cfg.tau),
            target_critic=soft_update(state.target_critic, critic, cfg.tau),
            actor_opt=actor_opt, critic_opt=critic_opt,
        )
        return new, {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": jnp.mean(q)}


def soft_update(target: dict, online: dict, tau: float) -> dict:
    """``tau * online + (1 - tau) * target`` leaf by leaf (tau = 1 copies the online network)."""
    if tau == 1.0:
        return online
    return jax.tree_util.tree_map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)
