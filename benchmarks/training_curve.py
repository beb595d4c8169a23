"""The in-loop evaluation of training runs against their training time: where a run levels off.

    python benchmarks/training_curve.py runs/a runs/b --stages score,ppz,traffic40 --out curve.png
    python benchmarks/training_curve.py runs/a runs/b --x steps --out curve.png
    python benchmarks/training_curve.py runs/part1 runs/part2 --chain --out whole.png

Reads each run's ``metrics.csv``: a chunk's seconds are its environment steps over its rate
(``steps_per_s``; the first chunk's include the compilation; checkpoint writes are not counted),
summed over the chunks. ``--x steps`` draws against parallel steps instead (for runs whose chunks
ran on different machines or core counts, where minutes do not compare). Draws one panel per
``--stages`` column (``eval_<stage>``, ``score`` for the mean) with one line per run, and prints
a markdown table of every in-loop evaluation. ``--chain``: the runs are the parts of one training,
each started from the last (``--init-from`` or ``--resume`` in a fresh folder), drawn as one line
with each part's minutes and steps counted on from the end of the one before.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path


def curve(run: Path) -> list[dict]:
    """Rows of ``run``'s in-loop evaluations with ``train_min``, the training minutes so far."""
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    if not rows:
        raise SystemExit(f"{run}/metrics.csv has no rows")
    n_envs = int(rows[0]["env_steps"]) // max(int(rows[0]["parallel_steps"]), 1)
    out, seconds, last_steps = [], 0.0, 0
    for r in rows:
        steps = int(r["parallel_steps"])
        seconds += (steps - last_steps) * n_envs / float(r["steps_per_s"])
        last_steps = steps
        if r.get("eval_score"):
            out.append({"train_min": seconds / 60.0, "parallel_steps": steps,
                        **{k[len("eval_"):]: float(v) for k, v in r.items()
                           if k.startswith("eval_") and v != ""}})
    return out


X_AXES = {"minutes": ("train_min", "training time (min, compilation included)"),
          "steps": ("parallel_steps", "parallel steps (each steps every airspace once)")}
"""``--x`` choices: the ``curve`` row key drawn on the horizontal axis, and its axis label."""


def chained(parts: list[list[dict]]) -> list[dict]:
    """The ``curve`` rows of consecutive runs as one: minutes and steps counted on from the last."""
    out, minutes, steps = [], 0.0, 0
    for rows in parts:
        out += [{**r, "train_min": r["train_min"] + minutes,
                 "parallel_steps": r["parallel_steps"] + steps} for r in rows]
        if rows:
            minutes, steps = out[-1]["train_min"], out[-1]["parallel_steps"]
    return out


def plot(curves: dict[str, list[dict]], stages: list[str], out: Path, x: str = "minutes") -> None:
    """One panel per stage, one line per run, in-loop success against ``X_AXES[x]``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    key, label = X_AXES[x]
    fig, axes = plt.subplots(1, len(stages), figsize=(4.2 * len(stages), 3.4), squeeze=False)
    for ax, stage in zip(axes[0], stages, strict=True):
        for name, rows in curves.items():
            ax.plot([r[key] for r in rows], [r.get(stage, float("nan")) for r in rows],
                    marker=".", label=name)
        ax.set_title("in-loop score" if stage == "score" else f"in-loop success, {stage}")
        ax.set_xlabel(label)
        ax.set_ylim(0.0, 1.02)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def main(argv: list[str] | None = None) -> int:
    """Read, print and draw."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", help="run folders (each with metrics.csv)")
    p.add_argument("--stages", default="score,ppz,dense,traffic,traffic40",
                   help="eval columns to draw and print")
    p.add_argument("--names", default=None, help="line labels separated by ; (default: folders)")
    p.add_argument("--x", choices=sorted(X_AXES), default="minutes",
                   help="horizontal axis (default: minutes)")
    p.add_argument("--out", default=None, help="figure file (PNG); none: print only")
    p.add_argument("--chain", action="store_true",
                   help="the runs are consecutive parts of one training: draw them as one line")
    args = p.parse_args(argv)
    runs = [Path(r) for r in args.runs]
    names = args.names.split(";") if args.names else [r.name for r in runs]
    if args.chain:
        names = [" + ".join(names)]
    if len(names) != (1 if args.chain else len(runs)):
        p.error(f"--names: {len(names)} labels for {len(runs)} runs")
    missing = [str(r / "metrics.csv") for r in runs if not (r / "metrics.csv").is_file()]
    if missing:
        p.error(f"no metrics.csv: {', '.join(missing)}")
    stages = args.stages.split(",")
    if args.chain:
        curves = {names[0]: chained([curve(r) for r in runs])}
    else:
        curves = {n: curve(r) for n, r in zip(names, runs, strict=True)}
    for name, rows in curves.items():
        print(f"\n{name}\n\n| min | steps | " + " | ".join(stages) + " |")
        print("|---:|---:|" + "---:|" * len(stages))
        for r in rows:
            print(f"| {r['train_min']:.1f} | {r['parallel_steps']:,} | " + " | ".join(
                f"{r[s]:.3f}" if s in r else "-" for s in stages) + " |")
    if args.out:
        plot(curves, stages, Path(args.out), args.x)
        print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
