"""Reset guarantees over many draws, and determinism of reset and rollouts.

The single-UAV stages run on the ``dense`` limits (one compiled reset, counts are data); two of
them also on their own limits; the swarm stage with its own limits (20 slots) and with 64 slots.
``dense-4uav`` (dense obstacles shared by 4 UAVs) is where the placement rules really bind: an
obstacle placed along one UAV's trip must also stay clear of the other UAVs' endpoints.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
from conftest import SINGLE_STAGES, compiled, keys, stage, to_np, trees_equal

from jaxuam.airspace import ABSENT, FLYING, validation
from jaxuam.airspace.scenario import origin_grid
from jaxuam.airspace.stages import make_stage
from jaxuam.airspace.validation import expected_unplaced
from jaxuam.config import EnvLimits, EnvParams, Scenario, as_float32

N = 256
# config id -> (stage, stage() keywords). "@native": the preset's own limits (other shapes).
CONFIGS = {
    **{name: (name, {}) for name in SINGLE_STAGES},
    "swarm": ("swarm", {}),
    "ppz@native": ("ppz", {"native": True}),
    "crossing@native": ("crossing", {"native": True}),
    "dense-4uav": ("dense", {"n_uavs": 4, "max_uavs": 4}),
    "swarm-20": ("swarm", {"n_uavs": 20}),
    "swarm-64": ("swarm", {"n_uavs": 64, "max_uavs": 64}),
    # The sweep's hardest accepted PPZ case: 20 UAVs share 3 uniformly placed PPZs.
    "sweep-ppz-20": ("swarm", {"n_uavs": 20, "max_uavs": 20, "scenario": {
        "n_ppz": 3, "uniform_placement": 1}, "limits": {"max_ppz": 3}}),
}
ALL = ("free", "ppz", "dense", "crossing", "swarm", "ppz@native", "crossing@native", "dense-4uav",
       "sweep-ppz-20")
WITH_ZONES = ("ppz", "dense", "crossing", "ppz@native", "crossing@native", "dense-4uav",
              "sweep-ppz-20")
# Largest accepted share of resets in which placement left an entity out (the uniform fallback
# keeps the counts: none is expected anywhere).
DROP_LIMIT: dict[str, float] = {}
_CACHE: dict = {}


def _resets(cid: str):
    """(limits, params, numpy state) of 256 resets of a configuration."""
    if cid not in _CACHE:
        name, kw = CONFIGS[cid]
        if "scenario" in kw:
            kw = dict(kw)
            limits, params = make_stage(name, limits_overrides={"max_uavs": kw["max_uavs"],
                                                                **kw["limits"]},
                                        scenario_overrides={"n_uavs": kw["n_uavs"],
                                                            **kw["scenario"]})
        else:
            limits, params = stage(name, **kw)
        _, st = compiled(limits).vreset(keys(N, seed=100 + len(_CACHE)), params)
        _CACHE[cid] = (limits, params, to_np(st))
    return _CACHE[cid]


def _uav_mask(params, st):
    n = int(params.scenario.n_uavs)
    m = np.zeros(st.status.shape, bool)
    m[:, :n] = True
    return m


def _seg_dist(p, a, b):
    """Distance from points p (..., 2) to segments a-b (..., 2), float64."""
    p, a, b = (np.asarray(x, np.float64) for x in (p, a, b))
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(a + t[..., None] * ab - p, axis=-1)


@pytest.mark.parametrize("name", ALL)
def test_status_time_and_absent_slots(name):
    limits, params, st = _resets(name)
    mask = _uav_mask(params, st)
    assert np.all(st.status[mask] == FLYING)
    assert np.all(st.status[~mask] == ABSENT)
    assert np.all(st.time == 0)
    assert np.all(st.vel == 0.0)
    np.testing.assert_array_equal(st.pos, st.origin)
    if name == "swarm":
        assert (~mask).sum() == N * 10  # 10 of 20 slots in use


@pytest.mark.parametrize("name", ALL)
def test_origins_and_destinations_inside_with_margin(name):
    limits, params, st = _resets(name)
    mask = _uav_mask(params, st)
    lo, hi = limits.edge_margin_m, limits.area_m - limits.edge_margin_m
    for pts in (st.origin[mask], st.dest[mask]):
        assert pts.min() >= lo - 1e-3 and pts.max() <= hi + 1e-3
    trip = np.linalg.norm(st.dest - st.origin, axis=-1)[mask]
    assert trip.min() >= float(params.scenario.min_trip_m) - 1e-3


def test_lone_origin_spread_over_the_usable_square():
    limits, params, st = _resets("free")
    o = st.origin[:, 0]
    usable = limits.usable_m
    # Uniform over the usable square, not stuck at grid-cell centres.
    assert np.ptp(o[:, 0]) > 0.8 * usable and np.ptp(o[:, 1]) > 0.8 * usable
    centres, _ = origin_grid(limits)
    d = np.min(np.linalg.norm(o[:, None] - centres[None], axis=-1), axis=1)
    assert d.max() > 300.0


def _endpoints(params, st):
    """(B, 2n, 2) active origins and destinations, n = n_uavs."""
    n = int(params.scenario.n_uavs)
    return np.concatenate([st.origin[:, :n], st.dest[:, :n]], axis=1)


@pytest.mark.parametrize("name", WITH_ZONES)
def test_endpoints_outside_static_and_ppz_zones(name):
    limits, params, st = _resets(name)
    ph, sc = params.physics, params.scenario
    clearance = float(sc.endpoint_clearance_m)
    ends = _endpoints(params, st)
    for pos, active, safety in (
        (st.static_pos, st.static_active, float(ph.obstacle_safety_m)),
        (st.ppz_pos, st.ppz_active, float(ph.ppz_safety_m)),
    ):
        if pos.shape[1] == 0:
            continue
        d = np.linalg.norm(ends[:, :, None, :].astype(np.float64) - pos[:, None, :, :], axis=-1)
        d = np.where(active[:, None, :], d, np.inf)
        if active.any():
            assert d.min() > safety  # never inside a zone ...
            assert d.min() > safety + clearance - 1e-2  # ... and the promised clearance


@pytest.mark.parametrize("name", ["dense", "dense-4uav"])
def test_endpoints_outside_dynamic_obstacle_whole_path(name):
    limits, params, st = _resets(name)
    ph, sc = params.physics, params.scenario
    ends = _endpoints(params, st)  # (B, 2n, 2)
    half = st.dyn_half_path[:, None, :, None]
    a = st.dyn_center[:, None] - half * st.dyn_axis[:, None]
    b = st.dyn_center[:, None] + half * st.dyn_axis[:, None]  # (B, 1, D, 2)
    d = _seg_dist(ends[:, :, None, :], a, b)  # (B, 2, D)
    d = np.where(st.dyn_active[:, None, :], d, np.inf)
    assert st.dyn_active.any()
    assert d.min() > float(ph.obstacle_safety_m)
    assert d.min() > float(ph.obstacle_safety_m) + float(sc.endpoint_clearance_m) - 1e-2
    # And the obstacle's current position is on that path.
    assert np.all(np.abs(st.dyn_offset) <= st.dyn_half_path + 1e-3)


@pytest.mark.parametrize("name", ALL)
def test_active_counts_equal_requested(name, capsys):
    limits, params, st = _resets(name)
    sc = params.scenario
    for what, active, n in (
        ("static", st.static_active, int(sc.n_static)),
        ("dynamic", st.dyn_active, int(sc.n_dynamic)),
        ("ppz", st.ppz_active, int(sc.n_ppz)),
    ):
        # Slots beyond the requested count are never active.
        assert not active[:, n:].any(), what
        if n == 0:
            continue
        dropped = np.mean(active.sum(axis=1) < n)
        with capsys.disabled():
            if dropped > 0:
                print(f"\n[{name}] {what}: placement dropped an entity in {dropped:.2%} of resets")
        limit = DROP_LIMIT.get(name, 0.0)
        assert dropped <= limit, f"{name} {what}: dropped in {dropped:.2%} of resets"
    assert np.all((st.status != ABSENT).sum(axis=1) == int(sc.n_uavs))


@pytest.mark.parametrize("name", ["swarm", "swarm-20", "swarm-64", "dense-4uav"])
def test_multi_uav_origins_pairwise_900m(name):
    limits, params, st = _resets(name)
    n = int(params.scenario.n_uavs)
    o = st.origin[:, :n].astype(np.float64)
    d = np.linalg.norm(o[:, :, None] - o[:, None, :], axis=-1)
    d[:, np.arange(n), np.arange(n)] = np.inf
    assert d.min() >= limits.origin_spacing_m - 1e-2
    assert np.all(st.status[:, :n] == FLYING)
    assert np.all(st.status[:, n:] == ABSENT)
    lo, hi = limits.edge_margin_m, limits.area_m - limits.edge_margin_m
    assert o.min() >= lo and o.max() <= hi
    assert np.linalg.norm(st.dest[:, :n] - st.origin[:, :n], axis=-1).min() >= 4000.0 - 1e-3


@pytest.mark.parametrize("name", ["swarm", "swarm-20", "swarm-64", "dense-4uav", "sweep-ppz-20"])
def test_endpoints_of_different_uavs_are_spaced(name):
    limits, params, st = _resets(name)
    n = int(params.scenario.n_uavs)
    ends = _endpoints(params, st).astype(np.float64)  # (B, 2n, 2): origins then destinations
    owner = np.concatenate([np.arange(n), np.arange(n)])
    d = np.linalg.norm(ends[:, :, None] - ends[:, None, :], axis=-1)
    d[:, owner[:, None] == owner[None, :]] = np.inf  # a UAV's own origin and destination
    assert d.min() >= float(params.scenario.endpoint_spacing_m) - 1e-2


def test_counts_that_placement_cannot_honour_are_refused():
    # 30 UAVs leave almost no spot 1.2 km from all 60 endpoints for a PPZ in 10 km x 10 km.
    with pytest.raises(ValueError, match="PPZs cannot be placed as asked.*30 UAVs"):
        make_stage("swarm", limits_overrides={"max_uavs": 30, "max_ppz": 3},
                   scenario_overrides={"n_uavs": 30, "n_ppz": 3, "uniform_placement": 1})
    # ... and a larger airspace holds them.
    limits, params = make_stage("swarm", limits_overrides={"max_uavs": 30, "max_ppz": 3,
                                                           "area_m": 20_000.0},
                                scenario_overrides={"n_uavs": 30, "n_ppz": 3})
    assert expected_unplaced(limits, params)["PPZs"] < 1e-6


def _swarm_with_ppz(n: int):
    return make_stage("swarm", limits_overrides={"max_uavs": n, "max_ppz": 3},
                      scenario_overrides={"n_uavs": n, "n_ppz": 3})


def test_placement_is_measured_where_the_model_is_not_sure(monkeypatch):
    # The model says 0.96% for 29 UAVs and 3 PPZs (under the 1% limit); the resets leave out
    # about 6%, and the refusal says it measured.
    model = expected_unplaced(EnvLimits(max_uavs=29, max_ppz=3),
                              as_float32(EnvParams(scenario=Scenario(n_uavs=29, n_ppz=3))))
    assert 0.009 < model["PPZs"] < validation.MAX_UNPLACED_SHARE
    with pytest.raises(ValueError, match=r"PPZs cannot be placed as asked: with 29 UAVs .* "
                                         r"of them were left out over 256 resets"):
        _swarm_with_ppz(29)
    # 20 UAVs: the model is not sure (1.3e-6 > MEASURE_ABOVE); the resets place every PPZ.
    measured = []
    real = validation.measured_unplaced
    monkeypatch.setattr(validation, "measured_unplaced",
                        lambda *a, **k: measured.append(real(*a, **k)) or measured[-1])
    limits, params = _swarm_with_ppz(20)
    assert validation.MEASURE_ABOVE < expected_unplaced(limits, params)["PPZs"] < 1e-5
    assert measured == [{"PPZs": 0.0}]
    _swarm_with_ppz(15)  # the model is sure: nothing measured
    assert len(measured) == 1


def test_measured_placement_counts_what_the_resets_left_out():
    limits, params = make_stage("swarm", limits_overrides={"max_uavs": 2, "max_static": 4,
                                                           "max_ppz": 1},
                                scenario_overrides={"n_uavs": 2, "n_static": 4})
    assert validation.measured_unplaced(limits, params, resets=8) == {"static obstacles": 0.0}
    # A PPZ zone larger than the airspace leaves every PPZ out.
    huge = params.replace(physics=params.physics.replace(ppz_safety_m=np.float32(20_000.0)),
                          scenario=params.scenario.replace(n_ppz=np.int32(1)))
    assert validation.measured_unplaced(limits, huge, resets=8) == {"static obstacles": 0.0,
                                                                     "PPZs": 1.0}


def test_position_scale_follows_the_airspace():
    for side in (10_000.0, 40_000.0):
        _, params = make_stage("swarm", limits_overrides={"area_m": side})
        assert float(params.sensing.position_scale_m) == side


def test_stage_counts_are_the_presets():
    expected = {
        "free": (1, 0, 0, 0), "ppz": (1, 3, 0, 3), "dense": (1, 18, 2, 3),
        "crossing": (1, 0, 0, 1), "swarm": (10, 0, 0, 0),
    }
    for name, counts in expected.items():
        sc = stage(name)[1].scenario
        assert (int(sc.n_uavs), int(sc.n_static), int(sc.n_dynamic), int(sc.n_ppz)) == counts


# ----------------------------------------------------------------------------- determinism ----

def test_same_key_same_reset_different_keys_differ():
    limits, params = stage("dense")
    vreset = compiled(limits).vreset
    k1, k2 = keys(2, seed=7)
    batch = keys(N, seed=8).at[0].set(k1).at[1].set(k1).at[2].set(k2)
    a, b = to_np(vreset(batch, params)), to_np(vreset(batch, params))
    assert trees_equal(a, b)  # same keys, same call twice: identical
    row = [jax.tree_util.tree_map(lambda x, i=i: x[i], a) for i in range(3)]
    assert trees_equal(row[0], row[1])  # same key in two lanes: identical
    for f in ("origin", "dest", "static_pos", "ppz_pos", "dyn_center", "dyn_speed"):
        x, y = getattr(row[0][1], f), getattr(row[2][1], f)
        assert not np.array_equal(x, y), f


def test_draws_use_independent_keys():
    # Every draw has its own key: a dynamic obstacle's speed, start offset and direction are
    # independent of each other (one reused key would make them perfectly correlated).
    _, params, st = _resets("dense")
    act = st.dyn_active
    ph = params.physics
    u_speed = (st.dyn_speed[act] - float(ph.dyn_speed_min_mps)) / 30.0
    u_off = (st.dyn_offset[act] + 500.0) / 1000.0
    u_dir = st.dyn_dir[act]
    assert abs(np.corrcoef(u_speed, u_off)[0, 1]) < 0.2
    assert abs(np.corrcoef(u_speed, u_dir)[0, 1]) < 0.2
    # Static obstacles and PPZs are not placed at the same fractions of the trip.
    o, d = st.origin[:, 0], st.dest[:, 0]

    def frac(p):
        return np.sum((p - o) * (d - o), -1) / np.sum((d - o) ** 2, -1)

    assert abs(np.corrcoef(frac(st.static_pos[:, 0]), frac(st.ppz_pos[:, 0]))[0, 1]) < 0.3


def test_batched_resets_differ_between_keys():
    _, _, st = _resets("dense")
    assert len(np.unique(st.origin[:, 0, 0])) == N


def _random_actions(seed, limits, t=48):
    return jax.random.uniform(jax.random.PRNGKey(seed), (t, limits.max_uavs, 2), minval=-1,
                              maxval=1)


@pytest.mark.parametrize("name", ["dense", "swarm"])
def test_same_key_same_rollout(name):
    limits, params = stage(name)
    roll = compiled(limits).rollout
    k1, k2 = keys(2, seed=8)
    acts = _random_actions(1, limits)
    a, b = roll(k1, params, acts), roll(k1, params, acts)
    assert trees_equal(a, b)
    c = roll(k2, params, acts)
    assert not np.array_equal(np.asarray(a["pos"]), np.asarray(c["pos"]))
    d = roll(k1, params, _random_actions(2, limits))
    assert not np.array_equal(np.asarray(a["pos"]), np.asarray(d["pos"]))


@pytest.mark.parametrize("value", [float("nan"), float("inf"), 7, -3, 0.5])
def test_route_exact_must_be_0_or_1(value):
    limits, params = make_stage("ppz")
    with pytest.raises(ValueError, match="route_exact"):
        validation.validate(limits, params.replace(reward=params.reward.replace(route_exact=value)))
    for ok in (0, 1):
        validation.validate(limits, params.replace(reward=params.reward.replace(route_exact=ok)))
