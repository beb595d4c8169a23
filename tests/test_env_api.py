"""The reset / step API: shapes, one compile for every count, vmap, auto-reset, bad input."""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import (
    HAND_ENV,
    HAND_LIMIT_FIELDS,
    HAND_LIMITS,
    KEY,
    SHARED_LIMITS,
    compiled,
    full_action,
    hand_params,
    hand_step,
    keys,
    make_state,
    stage,
    to_np,
    trees_equal,
)

from jaxuam.airspace import ABSENT, ARRIVED, FLYING, TIMED_OUT, AirspaceEnv, AutoResetEnv
from jaxuam.airspace.stages import make_stage
from jaxuam.airspace.validation import validate
from jaxuam.config import EnvLimits

C = (5000.0, 5000.0)

# ---------------------------------------------------------- trace-counted env functions ------
TRACES = {"reset": 0, "step": 0}


def _counted_reset(key, params):
    TRACES["reset"] += 1
    return HAND_ENV.reset(key, params)


def _counted_step(key, state, action, params):
    TRACES["step"] += 1
    return HAND_ENV.step(key, state, action, params)


COUNTED_RESET = jax.jit(_counted_reset)
COUNTED_STEP = jax.jit(_counted_step)

# (n_uavs, n_static, n_dynamic, n_ppz) all within HAND_LIMITS (3, 2, 2, 2).
COUNTS = [(1, 0, 0, 0), (3, 2, 2, 2), (2, 1, 0, 2), (3, 0, 1, 0), (1, 2, 2, 1)]


def _params(counts, reward="dot"):
    n_u, n_s, n_d, n_p = counts
    return make_stage(
        "free", reward=reward, limits_overrides=HAND_LIMIT_FIELDS,
        scenario_overrides={"n_uavs": n_u, "n_static": n_s, "n_dynamic": n_d, "n_ppz": n_p},
    )[1]


def test_step_api_shapes_and_info():
    state = make_state([{"pos": C}, {"pos": (2000.0, 2000.0)}])
    obs, s1, r, term, trunc, info = hand_step(state, [[0.1, 0.2], [0.3, -0.4]])
    assert obs.shape == (3, 8) and obs.dtype == jnp.float32
    assert r.shape == (3,) and r.dtype == jnp.float32
    assert term.shape == (3,) and term.dtype == jnp.bool_
    assert trunc.shape == (3,) and trunc.dtype == jnp.bool_
    assert isinstance(s1, type(state)) and int(s1.time) == 1
    for k in ("flying", "arrived", "collided", "collided_static", "collided_dynamic",
              "collided_uav", "entered_ppz", "exited", "timed_out", "bad_action",
              "min_uav_separation_m", "nearest_obstacle_m"):
        assert info[k].shape == (3,), k
    assert info["done"].shape == ()
    assert list(np.asarray(info["flying"])) == [True, True, False]


def test_no_recompilation_across_counts_and_reward_kinds():
    for i, counts in enumerate(COUNTS):
        params = _params(counts, reward=("dot", "distance")[i % 2])
        obs, state = COUNTED_RESET(jax.random.PRNGKey(i), params)
        n_u, n_s, n_d, n_p = counts
        # The counts are honoured at run time although nothing was recompiled.
        assert int(jnp.sum(state.status != ABSENT)) == n_u
        assert int(jnp.sum(state.static_active)) == n_s
        assert int(jnp.sum(state.dyn_active)) == n_d
        assert int(jnp.sum(state.ppz_active)) == n_p
        act = jax.random.uniform(jax.random.PRNGKey(50 + i), (3, 2), minval=-1, maxval=1)
        for _ in range(2):
            obs, state, *_ = COUNTED_STEP(KEY, state, act, params)
    assert TRACES == {"reset": 1, "step": 1}


# ------------------------------------------------------------------------------ vmap ---------

def _stack(trees):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)


def _assert_close_trees(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        x, y = np.asarray(x), np.asarray(y)
        if x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-5)
        else:
            np.testing.assert_array_equal(x, y)


