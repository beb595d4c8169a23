"""DDPG (paper, Method: steps 1-15) and TD3's fixes as switches: agent state, acting, one update.

The critic minimises ``(y - Q(s, a))^2`` with ``y = r + discount * Q'(s', mu'(s'))`` (``discount``
is 0 on termination and gamma^m after m steps otherwise, m = 1 or the n-step return's length:
time-outs bootstrap); the actor ascends ``Q(s, mu(s))``; the target networks follow
``theta' <- tau theta + (1 - tau) theta'`` (tau = 1: the targets are copies).

Switches (``DDPGConfig``; each is off in the paper's preset): running observation standardisation
(``obs_norm``), LayerNorm in the critic (``critic_layernorm``), and TD3's three fixes (Fujimoto et
al. 2018): clipped double-Q (``twin_critics``: ``y`` uses the smaller of two target critics),
target-policy smoothing (``target_noise``: clipped Gaussian noise on ``mu'(s')``) and a delayed
actor (``policy_delay``: the actor and the targets move once every that many critic updates).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxuam.agents.networks import Actor, Critic, NetSpec
from jaxuam.agents.normalizer import Stats, as_variables, init_stats, update_stats
from jaxuam.agents.replay import Transition
from jaxuam.config import ACTION_SIZE, TRAFFIC_VIEWS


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
        encoder_features: width of the set encoder of a layout with slot sets (radar).
        obs_norm: standardise observations with running statistics.
        critic_layernorm: LayerNorm after every hidden layer of the critic.
        twin_critics: two critics, the target from the smaller (clipped double-Q).
        target_noise: std of the target-policy smoothing noise (0: none), action units.
        target_noise_clip: the smoothing noise is clipped to +-this.
        policy_delay: critic updates per actor and target update (1: every update).
        n_step: rewards summed before bootstrapping (1: one-step TD).
        bc_weight: the planner as teacher (``jaxuam.training.teacher``): weight of the behaviour-
            cloning term ``mean |mu(s) - teacher(s)|^2`` beside ``-Q / mean|Q|`` in the actor
            loss (TD3+BC's form) at the start, shrinking linearly to 0 over
            ``teacher_decay_steps`` (0: no cloning).
        roll_in_steps: the teacher flies the first this many steps of every episode at the start,
            shrinking linearly to 0 over ``teacher_decay_steps`` (0: no roll-in).
        teacher_share: share of the airspaces the teacher flies throughout, so that about this
            share of every batch is the teacher's transitions (0: none).
        critic_warmup_steps: environment steps in which the actor learns by cloning alone while
            the critic learns the teacher's returns (needs ``bc_weight > 0``).
        bc_q_filter: clone a label only where the first critic rates it above the actor's own
            action (the Q-filter of Nair et al. 2018), so that what the student cannot imitate
            from what it sees is not averaged in (needs ``bc_weight > 0``).
        teacher_decay_steps: environment steps over which cloning and roll-in shrink to 0.
        actor_freeze_steps: environment steps in which the actor does not move (both its loss
            terms weighted 0) while the critics learn its returns: for a run that starts from a
            trained policy with fresh critics (``train.py --init-from`` a policy folder), whose
            first updates would otherwise follow an untrained critic.
        anchor_weight: weight of a term ``mean |mu(s) - mu_0(s)|^2`` that holds the actor near the
            policy ``mu_0`` the run started from (``train.py --init-from``), beside ``-Q /
            mean|Q|``: the critic moves the actor only where its gradient outweighs the pull
            (TD3+BC's form, with the start policy as the behaviour; 0: none).
        bc_floor: the cloning weight never shrinks below this (0: it shrinks to nothing; at most
            ``bc_weight``): the teacher keeps teaching after ``teacher_decay_steps``.
        teacher_traffic: what the teacher's MVP resolves against other UAVs: ``"full"`` (every
            UAV, the ``planner``'s full knowledge) or ``"radar"`` (only what the pilot's radar
            shows, ``control.mvp_radar``'s view: the ``planner_radar`` controller).
        teacher_where: which labels are cloned: ``"everywhere"``, or ``"alone"``, only those of a
            UAV whose radar shows no other UAV (``training.separation_cost.uav_neighbours``), so
            the teacher keeps the obstacle skills and another signal, the separation cost, owns
            the traffic (needs ``bc_weight > 0`` and a layout with radar slots).
        solo_share: share of every batch (and of the replay's capacity) kept for the
            transitions of the single-UAV airspaces of a mixture: a mixture with dense traffic
            writes 20 UAVs' transitions for every single UAV's, so without it the obstacle
            stages are a few percent of the updates (0: one buffer drawn uniformly; a split
            replay, ``agents.replay.sample_split``, needs a mixture with both kinds).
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
    encoder_features: int = 64
    obs_norm: bool = False
    critic_layernorm: bool = False
    twin_critics: bool = False
    target_noise: float = 0.0
    target_noise_clip: float = 0.5
    policy_delay: int = 1
    n_step: int = 1
    bc_weight: float = 0.0
    roll_in_steps: int = 0
    teacher_share: float = 0.0
    critic_warmup_steps: int = 0
    teacher_decay_steps: int = 20_000
    bc_q_filter: bool = False
    bc_floor: float = 0.0
    teacher_traffic: str = "full"
    teacher_where: str = "everywhere"
    actor_freeze_steps: int = 0
    anchor_weight: float = 0.0
    solo_share: float = 0.0

    def __post_init__(self) -> None:
        for name in ("obs_norm", "critic_layernorm", "twin_critics", "bc_q_filter"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        self._check_ints(("batch_size", "buffer_size", "eps_decay_steps", "updates_per_step",
                          "encoder_features", "policy_delay", "n_step", "teacher_decay_steps"), 1)
        for name in ("gamma", "tau", "lr_actor", "lr_critic", "max_grad_norm", "noise_std",
                     "eps_start", "eps_end", "target_noise", "target_noise_clip", "bc_weight",
                     "teacher_share", "bc_floor", "anchor_weight", "solo_share"):
            value = getattr(self, name)
            number = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not number or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        if not self.hidden or not all(isinstance(w, int) and w >= 1 for w in self.hidden):
            raise ValueError(f"hidden must be a list of layer widths >= 1, got {self.hidden!r}")
        if self.exploration not in ("gaussian", "epsilon"):
            raise ValueError(f"exploration must be 'gaussian' or 'epsilon', got {self.exploration!r}")
        if not 0.0 <= self.solo_share < 1.0:
            raise ValueError(f"solo_share must be in [0, 1), got {self.solo_share}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")
        if self.target_noise < 0 or self.target_noise_clip < 0:
            raise ValueError("target_noise and target_noise_clip must be >= 0")
        self._check_teacher()

    def _check_ints(self, names: tuple[str, ...], minimum: int) -> None:
        for name in names:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")

    def _check_teacher(self) -> None:
        self._check_ints(("roll_in_steps", "critic_warmup_steps", "actor_freeze_steps"), 0)
        if self.bc_weight < 0:
            raise ValueError(f"bc_weight must be >= 0, got {self.bc_weight}")
        if not 0.0 <= self.teacher_share < 1.0:
            raise ValueError(f"teacher_share must be in [0, 1), got {self.teacher_share}")
        if self.critic_warmup_steps and not self.bc_weight:
            raise ValueError("critic_warmup_steps needs bc_weight > 0: in the warm-up the actor "
                             "learns by cloning alone")
        if self.bc_q_filter and not self.bc_weight:
            raise ValueError("bc_q_filter needs bc_weight > 0: it filters the cloning term")
        if self.anchor_weight < 0:
            raise ValueError(f"anchor_weight must be >= 0, got {self.anchor_weight}")
        if not 0.0 <= self.bc_floor <= self.bc_weight:
            raise ValueError(f"bc_floor must be in [0, bc_weight = {self.bc_weight}], got "
                             f"{self.bc_floor}")
        if self.teacher_where not in TEACHER_WHERE:
            raise ValueError(f"teacher_where must be one of {', '.join(TEACHER_WHERE)}, got "
                             f"{self.teacher_where!r}")
        if self.teacher_where != "everywhere" and not self.bc_weight:
            raise ValueError("teacher_where 'alone' needs bc_weight > 0: it picks which labels "
                             "are cloned")
        if self.teacher_traffic not in TRAFFIC_VIEWS:
            raise ValueError(f"teacher_traffic must be one of {', '.join(TRAFFIC_VIEWS)}, got "
                             f"{self.teacher_traffic!r}")
        if self.teacher_traffic != TRAFFIC_VIEWS[0] and not self.teaches:
            raise ValueError(f"teacher_traffic {self.teacher_traffic!r} needs a teacher (bc_weight, "
                             "roll_in_steps or teacher_share > 0): without one it changes nothing")

    @property
    def clones(self) -> bool:
        """Whether the actor loss has the behaviour-cloning term (replay holds teacher labels)."""
        return self.bc_weight > 0

    @property
    def teaches(self) -> bool:
        """Whether the training loop runs the teacher (labels, roll-in or teacher airspaces)."""
        return self.clones or self.roll_in_steps > 0 or self.teacher_share > 0

    @property
    def n_critics(self) -> int:
        """Critics trained side by side (2 with ``twin_critics``)."""
        return 2 if self.twin_critics else 1

    def replace(self, **changes) -> DDPGConfig:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


@struct.dataclass
class AgentState:
    """Online and target parameters, optimiser states, observation statistics, update count.

    ``actor`` / ``target_actor`` are the actor's ``{"params": ...}``; ``critic`` /
    ``target_critic`` stack ``n_critics`` critics' ``{"params": ...}`` on a leading axis.
    """

    actor: dict
    critic: dict
    target_actor: dict
    target_critic: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    obs_stats: Stats
    updates: jax.Array


def _optimizer(lr: float, max_grad_norm: float) -> optax.GradientTransformation:
    adam = optax.adam(lr)
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), adam) if max_grad_norm else adam


TEACHER_WHERE = ("everywhere", "alone")
"""Where the teacher's labels are cloned (``DDPGConfig.teacher_where``)."""


