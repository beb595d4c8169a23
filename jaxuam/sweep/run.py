"""The sweep's jitted programs: every controller slice flown by the rollout engine, on every device.

The devices may belong to several processes (``jaxuam.runtime.distributed``): every process builds the
same host-side batch, puts its share on its devices, and gathers the whole result.

The slices come in groups, one per UAV class (``SweepSpec.uav_classes``: each group's airspaces have
as many UAV slots as its largest N needs); every controller slice of a group flies the same
episodes, so they are reset once for all controllers. A class's reset and each of its slices is one
jitted ``shard_map`` program: on each device, the device's share of every cell of the class (all
its N and densities batched), one ``jaxuam.evaluation.rollout.fly`` (its own ``while_loop``,
compacted toward the end). The programs run one after the other, queued without waiting; the host
gathers each slice's results as it ends and reports progress then, so no program calls back into
Python, and every one can be kept by the persistent compilation cache. Counts of UAVs and obstacles
are per-airspace data; the shapes are the group's UAV class and the sweep's largest obstacle counts.

Determinism: the results are the same on any number of devices (tested; measured bit for bit
on 1 and 2 devices over 18,000 UAV flights, flown distances included). An earlier layout, all
slices in one loop under ``lax.cond``, differed between 1 and 2 devices in the last float bit of
some positions, so the path efficiency is still reported rounded (``tally.EFFICIENCY_DIGITS``).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxuam.config import EnvParams
from jaxuam.control import Controller, make_controller
from jaxuam.evaluation.compaction import sweep_factors, sweep_uav_factors
from jaxuam.evaluation.neighbourhood import OVERFLOW_FACTOR
from jaxuam.evaluation.rollout import fly, reset_airspaces
from jaxuam.evaluation.tally import outcome_arrays, pad_uavs
from jaxuam.host import peak_rss_bytes
from jaxuam.runtime import program_cache
from jaxuam.runtime.distributed import gather, global_array
from jaxuam.sweep.batch import Batch, UavClass, build_batch
from jaxuam.sweep.spec import SweepSpec, base_params, split_controller

Progress = Callable[[int, int, int, str], None]
"""``progress(done, total, slice, phase)``: ``done`` of ``total`` programs compiled or slices flown
(``phase`` "compiling" or "flying"), ``slice`` the index of the last one."""


def with_counts(params: EnvParams, counts: jax.Array) -> EnvParams:
    """``params`` with per-airspace entity counts (``counts`` (B, 4): n_uavs, static, dyn, ppz)."""
    sc = params.scenario.replace(
        n_uavs=counts[:, 0], n_static=counts[:, 1], n_dynamic=counts[:, 2], n_ppz=counts[:, 3]
    )
    return params.replace(scenario=sc)


def build_controllers(spec: SweepSpec, policies: dict[str, Any]) -> list[tuple[Controller, Any]]:
    """``(controller, weights)`` of every controller of the sweep, in order.

    ``policies`` maps a controller label (``ddpg`` or ``ddpg=RUN``) to its loaded policy.
    """
    return [make_controller(split_controller(label)[0], policies.get(label))
            for label in spec.controllers]


RESET, FLIGHT = "sweep-reset", "sweep-flight"
"""The names of the sweep's programs in the program cache."""


