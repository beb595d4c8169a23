"""The trainer's separation cost (``training.separation_cost``) and the levers beside it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuam.agents.ddpg import DDPGConfig
from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.stages import get_stage, make_stage
from jaxuam.config import LOS_SEPARATION_M
from jaxuam.control.planner import Planner
from jaxuam.layouts import get_layout
from jaxuam.training import teacher
from jaxuam.training.config import TrainConfig
from jaxuam.training.mixture import build
from jaxuam.training.separation_cost import pair_costs, separation_cost, uav_neighbours


def test_pair_costs_los_depth_and_predicted_conflict():
    rel = jnp.array([[75.0, 0.0], [1000.0, 0.0], [1000.0, 0.0], [1000.0, 500.0]])
    vel = jnp.array([[0.0, 0.0], [-100.0, 0.0], [100.0, 0.0], [-100.0, 0.0]])
    los, conflict = pair_costs(rel, vel)
    np.testing.assert_allclose(np.asarray(los), [0.5, 0.0, 0.0, 0.0], atol=1e-6)
    # Head-on in 10 s: a conflict of full depth; moving apart: none; passing 500 m abeam: none.
    np.testing.assert_allclose(np.asarray(conflict), [0.5, 1.0, 0.0, 0.0], atol=1e-6)
    far = pair_costs(jnp.array([[4000.0, 0.0]]), jnp.array([[-100.0, 0.0]]))[1]
    assert float(far[0]) == 0.0  # closest approach 40 s away: beyond the 30 s look-ahead


def _two_uavs(gap_m: float, closing_mps: float):
    """A radar airspace of two UAVs ``gap_m`` apart flying at each other, its observations."""
    limits, params = make_stage("swarm", limits_overrides={"obs_layout": "radar", "max_uavs": 2},
                                scenario_overrides={"n_uavs": 2})
    env = AirspaceEnv(limits)
    _, state = env.reset(jax.random.PRNGKey(0), params)
    pos = jnp.array([[4000.0, 5000.0], [4000.0 + gap_m, 5000.0]])
    v = closing_mps / 2
    state = state.replace(pos=pos, vel=jnp.array([[v, 0.0], [-v, 0.0]]),
                          dest=jnp.array([[9000.0, 5000.0], [500.0, 5000.0]]))
    return limits, params, env.observe(state, params)


def test_both_uavs_of_a_pair_pay_the_same():
    limits, params, obs = _two_uavs(100.0, 40.0)
    pos, vel, is_uav = uav_neighbours(limits.layout, obs, params)
    assert bool(is_uav[0, 0]) and bool(is_uav[1, 0])
    np.testing.assert_allclose(np.linalg.norm(np.asarray(pos[:, 0]), axis=-1), [100.0, 100.0],
                               rtol=1e-4)
    cost = separation_cost(limits.layout, obs, params, los_cost=1.0, conflict_cost=0.5)
    los = 1.0 - 100.0 / LOS_SEPARATION_M  # and head-on: a conflict of full depth
    np.testing.assert_allclose(np.asarray(cost), [los + 0.5, los + 0.5], rtol=1e-4)
    _, _, apart = _two_uavs(1900.0, -40.0)  # far and separating
    assert np.all(np.asarray(separation_cost(limits.layout, apart, params, 1.0, 0.5)) == 0.0)


def test_the_cost_needs_a_layout_that_shows_uavs():
    with pytest.raises(ValueError, match="radar's slots"):
        TrainConfig(obs_layout="paper", los_cost=1.0)
    with pytest.raises(ValueError, match="conflict_cost"):
        TrainConfig(conflict_cost=-1.0)
    assert TrainConfig(stage="traffic", los_cost=1.0).to_json()["los_cost"] == 1.0
    cfg = TrainConfig(stage="traffic", conflict_cost=0.3)
    assert TrainConfig.from_json(cfg.to_json()).conflict_cost == 0.3


def test_the_cost_is_refused_where_it_cannot_apply():
    with pytest.raises(ValueError, match="one UAV per airspace"):
        TrainConfig(stage="ppz", los_cost=1.0)
    with pytest.raises(ValueError, match=r"los_cost must be a number in \[0, 1000\]"):
        TrainConfig(stage="traffic", los_cost=1e308)  # finite in float64, inf in float32
    assert TrainConfig(stage="separation", los_cost=1000.0).los_cost == 1000.0


def test_a_teacher_view_without_a_teacher_and_a_freeze_past_the_run_are_refused():
    with pytest.raises(ValueError, match="needs a teacher"):
        DDPGConfig(bc_weight=0.0, teacher_traffic="radar")
    assert DDPGConfig(bc_weight=0.5, teacher_traffic="radar").teaches
    with pytest.raises(ValueError, match="the actor would never move"):
        TrainConfig(steps=10, chunk_steps=10, ddpg=DDPGConfig(actor_freeze_steps=10))
    assert TrainConfig(steps=11, chunk_steps=11, ddpg=DDPGConfig(actor_freeze_steps=10)).steps == 11


def test_the_cloning_weight_shrinks_to_its_floor():
    cfg = DDPGConfig(bc_weight=0.5, bc_floor=0.2, teacher_decay_steps=100)
    assert float(teacher.schedule(cfg, jnp.asarray(0))[0]) == pytest.approx(0.5)
    assert float(teacher.schedule(cfg, jnp.asarray(50))[0]) == pytest.approx(0.35)
    assert float(teacher.schedule(cfg, jnp.asarray(10_000))[0]) == pytest.approx(0.2)
    frozen = DDPGConfig(bc_weight=0.5, actor_freeze_steps=10)
    assert [float(x) for x in teacher.schedule(frozen, jnp.asarray(9))[:2]] == [0.0, 0.0]
    assert float(teacher.schedule(frozen, jnp.asarray(10))[1]) == 1.0
    with pytest.raises(ValueError, match="bc_floor"):
        DDPGConfig(bc_weight=0.1, bc_floor=0.2)
    with pytest.raises(ValueError, match="teacher_traffic"):
        DDPGConfig(teacher_traffic="psychic")
    with pytest.raises(ValueError, match="teacher_where must be one of everywhere, alone"):
        DDPGConfig(bc_weight=0.5, teacher_where="nowhere")
    with pytest.raises(ValueError, match="teacher_where 'alone' needs bc_weight > 0"):
        DDPGConfig(teacher_where="alone")
    with pytest.raises(ValueError, match="teacher_where 'alone' reads other UAVs"):
        TrainConfig(stage="free", obs_layout="paper",
                    ddpg=DDPGConfig(bc_weight=0.5, teacher_where="alone"))


def test_the_obstacle_teacher_is_cloned_only_where_the_radar_shows_no_uav():
    from types import SimpleNamespace

    from jaxuam.training.loop import _labelled

    alone = DDPGConfig(bc_weight=0.5, teacher_where="alone")
    everywhere = DDPGConfig(bc_weight=0.5)
    known, pending = SimpleNamespace(pending=jnp.array([False])), SimpleNamespace(
        pending=jnp.array([True]))
    for gap_m, shown in ((100.0, True), (5000.0, False)):
        limits, params, obs = _two_uavs(gap_m, 40.0)
        g, valid = SimpleNamespace(limits=limits), jnp.ones((1, 2), bool)
        assert bool(jnp.any(uav_neighbours(limits.layout, obs, params)[2])) == shown
        got = np.asarray(_labelled(alone, g, params, known, obs[None], valid))
        assert got.tolist() == [[not shown, not shown]], gap_m
        assert np.asarray(_labelled(everywhere, g, params, known, obs[None], valid)).all()
        assert not np.asarray(_labelled(alone, g, params, pending, obs[None], valid)).any()


def test_a_frozen_actor_does_not_move_while_the_critic_learns():
    from conftest import small_ddpg

    from jaxuam.agents.ddpg import DDPG
    from jaxuam.agents.replay import Transition

    cfg = small_ddpg().replace(policy_delay=1)
    learner = DDPG(cfg, 8)
    agent = learner.init(jax.random.PRNGKey(0))
    n = 32
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    batch = Transition(obs=jax.random.normal(k[0], (n, 8)), action=jnp.zeros((n, 2)),
                       reward=jax.random.normal(k[1], (n,)),
                       next_obs=jax.random.normal(k[2], (n, 8)), discount=jnp.full((n,), 0.9))
    moved, _ = learner.update(agent, batch, jax.random.PRNGKey(2), 0.0, 0.0)
    for a, b in zip(jax.tree_util.tree_leaves(agent.actor), jax.tree_util.tree_leaves(moved.actor),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    changed = jax.tree_util.tree_leaves(jax.tree_util.tree_map(
        lambda a, b: bool(np.any(np.asarray(a) != np.asarray(b))), agent.critic, moved.critic))
    assert any(changed)


def _leaves_equal(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in
               zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True))


def test_a_frozen_actor_with_adam_moments_from_an_earlier_run_stays_where_it_is():
    """A zero loss does not freeze Adam: its moments keep moving the actor they were built for."""
    from conftest import small_ddpg

    from jaxuam.agents.ddpg import DDPG
    from jaxuam.agents.replay import Transition, add, init_buffer
    from jaxuam.training.config import TrainConfig
    from jaxuam.training.loop import _learn

    cfg = small_ddpg().replace(policy_delay=1, actor_freeze_steps=1000)
    learner = DDPG(cfg, 8)
    n = 64
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    batch = Transition(obs=jax.random.normal(k[0], (n, 8)), action=jnp.zeros((n, 2)),
                       reward=jax.random.normal(k[1], (n,)),
                       next_obs=jax.random.normal(k[2], (n, 8)), discount=jnp.full((n,), 0.9))
    # As a run resumed from a folder: an actor that has moved, so Adam's moments are not zero.
    agent = learner.init(jax.random.PRNGKey(0))
    for i in range(3):
        agent, _ = learner.update(agent, batch, jax.random.PRNGKey(i), 0.0, 1.0)
    assert any(np.any(np.asarray(x) != 0) for x in jax.tree_util.tree_leaves(agent.actor_opt))
    drifted, _ = learner.update(agent, batch, jax.random.PRNGKey(9), 0.0, 0.0)
    assert not _leaves_equal(drifted.actor, agent.actor)  # what a zero loss alone does
    held, _ = learner.update(agent, batch, jax.random.PRNGKey(9), 0.0, 0.0, actor_moves=False)
    for name in ("actor", "actor_opt", "target_actor"):
        assert _leaves_equal(getattr(held, name), getattr(agent, name)), name
    assert not _leaves_equal(held.critic, agent.critic)  # the critic still learns
    # The training loop holds it during the freeze, and moves it after.
    config = TrainConfig(ddpg=cfg, learning_starts=n)
    buffer = add(init_buffer(1000, 8, 2), batch, jnp.ones((n,), bool))
    during, _ = _learn(learner, config, agent, buffer, jax.random.PRNGKey(5), jnp.asarray(10))
    after, _ = _learn(learner, config, agent, buffer, jax.random.PRNGKey(5), jnp.asarray(1000))
    assert _leaves_equal(during.actor, agent.actor) and _leaves_equal(during.actor_opt,
                                                                      agent.actor_opt)
    assert not _leaves_equal(after.actor, agent.actor)


def test_the_radar_teacher_ignores_a_uav_its_radar_does_not_show():
    """Two UAVs 3 km apart on a collision course: full knowledge resolves, the radar's view not."""
    limits, params = make_stage("swarm", limits_overrides={"obs_layout": "radar", "max_uavs": 2},
                                scenario_overrides={"n_uavs": 2})
    _, state = AirspaceEnv(limits).reset(jax.random.PRNGKey(0), params)
    state = state.replace(pos=jnp.array([[3500.0, 5000.0], [6500.0, 5000.0]]),
                          origin=jnp.array([[3500.0, 5000.0], [6500.0, 5000.0]]),
                          vel=jnp.array([[70.0, 0.0], [-70.0, 0.0]]),
                          dest=jnp.array([[9500.0, 5000.0], [500.0, 5000.0]]))
    acts = {}
    for traffic in ("full", "radar"):
        planner = Planner(limits=limits, traffic=traffic)
        memory = planner.init(state, params)
        acts[traffic] = np.asarray(planner.act(None, memory, state, None, params)[0])
    assert np.abs(acts["full"][:, 1]).max() > 0.1  # full knowledge turns already
    np.testing.assert_allclose(acts["radar"][:, 1], 0.0, atol=1e-5)  # the radar sees nobody yet
    with pytest.raises(ValueError, match="traffic"):
        Planner(traffic="psychic")
    assert Planner(traffic="radar").far_grid is False and Planner().far_grid is True


