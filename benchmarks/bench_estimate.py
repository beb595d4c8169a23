"""How close the trainer's announced time is to its wall time, on this machine and on a slower one.

Runs ``train.py ARGS`` (default: ``--stage free --target none``, the whole default budget) in a
subprocess, reads the ``estimated ...`` it announces before training, and measures its wall time
from start to exit.
``--load K`` first starts K busy processes (one spinning core each) that stand in for a slower
or shared machine; the estimate is calibrated at start-up (``jaxuam.runtime.speed``), so it should
follow.

    python benchmarks/bench_estimate.py                 # quiet machine
    python benchmarks/bench_estimate.py --load 2        # both cores shared with a busy process
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
UNITS_S = {"s": 1.0, "min": 60.0, "h": 3600.0, "days": 86400.0}


def _spin() -> None:
    while True:
        pass


def announced_seconds(text: str) -> float:
    """The seconds of the ``estimated X unit`` the trainer prints."""
    m = re.search(r"estimated ([0-9.]+) (s|min|h|days)", text)
    if m is None:
        raise SystemExit(f"no estimate in the trainer's output:\n{text}")
    return float(m.group(1)) * UNITS_S[m.group(2)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--load", type=int, default=0, help="busy processes running beside the trainer")
    # --target none: the estimate is of the whole budget, so the run must take all of it.
    p.add_argument("train_args", nargs="*", default=["--stage", "free", "--target", "none"],
                   help="arguments of train.py (after --)")
    args = p.parse_args()
    spinners = [mp.Process(target=_spin, daemon=True) for _ in range(args.load)]
    for s in spinners:
        s.start()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [sys.executable, str(ROOT / "train.py"), *args.train_args, "--no-progress",
                   "--out", str(Path(tmp) / "run")]
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
            wall = time.perf_counter() - t0
    finally:
        for s in spinners:
            s.terminate()
    if proc.returncode != 0:
        raise SystemExit(f"train.py exited {proc.returncode}:\n{proc.stderr[-2000:]}")
    est = announced_seconds(proc.stdout)
    print(f"`{platform.machine()}, {os.cpu_count()} cores, {args.load} busy process(es) beside; "
          f"train.py {' '.join(args.train_args)}`")
    print("| announced | wall (start to exit) | wall / announced |")
    print("|---|---|---|")
    print(f"| {est:.0f} s | {wall:.1f} s | {wall / est:.2f} |")


if __name__ == "__main__":
    main()
