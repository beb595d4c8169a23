"""``sweep_capacity.py`` / ``jaxuam-sweep``: check the input, run the batched programs, write, print.

Everything that can be wrong with the input (including a size that cannot fit) is refused before
anything compiles, with one line and exit status 2. The output folder holds one run's files: it is
marked ``INCOMPLETE`` until the tables and figures are all written.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from jaxuam.control import REGISTRY, controller_names
from jaxuam.maps import read_map_arg
from jaxuam.runtime import cli, compile_cache, distributed, sizing
from jaxuam.runtime.folder import OutputFolder
from jaxuam.sweep import spec as sweep_spec
from jaxuam.sweep.demand import cli as demand_cli
from jaxuam.sweep.demand import spec as demand_spec
from jaxuam.sweep.describe import describe_map, describe_policy
from jaxuam.sweep.spec import SweepSpec, split_controller

TABLES = ("cells.csv", "sweep.json")
"""The tables a sweep writes."""

PROG = cli.prog_name("sweep_capacity.py")


def _add_airspace_flags(p: argparse.ArgumentParser, d: SweepSpec) -> None:
    """The flags that describe the airspace flown: densities, map, vertiports, size, placement."""
    p.add_argument("--static", default=None,
                   help="static obstacles per airspace, one per density (default "
                   f"{sweep_spec.DEFAULT_STATIC}; on a map, drawn on top of its own: 0)")
    p.add_argument("--dynamic", default=None,
                   help="dynamic obstacles per airspace, one per density (default "
                   f"{sweep_spec.DEFAULT_DYNAMIC}; on a map 0)")
    p.add_argument("--ppz", default=None,
                   help="PPZs per airspace, one per density (default "
                   f"{sweep_spec.DEFAULT_PPZ}: scenario 2 has none)")
    p.add_argument("--map", default=None, metavar="GEOJSON", type=cli.path_arg,
                   help="fly a map's airspace (its vertiports, PPZs and obstacles; "
                   "jaxuam.maps): UAVs between its vertiports, random densities on top")
    p.add_argument("--vertiports", default=sweep_spec.FREE_PADS,
                   choices=sweep_spec.VERTIPORT_MODES,
                   help="on a map: UAVs land on arrival however many at once (free), or each "
                   "vertiport is one pad that sequences landings and take-offs, arrivals holding "
                   "at an approach fix (sequenced; jaxuam.airspace.pads)")
    p.add_argument("--area", default=None,
                   help=f"airspace size in km, square (default {d.area_m / 1000:g}x"
                   f"{d.area_m / 1000:g}; a map gives its own)")
    p.add_argument("--placement", default=d.placement, choices=sweep_spec.PLACEMENTS,
                   help="obstacles and PPZs anywhere in the airspace, or along the UAVs' trips "
                   "(as in training)")


def parser() -> argparse.ArgumentParser:
    """The command-line interface; defaults come from ``SweepSpec`` and the controller registry."""
    d = SweepSpec(ns=(1,), densities=(), controllers=())
    p = argparse.ArgumentParser(
        prog=PROG, formatter_class=cli.HelpFormatter,
        description="Estimate airspace capacity: success and collision rates of N UAVs flying at "
        "once, for several obstacle densities and controllers, in one batched jitted call.",
    )
    p.add_argument("--n", default=None,
                   help="UAV counts: a..b, a..b:step or comma lists (1,2,5..10) (default "
                   f"{sweep_spec.DEFAULT_NS})")
    demand_cli.add_flags(p)
    _add_airspace_flags(p, d)
    p.add_argument("--flights", type=int, default=None,
                   help="UAV flights per cell: a cell of N UAVs flies ceil(FLIGHTS / N) airspaces "
                   f"(at least {sweep_spec.MIN_EPISODES}), so every N carries the same evidence "
                   "(default "
                   f"{sweep_spec.DEFAULT_FLIGHTS} unless --episodes is given)")
    p.add_argument("--episodes", type=int, default=None,
                   help="airspaces (episodes) per cell, the same for every N (instead of --flights)")
    names = controller_names()
    p.add_argument("--controllers", default=None, help="comma list (default: all; with "
                   f"--demand {','.join(demand_spec.DEFAULT_CONTROLLERS)}) of: " + "; ".join(
        f"{n} ({REGISTRY[n].description})" for n in names) + "; a policy controller may name "
        "its run folder, e.g. ddpg,ddpg=runs/new/traffic, to compare policies on the same episodes")
    p.add_argument("--threshold", type=float, default=sweep_spec.DEFAULT_THRESHOLDS[0],
                   help="capacity threshold of UAV success: the capacity is where the fitted "
                   "success curve crosses it, with a 95%% interval (0.95 is always reported too)")
    p.add_argument("--policy", default=None, metavar="RUN", type=cli.path_arg,
                   help="run folder of the ddpg policy (default: the policy shipped in the package)")
    p.add_argument("--seed", type=int, default=d.seed, help="PRNG seed of the episodes")
    p.add_argument("--out", default=None, type=cli.path_arg,
                   help="output folder (CSV, JSON, figures; default runs/sweep, with --demand "
                   "runs/demand)")
    p.add_argument("--overwrite", action="store_true", help="replace the run in --out")
    p.add_argument("--accept-long-run", action="store_true",
                   help=cli.LONG_RUN_HELP)
    p.add_argument("--no-figures", action="store_true", help="write no figures")
    p.add_argument("--no-progress", action="store_true", help="no progress line")
    cli.add_compile_cache_flag(p)
    distributed.add_flags(p)
    return p


def spec_from_args(args: argparse.Namespace) -> SweepSpec:
    """The ``SweepSpec`` the arguments describe; ``InputError`` for anything malformed."""
    cli.check_seed(args.seed)
    on_map = read_map_arg(args.map, args.area, "--area")
    defaults = {"static": sweep_spec.DEFAULT_STATIC, "dynamic": sweep_spec.DEFAULT_DYNAMIC,
                "ppz": sweep_spec.DEFAULT_PPZ}
    try:
        ns = (1,) if args.demand is not None else sweep_spec.parse_int_list(
            sweep_spec.DEFAULT_NS if args.n is None else args.n, "--n", lo=1)
        lists = [sweep_spec.parse_int_list(
            getattr(args, name) or ("0" if on_map else defaults[name]), f"--{name}", lo=0,
            keep_order=True) for name in ("static", "dynamic", "ppz")]
        dens = sweep_spec.zip_densities(*lists)
        default = (demand_spec.DEFAULT_CONTROLLERS if args.demand is not None
                   else controller_names())
        given = ",".join(default) if args.controllers is None else args.controllers
        controllers = tuple(c.strip() for c in given.split(",") if c.strip())
        sizes = {} if args.demand is not None else evidence(args)
        fields = sweep_spec.airspace_fields(on_map, args.map, args.area, args.vertiports)
        spec = SweepSpec(ns=ns, densities=dens, controllers=controllers, **sizes,
                         seed=args.seed, placement=args.placement, **fields)
        sweep_spec.check_spec(spec)
    except ValueError as err:
        raise cli.InputError(str(err)) from err
    if not 0.0 < args.threshold < 1.0:
        raise cli.InputError(f"--threshold must be in (0, 1), got {args.threshold}")
    if args.demand is None and len(spec.ns) < 2:
        raise cli.InputError(f"--n {args.n}: a capacity is read off success against N, so a "
                             "sweep needs at least two UAV counts (e.g. --n 1..20)")
    return spec


def evidence(args: argparse.Namespace) -> dict:
    """``SweepSpec``'s ``episodes`` and ``flights`` from ``--episodes`` and ``--flights``.

    One of the two sizes the cells; neither given: ``DEFAULT_FLIGHTS`` flights per cell.
    """
    if args.flights is not None and args.episodes is not None:
        raise ValueError("give --flights or --episodes, not both (flights per cell, or airspaces "
                         "per cell)")
    if args.episodes is not None:
        return {"episodes": args.episodes}
    return {"flights": sweep_spec.DEFAULT_FLIGHTS if args.flights is None else args.flights}


def describe_evidence(spec: SweepSpec) -> str:
    """``max(ceil(1000 / N), 20) episodes`` or ``100 episodes``: the airspaces of each cell."""
    if spec.flights is None:
        return f"{spec.episodes} episodes"
    return f"max(ceil({spec.flights} / N), {spec.min_episodes}) episodes"


def load_policies(spec: SweepSpec, policy: str | None) -> dict:
    """The loaded policy of every controller label that flies one (``ddpg`` or ``ddpg=RUN``).

    A bare ``ddpg`` flies ``--policy`` (default: the shipped policy). Policies of any layout this
    simulator has are accepted: the rollout engine builds each controller's own observation.
    """
    from jaxuam.runtime.runio import PRETRAINED_DIR, RunError, load_policy_dir

    labels = [c for c in spec.controllers if REGISTRY[split_controller(c)[0]].needs_policy]
    if policy and not any(split_controller(c)[1] is None for c in labels):
        raise cli.InputError(f"--policy {policy} is given but none of the controllers "
                             f"({', '.join(spec.controllers)}) flies it")
    loaded = {}
    try:
        for label in labels:
            run = split_controller(label)[1] or policy
            loaded[label] = load_policy_dir(Path(run) if run else PRETRAINED_DIR)
    except RunError as err:
        raise cli.InputError(str(err)) from err
    return loaded


class SweepProgress:
    """Adapts the sweep's reports ``(done, total, slice, phase)`` to ``cli.Progress``.

    While compiling: programs compiled of all (a reset per UAV class, a flight per slice). While
    flying: the share of all UAV flights (padding included) in the slices that have ended; the
    slices fly one after the other (``jaxuam.sweep.run``).
    """

    def __init__(self, bar: cli.Progress, spec: SweepSpec, n_devices: int):
        from jaxuam.sweep.batch import slice_flights  # imports jax: not before the input checks

        self.bar, self.spec = bar, spec
        self.flights = slice_flights(spec, n_devices)
        self.current = ""

    def __call__(self, done: int, total: int, slice_index: int, phase: str) -> None:
        """Record one report: a program compiled or a slice flown."""
        if phase != self.current:
            self.current = phase
            self.bar.phase(phase)
        n_ctrl = len(self.spec.controllers)
        what = (f"{self.spec.controllers[slice_index % n_ctrl]}, up to "
                f"{self.spec.uav_classes[slice_index // n_ctrl]} UAVs")
        if phase == "compiling":
            self.bar.update(done, total, f"{done}/{total} programs ({what})")
            return
        ended = sum(self.flights[:done])
        self.bar.update(ended, sum(self.flights),
                        f"{done}/{total} slices ({what}), {ended:,d} UAV flights, "
                        f"{ended / max(sum(self.flights), 1):.0%} of all")


def estimate(spec: SweepSpec, policies: dict, devices: list, figures: bool,
             accept_long_run: bool = False) -> tuple[float, float, str]:
    """(bytes, seconds, the seconds' parts in words) of the whole command on ``devices``.

    Compiling (or loading the programs an earlier run kept), flying, and the figures
    (``jaxuam.runtime.sizing``). A sweep whose flying alone cannot fit is refused
    (``TooLargeError``) before its batch is built to find the programs kept.
    """
    from jaxuam.sweep.run import program_plan

    sizing.check_fits("this sweep", *sweep_spec.estimate(spec, len(devices)), accept_long_run)
    plan = program_plan(spec, policies, devices)
    need, fly_s = sweep_spec.estimate(spec, len(devices), [k for *_, k in plan])
    entities = sum(spec.fixed_counts) if spec.scene is not None else None
    compile_s = sizing.sweep_compile(plan, entities or 0)
    kept = sum(k for *_, k in plan)
    names = [split_controller(c)[0] for c in spec.controllers]
    fig_s = sizing.sweep_figures(names, entities, kept == len(plan)) if figures else 0.0
    f = sizing.format_duration
    words = (f"compile {f(compile_s)}, {kept} of {len(plan)} programs kept from an earlier run; "
             f"fly {f(fly_s)}" + (f"; figures {f(fig_s)}" if figures else ""))
    return need, compile_s + fly_s + fig_s, words


def format_table(spec: SweepSpec, rows: list[dict], caps: dict[float, dict]) -> str:
    """Success rate (%) per N, and the capacities, one line per controller and density."""
    from jaxuam.sweep.capacity import WORDS

    head = f"{'controller':<9} {'density':<9} " + " ".join(f"{n:>4d}" for n in spec.ns)
    widths = {t: max([len(f"cap@{t:g}"), *(len(c.label) for c in caps[t].values())])
              for t in caps}
    head += "  " + "  ".join(f"{f'cap@{t:g}':<{widths[t]}}" for t in caps)
    lines = [f"UAV success rate (%) against N; {WORDS}", head]
    for ctrl in spec.controllers:
        for dens in spec.densities:
            by_n = {r["n_uavs"]: r for r in rows
                    if r["controller"] == ctrl and r["density"] == spec.label(dens)}
            cells = " ".join(f"{100 * by_n[n]['success']['rate']:4.0f}" for n in spec.ns)
            label = spec.label(dens)
            capstr = "  ".join(f"{caps[t][(ctrl, label)].label:<{widths[t]}}" for t in caps)
            lines.append(f"{ctrl:<9} {label:<9} {cells}  {capstr}")
    return "\n".join(lines)


def undecidable(rows: list[dict], caps: dict) -> list[str]:
    """Notes on cells too small for the capacity's interval to mean its level.

    One per threshold that some cell has too few flights to tell it from 1 when all arrive (the
    bootstrap sees no spread where every flight arrived), and one if a cell has fewer than
    ``MIN_EPISODES`` airspaces to resample.
    """
    from jaxuam.evaluation.intervals import wilson_interval

    fewest = min(r["uav_flights"] for r in rows)
    best = wilson_interval(fewest, fewest)[0]  # the lower bound when every flight arrives
    notes = []
    for t in caps:
        if best < t:
            need = next(n for n in range(1, 10**6) if wilson_interval(n, n)[0] >= t)
            notes.append(f"note: a cell of {fewest} UAV flights cannot show {t:g} (all arriving "
                         f"gives a Wilson lower 95% bound of {best:.3f}), so the {t:g} "
                         f"capacity's interval understates its uncertainty there; it needs >= {need} "
                         "flights per cell (--flights)")
    few = min(r["episodes"] for r in rows)
    if few < sweep_spec.MIN_EPISODES:
        notes.append(f"note: a cell of {few} airspace(s) gives the capacity's bootstrap over "
                     "airspaces little to resample, so its interval understates the uncertainty; "
                     f"the default sizing flies at least {sweep_spec.MIN_EPISODES} (--episodes)")
    return notes


def summary(spec: SweepSpec, rows: list[dict], caps: dict, outcome: dict, timing: dict,
            policies: dict, devices: list, grid_redone: dict | None = None) -> dict:
    """The JSON summary of a finished sweep.

    ``grid_redone``: airspaces flown again after a neighbour-grid overflow, by slot factor.
    """
    from jaxuam.config import LOS_SEPARATION_M
    from jaxuam.evaluation.intervals import INTERVAL_METHOD
    from jaxuam.sweep.capacity import capacity_json, rule_json

    return {
        "spec": {"ns": spec.ns, "densities": [d.__dict__ for d in spec.densities],
                 "density_labels": [spec.label(d) for d in spec.densities],
                 "controllers": spec.controllers, "episodes": spec.episodes,
                 "flights": spec.flights, "min_episodes": spec.min_episodes,
                 "episodes_per_n": {str(n): spec.episodes_of(n) for n in spec.ns},
                 "area_m": spec.area_m, "height_m": spec.height_m, "map": spec.map_path,
                 "map_sha256": spec.map_sha256,
                 "map_projection_error_m": spec.map_projection_error_m,
                 "seed": spec.seed, "placement": spec.placement,
                 "vertiports": sweep_spec.vertiports_of(spec)},
        "policies": {label: describe_policy(p) for label, p in policies.items()},
        "los_separation_m": LOS_SEPARATION_M,
        "interval": INTERVAL_METHOD,
        "devices": [str(d) for d in devices],
        "pairs": pair_paths(spec),
        "grid_redone": grid_redone or {},
        "timing_s": {**timing, "per_cell": timing["run_s"] / len(spec.cells())},
        "loop_steps": int(outcome["steps"].max()),
        "capacity_rule": rule_json(),
        "capacity": per_100km2(capacity_json(caps), spec.area_m2),
        "cells": rows,
    }


def per_100km2(entries: dict, area_m2: float) -> dict:
    """Capacity entries (N) with their value and interval also as UAVs per 100 km²."""
    for by_key in entries.values():
        for e in by_key:
            e["uavs_per_100km2"] = {k: e[k] * 1e8 / area_m2 for k in ("value", "lo", "hi")}
    return entries


def pair_paths(spec: SweepSpec) -> dict[str, object]:
    """Per UAV class: ``"dense"`` or its neighbour grids' sizes, as first flown.

    The sizes are ``config.NeighbourLimits``' fields; ``sweep.json``'s ``grid_redone`` counts
    the airspaces flown again with more slots.
    """
    out = {}
    for u in spec.uav_classes:
        grids = spec.class_limits(u).neighbours
        out[str(u)] = "dense" if grids is None else dataclasses.asdict(grids)
    return out


def run(args: argparse.Namespace, folder: OutputFolder, spec: SweepSpec | None = None,
        policies: dict | None = None) -> int:
    """Run the sweep ``args`` describe into ``folder``; returns the exit status.

    ``spec`` and ``policies``: those of ``args``, when already checked and loaded.
    """
    spec = spec if spec is not None else spec_from_args(args)
    policies = policies if policies is not None else load_policies(spec, args.policy)
    import jax

    from jaxuam.runtime.speed import slowdown
    from jaxuam.sweep.run import run_batch

    devices = jax.devices()
    writer = distributed.is_writer()
    need, seconds, parts = estimate(spec, policies, devices, not args.no_figures,
                                    args.accept_long_run)
    sizing.check_fits("this sweep", need, seconds, args.accept_long_run)
    if writer:
        folder.claim(overwrite=args.overwrite)
    announce(spec, policies, devices, f"{sizing.format_duration(seconds)} ({parts}), "
             f"{need / 2**30:.1f} GiB")
    bar = cli.Progress(writer and not args.no_progress)
    t0 = time.perf_counter()
    try:
        batch, outcome, timing = run_batch(spec, policies, devices,
                                           SweepProgress(bar, spec, len(devices)))
    finally:
        bar.close()
    timing["slowdown"] = slowdown()  # how loaded the machine was when estimating
    timing["wall_including_compile"] = time.perf_counter() - t0
    if not writer:  # only process 0 writes
        return 0
    write_run(args, folder, spec, policies, devices, (batch, outcome, timing),
              {"estimated_bytes": need, "estimated_s": seconds}, t0)
    folder.finish()
    return 0


def announce(spec: SweepSpec, policies: dict, devices: list, estimated: str) -> None:
    """The lines a sweep prints before it starts: its size, the map, the policies."""
    import jax

    print(f"sweep: {len(spec.cells())} cells ({len(spec.ns)} N x {len(spec.densities)} "
          f"densities x {len(spec.controllers)} controllers) x {describe_evidence(spec)} = "
          f"{spec.airspaces:,d} airspaces, {spec.uav_flights:,d} UAV flights, on "
          f"{len(devices)} device(s) in {jax.process_count()} process(es); estimated "
          f"{estimated}", flush=True)
    if spec.scene is not None:
        print(describe_map(spec), flush=True)
    for label, policy in policies.items():
        print(f"{label} policy: {describe_policy(policy)}", flush=True)


def write_run(args: argparse.Namespace, folder: OutputFolder, spec: SweepSpec, policies: dict,
              devices: list, flown: tuple, estimated: dict, t0: float) -> None:
    """Write and print a flown sweep's tables, figures and times (``flown``: ``run_batch``'s)."""
    from jaxuam.host import peak_rss_bytes
    from jaxuam.runtime.runio import write_csv, write_json
    from jaxuam.sweep.capacity import capacities, fit_curves
    from jaxuam.sweep.stats import cell_stats, flat_row

    batch, outcome, timing = flown
    rows = cell_stats(spec, batch, outcome)
    t_cap = time.perf_counter()
    curves = fit_curves(rows, "n_uavs")
    caps = capacities(curves, list(dict.fromkeys([args.threshold,
                                                  *sweep_spec.DEFAULT_THRESHOLDS])))
    timing["capacity_s"] = time.perf_counter() - t_cap
    redone, programs, slices = (timing.pop(k) for k in ("grid_redone", "programs", "slices"))
    memory = {"estimated_bytes": estimated["estimated_bytes"],
              "peak_rss_compiled_bytes": timing.pop("peak_rss_compiled"),
              "peak_rss_bytes": timing.pop("peak_rss")}
    write_csv(folder.path / "cells.csv", [flat_row(r) for r in rows])
    record = {**summary(spec, rows, caps, outcome, timing, policies, devices, redone),
              "programs": programs, "slices": slices, "memory": memory}
    record["timing_s"]["estimated_s"] = estimated["estimated_s"]
    write_json(folder.path / "sweep.json", record)
    print(format_table(spec, rows, caps))
    for line in undecidable(rows, caps):
        print(line)
    loaded = sum(p["loaded"] for p in programs)
    print(f"compile {timing['compile_s']:.1f} s ({loaded} of {len(programs)} programs loaded from "
          f"the cache), run {timing['run_s']:.1f} s ({1000 * timing['run_s'] / len(rows):.0f} ms "
          f"per cell), wall {timing['wall_including_compile']:.1f} s; wrote cells.csv and "
          f"sweep.json in {folder.path}", flush=True)
    if not args.no_figures:
        t_fig = time.perf_counter()
        paths = write_figures(spec, rows, folder.path, policies, args.threshold,
                              caps[args.threshold], curves)
        record["timing_s"]["figures_s"] = time.perf_counter() - t_fig
        print("figures: " + ", ".join(str(p) for p in paths))
    record["timing_s"]["wall_s"] = time.perf_counter() - t0
    memory["peak_rss_bytes"] = peak_rss_bytes()
    write_json(folder.path / "sweep.json", record)
    print(f"wall {sizing.format_duration(record['timing_s']['wall_s'])} (estimated "
          f"{sizing.format_duration(estimated['estimated_s'])}), peak memory "
          f"{memory['peak_rss_bytes'] / 2**30:.1f} GiB (estimated "
          f"{memory['estimated_bytes'] / 2**30:.1f} GiB)")


def write_figures(spec: SweepSpec, rows: list[dict], out: Path, policies: dict, threshold: float,
                  capacities: dict, curves: dict | None = None) -> list[Path]:
    """Every figure of a sweep; returns their paths.

    Every metric against density (the ``capacities`` at ``threshold`` marked, the fitted success
    ``curves`` drawn on the success figure); the paper's Figures 10
    and 11 from the sweep, 8-9 (crossing) and 12-13 (five UAVs) from recorded flights. The
    recorded flights use the first controller of the sweep that needs a policy, else the first
    controller.
    """
    import jax

    from jaxuam import plots
    from jaxuam.airspace.stages import make_stage
    from jaxuam.control import make_controller
    from jaxuam.evaluation.trajectory import record_episode

    paths = plots.plot_density_metrics(rows, out, threshold, capacities, curves)
    paths += [
        plots.plot_rate_vs_n(rows, "success", "UAV success rate (Fig. 10)", out / "fig10_success.png"),
        plots.plot_rate_vs_n(rows, "collision", "UAV collision rate (Fig. 11)",
                             out / "fig11_collision.png"),
    ]
    if spec.scene is not None:
        return paths + [map_figure(spec, out, policies)]
    name = (list(policies) or list(spec.controllers))[0]
    controller, weights = make_controller(split_controller(name)[0], policies.get(name))
    key = jax.random.PRNGKey(spec.seed)
    limits, params = make_stage("crossing")
    traj = record_episode(limits, params, controller, key, weights)
    paths += plots.plot_crossing(traj, out, f"scenario 1 (crossing), {name} controller")
    dens = spec.densities[len(spec.densities) // 2]
    limits, params = make_stage(
        "swarm", limits_overrides={"max_uavs": 5, "max_static": dens.static,
                                   "max_dynamic": dens.dynamic},
        scenario_overrides={"n_uavs": 5, "n_static": dens.static, "n_dynamic": dens.dynamic,
                            "uniform_placement": int(spec.placement == "uniform")},
    )
    traj = record_episode(limits, params, controller, key, weights)
    paths += plots.plot_swarm(traj, out, f"scenario 2: five UAVs, density {dens.label}, "
                              f"{name} controller")
    return paths


def map_figure(spec: SweepSpec, out: Path, policies: dict) -> Path:
    """The map with the tracks of one episode (the middle N, first density) per controller."""
    from jaxuam import plots
    from jaxuam.sweep.record import record_cell

    n, dens = spec.ns[len(spec.ns) // 2], spec.densities[0]
    trajs = record_cell(spec, dens, n, 0, policies)
    return plots.plot_map_tracks(trajs, out / plots.MAP_FIGURE,
                                 f"{spec.scene.name}: N = {n}, {spec.label(dens)}, episode 0")


def main(argv: list[str] | None = None) -> int:
    """Parse, run, and turn bad input into one line and exit status 2."""
    from jaxuam.runtime.hostdevices import set_cpu_devices

    set_cpu_devices()
    args = parser().parse_args(argv)
    from jaxuam.plots import MAP_FIGURE, METRIC_FIGURES, SWEEP_FIGURES

    folder = OutputFolder(Path(args.out or "runs/sweep"),
                          TABLES + METRIC_FIGURES + SWEEP_FIGURES + (MAP_FIGURE,))

    def go() -> int:
        spec = spec_from_args(args)  # every input check before joining other processes
        demand = None
        if args.demand is not None:
            demand = demand_cli.spec_from_args(args, spec)
        elif args.hours is not None or args.warmup is not None:
            raise cli.InputError("--hours and --warmup size a demand sweep: give --demand too")
        policies = load_policies(spec, args.policy)
        compile_cache.enable(args.no_compile_cache)
        distributed.join(args)
        code = (run(args, folder, spec, policies) if demand is None
                else demand_cli.run(args, demand, policies))
        distributed.leave()
        return code

    return cli.main_wrapper(PROG, go, folder.interrupted)


if __name__ == "__main__":
    sys.exit(main())
