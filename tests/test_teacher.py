"""The planner as a teacher in the training loop, and the route reward's potential term."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import small_ddpg

from jaxuam.agents.ddpg import DDPG, DDPGConfig, cloning_loss
from jaxuam.agents.networks import NetSpec
from jaxuam.agents.replay import Transition, init_buffer, sample
from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.radar import action_from_world, action_to_world
from jaxuam.airspace.stages import make_stage
from jaxuam.control.planner import Planner, route_to_go_m
from jaxuam.training import teacher
from jaxuam.training.config import TrainConfig
from jaxuam.training.loop import make_train
from jaxuam.training.mixture import single_group
from jaxuam.training.shaping import potential, shaping
from jaxuam.training.teacher import TeacherState


def _route() -> jax.Array:
    """One UAV's route: (1000, 0), then the goal (1000, 1000) repeated (metres)."""
    w = np.tile(np.array([1000.0, 1000.0], np.float32), (8, 1))
    w[0] = (1000.0, 0.0)
    return jnp.asarray(w)


def test_action_from_world_inverts_action_to_world():
    limits, params = make_stage("ppz", limits_overrides={"obs_layout": "radar"})
    _, state = jax.jit(AirspaceEnv(limits).reset)(jax.random.PRNGKey(3), params)
    action = jax.random.uniform(jax.random.PRNGKey(4), (limits.max_uavs, 2), minval=-1, maxval=1)
    back = action_to_world(state, action_from_world(state, action))
    np.testing.assert_allclose(np.asarray(back), np.asarray(action), atol=1e-6)
    turned = action_from_world(state, action)
    assert not np.allclose(np.asarray(turned), np.asarray(action))  # a real turn


def test_route_to_go_is_the_way_left_along_the_legs():
    w = _route()[None]  # (1, W, 2)
    at = lambda x, y, nxt: float(route_to_go_m(w, jnp.array([nxt]), jnp.array([[x, y]]))[0])  # noqa: E731
    assert at(0.0, 0.0, 0) == pytest.approx(2000.0)
    assert at(500.0, 0.0, 0) == pytest.approx(1500.0)
    assert at(1000.0, 500.0, 1) == pytest.approx(500.0)  # past the corner: straight to the goal
    assert at(1000.0, 1000.0, 7) == pytest.approx(0.0)


def _teacher_state(pending: bool) -> TeacherState:
    return TeacherState(memory=(_route()[None, None], jnp.zeros((1, 1), jnp.int32)),
                        pending=jnp.array([pending]))


def test_shaping_pays_progress_along_the_route_in_longest_steps():
    _, params = make_stage("free")
    t = _teacher_state(False)
    pos0, pos1 = jnp.array([[[0.0, 0.0]]]), jnp.array([[[70.0, 0.0]]])  # one full-speed step
    assert float(shaping(t, pos0, pos1, 1.0, params)[0, 0]) == pytest.approx(1.0, rel=1e-5)
    assert float(shaping(t, pos0, pos0, 1.0, params)[0, 0]) == pytest.approx(0.0, abs=1e-6)
    # The learner's gamma is used only in the exact form, gamma Phi(s') - Phi(s).
    gamma = 0.9
    assert float(shaping(t, pos0, pos1, gamma, params)[0, 0]) == pytest.approx(1.0, rel=1e-5)
    exact = params.replace(reward=params.reward.replace(route_exact=np.int32(1)))
    expect = gamma * -(1930.0 / 70.0) + 2000.0 / 70.0
    assert float(shaping(t, pos0, pos1, gamma, exact)[0, 0]) == pytest.approx(expect, rel=1e-5)
    # Past the corner the potential follows the next leg, not the straight line from the start.
    beyond = jnp.array([[[1010.0, 10.0]]])
    assert float(potential(t, beyond, params)[0, 0]) == pytest.approx(
        -np.hypot(10.0, 990.0) / 70.0, rel=1e-5)
    # No route planned yet for this episode: no shaping.
    assert float(shaping(_teacher_state(True), pos0, pos1, 1.0, params)[0, 0]) == 0.0


def test_the_route_reward_kind_pays_the_time_cost_and_not_r6_r7():
    for kind in ("route", "dot"):
        limits, params = make_stage("dense", reward=kind)
        env = AirspaceEnv(limits)
        _, state = jax.jit(env.reset)(jax.random.PRNGKey(0), params)
        step = jax.jit(env.step)
        rewards = []
        for k in range(40):  # fly straight at the destination, through whatever is there
            to_dest = state.dest - state.pos
            action = to_dest / jnp.linalg.norm(to_dest, axis=-1, keepdims=True)
            _, state, r, term, _, info = step(jax.random.PRNGKey(k), state, action, params)
            if bool(info["flying"][0]) and not bool(term[0]):
                rewards.append(float(r[0]))
        if kind == "route":
            np.testing.assert_allclose(rewards, -params.reward.route_time_cost, rtol=1e-6)
        else:
            assert not np.allclose(rewards, rewards[0])  # Eq. 7 and R6 / R7 vary


