"""Environment throughput: UAV-steps per second with random actions, against the numpy reference.

    python benchmarks/bench_env.py [--steps 200] [--repeats 5] [--devices N] [--quick]

For ``free``, ``dense`` (one UAV per airspace) and ``swarm`` (20 UAVs per airspace) at several
batch sizes, one jitted ``lax.scan`` of ``--steps`` steps draws uniform random actions and steps
every airspace; the batch axis is sharded over the JAX devices (``--devices``, default: one CPU
device per core via ``--xla_force_host_platform_device_count``). Compile time is measured apart
(``lower().compile()``), run time is the median of ``--repeats`` runs. In the same run the numpy
reference model (``jaxuam.reference``, one airspace in a Python loop) is timed on the same stages
and the ratio printed. Output is a markdown table that can be pasted into docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time


def _parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description="jaxuam environment throughput benchmark")
    p.add_argument("--steps", type=int, default=200, help="steps per timed run (default 200)")
    p.add_argument("--repeats", type=int, default=5, help="timed runs per cell; median (default 5)")
    p.add_argument("--devices", type=int, default=os.cpu_count() or 1,
                   help="CPU devices to shard the batch over (default: one per core)")
    p.add_argument("--ref-steps", type=int, default=300, help="reference-model steps per run")
    p.add_argument("--quick", action="store_true", help="small batches only (smoke test)")
    return p.parse_args()


ARGS = _parse()
if "jax" not in sys.modules:
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={ARGS.devices}"

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding  # noqa: E402
from jax.sharding import PartitionSpec as P  # noqa: E402

from jaxuam import reference  # noqa: E402
from jaxuam.airspace.env import AirspaceEnv  # noqa: E402
from jaxuam.airspace.stages import make_stage  # noqa: E402

CASES = {  # stage -> (scenario overrides, batch sizes)
    "free": ({}, [256, 1024, 4096, 16384]),
    "dense": ({}, [256, 1024, 4096, 16384]),
    "swarm": ({"n_uavs": 20}, [32, 128, 512, 2048]),
}


def bench_jax(stage: str, overrides: dict, batch: int, steps: int, repeats: int):
    """Returns (compile s, median run s, UAV-steps/s) for one stage and batch size."""
    limits, params = make_stage(stage, scenario_overrides=overrides)
    env = AirspaceEnv(limits)
    n_uav = int(params.scenario.n_uavs)
    devices = jax.devices()[: ARGS.devices]
    batch = (batch // len(devices)) * len(devices)
    mesh = Mesh(np.array(devices), ("airspace",))
    sharded = NamedSharding(mesh, P("airspace"))
    v_reset = jax.vmap(env.reset, in_axes=(0, None))
    v_step = jax.vmap(env.step, in_axes=(None, 0, 0, None))

    def run(state, key):
        def body(carry, k):
            state, ret, obs_sum = carry
            action = jax.random.uniform(k, (batch, limits.max_uavs, 2), minval=-1.0, maxval=1.0)
            action = jax.lax.with_sharding_constraint(action, sharded)
            obs, state, reward, _, _, _ = v_step(k, state, action, params)
            # Rewards and observations are consumed, so XLA cannot drop any of their work.
            return (state, ret + reward, obs_sum + obs), None

        zeros = jnp.zeros((batch, limits.max_uavs))
        (state, ret, obs_sum), _ = jax.lax.scan(
            body, (state, zeros, jnp.zeros(zeros.shape + (limits.obs_size,))),
            jax.random.split(key, steps),
        )
        # Per-airspace results only (a full reduction of a (B, 1) array is slow on XLA CPU).
        return ret, obs_sum, state.pos

    keys = jax.device_put(jax.random.split(jax.random.PRNGKey(0), batch), sharded)
    _, state0 = jax.jit(v_reset, out_shardings=sharded)(keys, params)
    fn = jax.jit(run, out_shardings=(sharded, sharded, sharded))
    t0 = time.perf_counter()
    compiled = fn.lower(state0, jax.random.PRNGKey(1)).compile()
    compile_s = time.perf_counter() - t0
    times = []
    for i in range(repeats + 1):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(state0, jax.random.PRNGKey(2 + i)))
        if i:  # the first call warms caches; it is not counted
            times.append(time.perf_counter() - t0)
    run_s = statistics.median(times)
    return compile_s, run_s, batch * n_uav * steps / run_s, batch


def bench_reference(stage: str, overrides: dict, steps: int, repeats: int) -> float:
    """Reference-model UAV-steps per second: one airspace, random actions, Python loop.

    An ended UAV costs the reference almost nothing, while the JAX step costs the same for every
    slot; so that both are timed on the same work, the reference airspace is restarted from its
    initial state as soon as any UAV has ended, and every timed step has all its UAVs flying.
    """
    limits, params = make_stage(stage, scenario_overrides=overrides)
    _, state0 = jax.jit(AirspaceEnv(limits).reset)(jax.random.PRNGKey(0), params)
    start = reference.state_from_jax(state0)
    n_uav = int(params.scenario.n_uavs)
    rng = np.random.default_rng(0)
    rates = []
    for _ in range(repeats):
        state = {k: v.copy() for k, v in start.items()}
        actions = rng.uniform(-1.0, 1.0, (steps, limits.max_uavs, 2))
        t0 = time.perf_counter()
        for t in range(steps):
            _, state, _, _, _, _ = reference.step(state, actions[t], limits, params)
            if np.any(state["status"][:n_uav] != reference.FLYING):
                state = {k: v.copy() for k, v in start.items()}
        rates.append(n_uav * steps / (time.perf_counter() - t0))
    return statistics.median(rates)


def cpu_name() -> str:
    """The processor's model name (from /proc/cpuinfo on Linux), or the platform's guess."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main() -> int:
    """Run every case and print the table."""
    dev = jax.devices()
    print(f"machine: {cpu_name()} ({platform.machine()}), {os.cpu_count()} cores; "
          f"jax {jax.__version__}, {len(dev[:ARGS.devices])} x {dev[0].platform} device(s)")
    print(f"random actions, {ARGS.steps} steps per run, median of {ARGS.repeats} runs; "
          "reset not timed; compile time apart\n")
    print("| stage | UAVs/airspace | airspaces | compile s | run s | UAV-steps/s |")
    print("|---|---|---|---|---|---|")
    best = {}
    for stage, (overrides, batches) in CASES.items():
        for b in batches[:2] if ARGS.quick else batches:
            c, r, rate, b_used = bench_jax(stage, overrides, b, ARGS.steps, ARGS.repeats)
            n = overrides.get("n_uavs", 1)
            print(f"| {stage} | {n} | {b_used} | {c:.2f} | {r:.4f} | {rate / 1e6:.2f} M |", flush=True)
            best[stage] = max(best.get(stage, 0.0), rate)
    print("\n| stage | best jaxuam UAV-steps/s | reference (numpy loop) UAV-steps/s | ratio |")
    print("|---|---|---|---|")
    for stage, (overrides, _) in CASES.items():
        ref = bench_reference(stage, overrides, ARGS.ref_steps, max(ARGS.repeats // 2, 1))
        print(f"| {stage} | {best[stage] / 1e6:.2f} M | {ref / 1e3:.1f} k | {best[stage] / ref:.0f}x |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
