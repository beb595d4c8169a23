"""What ``sweep_capacity.py`` runs: check the input, run the one batched call, write and print.

Everything that can be wrong with the input is checked before anything compiles; such errors
raise ``SweepInputError`` (the script prints one line and exits with status 2).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"
"""The shipped policy (``policy.msgpack`` + ``policy.json``; how it was made: ``PROVENANCE.md``)."""


class SweepInputError(Exception):
    """Bad input to the sweep: one line for the user, exit status 2."""


def parser() -> argparse.ArgumentParser:
    """The command-line interface of ``sweep_capacity.py``."""
    p = argparse.ArgumentParser(
        prog="sweep_capacity.py",
        description="Estimate airspace capacity: success and collision rates of N UAVs flying at "
        "once, for several obstacle densities and controllers, in one batched jitted call.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    from jaxuam import capacity

    p.add_argument("--n", default=capacity.DEFAULT_NS,
                   help="UAV counts: a..b, a..b:step or comma lists (1,2,5..10)")
    p.add_argument("--static", default=capacity.DEFAULT_STATIC,
                   help="static obstacles per airspace, one per density")
    p.add_argument("--dynamic", default=capacity.DEFAULT_DYNAMIC,
                   help="dynamic obstacles per airspace, one per density")
    p.add_argument("--ppz", default=capacity.DEFAULT_PPZ,
                   help="PPZs per airspace, one per density (scenario 2 has none)")
    p.add_argument("--episodes", type=int, default=200, help="airspaces (episodes) per cell")
    p.add_argument("--controllers", default="ddpg,straight,apf,mvp",
                   help="comma list of ddpg, straight, apf, mvp")
    p.add_argument("--area", default="10x10", help="airspace size in km (square)")
    p.add_argument("--placement", default="uniform", choices=["uniform", "trip"],
                   help="obstacles and PPZs anywhere in the airspace, or along the UAVs' trips "
                   "(as in training)")
    p.add_argument("--threshold", type=float, default=0.8,
                   help="capacity threshold on the lower 95%% bound of UAV success (0.95 is always "
                   "reported too)")
    p.add_argument("--policy", default=None, metavar="RUN",
                   help="run folder of the ddpg policy (default: the policy shipped in the package)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the episodes")
    p.add_argument("--out", default="runs/sweep", help="output folder (CSV, JSON, figures)")
    p.add_argument("--no-figures", action="store_true", help="write no figures")
    p.add_argument("--no-progress", action="store_true", help="no progress line")
    return p


def spec_from_args(args):
    """The ``SweepSpec`` the arguments describe; ``SweepInputError`` for anything malformed."""
    from jaxuam import capacity

    try:
        ns = capacity.parse_int_list(args.n, "--n", lo=1)
        lists = [capacity.parse_int_list(getattr(args, name), f"--{name}", lo=0, keep_order=True)
                 for name in ("static", "dynamic", "ppz")]
        dens = capacity.zip_densities(*lists)
        controllers = tuple(c.strip() for c in args.controllers.split(",") if c.strip())
        spec = capacity.SweepSpec(ns=ns, densities=dens, controllers=controllers,
                               episodes=args.episodes, area_m=capacity.parse_area_km(args.area),
                               seed=args.seed, placement=args.placement)
        capacity.check_spec(spec)
    except ValueError as err:
        raise SweepInputError(str(err)) from err
    if not 0.0 < args.threshold < 1.0:
        raise SweepInputError(f"--threshold must be in (0, 1), got {args.threshold}")
    return spec


def check_out_dir(out: Path) -> None:
    """Create ``out`` and prove it writable, or raise ``SweepInputError``."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise SweepInputError(f"cannot write to output folder {out}: {err.strerror or err}") from err


