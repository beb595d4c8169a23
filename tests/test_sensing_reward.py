"""The 8-value observation (layout, sentinel, who counts as an obstacle) and both rewards."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import compiled, hand_observe, hand_params, hand_step, keys, make_state, stage

from jaxuam.airspace import (
    ARRIVED,
    COLLIDED,
    ENTERED_PPZ,
    EXITED,
    OBS_SLICES,
    SENTINEL,
    TIMED_OUT,
)
from jaxuam.airspace.reward import distance_term, dot_term, progress_term, reward_eq5
from jaxuam.config import EnvLimits, RewardParams

C = np.array([5000.0, 5000.0])
DEST = (8000.0, 5000.0)  # 3 km east of C
RP = RewardParams()


def _obs_one(**kw):
    uav = {"pos": tuple(C), "vel": (14.0, -7.0), "dest": DEST}
    uav.update(kw.pop("uav", {}))
    return hand_observe(make_state([uav], **kw))


def _slot(obs, name, i=0):
    return obs[i, OBS_SLICES[name]]


# --------------------------------------------------------------------------- observation ------

def test_obs_slices_cover_the_vector():
    assert EnvLimits().obs_size == 8 and EnvLimits().obs_layout == "paper"
    covered = sorted(i for s in OBS_SLICES.values() for i in range(8)[s])
    assert covered == list(range(8))
    assert tuple(SENTINEL) == (0.0, 0.0)


@pytest.mark.parametrize("name", ["free", "dense", "swarm"])
def test_reset_observation_shape(name):
    limits, params = stage(name)
    obs, _ = compiled(limits).vreset(keys(256, seed=2), params)
    assert obs.shape == (256, limits.max_uavs, 8) and obs.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(obs)))


def test_observation_layout_by_hand():
    obs = _obs_one(static=[(C[0], C[1] + 300.0)], ppz=[(C[0] + 1500.0, C[1])])
    assert obs.shape == (3, 8)
    np.testing.assert_allclose(_slot(obs, "dest"), [3000.0 / 10_000.0, 0.0], atol=1e-6)
    # obstacle 300 m north: gap to its 50 m boundary 250 m, closeness 1 - 250 / 1000 = 0.75
    np.testing.assert_allclose(_slot(obs, "obstacle"), [0.0, 0.75], atol=1e-5)
    # PPZ 1500 m east: gap to its 1000 m boundary 500 m, closeness 1 - 500 / 2000 = 0.75
    np.testing.assert_allclose(_slot(obs, "ppz"), [0.75, 0.0], atol=1e-5)
    np.testing.assert_allclose(_slot(obs, "vel"), [14.0 / 70.0, -7.0 / 70.0], atol=1e-6)


def test_observation_direction_and_inside_zone():
    # Obstacle at 30 m (inside its safety zone) diagonally: closeness clipped at 1.
    d = 30.0 / np.sqrt(2.0)
    obs = _obs_one(static=[(C[0] - d, C[1] - d)])
    np.testing.assert_allclose(_slot(obs, "obstacle"), [-np.sqrt(0.5), -np.sqrt(0.5)], atol=1e-5)


def test_nearest_obstacle_is_reported():
    obs = _obs_one(static=[(C[0] + 600.0, C[1]), (C[0], C[1] - 400.0)],
                   dyn=[{"center": (C[0] - 900.0, C[1])}])
    np.testing.assert_allclose(_slot(obs, "obstacle"), [0.0, -0.65], atol=1e-5)
    obs = _obs_one(static=[(C[0] + 600.0, C[1])], dyn=[{"center": (C[0], C[1] + 200.0)}])
    np.testing.assert_allclose(_slot(obs, "obstacle"), [0.0, 0.85], atol=1e-5)


def test_dynamic_obstacle_seen_at_its_current_position():
    dyn = {"center": (C[0] - 5000.0, C[1] + 300.0), "axis": (1.0, 0.0), "offset": 5000.0}
    obs = _obs_one(dyn=[dyn])
    np.testing.assert_allclose(_slot(obs, "obstacle"), [0.0, 0.75], atol=1e-5)


def test_nearest_ppz_is_reported():
    obs = _obs_one(ppz=[(C[0], C[1] + 2500.0), (C[0] - 1800.0, C[1])])
    np.testing.assert_allclose(_slot(obs, "ppz"), [-0.6, 0.0], atol=1e-5)


def test_sentinel_when_nothing_present():
    obs = _obs_one()
    np.testing.assert_array_equal(_slot(obs, "obstacle"), SENTINEL)
    np.testing.assert_array_equal(_slot(obs, "ppz"), SENTINEL)


@pytest.mark.parametrize("dist, seen", [(1051.0, False), (1500.0, False), (1040.0, True)])
def test_obstacle_sentinel_beyond_range(dist, seen):
    obs = _obs_one(static=[(C[0] + dist, C[1])])
    o = _slot(obs, "obstacle")
    if seen:
        assert o[0] == pytest.approx(0.01, abs=1e-4) and o[1] == 0.0
    else:
        np.testing.assert_array_equal(o, SENTINEL)


@pytest.mark.parametrize("dist, seen", [(3001.0, False), (5000.0, False), (2980.0, True)])
def test_ppz_sentinel_beyond_range(dist, seen):
    obs = _obs_one(ppz=[(C[0], C[1] - dist)])
    o = _slot(obs, "ppz")
    if seen:
        assert o[1] == pytest.approx(-0.01, abs=1e-4) and o[0] == 0.0
    else:
        np.testing.assert_array_equal(o, SENTINEL)


def test_inactive_entities_read_sentinel():
    state = make_state([{"pos": tuple(C), "dest": DEST}])
    state = state.replace(
        static_pos=state.static_pos.at[0].set(jnp.float32(C + 100.0)),
        ppz_pos=state.ppz_pos.at[0].set(jnp.float32(C + 100.0)),
        dyn_center=state.dyn_center.at[0].set(jnp.float32(C + 100.0)),
    )
    obs = hand_observe(state)
    np.testing.assert_array_equal(_slot(obs, "obstacle"), SENTINEL)
    np.testing.assert_array_equal(_slot(obs, "ppz"), SENTINEL)


def test_other_uavs_count_as_obstacles():
    state = make_state([
        {"pos": tuple(C), "dest": DEST},
        {"pos": (C[0] + 300.0, C[1]), "dest": DEST},
    ])
    obs = hand_observe(state)
    np.testing.assert_allclose(_slot(obs, "obstacle", 0), [0.75, 0.0], atol=1e-5)
    np.testing.assert_allclose(_slot(obs, "obstacle", 1), [-0.75, 0.0], atol=1e-5)
    # A UAV does not see itself.
    lone = hand_observe(make_state([{"pos": tuple(C), "dest": DEST}]))
    np.testing.assert_array_equal(_slot(lone, "obstacle"), SENTINEL)


@pytest.mark.parametrize("status", [ARRIVED, COLLIDED, ENTERED_PPZ, TIMED_OUT])
def test_sensing_ignores_ended_uavs(status):
    state = make_state([
        {"pos": tuple(C), "dest": DEST},
        {"pos": (C[0] + 300.0, C[1]), "dest": DEST, "status": status},
    ])
    obs = hand_observe(state)
    np.testing.assert_array_equal(_slot(obs, "obstacle", 0), SENTINEL)
    _, _, _, _, _, info = hand_step(state)
    assert np.isinf(float(info["nearest_obstacle_m"][0]))


def test_absent_uav_slots_read_zeros():
    obs = _obs_one(static=[(C[0], C[1] + 300.0)], ppz=[(C[0] + 1500.0, C[1])])
    # Slots 1 and 2 are absent (with non-zero pos / vel / dest in the state).
    np.testing.assert_array_equal(obs[1:], 0.0)
    assert np.any(obs[0] != 0.0)


def test_absent_uav_slots_read_zeros_after_reset():
    limits, params = stage("swarm")  # 10 of 20 slots in use
    obs, st = compiled(limits).vreset(keys(256, seed=3), params)
    obs = np.asarray(obs)
    np.testing.assert_array_equal(obs[:, 10:], 0.0)
    assert np.all(np.abs(obs[:, :10, 0:2]).sum(-1) > 0)


# ------------------------------------------------------------------------------- rewards ------

@pytest.mark.parametrize(
    "dot, expected",
    [(1.0, 0.9), (0.95, 0.85), (0.5, 0.15), (0.0, -0.1), (-1.0, -0.6)],
)
def test_dot_term_values(dot, expected):
    e_dest = jnp.asarray([1.0, 0.0])
    e_move = jnp.asarray([dot, np.sqrt(max(0.0, 1.0 - dot * dot))], jnp.float32)
    value = float(dot_term(e_dest, e_move, RP))
    assert value == pytest.approx(expected, abs=1e-5)
    # Against Eq. 7 with the configured constants.
    eq7 = (RP.dot_alpha * dot if dot > RP.dot_threshold else RP.dot_gamma * dot) - RP.dot_beta
    assert value == pytest.approx(eq7, abs=1e-5)


def test_dot_term_hovering_is_minus_beta():
    assert float(dot_term(jnp.asarray([0.6, 0.8]), jnp.zeros(2), RP)) == pytest.approx(-RP.dot_beta)


def test_distance_term_shape():
    d = jnp.asarray([8000.0, 4000.0, 2000.0, 1000.0, 100.0, 1.0, 0.0])
    v = np.asarray(distance_term(d, RP))
    assert v[-1] == pytest.approx(0.0, abs=1e-7)
    assert np.all(v[:-1] < 0.0)
    assert np.all(np.diff(v) > 0.0)  # increases as the distance decreases
    np.testing.assert_allclose(v, np.exp(-np.asarray(d) / 2000.0) - 1.0, atol=1e-6)


def _reward(uav, params=None, **kw):
    state = make_state([uav], **kw)
    obs, s1, r, term, trunc, info = hand_step(state, uav.get("action"), params)
    return float(r[0]), s1, info


def test_env_reward_hovering_dot():
    r, _, _ = _reward({"pos": tuple(C), "dest": DEST})
    assert r == pytest.approx(-RP.dot_beta, abs=1e-6)


@pytest.mark.parametrize(
    "vel, expected",
    [((30.0, 0.0), 0.9), ((0.0, 30.0), -0.1), ((-30.0, 0.0), -0.6),
     ((30.0, 30.0), 0.5 * np.sqrt(0.5) - 0.1)],
)
def test_env_reward_dot_by_direction(vel, expected):
    r, _, _ = _reward({"pos": tuple(C), "vel": vel, "dest": DEST})
    assert r == pytest.approx(expected, abs=1e-5)


def test_env_reward_distance_kind():
    params = hand_params(reward="distance")
    assert int(params.reward.kind) == 1
    r, _, _ = _reward({"pos": tuple(C), "dest": DEST}, params)
    assert r == pytest.approx(np.exp(-3000.0 / 2000.0) - 1.0, abs=1e-5)
    # Closer is better, and the term is always negative before arriving.
    r_near, _, _ = _reward({"pos": (7000.0, 5000.0), "dest": DEST}, params)
    assert r < r_near < 0.0


@pytest.mark.parametrize(
    "vel, expected",
    # east at 30 m/s gains ~30 m of the 70 m longest step; north gains nothing (0.15 m lost);
    # west loses 30 m; hovering gains nothing: every step also pays progress_beta
    [((30.0, 0.0), 30.0 / 70.0), ((0.0, 30.0), -0.15 / 70.0), ((-30.0, 0.0), -30.0 / 70.0),
     ((0.0, 0.0), 0.0)],
)
def test_env_reward_progress_by_velocity(vel, expected):
    params = hand_params(reward="progress")
    assert int(params.reward.kind) == 2
    r, _, _ = _reward({"pos": tuple(C), "vel": vel, "dest": DEST}, params)
    assert r == pytest.approx(expected - RP.progress_beta, abs=2e-4)


def test_progress_pays_speed_where_dot_does_not():
    slow = {"pos": tuple(C), "vel": (20.0, 0.0), "dest": DEST}
    fast = {"pos": tuple(C), "vel": (70.0, 0.0), "dest": DEST}
    dot = [_reward(u)[0] for u in (slow, fast)]
    progress = [_reward(u, hand_params(reward="progress"))[0] for u in (slow, fast)]
    assert dot[0] == pytest.approx(dot[1], abs=1e-5)
    assert progress[1] > progress[0] + 0.5


def test_progress_term_telescopes_over_a_path():
    # A detour's progress sums to (start distance - end distance) / max step, whatever the path.
    path = jnp.asarray([[0.0, 0.0], [400.0, 300.0], [900.0, 350.0], [1200.0, -200.0], [2000.0, 0.0]])
    dest = jnp.asarray([3000.0, 0.0])
    dist = jnp.linalg.norm(dest - path, axis=-1)
    steps = progress_term(dist[:-1], dist[1:], 70.0, RP)
    total = float(jnp.sum(steps + RP.progress_beta))
    assert total == pytest.approx((3000.0 - 1000.0) / 70.0, rel=1e-5)


def test_make_stage_distance_reward_kind():
    _, p = stage("ppz", reward="distance")
    assert int(p.reward.kind) == 1
    _, p = stage("ppz")
    assert int(p.reward.kind) == 0


def test_reward_arrival():
    uav = {"pos": tuple(C), "vel": (30.0, 0.0), "dest": (C[0] + 120.0, C[1])}
    r, s1, info = _reward(uav)
    assert int(s1.status[0]) == ARRIVED
    assert r == pytest.approx(RP.r_arrive + RP.dot_alpha - RP.dot_beta, abs=1e-4)
    # Distance kind: arriving 90 m away gives r_arrive + exp(-90 / 2000) - 1.
    r, _, _ = _reward(uav, hand_params(reward="distance"))
    assert r == pytest.approx(RP.r_arrive + np.exp(-90.0 / 2000.0) - 1.0, abs=1e-4)


def test_reward_exit():
    r, s1, _ = _reward({"pos": (10.0, 5000.0), "vel": (-30.0, 0.0), "dest": DEST})
    assert int(s1.status[0]) == EXITED
    assert r == pytest.approx(RP.r_exit - RP.dot_gamma - RP.dot_beta, abs=1e-4)
    assert RP.r_exit < 0


def test_reward_collision_and_ppz_penalties():
    # Stationary: no displacement, so R6 / R7 vanish and the dot term is -beta.
    r, s1, _ = _reward({"pos": tuple(C), "dest": DEST}, static=[(C[0], C[1] + 30.0)])
    assert int(s1.status[0]) == COLLIDED
    assert r == pytest.approx(RP.r_collide - RP.dot_beta, abs=1e-5) and RP.r_collide < 0
    r, s1, _ = _reward({"pos": tuple(C), "dest": DEST}, ppz=[(C[0], C[1] + 900.0)])
    assert int(s1.status[0]) == ENTERED_PPZ
    assert r == pytest.approx(RP.r_ppz - RP.dot_beta, abs=1e-5) and RP.r_ppz < 0
    # UAV-UAV collision is penalised for both.
    state = make_state([{"pos": tuple(C), "dest": DEST}, {"pos": (C[0], C[1] + 30.0)}])
    _, _, rr, *_ = hand_step(state)
    np.testing.assert_allclose(np.asarray(rr[:2]), RP.r_collide - RP.dot_beta, atol=1e-5)


@pytest.mark.parametrize("vy, sign", [(-20.0, 0.0), (20.0, -1.0)])
def test_r6_obstacle_term_sign(vy, sign):
    # Obstacle 300 m north; moving south (away) scores 0, north (toward) is penalised. The UAV's
    # destination is 3 km east, so the dot term is the same with and without the obstacle.
    uav = {"pos": tuple(C), "vel": (0.0, vy), "dest": DEST}
    r_obs, _, _ = _reward(uav, static=[(C[0], C[1] + 300.0)])
    r_none, _, _ = _reward(uav)
    r6 = r_obs - r_none
    # Closeness is measured after the move: 1 - (300 - vy - 50) / 1000.
    closeness = 1.0 - (300.0 - vy - 50.0) / 1000.0
    assert np.sign(r6) == sign
    assert r6 == pytest.approx(sign * closeness, abs=1e-4)


@pytest.mark.parametrize("vx, sign", [(20.0, 0.0), (-20.0, -1.0)])
def test_r7_ppz_term_sign(vx, sign):
    # PPZ 1500 m west; moving east (away) scores 0, west (toward) is penalised. The destination
    # is 3 km north, so the dot term is the same with and without the PPZ.
    uav = {"pos": tuple(C), "vel": (vx, 0.0), "dest": (C[0], C[1] + 3000.0)}
    r_ppz, _, _ = _reward(uav, ppz=[(C[0] - 1500.0, C[1])])
    r_none, _, _ = _reward(uav)
    r7 = r_ppz - r_none
    closeness = 1.0 - (1500.0 + vx - 1000.0) / 2000.0  # after the move
    assert np.sign(r7) == sign
    assert r7 == pytest.approx(sign * closeness, abs=1e-4)


def test_r6_counts_other_uavs():
    # Flying toward another UAV 300 m north is penalised like flying toward an obstacle.
    uav0 = {"pos": tuple(C), "vel": (0.0, 20.0), "dest": DEST}
    state = make_state([uav0, {"pos": (C[0], C[1] + 300.0), "dest": (C[0], C[1] + 3300.0)}])
    _, _, r, *_ = hand_step(state)
    r_none, _, _ = _reward(uav0)
    assert float(r[0]) - r_none < -0.5


def test_no_obstacle_terms_far_away():
    uav = {"pos": tuple(C), "vel": (0.0, 20.0), "dest": DEST}
    r_far, _, _ = _reward(uav, static=[(C[0], C[1] + 1500.0)], ppz=[(C[0], C[1] + 3500.0)])
    r_none, _, _ = _reward(uav)
    assert r_far == pytest.approx(r_none, abs=1e-7)


def test_eq8_without_obstacles_equals_eq5():
    # In the free stage (no obstacles, no PPZs) the env reward is Eq. 5.
    uav = {"pos": (10.0, 5000.0), "vel": (-30.0, 0.0), "dest": DEST}
    state = make_state([uav])
    _, _, r, _, _, info = hand_step(state)

    class _Ev:
        arrived = info["arrived"]
        exited = info["exited"]

    dest_term = jnp.full((3,), -RP.dot_gamma - RP.dot_beta)
    eq5 = np.asarray(reward_eq5(_Ev, dest_term, RP))
    assert float(r[0]) == pytest.approx(float(eq5[0]), abs=1e-5)


def test_reward_zero_for_uavs_not_flying():
    state = make_state([
        {"pos": tuple(C), "vel": (30.0, 0.0), "dest": (C[0] + 50.0, C[1]), "status": ARRIVED},
        {"pos": (C[0], C[1] + 30.0), "status": COLLIDED},
    ], static=[(C[0], C[1] + 20.0)], ppz=[(C[0] + 500.0, C[1])])
    _, _, r, *_ = hand_step(state, [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    np.testing.assert_array_equal(np.asarray(r), [0.0, 0.0, 0.0])  # slot 2 is absent
    assert r.shape == (3,) and r.dtype == jnp.float32


# ---------------------------------------------------------------- observation layouts ------

def _no_ppz_layout():
    """A test layout: the paper's without its PPZ slots (6 values), on both sides."""
    import dataclasses

    from jaxuam import reference
    from jaxuam.airspace import sensing

    paper = sensing.PAPER_LAYOUT
    fields = tuple(f for f in paper.fields if f.name != "ppz")
    keep = np.r_[0:4, 6:8]
    jax_layout = dataclasses.replace(
        paper, name="no_ppz", fields=fields,
        encode=lambda state, sensed, params, limits: (
            paper.encode(state, sensed, params, limits)[:, keep]))

    def plain(i, scene, s, p):
        row = reference.OBS_LAYOUTS["paper"](i, scene, s, p)
        return row[:4] + row[6:]

    return jax_layout, plain