def test_vmap_over_params_with_different_counts_matches_single():
    plist = [_params(c) for c in COUNTS]
    batch = _stack(plist)
    validate(HAND_LIMITS, batch)  # validation works on batched params too
    ks = keys(len(COUNTS), seed=5)
    acts = jax.random.uniform(jax.random.PRNGKey(9), (len(COUNTS), 3, 2), minval=-1, maxval=1)
    vreset = jax.jit(jax.vmap(HAND_ENV.reset))
    vstep = jax.jit(jax.vmap(HAND_ENV.step))
    obs_b, st_b = vreset(ks, batch)
    out_b = vstep(ks, st_b, acts, batch)
    for i, p in enumerate(plist):
        obs_i, st_i = COUNTED_RESET(ks[i], p)
        out_i = COUNTED_STEP(ks[i], st_i, acts[i], p)
        _assert_close_trees(jax.tree_util.tree_map(lambda x, i=i: x[i], (obs_b, st_b)),
                            (obs_i, st_i))
        _assert_close_trees(jax.tree_util.tree_map(lambda x, i=i: x[i], out_b), out_i)
        assert int(jnp.sum(st_b.status[i] != ABSENT)) == COUNTS[i][0]
    assert TRACES["reset"] <= 1 and TRACES["step"] <= 1


def test_vmap_over_airspaces_matches_single():
    limits, params = stage("dense")
    c = compiled(limits)
    ks = keys(256, seed=12)
    obs_b, st_b = c.vreset(ks, params)
    acts = jnp.zeros((48, 1, 2))
    for i in (0, 17, 255):
        single = c.rollout(ks[i], params, acts)  # an unbatched reset, then steps
        _assert_close_trees(jax.tree_util.tree_map(lambda x, i=i: x[i], (obs_b, st_b)),
                            (single["obs0"], single["init"]))


# ---------------------------------------------------------------------------- auto-reset -----
AUTO = AutoResetEnv(HAND_ENV)
AUTO_STEP = jax.jit(AUTO.step)


def _auto_and_plain(state, action=None, key=None):
    key = jax.random.PRNGKey(77) if key is None else key
    params = hand_params()
    a = full_action(action)
    auto = AUTO_STEP(key, state, a, params)
    plain = COUNTED_STEP(key, state, a, params)
    return auto, plain, key, params


def test_auto_reset_when_all_uavs_ended():
    state = make_state([{"pos": C, "dest": (C[0] + 99.0, C[1])}], time=37)
    auto, plain, key, params = _auto_and_plain(state)
    obs, st, r, term, trunc, info = auto
    obs_p, st_p, r_p, term_p, trunc_p, info_p = plain
    assert bool(info_p["done"]) and int(st_p.status[0]) == ARRIVED
    # The next state is a fresh reset: time 0, every requested UAV flying from its origin, ...
    assert int(st.time) == 0
    assert [int(x) for x in st.status] == [FLYING] * int(params.scenario.n_uavs)
    np.testing.assert_array_equal(np.asarray(st.vel), 0.0)
    np.testing.assert_array_equal(np.asarray(st.pos), np.asarray(st.origin))
    assert not np.array_equal(np.asarray(st.dest), np.asarray(st_p.dest))
    np.testing.assert_allclose(np.asarray(obs), np.asarray(HAND_ENV.observe(st, params)), atol=1e-6)
    # ... drawn from the step's key: same key, same reset; another key, another airspace.
    again = AUTO_STEP(key, state, full_action(None), params)
    assert trees_equal(again[1], st)
    other = AUTO_STEP(jax.random.PRNGKey(78), state, full_action(None), params)
    assert not np.array_equal(np.asarray(other[1].origin), np.asarray(st.origin))
    # ... while the ending step's reward, terminated, truncated and info are reported.
    np.testing.assert_allclose(np.asarray(r), np.asarray(r_p), atol=1e-5)
    np.testing.assert_array_equal(np.asarray(term), np.asarray(term_p))
    np.testing.assert_array_equal(np.asarray(trunc), np.asarray(trunc_p))
    assert bool(term[0]) and bool(info["arrived"][0]) and float(r[0]) > 19.0
    # info["final_obs"] is the last observation of the old episode.
    np.testing.assert_allclose(np.asarray(info["final_obs"]), np.asarray(obs_p), atol=1e-6)
    assert not np.array_equal(np.asarray(info["final_obs"]), np.asarray(obs))


def test_auto_reset_on_timeout():
    state = make_state([{"pos": C}], time=799)
    (obs, st, r, term, trunc, info), plain, key, params = _auto_and_plain(state)
    assert bool(trunc[0]) and not bool(term[0]) and bool(info["timed_out"][0])
    assert int(st.time) == 0 and int(st.status[0]) == FLYING
    np.testing.assert_allclose(np.asarray(info["final_obs"]), np.asarray(plain[0]), atol=1e-6)
    assert int(plain[1].status[0]) == TIMED_OUT


