"""Training throughput: env steps/s, gradient updates/s, the update's share of matmul peak.

    python benchmarks/bench_train.py [--stage generalist] [--preset default] [--batch-sizes 256,512]
                                     [--run runs/generalist]

In one run, on this machine:
1. the fused training chunk of the chosen preset and stage (``make_train``; in-loop evaluation
   off): environment steps per second and gradient updates per second, compile time apart,
   median of ``--repeats``;
2. the update step alone (sample a batch + one update, jitted, scanned 200 times) at every
   ``--batch-sizes``: its floating-point rate from XLA's own cost analysis, as a share of
3. the dense matrix-multiply peak measured with a large ``jnp.dot`` (float32);
4. the same update driven one step at a time from a Python loop (the usual non-fused way);
5. with ``--run``: the wall-clock time (compilation included, from its ``metrics.csv``) at which
   that run's in-loop evaluation first reached each target of ``TARGETS``.
Prints markdown that can be pasted into docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from jaxuam.agents.ddpg import DDPG
from jaxuam.agents.replay import sample
from jaxuam.training.cli import ddpg_overrides
from jaxuam.training.config import TrainConfig
from jaxuam.training.driver import build_groups, policy_net
from jaxuam.training.loop import make_train
from jaxuam.training.presets import PRESETS

TARGETS = {"crossing": 0.99, "ppz": 0.97, "dense": 0.95}
"""Greedy success targets of the learned pilot (issue 9), per stage."""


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


def chunk_throughput(cfg: TrainConfig, repeats: int) -> tuple[float, float, float, object]:
    """(compile s, env steps/s, updates/s, a filled buffer) of the fused chunk of ``cfg``."""
    groups = build_groups(cfg)
    tables = tuple(g.table for g in groups)
    init, chunk = make_train(cfg, groups)
    ts = jax.jit(init)(jax.random.PRNGKey(0), tables)
    t0 = time.perf_counter()
    compiled = jax.jit(chunk).lower(ts, tables).compile()
    compile_s = time.perf_counter() - t0
    ts, _ = compiled(ts, tables)  # fill the buffer past learning_starts
    state = {"ts": ts}

    def run_chunk():
        state["ts"], m = compiled(state["ts"], tables)
        return m

    t_chunk = _median_time(run_chunk, repeats)
    return (compile_s, cfg.chunk_steps * cfg.n_envs / t_chunk,
            cfg.chunk_steps * cfg.ddpg.updates_per_step / t_chunk, state["ts"].buffer)


def update_rates(cfg: TrainConfig, buf, batch: int, repeats: int) -> tuple[float, float, float]:
    """(FLOPs per update, updates/s scanned in jit, updates/s from a Python loop) at ``batch``."""
    ddpg = cfg.ddpg.replace(batch_size=batch)
    learner = DDPG(ddpg, policy_net(cfg).spec)
    agent = learner.init(jax.random.PRNGKey(1))
    n_scan = 200

    def one(agent, key):
        k_batch, k_noise = jax.random.split(key)
        agent, m = learner.update(agent, sample(buf, k_batch, batch), k_noise)
        return agent, m["critic_loss"]

    scanned = jax.jit(lambda a, k: jax.lax.scan(one, a, jax.random.split(k, n_scan)))
    keys = jax.random.PRNGKey(2)
    jax.block_until_ready(scanned(agent, keys))
    fused_rate = n_scan / _median_time(lambda: scanned(agent, keys), repeats)
    single_j = jax.jit(one)
    cost = single_j.lower(agent, keys).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    step_keys = list(jax.random.split(keys, n_scan))
    jax.block_until_ready(single_j(agent, keys))

    def python_loop():
        a = agent
        for k in step_keys:
            a, loss = single_j(a, k)
        return loss

    jax.block_until_ready(python_loop())
    return float(cost["flops"]), fused_rate, n_scan / _median_time(python_loop, repeats)


def time_to_targets(run: Path) -> list[str]:
    """Rows: wall seconds at which ``run``'s in-loop evaluation first reached each target."""
    with open(run / "metrics.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["lane"] == "0"]
    cfg = json.loads((run / "config.json").read_text())["train"]
    wall, out = 0.0, []
    reached: dict[str, tuple[float, int, float]] = {}
    for r in rows:
        wall += cfg["chunk_steps"] * cfg["n_envs"] / float(r["steps_per_s"])
        for stage, target in TARGETS.items():
            value = r.get(f"eval_{stage}", "")
            if value != "" and float(value) >= target and stage not in reached:
                reached[stage] = (wall, int(r["parallel_steps"]), float(value))
    for stage, target in TARGETS.items():
        if stage in reached:
            t, steps, v = reached[stage]
            out.append(f"| {stage} >= {target:.0%} | {t / 60:.1f} min ({steps:,} steps, "
                       f"in-loop {v:.0%}) |")
        else:
            out.append(f"| {stage} >= {target:.0%} | not reached in {wall / 60:.1f} min |")
    return out


def main() -> int:
    """Run the benchmark and print the tables."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="default", choices=sorted(PRESETS))
    p.add_argument("--stage", default="generalist")
    p.add_argument("--obs-layout", default=None)
    p.add_argument("--reward", default=None, help="reward kind (default: the preset's)")
    p.add_argument("--ddpg", default=None, help="learner changes, as train.py --ddpg")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--envs", type=int, default=TrainConfig.n_envs)
    p.add_argument("--batch-sizes", default=None, help="update batch sizes (default: the preset's)")
    p.add_argument("--matmul-n", type=int, default=4096)
    p.add_argument("--run", default=None, help="a training run folder: time to each target")
    args = p.parse_args()
    ddpg = PRESETS[args.preset].replace(**ddpg_overrides(args.ddpg))
    ddpg = ddpg.replace(buffer_size=min(ddpg.buffer_size, 200_000))  # the rate does not depend on it
    cfg = TrainConfig.for_stage(args.stage, steps=100, n_envs=args.envs, learning_starts=1,
                                preset=args.preset, obs_layout=args.obs_layout, eval_every=0,
                                ddpg=ddpg, reward=args.reward)
    batches = [int(b) for b in (args.batch_sizes or str(ddpg.batch_size)).split(",")]
    print(f"jax {jax.__version__} on {os.cpu_count()} cores, {len(jax.devices())} device(s); "
          f"{args.stage}, preset {args.preset}, layout {cfg.obs_layout}, reward {cfg.reward}, "
          f"cloning {ddpg.bc_weight}: hidden {ddpg.hidden}, "
          f"batch {ddpg.batch_size}, {cfg.n_envs} airspaces, {ddpg.updates_per_step} updates "
          f"per step; median of {args.repeats}\n")
    compile_s, env_rate, upd_rate, buf = chunk_throughput(cfg, args.repeats)
    peak = matmul_peak(args.matmul_n, args.repeats)
    print("| measurement | value |")
    print("|---|---|")
    print(f"| training chunk compile | {compile_s:.1f} s |")
    print(f"| environment steps / s during training | {env_rate:,.0f} |")
    print(f"| gradient updates / s during training | {upd_rate:,.0f} |")
    print(f"| float32 matmul peak ({args.matmul_n}^2 jnp.dot) | {peak / 1e9:.1f} GFLOP/s |")
    for batch in batches:
        flops, fused, loop = update_rates(cfg, buf, batch, args.repeats)
        print(f"| update, batch {batch}: FLOPs (XLA cost analysis) | {flops / 1e6:.1f} MFLOP |")
        print(f"| update, batch {batch}: scanned in jit | {fused:,.0f} updates/s = "
              f"{flops * fused / 1e9:.1f} GFLOP/s = {flops * fused / peak:.1%} of matmul peak |")
        print(f"| update, batch {batch}: from a Python loop | {loop:,.0f} updates/s "
              f"({fused / loop:.2f}x slower than scanned) |")
    if args.run:
        print("\n| target (in-loop evaluation) | time to reach it |")
        print("|---|---|")
        print("\n".join(time_to_targets(Path(args.run))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
