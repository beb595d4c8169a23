"""``mvp_radar``: MVP against exactly what the radar senses (issue 31)."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
from conftest import HAND_LIMIT_FIELDS, hand_params, make_state

from jaxuam.airspace import radar
from jaxuam.airspace.env import AirspaceEnv
from jaxuam.config import EnvLimits
from jaxuam.control import controller_names
from jaxuam.control.mvp import mvp
from jaxuam.control.mvp_radar import mvp_radar, radar_intruders

LIMITS = EnvLimits(**HAND_LIMIT_FIELDS, obs_layout="radar")


def _act(fn, state, limits=LIMITS):
    return np.asarray(jax.jit(lambda s: fn(s, None, hand_params(), limits))(state))


def test_it_is_a_default_controller_beside_full_knowledge_mvp():
    names = controller_names()
    assert "mvp_radar" in names and "mvp" in names
    assert names.index("mvp_radar") == names.index("mvp") + 1


def test_within_radar_range_it_is_mvp():
    # Two UAVs head-on 1.5 km apart and an obstacle in the way: all within the radar's 2 km.
    state = make_state([{"pos": (4000.0, 5000.0), "vel": (60.0, 0.0), "dest": (9000.0, 5000.0)},
                        {"pos": (5500.0, 5000.0), "vel": (-60.0, 0.0), "dest": (1000.0, 5000.0)}],
                       static=[(4800.0, 5030.0)], ppz=[(5000.0, 7500.0)], limits=LIMITS)
    np.testing.assert_allclose(_act(mvp_radar, state), _act(mvp, state), atol=1e-6)


def test_an_intruder_beyond_the_radar_is_not_resolved():
    # Head-on at 4 km: inside MVP's 40 s look-ahead (closing at 120 m/s), beyond the radar.
    state = make_state([{"pos": (3000.0, 5000.0), "vel": (60.0, 0.0), "dest": (9000.0, 5000.0)},
                        {"pos": (7000.0, 5003.0), "vel": (-60.0, 0.0), "dest": (1000.0, 5003.0)}],
                       limits=LIMITS)
    full, seen = _act(mvp, state), _act(mvp_radar, state)
    assert np.abs(full[:2, 1]).max() > 0.05  # MVP turns away
    assert np.abs(seen[:2, 1]).max() < 1e-6  # the radar view sees nobody yet


def test_it_resolves_against_the_radars_own_slots():
    rng = np.random.default_rng(4)
    limits = dataclasses.replace(LIMITS, max_uavs=3, max_static=12)
    uavs = [{"pos": tuple(rng.uniform(3500, 6500, 2)), "vel": tuple(rng.uniform(-50, 50, 2))}
            for _ in range(3)]
    state = make_state(uavs, static=[tuple(p) for p in rng.uniform(3000, 7000, (12, 2))],
                       limits=limits)
    params = hand_params()
    it = jax.jit(lambda s: radar_intruders(s, params, limits))(state)
    obs = np.asarray(jax.jit(AirspaceEnv(limits).observe)(state, params))
    slots = obs[:, radar.RADAR_LAYOUT.slices["obstacles"]].reshape(3, -1, radar.OBSTACLE_SLOT_WIDTH)
    k = radar.RADAR_SLOTS["k_obstacles"]
    mask = np.asarray(it.mask)[:, :k]
    np.testing.assert_array_equal(mask, slots[..., -1] == 1.0)
    # The same entities in the same order: the radar's relative positions are the intruders'.
    scale = float(params.sensing.radar_range_m + params.physics.obstacle_safety_m)
    c, s = (np.asarray(v) for v in radar.destination_frame(state))
    rx, ry = np.asarray(it.rx)[:, :k], np.asarray(it.ry)[:, :k]
    px, py = c[:, None] * rx + s[:, None] * ry, -s[:, None] * rx + c[:, None] * ry
    np.testing.assert_allclose(np.where(mask, px / scale, 0), slots[..., 0], atol=1e-5)
    np.testing.assert_allclose(np.where(mask, py / scale, 0), slots[..., 1], atol=1e-5)