def test_no_auto_reset_while_a_uav_flies():
    state = make_state([{"pos": C, "dest": (C[0] + 99.0, C[1])}, {"pos": (2000.0, 2000.0)}],
                       time=37)
    auto, plain, _, _ = _auto_and_plain(state, [[0.0, 0.0], [1.0, 0.5]])
    _assert_close_trees(auto[1], plain[1])
    assert int(auto[1].time) == 38
    assert [int(s) for s in auto[1].status] == [ARRIVED, FLYING, ABSENT]
    _assert_close_trees(auto[0], plain[0])
    _assert_close_trees(auto[5]["final_obs"], plain[0])
    _assert_close_trees(auto[2:5], plain[2:5])


def test_auto_reset_limits_passthrough():
    assert AUTO.limits == HAND_LIMITS
    shapes = jax.eval_shape(AUTO.reset, KEY, hand_params())
    assert shapes == jax.eval_shape(HAND_ENV.reset, KEY, hand_params())


# ---------------------------------------------------------------------------- bad input ------

@pytest.mark.parametrize(
    "bad", [(np.nan, 0.0), (0.0, np.nan), (np.nan, np.nan), (np.inf, 0.0), (0.5, -np.inf),
            (-np.inf, np.inf)],
)
def test_nan_inf_actions_are_zero_acceleration(bad):
    uavs = [{"pos": C, "vel": (10.0, 5.0)}, {"pos": (2000.0, 2000.0), "vel": (-3.0, 4.0)}]
    state = make_state(uavs)
    obs, s1, r, term, trunc, info = hand_step(state, [bad, [0.5, 0.5]])
    zero = hand_step(state, [[0.0, 0.0], [0.5, 0.5]])
    assert trees_equal(s1, zero[1])
    np.testing.assert_array_equal(np.asarray(r), np.asarray(zero[2]))
    np.testing.assert_array_equal(np.asarray(s1.vel[0]), [10.0, 5.0])
    np.testing.assert_allclose(np.asarray(s1.pos[0]), [5010.0, 5005.0], atol=1e-3)
    assert list(np.asarray(info["bad_action"])) == [True, False, False]
    for leaf in jax.tree_util.tree_leaves((obs, s1, r)):
        leaf = np.asarray(leaf)
        if leaf.dtype.kind == "f":
            assert np.all(np.isfinite(leaf))


def test_bad_action_not_reported_for_absent_slot():
    _, _, _, _, _, info = hand_step(make_state([{"pos": C}]), [[0.0, 0.0], [np.nan] * 2,
                                                               [np.inf] * 2])
    assert not np.any(np.asarray(info["bad_action"]))


@pytest.mark.parametrize("big, unit", [((3.0, -7.0), (1.0, -1.0)), ((1e9, 2.0), (1.0, 1.0)),
                                       ((-1.5, 0.25), (-1.0, 0.25))])
def test_out_of_range_actions_clipped(big, unit):
    state = make_state([{"pos": C, "vel": (5.0, -5.0)}])
    a = hand_step(state, big)
    b = hand_step(state, unit)
    assert trees_equal(a[:5], b[:5])
    assert not np.any(np.asarray(a[5]["bad_action"]))


def test_nan_rollout_stays_finite_and_hovers():
    limits, params = stage("free")
    acts = jnp.full((48, limits.max_uavs, 2), jnp.nan)
    out = to_np(compiled(limits).rollout(jax.random.PRNGKey(3), params, acts))
    for k in ("pos", "vel", "obs", "reward", "dyn_offset"):
        assert np.all(np.isfinite(out[k])), k
    np.testing.assert_array_equal(out["pos"][:, 0], np.broadcast_to(out["init"].pos[0], (48, 2)))
    assert np.all(out["bad_action"][:, 0])


# ------------------------------------------------------------------ invalid configurations ---

def _physics(**kw):
    limits, params = make_stage("free")
    return lambda: validate(limits, params.replace(physics=params.physics.replace(**kw)))


def _sensing(**kw):
    limits, params = make_stage("free")
    return lambda: validate(limits, params.replace(sensing=params.sensing.replace(**kw)))


