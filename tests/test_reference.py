"""The jitted float32 JAX environment against the plain float64 numpy reference (jaxuam.reference).

Both models start from the same JAX reset state and get the same actions; they are then stepped
independently (the reference is never re-synchronised) over whole episodes, until every UAV has
ended (at most 800 steps), in every stage preset. Positions, velocities, dynamic obstacles,
statuses, event flags, rewards and observations must agree at every step.

Actions: per UAV one of four deterministic behaviours (numpy RNG with a fixed seed per case), so
that every event kind happens somewhere in the run (checked by ``test_every_event_kind_occurs``):

* ``S`` straight: ``jaxuam.control.straight`` plus Gaussian noise (sigma 0.3);
* ``W`` wander: full thrust in a random direction for 15-45 steps, then ``S``;
* ``E`` exit: full thrust toward the nearest border of the airspace (plus noise), forever;
* ``L`` loiter: circle at about 5 m/s (radius ~40 m) until the episode times out.

In every case a few actions are NaN or +-inf (1 in 50 UAV-steps, and UAV 0 at step 0).

Tolerances (float32 against float64). Positions drift apart by float32 rounding only (~1 cm over
800 steps here), so positions are compared with atol 0.05 m, velocities 1e-3 m/s, rewards 1e-3,
observations 1e-4. Statuses, event flags, ``terminated`` / ``truncated`` / ``bad_action`` must be
equal. A swept event check is a threshold on a distance, so a drift of ~1e-2 m could in principle
flip an event whose closest approach lies within 1 cm of 50, 100 or 1000 m; with step lengths of
10-70 m that has a chance of roughly 1e-3 per event, and none of the cases below is such a case.
The one threshold that is hit in practice is that of Eq. 7 (``dot > 0.9``, a jump of 0.45 in the
reward): float32 and float64 dot products differ in the last bits, so where the reference's dot lies
within ``DOT_BAND`` of the threshold, either branch of Eq. 7 is accepted.
"""

from __future__ import annotations

import functools
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuam import reference as ref
from jaxuam.airspace import sensing
from jaxuam.airspace import state as jstate
from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.stages import STAGES, make_stage
from jaxuam.control.straight import straight

MAX_STEPS = 800
POS_ATOL = 0.05
VEL_ATOL = 1e-3
REWARD_ATOL = 1e-3
OBS_ATOL = 1e-4
DOT_BAND = 2e-3
BAD_ACTION_RATE = 0.02
LOITER_SPEED = 5.0
LOITER_PERIOD = 50.0

# (stage, seed, reward kind, scenario overrides, behaviours of the UAVs; "random" draws one per UAV)
CASES = [
    ("free", 0, "dot", None, "S"),
    ("free", 1, "distance", None, "W"),
    ("free", 2, "progress", None, "E"),
    ("free", 3, "dot", None, "L"),
    ("ppz", 0, "dot", None, "S"),
    ("ppz", 1, "distance", None, "S"),
    ("ppz", 2, "dot", None, "W"),
    ("ppz", 3, "dot", None, "E"),
    ("dense", 0, "dot", None, "S"),
    ("dense", 3, "dot", None, "S"),
    ("dense", 4, "distance", None, "W"),
    ("dense", 5, "progress", None, "L"),
    # The dense preset with its static obstacles and PPZs switched off (same limits, same compiled
    # step): in the full preset a straight flight meets a static obstacle or a PPZ first (no
    # dynamic-obstacle hit in 60 episodes tried), here the two dynamic obstacles sweeping across
    # the line are what is hit (seeds 3 and 6; about one seed in four).
    ("dense", 3, "dot", {"n_static": 0, "n_ppz": 0}, "S"),
    ("dense", 6, "distance", {"n_static": 0, "n_ppz": 0}, "S"),
    ("crossing", 0, "dot", None, "S"),
    ("crossing", 1, "distance", None, "W"),
    ("crossing", 2, "dot", None, "E"),
    ("swarm", 0, "progress", {"n_uavs": 10}, "random"),
    ("swarm", 3, "dot", {"n_uavs": 10}, "random"),
    ("swarm", 9, "distance", {"n_uavs": 10}, "random"),
    ("traffic", 0, "dot", None, "random"),
    ("traffic", 4, "dot", None, "S"),
    ("traffic40", 1, "dot", None, "random"),
]
# The radar layout over whole episodes: many obstacles, moving ones (velocities), many UAVs.
RADAR_CASES = [
    ("ppz", 2, "dot", None, "W"),
    ("dense", 3, "dot", None, "S"),
    ("dense", 6, "distance", {"n_static": 0, "n_ppz": 0}, "S"),
    ("swarm", 3, "dot", {"n_uavs": 10}, "random"),
    ("traffic", 0, "progress", None, "random"),
]
CASES = [(*case, "paper") for case in CASES] + [(*case, "radar") for case in RADAR_CASES]