class DDPG:
    """The learner: pure functions over ``AgentState`` for one config and observation spec.

    ``spec`` is a ``NetSpec`` (``NetSpec.of(layout)``) or an observation size (a flat layout).
    """

    def __init__(self, config: DDPGConfig, spec: NetSpec | int):
        self.config = config
        self.spec = NetSpec.flat(spec) if isinstance(spec, int) else spec
        self.obs_size = self.spec.size
        self.actor = make_actor(config, self.spec)
        self.critic = Critic(hidden=config.hidden, spec=self.spec,
                             features=config.encoder_features, normalize=config.obs_norm,
                             layernorm=config.critic_layernorm)
        self.actor_tx = _optimizer(config.lr_actor, config.max_grad_norm)
        self.critic_tx = _optimizer(config.lr_critic, config.max_grad_norm)

    def init(self, key: jax.Array) -> AgentState:
        """Random online networks; targets start as copies (paper, step 3)."""
        k_a, k_c = jax.random.split(key)
        obs = jnp.zeros((1, self.obs_size))
        actor = {"params": self.actor.init(k_a, obs)["params"]}
        keys = jax.random.split(k_c, self.config.n_critics)
        critic = jax.vmap(
            lambda k: {"params": self.critic.init(k, obs, jnp.zeros((1, ACTION_SIZE)))["params"]}
        )(keys)
        return AgentState(
            actor=actor, critic=critic, target_actor=actor, target_critic=critic,
            actor_opt=self.actor_tx.init(actor), critic_opt=self.critic_tx.init(critic),
            obs_stats=init_stats(self.spec), updates=jnp.zeros((), jnp.int32),
        )

    def _vars(self, params: dict, stats: Stats) -> dict:
        return {**params, "obs_norm": as_variables(stats)} if self.config.obs_norm else params

    def policy_variables(self, state: AgentState, actor: dict | None = None) -> dict:
        """The actor's variables as a policy file stores them (with its observation statistics)."""
        return self._vars(state.actor if actor is None else actor, state.obs_stats)

    def act(self, actor_vars: dict, obs: jax.Array) -> jax.Array:
        """Greedy action of the policy (``policy_variables``), in [-1, 1]."""
        return self.actor.apply(actor_vars, obs)

    def q_values(self, critic: dict, stats: Stats, obs: jax.Array, action: jax.Array) -> jax.Array:
        """(n_critics, ...) Q of every critic of the stacked ``critic``."""
        return jax.vmap(lambda c: self.critic.apply(self._vars(c, stats), obs, action))(critic)

    def update_obs_stats(self, state: AgentState, obs: jax.Array, valid: jax.Array) -> AgentState:
        """Fold new observations (N, size) where ``valid`` into the running statistics."""
        if not self.config.obs_norm:
            return state
        return state.replace(obs_stats=update_stats(state.obs_stats, obs, valid, self.spec))

    def explore(self, key: jax.Array, state: AgentState, obs: jax.Array,
                env_steps: jax.Array) -> jax.Array:
        """Exploratory action: Gaussian noise, or a uniform random action with probability eps."""
        cfg = self.config
        greedy = self.act(self.policy_variables(state), obs)
        k_noise, k_eps = jax.random.split(key)
        if cfg.exploration == "gaussian":
            noise = cfg.noise_std * jax.random.normal(k_noise, greedy.shape)
            return jnp.clip(greedy + noise, -1.0, 1.0)
        frac = jnp.clip(env_steps / cfg.eps_decay_steps, 0.0, 1.0)
        eps = cfg.eps_start + frac * (cfg.eps_end - cfg.eps_start)
        random_action = jax.random.uniform(k_noise, greedy.shape, minval=-1.0, maxval=1.0)
        take_random = jax.random.uniform(k_eps, greedy.shape[:-1] + (1,)) < eps
        return jnp.where(take_random, random_action, greedy)

    def _target(self, state: AgentState, batch: Transition, key: jax.Array) -> jax.Array:
        """``y``: the (smallest, with twin critics) target Q of the (smoothed) target action."""
        cfg, stats = self.config, state.obs_stats
        next_a = self.actor.apply(self._vars(state.target_actor, stats), batch.next_obs)
        if cfg.target_noise > 0:
            noise = cfg.target_noise * jax.random.normal(key, next_a.shape)
            clip = cfg.target_noise_clip
            next_a = jnp.clip(next_a + jnp.clip(noise, -clip, clip), -1.0, 1.0)
        next_q = jnp.min(self.q_values(state.target_critic, stats, batch.next_obs, next_a), axis=0)
        return jax.lax.stop_gradient(batch.reward + batch.discount * next_q)

    def _critic_step(self, state: AgentState, batch: Transition, key: jax.Array):
        target = self._target(state, batch, key)

        def loss(critic):
            q = self.q_values(critic, state.obs_stats, batch.obs, batch.action)
            return jnp.sum(jnp.mean((q - target) ** 2, axis=-1)), q

        (c_loss, q), grad = jax.value_and_grad(loss, has_aux=True)(state.critic)
        upd, opt = self.critic_tx.update(grad, state.critic_opt, state.critic)
        return optax.apply_updates(state.critic, upd), opt, c_loss, jnp.mean(q[0])

    def _actor_step(self, state: AgentState, critic: dict, batch: Transition, bc: jax.Array,
                    q_weight: jax.Array, anchor: dict | None = None):
        first = jax.tree_util.tree_map(lambda x: x[0], critic)
        held = None
        if self.config.anchor_weight > 0:
            held = jax.lax.stop_gradient(
                self.actor.apply(self._vars(anchor, state.obs_stats), batch.obs))

        def loss(actor):
            a = self.actor.apply(self._vars(actor, state.obs_stats), batch.obs)
            pull = (0.0 if held is None else q_weight * self.config.anchor_weight
                    * jnp.mean(jnp.sum((a - held) ** 2, axis=-1)))
            return self._actor_loss(first, state, batch, a, bc, q_weight) + pull

        a_loss, grad = jax.value_and_grad(loss)(state.actor)
        upd, opt = self.actor_tx.update(grad, state.actor_opt, state.actor)
        return optax.apply_updates(state.actor, upd), opt, a_loss

    def _actor_loss(self, first: dict, state: AgentState, batch: Transition, a: jax.Array,
                    bc: jax.Array, q_weight: jax.Array) -> jax.Array:
        """The critic's term and, with cloning, the cloning term of the actions ``a``."""
        q = self.critic.apply(self._vars(first, state.obs_stats), batch.obs, a)
        if not self.config.clones:
            return q_weight * -jnp.mean(q)
        keep = None
        if self.config.bc_q_filter:
            q_label = self.critic.apply(self._vars(first, state.obs_stats), batch.obs,
                                        batch.label)
            keep = jax.lax.stop_gradient((q_label > q).astype(jnp.float32))
        return q_weight * -jnp.mean(q) / jax.lax.stop_gradient(
            jnp.mean(jnp.abs(q)) + 1e-6) + bc * cloning_loss(a, batch, keep)

    def update(self, state: AgentState, batch: Transition, key: jax.Array | None = None,
               bc: jax.Array | float = 0.0,
               q_weight: jax.Array | float = 1.0,
               anchor: dict | None = None,
               actor_moves: jax.Array | bool = True) -> tuple[AgentState, dict]:
        """One critic step; every ``policy_delay``-th call also an actor step and the targets.

        ``key`` draws the target-smoothing noise (needed when ``target_noise > 0``). With
        cloning (``config.clones``) the actor loss is ``q_weight * -Q / mean|Q| + bc * cloning``
        (``training.teacher.schedule`` gives both); with ``anchor_weight`` it adds the pull toward
        ``anchor``, the start policy's actor parameters. Where ``actor_moves`` is false (a frozen
        actor, ``teacher.actor_moves``) the actor, its optimiser state and its target are held
        as they are: a zero loss alone would not hold them, since Adam's moments keep moving an
        actor they were built up for. Returns (new state, metrics: critic_loss, actor_loss,
        q_mean).
        """
        cfg = self.config
        key = jax.random.PRNGKey(0) if key is None else key
        critic, critic_opt, c_loss, q_mean = self._critic_step(state, batch, key)

        def move_actor(_):
            actor, actor_opt, a_loss = self._actor_step(state, critic, batch, bc, q_weight,
                                                        anchor)
            return actor, actor_opt, soft_update(state.target_actor, actor, cfg.tau), a_loss

        def hold_actor(_):
            return state.actor, state.actor_opt, state.target_actor, jnp.zeros((), jnp.float32)

        due = state.updates % cfg.policy_delay == cfg.policy_delay - 1
        actor, actor_opt, t_actor, a_loss = jax.lax.cond(
            due & jnp.asarray(actor_moves), move_actor, hold_actor, None)
        t_critic = jax.tree_util.tree_map(lambda new, old: jnp.where(due, new, old),
                                          soft_update(state.target_critic, critic, cfg.tau),
                                          state.target_critic)
        new = state.replace(
            actor=actor, critic=critic, target_actor=t_actor, target_critic=t_critic,
            actor_opt=actor_opt, critic_opt=critic_opt, updates=state.updates + 1,
        )
        return new, {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": q_mean}


def cloning_loss(action: jax.Array, batch: Transition, keep: jax.Array | None = None) -> jax.Array:
    """Mean squared distance of ``action`` (N, 2) to the teacher's labels where known.

    ``keep`` (N,), when given, weights each transition further (the Q-filter's 0 or 1); the mean
    stays over the labelled transitions, so a filtered-out label pulls nothing.
    """
    sq = jnp.sum((action - batch.label) ** 2, axis=-1)
    weight = batch.labelled if keep is None else batch.labelled * keep
    return jnp.sum(weight * sq) / jnp.maximum(jnp.sum(batch.labelled), 1.0)


def make_actor(config: DDPGConfig, spec: NetSpec) -> Actor:
    """The actor network of ``config`` for observations of ``spec``."""
    return Actor(hidden=config.hidden, action_dim=ACTION_SIZE, spec=spec,
                 features=config.encoder_features, normalize=config.obs_norm)


def soft_update(target: dict, online: dict, tau: float) -> dict:
    """``tau * online + (1 - tau) * target`` leaf by leaf (tau = 1 copies the online network)."""
    if tau == 1.0:
        return online
    return jax.tree_util.tree_map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)
