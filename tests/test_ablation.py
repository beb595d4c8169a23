"""The ablation benchmark's bookkeeping: rows picked, the table's columns, side-by-side seeds."""

from __future__ import annotations

import importlib.util
import os

import pytest
from conftest import ROOT

STAGES = ("free", "traffic", "traffic40")


def _ablation():
    spec = importlib.util.spec_from_file_location("ablation", ROOT / "benchmarks" / "ablation.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _result(seed: int, success: float, uav: float | None) -> dict:
    r = {"row": 22, "name": "fine-tune + separation cost", "seed": seed, "parallel_steps": 1000,
         "success": dict.fromkeys(STAGES, success),
         "time_efficiency": {"free": 0.9, "traffic": float("nan"), "traffic40": 0.8}}
    if uav is not None:
        r["collision_uav"] = {"free": 0.0, "traffic": uav, "traffic40": 2 * uav}
    return r


def test_rows_are_picked_by_number_and_range_and_out_of_range_is_refused():
    ab = _ablation()
    assert ab.picked_rows("21-24") == [21, 22, 23, 24]
    assert ab.picked_rows("3,6") == [3, 6]
    with pytest.raises(SystemExit, match="rows are 1"):
        ab.picked_rows(f"{len(ab.ROWS) + 1}")


def test_the_table_shows_the_uav_collisions_of_the_traffic_stages_per_seed():
    ab = _ablation()
    assert ab.traffic_stages(STAGES) == ("traffic", "traffic40")
    line = ab._table_row([_result(0, 0.9, 0.02), _result(1, 0.8, 0.04)], STAGES)
    cells = [c.strip() for c in line.strip("|").split("|")]
    # row, steps, 3 stages, 2 traffic collision columns, time efficiency
    assert len(cells) == 2 + len(STAGES) + 2 + 1
    assert cells[2] == "85.0% (90.0%, 80.0%)"
    assert cells[5] == "3.0% (2.0%, 4.0%)" and cells[6] == "6.0% (4.0%, 8.0%)"
    assert cells[7] == "0.85"  # the NaN of a stage without arrivals left out


def test_results_kept_before_the_collision_rate_show_a_dash_in_its_columns():
    ab = _ablation()
    cells = [c.strip() for c in
             ab._table_row([_result(0, 0.9, None), _result(1, 0.8, 0.04)], STAGES).split("|")[1:-1]]
    assert cells[5] == cells[6] == "-"


def test_side_by_side_refuses_more_seeds_than_cores():
    ab = _ablation()
    with pytest.raises(SystemExit, match="need as many cores"):
        ab._train_row(21, list(range((os.cpu_count() or 1) + 1)), side_by_side=True)