INVALID = [
    (lambda: make_stage("ppz", scenario_overrides={"n_static": -1}), r"n_static.*\[0, 3\]"),
    (lambda: make_stage("ppz", scenario_overrides={"n_static": 4}), r"n_static.*\[0, 3\]"),
    (lambda: make_stage("ppz", scenario_overrides={"n_ppz": 9}), r"n_ppz.*\[0, 3\]"),
    (lambda: make_stage("ppz", scenario_overrides={"n_dynamic": 1}), r"n_dynamic.*\[0, 0\]"),
    (lambda: make_stage("dense", scenario_overrides={"n_dynamic": -2}), r"n_dynamic.*\[0, 2\]"),
    (lambda: make_stage("free", scenario_overrides={"n_uavs": 0}), r"n_uavs.*\[1, 1\]"),
    (lambda: make_stage("swarm", scenario_overrides={"n_uavs": 0}), r"n_uavs.*\[1, 20\]"),
    (lambda: make_stage("swarm", scenario_overrides={"n_uavs": 21}), r"n_uavs.*\[1, 20\]"),
    (lambda: make_stage("swarm", scenario_overrides={"n_uavs": 2.5}), r"n_uavs.*integer"),
    (lambda: make_stage("free", limits_overrides={"area_m": 0.0}), r"area_m.*> 0"),
    (lambda: make_stage("free", limits_overrides={"area_m": -10.0}), r"area_m.*> 0"),
    (lambda: make_stage("free", limits_overrides={"max_uavs": 0}), r"max_uavs.*>= 1"),
    (lambda: make_stage("free", limits_overrides={"max_static": -1}), r"max_static.*>= 0"),
    (lambda: make_stage("free", limits_overrides={"origin_spacing_m": 0.0}),
     r"origin_spacing_m.*> 0"),
    (lambda: make_stage("free", limits_overrides={"edge_margin_m": 6000.0}), r"edge_margin_m"),
    (lambda: make_stage("free", scenario_overrides={"min_trip_m": 0.0}), r"min_trip_m.*> 0"),
    (lambda: make_stage("free", scenario_overrides={"min_trip_m": 20_000.0}),
     r"min_trip_m must be in \(0, \d+\]"),
    (_physics(max_speed_mps=0.0), r"max_speed_mps.*> 0"),
    (_physics(max_speed_mps=-70.0), r"max_speed_mps.*> 0"),
    (_physics(max_speed_mps=float("nan")), r"max_speed_mps.*> 0"),
    (_physics(dt_s=0.0), r"dt_s.*> 0"),
    (_physics(max_accel_mps2=-1.0), r"max_accel_mps2.*> 0"),
    (_physics(arrival_radius_m=0.0), r"arrival_radius_m.*> 0"),
    (_physics(obstacle_safety_m=-5.0), r"obstacle_safety_m.*> 0"),
    (_physics(ppz_safety_m=0.0), r"ppz_safety_m.*> 0"),
    (_physics(max_steps=0), r"max_steps.*>= 1"),
    (_physics(dyn_speed_min_mps=30.0, dyn_speed_max_mps=20.0), r"dyn_speed_max_mps"),
    (_sensing(obstacle_range_m=0.0), r"obstacle_range_m.*> 0"),
    (_sensing(position_scale_m=-1.0), r"position_scale_m.*> 0"),
    (lambda: make_stage("swarm", limits_overrides={"max_uavs": 65},
                        scenario_overrides={"n_uavs": 65}), r"n_uavs.*\[1, 64\]"),
    (lambda: make_stage("nope"), r"unknown stage 'nope'.*free"),
    (lambda: make_stage("free", reward="euclid"), r"unknown reward 'euclid'.*dot.*distance"),
    (lambda: make_stage("free", limits_overrides={"max_birds": 3}), r"unknown limits.*max_birds"),
    (lambda: make_stage("free", scenario_overrides={"n_birds": 3}), r"unknown scenario.*n_birds"),
    # Infinite sizes were accepted, then env.reset raised OverflowError building the origin grid.
    (lambda: EnvLimits(area_m=float("inf")), r"area_m must be a finite number, got inf"),
    (lambda: EnvLimits(origin_spacing_m=float("inf")), r"origin_spacing_m must be a finite"),
    (lambda: EnvLimits(origin_cell_factor=float("inf")), r"origin_cell_factor must be a finite"),
    (lambda: EnvLimits(edge_margin_m=float("nan")), r"edge_margin_m must be a finite"),
    (lambda: EnvLimits(origin_spacing_m=1e-300), r"origin grid would have .* more than 4096"),
]


@pytest.mark.parametrize("build, match", INVALID, ids=[m for _, m in INVALID])
def test_invalid_configuration_raises(build, match):
    with pytest.raises(ValueError, match=match):
        build()


def _float_fields():
    """(group, field) of every float field of the four params groups."""
    _, params = make_stage("free")
    return [
        (group, f.name)
        for group in ("physics", "scenario", "sensing", "reward")
        for f in dataclasses.fields(getattr(params, group))
        if f.type in ("float", float)
    ]


FLOAT_FIELDS = _float_fields()


def _with_field(params, group, name, value):
    sub = getattr(params, group)
    return params.replace(**{group: sub.replace(**{name: value})})