def _case_id(case) -> str:
    stage, seed, reward, overrides, modes, layout = case
    extra = "-" + "-".join(f"{k}{v}" for k, v in overrides.items()) if overrides else ""
    return f"{stage}{extra}-seed{seed}-{reward}-{modes}" + ("" if layout == "paper" else f"-{layout}")


@functools.cache
def _jax_fns(limits):
    """Jitted (reset, step + straight controller) for one ``EnvLimits``: one compile per stage."""
    env = AirspaceEnv(limits)

    def step_and_control(state, action, params):
        out = env.step(jax.random.PRNGKey(0), state, action, params)
        return out, straight(out[1], out[0], params)

    def reset_and_control(key, params):
        obs, state = env.reset(key, params)
        return obs, state, straight(state, obs, params)

    # Reset only has to give a valid start state (both models start from it); its compile is the
    # slow one (~3 s for dense), so it is compiled unoptimised. The step is compiled as in use.
    fast_compile = {"xla_backend_optimization_level": 0}
    return jax.jit(reset_and_control, compiler_options=fast_compile), jax.jit(step_and_control)


def _to_numpy(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


class _Actions:
    """Deterministic actions of one case (see the module docstring)."""

    def __init__(self, rng: np.random.Generator, modes: str, n: int, area: float, accel: float):
        if modes == "random":
            modes = "".join(rng.choice(list("SWEL"), size=n, p=[0.6, 0.25, 0.05, 0.1]))
        self.modes = (modes * n)[:n]
        self.rng, self.n, self.area, self.accel = rng, n, area, accel
        direction = rng.normal(size=(n, 2))
        self.wander_dir = direction / np.linalg.norm(direction, axis=1, keepdims=True)
        self.wander_len = rng.integers(15, 46, size=n)
        self.phase = rng.uniform(0, 2 * np.pi, size=n)

    def __call__(self, t: int, pos: np.ndarray, vel: np.ndarray, base: np.ndarray) -> np.ndarray:
        rng = self.rng
        act = base.astype(np.float64) + rng.normal(0.0, 0.3, (self.n, 2))
        for i, mode in enumerate(self.modes):
            if mode == "W" and t < self.wander_len[i]:
                act[i] = self.wander_dir[i]
            elif mode == "E":
                x, y = pos[i]
                gaps = [x, self.area - x, y, self.area - y]
                act[i] = [(-1.0, 0.0), (1.0, 0.0), (0.0, -1.0), (0.0, 1.0)][int(np.argmin(gaps))]
                act[i] += rng.normal(0.0, 0.1, 2)
            elif mode == "L":
                angle = self.phase[i] + 2 * np.pi * t / LOITER_PERIOD
                v_des = LOITER_SPEED * np.array([np.cos(angle), np.sin(angle)])
                act[i] = (v_des - vel[i]) / self.accel + rng.normal(0.0, 0.05, 2)
        bad = rng.random(self.n) < BAD_ACTION_RATE
        if t == 0:
            bad[0] = True  # at rest: a zero action, no displacement (e_d = 0 in Eq. 7)
        for i in np.flatnonzero(bad):
            act[i, rng.integers(2)] = rng.choice([np.nan, np.inf, -np.inf])
        return act.astype(np.float32)


def _check_rewards(r_jax, r_ref, info_ref, params, where: str) -> None:
    """Rewards agree, except that either branch of Eq. 7 is accepted right at its threshold."""
    diff = np.abs(r_jax - r_ref)
    if int(params.reward.kind) == 0:
        rw = params.reward
        dot = info_ref["dest_dot"]
        jump = (float(rw.dot_alpha) - float(rw.dot_gamma)) * dot
        other = np.where(dot > float(rw.dot_threshold), r_ref - jump, r_ref + jump)
        near = info_ref["flying"] & (np.abs(dot - float(rw.dot_threshold)) < DOT_BAND)
        diff = np.where(near, np.minimum(diff, np.abs(r_jax - other)), diff)
    bad = diff > REWARD_ATOL
    assert not bad.any(), (
        f"{where}: reward differs for UAVs {np.flatnonzero(bad)}: jax {r_jax[bad]} ref {r_ref[bad]}"
    )


def _compare_states(js, rs: dict, where: str) -> None:
    np.testing.assert_array_equal(js.status, rs["status"], err_msg=f"{where}: status")
    assert int(js.time) == int(rs["time"]), where
    np.testing.assert_allclose(js.pos, rs["pos"], rtol=0, atol=POS_ATOL, err_msg=f"{where}: pos")
    np.testing.assert_allclose(js.vel, rs["vel"], rtol=0, atol=VEL_ATOL, err_msg=f"{where}: vel")
    np.testing.assert_allclose(js.dyn_offset, rs["dyn_offset"], rtol=0, atol=POS_ATOL,
                               err_msg=f"{where}: dyn_offset")
    np.testing.assert_array_equal(js.dyn_dir, rs["dyn_dir"], err_msg=f"{where}: dyn_dir")
    dyn_pos = np.asarray(js.dyn_center) + np.asarray(js.dyn_offset)[:, None] * np.asarray(js.dyn_axis)
    np.testing.assert_allclose(dyn_pos, rs["dyn_pos"], rtol=0, atol=POS_ATOL,
                               err_msg=f"{where}: dyn_pos")


def _run_case(case) -> dict:
    """Step both models over one whole episode, asserting agreement; returns event counts."""
    stage, seed, reward, overrides, modes, layout = case
    limits, params = make_stage(stage, reward=reward, scenario_overrides=overrides,
                                limits_overrides={"obs_layout": layout})
    reset, step = _jax_fns(limits)
    obs, state, base = _to_numpy(reset(jax.random.PRNGKey(seed), params))
    rstate = ref.state_from_jax(state)
    np.testing.assert_allclose(ref.observe(rstate, limits, params), obs, rtol=0, atol=OBS_ATOL)
    actions = _Actions(np.random.default_rng(1000 + seed), modes, limits.max_uavs, limits.area_m,
                       float(params.physics.max_accel_mps2) * float(params.physics.dt_s))
    counts = {key: 0 for key in (*ref.EVENT_KEYS, "bad_action")}
    stats = {"steps": 0, "pos_err": 0.0, "obs_err": 0.0}
    for t in range(MAX_STEPS):
        action = actions(t, state.pos, state.vel, base)
        (obs, state, r, term, trunc, info), base = _to_numpy(step(state, action, params))
        robs, rstate, rr, rterm, rtrunc, rinfo = ref.step(rstate, action, limits, params)
        where = f"{_case_id(case)} step {t}"
        _compare_states(state, rstate, where)
        for key in (*ref.EVENT_KEYS, "flying", "bad_action"):
            np.testing.assert_array_equal(info[key], rinfo[key], err_msg=f"{where}: {key}")
        np.testing.assert_array_equal(term, rterm, err_msg=f"{where}: terminated")
        np.testing.assert_array_equal(trunc, rtrunc, err_msg=f"{where}: truncated")
        assert bool(info["done"]) == rinfo["done"], where
        np.testing.assert_allclose(info["min_uav_separation_m"], rinfo["min_uav_separation_m"],
                                   rtol=0, atol=POS_ATOL, err_msg=f"{where}: min separation")
        np.testing.assert_allclose(info["nearest_obstacle_m"], rinfo["nearest_obstacle_m"],
                                   rtol=0, atol=POS_ATOL, err_msg=f"{where}: nearest obstacle")
        _check_rewards(r, rr, rinfo, params, where)
        np.testing.assert_allclose(obs, robs, rtol=0, atol=OBS_ATOL, err_msg=f"{where}: obs")
        for key in counts:
            counts[key] += int(rinfo[key].sum())
        stats["pos_err"] = max(stats["pos_err"], float(np.abs(state.pos - rstate["pos"]).max()))
        stats["obs_err"] = max(stats["obs_err"], float(np.abs(obs - robs).max()))
        if rinfo["done"]:
            break
    stats["steps"] = t + 1
    assert rinfo["done"], f"{_case_id(case)}: episode not over after {MAX_STEPS} steps"
    return {"counts": counts, **stats}


_RESULTS: dict[str, dict] = {}


def _result(case) -> dict:
    key = _case_id(case)
    if key not in _RESULTS:
        _RESULTS[key] = _run_case(case)
    return _RESULTS[key]


@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_whole_episode_matches_reference(case):
    _result(case)


def test_every_event_kind_occurs():
    total = {key: 0 for key in (*ref.EVENT_KEYS, "bad_action")}
    for case in CASES:
        try:
            counts = _result(case)["counts"]
        except AssertionError:
            pytest.skip("a case disagrees (reported by its own test)")
        for key, value in counts.items():
            total[key] += value
    missing = [key for key, value in total.items() if value == 0]
    assert not missing, f"no {missing} in any case; totals {total}"
    stages = {case[0] for case in CASES}
    assert stages == set(STAGES)


# ----------------------------------------------------------------------------- crafted states


@functools.cache
def _base_state(stage: str):
    """(limits, params, numpy-leaved reset state) of a stage preset, to craft states from."""
    limits, params = make_stage(stage)
    _, state, _ = _to_numpy(_jax_fns(limits)[0](jax.random.PRNGKey(0), params))
    return limits, params, state


def _both_step(limits, params, state):
    """One step of both models from ``state`` (numpy leaves) with zero actions; returns the ref's."""
    action = np.zeros((limits.max_uavs, 2), np.float32)
    jstate_in = jax.tree_util.tree_map(jnp.asarray, state)
    (obs, new, r, term, trunc, info), _ = _to_numpy(_jax_fns(limits)[1](jstate_in, action, params))
    robs, rnew, rr, rterm, rtrunc, rinfo = ref.step(ref.state_from_jax(state), action, limits, params)
    _compare_states(new, rnew, "crafted")
    for key in (*ref.EVENT_KEYS, "flying", "bad_action"):
        np.testing.assert_array_equal(info[key], rinfo[key], err_msg=f"crafted: {key}")
    np.testing.assert_array_equal(trunc, rtrunc)
    np.testing.assert_allclose(r, rr, rtol=0, atol=REWARD_ATOL)
    np.testing.assert_allclose(obs, robs, rtol=0, atol=OBS_ATOL)
    return rinfo, rnew, robs


def _swarm(pos, vel, status):
    """The swarm limits with the first UAVs at ``pos`` / ``vel`` / ``status``, the rest ABSENT."""
    limits, params, state = _base_state("swarm")
    u, n = limits.max_uavs, len(pos)
    p = np.full((u, 2), 100.0, np.float32)
    v = np.zeros((u, 2), np.float32)
    s = np.full(u, jstate.ABSENT, np.int32)
    p[:n], v[:n], s[:n] = pos, vel, status
    return limits, params, state.replace(pos=p, vel=v, status=s, origin=p.copy())


def test_status_codes_agree():
    assert (ref.FLYING, ref.ARRIVED, ref.COLLIDED, ref.ENTERED_PPZ, ref.EXITED, ref.TIMED_OUT,
            ref.ABSENT) == (jstate.FLYING, jstate.ARRIVED, jstate.COLLIDED, jstate.ENTERED_PPZ,
                            jstate.EXITED, jstate.TIMED_OUT, jstate.ABSENT)


def test_head_on_pass_through_is_a_collision_of_both():
    # 60 m apart, closing at 2 x 70 m/s: the end positions are 80 m apart *past* each other, so
    # only the swept check sees the encounter.
    F = jstate.FLYING
    limits, params, state = _swarm([(5000, 5000), (5060, 5000)], [(70, 0), (-70, 0)], [F, F])
    info, new, _ = _both_step(limits, params, state)
    assert info["collided_uav"][:2].all() and new["status"][:2].tolist() == [jstate.COLLIDED] * 2
    assert abs(new["pos"][1, 0] - new["pos"][0, 0]) > 50.0


def test_ended_uav_is_no_obstacle():
    # UAV 1 has arrived and sits on UAV 0's path: no collision, and UAV 0 does not sense it.
    F, A = jstate.FLYING, jstate.ARRIVED
    limits, params, state = _swarm([(5000, 5000), (5030, 5000)], [(40, 0), (0, 0)], [F, A])
    info, new, obs = _both_step(limits, params, state)
    assert not info["collided"].any() and new["status"][0] == F
    np.testing.assert_array_equal(obs[0, 2:4], 0.0)


# One UAV at x = 40 m flying out of the airspace at -60 m/s (ends at x = -20 m), past a static
# obstacle at x = 10 m, within 1 km of a PPZ, and over its destination at x = 0: every event of the
# list at once. Switching the causes off one by one walks down the priority list.
_PRIORITY = [
    ({}, jstate.COLLIDED),
    ({"static": False}, jstate.ENTERED_PPZ),
    ({"static": False, "ppz": False}, jstate.EXITED),
    ({"static": False, "ppz": False, "x": 150.0}, jstate.ARRIVED),  # ends at x = 90, inside
    ({"static": False, "ppz": False, "x": 150.0, "dest_y": 9000.0}, jstate.TIMED_OUT),
]


@pytest.mark.parametrize(("change", "expected"), _PRIORITY)
def test_event_priority(change, expected):
    limits, params, state = _base_state("ppz")
    x = change.get("x", 40.0)
    static_active = np.zeros(limits.max_static, bool)
    static_active[0] = change.get("static", True)
    ppz_active = np.zeros(limits.max_ppz, bool)
    ppz_active[0] = change.get("ppz", True)
    state = state.replace(
        time=np.int32(int(params.physics.max_steps) - 1),
        pos=np.array([[x, 5000.0]], np.float32), vel=np.array([[-60.0, 0.0]], np.float32),
        dest=np.array([[x - 40.0, change.get("dest_y", 5000.0)]], np.float32),
        status=np.array([jstate.FLYING], np.int32),
        static_pos=np.tile(np.float32([[x - 30.0, 5000.0]]), (limits.max_static, 1)),
        static_active=static_active,
        ppz_pos=np.tile(np.float32([[x - 940.0, 5000.0]]), (limits.max_ppz, 1)),
        ppz_active=ppz_active,
    )
    info, new, _ = _both_step(limits, params, state)
    assert new["status"][0] == expected
    assert info["timed_out"][0] == (expected == jstate.TIMED_OUT)


def test_dynamic_obstacle_turns_back_at_the_end_of_its_path():
    limits, params, state = _base_state("dense")
    half = float(params.physics.dyn_half_path_m)
    state = state.replace(
        dyn_offset=np.float32([half - 10.0, -half + 5.0]), dyn_dir=np.float32([1.0, -1.0]),
        dyn_speed=np.float32([30.0, 45.0]),
    )
    _, new, _ = _both_step(limits, params, state)
    np.testing.assert_allclose(new["dyn_offset"], [half - 20.0, -half + 40.0], atol=1e-3)
    np.testing.assert_array_equal(new["dyn_dir"], [-1.0, 1.0])


def test_reference_straight_matches_jax_straight():
    limits, params = make_stage("swarm")
    reset, _ = _jax_fns(limits)
    _, state, base = _to_numpy(reset(jax.random.PRNGKey(7), params))
    state = state.replace(vel=np.random.default_rng(0).normal(0, 30, state.vel.shape).astype(np.float32))
    rstate = ref.state_from_jax(state)
    want = np.asarray(jax.jit(straight)(jax.tree_util.tree_map(jnp.asarray, state), None, params))
    np.testing.assert_allclose(ref.straight(rstate, None, params), want, rtol=0, atol=1e-5)


def test_rollout_runs_an_episode():
    limits, params = make_stage("free")
    _, state, _ = _to_numpy(_jax_fns(limits)[0](jax.random.PRNGKey(0), params))
    final, traj = ref.rollout(ref.state_from_jax(state), ref.straight, MAX_STEPS, limits, params)
    assert final["status"][0] == jstate.ARRIVED
    steps = int(traj["steps"])
    assert 0 < steps < MAX_STEPS and traj["reward"].shape == (steps, 1)
    assert traj["status"][-1, 0] == jstate.ARRIVED and traj["terminated"][-1, 0]


# ----------------------------------------------------------------------------- observation layouts


def test_reference_knows_the_same_layouts_as_jax():
    assert set(ref.OBS_LAYOUTS) == set(sensing.OBS_LAYOUTS)


@pytest.mark.parametrize("layout", sorted(sensing.OBS_LAYOUTS))
def test_every_layout_matches_jax(layout):
    limits, params = make_stage("ppz", limits_overrides={"obs_layout": layout})
    obs, state, _ = _to_numpy(_jax_fns(limits)[0](jax.random.PRNGKey(0), params))
    robs = ref.observe(ref.state_from_jax(state), limits, params)
    assert robs.shape == obs.shape == (limits.max_uavs, limits.obs_size)
    np.testing.assert_allclose(robs, obs, rtol=0, atol=OBS_ATOL)
    _, _, robs = _both_step(limits, params, state)  # compares the observation after a step
    assert robs.shape == (limits.max_uavs, limits.obs_size)


def test_reference_refuses_an_unknown_layout():
    # EnvLimits refuses an unknown name itself, so a limits-like object stands in for it.
    limits, params, state = _base_state("free")
    fake = types.SimpleNamespace(area_m=limits.area_m, obs_layout="no-such-layout")
    rstate = ref.state_from_jax(state)
    with pytest.raises(ValueError, match="'no-such-layout'.*paper"):
        ref.observe(rstate, fake, params)
    with pytest.raises(ValueError, match="'no-such-layout'.*paper"):
        ref.step(rstate, np.zeros((limits.max_uavs, 2)), fake, params)
