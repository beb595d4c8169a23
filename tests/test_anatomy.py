"""Collision anatomy (``evaluation.anatomy``) on hand-made recorded episodes."""

from __future__ import annotations

import numpy as np
import pytest

from jaxuam.airspace.state import ARRIVED, COLLIDED, FLYING
from jaxuam.evaluation.anatomy import (
    Sensor,
    encounter_of,
    episode_events,
    in_radar,
    los_onsets,
    seen_since,
    summary,
    uav_collisions,
)

SENSOR = Sensor(range_m=2000.0, slots=8, safety_m=50.0)
A_MAX = 2.943


def _episode(pos: np.ndarray, status: np.ndarray, dest: np.ndarray,
             static_pos: np.ndarray | None = None) -> dict:
    """A recorded episode (``evaluation.trajectory``'s keys) from positions and statuses."""
    t, u = status.shape
    vel = np.zeros_like(pos)
    vel[1:] = pos[1:] - pos[:-1]
    vel[0] = vel[1]
    accel = np.zeros_like(pos)
    accel[:-1] = vel[1:] - vel[:-1]
    static_pos = np.zeros((0, 2)) if static_pos is None else static_pos
    return {"pos": pos, "vel": vel, "accel_mps2": accel, "status": status, "dest": dest,
            "static_pos": static_pos, "static_active": np.ones(len(static_pos), bool),
            "static_radius_m": np.full(len(static_pos), 50.0), "dyn_pos": np.zeros((t, 0, 2)),
            "dyn_active": np.zeros(0, bool), "dt_s": 1.0}


def _head_on(steps: int = 40, speed: float = 60.0) -> dict:
    """Two UAVs flying straight at each other along y = 0 until they meet at x = 0."""
    t = np.arange(steps + 1, dtype=float)
    a = np.stack([-speed * steps + speed * t, np.zeros_like(t)], -1)
    b = np.stack([speed * steps - speed * t, np.zeros_like(t)], -1)
    pos = np.stack([a, b], 1)
    status = np.full((steps + 1, 2), FLYING)
    status[-1] = COLLIDED
    return _episode(pos, status, dest=np.array([[5000.0, 0.0], [-5000.0, 0.0]]))


def test_a_head_on_collision_is_found_once_and_described():
    traj = _head_on()
    assert uav_collisions(traj, 50.0) == [(0, 1, 40)]
    events = episode_events(traj, 0, SENSOR, A_MAX)
    collision = [e for e in events if e.kind == "collision"]
    assert len(collision) == 1
    e = collision[0]
    assert e.encounter == "head-on" and e.angle_deg == pytest.approx(180.0)
    assert e.closing_mps == pytest.approx(120.0)
    # In range from 2050 m apart: 60 m/s each closes 120 m/s, so 2050 m is about 17 s before.
    assert 15.0 <= e.seen_i_s <= 18.0 and e.seen_i_s == e.seen_j_s
    assert e.away_i == pytest.approx(0.0) and e.speed_mps == pytest.approx(60.0)


def test_an_obstacle_collision_is_not_a_uav_collision():
    traj = _head_on()
    traj["pos"][-1, 1] = (5000.0, 5000.0)  # UAV 1 far away: UAV 0 hit something else
    traj["status"][-1, 1] = FLYING
    traj["status"][-1, 0] = COLLIDED
    assert uav_collisions(traj, 50.0) == []


def test_a_loss_of_separation_counts_once_per_pair_event():
    steps = 30
    x = np.linspace(0.0, 3000.0, steps + 1)
    gap = np.full(steps + 1, 1000.0)
    gap[10:15] = 100.0  # in LoS for 5 steps
    gap[20:22] = 120.0  # and once more
    pos = np.stack([np.stack([x, np.zeros_like(x)], -1), np.stack([x, gap], -1)], 1)
    status = np.full((steps + 1, 2), FLYING)
    traj = _episode(pos, status, dest=np.array([[9000.0, 0.0], [9000.0, 1000.0]]))
    assert los_onsets(traj) == [(0, 1, 10), (0, 1, 20)]
    events = episode_events(traj, 3, SENSOR, A_MAX)
    assert [e.encounter for e in events] == ["overtaking", "overtaking"]
    assert all(e.episode == 3 for e in events)


def test_an_ended_uav_is_no_intruder():
    traj = _head_on()
    traj["status"][20:, 1] = ARRIVED  # UAV 1 frozen mid-way
    traj["status"][-1, 0] = FLYING
    traj["pos"][20:, 1] = traj["pos"][20, 1]
    assert uav_collisions(traj, 50.0) == []
    assert not in_radar(traj, 25, 0, 1, SENSOR)


def test_a_uav_behind_eight_nearer_obstacles_is_not_in_the_radar():
    traj = _head_on()
    assert seen_since(traj, 0, 0, 1, SENSOR) is None  # 4800 m apart: out of range
    t = 30
    traj["pos"][t] = ((0.0, 0.0), (1000.0, 0.0))
    assert in_radar(traj, t, 0, 1, SENSOR)
    ring = 300.0 * np.stack([np.cos(np.arange(8)), np.sin(np.arange(8))], -1)
    walled = {**traj, "static_pos": ring, "static_active": np.ones(8, bool),
              "static_radius_m": np.full(8, 50.0)}
    assert not in_radar(walled, t, 0, 1, SENSOR)
    walled["static_active"] = np.arange(8) > 0  # seven nearer: the eighth slot is the UAV's
    assert in_radar(walled, t, 0, 1, SENSOR)


@pytest.mark.parametrize("angle,kind", [(170.0, "head-on"), (90.0, "crossing"),
                                        (10.0, "overtaking")])
def test_encounter_kinds_by_angle(angle, kind):
    assert encounter_of(angle) == kind


def test_summary_counts_per_thousand_flights_and_shares():
    events = episode_events(_head_on(), 0, SENSOR, A_MAX)
    s = summary(events, flights=200)
    assert s["collision"]["count"] == 1 and s["collision"]["per_1000_flights"] == 5.0
    assert s["collision"]["share_head-on"] == 1.0 and s["los"]["count"] == 1
    empty = summary([], flights=10)
    assert empty["collision"]["count"] == 0 and np.isnan(empty["collision"]["median_closing_mps"])