def test_refresh_plans_the_first_pending_airspace_only():
    limits, params = make_stage("ppz")
    env = AirspaceEnv(limits)
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    _, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    planner = teacher.make_teacher(limits)
    fresh = jax.jit(lambda s: teacher.init_teacher(planner, s, params))(states)
    stale = fresh.replace(memory=jax.tree_util.tree_map(jnp.zeros_like, fresh.memory),
                          pending=jnp.array([False, True, True]))
    refresh = jax.jit(lambda t: teacher.refresh(planner, t, states, params))
    once = refresh(stale)
    np.testing.assert_array_equal(np.asarray(once.pending), [False, False, True])
    np.testing.assert_allclose(np.asarray(once.memory[0][1]), np.asarray(fresh.memory[0][1]))
    assert not np.any(np.asarray(once.memory[0][2]))  # the third waits for the next step
    assert not np.any(np.asarray(once.memory[0][0]))  # a settled airspace is left alone
    none_pending = stale.replace(pending=jnp.zeros(3, bool))
    same = refresh(none_pending)
    assert not np.any(np.asarray(same.memory[0]))


def test_schedule_shrinks_cloning_and_roll_in_and_holds_the_actor_in_warm_up():
    cfg = DDPGConfig(bc_weight=2.0, roll_in_steps=100, critic_warmup_steps=10,
                     teacher_decay_steps=1000)
    at = lambda t: [float(x) for x in teacher.schedule(cfg, jnp.asarray(t))]  # noqa: E731
    assert at(0) == [2.0, 0.0, 100.0]
    assert at(500) == pytest.approx([1.0, 1.0, 50.0])
    assert at(5000) == [0.0, 1.0, 0.0]


def test_teacher_flies_its_share_and_the_roll_in_but_never_a_pending_airspace():
    cfg = DDPGConfig(roll_in_steps=50, teacher_share=0.25)
    t = TeacherState(memory=(), pending=jnp.array([False, False, True, False]))
    state = type("S", (), {"time": jnp.array([500, 10, 10, 500])})()
    flies = teacher.teacher_flies(cfg, t, state, jnp.asarray(50.0))
    np.testing.assert_array_equal(np.asarray(flies), [True, True, False, False])


def test_teacher_settings_are_validated():
    with pytest.raises(ValueError, match="critic_warmup_steps needs bc_weight"):
        DDPGConfig(critic_warmup_steps=10)
    with pytest.raises(ValueError, match="teacher_share"):
        DDPGConfig(teacher_share=1.0)
    with pytest.raises(ValueError, match="roll_in_steps"):
        DDPGConfig(roll_in_steps=-1)
    assert not DDPGConfig().teaches and DDPGConfig(teacher_share=0.1).teaches
    assert DDPGConfig(bc_weight=0.5).clones and not DDPGConfig(roll_in_steps=5).clones


def test_cloning_loss_counts_only_labelled_transitions():
    batch = Transition(obs=None, action=None, reward=None, next_obs=None, discount=None,
                       label=jnp.array([[1.0, 0.0], [0.0, 0.0]]), labelled=jnp.array([1.0, 0.0]))
    action = jnp.array([[0.0, 0.0], [5.0, 5.0]])
    assert float(cloning_loss(action, batch)) == pytest.approx(1.0)


def test_the_q_filter_keeps_only_labels_the_critic_rates_higher():
    batch = Transition(obs=None, action=None, reward=None, next_obs=None, discount=None,
                       label=jnp.array([[1.0, 0.0], [0.0, 1.0]]), labelled=jnp.array([1.0, 1.0]))
    action = jnp.zeros((2, 2))
    assert float(cloning_loss(action, batch, jnp.array([1.0, 0.0]))) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="bc_q_filter needs bc_weight"):
        DDPGConfig(bc_q_filter=True)
    # In an update, a critic that rates the label lower than the actor's action stops the clone.
    cfg = small_ddpg().replace(bc_weight=1.0, bc_q_filter=True, lr_actor=1e-2)
    learner = DDPG(cfg, NetSpec.flat(6))
    agent = learner.init(jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, 6))
    own = learner.act(learner.policy_variables(agent), obs)
    q_own = learner.q_values(agent.critic, agent.obs_stats, obs, own)[0]
    far = jnp.clip(own + 1.0, -1.0, 1.0)
    q_far = learner.q_values(agent.critic, agent.obs_stats, obs, far)[0]
    assert bool(jnp.any(q_far > q_own)) and bool(jnp.any(q_far < q_own))  # a critic of both views
    batch = Transition(obs=obs, action=own, reward=jnp.zeros(64), next_obs=obs,
                       discount=jnp.zeros(64), label=far, labelled=jnp.ones(64))
    _, m = jax.jit(lambda a: learner.update(a, batch, None, 1.0, 0.0))(agent)
    sq = jnp.sum((own - far) ** 2, axis=-1)
    expect = float(jnp.sum(jnp.where(q_far > q_own, sq, 0.0)) / 64)
    assert float(m["actor_loss"]) == pytest.approx(expect, rel=1e-4)


