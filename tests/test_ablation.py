"""The ablation benchmark's bookkeeping: rows picked, the table's columns, side-by-side seeds."""

from __future__ import annotations

import os

import pytest
from conftest import benchmark_module

STAGES = ("free", "traffic", "traffic40")


def _ablation():
    return benchmark_module("ablation")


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


def test_the_table_shows_the_uav_collisions_of_the_traffic_stages_per_seed(tmp_path):
    ab = _ablation()
    assert ab.traffic_stages(STAGES) == ("traffic", "traffic40")
    line = ab._table_row([_result(0, 0.9, 0.02), _result(1, 0.8, 0.04)], STAGES, tmp_path)
    cells = [c.strip() for c in line.strip("|").split("|")]
    # row, steps, 3 stages, 2 traffic collision columns, time efficiency
    assert len(cells) == 2 + len(STAGES) + 2 + 1
    assert cells[1] == "1,000 / 1,000 (kept: - / -)"  # no run folders here
    assert cells[2] == "85.0% (90.0%, 80.0%)"
    assert cells[5] == "3.0% (2.0%, 4.0%)" and cells[6] == "6.0% (4.0%, 8.0%)"
    assert cells[7] == "0.85"  # the NaN of a stage without arrivals left out


def test_results_kept_before_the_collision_rate_show_a_dash_in_its_columns(tmp_path):
    ab = _ablation()
    line = ab._table_row([_result(0, 0.9, None), _result(1, 0.8, 0.04)], STAGES, tmp_path)
    cells = [c.strip() for c in line.split("|")[1:-1]]
    assert cells[5] == cells[6] == "-"


def test_the_kept_step_is_the_first_highest_in_loop_score(tmp_path):
    ab = _ablation()
    folder = tmp_path / "row22-seed0"
    folder.mkdir()
    (folder / "metrics.csv").write_text(
        "parallel_steps,eval_score\n250,\n2000,0.9\n2250,\n4000,0.95\n6000,0.95\n8000,0.7\n")
    assert ab.best_step(folder) == 4000
    assert ab.best_step(tmp_path / "row22-seed1") is None
    line = ab._table_row([_result(0, 0.9, 0.02)], STAGES, tmp_path)
    assert "(kept: 4,000)" in line
    # a run kept by its margin: the first highest eval_margin, not the score
    (folder / "metrics.csv").write_text("parallel_steps,eval_score,eval_margin\n"
                                        "2000,0.9,-0.01\n4000,0.95,-0.05\n6000,0.8,-0.01\n")
    (folder / "config.json").write_text('{"keep_by": "margin"}')
    assert ab.best_step(folder) == 2000


def test_side_by_side_refuses_more_seeds_than_cores():
    ab = _ablation()
    with pytest.raises(SystemExit, match="need as many cores"):
        ab._train_row(21, list(range((os.cpu_count() or 1) + 1)), side_by_side=True)
