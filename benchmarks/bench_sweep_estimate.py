"""The sweep's announced time and memory against its wall time and peak memory, first and second run.

Runs ``sweep_capacity.py ARGS`` twice in subprocesses sharing a fresh compilation cache (the
first run compiles and keeps every program, the second loads them), and prints, per run, the
estimate it announced before starting, its wall time from start to exit, its compile time, and
its estimated and peak memory (``sweep.json``'s ``memory``). The rows paste into the docs.

    python benchmarks/bench_sweep_estimate.py                                  # the default sweep
    python benchmarks/bench_sweep_estimate.py -- --map examples/city.geojson --n 5,10,20 --episodes 5
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
UNITS_S = {"s": 1.0, "min": 60.0, "h": 3600.0, "days": 86400.0}


def announced(text: str) -> tuple[float, float]:
    """(seconds, GiB) of the ``estimated X unit (...), Y GiB`` the sweep prints first."""
    m = re.search(r"estimated ([0-9.]+) (s|min|h|days) \(.*?\), ([0-9.]+) GiB", text)
    if m is None:
        raise SystemExit(f"no estimate in the sweep's output:\n{text}")
    return float(m.group(1)) * UNITS_S[m.group(2)], float(m.group(3))


def run_once(sweep_args: list[str], out: Path, cache: Path) -> dict:
    """One sweep in a subprocess: its estimate, wall time, compile time and memory."""
    cmd = [sys.executable, str(ROOT / "sweep_capacity.py"), *sweep_args, "--no-progress",
           "--out", str(out), "--overwrite"]
    env = {**os.environ, "JAXUAM_COMPILE_CACHE": str(cache)}
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"the sweep failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    est_s, est_gib = announced(proc.stdout)
    summary = json.loads((out / "sweep.json").read_text())
    programs = summary["programs"]
    return {"estimated_s": est_s, "wall_s": wall, "compile_s": summary["timing_s"]["compile_s"],
            "run_s": summary["timing_s"]["run_s"],
            "figures_s": summary["timing_s"].get("figures_s", 0.0),
            "loaded": sum(p["loaded"] for p in programs), "programs": len(programs),
            "estimated_gib": est_gib, "peak_gib": summary["memory"]["peak_rss_bytes"] / 2**30}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweep_args", nargs="*", default=["--n", "1..20"],
                   help="arguments of sweep_capacity.py (after --)")
    p.add_argument("--runs", type=int, default=2, help="runs sharing one fresh cache")
    args = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.runs):
            rows.append(run_once(args.sweep_args, Path(tmp) / "out", Path(tmp) / "cache"))
    print(f"`python sweep_capacity.py {' '.join(args.sweep_args)}`, {os.cpu_count()} cores\n")
    print("| run | programs loaded | compile (s) | run (s) | figures (s) | wall (s) | estimated (s) "
          "| wall / estimate | peak memory (GiB) | estimated (GiB) | estimate / peak |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for i, r in enumerate(rows, 1):
        print(f"| {i} | {r['loaded']}/{r['programs']} | {r['compile_s']:.1f} | {r['run_s']:.1f} "
              f"| {r['figures_s']:.1f} | {r['wall_s']:.1f} | {r['estimated_s']:.0f} "
              f"| {r['wall_s'] / r['estimated_s']:.2f} | {r['peak_gib']:.2f} "
              f"| {r['estimated_gib']:.1f} | {r['estimated_gib'] / r['peak_gib']:.2f} |")
    if len(rows) > 1:
        print(f"\nsecond run's compile / first run's: {rows[1]['compile_s'] / rows[0]['compile_s']:.3f}")


if __name__ == "__main__":
    main()
