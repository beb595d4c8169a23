"""Ablation at equal wall-clock: each row trains for the same seconds, then its best policy flies.

    python benchmarks/ablation.py --budget-s 600 --stage generalist --rows 10-20 --seeds 0,1

Rows (``ROWS``): the paper's observation against the radar; vanilla DDPG against each addition
alone and all together; the progress reward against Eq. 7; the staged transfer against the
mixture; and (rows 10-20) the recipe shipped before them (Eq. 7) against the route reward and
the planner as a teacher, each way and all together, all together on the ``pilot`` mixture, and
the route reward with cloning, Q-filtered or not, and on the ``pilot`` mixture; rows 21-24
fine-tune the generalist pilot (``releases/generalist``, shipped before issue 43) on the
``separation`` mixture alone, with the separation cost, with the radar-view teacher and with
both; rows 25-27 with the cost and the teacher only where the radar shows no UAV, with plain
cloning, and with half of every batch from the single-UAV
airspaces. Every (row, seed)
trains in its own process, from its seed, with the default preset changed as the row says, for
``--budget-s`` seconds of wall-clock (compilation included), keeping the best policy of its
in-loop evaluation; then that policy flies ``--episodes`` greedy airspaces of every evaluation
stage (seed 10 000, the same episodes for every row). A finished (row, seed) leaves
``rowN-seedS.json`` under ``--out`` and is not run again (delete it to redo it).
``--side-by-side`` trains a row's seeds at once, each pinned to a core of its own, so every row
shares the machine the same way (and a 2-core machine trains two seeds in the time of one).
Prints one markdown table: per row the parallel steps each seed got (and the step of the policy
it kept, that of its first highest in-loop score: a fine-tuning row whose actor never beat its
start keeps the start's policy), per stage the mean success over the seeds with every seed's in
brackets, the same for the UAV-UAV collision rate of the stages with traffic, and the time
efficiency of the arrivals (mean over stages and seeds; a stage without arrivals has none).
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from jaxuam.airspace.stages import make_stage
from jaxuam.runtime.folder import OutputFolder
from jaxuam.training.config import TrainConfig
from jaxuam.training.driver import (
    RUN_FILES,
    SilentProgress,
    lane_policies,
    policy_net,
    read_transfer_source,
    run_chunks,
    setup,
    start,
)
from jaxuam.training.evaluate import evaluate
from jaxuam.training.mixture import mixture_of
from jaxuam.training.presets import PRESETS
from jaxuam.training.stopping import StopRule

BASE_DDPG = {"bc_weight": 0.0}
"""The rows' learner is the default preset without the planner as teacher (as the rows were
measured before the preset cloned the planner's labels); a row turns the teacher on itself."""

VANILLA = {"obs_norm": False, "critic_layernorm": False, "twin_critics": False,
           "target_noise": 0.0, "policy_delay": 1, "n_step": 1}
"""The learner switches off: DDPG as the paper has it (with the default preset's other numbers)."""

TEACHER_ALL = {"bc_weight": 0.5, "critic_warmup_steps": 2_000, "roll_in_steps": 100,
               "teacher_share": 0.25}
"""Every way of the planner as teacher at once (``training.teacher``)."""

GENERALIST_DIR = Path(__file__).resolve().parent.parent / "releases" / "generalist"
"""The pilot shipped before issue 43 (the radar generalist), where rows 21-27 start from."""

FINE_TUNE = {"obs_layout": "radar", "reward": "route", "stage": "separation",
             "init_from": str(GENERALIST_DIR)}
"""Rows 21-27 start from the generalist pilot (its actor; fresh critics) on the separation mixture."""

FROZEN = {"actor_freeze_steps": 4_000, "lr_actor": 3e-4, "anchor_weight": 0.3}
"""The fine-tuning rows' actor stands still while the fresh critics learn its returns, then moves
held near the generalist pilot (without the anchor it collapsed within 2,000 steps; at weight 1 it
hardly moved, at 0.3 it moved without collapsing: ``docs/training.md``, "Why the anchor")."""

SEPARATION_COST = {"los_cost": 1.0, "conflict_cost": 0.3}
"""The separation cost of ``training.separation_cost``, reward units per step."""

RADAR_TEACHER = {"bc_weight": 0.25, "bc_floor": 0.25, "bc_q_filter": True,
                 "teacher_traffic": "radar"}
"""The teacher at the pilot's information, cloned where its critic rates it higher, never fading."""

SOLO_HALF = {"solo_share": 0.5}
"""Half of every batch from the single-UAV airspaces' own replay (``training.solo_replay``):
drawn uniformly they are 6% of the separation mixture's transitions."""