@dataclasses.dataclass
class Sweep:
    """The sweep's jitted programs over ``devices``: one reset per UAV class, one flight per slice.

    Slice ``g * n_controllers + c`` (``build_batch``'s layout) is controller ``c`` flying UAV class
    ``g``'s airspaces from that class's one reset. Each program is its own call, with no Python
    callback inside, so JAX's persistent compilation cache can keep it
    (``jaxuam.runtime.compile_cache``), and progress is reported between them.
    """

    resets: list  # per class: jitted (keys, counts) -> AirspaceState
    flights: list  # per slice: jitted (start, counts, weights) -> outcome dict
    sharding: NamedSharding
    n_controllers: int
    reset_parts: list  # per class: what its reset is built from (``program_cache`` keys)
    flight_parts: list  # per slice: what its flight is built from

    def inputs(self, batch: Batch, weights: tuple) -> list[tuple]:
        """Per class: its (keys, counts) laid out on the devices; per controller its weights."""
        replicated = NamedSharding(self.sharding.mesh, PartitionSpec())
        put = [jax.tree_util.tree_map(lambda w: global_array(np.asarray(w), replicated), w)
               for w in weights]
        out = []
        for g in range(len(self.resets)):
            rows = batch.slice_rows(g * self.n_controllers)  # every slice of a class: same rows
            out.append((global_array(batch.keys[rows], self.sharding),
                        global_array(batch.counts[rows], self.sharding), put))
        return out

    def compile(self, inputs: list[tuple], progress: Progress | None = None,
                ) -> tuple[Sweep, list[dict]]:
        """(the same sweep with every program compiled, a record per program).

        A record: ``program`` (the controller's index, -1 for the class's reset), ``uav_class``
        (its index), ``s`` (seconds to compile or load), ``loaded`` (kept from an earlier run,
        ``program_cache``), ``peak_rss`` (the process's peak memory so far, bytes) and
        ``xla_bytes`` (what XLA says the program holds while it runs, ``xla_bytes``).
        ``progress`` is told after each program.
        """
        total = len(self.resets) + len(self.flights)
        resets, flights, log = [], [], []
        keys_of = self.keys(inputs)

        def build(kind: str, fn, args, g: int, what: int):
            t0 = time.perf_counter()
            program, loaded = program_cache.compiled(kind, keys_of[len(log)][1], fn, args)
            log.append({"program": what, "uav_class": g, "s": time.perf_counter() - t0,
                        "loaded": loaded, "peak_rss": peak_rss_bytes(),
                        "xla_bytes": xla_bytes(program, len(self.sharding.mesh.devices.flat))})
            if progress is not None:
                progress(len(log), total, g * self.n_controllers + max(what, 0), "compiling")
            return program

        if progress is not None:
            progress(0, total, 0, "compiling")
        for g, (keys, counts, weights) in enumerate(inputs):
            resets.append(build(RESET, self.resets[g], (keys, counts), g, -1))
            # The reset's own output shardings (XLA replicates the arrays of size 0).
            start = jax.tree_util.tree_map(
                lambda a, sh: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=sh),
                resets[-1].out_info, resets[-1].output_shardings)
            for c in range(self.n_controllers):
                k = g * self.n_controllers + c
                flights.append(build(FLIGHT, self.flights[k], (start, counts, weights[c]), g, c))
        return dataclasses.replace(self, resets=resets, flights=flights), log

    def keys(self, inputs: list[tuple]) -> list[tuple[str, str]]:
        """``(name, program_cache key)`` of every program, in compile order (a reset, its flights).

        A flight's key holds its reset's: the reset fixes the airspaces' shapes it starts from.
        """
        out = []
        for g, (keys, counts, weights) in enumerate(inputs):
            reset = program_cache.program_key(RESET, self.reset_parts[g], (keys, counts))
            out.append((RESET, reset))
            for c in range(self.n_controllers):
                parts = (*self.flight_parts[g * self.n_controllers + c], reset)
                out.append((FLIGHT, program_cache.program_key(FLIGHT, parts, (counts, weights[c]))))
        return out

    def kept(self, inputs: list[tuple]) -> list[bool]:
        """Per program (``keys``' order): kept by an earlier run, so it will be loaded."""
        return [program_cache.is_kept(name, key) for name, key in self.keys(inputs)]

    def __call__(self, inputs: list[tuple], progress: Progress | None = None,
                 log: list | None = None) -> list[dict[str, np.ndarray]]:
        """Fly every slice; returns each slice's outcome (whole arrays, in slice order).

        ``log`` gets a record per slice as it ends: ``slice``, ``s`` (seconds since flying
        started) and ``peak_rss`` (the process's peak memory so far, bytes).
        """
        outs, total, t0 = [], len(self.flights), time.perf_counter()
        if progress is not None:
            progress(0, total, 0, "flying")
        for g, (keys, counts, weights) in enumerate(inputs):
            start = self.resets[g](keys, counts)
            flown = [self.flights[g * self.n_controllers + c](start, counts, weights[c])
                     for c in range(self.n_controllers)]
            del start  # freed once its last slice has flown
            for c in range(self.n_controllers):
                outs.append(gather(flown[c]))
                flown[c] = None  # the device copy goes as soon as the host holds it
                if log is not None:
                    log.append({"slice": len(outs) - 1, "s": time.perf_counter() - t0,
                                "peak_rss": peak_rss_bytes()})
                if progress is not None:
                    progress(len(outs), total, g * self.n_controllers + c, "flying")
        return outs


