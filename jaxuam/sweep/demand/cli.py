"""``sweep_capacity.py --demand R1,R2,...``: the demand sweep's input checks, run, tables, figures.

It shares the burst sweep's parser (``jaxuam.sweep.cli``): the airspace, densities, controllers,
seed and output options mean the same; ``--hours``, ``--warmup`` and ``--episodes`` size it.
Bad input is one line and exit status 2, before anything compiles.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from jaxuam.runtime import cli, sizing
from jaxuam.runtime.folder import OutputFolder
from jaxuam.sweep.demand import spec as demand_spec
from jaxuam.sweep.demand.spec import DemandSpec
from jaxuam.sweep.describe import describe_map, describe_policy
from jaxuam.sweep.spec import vertiports_of

TABLES = ("cells.csv", "demand.json")
"""The tables a demand sweep writes."""

LOAD_KEY = "demand_per_h_100km2"
"""The load a demand sweep's capacity is read against (in log demand, ``sweep.capacity``)."""

DEFAULT_OUT = "runs/demand"
"""Where a demand sweep writes unless ``--out`` says otherwise."""


def add_flags(parser: argparse.ArgumentParser) -> None:
    """The demand sweep's own flags (``--demand``, ``--hours``, ``--warmup``) on the sweep's parser."""
    parser.add_argument("--demand", default=None, metavar="R1,R2,...",
                        help="sustained demand instead of a burst: flights per hour per 100 km^2 "
                        "(Poisson departures; on a map spread over its vertiports by weight), e.g. "
                        f"{demand_spec.DEFAULT_DEMANDS} (docs/demand.md)")
    parser.add_argument("--hours", type=float, default=None,
                        help=f"with --demand: measured hours per airspace (default "
                        f"{demand_spec.DEFAULT_HOURS:g})")
    parser.add_argument("--warmup", type=float, default=None, metavar="HOURS",
                        help=f"with --demand: warm-up hours discarded (default "
                        f"{demand_spec.DEFAULT_WARMUP_H:g})")


def parse_demands(text: str) -> tuple[float, ...]:
    """``250,500,1000`` -> (250.0, 500.0, 1000.0); ``InputError`` for anything else."""
    items = [v.strip() for v in text.split(",")]
    if any(items) and not all(items):
        raise cli.InputError(f"--demand {text}: an empty item between commas; give e.g. "
                             "250,500,1000")
    try:
        values = tuple(float(v) for v in items if v)
    except ValueError as err:
        raise cli.InputError(f"--demand: cannot read {text!r}; give flights per hour per 100 km^2, "
                             "e.g. 250,500,1000") from err
    if not values:
        raise cli.InputError("--demand is empty; give e.g. 250,500,1000")
    if len(values) < 2:
        raise cli.InputError(f"--demand {text}: a capacity is read off success against demand, "
                             "so a demand sweep needs at least two demands (e.g. 250,500,1000)")
    return values


def spec_from_args(args: argparse.Namespace, sweep) -> DemandSpec:
    """The ``DemandSpec`` of ``args`` around the burst spec ``sweep``; ``InputError`` if malformed."""
    if args.n is not None or args.flights is not None:
        raise cli.InputError("--n and --flights size a burst sweep; a demand sweep is sized by "
                             "--demand, --hours, --warmup and --episodes")
    spec = DemandSpec(
        sweep=sweep, demands=parse_demands(args.demand),
        hours=demand_spec.DEFAULT_HOURS if args.hours is None else args.hours,
        warmup_h=demand_spec.DEFAULT_WARMUP_H if args.warmup is None else args.warmup,
        episodes=demand_spec.DEFAULT_EPISODES if args.episodes is None else args.episodes)
    try:
        demand_spec.check_demand_spec(spec)
    except ValueError as err:
        raise cli.InputError(str(err)) from err
    return spec