def test_the_separation_mixture_trains_dense_traffic_and_evaluates_it():
    groups = build("separation", "radar", 64, reward="route")
    assert [g.limits.max_uavs for g in groups] == [1, 20, 64]
    assert [g.n_envs for g in groups] == [40, 16, 8]
    assert "traffic40" in get_stage("separation").mixture.eval_stages
    limits, params = make_stage("traffic40")
    assert limits.max_uavs == 40 and int(params.scenario.n_static) == 15
    assert get_layout("radar").sets[0].field == "obstacles"


def test_the_anchor_pulls_the_actor_toward_the_start_policy():
    """The actor loss grows by ``anchor_weight x mean |mu(s) - mu_0(s)|^2``."""
    from conftest import small_ddpg

    from jaxuam.agents.ddpg import DDPG
    from jaxuam.agents.replay import Transition

    n = 32
    k = jax.random.split(jax.random.PRNGKey(1), 4)
    batch = Transition(obs=jax.random.normal(k[0], (n, 8)), action=jnp.zeros((n, 2)),
                       reward=jax.random.normal(k[1], (n,)),
                       next_obs=jax.random.normal(k[2], (n, 8)), discount=jnp.full((n,), 0.9))
    losses = {}
    for weight in (0.0, 3.0):
        learner = DDPG(small_ddpg().replace(policy_delay=1, anchor_weight=weight), 8)
        agent = learner.init(jax.random.PRNGKey(0))
        start = learner.init(k[3]).actor  # another policy: the one the run "started from"
        _, m = learner.update(agent, batch, jax.random.PRNGKey(2), 0.0, 1.0, start)
        losses[weight] = float(m["actor_loss"])
        gap = jnp.mean(jnp.sum((learner.act(agent.actor, batch.obs)
                                - learner.act(start, batch.obs)) ** 2, axis=-1))
    assert float(gap) > 0
    assert losses[3.0] - losses[0.0] == pytest.approx(3.0 * float(gap), rel=1e-4)
    with pytest.raises(ValueError, match="anchor_weight"):
        DDPGConfig(anchor_weight=-1.0)
