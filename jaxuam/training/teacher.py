"""The planner as a privileged teacher inside the jitted training chunk.

For every airspace of a group the teacher is the ``planner`` controller (``jaxuam.control.
planner``) bound to the group's limits: the shortest route around every zone, flown at the
fastest safe speed, other UAVs resolved by MVP. Its memory (every UAV's route) is planned once
per episode. An airspace that reset in a step is *pending* until its new route is planned; one
pending airspace per group is planned per step (``refresh``, skipped when none is pending), so a
step pays for a route only when an episode starts, and a pending airspace is flown and
labelled as if it had no teacher (its labels are marked unknown).

``act`` gives the teacher's action on the same state as the student, turned into the policy's
action frame (``ObsLayout.from_world``) and clipped to the action box. The learner uses it as a
cloning label (``DDPGConfig.bc_weight``); the loop lets the teacher fly the start of episodes
(``roll_in_steps``) or whole airspaces (``teacher_share``); ``schedule`` says how much of each at
a given environment step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxuam.agents.ddpg import DDPGConfig
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvLimits, EnvParams
from jaxuam.control.base import Memory
from jaxuam.control.planner import Planner, advance
from jaxuam.layouts import get_layout


@struct.dataclass
class TeacherState:
    """The teacher's memory of every airspace of a group.

    Attributes:
        memory: the planner's memory, batched over the group's airspaces: routes
            ``(E, U, W, 2)`` and next waypoints ``(E, U)``.
        pending: (E,) the airspace's route for its current episode is not planned yet.
    """

    memory: Memory
    pending: jax.Array


def make_teacher(limits: EnvLimits, traffic: str = "full") -> Planner:
    """The teacher of a group with static ``limits``: the planner bound to them.

    ``traffic`` (``DDPGConfig.teacher_traffic``): ``"radar"`` resolves other UAVs only as the
    pilot's radar shows them.
    """
    return Planner(limits=limits, traffic=traffic)


def init_teacher(planner: Planner, state: AirspaceState, params: EnvParams) -> TeacherState:
    """Routes for every airspace of ``state`` (batched over airspaces); none pending."""
    memory = jax.vmap(lambda s: planner.init(s, params))(state)
    return TeacherState(memory, jnp.zeros(state.time.shape, bool))


def refresh(planner: Planner, teacher: TeacherState, state: AirspaceState,
            params: EnvParams) -> TeacherState:
    """Plan the route of the first pending airspace of ``state``, if any is pending."""

    def plan_one(t: TeacherState) -> TeacherState:
        e = jnp.argmax(t.pending)
        fresh = planner.init(jax.tree_util.tree_map(lambda x: x[e], state), params)
        memory = jax.tree_util.tree_map(lambda all_, one: all_.at[e].set(one), t.memory, fresh)
        return TeacherState(memory, t.pending.at[e].set(False))

    return jax.lax.cond(jnp.any(teacher.pending), plan_one, lambda t: t, teacher)


def act(planner: Planner, obs_layout: str, teacher: TeacherState, state: AirspaceState,
        params: EnvParams) -> tuple[jax.Array, TeacherState]:
    """(E, U, 2) the teacher's actions in the policy's frame, in [-1, 1]; its memory moved on."""
    world, memory = jax.vmap(lambda m, s: planner.act(None, m, s, None, params))(
        teacher.memory, state)
    to_policy = get_layout(obs_layout).from_world
    label = jnp.clip(jax.vmap(to_policy)(state, world), -1.0, 1.0)
    return label, teacher.replace(memory=memory)


def follow(teacher: TeacherState, state: AirspaceState) -> TeacherState:
    """The memory's next waypoints moved on to ``state``'s positions (no action computed)."""
    waypoints, nxt = teacher.memory
    return teacher.replace(memory=(waypoints, jax.vmap(advance)(waypoints, nxt, state.pos)))


def mark_resets(teacher: TeacherState, new_state: AirspaceState) -> TeacherState:
    """Airspaces whose step started a new episode (time 0 after the step) become pending."""
    return teacher.replace(pending=teacher.pending | (new_state.time == 0))


def schedule(config: DDPGConfig, env_steps: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(bc, q_weight, roll_in)`` at ``env_steps`` parallel steps.

    ``bc``: the cloning weight, ``bc_weight`` shrinking linearly to ``bc_floor`` over
    ``teacher_decay_steps``;
    ``q_weight``: 0 during the critic's warm-up, then 1; ``roll_in``: the steps of an episode the
    teacher flies, ``roll_in_steps`` shrinking the same way. While the actor is frozen
    (``actor_freeze_steps``) ``bc`` and ``q_weight`` are both 0.
    """
    left = jnp.clip(1.0 - env_steps / config.teacher_decay_steps, 0.0, 1.0)
    q_weight = jnp.where(env_steps < config.critic_warmup_steps, 0.0, 1.0)
    bc = config.bc_floor + (config.bc_weight - config.bc_floor) * left
    moving = jnp.where(actor_moves(config, env_steps), 1.0, 0.0)
    return bc * moving, q_weight * moving, config.roll_in_steps * left


def actor_moves(config: DDPGConfig, env_steps: jax.Array) -> jax.Array:
    """Whether the actor is updated at ``env_steps`` parallel steps (not during its freeze)."""
    return env_steps >= config.actor_freeze_steps


def teacher_flies(config: DDPGConfig, teacher: TeacherState, state: AirspaceState,
                  roll_in: jax.Array) -> jax.Array:
    """(E,) airspaces whose UAVs fly the teacher's action this step.

    The first ``teacher_share`` of the group's airspaces always, the others in the roll-in; never
    one whose route is pending.
    """
    n_envs = teacher.pending.shape[0]
    share = jnp.arange(n_envs) < round(config.teacher_share * n_envs)
    return (share | (state.time < roll_in)) & ~teacher.pending