def format_table(spec: DemandSpec, rows: list[dict], caps: dict) -> str:
    """Success (%), density held and 95th-percentile ground delay per demand; the capacities."""
    from jaxuam.sweep.capacity import WORDS

    p95 = next(k for k in rows[0] if k.startswith("ground_delay_p"))
    by = {(r["controller"], r["density"], r[LOAD_KEY]): r for r in rows}
    demands = " ".join(f"{d:>7g}" for d in spec.demands)
    widths = {t: max([len(f"cap@{t:g}"), *(len(c.label) for c in caps[t].values())])
              for t in caps}
    lines = ["UAV success (%) / UAVs airborne per 100 km² / ground delay p95 (s) against demand "
             "(flights per hour per 100 km²)", WORDS,
             f"{'controller':<9} {'density':<9} {'':<9} {demands}  "
             + "  ".join(f"{f'cap@{t:g}':<{widths[t]}}" for t in caps)]
    for ctrl in spec.sweep.controllers:
        for dens in spec.sweep.densities:
            label = spec.sweep.label(dens)
            cells = [by[(ctrl, label, d)] for d in spec.demands]
            capstr = "  ".join(f"{_label(caps[t].get((ctrl, label))):<{widths[t]}}"
                               for t in caps)
            lines.append(f"{ctrl:<9} {label:<9} {'success':<9} "
                         + " ".join(f"{100 * c['success']['rate']:7.1f}" for c in cells)
                         + f"  {capstr}")
            lines.append(f"{'':<19} {'airborne':<9} "
                         + " ".join(f"{c['density_held_per_100km2']:7.1f}" for c in cells))
            lines.append(f"{'':<19} {'delay p95':<9} " + " ".join(f"{c[p95]:7.0f}" for c in cells))
    return "\n".join(lines)


def _label(cap) -> str:
    """A capacity's table label, ``-`` where there is none (``capacity.missing``)."""
    return "-" if cap is None else cap.label


def warnings(rows: list[dict]) -> list[str]:
    """One line per kind of bookkeeping trouble in any cell (slot overflow, short streams, ...)."""
    notes = []
    for key, what in (("no_slot", "measured flight(s) found no free UAV slot and waited (slot "
                       "overflow: their delay holds the wait)"),
                      ("beyond_window", "measured flight(s) waited beyond the departure "
                       "window (more flights due at once than airspace.slots.DEPARTURE_WINDOW: "
                       "their delay holds the wait)"),
                      ("not_released", "measured flight(s) never took off before the run's cap "
                       "(the ground delay is of the flights that took off: a lower bound)"),
                      ("stream_short", "airspace(s) needed more stream slots than sized: their "
                       "streams end early"),
                      ("unfinished", "measured flight(s) had not ended at the run's cap (counted "
                       "as time-outs)"),
                      ("unplaced", "flight(s) had no endpoint clear of the zones and never flew")):
        total = sum(r[key] for r in rows)
        if total:
            notes.append(f"note: {total} {what}")
    empty = [f"{r['controller']} {r['density']} at {r[LOAD_KEY]:g}" for r in rows
             if r["measured_flights"] == 0]
    if empty:
        notes.append(f"note: {len(empty)} cell(s) measured no flight, so no success and no "
                     f"part in a capacity ({'; '.join(empty)}): a longer --hours or more "
                     "--episodes measures more")
    return notes


def summary(spec: DemandSpec, rows: list[dict], caps: dict, timing: dict, policies: dict,
            devices: list) -> dict:
    """The JSON record of a finished demand sweep."""
    from jaxuam.evaluation.intervals import INTERVAL_METHOD
    from jaxuam.sweep.capacity import capacity_json, rule_json

    sw, times = spec.sweep, spec.times
    return {
        "spec": {"demands_per_h_100km2": list(spec.demands), "hours": spec.hours,
                 "warmup_h": spec.warmup_h, "episodes": spec.episodes,
                 "densities": [d.__dict__ for d in sw.densities],
                 "density_labels": [sw.label(d) for d in sw.densities],
                 "controllers": sw.controllers, "area_m": sw.area_m, "height_m": sw.height_m,
                 "map": sw.map_path, "map_sha256": sw.map_sha256, "seed": sw.seed,
                 "placement": sw.placement,
                 "vertiports": vertiports_of(sw),
                 "steps": {"warmup": times.warmup_steps, "horizon": times.horizon_steps,
                           "cap": times.cap_steps, "flight_time_out": times.max_flight_steps},
                 "uav_slots": {f"{d:g}": spec.slots(d) for d in spec.demands},
                 "stream_slots": {f"{d:g}": spec.n_flights(d) for d in spec.demands},
                 "mean_trip_s_for_sizing": spec.mean_trip_s()},
        "policies": {label: describe_policy(p) for label, p in policies.items()},
        "interval": INTERVAL_METHOD,
        "devices": [str(d) for d in devices],
        "timing_s": timing,
        "capacity_rule": rule_json(),
        "capacity": capacity_json(caps),
        "cells": rows,
    }


