"""The demand sweep's jitted programs: per demand one reset and one flight per controller.

Per demand (its own UAV slots and stream length, so its own shapes) the airspaces of every
density and episode are one batch, laid out over the devices (``shard_map``); the reset is shared
by the controllers, so they fly the same airspaces on the same streams. An airspace's key depends
on (seed, density, episode) only, the same at every demand; its stream's on the demand too
(``airspace_key``, ``stream_key``). Nothing here depends on the device count but the padding.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxuam.evaluation.demand import fly_demand
from jaxuam.evaluation.rollout import reset_airspaces
from jaxuam.runtime.distributed import gather, global_array
from jaxuam.sweep.demand.spec import DemandSpec
from jaxuam.sweep.run import build_controllers, with_counts
from jaxuam.sweep.spec import Density

DEMAND_TAG = 0x64656D
"""Folded into the seed's key first, so a demand sweep's airspaces are not the burst sweep's."""

Progress = Callable[[int, int, str], None]
"""``progress(done, total, what)``: ``done`` of ``total`` programs flown, the last one named."""


def airspace_key(seed: int, density: Density, episode: int) -> np.ndarray:
    """The key of one airspace's zones: the same for every controller and demand."""
    key = jax.random.fold_in(jax.random.PRNGKey(seed), DEMAND_TAG)
    for v in (density.static, density.dynamic, density.ppz, episode):
        key = jax.random.fold_in(key, v)
    return np.asarray(key)


def stream_key(seed: int, density: Density, episode: int, demand: float) -> np.ndarray:
    """The key of one airspace's stream at ``demand``: the same for every controller."""
    key = jax.random.fold_in(airspace_key(seed, density, episode), 1)
    return np.asarray(jax.random.fold_in(key, round(demand * 1000)))


@dataclass(frozen=True)
class Rows:
    """The batch of one demand, in device order (numpy, B rows; padding repeats the last row)."""

    density: np.ndarray  # (B,) index into spec.sweep.densities
    episode: np.ndarray  # (B,)
    valid: np.ndarray  # (B,) False for padding


def demand_rows(spec: DemandSpec, n_devices: int) -> Rows:
    """Every density's episodes, padded to a multiple of ``n_devices``."""
    dens = np.repeat(np.arange(len(spec.sweep.densities)), spec.episodes)
    eps = np.tile(np.arange(spec.episodes), len(spec.sweep.densities))
    pad = -len(dens) % n_devices
    take = np.concatenate([np.arange(len(dens)), np.full(pad, len(dens) - 1)]).astype(int)
    valid = np.concatenate([np.ones(len(dens), bool), np.zeros(pad, bool)])
    return Rows(dens[take], eps[take], valid)


def _inputs(spec: DemandSpec, rows: Rows, demand: float) -> dict[str, np.ndarray]:
    """The host arrays of one demand's programs: keys, counts (no UAV) and rates."""
    dens = spec.sweep.densities
    keys = np.stack([airspace_key(spec.sweep.seed, dens[d], int(e))
                     for d, e in zip(rows.density, rows.episode, strict=True)])
    skeys = np.stack([stream_key(spec.sweep.seed, dens[d], int(e), demand)
                      for d, e in zip(rows.density, rows.episode, strict=True)])
    counts = np.array([[0, dens[d].static, dens[d].dynamic, dens[d].ppz] for d in rows.density],
                      np.int32)
    rate = np.full(len(rows.valid), spec.rate_per_step(demand), np.float32)
    return {"keys": keys.astype(np.uint32), "skeys": skeys.astype(np.uint32), "counts": counts,
            "rate": rate}


