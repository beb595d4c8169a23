"""Intervals by airspace: the unit of evidence is the episode, not the flight (issue 31)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jaxuam.airspace.state import ARRIVED, COLLIDED
from jaxuam.evaluation.intervals import (
    poisson_interval,
    rate_interval,
    share_interval,
    wilson_interval,
)
from jaxuam.sweep import batch as sweep_batch
from jaxuam.sweep import spec as sweep_spec
from jaxuam.sweep import stats


def _width(lo_hi) -> float:
    return lo_hi[1] - lo_hi[0]


def test_one_flight_per_airspace_is_wilson_exactly():
    for k, n in ((97, 100), (3, 10), (0, 50), (50, 50), (612, 1000)):
        hits = np.r_[np.ones(k), np.zeros(n - k)]
        lo, hi, deff = share_interval(hits, np.ones(n))
        assert deff == 1.0 and (lo, hi) == wilson_interval(k, n)


def test_airspaces_whose_flights_share_one_outcome_count_as_one_trial_each():
    episodes, n = 100, 20
    hits = np.r_[np.full(97, n), np.zeros(episodes - 97)]  # 97 airspaces all land, 3 all fail
    lo, hi, deff = share_interval(hits, np.full(episodes, n))
    assert deff == pytest.approx(n, rel=0.02)
    assert _width((lo, hi)) == pytest.approx(_width(wilson_interval(97, episodes)), rel=0.02)
    assert _width((lo, hi)) > 3 * _width(wilson_interval(97 * n, episodes * n))


def test_independent_flights_give_about_wilsons_width():
    rng = np.random.default_rng(0)
    episodes, n = 400, 10
    hits = rng.binomial(n, 0.9, episodes)
    lo, hi, deff = share_interval(hits, np.full(episodes, n))
    wilson = wilson_interval(int(hits.sum()), episodes * n)
    assert 1.0 <= deff < 1.2
    assert 1.0 <= _width((lo, hi)) / _width(wilson) < 1.1


def test_airspaces_of_different_sizes_pool_by_flights():
    hits, trials = np.array([3, 0, 10]), np.array([3, 1, 10])
    lo, hi, _ = share_interval(hits, trials)
    assert lo < 13 / 14 < hi


def test_an_event_rate_widens_with_clustered_events():
    hours = np.ones(50)
    even = np.full(50, 4)
    lo, hi, deff = rate_interval(even, hours)  # less spread than Poisson: no credit
    assert deff == 1.0 and (lo, hi) == pytest.approx(poisson_interval(200, 50.0))
    bursts = np.r_[np.full(5, 40), np.zeros(45)]  # the same 200 events in 5 airspaces
    lo2, hi2, deff2 = rate_interval(bursts, hours)
    assert deff2 > 5 and _width((lo2, hi2)) > 2 * _width((lo, hi))
    assert lo2 < 4.0 < hi2


def test_bad_counts_are_refused():
    with pytest.raises(ValueError, match="hits"):
        share_interval(np.array([3]), np.array([2]))
    with pytest.raises(ValueError, match="events"):
        rate_interval(np.array([-1]), np.array([1.0]))


def _outcome(status: np.ndarray) -> dict:
    e, u = status.shape
    return {
        "status": status, "collided_uav": status == COLLIDED,
        "collided_obstacle": np.zeros((e, u), bool),
        "flight_steps": np.full((e, u), 100), "flown_m": np.full((e, u), 5000.0, np.float32),
        "origin": np.zeros((e, u, 2), np.float32),
        "dest": np.tile(np.float32([4100.0, 0.0]), (e, u, 1)),
        "conflicts": np.arange(e) % 3, "los_events": np.zeros(e, int),
        "los_severity_sum": np.zeros(e, np.float32), "los_severity_max": np.zeros(e, np.float32),
        "placed": np.zeros((e, 3), np.int32), "steps": np.full(e, 100),
    }


def test_a_cells_interval_does_not_depend_on_where_its_airspaces_sit():
    """The sweep's cell statistics read the airspaces in episode order, whatever the layout (so
    one and two devices, which lay the batch out differently, give the same intervals)."""
    spec = sweep_spec.SweepSpec(ns=(4,), densities=(sweep_spec.Density(0, 0, 0),),
                                controllers=("straight",), episodes=12)
    batch = sweep_batch.build_batch(spec, 1)
    rng = np.random.default_rng(1)
    status = np.where(rng.uniform(size=(12, 4)) < 0.8, ARRIVED, COLLIDED)
    out = _outcome(status)
    (row,) = stats.cell_stats(spec, batch, out)
    perm = rng.permutation(12)
    shuffled = sweep_batch.Batch(batch.keys[perm], batch.counts[perm], batch.cell[perm],
                                 batch.episode[perm], batch.valid[perm], batch.classes,
                                 batch.n_controllers, batch.n_devices)
    (again,) = stats.cell_stats(spec, shuffled, {k: v[perm] for k, v in out.items()})
    assert json.dumps(again) == json.dumps(row)  # NaN included (no LoS: no mean severity)
    assert row["success"]["deff"] >= 1.0
    assert "success_deff" in stats.flat_row(row)
