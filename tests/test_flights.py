"""``--flights``: the same evidence in every cell, the same episodes for every controller (issue 31)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import read_cells

from jaxuam.sweep import batch as sweep_batch
from jaxuam.sweep import spec as sweep_spec
from jaxuam.sweep.cli import main


def _spec(**kw) -> sweep_spec.SweepSpec:
    return sweep_spec.SweepSpec(ns=(1, 3, 7), densities=(sweep_spec.Density(0, 0, 0),),
                                controllers=("straight", "mvp"), **kw)


def test_a_cell_of_n_uavs_flies_ceil_flights_over_n_airspaces():
    spec = _spec(flights=20, min_episodes=1)
    assert [spec.episodes_of(n) for n in spec.ns] == [20, 7, 3]
    assert spec.airspaces == 2 * (20 + 7 + 3)
    assert spec.uav_flights == 2 * (20 + 21 + 21)
    assert _spec(episodes=5).episodes_of(7) == 5
    # At least MIN_EPISODES airspaces: the intervals are made from their variation.
    assert _spec(flights=1000).episodes_of(64) == sweep_spec.MIN_EPISODES == 20
    assert _spec(flights=1000).episodes_of(40) == 25


@pytest.mark.parametrize("devices", [1, 2])
def test_every_controller_flies_the_same_episodes_and_more_flights_add_episodes(devices):
    small, large = _spec(flights=7, min_episodes=1), _spec(flights=20, min_episodes=1)
    b = sweep_batch.build_batch(large, devices)
    cells = large.cells()
    for ci, (_, dens, n) in enumerate(cells):
        rows = np.flatnonzero((b.cell == ci) & b.valid)
        assert sorted(b.episode[rows]) == list(range(large.episodes_of(n)))
        other = cells.index(("mvp" if cells[ci][0] == "straight" else "straight", dens, n))
        twin = np.flatnonzero((b.cell == other) & b.valid)
        key = {int(e): tuple(k) for e, k in zip(b.episode[rows], b.keys[rows], strict=True)}
        assert key == {int(e): tuple(k) for e, k in zip(b.episode[twin], b.keys[twin], strict=True)}
        # A cell's first episodes are the same airspaces whatever the flights per cell.
        for e in range(small.episodes_of(n)):
            np.testing.assert_array_equal(key[e], sweep_batch.episode_key(0, n, dens, e))


def _bad(capsys, *argv) -> str:
    rc = main(list(argv))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("sweep_capacity.py: error:"), err
    return err[0]


@pytest.mark.parametrize("argv, message", [
    (["--flights", "0"], "--flights must be >= 1"),
    (["--flights", "-5"], "--flights must be >= 1"),
    (["--flights", "10000000000"], "needs about"),
    (["--flights", "100", "--episodes", "5"], "not both"),
])
def test_bad_flights_exit_2_with_one_line_before_compiling(capsys, tmp_path, argv, message):
    assert message in _bad(capsys, *argv, "--out", str(tmp_path / "out"))
    assert not (tmp_path / "out").exists()


def test_a_sweep_by_flights_records_its_episodes(tmp_path, capsys):
    out = tmp_path / "s"
    args = ["--n", "1,3", "--static", "0", "--dynamic", "0", "--flights", "60", "--controllers",
            "straight", "--no-progress", "--no-figures", "--out", str(out)]
    assert main(args) == 0
    assert "max(ceil(60 / N), 20) episodes = 80 airspaces" in capsys.readouterr().out
    rows = {int(r["n_uavs"]): r for r in read_cells(out)}
    assert int(rows[1]["episodes"]) == 60 and int(rows[3]["episodes"]) == 20
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["spec"]["flights"] == 60
    assert summary["spec"]["episodes_per_n"] == {"1": 60, "3": 20}
    assert "cluster-robust" in summary["interval"]
    first = (out / "cells.csv").read_bytes()
    assert main([*args, "--overwrite"]) == 0
    assert (out / "cells.csv").read_bytes() == first


def test_a_sweep_by_flights_flies_lone_flights_in_a_class_of_their_own():
    dens = (sweep_spec.Density(0, 0, 0),)
    by_flights = sweep_spec.SweepSpec(ns=tuple(range(1, 21)), densities=dens, controllers=("mvp",),
                                      flights=1000)
    assert by_flights.uav_classes == (sweep_spec.LONE_CLASS_UAVS, 20) == (4, 20)
    assert by_flights.uav_class(4) == 4 and by_flights.uav_class(5) == 20
    by_episodes = sweep_spec.SweepSpec(ns=tuple(range(1, 21)), densities=dens, controllers=("mvp",))
    assert by_episodes.uav_classes == (20,)  # --episodes keeps the classes it had
    assert sweep_spec.SweepSpec(ns=(1, 3), densities=dens, controllers=("mvp",),
                                flights=10).uav_classes == (3,)