def test_two_layouts_live_in_one_process(monkeypatch):
    import jax

    from jaxuam import reference
    from jaxuam.airspace import sensing
    from jaxuam.airspace.env import AirspaceEnv
    from jaxuam.airspace.stages import make_stage

    jax_layout, plain = _no_ppz_layout()
    monkeypatch.setitem(sensing.OBS_LAYOUTS, "no_ppz", jax_layout)
    monkeypatch.setitem(reference.OBS_LAYOUTS, "no_ppz", plain)
    paper_limits, params = make_stage("ppz")
    small_limits, _ = make_stage("ppz", limits_overrides={"obs_layout": "no_ppz"})
    assert small_limits.obs_size == 6 and paper_limits.obs_size == 8
    paper_env, small_env = AirspaceEnv(paper_limits), AirspaceEnv(small_limits)
    space = small_env.observation_space(params)
    assert space.size == 6 and space.names == ("dest_x", "dest_y", "obstacle_x", "obstacle_y",
                                               "vel_x", "vel_y")
    assert space.low.shape == space.high.shape == (6,) and space.high[0] > 1.0 == space.high[2]
    key = jax.random.PRNGKey(4)
    obs8, state = jax.jit(paper_env.reset)(key, params)
    obs6, state6 = jax.jit(small_env.reset)(key, params)
    np.testing.assert_array_equal(np.asarray(obs6), np.asarray(obs8)[:, [0, 1, 2, 3, 6, 7]])
    action = jnp.full((1, 2), 0.5)
    out8 = jax.jit(paper_env.step)(None, state, action, params)
    out6 = jax.jit(small_env.step)(None, state6, action, params)
    np.testing.assert_array_equal(np.asarray(out6[0]), np.asarray(out8[0])[:, [0, 1, 2, 3, 6, 7]])
    np.testing.assert_array_equal(np.asarray(out6[2]), np.asarray(out8[2]))  # same reward
    from jaxuam.reference import observe, state_from_jax

    np.testing.assert_allclose(observe(state_from_jax(out6[1]), small_limits, params),
                               np.asarray(out6[0]), atol=1e-5)


def test_a_policy_is_refused_where_its_layout_differs(tmp_path, monkeypatch):
    import json

    from jaxuam.airspace import sensing
    from jaxuam.runtime.runio import PRETRAINED_DIR, RunError, load_policy_dir

    monkeypatch.setitem(sensing.OBS_LAYOUTS, "no_ppz", _no_ppz_layout()[0])
    assert load_policy_dir(PRETRAINED_DIR, "radar").obs_layout == "radar"
    with pytest.raises(RunError, match="trained on observation layout 'radar'; this environment "
                                       "uses 'no_ppz'"):
        load_policy_dir(PRETRAINED_DIR, "no_ppz")
    meta = json.loads((PRETRAINED_DIR / "policy.json").read_text())
    assert meta["obs_layout"] == "radar" and meta["obs_size"] == 73
