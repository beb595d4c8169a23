"""Collision anatomy: how each controller's UAV-UAV collisions and losses of separation happen.

For sweep cells (N UAVs, a density) it records the sweep's own episodes (the same airspaces as
``sweep_capacity.py`` with the same ``--seed``) for every controller, and describes every
UAV-UAV collision and loss of separation (``jaxuam.evaluation.anatomy``): the encounter
(head-on / crossing / overtaking), the closing speed, how long each UAV had the other in its
radar, how crowded the radar was, the distance to the destinations and the actions before.

    python benchmarks/collision_anatomy.py --n 20,40 --controllers ddpg,mvp,mvp_radar --seed 7

Prints one markdown table per kind of event (rows: controller and N, the densities pooled) and
writes every event to ``--out``/events.csv and the summaries to ``--out``/anatomy.json.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from jaxuam.airspace.radar import RADAR_SLOTS
from jaxuam.airspace.state import ARRIVED
from jaxuam.control import make_controller
from jaxuam.evaluation.anatomy import Sensor, episode_events, summary
from jaxuam.evaluation.trajectory import record_episodes
from jaxuam.runtime import compile_cache
from jaxuam.sweep.batch import episode_keys
from jaxuam.sweep.cli import load_policies
from jaxuam.sweep.record import cell_setup
from jaxuam.sweep.spec import (
    DEFAULT_DYNAMIC,
    DEFAULT_STATIC,
    MIN_EPISODES,
    SweepSpec,
    base_params,
    split_controller,
    zip_densities,
)


def parse(argv: list[str] | None) -> argparse.Namespace:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", default="20,40", help="UAV counts, comma-separated")
    p.add_argument("--static", default=DEFAULT_STATIC, help="static obstacles per density")
    p.add_argument("--dynamic", default=DEFAULT_DYNAMIC, help="dynamic obstacles per density")
    p.add_argument("--controllers", default="ddpg,mvp,mvp_radar")
    p.add_argument("--policy", default=None, help="run folder of the ddpg policy (default: shipped)")
    p.add_argument("--flights", type=int, default=1000,
                   help="UAV flights per cell: max(ceil(F / N), 20) airspaces, as the sweep")
    p.add_argument("--seed", type=int, default=7, help="the sweep's --seed of the episodes")
    p.add_argument("--out", default="runs/anatomy", help="folder of events.csv and anatomy.json")
    return p.parse_args(argv)


def spec_of(args: argparse.Namespace) -> SweepSpec:
    """The sweep whose cells are recorded."""
    ints = lambda s: tuple(int(x) for x in s.split(","))  # noqa: E731
    densities = zip_densities(ints(args.static), ints(args.dynamic), (0,) * len(ints(args.static)))
    return SweepSpec(ns=ints(args.n), densities=densities,
                     controllers=tuple(args.controllers.split(",")), flights=args.flights,
                     seed=args.seed)


def fly_cell(spec: SweepSpec, label: str, density, n: int, policies: dict) -> list[dict]:
    """Every recorded episode of one cell for one controller."""
    limits, params = cell_setup(spec, density, n)
    keys = episode_keys(spec.seed, n, density, spec.episodes_of(n))
    controller, weights = make_controller(split_controller(label)[0], policies.get(label))
    return record_episodes(limits, params, controller, keys, weights)


def main(argv: list[str] | None = None) -> int:
    """Record, describe, print and write."""
    args = parse(argv)
    compile_cache.enable(False)
    spec = spec_of(args)
    policies = load_policies(spec, args.policy)
    params = base_params(spec)
    sensor = Sensor(float(params.sensing.radar_range_m), RADAR_SLOTS["k_obstacles"],
                    float(params.physics.obstacle_safety_m))
    a_max = float(params.physics.max_accel_mps2)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, results = [], []
    for label in spec.controllers:
        for n in spec.ns:
            events, flights, arrived, t0 = [], 0, 0, time.perf_counter()
            for density in spec.densities:
                for e, traj in enumerate(fly_cell(spec, label, density, n, policies)):
                    found = episode_events(traj, e, sensor, a_max)
                    events += found
                    rows += [{"controller": label, "n": n, "density": spec.label(density),
                              **ev.row()} for ev in found]
                    flights += n
                    arrived += int(np.sum(traj["status"][-1][:n] == ARRIVED))
            s = summary(events, flights)
            results.append({"controller": label, "n": n, "flights": flights,
                            "success": arrived / flights, **s})
            print(f"{label} N={n}: {flights} flights, success {arrived / flights:.2%}, "
                  f"{s['collision']['count']} UAV-UAV collisions, {s['los']['count']} LoS "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
    write(out, rows, results, spec)
    print(table(results))
    return 0


def write(out: Path, rows: list[dict], results: list[dict], spec: SweepSpec) -> None:
    """``events.csv`` (every event) and ``anatomy.json`` (the summaries and the sweep)."""
    if rows:
        with open(out / "events.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    cells = {"ns": list(spec.ns), "densities": [spec.label(d) for d in spec.densities],
             "flights": spec.flights, "min_episodes": MIN_EPISODES, "seed": spec.seed}
    (out / "anatomy.json").write_text(json.dumps({"sweep": cells, "results": results}, indent=1))


def table(results: list[dict]) -> str:
    """Markdown tables of the summaries: one for collisions, one for losses of separation."""
    lines = []
    for kind, title in (("collision", "UAV-UAV collisions"), ("los", "losses of separation")):
        lines += ["", f"{title} (densities pooled)", "",
                  "| controller | N | success | per 1000 flights | head-on / crossing / overtaking"
                  " | closing m/s | speed m/s | seen s (shorter / longer) | seen < 10 s | in range "
                  "| near destination | accel / away |",
                  "|---|---:|---:|---:|---|---:|---:|---|---:|---:|---:|---|"]
        for r in results:
            s = r[kind]
            f = lambda x, spec=".0f": "-" if math.isnan(x) else format(x, spec)  # noqa: E731
            lines.append(
                f"| {r['controller']} | {r['n']} | {r['success']:.1%} | {s['per_1000_flights']:.1f}"
                f" | {s['share_head-on']:.0%} / {s['share_crossing']:.0%} / "
                f"{s['share_overtaking']:.0%} | {f(s['median_closing_mps'])} | "
                f"{f(s['median_speed_mps'])} | "
                f"{f(s['median_seen_shorter_s'])} / {f(s['median_seen_longer_s'])} | "
                f"{f(s['share_seen_late'] * 100)}% | {f(s['median_in_range'], '.1f')} | "
                f"{f(s['share_near_destination'] * 100)}% | {f(s['mean_accel'], '.2f')} / "
                f"{f(s['mean_away'], '+.2f')} |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
