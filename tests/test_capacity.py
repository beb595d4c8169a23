"""The one capacity rule: antitonic fit, crossing, cluster-bootstrap interval, its reporting."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import benchmark_module

from jaxuam.evaluation.tally import BY_AIRSPACE
from jaxuam.sweep.capacity import (
    RULE,
    Capacity,
    antitonic,
    capacities,
    capacity_json,
    crossing,
    fit_curve,
    fit_curves,
    missing,
    read_capacity,
)


def _pava(y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Pool-adjacent-violators, non-increasing: the textbook loop the vectorised fit must equal."""
    blocks = []  # [mean, weight, count]
    for yi, wi in zip(y, w, strict=True):
        blocks.append([yi, wi, 1])
        while len(blocks) > 1 and blocks[-2][0] < blocks[-1][0]:
            m2, w2, c2 = blocks.pop()
            m1, w1, c1 = blocks.pop()
            blocks.append([(m1 * w1 + m2 * w2) / (w1 + w2), w1 + w2, c1 + c2])
    return np.concatenate([np.full(c, m) for m, _, c in blocks])


def test_the_vectorised_antitonic_fit_equals_pool_adjacent_violators():
    rng = np.random.default_rng(0)
    y = rng.uniform(0.5, 1.0, size=(40, 9))
    w = rng.uniform(0.1, 5.0, size=9)
    fits = antitonic(y, w)
    for row, fit in zip(y, fits, strict=True):
        np.testing.assert_allclose(fit, _pava(row, w), atol=1e-12)
    assert np.all(np.diff(fits, axis=-1) <= 1e-12)
    # An already non-increasing curve is its own fit.
    np.testing.assert_allclose(antitonic(np.array([0.9, 0.8, 0.8, 0.1]), np.ones(4)),
                               [0.9, 0.8, 0.8, 0.1])


def test_the_crossing_is_linear_between_cells_in_the_loads_axis():
    n = np.array([1.0, 2.0, 3.0])
    assert crossing(n, np.array([1.0, 0.9, 0.8]), 0.85, False) == pytest.approx(2.5)
    d = np.array([100.0, 200.0, 400.0])
    # In log demand: halfway from 200 to 400 is 200 * sqrt(2).
    assert crossing(d, np.array([0.99, 0.97, 0.93]), 0.95, True) == pytest.approx(200 * 2**0.5)
    assert crossing(d, np.array([0.99, 0.98, 0.96]), 0.95, True) == math.inf
    assert crossing(d, np.array([0.94, 0.93, 0.90]), 0.95, True) == -math.inf
    # Exactly at the threshold on a flat stretch: the largest load still at it.
    assert crossing(n, np.array([0.99, 0.95, 0.95]), 0.95, False) == math.inf
    assert crossing(n, np.array([0.99, 0.95, 0.90]), 0.95, False) == pytest.approx(2.0)


def _cells(rates: list[float], flights: int, airspaces: int) -> list[dict]:
    """Cells whose airspaces all land exactly ``rate`` of their flights (no spread between them)."""
    return [{"hits": [round(r * flights)] * airspaces, "flights": [flights] * airspaces}
            for r in rates]


def test_noiseless_cells_give_the_exact_crossing_and_a_point_interval():
    loads = np.array([10.0, 20.0, 30.0, 40.0])
    curve = fit_curve(loads, _cells([1.0, 0.96, 0.94, 0.8], 100, 10), np.ones(4), False,
                      replicates=50)
    cap = read_capacity(curve, 0.95)
    assert cap.point == pytest.approx(25.0)
    # Every airspace of a cell is alike, so every resample is the cell itself.
    assert cap.lo == pytest.approx(25.0) and cap.hi == pytest.approx(25.0)
    assert cap.label == "25 [25, 25]" and not cap.above_range and not cap.below_range


def test_the_interval_holds_the_point_and_narrows_with_more_airspaces():
    rng = np.random.default_rng(1)
    loads = np.arange(1.0, 21.0)
    truth = 1.0 - 0.005 * loads   # crosses 0.95 at N = 10

    def read(airspaces: int) -> Capacity:
        cells = [{"hits": rng.binomial(int(n), p, size=airspaces), "flights": [int(n)] * airspaces}
                 for n, p in zip(loads, truth, strict=True)]
        return read_capacity(fit_curve(loads, cells, np.ones(20), False, replicates=400), 0.95)

    few, many = read(50), read(2000)
    for cap in (few, many):
        assert cap.lo <= cap.point <= cap.hi
    assert many.hi - many.lo < few.hi - few.lo
    assert many.contains(10.0)