def make_sweep(spec: SweepSpec, controllers: list[Controller], classes: tuple[UavClass, ...],
               devices: list, max_steps: int | None = None) -> Sweep:
    """Build the sweep's programs over ``devices`` (``Sweep``; none compiled yet).

    A class's reset takes its ``keys`` (B, 2) and ``counts`` (B, 4) (``build_batch``'s rows of
    the class's first slice); a slice's flight takes the reset airspaces, the counts and its
    controller's traced weights (``None`` for the baselines). A flight returns, per airspace,
    ``tally.outcome_arrays`` (padded to the sweep's largest N) and ``steps`` (the loop steps of
    the slice on its device). ``max_steps`` cuts the episodes short (benchmarks only; default: the
    model's 800 steps).
    """
    params0, n_uavs = base_params(spec), spec.limits.max_uavs
    mesh = Mesh(np.array(devices), ("d",))
    rows, same = PartitionSpec("d"), PartitionSpec()

    def sharded(fn, in_specs):
        return jax.jit(jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=rows,
                                     check_vma=False))

    def reset_of(limits):
        return lambda keys, counts: reset_airspaces(limits, keys, with_counts(params0, counts))

    def flight_of(limits, controller):
        def flight(start, counts, weights):
            flown = fly(limits, controller, weights, None, with_counts(params0, counts),
                        start=start, max_steps=max_steps, compact=sweep_factors(limits),
                        compact_uavs=sweep_uav_factors(limits))
            out = pad_uavs(outcome_arrays(flown), n_uavs)
            out["steps"] = jnp.broadcast_to(flown.steps, out["status"].shape[:1])
            return out
        return flight

    resets, flights, reset_parts, flight_parts = [], [], [], []
    for uav_class in classes:
        limits = spec.class_limits(uav_class.max_uavs)
        resets.append(sharded(reset_of(limits), (rows, rows)))
        reset_parts.append((limits, params0))
        for controller in controllers:
            flights.append(sharded(flight_of(limits, controller), (rows, rows, same)))
            flight_parts.append((limits, params0, controller, max_steps, n_uavs,
                                 sweep_factors(limits), sweep_uav_factors(limits)))
    return Sweep(resets, flights, NamedSharding(mesh, rows), len(controllers), reset_parts,
                 flight_parts)


def program_plan(spec: SweepSpec, policies: dict[str, Any], devices: list,
                 ) -> list[tuple[str | None, int, bool]]:
    """Per program of the sweep, in compile order: (controller, loops, kept by an earlier run).

    A flight compiles one loop per stage it flies (``compaction``); a class's reset has
    controller ``None`` and no loop. Nothing is traced or compiled: for the estimate.
    """
    batch = build_batch(spec, len(devices))
    built = build_controllers(spec, policies)
    sweep = make_sweep(spec, [c for c, _ in built], batch.classes, devices)
    kept = sweep.kept(sweep.inputs(batch, tuple(w for _, w in built)))
    names = [split_controller(label)[0] for label in spec.controllers]
    plan = []
    for uav_class in batch.classes:
        limits = spec.class_limits(uav_class.max_uavs)
        stages = 1 + len(sweep_factors(limits)) + len(sweep_uav_factors(limits))
        plan += [(None, 0)] + [(name, stages) for name in names]
    return [(c, loops, k) for (c, loops), k in zip(plan, kept, strict=True)]


