"""DDPG: the critic target (bootstrapping and termination), soft and hard target updates."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import trees_equal

from jaxuam.agents.ddpg import DDPG, DDPGConfig, soft_update
from jaxuam.agents.networks import FINAL_INIT_SCALE, Actor
from jaxuam.agents.replay import Transition
from jaxuam.config import ACTION_SIZE, EnvLimits

B = 32
OBS_SIZE = EnvLimits().obs_size  # the paper layout's 8 values


def cfg(**changes) -> DDPGConfig:
    base = DDPGConfig(hidden=(16, 16), gamma=0.9, tau=1.0, lr_actor=1e-3, lr_critic=1e-3,
                      batch_size=B, buffer_size=100, exploration="gaussian")
    return base.replace(**changes)


@functools.cache
def _learner(changes: tuple) -> tuple[DDPG, callable]:
    ddpg = DDPG(cfg(**dict(changes)), OBS_SIZE)
    return ddpg, jax.jit(ddpg.update)


def learner(**changes) -> tuple[DDPG, callable]:
    """A learner and its jitted update; one compile per distinct configuration."""
    return _learner(tuple(sorted(changes.items())))


@functools.cache
def _init(hidden: tuple):
    return jax.jit(DDPG(cfg(hidden=hidden), OBS_SIZE).init)


@functools.cache
def _reference(hidden: tuple):
    """Jitted Q(s, a), Q'(s', mu'(s')) and Q(s', mu(s')) of a state and a batch."""
    ddpg = DDPG(cfg(hidden=hidden), OBS_SIZE)

    def ref(st, batch):
        def critic(tree):  # the single critic of a learner without twin critics
            return jax.tree_util.tree_map(lambda x: x[0], tree)

        q = ddpg.critic.apply(critic(st.critic), batch.obs, batch.action)
        next_q = ddpg.critic.apply(critic(st.target_critic), batch.next_obs,
                                   ddpg.actor.apply(st.target_actor, batch.next_obs))
        next_q_online = ddpg.critic.apply(critic(st.critic), batch.next_obs,
                                          ddpg.actor.apply(st.actor, batch.next_obs))
        return q, next_q, next_q_online

    return jax.jit(ref)


def reference(st, batch):
    return _reference((16, 16))(st, batch)


def init_state(seed: int = 0):
    return _init((16, 16))(jax.random.PRNGKey(seed))


def random_batch(seed: int = 0, discount: float = 0.9) -> Transition:
    rng = np.random.default_rng(seed)
    f32 = np.float32
    return Transition(
        obs=jnp.asarray(rng.normal(size=(B, OBS_SIZE)).astype(f32)),
        action=jnp.asarray(rng.uniform(-1, 1, size=(B, ACTION_SIZE)).astype(f32)),
        reward=jnp.asarray((rng.normal(size=B) * 5.0).astype(f32)),
        next_obs=jnp.asarray(rng.normal(size=(B, OBS_SIZE)).astype(f32)),
        discount=jnp.full((B,), discount, jnp.float32),
    )


@jax.jit
def perturbed(tree, key, scale: float = 0.3):
    """A tree with every leaf shifted by noise (targets that differ from the online nets)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    keys = jax.random.split(key, len(leaves))
    return treedef.unflatten(
        [x + scale * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys, strict=True)]
    )


def state_with_distinct_targets(seed: int = 0):
    st = init_state(seed)
    return st.replace(target_actor=perturbed(st.target_actor, jax.random.PRNGKey(100 + seed)),
                      target_critic=perturbed(st.target_critic, jax.random.PRNGKey(200 + seed)))


def allclose_trees(a, b, **kw) -> None:
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), **kw)


# ------------------------------------------------------------------------ critic target ------

def test_init_targets_are_copies_and_actions_are_bounded():
    ddpg, _ = learner()
    st = init_state(0)
    assert trees_equal(st.actor, st.target_actor) and trees_equal(st.critic, st.target_critic)
    obs = jnp.asarray(np.random.default_rng(1).normal(size=(64, OBS_SIZE)).astype(np.float32) * 10)
    a = jax.jit(ddpg.act)(st.actor, obs)
    assert a.shape == (64, ACTION_SIZE) and float(jnp.max(jnp.abs(a))) <= 1.0


