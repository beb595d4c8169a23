"""The radar observation layout: slots, frame, velocities, ranges, masks and invariances."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from conftest import HAND_LIMIT_FIELDS, hand_params, make_state

from jaxuam.airspace import radar
from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.radar import RADAR_LAYOUT, radar_layout
from jaxuam.airspace.sensing import world_action
from jaxuam.config import EnvLimits

LIMITS = EnvLimits(**HAND_LIMIT_FIELDS, obs_layout="radar")
OBSERVE = jax.jit(AirspaceEnv(LIMITS).observe)
C = (5000.0, 5000.0)
W_O, W_P = radar.OBSTACLE_SLOT_WIDTH, radar.PPZ_SLOT_WIDTH
REACH_O = 2000.0 + 50.0  # radar range + obstacle safety, metres
REACH_P = 2000.0 + 1000.0  # ppz range + ppz safety, metres


def _obs(uavs, **kw) -> np.ndarray:
    return np.asarray(OBSERVE(make_state(uavs, limits=LIMITS, **kw), hand_params()))


def _obstacles(row: np.ndarray) -> np.ndarray:
    return row[RADAR_LAYOUT.slices["obstacles"]].reshape(-1, W_O)


def _ppzs(row: np.ndarray) -> np.ndarray:
    return row[RADAR_LAYOUT.slices["ppzs"]].reshape(-1, W_P)


def test_layout_shape_and_names():
    assert LIMITS.obs_size == 5 + 8 * W_O + 3 * W_P == 73
    names = RADAR_LAYOUT.names
    assert len(names) == 73 and names[:5] == ("dest_dist", "vel_x", "vel_y", "edge_x", "edge_y")
    assert names[5:12] == tuple(f"obstacles0_{v}" for v in radar.OBSTACLE_VALUES)
    assert names[-1] == "ppzs2_present"
    assert [s.field for s in RADAR_LAYOUT.sets] == ["obstacles", "ppzs"]


def test_head_on_uav_in_the_destination_frame():
    # UAV 0 flies north toward a destination due north; UAV 1 comes head-on 1000 m ahead.
    north = (C[0], C[1] + 3000.0)
    obs = _obs([{"pos": C, "vel": (0.0, 70.0), "dest": north},
                {"pos": (C[0], C[1] + 1000.0), "vel": (0.0, -70.0), "dest": C}])
    row = obs[0]
    np.testing.assert_allclose(row[:3], [0.3, 1.0, 0.0], atol=1e-6)  # frame x = north
    slot = _obstacles(row)[0]
    # ahead (+x), closing at 140 m/s (rel vx = -140 / 140), gap 950 m of 2000, a UAV, present
    np.testing.assert_allclose(slot, [1000.0 / REACH_O, 0.0, -1.0, 0.0, 1 - 950 / 2000, 1, 1],
                               atol=1e-6)
    assert not np.any(_obstacles(row)[1:]) and not np.any(_ppzs(row))


def test_left_is_positive_y_and_order_is_nearest_first():
    # Destination east; a static obstacle 300 m north (left of the track), another 200 m south.
    obs = _obs([{"pos": C, "dest": (C[0] + 3000.0, C[1])}],
               static=[(C[0], C[1] + 300.0), (C[0], C[1] - 200.0)])
    slots = _obstacles(obs[0])
    np.testing.assert_allclose(slots[0, :2], [0.0, -200.0 / REACH_O], atol=1e-6)
    np.testing.assert_allclose(slots[1, :2], [0.0, 300.0 / REACH_O], atol=1e-6)
    assert slots[0, 5] == 0.0 and slots[:2, 6].tolist() == [1.0, 1.0] and not np.any(slots[2:])


def test_dynamic_obstacle_velocity_is_seen():
    obs = _obs([{"pos": C, "dest": (C[0] + 3000.0, C[1])}],
               dyn=[{"center": (C[0] + 500.0, C[1]), "axis": (0.0, 1.0), "speed": 35.0,
                     "dir": -1.0}])
    slot = _obstacles(obs[0])[0]
    np.testing.assert_allclose(slot[2:4], [0.0, -35.0 / 140.0], atol=1e-6)


def test_range_edges_and_masks():
    inside, outside = C[0] + REACH_O - 1.0, C[0] + REACH_O + 1.0
    seen = _obs([{"pos": C}], static=[(inside, C[1])])
    unseen = _obs([{"pos": C}], static=[(outside, C[1])])
    assert _obstacles(seen[0])[0, 6] == 1.0 and _obstacles(seen[0])[0, 4] < 1e-3
    assert not np.any(_obstacles(unseen[0]))
    ppz = _obs([{"pos": C}], ppz=[(C[0] + 2500.0, C[1]), (C[0] + REACH_P + 1.0, C[1])])
    slots = _ppzs(ppz[0])
    np.testing.assert_allclose(slots[0], [2500.0 / REACH_P, 0.0, 1 - 1500 / 2000, 1.0], atol=1e-6)
    assert not np.any(slots[1:])


def test_ended_and_absent_uavs_are_not_seen_and_absent_rows_are_zero():
    obs = _obs([{"pos": C}, {"pos": (C[0] + 300.0, C[1]), "status": 1}])
    assert not np.any(_obstacles(obs[0])) and not np.any(obs[2])


def test_border_is_seen_in_the_frame():
    # 200 m from the west border, destination east: the border is behind (-x), closeness 0.8.
    obs = _obs([{"pos": (200.0, 5000.0), "dest": (3200.0, 5000.0)}])
    np.testing.assert_allclose(obs[0, 3:5], [-0.8, 0.0], atol=1e-6)


def test_observation_turns_with_the_scene():
    # The whole scene turned by 90 degrees about the centre reads the same (away from borders).
    def turn(p):
        return (C[0] - (p[1] - C[1]), C[1] + (p[0] - C[0]))

    def tv(v):
        return (-v[1], v[0])

    uavs = [{"pos": C, "vel": (20.0, 5.0), "dest": (C[0] + 3000.0, C[1] + 400.0)},
            {"pos": (C[0] + 600.0, C[1] + 100.0), "vel": (-30.0, 10.0), "dest": C}]
    statics = [(C[0] + 200.0, C[1] - 250.0)]
    ppz = [(C[0] + 1800.0, C[1] + 900.0)]
    turned = [{"pos": turn(u["pos"]), "vel": tv(u["vel"]), "dest": turn(u["dest"])} for u in uavs]
    a = _obs(uavs, static=statics, ppz=ppz)
    b = _obs(turned, static=[turn(p) for p in statics], ppz=[turn(p) for p in ppz])
    np.testing.assert_allclose(a, b, atol=2e-5)


def test_entity_order_does_not_change_the_observation():
    statics = [(C[0] + 200.0, C[1] - 250.0), (C[0] - 700.0, C[1] + 100.0)]
    a = _obs([{"pos": C}], static=statics)
    b = _obs([{"pos": C}], static=statics[::-1])
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("k", [1, 2, 12])
def test_any_slot_count_registers_and_keeps_the_nearest(k):
    small = radar_layout(f"radar{k}", k_obstacles=k, k_ppz=1)
    assert small.size == 5 + k * W_O + W_P
    statics = [(C[0] + 300.0, C[1]), (C[0] + 100.0, C[1])]
    state = make_state([{"pos": C}], static=statics, limits=LIMITS)
    row = np.asarray(small.encode(state, None, hand_params(), LIMITS))[0]
    full = _obs([{"pos": C}], static=statics)[0]
    n = min(k, 2)
    np.testing.assert_allclose(row[5:5 + n * W_O], full[5:5 + n * W_O], atol=1e-6)


@pytest.mark.parametrize("dest", [(8000.0, 5000.0), (5000.0, 9000.0), (1000.0, 2000.0)])
def test_action_is_read_in_the_destination_frame(dest):
    # (1, 0) accelerates straight at the destination, (0, 1) to the left of the trip, whatever
    # way the trip runs; the paper layout's actions are already world-frame.
    state = make_state([{"pos": C, "dest": dest}], limits=LIMITS)
    e = np.subtract(dest, C) / np.hypot(*np.subtract(dest, C))
    along = np.asarray(world_action("radar", state, jax.numpy.asarray([[1.0, 0.0]] * 3)))[0]
    left = np.asarray(world_action("radar", state, jax.numpy.asarray([[0.0, 1.0]] * 3)))[0]
    np.testing.assert_allclose(along, e, atol=1e-6)
    np.testing.assert_allclose(left, [-e[1], e[0]], atol=1e-6)
    a = jax.numpy.asarray([[0.3, -0.7]] * 3)
    np.testing.assert_array_equal(np.asarray(world_action("paper", state, a)), np.asarray(a))


def test_the_action_frame_is_the_observation_frame():
    # Accelerating along the trip from rest gives a velocity the radar reads as straight ahead.
    env = AirspaceEnv(LIMITS)
    state = make_state([{"pos": C, "dest": (2000.0, 8000.0)}], limits=LIMITS)
    action = world_action("radar", state, jax.numpy.asarray([[1.0, 0.0]] * 3))
    _, state1, *_ = jax.jit(env.step)(jax.random.PRNGKey(0), state, action, hand_params())
    vel = _obs_state(state1)[0, RADAR_LAYOUT.slices["vel"]]
    assert vel[0] > 0.0 and abs(vel[1]) < 1e-4 * vel[0]


def _obs_state(state) -> np.ndarray:
    return np.asarray(OBSERVE(state, hand_params()))
