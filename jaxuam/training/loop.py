"""The jitted training loop of one lane (PureJaxRL's ``make_train`` shape).

``make_train`` returns two pure functions: ``init(key, params)`` and ``chunk(state, params)``, a
``lax.scan`` of ``chunk_steps`` iterations. One iteration: exploration, the auto-resetting
environment step of ``n_envs`` airspaces, replay writes (every flying UAV is one transition),
``updates_per_step`` sampled gradient updates once the buffer holds ``learning_starts``
transitions, and the metric sums of ``METRIC_KEYS``. Time-outs bootstrap, events do not.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxuam.agents.ddpg import DDPG, AgentState
from jaxuam.agents.replay import ReplayBuffer, Transition, add, init_buffer, sample
from jaxuam.airspace.env import AirspaceEnv, AutoResetEnv
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import ACTION_SIZE, EnvLimits, EnvParams
from jaxuam.training.config import TrainConfig

METRIC_KEYS = (
    "episodes", "arrived", "collided", "entered_ppz", "exited", "timed_out", "return_sum",
    "critic_loss", "actor_loss", "q_mean", "updates", "uav_steps",
)
"""Per-chunk sums produced inside ``jit`` (losses and Q summed over updates)."""


@struct.dataclass
class TrainState:
    """Everything a run needs to continue: one pytree per lane."""

    agent: AgentState
    buffer: ReplayBuffer
    env_state: AirspaceState
    obs: jax.Array
    ep_return: jax.Array
    env_steps: jax.Array
    key: jax.Array


def transitions(obs: jax.Array, action: jax.Array, reward: jax.Array, info: dict,
                term: jax.Array, gamma: float) -> Transition:
    """One step of every UAV slot of every airspace as a flat batch of transitions."""
    size = obs.shape[-1]
    return Transition(
        obs=obs.reshape(-1, size),
        action=action.reshape(-1, ACTION_SIZE),
        reward=reward.reshape(-1),
        next_obs=info["final_obs"].reshape(-1, size),
        discount=(gamma * (1.0 - term.astype(jnp.float32))).reshape(-1),
    )


def step_metrics(info: dict, ended: jax.Array, ep_return: jax.Array) -> dict:
    """One step's episode-end counts, returns and flying-UAV transitions (float32 sums)."""
    f32 = lambda x: jnp.sum(x.astype(jnp.float32))  # noqa: E731
    return {
        "episodes": f32(ended),
        "uav_steps": f32(info["flying"]),
        **{k: f32(info[k]) for k in ("arrived", "collided", "entered_ppz", "exited", "timed_out")},
        "return_sum": jnp.sum(jnp.where(ended, ep_return, 0.0)),
    }


def make_train(config: TrainConfig, limits: EnvLimits):
    """Build ``init(key, params) -> TrainState`` and ``chunk(state, params) -> (state, metrics)``.

    Both are pure and unbatched (one lane); ``metrics`` holds the per-chunk sums of ``METRIC_KEYS``.
    """
    learner = DDPG(config.ddpg, limits.obs_size)
    env = AutoResetEnv(AirspaceEnv(limits))
    n_envs, n_updates = config.n_envs, config.ddpg.updates_per_step

    def init(key: jax.Array, params: EnvParams) -> TrainState:
        k_agent, k_env, k_run = jax.random.split(key, 3)
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(
            jax.random.split(k_env, n_envs), params
        )
        return TrainState(
            agent=learner.init(k_agent),
            buffer=init_buffer(config.ddpg.buffer_size, limits.obs_size, ACTION_SIZE),
            env_state=env_state, obs=obs, ep_return=jnp.zeros((n_envs, limits.max_uavs)),
            env_steps=jnp.zeros((), jnp.int32), key=k_run,
        )

    def learn(agent: AgentState, buffer: ReplayBuffer, key: jax.Array) -> tuple[AgentState, dict]:
        def updates(agent):
            def one(agent, k):
                return learner.update(agent, sample(buffer, k, config.ddpg.batch_size))

            agent, m = jax.lax.scan(one, agent, jax.random.split(key, n_updates))
            return agent, jax.tree_util.tree_map(jnp.sum, m)

        def no_updates(agent):
            zero = jnp.zeros((), jnp.float32)
            return agent, {"critic_loss": zero, "actor_loss": zero, "q_mean": zero}

        ready = buffer.size >= config.learning_starts
        agent, m = jax.lax.cond(ready, updates, no_updates, agent)
        return agent, {**m, "updates": jnp.where(ready, float(n_updates), 0.0)}

    def iteration(ts: TrainState, params: EnvParams) -> tuple[TrainState, dict]:
        key, k_act, k_env, k_upd = jax.random.split(ts.key, 4)
        action = learner.explore(k_act, ts.agent.actor, ts.obs, ts.env_steps)
        obs, env_state, reward, term, trunc, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k_env, n_envs), ts.env_state, action, params
        )
        valid = info["flying"]
        batch = transitions(ts.obs, action, reward, info, term, config.ddpg.gamma)
        buffer = add(ts.buffer, batch, valid.reshape(-1))
        agent, m = learn(ts.agent, buffer, k_upd)
        ended = valid & (term | trunc)
        ep_return = ts.ep_return + jnp.where(valid, reward, 0.0)
        new = TrainState(
            agent=agent, buffer=buffer, env_state=env_state, obs=obs,
            ep_return=jnp.where(ended, 0.0, ep_return), env_steps=ts.env_steps + 1, key=key,
        )
        return new, {**step_metrics(info, ended, ep_return), **m}

    def chunk(ts: TrainState, params: EnvParams) -> tuple[TrainState, dict]:
        ts, m = jax.lax.scan(lambda s, _: iteration(s, params), ts, None, length=config.chunk_steps)
        return ts, jax.tree_util.tree_map(jnp.sum, m)

    return init, chunk