def test_actor_final_layer_init_is_symmetric_and_small():
    params = jax.jit(Actor(hidden=(300, 400)).init)(jax.random.PRNGKey(0), jnp.zeros((1, OBS_SIZE)))
    layers = params["params"]
    final = layers[f"Dense_{len(layers) - 1}"]["kernel"]
    w = np.asarray(final)
    assert FINAL_INIT_SCALE == 3e-3 and w.shape == (400, ACTION_SIZE)
    assert np.all(np.abs(w) <= 3e-3)
    # U(-3e-3, 3e-3): both signs in about equal numbers, spread over the whole range
    # (nn.initializers.uniform(3e-3) draws from [0, 3e-3): no negative weight at all).
    assert np.mean(w < 0) == pytest.approx(0.5, abs=0.05)
    assert w.min() < -2.9e-3 and w.max() > 2.9e-3
    assert abs(float(w.mean())) < 2e-4


def test_critic_target_equals_reward_when_discount_is_zero():
    _, update = learner()
    st = state_with_distinct_targets()
    batch = random_batch(seed=1, discount=0.0)
    _, m = update(st, batch)
    q, _, _ = reference(st, batch)
    expected = jnp.mean((q - batch.reward) ** 2)
    np.testing.assert_allclose(float(m["critic_loss"]), float(expected), rtol=1e-5)
    np.testing.assert_allclose(float(m["q_mean"]), float(jnp.mean(q)), rtol=1e-5, atol=1e-7)
    # With discount 0 the next observation plays no part (no bootstrap on termination).
    other = batch.replace(next_obs=batch.next_obs * 100.0 + 3.0)
    _, m2 = update(st, other)
    assert float(m2["critic_loss"]) == float(m["critic_loss"])


def test_critic_target_bootstraps_through_the_target_networks():
    _, update = learner()
    st = state_with_distinct_targets()
    batch = random_batch(seed=2, discount=0.9)
    _, m = update(st, batch)
    q, next_q, next_q_online = reference(st, batch)
    target = batch.reward + 0.9 * next_q
    np.testing.assert_allclose(float(m["critic_loss"]), float(jnp.mean((q - target) ** 2)),
                               rtol=1e-5)
    # ... and not through the online networks (they differ from the targets here).
    wrong = jnp.mean((q - batch.reward - 0.9 * next_q_online) ** 2)
    assert abs(float(wrong) - float(m["critic_loss"])) > 1e-3 * float(m["critic_loss"])


def test_per_row_discount_mixes_terminal_and_bootstrapped_rows():
    _, update = learner()
    st = state_with_distinct_targets()
    disc = jnp.where(jnp.arange(B) % 3 == 0, 0.0, 0.9)
    batch = random_batch(seed=3).replace(discount=disc)
    _, m = update(st, batch)
    q, next_q, _ = reference(st, batch)
    expected = jnp.mean((q - (batch.reward + disc * next_q)) ** 2)
    np.testing.assert_allclose(float(m["critic_loss"]), float(expected), rtol=1e-5)


def test_update_lowers_the_critic_loss_on_a_fixed_batch():
    _, update = learner(tau=0.1)
    st = init_state(4)
    batch = random_batch(seed=4, discount=0.0)
    losses = []
    for _ in range(300):
        st, m = update(st, batch)
        losses.append(float(m["critic_loss"]))
    assert losses[-1] < 0.2 * losses[0], losses[::50]
    assert all(np.isfinite(losses))


# ---------------------------------------------------------------------- target updates -------

def test_soft_update_function():
    online = {"w": jnp.arange(4.0), "b": {"c": jnp.full((2, 2), 10.0)}}
    target = {"w": jnp.zeros(4), "b": {"c": jnp.full((2, 2), -10.0)}}
    out = soft_update(target, online, 0.25)
    np.testing.assert_allclose(np.asarray(out["w"]), 0.25 * np.arange(4.0))
    np.testing.assert_allclose(np.asarray(out["b"]["c"]), np.full((2, 2), 0.25 * 10 - 0.75 * 10))
    hard = soft_update(target, online, 1.0)
    assert trees_equal(hard, online)
    # Repeated soft updates converge geometrically to the online values.
    t = target
    for _ in range(10):
        t = soft_update(t, online, 0.5)
    np.testing.assert_allclose(np.asarray(t["w"]), np.arange(4.0) * (1 - 0.5**10), rtol=1e-6)


def test_hard_target_update_through_ddpg_update():
    _, update = learner(tau=1.0)
    st = state_with_distinct_targets()
    new, _ = update(st, random_batch(seed=5))
    assert not trees_equal(new.actor, st.actor) and not trees_equal(new.critic, st.critic)
    assert trees_equal(new.target_actor, new.actor)
    assert trees_equal(new.target_critic, new.critic)


