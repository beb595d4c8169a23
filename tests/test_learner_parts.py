"""The learner's parts beside the update: n-step returns, observation statistics, the set encoder."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.agents.networks import Actor, Critic, NetSpec, PolicyNet, standardize
from jaxuam.agents.normalizer import init_stats, update_stats
from jaxuam.agents.nstep import init_window, push
from jaxuam.agents.replay import Transition
from jaxuam.airspace.radar import radar_layout
from jaxuam.layouts import OBS_LAYOUTS

GAMMA = 0.9


def _step(reward, discount, ended, valid=True, b=1, tag=0.0):
    f = jnp.float32
    return (Transition(obs=jnp.full((b, 1), tag, f), action=jnp.zeros((b, 2), f),
                       reward=jnp.full((b,), reward, f), next_obs=jnp.full((b, 1), tag + 0.5, f),
                       discount=jnp.full((b,), discount, f)),
            jnp.full((b,), valid), jnp.full((b,), ended))


def _run(steps, n=3):
    window = init_window(n, 1, 1, 2)
    out = []
    for r, d, e, v, tag in steps:
        tr, valid, ended = _step(r, d, e, v, tag=tag)
        window, emitted, ok = push(window, tr, valid, ended)
        if bool(ok[0]):
            out.append(jax.tree_util.tree_map(lambda x: np.asarray(x)[0], emitted))
    return out


def test_nstep_return_sums_three_rewards_and_bootstraps_with_gamma_cubed():
    out = _run([(1.0, GAMMA, False, True, t) for t in range(5)])
    assert len(out) == 3  # emitted n - 1 = 2 steps late
    first = out[0]
    assert first.obs[0] == 0.0 and first.next_obs[0] == 2.5
    np.testing.assert_allclose(first.reward, 1 + GAMMA + GAMMA**2, rtol=1e-6)
    np.testing.assert_allclose(first.discount, GAMMA**3, rtol=1e-6)


def test_nstep_stops_at_a_termination_and_at_a_time_out():
    # step 1 terminates (discount 0): R = r0 + g r1, no bootstrap, next obs of step 1
    term = _run([(1.0, GAMMA, False, True, 0), (5.0, 0.0, True, True, 1),
                 (7.0, GAMMA, False, True, 2), (7.0, GAMMA, False, True, 3)])
    np.testing.assert_allclose(term[0].reward, 1 + GAMMA * 5, rtol=1e-6)
    assert term[0].discount == 0.0 and term[0].next_obs[0] == 1.5
    # a time-out at step 1 (discount gamma, ended): bootstraps with gamma^2 from its final obs
    trunc = _run([(1.0, GAMMA, False, True, 0), (5.0, GAMMA, True, True, 1),
                  (7.0, GAMMA, False, True, 2), (7.0, GAMMA, False, True, 3)])
    np.testing.assert_allclose(trunc[0].reward, 1 + GAMMA * 5, rtol=1e-6)
    np.testing.assert_allclose(trunc[0].discount, GAMMA**2, rtol=1e-6)
    assert trunc[0].next_obs[0] == 1.5
    # the step that ended is itself emitted as a one-step transition
    np.testing.assert_allclose(term[1].reward, 5.0) and np.testing.assert_allclose(term[1].discount, 0)


def test_nstep_never_emits_invalid_starts():
    out = _run([(1.0, GAMMA, True, True, 0), (0.0, GAMMA, False, False, 1),
                (0.0, GAMMA, False, False, 2), (0.0, GAMMA, False, False, 3)])
    assert len(out) == 1 and out[0].obs[0] == 0.0


def test_statistics_match_numpy_and_share_slots():
    spec = NetSpec.of(OBS_LAYOUTS["radar"])
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(300, spec.size)).astype(np.float32) * 3 + 1
    start, k, width, present = spec.sets[0]
    flags = rng.uniform(size=(300, k)) < 0.4
    for j in range(k):
        obs[:, start + j * width + present] = flags[:, j]
    valid = rng.uniform(size=300) < 0.8
    stats = init_stats(spec)
    for part in np.array_split(np.arange(300), 3):  # three batches give the statistics of all
        stats = jax.jit(update_stats, static_argnums=3)(stats, obs[part], valid[part], spec)
    own = obs[valid, 0]
    np.testing.assert_allclose(stats["mean"][0], own.mean(), rtol=1e-4)
    np.testing.assert_allclose(stats["var"][0], own.var(), rtol=1e-3)
    # value 0 of the obstacle slots: one statistic over every present slot
    cols = [start + j * width for j in range(k)]
    seen = np.concatenate([obs[valid & flags[:, j], c] for j, c in enumerate(cols)])
    s = spec.stat_of_column[cols[0]]
    assert all(spec.stat_of_column[c] == s for c in cols)
    np.testing.assert_allclose(stats["mean"][s], seen.mean(), rtol=1e-4)
    np.testing.assert_allclose(stats["var"][s], seen.var(), rtol=1e-3)
    z = standardize(jnp.asarray(obs), stats["mean"], stats["var"], spec)
    np.testing.assert_array_equal(np.asarray(z)[:, start + present], obs[:, start + present])


def _radar_obs(spec, n=16, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, spec.size)).astype(np.float32) * 0.3
    for start, k, width, present in spec.sets:
        for j in range(k):
            obs[:, start + j * width + present] = rng.uniform(size=n) < 0.5
    return obs


def test_set_encoder_ignores_slot_order_and_empty_slots():
    spec = NetSpec.of(OBS_LAYOUTS["radar"])
    actor = Actor(hidden=(32,), spec=spec, features=16)
    obs = _radar_obs(spec)
    params = actor.init(jax.random.PRNGKey(0), obs[:1])
    start, k, width, present = spec.sets[0]
    slots = obs[:, start:start + k * width].reshape(-1, k, width)
    shuffled = obs.copy()
    shuffled[:, start:start + k * width] = slots[:, ::-1].reshape(len(obs), -1)
    np.testing.assert_allclose(actor.apply(params, obs), actor.apply(params, shuffled), atol=1e-6)
    junk = obs.copy()  # what an empty slot holds does not matter
    empty = slots[..., present] < 0.5
    junk_slots = junk[:, start:start + k * width].reshape(-1, k, width)
    junk_slots[empty] = np.where(np.arange(width) == present, 0.0, 9.0)
    junk[:, start:start + k * width] = junk_slots.reshape(len(obs), -1)
    np.testing.assert_allclose(actor.apply(params, obs), actor.apply(params, junk), atol=1e-6)
    q = Critic(hidden=(32,), spec=spec, features=16, layernorm=True)
    qp = q.init(jax.random.PRNGKey(1), obs[:1], jnp.zeros((1, 2)))
    assert q.apply(qp, obs, jnp.zeros((len(obs), 2))).shape == (len(obs),)


def test_weights_trained_with_k_slots_fly_with_any_k():
    wide = NetSpec.of(radar_layout("radar16", 16, 5))
    net = PolicyNet((32,), "radar", features=16)
    params = net.template()
    other = Actor(hidden=(32,), spec=wide, features=16)
    obs = _radar_obs(wide)
    a = other.apply(params, obs)  # the same weights read 16 obstacle and 5 PPZ slots
    assert a.shape == (len(obs), 2) and np.all(np.isfinite(np.asarray(a)))


def test_policy_net_round_trips_through_meta_and_old_files_read_as_plain():
    net = PolicyNet((64, 64), "radar", 32, True)
    assert PolicyNet.from_meta(net.meta()) == net
    assert PolicyNet.from_meta({"hidden": [64, 64], "obs_layout": "paper"}) == PolicyNet((64, 64))
    paper = PolicyNet((300, 400)).template()
    assert set(paper) == {"params"} and set(paper["params"]) == {"Dense_0", "Dense_1", "Dense_2"}
    normed = PolicyNet((8,), "radar", 16, True).template()
    assert set(normed["obs_norm"]["encoder"]) == {"mean", "var"}
