"""The jitted training loop of one lane (PureJaxRL's ``make_train`` shape).

``make_train`` returns two pure functions: ``init(key, tables)`` and ``chunk(state, tables)``, a
``lax.scan`` of ``chunk_steps`` iterations followed, every ``eval_every`` chunks, by a greedy
evaluation inside the same program. One iteration: exploration, the auto-resetting step of every
group's airspaces (a resetting airspace draws its next cell of the mixture, ``training.mixture``),
replay writes (every flying UAV is one transition, n-step with ``n_step > 1``),
``updates_per_step`` sampled gradient updates once the buffer holds ``learning_starts``
transitions, and the metric sums of ``METRIC_KEYS``. Time-outs bootstrap, events do not.

``tables`` holds one stacked params table per group (the lane's reward kind in it).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxuam.agents.ddpg import DDPG, AgentState, DDPGConfig
from jaxuam.agents.networks import NetSpec
from jaxuam.agents.nstep import Window, init_window, push
from jaxuam.agents.replay import Replay, Transition
from jaxuam.airspace.env import AirspaceEnv, AutoResetEnv
from jaxuam.airspace.sensing import world_action
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import ACTION_SIZE, REWARD_KINDS
from jaxuam.control.policy import read_plan
from jaxuam.evaluation.tally import OUTCOMES
from jaxuam.layouts import get_layout
from jaxuam.training import solo_replay, teacher
from jaxuam.training.config import TrainConfig
from jaxuam.training.inloop_eval import EvalSet, evaluate_greedy
from jaxuam.training.mixture import BuiltGroup, draw_rows, pick
from jaxuam.training.separation_cost import separation_cost, uav_neighbours
from jaxuam.training.shaping import shaping
from jaxuam.training.teacher import TeacherState, init_teacher, make_teacher

METRIC_KEYS = (
    "episodes", *OUTCOMES, "return_sum",
    "critic_loss", "actor_loss", "q_mean", "updates", "uav_steps",
)
"""Per-chunk sums produced inside ``jit`` (losses and Q summed over updates)."""


UNSCORED = -2.0
"""``TrainState.best_score`` before the first in-loop evaluation: below every score (>= 0) and
every margin (>= -1)."""


def was_evaluated(best_score: float, keep_by: str) -> bool:
    """Whether a lane's kept policy is one an in-loop evaluation chose.

    A run written before ``UNSCORED`` marked an unevaluated score with -1.
    """
    return best_score >= 0.0 if keep_by == "score" else best_score > UNSCORED


@struct.dataclass
class GroupState:
    """One group's airspaces: their states, observations, running returns and teacher.

    ``teacher`` (``training.teacher``) is ``None`` unless the run teaches, shapes by the route or
    its layout shows the flight plan; ``obs`` is the environment's (a plan's values are written
    into it at the start of each step, from the teacher's routes).
    """

    env_state: AirspaceState
    obs: jax.Array
    ep_return: jax.Array
    teacher: TeacherState | None = None


@struct.dataclass
class TrainState:
    """Everything a run needs to continue: one pytree per lane.

    ``best`` is the policy (actor variables) with the best in-loop evaluation so far and
    ``best_score`` its summary by ``TrainConfig.keep_by`` (``UNSCORED`` before the first);
    ``chunks`` counts chunks done.
    ``anchor``: the actor the run started from, which ``DDPGConfig.anchor_weight`` pulls toward
    (``None`` without it; a transfer source replaces the fresh actor it starts as).
    """

    agent: AgentState
    buffer: Replay
    groups: tuple[GroupState, ...]
    window: Window | None
    env_steps: jax.Array
    key: jax.Array
    best: dict
    best_score: jax.Array
    chunks: jax.Array
    anchor: dict | None = None


def transitions(obs: jax.Array, action: jax.Array, reward: jax.Array, info: dict,
                term: jax.Array, gamma: float, label: jax.Array | None = None,
                labelled: jax.Array | None = None) -> Transition:
    """One step of every UAV slot of every airspace as a flat batch of transitions.

    ``label`` (E, U, 2) and ``labelled`` (E, U) are the teacher's, when the learner clones.
    """
    size = obs.shape[-1]
    flat = lambda x, *tail: None if x is None else x.reshape(-1, *tail)  # noqa: E731
    return Transition(
        obs=obs.reshape(-1, size),
        action=action.reshape(-1, ACTION_SIZE),
        reward=reward.reshape(-1),
        next_obs=info["final_obs"].reshape(-1, size),
        discount=(gamma * (1.0 - term.astype(jnp.float32))).reshape(-1),
        label=flat(label, ACTION_SIZE),
        labelled=flat(None if labelled is None else labelled.astype(jnp.float32)),
    )


def step_metrics(info: dict, ended: jax.Array, ep_return: jax.Array) -> dict:
    """One step's episode-end counts, returns and flying-UAV transitions (float32 sums)."""
    f32 = lambda x: jnp.sum(x.astype(jnp.float32))  # noqa: E731
    return {
        "episodes": f32(ended),
        "uav_steps": f32(info["flying"]),
        **{k: f32(info[k]) for k in OUTCOMES},
        "return_sum": jnp.sum(jnp.where(ended, ep_return, 0.0)),
    }