def load_policy_for(spec, policy: str | None):
    """(actor parameters, hidden widths, description) of the ddpg policy, or Nones without ddpg."""
    from jaxuam.runio import RunError, load_actor

    if "ddpg" not in spec.controllers:
        return None, (1,), None
    run = Path(policy) if policy else PRETRAINED_DIR
    try:
        params, hidden, meta = load_actor(run)
    except RunError as err:
        raise SweepInputError(str(err)) from err
    return params, hidden, f"{run} (trained on {meta.get('stage', '?')})"


class Progress:
    """Progress on stderr: controller slice, its loop step, UAVs flying, elapsed time (from the jit).

    On a terminal one line is redrawn; otherwise (a log file) a line is written every
    ``LOG_EVERY_STEPS`` steps.
    """

    LOG_EVERY_STEPS = 100

    def __init__(self, enabled: bool, max_steps: int, controllers: tuple[str, ...]):
        self.enabled, self.max_steps, self.controllers = enabled, max_steps, controllers
        self.latest: dict[int, tuple[int, int, int]] = {}
        self.logged = (0, 0)
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()

    def __call__(self, device, slice_index, step, flying) -> None:
        """Record one device's report and show it."""
        key = (int(slice_index), int(step))
        if key < self.latest.get(int(device), (0, 0, 0))[:2]:
            return
        self.latest[int(device)] = (*key, int(flying))
        if not self.enabled:
            return
        c, step, _ = min(self.latest.values())
        flying = sum(f for *_, f in self.latest.values())
        name = self.controllers[c] if c < len(self.controllers) else str(c)
        line = (f"  {name:8s} step {step:4d}/{self.max_steps}  UAVs flying {flying:8,d}  "
                f"elapsed {time.perf_counter() - self.t0:6.1f} s")
        if self.tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        elif (c, step) >= (self.logged[0], self.logged[1] + self.LOG_EVERY_STEPS) or c > self.logged[0]:
            self.logged = (c, step - step % self.LOG_EVERY_STEPS)
            print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        """End the progress line."""
        if self.enabled and self.tty:
            print(file=sys.stderr, flush=True)


def format_table(spec, rows: list[dict], caps: dict[float, dict]) -> str:
    """Success rate (%) per N, and the capacities, one line per controller and density."""
    ns = spec.ns
    head = f"{'controller':<9} {'density':<9} " + " ".join(f"{n:>4d}" for n in ns)
    head += "  " + "  ".join(f"cap@{t:g}" for t in caps)
    lines = ["UAV success rate (%) against N; capacity = largest N up to which the lower 95% bound "
             "stays >= the threshold", head]
    for ctrl in spec.controllers:
        for dens in spec.densities:
            by_n = {r["n_uavs"]: r for r in rows
                    if r["controller"] == ctrl and r["density"] == dens.label}
            cells = " ".join(f"{100 * by_n[n]['success']['rate']:4.0f}" for n in ns)
            capstr = "  ".join(f"{caps[t][(ctrl, dens.label)]:>{len(f'cap@{t:g}')}d}" for t in caps)
            lines.append(f"{ctrl:<9} {dens.label:<9} {cells}  {capstr}")
    return "\n".join(lines)