def test_soft_target_update_through_ddpg_update():
    tau = 0.1
    _, update = learner(tau=tau)
    st = state_with_distinct_targets()
    new, _ = update(st, random_batch(seed=6))
    expected_actor = jax.tree_util.tree_map(lambda t, o: tau * o + (1 - tau) * t,
                                            st.target_actor, new.actor)
    expected_critic = jax.tree_util.tree_map(lambda t, o: tau * o + (1 - tau) * t,
                                             st.target_critic, new.critic)
    allclose_trees(new.target_actor, expected_actor, rtol=1e-6, atol=1e-7)
    allclose_trees(new.target_critic, expected_critic, rtol=1e-6, atol=1e-7)
    # The targets moved, but only part of the way.
    assert not trees_equal(new.target_actor, st.target_actor)
    assert not trees_equal(new.target_actor, new.actor)


def test_gaussian_exploration_is_clipped_and_epsilon_follows_its_schedule():
    ddpg = DDPG(cfg(noise_std=5.0), OBS_SIZE)
    st = init_state(0)
    obs = jnp.zeros((2000, OBS_SIZE))
    a = jax.jit(ddpg.explore)(jax.random.PRNGKey(1), st, obs, jnp.int32(0))
    assert float(jnp.max(jnp.abs(a))) <= 1.0 and float(jnp.std(a)) > 0.5
    eps = DDPG(cfg(exploration="epsilon", eps_start=1.0, eps_end=0.0, eps_decay_steps=100), OBS_SIZE)
    explore = jax.jit(eps.explore)
    greedy = jax.jit(eps.act)(st.actor, obs)
    early = explore(jax.random.PRNGKey(2), st, obs, jnp.int32(0))
    late = explore(jax.random.PRNGKey(2), st, obs, jnp.int32(1000))
    assert float(jnp.mean(jnp.all(early == greedy, axis=-1))) < 0.01  # eps = 1: all random
    assert trees_equal(late, greedy)  # eps = 0 after the decay: all greedy


@pytest.mark.parametrize("changes", [{"tau": 0.0}, {"tau": 1.5}, {"gamma": 1.0},
                                     {"exploration": "boltzmann"}, {"batch_size": 0},
                                     {"n_step": 0}, {"policy_delay": 0}, {"twin_critics": 1},
                                     {"target_noise": -0.1}, {"obs_norm": "yes"}])
def test_invalid_config_raises(changes):
    with pytest.raises(ValueError):
        cfg(**changes)


# ------------------------------------------------------------------------ TD3's switches ------

def test_twin_critics_target_is_the_smaller_of_the_two():
    ddpg, update = learner(twin_critics=True)
    st = jax.jit(ddpg.init)(jax.random.PRNGKey(3))
    assert jax.tree_util.tree_leaves(st.critic)[0].shape[0] == 2
    batch = random_batch(4)
    q2 = ddpg.q_values(st.target_critic, st.obs_stats, batch.next_obs,
                       ddpg.act(st.target_actor, batch.next_obs))
    assert not np.allclose(q2[0], q2[1])  # two independently initialised critics
    target = ddpg._target(st, batch, jax.random.PRNGKey(0))
    np.testing.assert_allclose(target, batch.reward + batch.discount * jnp.min(q2, axis=0),
                               rtol=1e-5, atol=1e-5)


def test_target_smoothing_noise_moves_the_target():
    plain, _ = learner()
    noisy, _ = learner(target_noise=0.5, target_noise_clip=0.1)
    st = init_state(5)
    batch = random_batch(6)
    t0 = plain._target(st, batch, jax.random.PRNGKey(1))
    t1 = noisy._target(st, batch, jax.random.PRNGKey(1))
    assert not np.allclose(t0, t1)
    # the same key gives the same noise: the target is a function of (state, batch, key)
    np.testing.assert_array_equal(t1, noisy._target(st, batch, jax.random.PRNGKey(1)))


def test_delayed_actor_moves_every_second_update():
    ddpg, update = learner(policy_delay=2, tau=0.5)
    st = init_state(7)
    batch = random_batch(8)
    one, _ = update(st, batch)
    two, _ = update(one, batch)
    assert trees_equal(one.actor, st.actor) and trees_equal(one.target_critic, st.target_critic)
    assert not trees_equal(one.critic, st.critic)
    assert not trees_equal(two.actor, one.actor) and not trees_equal(two.target_actor, st.target_actor)


def test_layernorm_critic_has_norm_parameters_and_updates():
    ddpg, update = learner(critic_layernorm=True)
    st = jax.jit(ddpg.init)(jax.random.PRNGKey(9))
    assert "LayerNorm_0" in st.critic["params"]
    new, m = update(st, random_batch(10))
    assert np.isfinite(float(m["critic_loss"])) and not trees_equal(new.critic, st.critic)