ROWS = {
    "paper obs, default learner": ({"obs_layout": "paper"}, {}),
    "radar, default learner": ({"obs_layout": "radar"}, {}),
    "radar, vanilla DDPG": ({"obs_layout": "radar"}, VANILLA),
    "radar, + obs norm": ({"obs_layout": "radar"}, {**VANILLA, "obs_norm": True}),
    "radar, + critic LayerNorm": ({"obs_layout": "radar"}, {**VANILLA, "critic_layernorm": True}),
    "radar, + TD3 (twin, smoothing, delay)": (
        {"obs_layout": "radar"},
        {**VANILLA, "twin_critics": True, "target_noise": 0.2, "policy_delay": 2}),
    "radar, + 3-step returns": ({"obs_layout": "radar"}, {**VANILLA, "n_step": 3}),
    "radar, default learner, progress reward": ({"obs_layout": "radar", "reward": "progress"}, {}),
    "radar, default learner, staged ppz -> dense -> traffic": ({"obs_layout": "radar"}, {}),
    "shipped recipe (radar, default learner, Eq. 7)": ({"obs_layout": "radar"}, {}),
    "+ route reward": ({"obs_layout": "radar", "reward": "route"}, {}),
    "+ teacher: cloning its labels (DAgger)": ({"obs_layout": "radar"}, {"bc_weight": 0.5}),
    "+ teacher: roll-in": ({"obs_layout": "radar"}, {"roll_in_steps": 100}),
    "+ teacher: its airspaces in every batch": ({"obs_layout": "radar"}, {"teacher_share": 0.25}),
    "+ teacher: cloning, critic warm-up": (
        {"obs_layout": "radar"}, {"bc_weight": 0.5, "critic_warmup_steps": 2_000}),
    "all: route reward + every teacher way": (
        {"obs_layout": "radar", "reward": "route"}, TEACHER_ALL),
    "all, on the pilot mixture (traffic denser than the sweep)": (
        {"obs_layout": "radar", "reward": "route", "stage": "pilot"}, TEACHER_ALL),
    "+ route reward, + teacher: Q-filtered cloning": (
        {"obs_layout": "radar", "reward": "route"}, {"bc_weight": 0.5, "bc_q_filter": True}),
    "+ route reward, + teacher: cloning": (
        {"obs_layout": "radar", "reward": "route"}, {"bc_weight": 0.5}),
    "+ route reward, + teacher: cloning, on the pilot mixture": (
        {"obs_layout": "radar", "reward": "route", "stage": "pilot"}, {"bc_weight": 0.5}),
    "fine-tune the generalist pilot on the separation mixture (route reward, anchored)": (
        FINE_TUNE, FROZEN),
    "fine-tune + separation cost (LoS 1, conflict 0.3)": ({**FINE_TUNE, **SEPARATION_COST}, FROZEN),
    "fine-tune + radar-view teacher, Q-filtered cloning at a floor of 0.25": (
        FINE_TUNE, {**FROZEN, **RADAR_TEACHER}),
    "fine-tune + separation cost + radar-view teacher (the release recipe)": (
        {**FINE_TUNE, **SEPARATION_COST}, {**FROZEN, **RADAR_TEACHER}),
    "fine-tune + separation cost + teacher cloned only where the radar shows no UAV": (
        {**FINE_TUNE, **SEPARATION_COST}, {**FROZEN, **RADAR_TEACHER, "teacher_where": "alone"}),
    "fine-tune + separation cost + radar-view teacher, plain cloning (no Q-filter)": (
        {**FINE_TUNE, **SEPARATION_COST}, {**FROZEN, **RADAR_TEACHER, "bc_q_filter": False}),
    "fine-tune + separation cost + half of every batch from the single-UAV airspaces": (
        {**FINE_TUNE, **SEPARATION_COST}, {**FROZEN, **SOLO_HALF}),
}
"""Row name -> (TrainConfig changes, DDPGConfig changes) on top of the default preset with Eq. 7
and ``BASE_DDPG`` (rows name the route reward and the teacher where they use them). A "staged"
row trains ``STAGED`` one after the other (each from the last: the paper's transfer learning),
a third of the budget each, instead of ``--stage``. ``init_from`` starts a row from a policy or
run folder (rows 21-27: the generalist pilot, ``docs/training.md``, "A pilot that keeps its
separation"; rows 25-26 split the teaching by situation, row 27 the replay, issue 43)."""

STAGED = ("ppz", "dense", "traffic")


