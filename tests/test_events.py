"""Events and their distances, the swept check, first-event-wins, and frozen ended UAVs."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import hand_params, hand_step, make_state

from jaxuam.airspace import (
    ABSENT,
    ARRIVED,
    COLLIDED,
    END_STATES,
    ENTERED_PPZ,
    EXITED,
    FLYING,
    TIMED_OUT,
)
from jaxuam.airspace.geometry import closest_approach

C = (5000.0, 5000.0)  # middle of the airspace, far from every border
FAR_DEST = (9000.0, 9000.0)
EVENT_KEYS = ("arrived", "collided", "entered_ppz", "exited", "timed_out")


def _lone(**kw):
    """One stationary UAV at C heading for a far destination, plus the given entities."""
    uav = {"pos": C, "dest": FAR_DEST}
    uav.update(kw.pop("uav", {}))
    return make_state([uav], **kw)


def _step(state, action=None, params=None):
    obs, s1, r, term, trunc, info = hand_step(state, action, params)
    info = {k: np.asarray(v) for k, v in info.items()}
    return s1, np.asarray(r), np.asarray(term), np.asarray(trunc), info


def _only_event(info, name, i=0):
    """Exactly the event ``name`` fired for UAV ``i`` (or none when name is None)."""
    fired = [k for k in EVENT_KEYS if bool(info[k][i])]
    assert fired == ([] if name is None else [name]), fired


# ------------------------------------------------------------------------- arrival ------------

@pytest.mark.parametrize("gap, arrives", [(99.0, True), (101.0, False), (0.0, True)])
def test_arrival_radius(gap, arrives):
    s1, _, term, trunc, info = _step(_lone(uav={"dest": (C[0] + gap, C[1])}))
    assert int(s1.status[0]) == (ARRIVED if arrives else FLYING)
    assert bool(term[0]) == arrives and not trunc[0]
    _only_event(info, "arrived" if arrives else None)


def test_arrival_diagonal_distance():
    d = 99.0 / np.sqrt(2.0)
    s1, *_ = _step(_lone(uav={"dest": (C[0] + d, C[1] - d)}))
    assert int(s1.status[0]) == ARRIVED


# ----------------------------------------------------------------------- collisions ----------

@pytest.mark.parametrize("gap, hits", [(49.0, True), (51.0, False)])
def test_static_collision_distance(gap, hits):
    s1, _, term, _, info = _step(_lone(static=[(C[0], C[1] + gap)]))
    assert int(s1.status[0]) == (COLLIDED if hits else FLYING)
    assert bool(term[0]) == hits
    assert bool(info["collided_static"][0]) == hits
    assert not info["collided_dynamic"][0] and not info["collided_uav"][0]
    _only_event(info, "collided" if hits else None)


def test_inactive_static_slot_is_not_an_obstacle():
    state = _lone(static=[(C[0], C[1] + 500.0)])
    state = state.replace(static_pos=state.static_pos.at[1].set(np.float32(C)))  # slot 1 inactive
    s1, *_ = _step(state)
    assert int(s1.status[0]) == FLYING


@pytest.mark.parametrize("gap, hits", [(49.0, True), (51.0, False)])
def test_dynamic_collision_distance(gap, hits):
    # A standing dynamic obstacle (speed 0) at ``gap`` m from the UAV.
    s1, _, term, _, info = _step(_lone(dyn=[{"center": (C[0] - gap, C[1]), "speed": 0.0}]))
    assert int(s1.status[0]) == (COLLIDED if hits else FLYING)
    assert bool(info["collided_dynamic"][0]) == hits
    assert not info["collided_static"][0] and not info["collided_uav"][0]


def test_dynamic_obstacle_moving_into_uav():
    # The obstacle starts 80 m away and ends 10 m away (it moves 70 m toward the UAV).
    dyn = {"center": C, "axis": (1.0, 0.0), "offset": -80.0, "speed": 70.0, "dir": 1.0}
    s1, _, _, _, info = _step(_lone(dyn=[dyn]))
    assert int(s1.status[0]) == COLLIDED and info["collided_dynamic"][0]


def test_dynamic_obstacle_sweeping_through_uav_between_samples():
    # Offsets -60 -> +60 m: 60 m from the UAV at both samples, 0 m at mid-step.
    dyn = {"center": C, "axis": (1.0, 0.0), "offset": -60.0, "speed": 120.0, "dir": 1.0}
    s1, _, _, _, info = _step(_lone(dyn=[dyn]))
    assert int(s1.status[0]) == COLLIDED and info["collided_dynamic"][0]


@pytest.mark.parametrize("gap, hits", [(49.0, True), (51.0, False)])
def test_uav_uav_collision_both_collide(gap, hits):
    state = make_state([
        {"pos": C, "dest": FAR_DEST},
        {"pos": (C[0] + gap, C[1]), "dest": (1000.0, 1000.0)},
        {"pos": (1000.0, 9000.0), "dest": (1000.0, 5000.0)},  # a bystander far away
    ])
    s1, _, term, _, info = _step(state)
    expect = COLLIDED if hits else FLYING
    assert [int(s) for s in s1.status] == [expect, expect, FLYING]
    assert list(info["collided_uav"]) == [hits, hits, False]
    assert list(term) == [hits, hits, False]
    assert not np.any(info["collided_static"]) and not np.any(info["collided_dynamic"])
    np.testing.assert_allclose(info["min_uav_separation_m"][:2], gap, atol=1e-3)


def test_uav_uav_swept_crossing():
    # Head-on pass with a 30 m lateral offset: ~95 m apart before, ~58 m after, 30 m at closest.
    state = make_state([
        {"pos": (4900.0, 5000.0), "vel": (70.0, 0.0), "dest": (9000.0, 5000.0)},
        {"pos": (4990.0, 5030.0), "vel": (-70.0, 0.0), "dest": (1000.0, 5030.0)},
    ])
    s1, _, _, _, info = _step(state)
    p1 = np.asarray(s1.pos)
    assert np.linalg.norm(p1[0] - p1[1]) > 50.0 and np.linalg.norm([90.0, 30.0]) > 50.0
    assert [int(s) for s in s1.status[:2]] == [COLLIDED, COLLIDED]
    assert list(info["collided_uav"][:2]) == [True, True]


# ------------------------------------------------------------------------------- PPZ ----------

@pytest.mark.parametrize("gap, enters", [(999.0, True), (1001.0, False)])
def test_ppz_entry_distance(gap, enters):
    s1, r, term, _, info = _step(_lone(ppz=[(C[0], C[1] - gap)]))
    assert int(s1.status[0]) == (ENTERED_PPZ if enters else FLYING)
    assert bool(term[0]) == enters
    _only_event(info, "entered_ppz" if enters else None)


# ------------------------------------------------------------------------------ exit ----------

@pytest.mark.parametrize(
    "pos, vel, exits",
    [
        ((10.0, 5000.0), (-20.0, 0.0), True),  # x < 0
        ((9990.0, 5000.0), (20.0, 0.0), True),  # x > area
        ((5000.0, 15.0), (0.0, -30.0), True),  # y < 0
        ((5000.0, 9995.0), (0.0, 10.0), True),  # y > area
        ((30.0, 5000.0), (-20.0, 0.0), False),  # ends at x = 10: still inside
        ((9980.0, 9980.0), (10.0, 10.0), False),  # ends at (9990, 9990)
    ],
)
def test_exit_outside_square(pos, vel, exits):
    s1, _, term, _, info = _step(_lone(uav={"pos": pos, "vel": vel}))
    assert int(s1.status[0]) == (EXITED if exits else FLYING)
    assert bool(term[0]) == exits
    _only_event(info, "exited" if exits else None)


# --------------------------------------------------------------------------- timeout ----------

def test_timeout_at_max_steps_is_truncation():
    s1, r, term, trunc, info = _step(_lone(time=799))
    assert int(s1.time) == 800
    assert int(s1.status[0]) == TIMED_OUT
    assert bool(trunc[0]) and not bool(term[0])
    _only_event(info, "timed_out")
    assert bool(info["done"])


def test_no_timeout_before_max_steps():
    s1, _, term, trunc, _ = _step(_lone(time=798))
    assert int(s1.status[0]) == FLYING and not trunc[0] and not term[0]


def test_timeout_follows_params_max_steps():
    params = hand_params(max_steps=5)
    s = _lone()
    for t in range(1, 6):
        s, _, term, trunc, _ = _step(s, params=params)
        assert int(s.time) == t
        assert bool(trunc[0]) == (t == 5) and not term[0]
    assert int(s.status[0]) == TIMED_OUT


# ------------------------------------------------------------------------ swept check ---------

def test_closest_approach_helper():
    # Passing a point at 40 m lateral distance: endpoints 53 m away, closest 40 m.
    rel0, rel1 = np.float32([[35.0, 40.0]]), np.float32([[-35.0, 40.0]])
    assert float(closest_approach(rel0, rel1)[0]) == pytest.approx(40.0, abs=1e-4)
    assert float(closest_approach(np.float32([[3.0, 4.0]]), np.float32([[3.0, 4.0]]))[0]) == (
        pytest.approx(5.0)
    )


@pytest.mark.parametrize("lateral, hits", [(40.0, True), (55.0, False)])
def test_swept_static_collision(lateral, hits):
    # 70 m/s: 4900 -> 4970; the obstacle at x = 4935 is sqrt(35^2 + 40^2) = 53 m from both samples.
    state = _lone(uav={"pos": (4900.0, 5000.0), "vel": (70.0, 0.0)},
                  static=[(4935.0, 5000.0 + lateral)])
    s1, _, _, _, info = _step(state)
    d0 = np.hypot(35.0, lateral)
    assert d0 > 50.0 and np.linalg.norm(np.asarray(s1.pos[0]) - [4935.0, 5000.0 + lateral]) > 50
    assert int(s1.status[0]) == (COLLIDED if hits else FLYING)


def test_swept_arrival_fly_through():
    # The destination lies 95 m to the side of the step's middle, 101 m from both samples.
    state = _lone(uav={"pos": (4900.0, 5000.0), "vel": (70.0, 0.0), "dest": (4935.0, 5095.0)})
    s1, *_ = _step(state)
    assert np.hypot(35.0, 95.0) > 100.0
    assert int(s1.status[0]) == ARRIVED


def test_swept_ppz_fly_through():
    # Through a PPZ's 1000 m zone edge: 1000.01 m from both samples, 999.4 m at mid-step.
    lat = 999.4
    state = _lone(uav={"pos": (4900.0, 5000.0), "vel": (70.0, 0.0)}, ppz=[(4935.0, 5000.0 + lat)])
    s1, *_ = _step(state)
    assert np.hypot(35.0, lat) > 1000.0
    assert int(s1.status[0]) == ENTERED_PPZ


# ------------------------------------------------------------------- first event wins ---------

@pytest.mark.parametrize(
    "kw, expected, event",
    [
        # collision + PPZ + arrival (+ timeout) -> collision
        ({"uav": {"dest": (C[0] + 50.0, C[1])}, "static": [(C[0], C[1] + 40.0)],
          "ppz": [(C[0], C[1] + 600.0)], "time": 799}, COLLIDED, "collided"),
        # PPZ + exit + arrival -> PPZ
        ({"uav": {"pos": (10.0, 5000.0), "vel": (-30.0, 0.0), "dest": (0.0, 5000.0)},
          "ppz": [(600.0, 5000.0)]}, ENTERED_PPZ, "entered_ppz"),
        # exit + arrival + timeout -> exit
        ({"uav": {"pos": (10.0, 5000.0), "vel": (-30.0, 0.0), "dest": (0.0, 5000.0)},
          "time": 799}, EXITED, "exited"),
        # arrival + timeout -> arrival (a termination, not a truncation)
        ({"uav": {"dest": (C[0] + 50.0, C[1])}, "time": 799}, ARRIVED, "arrived"),
        # collision + exit -> collision
        ({"uav": {"pos": (10.0, 5000.0), "vel": (-30.0, 0.0)}, "static": [(0.0, 5000.0)]},
         COLLIDED, "collided"),
        # PPZ + timeout -> PPZ
        ({"ppz": [(C[0] + 900.0, C[1])], "time": 799}, ENTERED_PPZ, "entered_ppz"),
    ],
)
def test_first_event_wins(kw, expected, event):
    s1, _, term, trunc, info = _step(_lone(**kw))
    assert int(s1.status[0]) == expected
    _only_event(info, event)
    assert bool(term[0]) == (event != "timed_out")
    assert not trunc[0]


def test_uav_pair_collision_beats_arrival_and_ppz():
    state = make_state(
        [{"pos": C, "dest": (C[0] + 30.0, C[1])}, {"pos": (C[0] + 30.0, C[1]), "dest": FAR_DEST}],
        ppz=[(C[0], C[1] + 900.0)],
    )
    s1, _, _, _, info = _step(state)
    assert [int(s) for s in s1.status[:2]] == [COLLIDED, COLLIDED]
    assert not np.any(info["arrived"]) and not np.any(info["entered_ppz"])


@pytest.mark.parametrize("status", END_STATES)
def test_ended_status_never_changes(status):
    # An ended UAV in the worst spot: on an obstacle, inside a PPZ zone, at its destination,
    # outside the square, past max_steps. Nothing happens to it, ever.
    state = make_state(
        [{"pos": (-20.0, 5000.0), "vel": (-30.0, 0.0), "dest": (-20.0, 5000.0), "status": status}],
        static=[(-20.0, 5000.0)], ppz=[(100.0, 5000.0)], time=805,
    )
    for _ in range(3):
        state, r, term, trunc, info = _step(state, [[1.0, -1.0]])
        assert int(state.status[0]) == status
        assert not term[0] and not trunc[0] and r[0] == 0.0
        for k in EVENT_KEYS:
            assert not info[k][0]
        assert not info["flying"][0] and bool(info["done"])
        np.testing.assert_array_equal(np.asarray(state.pos[0]), [-20.0, 5000.0])


def test_absent_slots_have_no_events():
    s1, r, term, trunc, info = _step(_lone(time=799))
    assert [int(s) for s in s1.status[1:]] == [ABSENT, ABSENT]
    for k in EVENT_KEYS:
        assert not np.any(info[k][1:])
    assert not np.any(term[1:]) and not np.any(trunc[1:]) and np.all(r[1:] == 0.0)


# ------------------------------------------------ ended UAVs are frozen and not obstacles -----

@pytest.mark.parametrize("status", [ARRIVED, COLLIDED, ENTERED_PPZ, TIMED_OUT])
def test_flying_uav_passes_through_an_ended_uav(status):
    ended = {"pos": C, "vel": (5.0, 5.0), "dest": (C[0] + 2000, C[1]), "status": status}
    flyer = {"pos": (C[0] - 35.0, C[1]), "vel": (70.0, 0.0), "dest": FAR_DEST}
    s1, _, _, _, info = _step(make_state([ended, flyer]))
    assert int(s1.status[1]) == FLYING and not info["collided_uav"][1]
    np.testing.assert_array_equal(np.asarray(s1.pos[0]), C)  # the ended UAV is frozen
    assert int(s1.status[0]) == status
    # Control: the same pass against a flying UAV collides.
    s1c, _, _, _, info_c = _step(make_state([{**ended, "status": FLYING}, flyer]))
    assert int(s1c.status[1]) == COLLIDED and info_c["collided_uav"][1]


def test_uav_ended_this_step_is_not_an_obstacle_next_step():
    # UAV 0 collides with a static obstacle; UAV 1 then sits 20 m from it without colliding.
    state = make_state(
        [{"pos": C, "dest": FAR_DEST},
         {"pos": (C[0] + 120.0, C[1]), "vel": (-50.0, 0.0), "dest": FAR_DEST}],
        static=[(C[0] - 40.0, C[1])],
    )
    s1, _, _, _, info = _step(state)
    assert [int(s) for s in s1.status[:2]] == [COLLIDED, FLYING]
    s2, _, _, _, info2 = _step(s1, [[0.0, 0.0], [1.0, 0.0]])
    assert int(s2.status[1]) == FLYING
    assert np.linalg.norm(np.asarray(s2.pos[1]) - np.asarray(s2.pos[0])) < 50.0
    assert np.isinf(info2["min_uav_separation_m"][1])


def test_dynamic_obstacle_turning_back_near_a_uav_collides():
    dyn = {"center": C, "axis": (1.0, 0.0), "offset": 490.0, "speed": 40.0, "dir": 1.0}
    state = _lone(uav={"pos": (C[0] + 545.0, C[1])}, dyn=[dyn])
    s1, _, _, _, info = _step(state)
    assert float(s1.dyn_offset[0]) == pytest.approx(470.0, abs=1e-3)  # it did turn back
    assert int(s1.status[0]) == COLLIDED and info["collided_dynamic"][0]