def _sum_dicts(dicts: list[dict]) -> dict:
    return jax.tree_util.tree_map(lambda *xs: sum(xs), *dicts)


def uses_teacher(config: TrainConfig) -> bool:
    """Whether the run carries the planner's routes.

    It does if it teaches, shapes by the route, or its layout shows the flight plan
    (``ObsLayout.needs_plan``).
    """
    return (config.ddpg.teaches or config.reward == "route"
            or get_layout(config.obs_layout).needs_plan)


def _reset_group(g: BuiltGroup, env: AutoResetEnv, table, key: jax.Array,
                 teaches: bool) -> GroupState:
    """Fresh airspaces of one group, each drawn from its own cell of the group's table."""
    k_env, k_row = jax.random.split(key)
    rows = draw_rows(k_row, g.weights, g.n_envs)
    obs, env_state = jax.vmap(lambda kk, r: env.reset(kk, pick(table, r)))(
        jax.random.split(k_env, g.n_envs), rows)
    teacher = (init_teacher(make_teacher(g.limits), env_state, g.base_of(table))
               if teaches else None)
    return GroupState(env_state, obs, jnp.zeros((g.n_envs, g.limits.max_uavs)), teacher)


def _teach(cfg: DDPGConfig, g: BuiltGroup, base, t: TeacherState, state: AirspaceState,
           action: jax.Array, env_steps: jax.Array, key: jax.Array):
    """The teacher's step on ``state``: (its state, its labels or ``None``, the action to fly).

    Its routes are refreshed before (``teacher.refresh``).
    """
    if not cfg.teaches:  # the route's potential or the plan only
        return teacher.follow(t, state), None, action
    label, t = teacher.act(make_teacher(g.limits, cfg.teacher_traffic), g.limits.obs_layout, t,
                           state, base)
    roll_in = teacher.schedule(cfg, env_steps)[2]
    flies = teacher.teacher_flies(cfg, t, state, roll_in)
    noisy = jnp.clip(label + cfg.noise_std * jax.random.normal(key, label.shape), -1.0, 1.0)
    return t, label, jnp.where(flies[:, None, None], noisy, action)


def _labelled(cfg: DDPGConfig, g: BuiltGroup, base, t: TeacherState, obs: jax.Array,
              valid: jax.Array) -> jax.Array:
    """(E, U) which UAVs' labels are cloned.

    Those of the airspaces whose route is known, and with ``teacher_where="alone"`` only of the
    UAVs whose radar (``obs``) shows no other UAV.
    """
    known = jnp.broadcast_to(~t.pending[:, None], valid.shape)
    if cfg.teacher_where == "everywhere":
        return known
    return known & ~jnp.any(uav_neighbours(g.limits.layout, obs, base)[2], axis=-1)


def _planned(g: BuiltGroup, base, t: TeacherState, obs: jax.Array, pos: jax.Array,
             state: AirspaceState) -> jax.Array:
    """``obs`` (E, U, size) of UAVs at ``pos`` with the teacher's routes as their flight plans.

    Only for a layout that shows a plan (``jaxuam.airspace.plan``); an airspace whose route is
    pending keeps the direct route. ``state`` gives the destinations and which UAVs are present.
    """
    layout = g.limits.layout
    if not layout.needs_plan:
        return obs
    known = state.active & ~t.pending[:, None]
    return jax.vmap(lambda o, m, p, d, k: read_plan(layout, o, m, p, d, base, k)[0])(
        obs, t.memory, pos, state.dest, known)