def train_for(config: TrainConfig, budget_s: float, out: Path,
              init_from: Path | None = None) -> tuple[dict, float, int]:
    """Train ``config`` for ``budget_s`` seconds; (best policy, seconds used, parallel steps)."""
    OutputFolder(out, RUN_FILES).claim(overwrite=True)
    s = setup(config, [config.reward])
    t0 = time.perf_counter()
    source = None if init_from is None else (init_from, read_transfer_source(init_from, config))
    ts, history, done = start(config, s, out, None, source, [config.reward], lambda *_: None)
    ts, _ = run_chunks(s, config, ts, history, done, out, SilentProgress(),
                       stop=StopRule(max_train_s=budget_s, started=t0))
    return lane_policies(s, ts)[0]["best"], time.perf_counter() - t0, len(history) * config.chunk_steps


def _parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget-s", type=float, default=600.0)
    p.add_argument("--stage", default="generalist")
    p.add_argument("--rows", default="all",
                   help="row numbers (1-based), comma-separated or a range a-b, or all")
    p.add_argument("--seeds", default="0", help="comma-separated training seeds")
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--envs", type=int, default=TrainConfig.n_envs)
    p.add_argument("--eval-every", type=int, default=8, help="chunks between in-loop evaluations")
    p.add_argument("--eval-during", type=int, default=16, help="episodes per cell in the loop")
    p.add_argument("--out", default="runs/ablation")
    p.add_argument("--side-by-side", action="store_true",
                   help="train a row's seeds at once, each process pinned to its own CPU core "
                        "(Linux; one seed per core): every row shares the machine the same way")
    p.add_argument("--one", default=None, metavar="ROW:SEED", help=argparse.SUPPRESS)
    args = p.parse_args()
    n_seeds = len(args.seeds.split(","))
    if args.side_by_side and n_seeds > (os.cpu_count() or 1):
        p.error(f"--side-by-side: {n_seeds} seeds, {os.cpu_count()} cores: one seed per core")
    return args


def picked_rows(text: str) -> list[int]:
    """Row numbers (1-based) from ``all``, ``3,6`` or ``10-16``."""
    if text == "all":
        return list(range(1, len(ROWS) + 1))
    rows: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        rows += list(range(int(lo), int(hi or lo) + 1))
    if not all(1 <= r <= len(ROWS) for r in rows):
        raise SystemExit(f"--rows: rows are 1..{len(ROWS)}")
    return rows


def run_one(args: argparse.Namespace, row: int, seed: int) -> dict:
    """Train row ``row`` from ``seed`` for the budget and evaluate its best policy."""
    name = list(ROWS)[row - 1]
    train_changes, ddpg_changes = ROWS[name]
    # The rows' base is the recipe they were measured against: Eq. 7, no teacher; a row may train
    # on its own mixture.
    train_changes = {"stage": args.stage, "reward": "dot", **train_changes}
    ddpg = PRESETS["default"].replace(**{**BASE_DDPG, **ddpg_changes})
    init_from = train_changes.pop("init_from", None)
    config = TrainConfig.for_stage(train_changes.pop("stage"), steps=10**7, n_envs=args.envs, ddpg=ddpg,
                                   eval_every=args.eval_every, eval_during=args.eval_during,
                                   checkpoint_every_s=args.budget_s, seed=seed, **train_changes)
    folder = Path(args.out) / f"row{row}-seed{seed}"
    if "staged" in name:
        best, used, steps, source = None, 0.0, 0, None
        for stage in STAGED:
            cfg = config.replace(stage=stage)
            best, t, n = train_for(cfg, args.budget_s / len(STAGED), folder / stage, source)
            used, steps, source = used + t, steps + n, folder / stage
    else:
        best, used, steps = train_for(config, args.budget_s, folder,
                                      None if init_from is None else Path(init_from))
    net = policy_net(config)
    evals = {st: evaluate(best, net, st, args.episodes, seed=10_000)
             for st in mixture_of(args.stage).eval_stages}
    return {"row": row, "name": name, "seed": seed, "train_s": used, "parallel_steps": steps,
            "success": {st: e["success_rate"] for st, e in evals.items()},
            "collision_uav": {st: e["tally"]["collision_uav"]["rate"] for st, e in evals.items()},
            "time_efficiency": {st: e["tally"]["time_efficiency"] for st, e in evals.items()}}


@functools.cache
def traffic_stages(stages: tuple[str, ...]) -> tuple[str, ...]:
    """The evaluation stages with more than one UAV, whose UAV-UAV collision rate the table
    shows."""
    return tuple(st for st in stages if int(make_stage(st)[1].scenario.n_uavs) > 1)


