"""The sweep's one jitted call: every controller slice flown by the rollout engine, on every device.

The devices may belong to several processes (``jaxuam.runtime.distributed``): every process builds the
same host-side batch, puts its share on its devices, and gathers the whole result.

``shard_map`` runs, on each device, the device's share of every controller slice, one slice after
the other; each slice is one ``jaxuam.evaluation.rollout.fly`` (its own ``while_loop``, compacted
toward the end). The slices come in groups, one per UAV class (``SweepSpec.uav_classes``: each group's
airspaces have as many UAV slots as its largest N needs); every controller slice of a group flies
the same episodes, so they are reset once for all controllers. Counts of UAVs and obstacles are
per-airspace data; the shapes are the group's UAV class and the sweep's largest obstacle counts.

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
from jaxuam.runtime.distributed import gather, global_array
from jaxuam.sweep.batch import Batch, UavClass, build_batch
from jaxuam.sweep.spec import SweepSpec, base_params, split_controller

Progress = Callable[[int, int, int, int], None]
"""``progress(device, slice, step, flying)``, called from inside the loops."""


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


def make_sweep(spec: SweepSpec, controllers: list[Controller], classes: tuple[UavClass, ...],
               devices: list, progress: Progress | None = None, max_steps: int | None = None):
    """Build the jitted ``sweep(keys, counts, weights) -> dict`` over ``devices``.

    ``keys`` (B, 2) and ``counts`` (B, 4) follow ``build_batch``'s layout (its ``classes``);
    ``weights`` holds one entry per controller (its traced parameters, ``None`` for the
    baselines). The result holds, per airspace, ``tally.outcome_arrays`` (padded to the sweep's
    largest N) and ``steps`` (the loop steps of the device). ``max_steps`` cuts the episodes short
    (benchmarks only; default: the model's 800 steps).
    """
    params0, n_uavs = base_params(spec), spec.limits.max_uavs

    def slice_report(device: jax.Array, index: int):
        if progress is None:
            return None
        return lambda t, flying: jax.debug.callback(progress, device, index, t, flying)

    def local(keys, counts, weights):
        device = jax.lax.axis_index("d")
        outs, t_end, row = [], jnp.zeros((), jnp.int32), 0
        for g, uav_class in enumerate(classes):
            limits = spec.class_limits(uav_class.max_uavs)
            # Every controller slice of a group holds the same episodes in the same order
            # (``build_batch``): one reset serves them all.
            first = slice(row, row + uav_class.local)
            params = with_counts(params0, counts[first])
            start = reset_airspaces(limits, keys[first], params)
            for c, controller in enumerate(controllers):
                flown = fly(limits, controller, weights[c], None, params, start=start,
                            max_steps=max_steps, compact=sweep_factors(limits),
                            compact_uavs=sweep_uav_factors(limits),
                            report=slice_report(device, g * len(controllers) + c))
                outs.append(pad_uavs(outcome_arrays(flown), n_uavs))
                t_end = jnp.maximum(t_end, flown.steps)
            row += uav_class.local * len(controllers)
        out = {k: jnp.concatenate([o[k] for o in outs]) for k in outs[0]}
        out["steps"] = jnp.broadcast_to(t_end, out["status"].shape[:1])
        return out

    mesh = Mesh(np.array(devices), ("d",))
    batch_spec = PartitionSpec("d")
    sharded = jax.shard_map(
        local, mesh=mesh, in_specs=(batch_spec, batch_spec, PartitionSpec()),
        out_specs=batch_spec, check_vma=False,
    )
    return jax.jit(sharded), NamedSharding(mesh, batch_spec)


def run_batch(spec: SweepSpec, policies: dict[str, Any], devices: list | None = None,
              progress: Progress | None = None, phase: Callable[[str], None] | None = None,
              ) -> tuple[Batch, dict[str, np.ndarray], dict[str, float]]:
    """Compile and run the sweep; returns the batch layout, per-airspace outcomes and timings (s).

    ``policies`` maps the labels of the controllers that fly a trained policy to their loaded
    ``jaxuam.runtime.runio.Policy``;
    ``phase(name)`` is told when compiling and when flying start. The airspaces whose neighbour
    grids overflowed (``outcome_arrays``' ``neighbour_overflow``) are said so and flown again,
    just those episodes (for every controller: they share one reset), with ``OVERFLOW_FACTOR``
    times the slots, until none does; their results replace the first ones. The timings add up
    every try; ``grid_redone`` maps each slot factor flown again to its airspaces.
    """
    devices = list(devices if devices is not None else jax.devices())
    batch, out, timing = _run_once(spec, policies, devices, progress, phase)
    out = {k: np.array(v) for k, v in out.items()}  # writable: redone rows replace their own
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
                                       devices, None, phase, only)
        redone_at[str(scale)] = int(redo.valid.sum())
        for k in ("compile_s", "run_s"):
            timing[k] += more[k]
        row_of = {(batch.cell[r], batch.episode[r]): r for r in np.flatnonzero(batch.valid)}
        rows = np.flatnonzero(redo.valid)
        at = np.array([row_of[(redo.cell[r], redo.episode[r])] for r in rows])
        for k in out:
            out[k][at] = redone[k][rows]
        over = np.zeros_like(over)
        over[at] = redone.pop("neighbour_overflow")[rows]
    return batch, out, {**timing, "grid_redone": redone_at}


def _run_once(spec: SweepSpec, policies: dict[str, Any], devices: list,
              progress: Progress | None, phase: Callable[[str], None] | None,
              only: set | None = None) -> tuple[Batch, dict[str, np.ndarray], dict[str, float]]:
    """One compile and run of the sweep, or of just the episodes ``only`` (``build_batch``)."""
    phase = phase or (lambda name: None)
    batch = build_batch(spec, len(devices), only)
    built = build_controllers(spec, policies)
    fn, sharding = make_sweep(spec, [c for c, _ in built], batch.classes, devices, progress)
    # Every process holds the whole host-side batch and policies; each puts its share on its
    # devices (one process: the same as a device_put).
    replicated = NamedSharding(sharding.mesh, PartitionSpec())
    weights = jax.tree_util.tree_map(lambda w: global_array(np.asarray(w), replicated),
                                     tuple(w for _, w in built))
    keys = global_array(batch.keys, sharding)
    counts = global_array(batch.counts, sharding)
    t0 = time.perf_counter()
    phase("compiling")
    compiled = fn.lower(keys, counts, weights).compile()
    t1 = time.perf_counter()
    phase("flying")
    out = gather(compiled(keys, counts, weights))
    t2 = time.perf_counter()
    return batch, out, {"compile_s": t1 - t0, "run_s": t2 - t1}