def announce(spec: DemandSpec, devices: list, estimated: str) -> None:
    """The line a demand sweep prints before it starts: its size, slots, devices, estimate."""
    sw, times = spec.sweep, spec.times
    print(f"demand sweep: {len(spec.cells())} cells ({len(spec.demands)} demands x "
          f"{len(sw.densities)} densities x {len(sw.controllers)} controllers) x {spec.episodes} "
          f"airspaces = {spec.airspaces:,d} airspaces of {spec.warmup_h:g} h warm-up + "
          f"{spec.hours:g} h measured ({times.horizon_steps:,d} steps, at most "
          f"{times.cap_steps:,d}); UAV slots "
          + ", ".join(f"{spec.slots(d)} at {d:g}" for d in spec.demands)
          + f" flights/h per 100 km²; on {len(devices)} device(s); estimated {estimated}",
          flush=True)
    if sw.scene is not None:
        print(describe_map(sw) + ("; vertiports sequenced" if sw.scene.sequenced else ""),
              flush=True)


def run(args: argparse.Namespace, spec: DemandSpec, policies: dict) -> int:
    """Fly the demand sweep ``spec`` and write it to ``--out``; returns the exit status."""
    import jax

    from jaxuam.host import peak_rss_bytes
    from jaxuam.plots import MAP_FIGURE
    from jaxuam.runtime import distributed
    from jaxuam.runtime.runio import write_csv, write_json
    from jaxuam.sweep.capacity import capacities, fit_curves, missing
    from jaxuam.sweep.demand.figures import FIGURES, write_figures
    from jaxuam.sweep.demand.run import run_demand
    from jaxuam.sweep.demand.stats import cell_stats
    from jaxuam.sweep.spec import DEFAULT_THRESHOLDS
    from jaxuam.sweep.stats import flat_row

    folder = OutputFolder(Path(args.out or DEFAULT_OUT),
                          TABLES + FIGURES + (MAP_FIGURE,))
    devices = jax.devices()
    need, seconds = demand_spec.estimate(spec, len(devices))
    sizing.check_fits("this demand sweep", need, seconds, args.accept_long_run)
    writer = distributed.is_writer()
    if writer:
        folder.claim(overwrite=args.overwrite)
    announce(spec, devices, f"{sizing.format_duration(seconds)}, {need / 2**30:.1f} GiB")
    bar = cli.Progress(writer and not args.no_progress)
    t0 = time.perf_counter()
    bar.phase("compiling and flying")
    try:
        rows, outs, timing = run_demand(
            spec, policies, devices, lambda done, total, what: bar.update(
                done, total, f"{done}/{total} programs ({what})"))
    finally:
        bar.close()
    timing["wall_including_compile"] = time.perf_counter() - t0
    if not writer:
        return 0
    table = cell_stats(spec, rows, outs)
    thresholds = list(dict.fromkeys([DEFAULT_THRESHOLDS[1], args.threshold]))
    curves = fit_curves(table, LOAD_KEY, log_load=True)
    caps = capacities(curves, thresholds)
    write_csv(folder.path / "cells.csv", [flat_row(r) for r in table])
    record = summary(spec, table, caps, timing, policies, devices)
    write_json(folder.path / "demand.json", record)
    print(format_table(spec, table, caps))
    for line in warnings(table) + missing(table, curves):
        print(line)
    print(f"compile {timing['compile_s']:.1f} s, run {timing['run_s']:.1f} s, wall "
          f"{timing['wall_including_compile']:.1f} s; wrote cells.csv and demand.json in "
          f"{folder.path}", flush=True)
    if not args.no_figures:
        paths = write_figures(table, folder.path, thresholds[0], caps[thresholds[0]], curves)
        print("figures: " + ", ".join(str(p) for p in paths))
    record["timing_s"]["wall_s"] = time.perf_counter() - t0
    record["memory"] = {"estimated_bytes": need, "peak_rss_bytes": peak_rss_bytes()}
    write_json(folder.path / "demand.json", record)
    print(f"wall {sizing.format_duration(record['timing_s']['wall_s'])} (estimated "
          f"{sizing.format_duration(seconds)}), peak memory "
          f"{record['memory']['peak_rss_bytes'] / 2**30:.1f} GiB (estimated {need / 2**30:.1f} GiB)")
    folder.finish()
    return 0
