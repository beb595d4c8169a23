"""Where a sweep's first compile goes: per program, seconds tracing, lowering and in XLA.

Builds the programs of ``sweep_capacity.py SWEEP_ARGS`` (every UAV class's reset and each
controller's flight) and compiles each one in three timed steps, with no compilation cache and
no program cache: ``trace``, ``lower`` and XLA's ``compile``. Also prints the process's CPU
time over wall time of each program (above 1: XLA used more than one core). Nothing is flown.

    python benchmarks/bench_compile.py                    # the default sweep, --n 1..20
    python benchmarks/bench_compile.py -- --n 1..4 --controllers straight,mvp
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("JAXUAM_COMPILE_CACHE", "off")  # before jaxuam turns a cache on


def timed(fn, *args) -> tuple[object, float, float]:
    """(result, wall seconds, process CPU seconds) of ``fn(*args)``."""
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn(*args)
    return out, time.perf_counter() - w0, time.process_time() - c0


def compile_steps(fn, args: tuple) -> tuple[object, dict]:
    """``fn`` compiled for ``args`` in three timed steps: (the program, seconds per step)."""
    traced, trace_s, trace_c = timed(fn.trace, *args)
    lowered, lower_s, lower_c = timed(traced.lower)
    program, xla_s, xla_c = timed(lowered.compile)
    wall = trace_s + lower_s + xla_s
    return program, {"trace": trace_s, "lower": lower_s, "xla": xla_s,
                     "cpu_per_wall": (trace_c + lower_c + xla_c) / max(wall, 1e-9)}


def main(argv: list[str] | None = None) -> int:
    """Print one table row per program, then the totals."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweep_args", nargs="*", help="sweep_capacity.py flags (after --)")
    args = p.parse_args(argv)
    from jaxuam.runtime.hostdevices import set_cpu_devices

    set_cpu_devices()
    import jax

    from jaxuam.sweep import cli as sweep_cli
    from jaxuam.sweep.batch import build_batch
    from jaxuam.sweep.run import build_controllers, make_sweep

    sweep_args = sweep_cli.parser().parse_args(args.sweep_args or ["--n", "1..20"])
    spec = sweep_cli.spec_from_args(sweep_args)
    policies = sweep_cli.load_policies(spec, sweep_args.policy)
    devices = jax.devices()
    batch = build_batch(spec, len(devices))
    built = build_controllers(spec, policies)
    sweep = make_sweep(spec, [c for c, _ in built], batch.classes, devices)
    inputs = sweep.inputs(batch, tuple(w for _, w in built))
    print(f"`sweep_capacity.py {' '.join(args.sweep_args) or '--n 1..20'}`, {len(devices)} "
          "device(s), no caches\n")
    print("| class (slots) | program | trace (s) | lower (s) | XLA (s) | CPU / wall |")
    print("|---|---|---:|---:|---:|---:|")
    totals = {"trace": 0.0, "lower": 0.0, "xla": 0.0}
    for g, (keys, counts, weights) in enumerate(inputs):
        reset, t = compile_steps(sweep.resets[g], (keys, counts))
        start = jax.tree_util.tree_map(
            lambda a, sh: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=sh),
            reset.out_info, reset.output_shardings)
        times = [("reset", t)]
        for c, label in enumerate(spec.controllers):
            fn = sweep.flights[g * sweep.n_controllers + c]
            times.append((label, compile_steps(fn, (start, counts, weights[c]))[1]))
        for name, t in times:
            for k in totals:
                totals[k] += t[k]
            print(f"| {batch.classes[g].max_uavs} | {name} | {t['trace']:.1f} | {t['lower']:.1f} | "
                  f"{t['xla']:.1f} | {t['cpu_per_wall']:.2f} |", flush=True)
    print(f"\ntotal: trace {totals['trace']:.1f} s, lower {totals['lower']:.1f} s, "
          f"XLA {totals['xla']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
