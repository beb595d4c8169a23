"""Kinematics (0.3 g per axis, 70 m/s, trapezoidal update) and dynamic-obstacle motion."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import (
    MAX_ACCEL,
    MAX_SPEED,
    compiled,
    hand_params,
    hand_step,
    keys,
    make_state,
    stage,
)

from jaxuam.airspace import ABSENT, ARRIVED, COLLIDED, ENTERED_PPZ, EXITED, TIMED_OUT
from jaxuam.airspace.dynamics import integrate_uavs, move_dynamic, sanitize_action

P0 = (3000.0, 4000.0)


def _vel_after(vel, action, **physics):
    """Velocity of a lone UAV after one env step from ``P0`` with ``vel`` and ``action``."""
    state = make_state([{"pos": P0, "vel": vel, "dest": (9000.0, 9000.0)}])
    _, s1, *_ = hand_step(state, action, hand_params(**physics))
    return np.asarray(s1.vel[0], np.float64), np.asarray(s1.pos[0], np.float64)


@pytest.mark.parametrize(
    "action, expected",
    [
        ((1.0, -1.0), (MAX_ACCEL, -MAX_ACCEL)),
        ((5.0, -5.0), (MAX_ACCEL, -MAX_ACCEL)),  # out of range behaves as +-1
        ((1e30, -3.0), (MAX_ACCEL, -MAX_ACCEL)),
        ((0.5, 0.0), (0.5 * MAX_ACCEL, 0.0)),
        ((-0.25, 0.75), (-0.25 * MAX_ACCEL, 0.75 * MAX_ACCEL)),
    ],
)
def test_per_axis_acceleration_cap(action, expected):
    v1, _ = _vel_after((0.0, 0.0), action)
    np.testing.assert_allclose(v1, expected, rtol=1e-5, atol=1e-5)
    assert abs(MAX_ACCEL - 0.3 * 9.80665) < 1e-9


def test_action_five_equals_action_one():
    a, pa = _vel_after((10.0, -20.0), (5.0, 5.0))
    b, pb = _vel_after((10.0, -20.0), (1.0, 1.0))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(pa, pb)


def test_acceleration_scales_with_dt():
    v1, _ = _vel_after((0.0, 0.0), (1.0, 0.0), dt_s=2.0)
    np.testing.assert_allclose(v1, (2.0 * MAX_ACCEL, 0.0), rtol=1e-5)


def test_speed_norm_clipped_to_70():
    # 69 m/s east plus a full diagonal push: unclipped it would be ~72.0 m/s.
    v1, _ = _vel_after((69.0, 0.0), (1.0, 1.0))
    raw = np.array([69.0 + MAX_ACCEL, MAX_ACCEL])
    assert np.linalg.norm(v1) == pytest.approx(MAX_SPEED, abs=1e-3)
    # The norm is clipped, not each axis: the direction of the raw velocity is kept.
    np.testing.assert_allclose(v1 / np.linalg.norm(v1), raw / np.linalg.norm(raw), atol=1e-6)


def test_speed_never_above_70_under_sustained_push():
    pos, vel = jnp.full((1, 2), 5000.0), jnp.zeros((1, 2))
    physics = hand_params().physics
    act = jnp.asarray([[1.0, 1.0]])
    speeds = []
    for _ in range(40):
        pos, vel = integrate_uavs(pos, vel, act, jnp.asarray([True]), physics)
        speeds.append(float(jnp.linalg.norm(vel[0])))
    assert max(speeds) <= MAX_SPEED + 1e-3
    assert speeds[-1] == pytest.approx(MAX_SPEED, abs=1e-3)  # the cap is reached, not avoided


def test_trapezoidal_position_update_by_hand():
    x, v, a = np.array(P0), np.array([10.0, -5.0]), np.array([0.5, -1.0])
    v1, p1 = _vel_after(tuple(v), tuple(a))
    v_hand = v + a * MAX_ACCEL * 1.0
    x_hand = x + (v + v_hand) / 2.0 * 1.0
    np.testing.assert_allclose(v1, v_hand, atol=1e-4)
    np.testing.assert_allclose(p1, x_hand, atol=1e-3)
    # Written out: x' = (3000 + (10 + 11.4710) / 2, 4000 + (-5 - 7.9420) / 2).
    np.testing.assert_allclose(p1, (3010.7355, 3993.5290), atol=1e-3)


def test_trapezoidal_update_with_dt_and_speed_cap():
    dt = 2.0
    x, v = np.array(P0), np.array([68.0, 0.0])
    v1, p1 = _vel_after(tuple(v), (1.0, 0.0), dt_s=dt)
    # v + a dt = 79.6 m/s -> clipped to 70; x' = x + (68 + 70) / 2 * 2.
    np.testing.assert_allclose(v1, (MAX_SPEED, 0.0), atol=1e-4)
    np.testing.assert_allclose(p1, x + (v + v1) / 2.0 * dt, atol=1e-3)
    np.testing.assert_allclose(p1, (P0[0] + 138.0, P0[1]), atol=1e-3)


def test_integrate_uavs_direct_matches_formula():
    rng = np.random.default_rng(3)
    pos = rng.uniform(1000, 9000, (16, 2)).astype(np.float32)
    vel = rng.uniform(-49, 49, (16, 2)).astype(np.float32)
    act = rng.uniform(-1, 1, (16, 2)).astype(np.float32)
    p1, v1 = integrate_uavs(jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(act),
                            jnp.ones(16, bool), hand_params().physics)
    v_raw = vel.astype(np.float64) + act * MAX_ACCEL
    sp = np.linalg.norm(v_raw, axis=1, keepdims=True)
    v_exp = np.where(sp > MAX_SPEED, v_raw * MAX_SPEED / sp, v_raw)
    np.testing.assert_allclose(np.asarray(v1), v_exp, atol=1e-4)
    np.testing.assert_allclose(np.asarray(p1), pos + (vel + v_exp) / 2.0, atol=2e-3)


@pytest.mark.parametrize("status", [ARRIVED, COLLIDED, ENTERED_PPZ, EXITED, TIMED_OUT])
def test_non_flying_uavs_do_not_move(status):
    state = make_state([
        {"pos": (2000.0, 2000.0), "vel": (30.0, 40.0), "status": status},
        {"pos": (6000.0, 6000.0), "vel": (-20.0, 10.0)},
    ])
    _, s1, *_ = hand_step(state, [[1.0, 1.0], [1.0, 1.0], [1.0, -1.0]])
    np.testing.assert_array_equal(np.asarray(s1.pos[0]), np.asarray(state.pos[0]))
    np.testing.assert_array_equal(np.asarray(s1.vel[0]), np.asarray(state.vel[0]))
    # Absent slot (2) does not move either; the flying UAV (1) does.
    np.testing.assert_array_equal(np.asarray(s1.pos[2]), np.asarray(state.pos[2]))
    assert int(s1.status[2]) == ABSENT
    assert not np.allclose(np.asarray(s1.pos[1]), np.asarray(state.pos[1]))


def test_sanitize_action_clips_and_zeroes_bad():
    act = jnp.asarray([[2.0, -3.0], [np.nan, 0.5], [np.inf, 0.0], [0.2, -np.inf], [0.3, -0.4]])
    clean, bad = sanitize_action(act)
    np.testing.assert_array_equal(np.asarray(bad), [False, True, True, True, False])
    np.testing.assert_allclose(
        np.asarray(clean), [[1.0, -1.0], [0, 0], [0, 0], [0, 0], [0.3, -0.4]], atol=1e-7
    )


# ---------------------------------------------------------------- dynamic obstacles ----------

def _move(offset, direction, speed, half=500.0, dt=1.0):
    o, d, _, _ = move_dynamic(
        jnp.asarray([offset], jnp.float32), jnp.asarray([direction], jnp.float32),
        jnp.asarray([speed], jnp.float32), jnp.asarray([half], jnp.float32),
        hand_params(dt_s=dt).physics,
    )
    return float(o[0]), float(d[0])


@pytest.mark.parametrize(
    "offset, direction, speed, expected_offset, expected_dir",
    [
        (0.0, 1.0, 30.0, 30.0, 1.0),  # free travel
        (-100.0, -1.0, 45.0, -145.0, -1.0),
        (490.0, 1.0, 30.0, 480.0, -1.0),  # passes +500 by 20 m: reflected to 480, turns back
        (-490.0, -1.0, 30.0, -480.0, 1.0),  # passes -500 by 20 m
        (499.0, 1.0, 50.0, 451.0, -1.0),  # passes by 49 m
        (480.0, 1.0, 20.0, 500.0, 1.0),  # lands exactly on the end: no overshoot
    ],
)
def test_dynamic_obstacle_turns_back(offset, direction, speed, expected_offset, expected_dir):
    o, d = _move(offset, direction, speed)
    assert o == pytest.approx(expected_offset, abs=1e-3)
    assert d == expected_dir


def test_dynamic_obstacle_reflection_with_dt():
    # dt = 2 s at 40 m/s: 80 m, from 460 -> 540 raw -> 460 reflected.
    o, d = _move(460.0, 1.0, 40.0, dt=2.0)
    assert o == pytest.approx(460.0, abs=1e-3) and d == -1.0


def test_dynamic_obstacle_bounces_forever_within_half_path():
    offset = jnp.asarray([0.0, 499.0, -250.0, 10.0], jnp.float32)
    direction = jnp.asarray([1.0, 1.0, -1.0, -1.0], jnp.float32)
    speed = jnp.asarray([20.0, 50.0, 33.3, 47.0], jnp.float32)
    half = jnp.full((4,), 500.0, jnp.float32)
    physics = hand_params().physics
    flips = np.zeros(4, int)
    for _ in range(200):
        o1, d1, _, _ = move_dynamic(offset, direction, speed, half, physics)
        assert np.all(np.abs(np.asarray(o1)) <= 500.0 + 1e-3)
        # It moves by exactly speed * dt along the path (reflection included).
        travelled = np.where(
            np.asarray(d1) == np.asarray(direction),
            np.abs(np.asarray(o1 - offset)),
            2 * 500.0 - np.abs(np.asarray(offset)) - np.abs(np.asarray(o1)),
        )
        np.testing.assert_allclose(travelled, np.asarray(speed), atol=1e-2)
        flips += np.asarray(d1) != np.asarray(direction)
        offset, direction = o1, d1
    # 200 steps at >= 20 m/s over a 1 km path: every obstacle turned back several times.
    assert np.all(flips >= 3)


def test_dynamic_obstacle_moves_in_env_step():
    state = make_state(
        [{"pos": (1000.0, 1000.0)}],
        dyn=[{"center": (5000.0, 5000.0), "axis": (0.0, 1.0), "offset": 490.0, "speed": 30.0},
             {"center": (7000.0, 5000.0), "axis": (1.0, 0.0), "offset": 0.0, "speed": 25.0,
              "dir": -1.0}],
    )
    _, s1, *_ = hand_step(state)
    np.testing.assert_allclose(np.asarray(s1.dyn_offset), [480.0, -25.0], atol=1e-3)
    np.testing.assert_array_equal(np.asarray(s1.dyn_dir), [-1.0, -1.0])
    np.testing.assert_allclose(np.asarray(s1.dyn_pos), [[5000.0, 5480.0], [6975.0, 5000.0]],
                               atol=1e-3)


def test_dynamic_obstacles_after_reset():
    limits, params = stage("dense")
    _, st = compiled(limits).vreset(keys(256, seed=11), params)
    act = np.asarray(st.dyn_active)
    speed = np.asarray(st.dyn_speed)[act]
    assert act.sum() > 0
    assert np.all(speed >= 20.0) and np.all(speed <= 50.0)
    half = np.asarray(st.dyn_half_path)
    assert np.all(np.abs(np.asarray(st.dyn_offset)) <= half + 1e-3)
    assert set(np.unique(np.asarray(st.dyn_dir))) <= {-1.0, 1.0}
    # The path is perpendicular to the owner UAV's origin -> destination line, axis unit length.
    axis = np.asarray(st.dyn_axis)[act]
    trip = (np.asarray(st.dest) - np.asarray(st.origin))[:, 0:1, :].repeat(2, axis=1)[act]
    np.testing.assert_allclose(np.linalg.norm(axis, axis=-1), 1.0, atol=1e-5)
    np.testing.assert_allclose(np.sum(axis * trip, axis=-1) / np.linalg.norm(trip, axis=-1), 0.0,
                               atol=1e-4)
    # Speeds really spread over the range (not a constant).
    assert speed.min() < 25.0 and speed.max() > 45.0
