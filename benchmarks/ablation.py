"""Ablation at equal wall-clock: each row trains for the same seconds, then its best policy flies.

    python benchmarks/ablation.py --budget-s 600 --stage generalist --rows all [--out runs/ablation]

Rows (``ROWS``): the paper's observation against the radar; vanilla DDPG against each addition
alone and all together; the progress reward against Eq. 7; the staged transfer against the
mixture. Every row trains from seed 0
with the default preset changed as the row says, for ``--budget-s`` seconds of wall-clock
(compilation included), keeping the best policy of its in-loop evaluation; then that policy flies
``--episodes`` greedy airspaces of every evaluation stage (seed 10 000, the same episodes for
every row). Prints one markdown table; each row's run folder is kept under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from jaxuam.runtime.folder import OutputFolder
from jaxuam.training.config import TrainConfig
from jaxuam.training.driver import (
    RUN_FILES,
    SilentProgress,
    lane_policies,
    policy_net,
    run_chunks,
    setup,
    start,
)
from jaxuam.training.evaluate import evaluate
from jaxuam.training.mixture import mixture_of
from jaxuam.training.presets import PRESETS
from jaxuam.training.stopping import StopRule

VANILLA = {"obs_norm": False, "critic_layernorm": False, "twin_critics": False,
           "target_noise": 0.0, "policy_delay": 1, "n_step": 1}
"""The learner switches off: DDPG as the paper has it (with the default preset's other numbers)."""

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
}
"""Row name -> (TrainConfig changes, DDPGConfig changes) on top of the default preset. A "staged"
row trains ``STAGED`` one after the other (each from the last: the paper's transfer learning),
a third of the budget each, instead of ``--stage``."""

STAGED = ("ppz", "dense", "traffic")


def train_for(config: TrainConfig, budget_s: float, out: Path,
              init_from: Path | None = None) -> tuple[dict, float, int]:
    """Train ``config`` for ``budget_s`` seconds; (best policy, seconds used, parallel steps)."""
    OutputFolder(out, RUN_FILES).claim(overwrite=True)
    s = setup(config, [config.reward])
    t0 = time.perf_counter()
    ts, history, done = start(config, s, out, False, init_from, [config.reward], lambda *_: None)
    ts, _ = run_chunks(s, config, ts, history, done, out, SilentProgress(),
                       stop=StopRule(max_train_s=budget_s, started=t0))
    return lane_policies(s, ts)[0]["best"], time.perf_counter() - t0, len(history) * config.chunk_steps


def main() -> int:
    """Train every row for the same budget, evaluate, print the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget-s", type=float, default=600.0)
    p.add_argument("--stage", default="generalist")
    p.add_argument("--rows", default="all", help="comma-separated row numbers (1-based) or all")
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--envs", type=int, default=TrainConfig.n_envs)
    p.add_argument("--eval-every", type=int, default=8, help="chunks between in-loop evaluations")
    p.add_argument("--eval-during", type=int, default=16, help="episodes per cell in the loop")
    p.add_argument("--out", default="runs/ablation")
    args = p.parse_args()
    names = list(ROWS)
    picked = names if args.rows == "all" else [names[int(i) - 1] for i in args.rows.split(",")]
    stages = mixture_of(args.stage).eval_stages
    print(f"ablation on {args.stage}: {args.budget_s:.0f} s of training per row (compile "
          f"included), {args.episodes} greedy episodes per stage; {sys.platform}, "
          f"{os.cpu_count()} CPUs\n")
    print("| row | steps | " + " | ".join(stages) + " |")
    print("|---|---:|" + "---:|" * len(stages))
    results = {}
    for name in picked:
        train_changes, ddpg_changes = ROWS[name]
        ddpg = PRESETS["default"].replace(**ddpg_changes)
        config = TrainConfig.for_stage(args.stage, steps=10**7, n_envs=args.envs, ddpg=ddpg,
                                       eval_every=args.eval_every, eval_during=args.eval_during,
                                       checkpoint_every_s=args.budget_s, **train_changes)
        folder = Path(args.out) / f"row{names.index(name) + 1}"
        if "staged" in name:
            best, used, steps, source = None, 0.0, 0, None
            for stage in STAGED:
                cfg = config.replace(stage=stage)
                best, t, n = train_for(cfg, args.budget_s / len(STAGED), folder / stage, source)
                used, steps, source = used + t, steps + n, folder / stage
        else:
            best, used, steps = train_for(config, args.budget_s, folder)
        net = policy_net(config)
        rates = {st: evaluate(best, net, st, args.episodes, seed=10_000)["success_rate"]
                 for st in stages}
        results[name] = {"train_s": used, "parallel_steps": steps, "success": rates}
        print(f"| {name} | {steps:,} | " + " | ".join(f"{rates[st]:.1%}" for st in stages) + " |",
              flush=True)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "ablation.json").write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