def test_the_same_cells_give_the_same_interval():
    rng = np.random.default_rng(2)
    cells = [{"hits": rng.binomial(5, p, size=30), "flights": [5] * 30} for p in (0.99, 0.9, 0.8)]
    a, b = (read_capacity(fit_curve(np.array([1.0, 2.0, 3.0]), cells, np.ones(3), False,
                                    replicates=200), 0.9) for _ in range(2))
    assert a == b


def _row(ctrl: str, n: int, rate: float, airspaces: int = 20) -> dict:
    return {"controller": ctrl, "density": "0s0d0p", "n_uavs": n, "success": {"deff": 1.0},
            BY_AIRSPACE: {"hits": [round(rate * n * 10)] * airspaces, "flights": [n * 10] * airspaces}}


def test_capacities_beyond_the_range_are_bounds_with_flags():
    rows = [_row("mvp", n, 0.99) for n in (1, 64)] + [_row("ddpg", n, r) for n, r in ((1, 0.9),
                                                                                      (64, 0.5))]
    caps = capacities(fit_curves(rows, "n_uavs"), [0.95])
    above, below = caps[0.95][("mvp", "0s0d0p")], caps[0.95][("ddpg", "0s0d0p")]
    assert above.above_range and above.label == ">=64 [>=64, >=64]" and above.value == 64.0
    assert below.below_range and below.label == "<1 [<1, <1]" and below.value == 1.0
    entries = {e["controller"]: e for e in capacity_json(caps)["0.95"]}
    assert entries["mvp"]["above_range"] and entries["mvp"]["hi_above_range"]
    assert not entries["mvp"]["below_range"] and entries["mvp"]["rule"] == RULE
    assert entries["ddpg"]["below_range"] and entries["ddpg"]["value"] == 1.0
    assert {"value", "lo", "hi", "rule", "above_range", "below_range"} <= set(entries["mvp"])


def test_a_curve_needs_two_distinct_loads():
    with pytest.raises(ValueError, match="at least two distinct loads"):
        fit_curves([_row("mvp", 5, 0.99)], "n_uavs")
    with pytest.raises(ValueError, match="at least two distinct loads"):
        fit_curves([_row("mvp", 5, 0.99), _row("mvp", 5, 0.98)], "n_uavs")


def test_a_cell_without_flights_is_left_out_of_the_fit():
    empty = {**_row("mvp", 3, 1.0), BY_AIRSPACE: {"hits": [0, 0], "flights": [0, 0]}}
    curve = fit_curves([_row("mvp", 1, 0.99), empty, _row("mvp", 5, 0.9)], "n_uavs")[("mvp",
                                                                                      "0s0d0p")]
    assert curve.loads.tolist() == [1.0, 5.0]
    with pytest.raises(ValueError, match="cells with flights"):
        fit_curve(np.array([1.0, 3.0]), [_row("mvp", 1, 0.99)[BY_AIRSPACE], empty[BY_AIRSPACE]],
                  np.ones(2), False)


def test_a_controller_with_one_measured_cell_has_no_capacity_and_is_named():
    empty = {**_row("apf", 3, 1.0), BY_AIRSPACE: {"hits": [0, 0], "flights": [0, 0]}}
    rows = [_row("mvp", 1, 0.99), _row("mvp", 3, 0.9), _row("apf", 1, 0.99), empty]
    curves = fit_curves(rows, "n_uavs")
    assert list(curves) == [("mvp", "0s0d0p")]
    assert list(capacities(curves, [0.95])[0.95]) == [("mvp", "0s0d0p")]
    assert missing(rows, curves) == [
        "no capacity for apf at 0s0d0p: fewer than two of its cells measured a flight "
        "(a longer --hours measures more)"]


def test_the_simulated_coverage_of_a_small_run_is_near_its_level():
    bench = benchmark_module("capacity_coverage")
    ns = np.arange(1, 33)
    r = bench.coverage(bench.CURVES["steep"], ns, 0.95, 0.02, replications=120, boot=200)
    # 95% nominal; 120 replications put a calibrated rule's share above 0.87 almost surely.
    assert 0.87 <= r["coverage"] <= 1.0, r
    assert r["misses_low"] + r["misses_high"] == round(120 * (1 - r["coverage"]))
    # Neither a point nor the whole range: about 2 x 1.96 standard deviations of the point wide.
    assert 2.0 * r["point_sd"] < r["median_width"] < 6.0 * r["point_sd"], r
