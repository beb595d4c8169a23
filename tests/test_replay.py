"""The circular replay buffer: wrap-around, saturation, compaction of valid rows, sampling."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuam.agents.replay import ReplayBuffer, Transition, add, init_buffer, sample

OBS, ACT = 3, 2

_add = jax.jit(add)
_sample = jax.jit(sample, static_argnums=2)


def batch(ids, obs_size: int = OBS, act_size: int = ACT) -> Transition:
    """Transitions whose every field encodes its id (``id``, ``-id``, ``id + 0.5`` ...)."""
    ids = np.asarray(ids, np.float32)
    n = ids.shape[0]
    return Transition(
        obs=jnp.asarray(np.repeat(ids[:, None], obs_size, 1)),
        action=jnp.asarray(np.repeat(-ids[:, None], act_size, 1)),
        reward=jnp.asarray(ids + 0.5),
        next_obs=jnp.asarray(np.repeat(ids[:, None] + 0.25, obs_size, 1)),
        discount=jnp.asarray(np.full(n, 0.9, np.float32)),
    )


def stored_ids(buf: ReplayBuffer) -> np.ndarray:
    """The id stored in every slot (0 for a slot never written)."""
    return np.asarray(buf.data.obs[:, 0])


class RingModel:
    """Plain-Python reference: a list of capacity slots and a write pointer."""

    def __init__(self, capacity: int):
        self.slots = [0.0] * capacity
        self.ptr = 0
        self.size = 0

    def add(self, ids, valid):
        for i, v in zip(ids, valid, strict=True):
            if v:
                self.slots[self.ptr] = float(i)
                self.ptr = (self.ptr + 1) % len(self.slots)
                self.size = min(self.size + 1, len(self.slots))


def test_init_buffer_is_empty_with_the_right_shapes():
    buf = init_buffer(7, OBS, ACT)
    assert buf.capacity == 7
    assert int(buf.ptr) == 0 and int(buf.size) == 0
    assert buf.data.obs.shape == (7, OBS) and buf.data.next_obs.shape == (7, OBS)
    assert buf.data.action.shape == (7, ACT)
    assert buf.data.reward.shape == (7,) and buf.data.discount.shape == (7,)
    for leaf in jax.tree_util.tree_leaves(buf.data):
        assert leaf.dtype == jnp.float32
        assert not np.any(np.asarray(leaf))


def test_wraps_around_and_size_saturates():
    cap = 5
    buf, model = init_buffer(cap, OBS, ACT), RingModel(cap)
    next_id = 1
    sizes = []
    for n in (3, 4, 2, 5, 1):  # 15 writes into 5 slots: wraps around three times
        ids = list(range(next_id, next_id + n))
        next_id += n
        buf = _add(buf, batch(ids), jnp.ones(n, bool))
        model.add(ids, [True] * n)
        assert int(buf.ptr) == model.ptr
        assert int(buf.size) == model.size
        np.testing.assert_array_equal(stored_ids(buf), model.slots)
        sizes.append(int(buf.size))
    assert sizes == [3, 5, 5, 5, 5]  # saturates at the capacity, never beyond
    # After 15 writes the newest 5 are kept: ids 11..15, id 15 in slot (15 - 1) % 5 = 4.
    assert int(buf.ptr) == 15 % cap
    np.testing.assert_array_equal(stored_ids(buf), [11, 12, 13, 14, 15])
    # Every field of a slot belongs to the same transition.
    ids = stored_ids(buf)
    np.testing.assert_array_equal(np.asarray(buf.data.action[:, 0]), -ids)
    np.testing.assert_array_equal(np.asarray(buf.data.reward), ids + 0.5)
    np.testing.assert_array_equal(np.asarray(buf.data.next_obs[:, 1]), ids + 0.25)


def test_a_batch_as_large_as_the_buffer_overwrites_every_slot():
    cap = 4
    buf = _add(init_buffer(cap, OBS, ACT), batch([1, 2, 3]), jnp.ones(3, bool))
    buf = _add(buf, batch([4, 5, 6, 7]), jnp.ones(4, bool))
    assert int(buf.ptr) == (3 + 4) % cap and int(buf.size) == cap
    np.testing.assert_array_equal(stored_ids(buf), [5, 6, 7, 4])


def test_add_writes_only_valid_rows_in_order():
    cap = 8
    buf, model = init_buffer(cap, OBS, ACT), RingModel(cap)
    steps = [
        ([1, 2, 3, 4, 5], [True, False, True, True, False]),  # -> 1, 3, 4
        ([6, 7, 8, 9, 10], [False, False, False, False, False]),  # nothing
        ([11, 12, 13, 14, 15], [False, True, True, False, True]),  # -> 12, 13, 15
        ([16, 17, 18, 19, 20], [True, True, True, False, True]),  # -> 16, 17; 18, 20 wrap
    ]
    for ids, valid in steps:
        buf = _add(buf, batch(ids), jnp.asarray(valid))
        model.add(ids, valid)
        assert int(buf.ptr) == model.ptr and int(buf.size) == model.size
        np.testing.assert_array_equal(stored_ids(buf), model.slots)
    np.testing.assert_array_equal(stored_ids(buf), [18, 20, 4, 12, 13, 15, 16, 17])


def test_all_invalid_batch_changes_nothing():
    buf = _add(init_buffer(4, OBS, ACT), batch([1, 2]), jnp.ones(2, bool))
    after = _add(buf, batch([7, 8, 9]), jnp.zeros(3, bool))
    assert int(after.ptr) == int(buf.ptr) == 2 and int(after.size) == 2
    for a, b in zip(jax.tree_util.tree_leaves(after), jax.tree_util.tree_leaves(buf), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_add_casts_to_the_buffer_dtype():
    b = batch([1, 2])
    b = b.replace(reward=b.reward.astype(jnp.float16), discount=jnp.asarray([1, 0], jnp.int32))
    buf = add(init_buffer(4, OBS, ACT), b, jnp.ones(2, bool))
    assert buf.data.reward.dtype == jnp.float32 and buf.data.discount.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(buf.data.discount[:2]), [1.0, 0.0])


def test_sample_never_returns_unwritten_slots():
    cap = 1000
    buf = init_buffer(cap, OBS, ACT)
    ids = np.arange(1, 11)  # 10 written slots out of 1000; the other 990 hold zeros
    buf = _add(buf, batch(ids), jnp.ones(10, bool))
    got = _sample(buf, jax.random.PRNGKey(0), 4000)
    obs_ids = np.asarray(got.obs[:, 0])
    assert np.all(obs_ids != 0), "sampled a slot that was never written"
    assert set(obs_ids.tolist()) == set(ids.tolist())  # and every written slot is reachable
    # The sampled fields of one row come from the same transition.
    np.testing.assert_array_equal(np.asarray(got.reward), obs_ids + 0.5)
    np.testing.assert_array_equal(np.asarray(got.action[:, 1]), -obs_ids)
    np.testing.assert_array_equal(np.asarray(got.next_obs[:, 2]), obs_ids + 0.25)
    # Roughly uniform over the written slots: each of the 10 gets about 400 of 4000.
    counts = np.bincount(obs_ids.astype(int), minlength=11)[1:]
    assert counts.min() > 300 and counts.max() < 500, counts


def test_sample_after_wrap_covers_the_whole_buffer():
    cap = 6
    buf = _add(init_buffer(cap, OBS, ACT), batch(np.arange(1, 5)), jnp.ones(4, bool))
    buf = _add(buf, batch(np.arange(5, 9)), jnp.ones(4, bool))  # 8 writes, ids 3..8 remain
    got = np.asarray(_sample(buf, jax.random.PRNGKey(1), 2000).obs[:, 0])
    assert set(got.tolist()) == {3.0, 4.0, 5.0, 6.0, 7.0, 8.0}


def test_sampling_is_deterministic_for_a_key():
    buf = _add(init_buffer(64, OBS, ACT), batch(np.arange(1, 41)), jnp.ones(40, bool))
    a = _sample(buf, jax.random.PRNGKey(42), 32)
    b = _sample(buf, jax.random.PRNGKey(42), 32)
    c = _sample(buf, jax.random.PRNGKey(43), 32)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert not np.array_equal(np.asarray(a.obs), np.asarray(c.obs))
    # Jitted and eager sampling agree.
    np.testing.assert_array_equal(np.asarray(sample(buf, jax.random.PRNGKey(42), 32).obs),
                                  np.asarray(a.obs))


@pytest.mark.parametrize("n_writes", [0, 1])
def test_sample_of_a_nearly_empty_buffer_stays_in_range(n_writes):
    buf = init_buffer(5, OBS, ACT)
    if n_writes:
        buf = _add(buf, batch([3]), jnp.ones(1, bool))
    got = np.asarray(_sample(buf, jax.random.PRNGKey(0), 50).obs[:, 0])
    assert np.all(got == (3.0 if n_writes else 0.0))  # slot 0 only