def test_float_field_list_covers_the_fields_named_in_the_bug():
    names = {name for _, name in FLOAT_FIELDS}
    assert {"ppz_lateral_m", "static_lateral_m", "ppz_t_lo", "dyn_speed_max_mps", "r_arrive",
            "dot_threshold", "w_ppz", "position_scale_m", "dt_s"} <= names
    assert len({g for g, _ in FLOAT_FIELDS}) == 4


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("group, name", FLOAT_FIELDS, ids=[n for _, n in FLOAT_FIELDS])
def test_non_finite_float_field_is_refused_with_one_line_naming_it(group, name, bad):
    limits, params = make_stage("ppz")
    params = _with_field(params, group, name, jnp.float32(bad))
    with pytest.raises(ValueError) as err:
        validate(limits, params)
    message = str(err.value)
    assert message.startswith(f"{name} must be "), message
    assert "finite" in message and "\n" not in message, message
    assert message.endswith(f"got {bad!r}"), message


@pytest.mark.parametrize("group, name", FLOAT_FIELDS[::3], ids=[n for _, n in FLOAT_FIELDS[::3]])
def test_non_finite_float_field_is_refused_in_batched_params(group, name):
    limits, params = make_stage("ppz")
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, x, x]), params)
    validate(limits, batch)  # the batch itself is valid
    column = getattr(getattr(batch, group), name)
    batch = _with_field(batch, group, name, column.at[1].set(jnp.nan))
    with pytest.raises(ValueError, match=rf"^{name} must be .*finite.*got nan \(at index \(1,\)"):
        validate(limits, batch)


@pytest.mark.parametrize("name", ["endpoint_clearance_m", "static_lateral_m", "ppz_lateral_m"])
def test_negative_clearance_or_offset_is_refused(name):
    limits, params = make_stage("ppz")
    with pytest.raises(ValueError, match=rf"^{name} must be a finite number >= 0, got -1\.0$"):
        validate(limits, _with_field(params, "scenario", name, jnp.float32(-1.0)))
    validate(limits, _with_field(params, "scenario", name, jnp.float32(0.0)))  # zero is allowed


def test_impossible_swarm_placement_raises_before_compiling(monkeypatch):
    def no_jit(*a, **k):  # nothing may compile while validating
        raise AssertionError("compiled during validation")

    monkeypatch.setattr(jax, "jit", no_jit)
    t0 = time.perf_counter()
    with pytest.raises(ValueError):
        make_stage("swarm", limits_overrides={"max_uavs": 200, "area_m": 1000.0},
                   scenario_overrides={"n_uavs": 200})
    # With a margin that fits, the reason given is the placement itself.
    with pytest.raises(ValueError, match=r"n_uavs=200 cannot be placed.*\[1, 1\]"):
        make_stage("swarm", limits_overrides={"max_uavs": 200, "area_m": 1000.0,
                                              "edge_margin_m": 100.0},
                   scenario_overrides={"n_uavs": 200})
    assert time.perf_counter() - t0 < 2.0


def test_valid_edge_configurations_are_accepted():
    make_stage("swarm", limits_overrides={"max_uavs": 64}, scenario_overrides={"n_uavs": 64})
    make_stage("dense", scenario_overrides={"n_static": 0, "n_dynamic": 0, "n_ppz": 0})
    make_stage("swarm", scenario_overrides={"n_uavs": 1})
    assert AirspaceEnv(SHARED_LIMITS).limits == EnvLimits(max_static=18, max_dynamic=2, max_ppz=3)


# ------------------------------------------------- numbers given with the "wrong" Python type --

def test_integer_valued_float_n_uavs_can_be_reset():
    limits, params = make_stage("swarm", scenario_overrides={"n_uavs": 10.0})
    jax.eval_shape(AirspaceEnv(limits).reset, KEY, params)  # traces reset without compiling


@pytest.mark.parametrize("override", [{"n_static": 2.0}, {"ppz_lateral_m": 1500}])
def test_params_dtypes_do_not_depend_on_python_number_types(override):
    _, ref = make_stage("ppz")
    _, params = make_stage("ppz", scenario_overrides=override)
    dtypes = jax.tree_util.tree_map(lambda x: x.dtype, params)
    assert dtypes == jax.tree_util.tree_map(lambda x: x.dtype, ref)


def test_float_max_uavs_is_rejected_or_usable():
    try:
        limits, params = make_stage("swarm", limits_overrides={"max_uavs": 20.0})
    except ValueError as err:
        assert "max_uavs" in str(err)
        return
    jax.eval_shape(AirspaceEnv(limits).reset, KEY, params)
