"""train.py: options, bad input (exit status 2, one line, no traceback), a tiny run, --evaluate.

Most calls go through ``train.main(argv)`` in this process (its return value is the exit status);
``--help`` and the out-of-memory check run ``python train.py`` in a subprocess. The tiny training
run swaps the default preset for ``small_ddpg()`` so that it reuses the programs that
``test_training.py`` compiles (``small_config()``).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import (
    SMALL_CLI_ARGS,
    SMALL_DDPG_FLAG,
    compilation_cache_dir,
    read_metrics,
    small_config,
    small_ddpg,
    subprocess_env,
)

import jaxuam.training.cli as cli
import jaxuam.training.driver as driver
from jaxuam.airspace.stages import get_stage
from jaxuam.config import ACTION_SIZE
from jaxuam.runtime.runio import POLICY_FORMAT
from jaxuam.training import presets
from jaxuam.training.driver import TrainingDivergedError

TRAIN_PY = Path(__file__).resolve().parents[1] / "train.py"
RUN_FILES = tuple(f for f in driver.RUN_FILES if f != "reward_comparison.png")  # one reward
OBS_SIZE = 8


@pytest.fixture(autouse=True)
def _isolate(monkeypatch):
    """main() sets XLA_FLAGS for the jax it may import; put the variable back afterwards."""
    compilation_cache_dir()
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))


def run_main(capsys, *argv) -> tuple[int, str, str]:
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def run_script(*argv, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TRAIN_PY), *map(str, argv)], capture_output=True,
                          text=True, timeout=timeout, env=subprocess_env(), cwd=TRAIN_PY.parent)


def assert_bad_input(rc: int, err: str, *fragments: str) -> None:
    """Exit status 2 and exactly one line on stderr, ``train.py: error: ...``, no traceback."""
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2, err
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert lines[0].startswith("train.py: error: "), lines[0]
    for f in fragments:
        assert f in lines[0], (f, lines[0])


# ---------------------------------------------------------------------------- options --------

def test_help_lists_every_option():
    r = run_script("--help", timeout=60)
    assert r.returncode == 0, r.stderr
    options = [o for action in cli.parser()._actions for o in action.option_strings]
    expected = ["--help", "--stage", "--reward", "--preset", "--steps", "--envs", "--seeds",
                "--seed", "--updates-per-step", "--chunk-steps", "--eval-episodes", "--out",
                "--init-from", "--curriculum", "--resume", "--compare-rewards", "--evaluate",
                "--no-progress", "--overwrite", "--accept-long-run"]
    assert set(expected) <= set(options)
    for option in options:
        assert option in r.stdout, option
    text = " ".join(r.stdout.split())
    assert "(default: None)" not in text and "(default: False)" not in text
    assert text.count("(default: the stage's budget") == 1
    assert "free, ppz, dense, swarm, traffic" in text
    assert "first seed (default: 0)" in text  # a default of 0 is shown too


def test_config_from_args():
    parse = cli.parser().parse_args
    cfg = cli.config_from_args(parse([]), "free")
    assert cfg.steps == get_stage("free").train_steps and cfg.preset == "default"
    assert cfg.ddpg == presets.PRESETS["default"] and cfg.ddpg.updates_per_step == 2
    assert cfg.obs_layout == "radar" and cfg.ddpg.twin_critics and cfg.ddpg.n_step == 3
    assert cfg.learning_starts == 2000 and cfg.chunk_steps == 250 and cfg.n_envs == 64
    # The CLI's defaults are the dataclass's (declared once).
    assert cfg == cli.TrainConfig()
    paper = cli.config_from_args(parse(["--preset", "paper", "--steps", "100"]), "dense")
    assert paper.ddpg == presets.PRESETS["paper"] and paper.ddpg.updates_per_step == 1
    assert paper.steps == 100 and paper.chunk_steps == 100  # a chunk is never longer than the run
    assert cli.config_from_args(parse([]), "dense").steps == get_stage("dense").train_steps
    custom = cli.config_from_args(parse(["--updates-per-step", "2", "--seeds", "3", "--seed",
                                         "7", "--reward", "distance"]), "ppz")
    assert (custom.ddpg.updates_per_step, custom.seeds, custom.seed, custom.reward) == (
        2, 3, 7, "distance")


def test_each_preset_trains_with_its_own_reward_unless_told():
    parse = cli.parser().parse_args
    assert cli.config_from_args(parse([]), "free").reward == presets.PRESET_REWARDS["default"]
    assert presets.PRESET_REWARDS == {"paper": "dot", "default": "route"}
    assert cli.config_from_args(parse(["--preset", "paper"]), "free").reward == "dot"
    assert cli.config_from_args(parse(["--reward", "dot"]), "free").reward == "dot"
    assert cli.TrainConfig.for_stage("ppz", preset="paper").reward == "dot"
    # --compare-rewards trains the paper's two rewards: no routes carried for a lane of neither.
    compare = parse(["--compare-rewards"])
    assert cli.chosen_reward(compare) == "dot" == cli.config_from_args(compare, "free").reward
    assert cli.run_folders(compare)[0].name == "free-compare-seed0"


def test_compare_rewards_with_a_reward_is_refused(capsys):
    assert_bad_input(*run_main(capsys, "--compare-rewards", "--reward", "route")[::2],
                     "--reward has no effect with it")


def test_a_run_on_its_stage_budget_stops_at_the_stage_target():
    parse = cli.parser().parse_args
    assert cli.config_from_args(parse([]), "ppz").target == get_stage("ppz").target_success == 0.97
    assert cli.config_from_args(parse(["--steps", "500"]), "ppz").target is None  # a budget given
    assert cli.config_from_args(parse(["--eval-every", "0"]), "ppz").target is None  # nothing to hold
    assert cli.config_from_args(parse(["--target", "0.9"]), "ppz").target == 0.9
    assert cli.config_from_args(parse(["--steps", "500", "--target", "1"]), "ppz").target == 1.0
    assert cli.config_from_args(parse(["--target", "none"]), "ppz").target is None
    assert cli.config_from_args(parse([]), "generalist").target is None  # no target of its own
    assert "free 99.5%" in cli.parser().format_help()


@pytest.mark.parametrize("argv, fragment", [
    (["--target", "1.5"], "expected a success rate in [0, 1] or 'none'"),
    (["--target", "nan"], "expected a success rate"),
    (["--target", "0.9", "--eval-every", "0"], "--target needs the in-loop evaluation"),
    (["--keep-by", "margin", "--eval-every", "0"], "--keep-by needs the in-loop evaluation"),
    (["--eval-flights", "256", "--eval-every", "0"], "--eval-flights needs the in-loop"),
    (["--eval-flights", "-1"], "eval_flights must be an integer >= 0"),
    (["--keep-by", "luck"], "invalid choice: 'luck'"),
])
def test_bad_targets_are_refused(capsys, argv, fragment):
    if "needs" in fragment or "must be" in fragment:
        assert_bad_input(*run_main(capsys, *argv)[::2], fragment)
        return
    with pytest.raises(SystemExit) as exit_info:  # argparse's own refusal of the value
        cli.parser().parse_args(argv)
    assert exit_info.value.code == 2 and fragment in capsys.readouterr().err


@pytest.mark.parametrize("flag", ["--out", "--init-from", "--resume", "--evaluate", "--map"])
def test_an_empty_path_is_refused_not_read_as_the_default(capsys, flag):
    with pytest.raises(SystemExit) as exit_info:  # argparse's own refusal, before anything runs
        cli.parser().parse_args([flag, ""])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and f"argument {flag}: expected a path" in err


@pytest.mark.parametrize("argv, fragment", [
    (["--stage", "ppz", "--los-cost", "1"], "one UAV per airspace"),
    (["--stage", "traffic", "--conflict-cost", "1e308"], "conflict_cost must be a number in"),
    (["--preset", "paper", "--ddpg", "teacher_traffic=radar"], "needs a teacher"),
    (["--ddpg", "actor_freeze_steps=999999999", "--steps", "10"], "the actor would never move"),
])
def test_flags_that_cannot_apply_are_refused(capsys, argv, fragment):
    assert_bad_input(*run_main(capsys, *argv)[::2], fragment)


def test_ddpg_overrides_layout_and_evaluation_flags():
    parse = cli.parser().parse_args
    cfg = cli.config_from_args(parse(["--ddpg", "twin_critics=true,n_step=3,hidden=32x16,tau=0.5",
                                      "--obs-layout", "radar", "--eval-every", "0",
                                      "--eval-during", "7"]), "ppz")
    kept = cli.config_from_args(parse(["--eval-flights", "256", "--keep-by", "margin"]), "ppz")
    assert (kept.eval_flights, kept.keep_by) == (256, "margin")
    assert (cfg.ddpg.twin_critics, cfg.ddpg.n_step, cfg.ddpg.hidden, cfg.ddpg.tau) == (
        True, 3, (32, 16), 0.5)
    assert (cfg.obs_layout, cfg.eval_every, cfg.eval_during) == ("radar", 0, 7)
    assert cli.config_from_args(parse(["--preset", "paper"]), "ppz").obs_layout == "paper"
    assert cli.config_from_args(parse(["--stage", "generalist"]), "generalist").steps == (
        get_stage("generalist").train_steps)


@pytest.mark.parametrize(("value", "fragment"), [
    ("twin=true", "KEY one of"), ("n_step", "KEY=VALUE"), ("n_step=three", "cannot read"),
    ("obs_norm=maybe", "cannot read"), ("n_step=0", "n_step must be an integer >= 1"),
    ("bc_weight=1,bc_weight=2", "--ddpg bc_weight is given twice"),
    ("solo_share=0.5", "has one kind (train a mixture of both)"),
    ("solo_share=1", "solo_share must be in [0, 1)"),
])
def test_bad_ddpg_overrides_are_refused(capsys, value, fragment):
    rc, _, err = run_main(capsys, "--ddpg", value)
    assert_bad_input(rc, err, fragment)


def test_bad_evaluation_and_time_flags_are_refused(capsys):
    assert_bad_input(*run_main(capsys, "--eval-every", "-1")[::2], "--eval-every must be >= 0")
    assert_bad_input(*run_main(capsys, "--max-minutes", "0")[::2], "--max-minutes must be > 0")
    assert_bad_input(*run_main(capsys, "--evaluate", "x", "--stage", "generalist")[::2],
                     "not the mixture")


def test_small_cli_args_describe_small_config(monkeypatch):
    monkeypatch.setitem(presets.PRESETS, "default", small_ddpg())
    args = cli.parser().parse_args([*SMALL_CLI_ARGS, "--steps", "400"])
    assert cli.config_from_args(args, "free") == small_config(steps=400)


def test_the_small_ddpg_flag_describes_small_config_with_the_real_preset():
    args = cli.parser().parse_args([*SMALL_CLI_ARGS, "--steps", "600", "--ddpg", SMALL_DDPG_FLAG])
    assert cli.config_from_args(args, "free") == small_config()


# -------------------------------------------------------------------------- bad input --------

def test_unknown_stage(capsys):
    assert_bad_input(*run_main(capsys, "--stage", "moon")[::2], "unknown stage 'moon'")


@pytest.mark.parametrize("argv", [["--stage", "crossing"],
                                  ["--curriculum", "ppz,crossing"]])
def test_evaluation_only_stage_cannot_be_trained(capsys, tmp_path, argv):
    rc, _, err = run_main(capsys, *argv, "--out", tmp_path / "run")
    assert_bad_input(rc, err, "cannot train on stage")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("flag", ["--envs", "--seeds", "--chunk-steps", "--eval-episodes", "--steps",
                                  "--updates-per-step"])
def test_counts_below_one(capsys, flag):
    rc, _, err = run_main(capsys, flag, "0")
    assert_bad_input(rc, err, f"{flag} must be >= 1")


def test_exclusive_modes(capsys, tmp_path):
    rc, _, err = run_main(capsys, "--evaluate", tmp_path, "--resume", tmp_path)
    assert_bad_input(rc, err, "cannot be combined")
    rc, _, err = run_main(capsys, "--curriculum", "ppz,dense", "--compare-rewards")
    assert_bad_input(rc, err, "--compare-rewards")
    rc, _, err = run_main(capsys, "--evaluate", tmp_path, "--init-from", tmp_path)
    assert_bad_input(rc, err, "--init-from has no effect with --evaluate")
    rc, _, err = run_main(capsys, "--resume", tmp_path, "--compare-rewards")
    assert_bad_input(rc, err, "--compare-rewards has no effect with --resume")


def test_flags_a_resumed_run_would_not_use_are_refused(capsys, tmp_path):
    run = _resumable_folder(tmp_path / "run", None)
    rc, _, err = run_main(capsys, "--resume", run, "--steps", 250, "--envs", 8, "--reward",
                          "distance", "--preset", "paper")
    assert_bad_input(rc, err, "--reward, --preset, --steps, --envs: --resume continues",
                     "with the settings it was started with")
    # A flag given at its default value would be dropped as silently.
    rc, _, err = run_main(capsys, "--resume", run, "--seed", 0)
    assert_bad_input(rc, err, "--seed: --resume continues")


def test_a_resumed_run_applies_this_calls_time_limit_and_checkpoints(capsys, tmp_path,
                                                                     monkeypatch):
    run = _resumable_folder(tmp_path / "run", None)
    got = {}

    def train(config, out, **kw):
        got.update(kw, checkpoint_every_s=config.checkpoint_every_s, steps=config.steps)
        return {"lanes": []}

    monkeypatch.setattr(driver, "train", train)
    rc, _, err = run_main(capsys, "--resume", run, "--max-minutes", 2, "--checkpoint-every-s", 5,
                          "--no-progress")
    assert rc == 0, err
    assert got["max_train_s"] == 120 and got["checkpoint_every_s"] == 5.0
    assert got["resume"] and got["steps"] == small_config().steps


@pytest.mark.parametrize("argv, fragment", [
    (["--obs-layout", "route"], "--obs-layout: --evaluate trains nothing"),
    (["--steps", "100", "--max-minutes", "1"], "--steps, --max-minutes: --evaluate trains"),
])
def test_training_flags_with_evaluate_are_refused(capsys, tmp_path, argv, fragment):
    from jaxuam.runtime.runio import PRETRAINED_DIR

    rc, _, err = run_main(capsys, "--evaluate", PRETRAINED_DIR, *argv, "--out", tmp_path / "e")
    assert_bad_input(rc, err, fragment, "its own observation layout")
    assert not (tmp_path / "e").exists()


def test_uavs_without_a_map_and_a_map_with_a_curriculum_are_refused(capsys, tmp_path):
    rc, _, err = run_main(capsys, "--uavs", 0, "--out", tmp_path / "a")
    assert_bad_input(rc, err, "--uavs sets the UAVs per airspace of --map")
    city = Path(__file__).resolve().parents[1] / "examples" / "city.geojson"
    rc, _, err = run_main(capsys, "--map", city, "--curriculum", "free,ppz", "--out", tmp_path / "b")
    assert_bad_input(rc, err, "--curriculum and --map")
    assert list(tmp_path.iterdir()) == []
    from jaxuam.airspace.stages import STAGE_REGISTRY

    assert "map-city-10" not in STAGE_REGISTRY  # refused before the map's stage is registered


def test_an_evaluation_says_what_its_mean_return_sums(monkeypatch):
    from jaxuam.evaluation.tally import OUTCOME_METRICS
    from jaxuam.runtime.runio import PRETRAINED_DIR, load_policy_dir
    from jaxuam.training import evaluate

    row = {m.key: {"count": 1 if m.key == "success" else 0} for m in OUTCOME_METRICS}
    row.update(uav_flights=1, mean_return=10.0)
    row["success"].update(ci95=[0.0, 1.0], deff=1.0)
    monkeypatch.setattr(evaluate, "fly_policy", lambda *args: row)
    net = load_policy_dir(PRETRAINED_DIR).net
    route = evaluate.evaluate(None, net, "free", 1, reward="route")
    assert route["reward"] == "route" and "without the progress along the planner's route" in (
        route["mean_return_of"])
    assert evaluate.evaluate(None, net, "free", 1, reward="dot")["mean_return_of"] == (
        "the dot reward, as the environment pays it in training")


@pytest.mark.parametrize("mode", ["--resume", "--evaluate", "--init-from"])
def test_missing_run_folder(capsys, tmp_path, mode):
    rc, _, err = run_main(capsys, mode, tmp_path / "no-such-run", "--out", tmp_path / "out")
    assert_bad_input(rc, err, str(tmp_path / "no-such-run"))


def _resumable_folder(path: Path, checkpoint: bytes | None) -> Path:
    path.mkdir()
    (path / "config.json").write_text(json.dumps({"train": small_config().to_json(),
                                                   "rewards": ["dot"]}))
    if checkpoint is not None:
        (path / "checkpoint.msgpack").write_bytes(checkpoint)
    return path


def test_resume_with_a_corrupt_checkpoint(capsys, tmp_path):
    run = _resumable_folder(tmp_path / "run", b"\x92\xc4\x03abc this is not a checkpoint")
    rc, _, err = run_main(capsys, "--resume", run, "--no-progress")
    assert_bad_input(rc, err, "checkpoint.msgpack", "corrupt")


def test_resume_without_checkpoint_or_with_a_foreign_config(capsys, tmp_path):
    rc, _, err = run_main(capsys, "--resume", _resumable_folder(tmp_path / "a", None), "--no-progress")
    assert_bad_input(rc, err, "no checkpoint")
    other = tmp_path / "b"
    other.mkdir()
    (other / "config.json").write_text(json.dumps({"something": 1}))
    rc, _, err = run_main(capsys, "--resume", other)
    assert_bad_input(rc, err, "not a jaxuam training config")
    (other / "config.json").write_text("{ broken")
    rc, _, err = run_main(capsys, "--resume", other)
    assert_bad_input(rc, err, "config.json")


def test_evaluate_a_policy_of_another_observation_size(capsys, tmp_path):
    (tmp_path / "policy.json").write_text(json.dumps({
        "format": POLICY_FORMAT, "obs_layout": "paper", "obs_size": OBS_SIZE + 2,
        "action_size": ACTION_SIZE, "hidden": [16, 16]}))
    rc, _, err = run_main(capsys, "--evaluate", tmp_path, "--stage", "crossing")
    assert_bad_input(rc, err, f"observations of size {OBS_SIZE + 2}", f"this simulator has {OBS_SIZE}")
    (tmp_path / "policy.json").write_text(json.dumps({
        "format": POLICY_FORMAT, "obs_layout": "lidar-64", "obs_size": 64,
        "action_size": ACTION_SIZE, "hidden": [16, 16]}))
    rc, _, err = run_main(capsys, "--evaluate", tmp_path, "--stage", "crossing")
    assert_bad_input(rc, err, "observation layout 'lidar-64'", "does not have")


def test_evaluate_a_folder_without_policy(capsys, tmp_path):
    rc, _, err = run_main(capsys, "--evaluate", tmp_path)
    assert_bad_input(rc, err, "policy.json")


def test_output_folder_that_cannot_be_written(capsys, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    rc, _, err = run_main(capsys, "--stage", "free", "--out", blocker / "run", "--no-progress")
    assert_bad_input(rc, err, "cannot write to output folder")


def test_buffer_that_would_not_fit_in_memory(tmp_path):
    # A subprocess: were the check missing, this would try to allocate 800 GB.
    out = tmp_path / "big"
    r = run_script("--preset", "paper", "--seeds", "1000", "--out", out, "--no-progress",
                   timeout=120)
    assert_bad_input(r.returncode, r.stderr, "replay buffers need", "1000 x 10,000,000")
    assert not out.exists()


@pytest.mark.parametrize("argv, fragments", [
    (["--envs", "1000000"], ("would run for about", "--accept-long-run")),
    (["--seeds", "1000"], ("1000",)),  # the buffers or the time, whichever the machine hits
    (["--seed", str(2**70)], ("--seed must be in [0, 2147483647]",)),
    (["--seed", "-1"], ("--seed must be in",)),
    (["--seeds", "3", "--seed", str(2**31 - 2)], ("--seed must be in [0, 2147483645]",)),
])
def test_sizes_and_seeds_that_cannot_run_are_refused_at_once(capsys, tmp_path, argv, fragments):
    rc, _, err = run_main(capsys, *argv, "--out", tmp_path / "run")
    assert_bad_input(rc, err, *fragments)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("field, value, fragment", [
    ("n_envs", -5, "n_envs must be an integer >= 1, got -5"),
    ("steps", "abc", "steps must be an integer >= 1, got 'abc'"),
    ("stage", "moon", "stage must be one of"),
])
def test_resume_of_a_config_with_bad_values(capsys, tmp_path, field, value, fragment):
    run = tmp_path / "run"
    run.mkdir()
    cfg = small_config().to_json()
    cfg[field] = value
    (run / "config.json").write_text(json.dumps({"train": cfg, "rewards": ["dot"]}))
    rc, _, err = run_main(capsys, "--resume", run, "--no-progress")
    assert_bad_input(rc, err, "config.json", fragment)


# ------------------------------------------------------------------------- real runs ---------

@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """``train.py`` on the free stage: 2 chunks of 200 steps, 2 seeds x 8 airspaces."""
    run = tmp_path_factory.mktemp("cli") / "run"
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(presets.PRESETS, "default", small_ddpg())
        mp.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))
        compilation_cache_dir()
        rc = cli.main([*SMALL_CLI_ARGS, "--steps", "400", "--out", str(run)])
    return rc, run


def test_out_over_a_finished_run_is_refused_unless_overwrite(tiny_run, capsys):
    rc, run = tiny_run
    assert rc == 0
    rows = read_metrics(run / "metrics.csv")
    rc, _, err = run_main(capsys, *SMALL_CLI_ARGS, "--steps", "200", "--out", run)
    assert_bad_input(rc, err, "already holds a run", "--overwrite", "--resume")
    assert read_metrics(run / "metrics.csv") == rows


def test_tiny_training_run_writes_the_run_folder(tiny_run):
    rc, run = tiny_run
    assert rc == 0
    for name in RUN_FILES:
        assert (run / name).is_file(), name
    saved = json.loads((run / "config.json").read_text())
    assert cli.TrainConfig.from_json(saved["train"]) == small_config(steps=400)
    rows = read_metrics(run / "metrics.csv")
    assert [(r["chunk"], r["lane"]) for r in rows] == [("1", "0"), ("1", "1"), ("2", "0"), ("2", "1")]
    ev = json.loads((run / "eval.json").read_text())
    assert len(ev["lanes"]) == 2 and all(lane["uav_flights"] == 64 for lane in ev["lanes"])
    assert ev["memory"]["peak_rss_bytes"] > 0 and ev["memory"]["estimated_bytes"] > 0
    assert json.loads((run / "policy.json").read_text())["format"] == POLICY_FORMAT


def test_evaluate_the_tiny_run_on_crossing(tiny_run, capsys, tmp_path):
    rc, run = tiny_run
    assert rc == 0
    before = sorted(p.name for p in run.iterdir())
    rc, _, err = run_main(capsys, "--evaluate", run, "--stage", "crossing", "--eval-episodes", 20,
                          "--out", run)
    assert_bad_input(rc, err, "the policy's own folder")
    dest = tmp_path / "eval"
    rc, out, err = run_main(capsys, "--evaluate", run, "--stage", "crossing", "--eval-episodes", 20,
                            "--out", dest)
    assert rc == 0, err
    assert "Traceback" not in err
    assert "on crossing: success" in out
    assert sorted(p.name for p in run.iterdir()) == before  # nothing written into the policy's run
    assert sorted(p.name for p in dest.iterdir()) == ["eval_crossing.json"]
    result = json.loads((dest / "eval_crossing.json").read_text())
    assert result["stage"] == "crossing" and result["episodes"] == 20
    assert result["uav_flights"] == 20 and sum(result["counts"].values()) == 20


@pytest.mark.parametrize("error, status, text", [
    (TrainingDivergedError("a loss became NaN or infinite in chunk 2; training stopped"), 3,
     "train.py: a loss became NaN or infinite in chunk 2"),
    (KeyboardInterrupt(), 130, "train.py: interrupted; nothing was written"),
])
def test_diverged_or_interrupted_training_exit_status(capsys, tmp_path, monkeypatch, error, status,
                                                      text):
    def stopped(*_args, **_kwargs):
        raise error

    monkeypatch.setattr(driver, "train", stopped)
    rc, _, err = run_main(capsys, "--stage", "free", "--out", tmp_path / "run", "--no-progress")
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == status and "Traceback" not in err
    assert len(lines) == 1 and lines[0].startswith(text), lines


def test_a_transfer_source_that_cannot_be_used_is_refused_before_the_folder(tiny_run, capsys,
                                                                          tmp_path):
    rc, run = tiny_run
    assert rc == 0
    out = tmp_path / "next"
    # The tiny run has (16, 16) networks, the default preset (64, 64).
    rc, _, err = run_main(capsys, "--stage", "ppz", "--init-from", run, "--out", out)
    assert_bad_input(rc, err, "cannot transfer")
    assert not out.exists()


def test_an_evaluation_too_big_to_fit_is_refused(capsys, tmp_path):
    from jaxuam.runtime.runio import PRETRAINED_DIR

    rc, _, err = run_main(capsys, "--evaluate", PRETRAINED_DIR, "--stage", "swarm",
                          "--eval-episodes", 10**9, "--out", tmp_path / "eval")
    assert_bad_input(rc, err, "evaluating 1,000,000,000 episodes needs about")
    assert not (tmp_path / "eval").exists()


def test_compare_rewards_lanes_share_the_seeds(capsys):
    args = cli.parser().parse_args(["--compare-rewards", "--seeds", "2", "--seed", str(2**31 - 2)])
    cli.check_args(args)  # seeds 2**31 - 2 and 2**31 - 1, for both rewards: allowed


# ------------------------------------------------ interruptions and refusals on disk ---------

def _listing(folder: Path) -> dict:
    """Every file below ``folder`` with its size and modification time."""
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _interrupt(monkeypatch, name: str) -> None:
    def stopped(*_args, **_kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(driver, name, stopped)


def _small_main(capsys, monkeypatch, *argv) -> tuple[int, str, str]:
    monkeypatch.setitem(presets.PRESETS, "default", small_ddpg())
    return run_main(capsys, *SMALL_CLI_ARGS, *argv)


def test_ctrl_c_before_the_first_checkpoint_says_nothing_can_be_resumed(capsys, monkeypatch,
                                                                      tmp_path):
    out = tmp_path / "run"
    _interrupt(monkeypatch, "run_chunks")
    rc, _, err = _small_main(capsys, monkeypatch, "--steps", "400", "--out", out)
    line = err.strip().splitlines()[-1]
    assert rc == 130 and "Traceback" not in err
    assert line == ("train.py: interrupted; no checkpoint had been written yet (the first is "
                    "written after the first chunk), so there is nothing to resume: nothing was "
                    f"written to {out}")
    assert not out.exists()  # as the message says: no INCOMPLETE, no config.json


def test_ctrl_c_after_a_checkpoint_says_what_resume_does_and_it_does(tiny_run, capsys, monkeypatch,
                                                                   tmp_path):
    rc, run = tiny_run
    assert rc == 0
    out = tmp_path / "run"
    _interrupt(monkeypatch, "finish")  # every chunk checkpointed; stopped in the final evaluation
    rc, _, err = _small_main(capsys, monkeypatch, "--steps", "400", "--out", out)
    assert rc == 130
    assert err.strip().splitlines()[-1] == (
        f"train.py: interrupted; {out} is marked INCOMPLETE and keeps its checkpoint after chunk "
        f"2/2: --resume {out} runs the final evaluation")
    monkeypatch.undo()
    rc, _, err = run_main(capsys, "--resume", out, "--no-progress")
    assert rc == 0, err
    assert not (out / "INCOMPLETE").exists()
    assert json.loads((out / "eval.json").read_text())["lanes"] == json.loads(
        (run / "eval.json").read_text())["lanes"]


def test_overwrite_clears_every_file_of_the_old_run(tiny_run, capsys, monkeypatch, tmp_path):
    rc, run = tiny_run
    assert rc == 0
    out = tmp_path / "run"
    shutil.copytree(run, out)
    _interrupt(monkeypatch, "run_chunks")
    rc, _, err = _small_main(capsys, monkeypatch, "--steps", "400", "--seed", "1", "--overwrite",
                             "--out", out)
    assert rc == 130
    assert err.strip().endswith(f"nothing was written to {out} (--overwrite had removed the run it "
                                "held)")
    assert _listing(out) == {}  # last/policy.* of the old run are gone too


@pytest.mark.parametrize("damage", ["truncated", "empty", "missing"])
def test_resume_of_a_finished_run_with_a_damaged_checkpoint_changes_nothing(tiny_run, capsys,
                                                                           tmp_path, damage):
    rc, run = tiny_run
    assert rc == 0
    out = tmp_path / "run"
    shutil.copytree(run, out)
    ckpt = out / "checkpoint.msgpack"
    if damage == "missing":  # with its release checkpoint too (without, that one is resumed)
        ckpt.unlink()
        (out / "release.msgpack").unlink()
    else:
        ckpt.write_bytes(ckpt.read_bytes()[: ckpt.stat().st_size // 2] if damage == "truncated"
                         else b"")
    before = _listing(out)
    rc, _, err = run_main(capsys, "--resume", out, "--no-progress")
    assert_bad_input(rc, err, "checkpoint.msgpack")
    assert _listing(out) == before  # no INCOMPLETE beside the finished eval.json


def test_resume_of_a_finished_run_is_refused(tiny_run, capsys):
    rc, run = tiny_run
    assert rc == 0
    before = _listing(run)
    rc, _, err = run_main(capsys, "--resume", run, "--no-progress")
    assert_bad_input(rc, err, "is a finished run", "nothing to resume", f"--init-from {run}")
    assert _listing(run) == before


def test_init_from_a_truncated_checkpoint_leaves_no_new_folder(tiny_run, capsys, monkeypatch,
                                                               tmp_path):
    rc, run = tiny_run
    assert rc == 0
    src = tmp_path / "src"
    shutil.copytree(run, src)
    ckpt = src / "checkpoint.msgpack"
    ckpt.write_bytes(ckpt.read_bytes()[:1000])
    out = tmp_path / "next"
    rc, _, err = _small_main(capsys, monkeypatch, "--init-from", src, "--out", out)
    assert_bad_input(rc, err, "checkpoint", "corrupt")
    assert not out.exists()


def test_ctrl_c_during_an_evaluation_leaves_no_folder(capsys, monkeypatch, tmp_path):
    from jaxuam.runtime.runio import PRETRAINED_DIR
    from jaxuam.training import evaluate

    def stopped(*_args, **_kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(evaluate, "evaluate", stopped)
    out = tmp_path / "eval"
    rc, _, err = run_main(capsys, "--evaluate", PRETRAINED_DIR, "--stage", "free", "--out", out)
    assert rc == 130
    assert err.strip().splitlines()[-1] == f"train.py: interrupted; nothing was written to {out}"
    assert not out.exists()


@pytest.mark.parametrize("changes", [{"hidden": [-1, 128]}, {"hidden": [0]},
                                     {"encoder_features": 0}])
def test_evaluate_a_policy_whose_network_cannot_be_built(capsys, tmp_path, changes):
    from jaxuam.runtime.runio import PRETRAINED_DIR

    run = tmp_path / "run"
    shutil.copytree(PRETRAINED_DIR, run)
    meta = json.loads((run / "policy.json").read_text())
    (run / "policy.json").write_text(json.dumps({**meta, **changes}))
    rc, _, err = run_main(capsys, "--evaluate", run, "--stage", "free", "--out", tmp_path / "e")
    assert_bad_input(rc, err, "policy.json does not describe a network")
    assert not (tmp_path / "e").exists()


def test_installed_commands_use_their_own_names(monkeypatch):
    from jaxuam.runtime import cli as shared

    monkeypatch.setattr(sys, "argv", ["/venv/bin/jaxuam-train"])
    assert shared.prog_name("train.py") == "jaxuam-train"
    monkeypatch.setattr(sys, "argv", ["train.py"])
    assert shared.prog_name("train.py") == "train.py"


def test_input_is_checked_before_joining_other_processes(capsys):
    # Were --steps checked after joining, this would wait for a second process that never comes.
    cluster = ["--coordinator", "localhost:1", "--num-processes", "2", "--process-id", "0"]
    assert_bad_input(*run_main(capsys, "--steps", "0", *cluster)[::2], "--steps must be >= 1")
    assert_bad_input(*run_main(capsys, "--stage", "moon", *cluster)[::2], "unknown stage")
    assert_bad_input(*run_main(capsys, "--num-processes", "0", "--process-id", "0",
                               "--coordinator", "localhost:1")[::2],
                     "--num-processes must be >= 1, got 0")


def test_init_from_a_policy_folder_starts_from_its_actor(capsys, tmp_path):
    """No update before ``learning_starts``: the run's last actor is the shipped one, unchanged."""
    from jaxuam.runtime.runio import PRETRAINED_DIR, load_policy_dir

    out = tmp_path / "tuned"
    rc, out_text, err = run_main(capsys, "--stage", "free", "--init-from", PRETRAINED_DIR,
                                 "--steps", "50", "--chunk-steps", "50", "--envs", "2",
                                 "--eval-every", "0", "--eval-episodes", "20", "--target", "none",
                                 "--out", out, "--no-progress")
    assert rc == 0, err
    assert "starting from the policy (fresh critics)" in out_text
    shipped, last = load_policy_dir(PRETRAINED_DIR), load_policy_dir(out / "last")
    for a, b in zip(jax.tree_util.tree_leaves(shipped.params),
                    jax.tree_util.tree_leaves(last.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_init_from_a_policy_of_another_network_is_refused(capsys, tmp_path):
    from jaxuam.runtime.runio import PRETRAINED_DIR

    out = tmp_path / "next"
    rc, _, err = run_main(capsys, "--stage", "free", "--init-from", PRETRAINED_DIR,
                          "--ddpg", "encoder_features=16", "--out", out)
    assert_bad_input(rc, err, "cannot transfer")
    assert not out.exists()
    rc, _, err = run_main(capsys, "--stage", "free", "--init-from", tmp_path, "--out", out)
    assert_bad_input(rc, err, "no trained run there", "no policy")


def test_a_run_carried_by_its_release_checkpoint_resumes_from_that_state(capsys, monkeypatch,
                                                                        tmp_path):
    """The small checkpoint alone (as committed and cloned elsewhere) continues the same learner."""
    from jaxuam.training.release import KEPT, RELEASE_FILE, load_release

    out = tmp_path / "run"
    rc, _, err = _small_main(capsys, monkeypatch, "--steps", "400", "--max-minutes", "1e-6",
                             "--out", out)  # stops after chunk 1 of 2
    assert rc == 0, err
    assert (out / RELEASE_FILE).stat().st_size < (out / "checkpoint.msgpack").stat().st_size / 10
    moved = tmp_path / "moved"
    shutil.copytree(out, moved, ignore=shutil.ignore_patterns("checkpoint.msgpack"))
    seen = {}
    real = driver.run_chunks

    def spy(s, config, ts, history, start_chunk, *args, **kwargs):
        seen.update(ts=jax.device_get(ts), start=start_chunk)
        return real(s, config, ts, history, start_chunk, *args, **kwargs)

    monkeypatch.setattr(driver, "run_chunks", spy)
    rc, printed, err = run_main(capsys, "--resume", moved, "--no-progress")
    assert rc == 0, err
    assert f"from {RELEASE_FILE}: the learner as it was" in printed + err
    saved, meta = load_release(out / RELEASE_FILE, seen["ts"])
    assert seen["start"] == meta["chunks_done"] == 1
    for name in KEPT:
        assert all(np.array_equal(a, b) for a, b in zip(
            jax.tree_util.tree_leaves(saved[name]),
            jax.tree_util.tree_leaves(getattr(seen["ts"], name)), strict=True)), name
    assert np.all(np.asarray(seen["ts"].env_steps) == 200)
    assert np.all(np.asarray(seen["ts"].buffer.size) == 0)  # refilled by flying the policy
    first = read_metrics(out / "metrics.csv")
    rows = read_metrics(moved / "metrics.csv")
    assert rows[:len(first)] == first and len(rows) == 2 * len(first)
    assert (moved / "eval.json").is_file() and not (moved / "INCOMPLETE").exists()