def _step_group(learner: DDPG, config: TrainConfig, g: BuiltGroup, env: AutoResetEnv, table,
                gs: GroupState, agent: AgentState, key: jax.Array, env_steps: jax.Array):
    """One exploratory step of a group: (new group state, transitions, valid, ended, metrics)."""
    k_act, k_env, k_row, k_teach = jax.random.split(key, 4)
    gamma = config.ddpg.gamma
    base = g.base_of(table)
    t, label, seen = gs.teacher, None, gs.obs  # seen: what the policy reads (with the plan)
    if t is not None:
        t = teacher.refresh(make_teacher(g.limits), t, gs.env_state, base)
        seen = _planned(g, base, t, seen, gs.env_state.pos, gs.env_state)
    action = learner.explore(k_act, agent, seen, env_steps)  # in the layout's frame: stored
    if t is not None:
        t, label, action = _teach(config.ddpg, g, base, t, gs.env_state, action, env_steps,
                                  k_teach)
    rows = draw_rows(k_row, g.weights, g.n_envs)
    layout = g.limits.obs_layout
    obs, env_state, reward, term, trunc, info = jax.vmap(
        lambda kk, s, a, r: env.step(kk, s, world_action(layout, s, a), base,
                                     reset_params=pick(table, r))
    )(jax.random.split(k_env, g.n_envs), gs.env_state, action, rows)
    valid = info["flying"]
    if config.reward == "route":  # the routes are carried; each lane's own kind says if it pays
        pushed = shaping(t, gs.env_state.pos, info["final_pos"], gamma, base)
        paid = valid & (base.reward.kind == REWARD_KINDS["route"])
        reward = reward + jnp.where(paid, pushed, 0.0)
    if config.los_cost or config.conflict_cost:  # other UAVs too close, as the radar shows them
        cost = separation_cost(g.limits.layout, info["final_obs"], base, config.los_cost,
                               config.conflict_cost)
        reward = reward - jnp.where(valid, cost, 0.0)
    ended = valid & (term | trunc)
    ep_return = gs.ep_return + jnp.where(valid, reward, 0.0)
    if not config.ddpg.clones:  # the buffer keeps labels only for the cloning term
        label = None
    labelled = None if label is None else _labelled(config.ddpg, g, base, t, gs.obs, valid)
    if t is not None:  # the next observation under the same plan (before a reset replans it)
        info = {**info, "final_obs": _planned(g, base, t, info["final_obs"], info["final_pos"],
                                              gs.env_state)}
    batch = transitions(seen, action, reward, info, term, gamma, label, labelled)
    t = None if t is None else teacher.mark_resets(t, env_state)
    new = GroupState(env_state, obs, jnp.where(ended, 0.0, ep_return), t)
    return new, batch, valid.reshape(-1), ended.reshape(-1), step_metrics(info, ended, ep_return)


def _learn(learner: DDPG, config: TrainConfig, agent: AgentState, buffer: Replay,
           key: jax.Array, env_steps: jax.Array,
           anchor: dict | None = None) -> tuple[AgentState, dict]:
    """``updates_per_step`` sampled updates once the buffer holds ``learning_starts``.

    The cloning weight and the critic's warm-up follow ``teacher.schedule`` at ``env_steps``;
    the actor is held during its freeze (``teacher.actor_moves``).
    """
    n_updates = config.ddpg.updates_per_step
    bc, q_weight, _ = teacher.schedule(config.ddpg, env_steps)
    moves = teacher.actor_moves(config.ddpg, env_steps)

    def updates(agent):
        def one(agent, k):
            k_batch, k_noise = jax.random.split(k)
            batch = solo_replay.draw(buffer, k_batch, config.ddpg)
            return learner.update(agent, batch, k_noise, bc, q_weight, anchor, moves)

        agent, m = jax.lax.scan(one, agent, jax.random.split(key, n_updates))
        return agent, jax.tree_util.tree_map(jnp.sum, m)

    def no_updates(agent):
        zero = jnp.zeros((), jnp.float32)
        return agent, {"critic_loss": zero, "actor_loss": zero, "q_mean": zero}

    ready = solo_replay.ready(buffer, config.learning_starts)
    agent, m = jax.lax.cond(ready, updates, no_updates, agent)
    return agent, {**m, "updates": jnp.where(ready, float(n_updates), 0.0)}


