"""How much of the planner's steering an observation layout can tell: one cloning fit per layout.

    python benchmarks/clone_fit.py [--stages ppz,dense] [--layouts radar,route] [--episodes 300]
                                   [--steps 20000] [--seed 30000]

The ``planner`` flies ``--episodes`` airspaces of each stage. Every flying UAV-step is a sample:
its observation in each layout (a layout that shows a flight plan reads the planner's own route,
as the ``ddpg`` controller files it) and the planner's action turned into the layout's action
frame and clipped, the label the teacher gives in training (``jaxuam.training.teacher``). For
each layout the default preset's actor network (its widths and set encoder, inputs standardised
by the training samples' statistics) is fitted by Adam to the mean squared error on the samples
of the first 80% of the airspaces, ``--steps`` batches of 256, and scored on the rest. Same
samples, same seed, same network for every layout: a layout whose held-out error is lower carries
information about the teacher's action that the other does not. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxuam.agents.networks import PolicyNet
from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.plan import with_plan
from jaxuam.airspace.stages import make_stage
from jaxuam.control.planner import Planner
from jaxuam.evaluation.rollout import reset_airspaces
from jaxuam.layouts import get_layout
from jaxuam.training.presets import PRESETS

TRAIN_SHARE = 0.8
"""Share of the airspaces whose samples the network is fitted to (the rest score it)."""

BATCH = 256
"""Samples per Adam step."""


def _parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description="cloning fit of the planner's actions per layout")
    p.add_argument("--stages", default="ppz,dense", help="comma-separated stages (default ppz,dense)")
    p.add_argument("--layouts", default="radar,route", help="comma-separated layouts to compare")
    p.add_argument("--episodes", type=int, default=300, help="airspaces flown per stage")
    p.add_argument("--steps", type=int, default=20_000, help="Adam steps per fit")
    p.add_argument("--seed", type=int, default=30_000, help="episodes' seed (the fit uses 0)")
    return p.parse_args()


def collect(stage: str, layouts: list[str], episodes: int, seed: int) -> dict:
    """Fly the planner; per layout (observations (N, size), labels (N, 2)) and airspace (N,)."""
    limits, params = make_stage(stage)
    planner = Planner(limits=limits)
    envs = {name: AirspaceEnv(dataclasses.replace(limits, obs_layout=name)) for name in layouts}
    base = AirspaceEnv(limits)
    scale = params.sensing.position_scale_m

    @jax.jit
    def run(keys):
        states = reset_airspaces(limits, keys, params)
        memory = jax.vmap(lambda s: planner.init(s, params))(states)

        def one(state, mem):
            world, mem = planner.act(None, mem, state, None, params)
            world = jnp.where(state.flying[:, None], jnp.clip(world, -1.0, 1.0), 0.0)
            seen = {}
            for name, env in envs.items():
                layout = get_layout(name)
                obs = with_plan(layout, env.observe(state, params), state.pos, state.dest,
                                *mem, scale, state.active)
                seen[name] = (obs, jnp.clip(layout.from_world(state, world), -1.0, 1.0))
            state2 = base.step(None, state, world, params)[1]
            return state2, mem, seen, state.flying

        def body(carry, _):
            states, memory = carry
            states, memory, seen, flying = jax.vmap(one)(states, memory)
            return (states, memory), (seen, flying)

        _, (seen, flying) = jax.lax.scan(body, (states, memory), None,
                                         length=int(params.physics.max_steps))
        return seen, flying

    seen, flying = run(jax.random.split(jax.random.PRNGKey(seed), episodes))
    flying = np.asarray(flying)  # (T, E, U)
    airspace = np.broadcast_to(np.arange(episodes)[None, :, None], flying.shape)[flying]
    out = {name: (np.asarray(o)[flying], np.asarray(lab)[flying])
           for name, (o, lab) in seen.items()}
    return {"samples": out, "airspace": airspace}


def _stats(net: PolicyNet, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of every running statistic of ``net``'s standardisation over ``obs``."""
    spec = net.spec
    col = np.asarray(spec.stat_of_column)
    mean, var = np.zeros(spec.n_stats, np.float32), np.ones(spec.n_stats, np.float32)
    for k in range(spec.n_stats):
        values = obs[:, col == k]
        mean[k], var[k] = values.mean(), max(values.var(), 1e-6)
    return mean, var


def fit(layout: str, obs: np.ndarray, label: np.ndarray, train: np.ndarray,
        steps: int) -> dict:
    """Fit the default actor to ``train`` samples; (train MSE, held-out MSE, label variance)."""
    d = PRESETS["default"]
    net = PolicyNet(tuple(d.hidden), layout, d.encoder_features, True)
    actor = net.module()
    variables = net.template()
    mean, var = _stats(net, obs[train])
    stats = {"obs_norm": {"encoder": {"mean": jnp.asarray(mean), "var": jnp.asarray(var)}}}
    params = variables["params"]
    opt = optax.adam(1e-3)
    x_tr, y_tr = jnp.asarray(obs[train]), jnp.asarray(label[train])

    def loss(p, x, y):
        return jnp.mean((actor.apply({"params": p, **stats}, x) - y) ** 2)

    @jax.jit
    def train_all(p, key):
        def step(carry, k):
            p, s = carry
            idx = jax.random.randint(k, (BATCH,), 0, x_tr.shape[0])
            g = jax.grad(loss)(p, x_tr[idx], y_tr[idx])
            u, s = opt.update(g, s, p)
            return (optax.apply_updates(p, u), s), None

        (p, _), _ = jax.lax.scan(step, (p, opt.init(p)), jax.random.split(key, steps))
        return p

    start = time.perf_counter()
    params = train_all(params, jax.random.PRNGKey(0))
    mse = jax.jit(loss)
    held = ~train
    return {
        "train_mse": float(mse(params, x_tr, y_tr)),
        "held_mse": float(mse(params, jnp.asarray(obs[held]), jnp.asarray(label[held]))),
        "label_var": float(label[held].var(axis=0).mean()),
        "seconds": time.perf_counter() - start,
    }


def main() -> None:
    """Collect, fit every layout on every stage, print the table."""
    args = _parse()
    layouts = args.layouts.split(",")
    rows = []
    for stage in args.stages.split(","):
        data = collect(stage, layouts, args.episodes, args.seed)
        train = data["airspace"] < int(TRAIN_SHARE * args.episodes)
        for name in layouts:
            obs, label = data["samples"][name]
            r = fit(name, obs, label, train, args.steps)
            rows.append((stage, name, len(obs), r))
            print(f"{stage} {name}: {r}", flush=True)
    print(f"\ncloning fit of the planner's actions: {args.episodes} airspaces per stage (seed "
          f"{args.seed}), {TRAIN_SHARE:.0%} fitted, {args.steps} Adam steps of {BATCH}\n")
    print("| stage | layout | samples | train MSE | held-out MSE | label variance | "
          "held-out R^2 |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for stage, name, n, r in rows:
        r2 = 1.0 - r["held_mse"] / r["label_var"]
        print(f"| {stage} | {name} | {n:,} | {r['train_mse']:.3f} | {r['held_mse']:.3f} | "
              f"{r['label_var']:.3f} | {r2:.2f} |")


if __name__ == "__main__":
    main()
