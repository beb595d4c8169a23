"""The split replay: single-UAV airspaces' transitions in a part of their own, a fixed share drawn."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuam.agents.replay import (
    add_split,
    init_buffer,
    sample_split,
    split_by_shares,
    stored,
)
from jaxuam.training import solo_replay
from jaxuam.training.mixture import build
from jaxuam.training.presets import PRESETS


def _batch(n: int):
    from jaxuam.agents.replay import empty

    return empty((n,), 3, 2).replace(reward=jnp.arange(n, dtype=jnp.float32))


def test_capacities_and_batches_split_by_share_and_sum_to_the_whole():
    assert split_by_shares(1000, (0.25, 0.75)) == (250, 750)
    assert split_by_shares(256, (0.3, 0.7)) == (77, 179) and sum(split_by_shares(7, (0.5, 0.5))) == 7


def test_each_row_goes_to_its_part_and_each_part_fills_its_share_of_a_draw():
    buffers = (init_buffer(8, 3, 2), init_buffer(16, 3, 2))
    part = np.array([0, 1, 1, 0, 1, 1])
    valid = jnp.array([True, True, False, True, True, True])
    buffers = add_split(buffers, _batch(6), valid, part)
    assert [int(b.size) for b in buffers] == [2, 3] and int(stored(buffers)) == 5
    assert sorted(np.asarray(buffers[0].data.reward[:2]).tolist()) == [0.0, 3.0]
    assert sorted(np.asarray(buffers[1].data.reward[:3]).tolist()) == [1.0, 4.0, 5.0]
    drawn = sample_split(buffers, jax.random.PRNGKey(0), (5, 11))
    rewards = np.asarray(drawn.reward)
    assert set(rewards[:5]) <= {0.0, 3.0} and set(rewards[5:]) <= {1.0, 4.0, 5.0}


def test_updates_wait_for_every_part():
    cfg = PRESETS["default"].replace(solo_share=0.5, buffer_size=32)
    buffers = solo_replay.init_replay(cfg, np.array([0, 1]), 3, 2, False)
    only_rest = add_split(buffers, _batch(4), jnp.ones(4, bool), np.array([1, 1, 1, 1]))
    assert not bool(solo_replay.ready(only_rest, 2))
    both = add_split(only_rest, _batch(1), jnp.ones(1, bool), np.array([0]))
    assert bool(solo_replay.ready(both, 2)) and not bool(solo_replay.ready(both, 6))


def test_the_separation_mixtures_single_uav_slots_form_the_solo_part():
    groups = build("separation", "radar", 64)
    part = solo_replay.parts(PRESETS["default"].replace(solo_share=0.5), groups)
    slots = [g.n_envs * g.limits.max_uavs for g in groups]
    assert part.shape == (sum(slots),) and int(np.sum(part == solo_replay.SOLO)) == 40
    assert np.all(part[:40] == solo_replay.SOLO)  # the solo group comes first
    assert solo_replay.parts(PRESETS["default"], groups) is None  # no split: one buffer
    with pytest.raises(ValueError, match="all of one kind"):
        solo_replay.parts(PRESETS["default"].replace(solo_share=0.5), groups[:1])
    with pytest.raises(ValueError, match="leaves 1 slots"):
        solo_replay.parts(PRESETS["default"].replace(solo_share=0.001, buffer_size=1000), groups)