def _evaluate_and_keep(learner: DDPG, evals: EvalSet, ts: TrainState,
                       keep_by: str) -> tuple[TrainState, dict]:
    """The in-loop evaluation of the current policy, kept as ``best`` if it is better.

    Better: its ``keep_by`` summary (``eval_score`` or ``eval_margin``) is higher than the kept
    policy's.
    """
    policy = learner.policy_variables(ts.agent)
    m = evaluate_greedy(evals, policy)
    value = m[f"eval_{keep_by}"]
    better = value > ts.best_score
    best = jax.tree_util.tree_map(lambda new, old: jnp.where(better, new, old), policy, ts.best)
    return ts.replace(best=best, best_score=jnp.maximum(ts.best_score, value)), m


def make_train(config: TrainConfig, groups: tuple[BuiltGroup, ...], evals: EvalSet | None = None):
    """Build ``init(key, tables) -> TrainState`` and ``chunk(state, tables) -> (state, metrics)``.

    Both are pure and unbatched (one lane). ``metrics`` holds the per-chunk sums of
    ``METRIC_KEYS``, and with ``evals`` the in-loop evaluation (``eval_*``; NaN in chunks without).
    """
    layout = groups[0].limits.layout
    learner = DDPG(config.ddpg, NetSpec.of(layout))
    envs = tuple(AutoResetEnv(AirspaceEnv(g.limits)) for g in groups)
    n_step = config.ddpg.n_step
    slots = sum(g.n_envs * g.limits.max_uavs for g in groups)
    part = solo_replay.parts(config.ddpg, groups)

    def init(key: jax.Array, tables: tuple) -> TrainState:
        k_agent, k_run, *k_groups = jax.random.split(key, 2 + len(groups))
        states = tuple(_reset_group(g, env, t, k, uses_teacher(config))
                       for g, env, t, k in zip(groups, envs, tables, k_groups, strict=True))
        agent = learner.init(k_agent)
        labels = config.ddpg.clones
        window = (init_window(n_step, slots, layout.size, ACTION_SIZE, labels)
                  if n_step > 1 else None)
        buffer = solo_replay.init_replay(config.ddpg, part, layout.size, ACTION_SIZE, labels)
        return TrainState(
            agent=agent, buffer=buffer,
            groups=states, window=window, env_steps=jnp.zeros((), jnp.int32), key=k_run,
            best=learner.policy_variables(agent), best_score=jnp.full((), UNSCORED),
            chunks=jnp.zeros((), jnp.int32),
            anchor=agent.actor if config.ddpg.anchor_weight > 0 else None,
        )

    def iteration(ts: TrainState, tables: tuple) -> tuple[TrainState, dict]:
        key, k_upd, *k_groups = jax.random.split(ts.key, 2 + len(groups))
        out = [_step_group(learner, config, g, env, t, gs, ts.agent, k, ts.env_steps)
               for g, env, t, gs, k in zip(groups, envs, tables, ts.groups, k_groups, strict=True)]
        batch = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *[o[1] for o in out])
        valid = jnp.concatenate([o[2] for o in out])
        ended = jnp.concatenate([o[3] for o in out])
        window, batch_n, valid_n = ts.window, batch, valid
        if window is not None:
            window, batch_n, valid_n = push(window, batch, valid, ended)
        agent = learner.update_obs_stats(ts.agent, batch.obs, valid)
        buffer = solo_replay.write(ts.buffer, batch_n, valid_n, part)
        agent, m = _learn(learner, config, agent, buffer, k_upd, ts.env_steps, ts.anchor)
        new = ts.replace(agent=agent, buffer=buffer, groups=tuple(o[0] for o in out),
                         window=window, env_steps=ts.env_steps + 1, key=key)
        return new, {**_sum_dicts([o[4] for o in out]), **m}

    def chunk(ts: TrainState, tables: tuple) -> tuple[TrainState, dict]:
        ts, m = jax.lax.scan(lambda s, _: iteration(s, tables), ts, None, length=config.chunk_steps)
        m = jax.tree_util.tree_map(jnp.sum, m)
        ts = ts.replace(chunks=ts.chunks + 1)
        if evals is not None:
            due = (ts.chunks % config.eval_every == 0) | (ts.chunks == evals.last_chunk)
            ts, m_eval = jax.lax.cond(
                due, lambda s: _evaluate_and_keep(learner, evals, s, config.keep_by),
                lambda s: (s, evals.skipped()), ts)
            m = {**m, **m_eval}
        return ts, m

    return init, chunk