def test_warm_up_clones_the_teacher_without_the_critic():
    cfg = small_ddpg().replace(bc_weight=1.0, critic_warmup_steps=1, lr_actor=1e-2)
    learner = DDPG(cfg, NetSpec.flat(6))
    agent = learner.init(jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, 6))
    label = jnp.tile(jnp.array([[0.5, -0.25]]), (64, 1))
    batch = Transition(obs=obs, action=jnp.zeros((64, 2)), reward=jnp.zeros(64), next_obs=obs,
                       discount=jnp.zeros(64), label=label, labelled=jnp.ones(64))
    step = jax.jit(lambda a: learner.update(a, batch, None, 1.0, 0.0)[0])
    for _ in range(200):
        agent = step(agent)
    act = learner.act(learner.policy_variables(agent), obs)
    np.testing.assert_allclose(np.asarray(act), np.asarray(label), atol=0.05)


@pytest.fixture(scope="module")
def taught_chunk():
    """One 120-step chunk on ``ppz`` with the teacher flying every step (no noise), 3-step
    returns, labels kept; 4 airspaces. Returns (config, state after the chunk, metrics)."""
    ddpg = small_ddpg().replace(bc_weight=1.0, roll_in_steps=10_000, noise_std=0.0, n_step=3,
                                teacher_decay_steps=10**9)
    cfg = dataclasses.replace(TrainConfig(), stage="ppz", reward="route", n_envs=4,
                              chunk_steps=120, learning_starts=10**6, obs_layout="radar",
                              ddpg=ddpg, target=None, eval_every=0)
    limits, params = make_stage("ppz", reward="route", limits_overrides={"obs_layout": "radar"})
    group = single_group(limits, params, cfg.n_envs)
    init, chunk = make_train(cfg, (group,))
    ts = jax.jit(init)(jax.random.PRNGKey(0), (group.table,))
    ts, m = jax.jit(chunk)(ts, (group.table,))
    return cfg, ts, m


def test_the_teacher_flies_the_policy_frame_action_it_labels(taught_chunk):
    _, ts, m = taught_chunk
    buf = ts.buffer
    n = int(buf.size)
    assert n > 300
    label, action = np.asarray(buf.data.label[:n]), np.asarray(buf.data.action[:n])
    known = np.asarray(buf.data.labelled[:n]) == 1.0
    assert known.mean() > 0.9  # only the first steps of a new episode wait for their route
    np.testing.assert_allclose(action[known], label[known], atol=1e-6)
    assert float(m["collided"] + m["entered_ppz"]) == 0.0  # the planner flies ppz safely
    assert float(m["episodes"]) == float(m["arrived"])


def test_the_route_reward_pays_about_one_per_full_speed_step(taught_chunk):
    cfg, ts, _ = taught_chunk
    buf = ts.buffer
    n = int(buf.size)
    alive = np.asarray(buf.data.discount[:n]) > 0
    rewards = np.asarray(buf.data.reward[:n])[alive]  # 3-step sums, discounted
    # The planner flies most steps at or near the speed limit, along its route: about 1 a step,
    # less the time cost.
    assert 0.5 * 3 < np.median(rewards) < 3 * (1.0 - 0.1)
    assert np.percentile(rewards, 90) < 3.5


def test_a_sample_keeps_labels_with_their_transitions():
    buf = init_buffer(8, 3, 2, labels=True)
    assert buf.data.label.shape == (8, 2) and buf.data.labelled.shape == (8,)
    assert sample(buf, jax.random.PRNGKey(0), 4).label.shape == (4, 2)
    plain = init_buffer(8, 3, 2)
    assert plain.data.label is None


def test_planner_memory_in_the_loop_is_the_planner_controller(taught_chunk):
    # The teacher of a group is the registered planner controller, bound to the group's limits.
    limits, _ = make_stage("ppz")
    assert teacher.make_teacher(limits) == Planner(limits=limits)


def test_a_route_lane_without_the_routes_is_refused(tmp_path):
    from conftest import small_config

    from jaxuam.training.driver import train

    with pytest.raises(ValueError, match="needs config.reward 'route'"):
        train(small_config(), tmp_path / "run", rewards=["dot", "route"])
    assert not (tmp_path / "run").exists()