def run(args) -> int:
    """Run the sweep ``args`` describe; returns the exit status."""
    spec = spec_from_args(args)
    out = Path(args.out)
    check_out_dir(out)
    actor, hidden, policy_desc = load_policy_for(spec, args.policy)

    import jax

    from jaxuam import capacity
    from jaxuam.runio import write_csv, write_json

    n_cells = len(spec.cells())
    total_uavs = sum(n * spec.episodes for _, _, n in spec.cells())
    print(f"sweep: {n_cells} cells ({len(spec.ns)} N x {len(spec.densities)} densities x "
          f"{len(spec.controllers)} controllers) x {spec.episodes} episodes = "
          f"{n_cells * spec.episodes:,d} airspaces, {total_uavs:,d} UAV flights, one call on "
          f"{len(jax.devices())} device(s)")
    if policy_desc:
        print(f"ddpg policy: {policy_desc}")
    progress = Progress(not args.no_progress, int(capacity.base_params(spec).physics.max_steps),
                        spec.controllers)
    t0 = time.perf_counter()
    try:
        batch, outcome, timing = capacity.run_batch(spec, actor, hidden, progress=progress)
    finally:
        progress.close()
    rows = capacity.cell_stats(spec, batch, outcome)
    thresholds = dict.fromkeys([args.threshold, *capacity.DEFAULT_THRESHOLDS])
    caps = {t: capacity.capacity(rows, t) for t in thresholds}
    wall = time.perf_counter() - t0
    summary = {
        "spec": {"ns": spec.ns, "densities": [d.__dict__ for d in spec.densities],
                 "controllers": spec.controllers, "episodes": spec.episodes,
                 "area_m": spec.area_m, "seed": spec.seed, "placement": spec.placement},
        "policy": policy_desc,
        "los_separation_m": capacity.LOS_SEPARATION_M,
        "devices": [str(d) for d in jax.devices()],
        "timing_s": {**timing, "wall_including_compile": wall,
                     "per_cell": timing["run_s"] / n_cells},
        "loop_steps": int(outcome["steps"].max()),
        "capacity": {f"{t:g}": [{"controller": c, "density": d, "capacity": v}
                                for (c, d), v in caps[t].items()] for t in caps},
        "cells": rows,
    }
    write_csv(out / "cells.csv", [capacity.flat_row(r) for r in rows])
    write_json(out / "sweep.json", summary)
    print(format_table(spec, rows, caps))
    print(f"compile {timing['compile_s']:.1f} s, run {timing['run_s']:.1f} s "
          f"({1000 * timing['run_s'] / n_cells:.0f} ms per cell), wall {wall:.1f} s; "
          f"wrote {out / 'cells.csv'} and {out / 'sweep.json'}")
    if not args.no_figures:
        paths = write_figures(spec, rows, out, actor, hidden)
        print("figures: " + ", ".join(str(p) for p in paths))
    return 0


def write_figures(spec, rows: list[dict], out: Path, actor, hidden: tuple[int, ...]) -> list[Path]:
    """Figures 10 and 11 from the sweep; 8-9 (crossing) and 12-13 (five UAVs) from recorded flights.

    The recorded flights use the ddpg policy when the sweep has it, else the first controller.
    """
    import jax

    from jaxuam import capacity, plots
    from jaxuam.config import make_stage
    from jaxuam.trajectory import record_episode

    paths = [
        plots.plot_rate_vs_n(rows, "success", "UAV success rate (Fig. 10)", out / "fig10_success.png"),
        plots.plot_rate_vs_n(rows, "collision", "UAV collision rate (Fig. 11)",
                             out / "fig11_collision.png"),
    ]
    name = "ddpg" if "ddpg" in spec.controllers else spec.controllers[0]
    ctrl = capacity.controller_fn(name, hidden)
    key = jax.random.PRNGKey(spec.seed)
    limits, params = make_stage("crossing")
    traj = record_episode(limits, params, ctrl, key, actor)
    paths += plots.plot_crossing(traj, out, f"scenario 1 (crossing), {name} controller")
    dens = spec.densities[len(spec.densities) // 2]
    limits, params = make_stage(
        "swarm", limits_overrides={"max_uavs": 5, "max_static": dens.static,
                                   "max_dynamic": dens.dynamic},
        scenario_overrides={"n_uavs": 5, "n_static": dens.static, "n_dynamic": dens.dynamic,
                            "uniform_placement": int(spec.placement == "uniform")},
    )
    traj = record_episode(limits, params, ctrl, key, actor)
    title = f"scenario 2: five UAVs, density {dens.label}, {name} controller"
    paths += plots.plot_swarm(traj, out, title)
    return paths


def main(argv: list[str] | None = None) -> int:
    """Parse, run, and turn bad input into one line and exit status 2."""
    args = parser().parse_args(argv)
    try:
        return run(args)
    except SweepInputError as err:
        print(f"sweep_capacity.py: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\nsweep_capacity.py: interrupted; nothing was written", file=sys.stderr)
        return 130