def assemble(batch: Batch, outs: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The slices' outcomes as whole-batch arrays in ``batch``'s row order."""
    whole = {k: np.zeros((len(batch.valid),) + v.shape[1:], v.dtype) for k, v in outs[0].items()}
    for index, out in enumerate(outs):
        at = batch.slice_rows(index)
        for k, v in out.items():
            whole[k][at] = v
    return whole


def run_batch(spec: SweepSpec, policies: dict[str, Any], devices: list | None = None,
              progress: Progress | None = None,
              ) -> tuple[Batch, dict[str, np.ndarray], dict[str, float]]:
    """Compile and run the sweep; returns the batch layout, per-airspace outcomes and timings (s).

    ``policies`` maps the labels of the controllers that fly a trained policy to their loaded
    ``jaxuam.runtime.runio.Policy``; ``progress`` is told of every program compiled and every
    slice flown (``Progress``). The airspaces whose neighbour
    grids overflowed (``outcome_arrays``' ``neighbour_overflow``) are said so and flown again,
    just those episodes (for every controller: they share one reset), with ``OVERFLOW_FACTOR``
    times the slots, until none does; their results replace the first ones. The timings add up
    every try; ``grid_redone`` maps each slot factor flown again to its airspaces.
    """
    devices = list(devices if devices is not None else jax.devices())
    batch, out, timing = _run_once(spec, policies, devices, progress)
    over = out.pop("neighbour_overflow") & batch.valid
    redone_at, scale = {}, spec.grid_scale
    while over.any():
        cells = spec.cells()
        only = {(cells[batch.cell[r]][1], cells[batch.cell[r]][2], int(batch.episode[r]))
                for r in np.flatnonzero(over)}
        scale *= OVERFLOW_FACTOR
        print(f"sweep: the neighbour grids overflowed in {int(over.sum())} airspace(s) (a strip "
              f"held more entities than its slots): flying those {len(only)} episode(s) again "
              f"with {scale}x the slots", file=sys.stderr, flush=True)
        redo, redone, more = _run_once(dataclasses.replace(spec, grid_scale=scale), policies,
                                       devices, progress, only)
        redone_at[str(scale)] = int(redo.valid.sum())
        for k in ("compile_s", "run_s"):
            timing[k] += more[k]
        timing["programs"] += more["programs"]
        timing["slices"] += more["slices"]
        timing["peak_rss"] = more["peak_rss"]
        row_of = {(batch.cell[r], batch.episode[r]): r for r in np.flatnonzero(batch.valid)}
        rows = np.flatnonzero(redo.valid)
        at = np.array([row_of[(redo.cell[r], redo.episode[r])] for r in rows])
        for k in out:
            out[k][at] = redone[k][rows]
        over = np.zeros_like(over)
        over[at] = redone.pop("neighbour_overflow")[rows]
    return batch, out, {**timing, "grid_redone": redone_at}


def _run_once(spec: SweepSpec, policies: dict[str, Any], devices: list,
              progress: Progress | None, only: set | None = None,
              ) -> tuple[Batch, dict[str, np.ndarray], dict[str, float]]:
    """One compile and run of the sweep, or of just the episodes ``only`` (``build_batch``)."""
    batch = build_batch(spec, len(devices), only)
    built = build_controllers(spec, policies)
    sweep = make_sweep(spec, [c for c, _ in built], batch.classes, devices)
    # Every process holds the whole host-side batch and policies; each puts its share on its
    # devices (one process: the same as a device_put).
    inputs = sweep.inputs(batch, tuple(w for _, w in built))
    t0 = time.perf_counter()
    compiled, programs = sweep.compile(inputs, progress)
    t1 = time.perf_counter()
    check_programs_fit(programs)
    compile_rss, slices = peak_rss_bytes(), []
    out = assemble(batch, compiled(inputs, progress, slices))
    t2 = time.perf_counter()
    return batch, out, {"compile_s": t1 - t0, "run_s": t2 - t1, "programs": programs,
                        "slices": slices, "peak_rss_compiled": compile_rss,
                        "peak_rss": peak_rss_bytes()}


def xla_bytes(program, n_devices: int) -> int | None:
    """Bytes ``program`` holds while it runs on all its devices, by XLA's memory analysis.

    Its arguments, outputs and temporaries on one device, times the devices (the CPU devices
    share the machine's memory); ``None`` where the backend does not say.
    """
    try:
        use = program.memory_analysis()
    except (NotImplementedError, RuntimeError, AttributeError):
        return None
    if use is None:
        return None
    return n_devices * int(use.temp_size_in_bytes + use.argument_size_in_bytes
                           + use.output_size_in_bytes)


def check_programs_fit(programs: list[dict]) -> None:
    """``TooLargeError`` before flying when a program would not fit beside what the process holds.

    The estimate (``sizing``) is made from shapes before anything compiles; once compiled, XLA
    says what each program holds (``xla_bytes``): the largest of them, beside this process's
    resident memory now, must fit in ``sizing.MEMORY_SHARE`` of the memory available.
    """
    from jaxuam.runtime import sizing

    largest = max((p["xla_bytes"] or 0 for p in programs), default=0)
    have = sizing.available_memory_bytes()
    if largest > sizing.MEMORY_SHARE * have:
        raise sizing.TooLargeError(
            f"this sweep's largest program holds {largest / 2**30:,.1f} GiB while it runs "
            f"(XLA's memory analysis, once compiled) but {have / 2**30:.1f} GiB is available; "
            "make it smaller (fewer --flights, --episodes or N)")