def best_step(folder: Path) -> int | None:
    """The parallel steps at which a run folder's kept policy was evaluated in the loop.

    Its first highest in-loop summary by the run's ``keep_by`` (``config.json``; the score
    without one): the trainer keeps a policy only when that is higher. None without a
    ``metrics.csv`` (a staged row's folder holds one per stage).
    """
    path = folder / "metrics.csv"
    if not path.is_file():
        return None
    config = folder / "config.json"
    keep_by = json.loads(config.read_text()).get("keep_by", "score") if config.is_file() else "score"
    key = f"eval_{keep_by}"
    evals = [r for r in csv.DictReader(path.open()) if r.get(key)]
    if not evals:
        return None
    top = max(float(r[key]) for r in evals)
    return int(next(r for r in evals if float(r[key]) == top)["parallel_steps"])


def _mean_and_each(rates: list[float]) -> str:
    return f"{sum(rates) / len(rates):.1%} (" + ", ".join(f"{x:.1%}" for x in rates) + ")"


def _table_row(results: list[dict], stages: tuple[str, ...], out: Path) -> str:
    name = results[0]["name"]
    steps = " / ".join(f"{r['parallel_steps']:,}" for r in results)
    kept = [best_step(out / f"row{r['row']}-seed{r['seed']}") for r in results]
    steps += " (kept: " + " / ".join("-" if k is None else f"{k:,}" for k in kept) + ")"
    cells = [_mean_and_each([r["success"][st] for r in results]) for st in stages]
    has_rate = all("collision_uav" in r for r in results)  # results kept before it have none
    for st in traffic_stages(stages):
        cells.append(_mean_and_each([r["collision_uav"][st] for r in results]) if has_rate else "-")
    speed = [x for r in results for x in r["time_efficiency"].values() if x == x]  # no NaN
    cells.append(f"{sum(speed) / len(speed):.2f}" if speed else "-")
    return f"| {results[0]['row']}. {name} | {steps} | " + " | ".join(cells) + " |"


def _train_row(row: int, seeds: list[int], side_by_side: bool) -> None:
    """Train ``row`` from each of ``seeds`` in a process of its own: one after the other, or all
    at once with process ``i`` pinned to CPU core ``i``."""
    argv = [sys.executable, __file__, *sys.argv[1:]]
    if not side_by_side:
        for seed in seeds:
            subprocess.run([*argv, "--one", f"{row}:{seed}"], check=True)
        return
    if len(seeds) > (os.cpu_count() or 1) or not hasattr(os, "sched_setaffinity"):
        raise SystemExit(f"--side-by-side: {len(seeds)} seeds need as many cores and Linux")
    procs = [subprocess.Popen([*argv, "--one", f"{row}:{seed}"],
                              preexec_fn=lambda core=i: os.sched_setaffinity(0, {core}))
             for i, seed in enumerate(seeds)]
    if any([p.wait() != 0 for p in procs]):  # a list: wait for every process first
        raise SystemExit(f"row {row}: a seed's process failed")


def main() -> int:
    """Train every (row, seed) in its own process for the same budget; print the table."""
    args = _parse()
    out = Path(args.out)
    if args.one is not None:
        row, seed = (int(x) for x in args.one.split(":"))
        result = run_one(args, row, seed)
        out.mkdir(parents=True, exist_ok=True)
        (out / f"row{row}-seed{seed}.json").write_text(json.dumps(result, indent=1))
        return 0
    rows, seeds = picked_rows(args.rows), [int(x) for x in args.seeds.split(",")]
    stages = mixture_of(args.stage).eval_stages
    print(f"ablation on {args.stage}: {args.budget_s:.0f} s of training per row and seed "
          f"(compile included), seeds {args.seeds}, {args.episodes} greedy episodes per stage; "
          f"{sys.platform}, {os.cpu_count()} CPUs"
          f"{', the seeds of a row side by side, one core each' if args.side_by_side else ''}\n")
    columns = [*stages, *(f"{st} UAV-UAV coll." for st in traffic_stages(stages)), "time eff."]
    print("| row | parallel steps per seed (kept policy's) | " + " | ".join(columns) + " |")
    print("|---|---:|" + "---:|" * len(columns), flush=True)
    for row in rows:
        _train_row(row, [s for s in seeds if not (out / f"row{row}-seed{s}.json").exists()],
                   args.side_by_side)
        results = [json.loads((out / f"row{row}-seed{seed}.json").read_text()) for seed in seeds]
        print(_table_row(results, stages, out), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