def _outputs(flown) -> dict[str, jax.Array]:
    """The per-airspace arrays a demand program returns (airspaces first)."""
    s, f, w = flown.stream, flown.flights, flown.window
    b = s.depart_step.shape[0]
    out = {"depart_step": s.depart_step, "origin": s.origin, "dest": s.dest, "placed": s.placed,
           "short": s.short,
           "steps": jnp.broadcast_to(flown.steps, (b,)),
           "severity_max": flown.log.pairs.severity_max,
           "placed_zones": jnp.stack([jnp.sum(flown.state.static_active, -1),
                                      jnp.sum(flown.state.dyn_active, -1),
                                      jnp.sum(flown.state.ppz_active, -1)], -1)}
    for name in ("released_step", "slot", "ended_step", "status", "flown_m", "flight_steps",
                 "collided_uav", "collided_obstacle", "held_steps", "no_slot",
                 "beyond_window"):
        out[name] = getattr(f, name)
    for name in ("uav_steps", "held_uav_steps", "conflicts", "los_events", "los_severity_sum",
                 "started", "ended", "airborne"):
        out[f"window_{name}"] = getattr(w, name)
    return out


def _replicated(tree, sharding: NamedSharding):
    """``tree``'s arrays on every device of ``sharding``'s mesh."""
    every = NamedSharding(sharding.mesh, PartitionSpec())
    return jax.tree_util.tree_map(lambda x: global_array(np.asarray(x), every), tree)


def make_programs(spec: DemandSpec, demand: float, controllers: list, devices: list,
                  ) -> tuple[Callable, list[Callable], NamedSharding]:
    """One demand's jitted (reset, [flight per controller], row sharding) over ``devices``."""
    limits, params0 = spec.limits(demand), spec.params
    times, n_flights = spec.times, spec.n_flights(demand)
    mesh = Mesh(np.array(devices), ("d",))
    rows, same = PartitionSpec("d"), PartitionSpec()

    def sharded(fn, in_specs):
        return jax.jit(jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=rows,
                                     check_vma=False))

    def reset(keys, counts):
        return reset_airspaces(limits, keys, with_counts(params0, counts))

    def flight_of(controller):
        def flight(start, skeys, rate, weights):
            flown = fly_demand(limits, controller, weights, skeys, start, params0, rate, times,
                               n_flights)
            return _outputs(flown)
        return flight

    flights = [sharded(flight_of(c), (rows, rows, rows, same)) for c in controllers]
    return sharded(reset, (rows, rows)), flights, NamedSharding(mesh, rows)


def run_demand(spec: DemandSpec, policies: dict, devices: list | None = None,
               progress: Progress | None = None,
               ) -> tuple[Rows, dict[tuple[str, float], dict[str, np.ndarray]], dict]:
    """Compile and fly every (demand, controller); returns rows, outputs by (label, demand), timing.

    The timing holds ``compile_s`` and ``run_s`` (compiling is timed apart: each program is
    compiled ahead of its first call).
    """
    devices = list(devices if devices is not None else jax.devices())
    built = build_controllers(spec.sweep, policies)
    rows = demand_rows(spec, len(devices))
    out, compile_s, run_s, total, done = {}, 0.0, 0.0, len(spec.demands) * len(built), 0
    for demand in spec.demands:
        reset, flights, sharding = make_programs(spec, demand, [c for c, _ in built], devices)
        host = _inputs(spec, rows, demand)
        args = {k: global_array(v, sharding) for k, v in host.items()}
        t0 = time.perf_counter()
        reset_c = reset.lower(args["keys"], args["counts"]).compile()
        compile_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        start = reset_c(args["keys"], args["counts"])
        run_s += time.perf_counter() - t0
        for (label, (_, weights)), flight in zip(zip(spec.sweep.controllers, built, strict=True),
                                                 flights, strict=True):
            w = _replicated(weights, sharding)
            t0 = time.perf_counter()
            program = flight.lower(start, args["skeys"], args["rate"], w).compile()
            t1 = time.perf_counter()
            out[(label, demand)] = gather(program(start, args["skeys"], args["rate"], w))
            compile_s, run_s = compile_s + t1 - t0, run_s + time.perf_counter() - t1
            done += 1
            if progress is not None:
                progress(done, total, f"{label} at {demand:g} flights/h")
    return rows, out, {"compile_s": compile_s, "run_s": run_s}
