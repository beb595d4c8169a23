"""Training throughput: env steps/s, gradient updates/s, the update's share of matmul peak.

    python benchmarks/bench_train.py [--repeats 5] [--preset default]

In one run, on this machine:
1. the fused training chunk of the chosen preset (``make_train``; stage ``free``): environment
   steps per second and gradient updates per second, compile time apart, median of ``--repeats``;
2. the update step alone (sample a batch + one DDPG update, jitted, scanned 200 times): its
   floating-point rate from XLA's own cost analysis, as a share of
3. the dense matrix-multiply peak measured with a large ``jnp.dot`` (float32);
4. the same update driven one step at a time from a Python loop (the usual non-fused way).
Prints markdown that can be pasted into the README.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import jax
import jax.numpy as jnp

from jaxuam.agents.ddpg import DDPG
from jaxuam.agents.replay import sample
from jaxuam.config import make_stage
from jaxuam.training.config import TrainConfig
from jaxuam.training.loop import make_train
from jaxuam.training.presets import PRESETS


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def matmul_peak(n: int, repeats: int) -> float:
    """Measured float32 matmul rate, FLOP/s, for an ``n x n`` by ``n x n`` product."""
    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.PRNGKey(1), (n, n), jnp.float32)
    f = jax.jit(jnp.dot)
    jax.block_until_ready(f(a, b))
    return 2.0 * n**3 / _median_time(lambda: f(a, b), repeats)


def main() -> int:
    """Run the benchmark and print the tables."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="default", choices=sorted(PRESETS))
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--updates-per-step", type=int, default=4)
    p.add_argument("--matmul-n", type=int, default=4096)
    args = p.parse_args()
    ddpg = PRESETS[args.preset]
    if args.preset == "paper":
        ddpg = ddpg.replace(buffer_size=200_000)  # the rate does not depend on the capacity
    ddpg = ddpg.replace(updates_per_step=args.updates_per_step)
    cfg = TrainConfig(stage="free", n_envs=args.envs, chunk_steps=100, learning_starts=1, ddpg=ddpg)
    limits, params = make_stage("free")
    print(f"jax {jax.__version__} on {os.cpu_count()} cores, {len(jax.devices())} device(s); preset "
          f"{args.preset}: hidden {ddpg.hidden}, batch {ddpg.batch_size}, {cfg.n_envs} airspaces, "
          f"{ddpg.updates_per_step} updates per step; median of {args.repeats}\n")

    # 1. The fused training chunk.
    init, chunk = make_train(cfg, limits)
    ts = jax.jit(init)(jax.random.PRNGKey(0), params)
    chunk_j = jax.jit(chunk)
    t0 = time.perf_counter()
    compiled = chunk_j.lower(ts, params).compile()
    compile_s = time.perf_counter() - t0
    ts, _ = compiled(ts, params)  # fill the buffer past learning_starts
    state = {"ts": ts}

    def run_chunk():
        state["ts"], m = compiled(state["ts"], params)
        return m

    t_chunk = _median_time(run_chunk, args.repeats)
    env_rate = cfg.chunk_steps * cfg.n_envs / t_chunk
    upd_rate = cfg.chunk_steps * ddpg.updates_per_step / t_chunk

    # 2. The update step alone, scanned inside jit, and its FLOPs from XLA's cost analysis.
    learner = DDPG(ddpg, limits.obs_size)
    agent = learner.init(jax.random.PRNGKey(1))
    buf = state["ts"].buffer
    n_scan = 200

    def one(agent, key):
        agent, m = learner.update(agent, sample(buf, key, ddpg.batch_size))
        return agent, m["critic_loss"]

    def single(agent, key):
        return one(agent, key)

    scanned = jax.jit(lambda a, k: jax.lax.scan(one, a, jax.random.split(k, n_scan)))
    keys = jax.random.PRNGKey(2)
    jax.block_until_ready(scanned(agent, keys))
    t_scan = _median_time(lambda: scanned(agent, keys), args.repeats)
    single_j = jax.jit(single)
    cost = single_j.lower(agent, keys).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    flops = float(cost["flops"])
    fused_rate = n_scan / t_scan
    achieved = flops * fused_rate

    # 3. Matmul peak in the same run.
    peak = matmul_peak(args.matmul_n, args.repeats)

    # 4. The same update from a Python loop, one dispatch per update.
    jax.block_until_ready(single_j(agent, keys))
    step_keys = list(jax.random.split(keys, n_scan))

    def python_loop():
        a = agent
        for k in step_keys:
            a, loss = single_j(a, k)
        return loss

    jax.block_until_ready(python_loop())
    loop_rate = n_scan / _median_time(python_loop, args.repeats)

    print("| measurement | value |")
    print("|---|---|")
    print(f"| training chunk compile | {compile_s:.1f} s |")
    print(f"| environment steps / s during training | {env_rate:,.0f} |")
    print(f"| gradient updates / s during training | {upd_rate:,.0f} |")
    print(f"| update step FLOPs (XLA cost analysis) | {flops / 1e6:.2f} MFLOP |")
    print(f"| update step, scanned in jit | {fused_rate:,.0f} updates/s = "
          f"{achieved / 1e9:.1f} GFLOP/s |")
    print(f"| float32 matmul peak ({args.matmul_n}^2 jnp.dot) | {peak / 1e9:.1f} GFLOP/s |")
    print(f"| update step share of matmul peak | {achieved / peak:.1%} |")
    print(f"| same update from a Python loop | {loop_rate:,.0f} updates/s "
          f"({fused_rate / loop_rate:.2f}x slower than scanned) |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
