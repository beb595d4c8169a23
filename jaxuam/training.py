"""The jitted DDPG training loop (``make_train``) and the Python driver around it (``train``).

Inside ``jit`` (one ``lax.scan`` per chunk): exploration, the auto-resetting environment step of
``n_envs`` airspaces, replay writes, ``updates_per_step`` sampled gradient updates and metric
counting. Python runs once per chunk: progress bar, metrics CSV, checkpoint. Several seeds train
at once (``vmap`` over the training state), their axis sharded over ``jax.devices()``.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from jaxuam.agents.ddpg import DDPG, AgentState, DDPGConfig
from jaxuam.agents.replay import ReplayBuffer, Transition, add, init_buffer, sample
from jaxuam.airspace.env import AirspaceEnv, AutoResetEnv
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import ACTION_SIZE, OBS_SIZE, EnvLimits, EnvParams, make_stage

PRESETS = {
    # Table 1 of the paper, as printed (tau = 1: the target networks are copies of the online ones).
    "paper": DDPGConfig(
        hidden=(300, 400), gamma=0.9, tau=1.0, lr_actor=5e-5, lr_critic=5e-4, batch_size=256,
        buffer_size=10_000_000, exploration="epsilon", eps_start=1.0, eps_end=0.05,
        eps_decay_steps=200_000,
    ),
    # Ours: what reached the README's targets fastest on a 2-core CPU (see README, Training).
    "default": DDPGConfig(
        hidden=(64, 64), gamma=0.95, tau=0.01, lr_actor=1e-3, lr_critic=1e-3, batch_size=256,
        buffer_size=200_000, exploration="gaussian", noise_std=0.3, max_grad_norm=10.0,
    ),
}

METRIC_KEYS = (
    "episodes", "arrived", "collided", "entered_ppz", "exited", "timed_out", "return_sum",
    "critic_loss", "actor_loss", "q_mean", "updates",
)
"""Per-chunk sums produced inside ``jit`` (losses and Q summed over updates)."""


@dataclass(frozen=True)
class TrainConfig:
    """One training run (all static).

    Attributes:
        stage: stage preset to train on (``config.STAGES``).
        reward: destination term, "dot" (Eq. 7) or "distance" (Eq. 6).
        preset: "default" or "paper" (the learner's hyper-parameters, ``PRESETS``).
        n_envs: airspaces stepped in parallel per seed.
        steps: parallel environment steps per seed (each steps all ``n_envs`` airspaces).
        chunk_steps: parallel steps per jitted chunk (one log row and checkpoint each).
        updates_per_step: gradient updates after every parallel step.
        learning_starts: transitions in the buffer before updates begin.
        seeds: seeds trained at once (vmapped); ``seed`` is the first.
        eval_episodes: greedy evaluation episodes per seed at the end.
        ddpg: learner hyper-parameters (from ``preset`` unless given).
    """

    stage: str = "free"
    reward: str = "dot"
    preset: str = "default"
    n_envs: int = 64
    steps: int = 20_000
    chunk_steps: int = 500
    updates_per_step: int = 1
    learning_starts: int = 5_000
    seeds: int = 1
    seed: int = 0
    eval_episodes: int = 1000
    ddpg: DDPGConfig = field(default_factory=lambda: PRESETS["default"])

    def to_json(self) -> dict:
        """A JSON-ready dict of every field."""
        d = dataclasses.asdict(self)
        d["ddpg"]["hidden"] = list(self.ddpg.hidden)
        return d

    @staticmethod
    def from_json(d: dict) -> TrainConfig:
        """Inverse of ``to_json``."""
        d = dict(d)
        ddpg = dict(d.pop("ddpg"))
        ddpg["hidden"] = tuple(ddpg["hidden"])
        return TrainConfig(ddpg=DDPGConfig(**ddpg), **d)


@struct.dataclass
class TrainState:
    """Everything a run needs to continue: one pytree (vmapped over seeds)."""

    agent: AgentState
    buffer: ReplayBuffer
    env_state: AirspaceState
    obs: jax.Array
    ep_return: jax.Array
    env_steps: jax.Array
    key: jax.Array


def make_train(config: TrainConfig, limits: EnvLimits):
    """Build ``init(key, params) -> TrainState`` and ``chunk(state, params) -> (state, metrics)``.

    Both are pure and unbatched (one seed); ``metrics`` holds the per-chunk sums of
    ``METRIC_KEYS``.
    """
    learner = DDPG(config.ddpg)
    env = AutoResetEnv(AirspaceEnv(limits))
    n_envs, n_uav = config.n_envs, limits.max_uavs
    n_updates = config.updates_per_step

    def init(key: jax.Array, params: EnvParams) -> TrainState:
        k_agent, k_env, k_run = jax.random.split(key, 3)
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(
            jax.random.split(k_env, n_envs), params
        )
        return TrainState(
            agent=learner.init(k_agent),
            buffer=init_buffer(config.ddpg.buffer_size, OBS_SIZE, ACTION_SIZE),
            env_state=env_state,
            obs=obs,
            ep_return=jnp.zeros((n_envs, n_uav)),
            env_steps=jnp.zeros((), jnp.int32),
            key=k_run,
        )

    def iteration(ts: TrainState, params: EnvParams) -> tuple[TrainState, dict]:
        key, k_act, k_env, k_upd = jax.random.split(ts.key, 4)
        action = learner.explore(k_act, ts.agent.actor, ts.obs, ts.env_steps)
        obs, env_state, reward, term, trunc, info = jax.vmap(
            env.step, in_axes=(0, 0, 0, None)
        )(jax.random.split(k_env, n_envs), ts.env_state, action, params)
        valid = info["flying"]
        batch = Transition(
            obs=ts.obs.reshape(-1, OBS_SIZE),
            action=action.reshape(-1, ACTION_SIZE),
            reward=reward.reshape(-1),
            next_obs=info["final_obs"].reshape(-1, OBS_SIZE),
            discount=(config.ddpg.gamma * (1.0 - term.astype(jnp.float32))).reshape(-1),
        )
        buffer = add(ts.buffer, batch, valid.reshape(-1))

        def one_update(agent, k):
            agent, m = learner.update(agent, sample(buffer, k, config.ddpg.batch_size))
            return agent, m

        def updates(agent):
            agent, m = jax.lax.scan(one_update, agent, jax.random.split(k_upd, n_updates))
            return agent, jax.tree_util.tree_map(jnp.sum, m)

        def no_updates(agent):
            zero = jnp.zeros((), jnp.float32)
            return agent, {"critic_loss": zero, "actor_loss": zero, "q_mean": zero}

        ready = buffer.size >= config.learning_starts
        agent, m = jax.lax.cond(ready, updates, no_updates, ts.agent)
        ended = valid & (term | trunc)
        ep_return = ts.ep_return + jnp.where(valid, reward, 0.0)
        f32 = lambda x: jnp.sum(x.astype(jnp.float32))  # noqa: E731
        metrics = {
            "episodes": f32(ended),
            "arrived": f32(info["arrived"]),
            "collided": f32(info["collided"]),
            "entered_ppz": f32(info["entered_ppz"]),
            "exited": f32(info["exited"]),
            "timed_out": f32(info["timed_out"]),
            "return_sum": jnp.sum(jnp.where(ended, ep_return, 0.0)),
            "updates": jnp.where(ready, float(n_updates), 0.0),
            **m,
        }
        new = TrainState(
            agent=agent, buffer=buffer, env_state=env_state, obs=obs,
            ep_return=jnp.where(ended, 0.0, ep_return), env_steps=ts.env_steps + 1, key=key,
        )
        return new, metrics

    def chunk(ts: TrainState, params: EnvParams) -> tuple[TrainState, dict]:
        ts, m = jax.lax.scan(lambda s, _: iteration(s, params), ts, None, length=config.chunk_steps)
        return ts, jax.tree_util.tree_map(jnp.sum, m)

    return init, chunk


# ---------------------------------------------------------------------------------------------
# Evaluation
# ---------------------------------------------------------------------------------------------

OUTCOMES = ("arrived", "collided", "entered_ppz", "exited", "timed_out")


def evaluate(
    actor_params: dict, hidden: tuple[int, ...], stage: str, episodes: int = 1000, seed: int = 0,
    reward: str = "dot",
) -> dict:
    """Greedy policy on ``episodes`` fresh airspaces of ``stage``: outcome shares and a 95% CI.

    Returns a JSON-ready dict: per-outcome counts and rates, ``success_rate`` with its Wilson 95%
    interval ``success_ci95``, and the mean episode return.
    """
    from jaxuam.agents.networks import Actor
    from jaxuam.airspace.state import ABSENT
    from jaxuam.rollout import make_policy_rollout
    from jaxuam.stats import wilson_interval

    limits, params = make_stage(stage, reward=reward)
    actor = Actor(hidden=hidden, action_dim=ACTION_SIZE)
    rollout = make_policy_rollout(limits, actor.apply, episodes)
    result = rollout(jax.random.PRNGKey(seed), params, actor_params)
    status = np.asarray(result.state.status)
    present = status != ABSENT
    n = int(present.sum())
    counts = {name: int(((status == code) & present).sum()) for code, name in enumerate(OUTCOMES, 1)}
    lo, hi = wilson_interval(counts["arrived"], n)
    return {
        "stage": stage,
        "episodes": episodes,
        "uav_flights": n,
        "counts": counts,
        "rates": {k: v / max(n, 1) for k, v in counts.items()},
        "success_rate": counts["arrived"] / max(n, 1),
        "success_ci95": [lo, hi],
        "mean_return": float(np.asarray(result.episode_return)[present].mean()),
        "eval_seed": seed,
    }


# ---------------------------------------------------------------------------------------------
# The Python driver
# ---------------------------------------------------------------------------------------------


class TrainingDivergedError(RuntimeError):
    """A NaN or infinite loss: training stopped, the last good checkpoint is kept."""


def buffer_bytes(config: TrainConfig, n_lanes: int) -> int:
    """Memory of the replay buffers of all lanes (float32 transitions), bytes."""
    per_transition = 4 * (2 * OBS_SIZE + ACTION_SIZE + 2)
    return config.ddpg.buffer_size * per_transition * n_lanes


def available_memory_bytes() -> int:
    """Physical memory available now (Linux ``MemAvailable``), bytes; a large number elsewhere."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 1 << 62


def lane_mesh(n_lanes: int) -> NamedSharding:
    """Sharding of the lane (seed) axis over the largest number of devices that divides it."""
    devices = jax.devices()
    n_dev = max(d for d in range(1, len(devices) + 1) if n_lanes % d == 0)
    return NamedSharding(Mesh(np.array(devices[:n_dev]), ("lane",)), P("lane"))


def per_lane(fn, sharding: NamedSharding):
    """Run ``fn(x, params)`` for every lane: lanes sharded over devices, one at a time on each.

    Each device loops over its lanes with ``lax.map`` instead of ``vmap``: every lane then runs
    exactly the single-lane program, so the numbers do not depend on how many lanes share a
    device (a vmapped batch of 2 lanes rounds its float32 sums differently from 1 lane).
    """
    spec = sharding.spec

    def local(x, params):
        return jax.lax.map(lambda a: fn(*a), (x, params))

    return jax.shard_map(
        local, mesh=sharding.mesh, in_specs=(spec, spec), out_specs=spec, check_vma=False
    )


def stack_params(params_list: list[EnvParams]) -> EnvParams:
    """Stack params along a new leading (lane) axis."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *params_list)


def chunk_rows(metrics: dict, chunk_index: int, env_steps: int, lanes: list[dict],
               steps_per_s: float) -> list[dict]:
    """One CSV row per lane from a chunk's metric sums (arrays with a leading lane axis)."""
    rows = []
    for i, lane in enumerate(lanes):
        m = {k: float(np.asarray(v)[i]) for k, v in metrics.items()}
        ep, upd = max(m["episodes"], 1.0), max(m["updates"], 1.0)
        rows.append({
            "chunk": chunk_index,
            "lane": i,
            "seed": lane["seed"],
            "reward": lane["reward"],
            "env_steps": env_steps,
            "episodes": int(m["episodes"]),
            **{f"{k}_rate": m[k] / ep for k in OUTCOMES},
            "success_rate": m["arrived"] / ep,
            "mean_return": m["return_sum"] / ep,
            "critic_loss": m["critic_loss"] / upd,
            "actor_loss": m["actor_loss"] / upd,
            "q_mean": m["q_mean"] / upd,
            "updates": int(m["updates"]),
            "steps_per_s": steps_per_s,
        })
    return rows


class Progress:
    """A one-line progress bar on stderr: chunk, success rate, steps per second, time left."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled, self.t0 = total, enabled, time.perf_counter()

    def update(self, done: int, success: float, steps_per_s: float, remaining_s: float) -> None:
        """Redraw the bar after ``done`` of ``total`` chunks."""
        if not self.enabled:
            return
        width = 30
        filled = int(width * done / max(self.total, 1))
        bar = "#" * filled + "-" * (width - filled)
        sys.stderr.write(
            f"\r[{bar}] {done}/{self.total} chunks  success {success:6.1%}  "
            f"{steps_per_s:9.0f} env-steps/s  {remaining_s / 60:5.1f} min left "
        )
        sys.stderr.flush()

    def close(self) -> None:
        """End the line."""
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def _lanes(config: TrainConfig, rewards: list[str]) -> list[dict]:
    return [{"seed": config.seed + s, "reward": r} for r in rewards for s in range(config.seeds)]


def train(
    config: TrainConfig,
    out_dir: Path,
    *,
    init_from: Path | None = None,
    resume: bool = False,
    rewards: list[str] | None = None,
    progress: bool = True,
    log=print,
) -> dict:
    """Train (or continue) a run in ``out_dir``; returns the final evaluation summary.

    Args:
        config: the run's configuration (``config.json`` is written; on ``resume`` it is read).
        out_dir: run folder (created).
        init_from: a run folder whose final agent (actor, critic, targets) starts this run.
        resume: continue ``out_dir`` from its last checkpoint.
        rewards: train one lane per reward kind (``--compare-rewards``); default ``[config.reward]``.
        progress: draw the progress bar.
        log: where messages go.

    Raises:
        RunError: unusable folder, checkpoint or policy; a buffer that does not fit in memory.
        TrainingDivergedError: a NaN or infinite loss.
    """
    from jaxuam.plots import plot_training
    from jaxuam.runio import (
        RunError,
        load_checkpoint,
        save_checkpoint,
        save_policy,
        write_csv,
        write_json,
    )

    out_dir = Path(out_dir)
    rewards = rewards or [config.reward]
    lanes = _lanes(config, rewards)
    n_lanes = len(lanes)
    need, have = buffer_bytes(config, n_lanes), available_memory_bytes()
    if need > 0.8 * have:
        raise RunError(
            f"the replay buffers need {need / 2**30:.1f} GiB ({n_lanes} x {config.ddpg.buffer_size:,} "
            f"transitions) but only {have / 2**30:.1f} GiB of memory is available; lower the buffer "
            "size or the number of seeds"
        )
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / ".write-test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as err:
        raise RunError(f"cannot write to output folder {out_dir}: {err}") from err

    limits, _ = make_stage(config.stage, reward=config.reward)
    lane_params = stack_params([make_stage(config.stage, reward=lane["reward"])[1] for lane in lanes])
    init, chunk = make_train(config, limits)
    sharding = lane_mesh(n_lanes)
    keys = jax.device_put(jnp.stack([jax.random.PRNGKey(lane["seed"]) for lane in lanes]), sharding)
    v_init = jax.jit(per_lane(init, sharding), out_shardings=sharding)
    v_chunk = jax.jit(per_lane(chunk, sharding), out_shardings=(sharding, sharding), donate_argnums=0)
    lane_params = jax.device_put(lane_params, sharding)
    ts = v_init(keys, lane_params)

    n_chunks = math.ceil(config.steps / config.chunk_steps)
    history: list[dict] = []
    start = 0
    ckpt = out_dir / "checkpoint.msgpack"
    if resume:
        ts, meta = load_checkpoint(ckpt, jax.device_get(ts))
        ts = jax.device_put(ts, sharding)
        history, start = meta["history"], meta["chunks_done"]
        log(f"resuming {out_dir} after chunk {start}/{n_chunks}")
    else:
        write_json(out_dir / "config.json", {"train": config.to_json(), "rewards": rewards})
        if init_from is not None:
            ts = ts.replace(agent=_transfer_agent(Path(init_from), ts, config, sharding))
            log(f"transfer learning: starting from the agent of {init_from}")
    if config.ddpg.tau == 1.0:
        log("note: tau = 1 (as printed in the paper's Table 1): the target networks are copies of "
            "the online networks after every update")
    log(f"training {config.stage} ({', '.join(rewards)} reward) with the {config.preset} preset: "
        f"{n_lanes} lane(s) x {config.n_envs} airspaces, {config.steps:,} steps in {n_chunks} chunks "
        f"on {sharding.mesh.devices.size} device(s)")

    bar = Progress(n_chunks, progress)
    t_start = time.perf_counter()
    for c in range(start, n_chunks):
        t0 = time.perf_counter()
        ts, metrics = v_chunk(ts, lane_params)
        metrics = jax.device_get(metrics)
        dt = time.perf_counter() - t0
        losses = np.concatenate([np.ravel(metrics[k]) for k in ("critic_loss", "actor_loss", "q_mean")])
        if not np.all(np.isfinite(losses)):
            bar.close()
            kept = (f"the last good checkpoint (after chunk {c}) is kept in {ckpt}" if c > 0
                    else "no checkpoint had been written yet")
            raise TrainingDivergedError(
                f"a loss became NaN or infinite in chunk {c + 1}; training stopped; {kept}"
            )
        env_steps = (c + 1) * config.chunk_steps
        rate = config.chunk_steps * config.n_envs * n_lanes / dt
        rows = chunk_rows(metrics, c + 1, env_steps, lanes, rate)
        history.extend(rows)
        save_checkpoint(ckpt, ts, {"chunks_done": c + 1, "history": history})
        write_csv(out_dir / "metrics.csv", history)
        succ = float(np.mean([r["success_rate"] for r in rows]))
        elapsed = time.perf_counter() - t_start
        bar.update(c + 1, succ, rows[0]["steps_per_s"], elapsed / (c + 1 - start) * (n_chunks - c - 1))
    bar.close()

    agent = jax.device_get(ts.agent)
    evals = []
    for i, lane in enumerate(lanes):
        actor_i = jax.tree_util.tree_map(lambda x, i=i: x[i], agent.actor)
        evals.append({**lane, **evaluate(actor_i, config.ddpg.hidden, config.stage,
                                        config.eval_episodes, seed=10_000 + lane["seed"],
                                        reward=lane["reward"])})
    best = int(np.argmax([e["success_rate"] for e in evals]))
    best_actor = jax.tree_util.tree_map(lambda x: x[best], agent.actor)
    save_policy(out_dir, best_actor, {
        "obs_size": OBS_SIZE, "action_size": ACTION_SIZE, "hidden": list(config.ddpg.hidden),
        "obs_layout": ["d_f / position_scale_m (2)", "nearest obstacle e*closeness (2)",
                       "nearest PPZ e*closeness (2)", "v / max_speed_mps (2)"],
        "action_layout": "(ax, ay) in [-1, 1], scaled by the environment to +-0.3 g",
        "stage": config.stage, "lane": best, **lanes[best],
        "eval_success_rate": evals[best]["success_rate"],
    })
    rates = np.array([e["success_rate"] for e in evals])
    summary = {
        "stage": config.stage, "lanes": evals, "best_lane": best,
        "success_rate_mean": float(rates.mean()), "success_rate_std": float(rates.std()),
        "train_wall_s": time.perf_counter() - t_start,
    }
    write_json(out_dir / "eval.json", summary)
    plot_training(history, out_dir)
    return summary


def _transfer_agent(src: Path, ts: TrainState, config: TrainConfig, sharding) -> AgentState:
    """The final agent of run ``src`` for every lane of ``ts`` (paper: transfer learning)."""
    from jaxuam.runio import RunError, load_checkpoint, read_json

    src_cfg = TrainConfig.from_json(read_json(src / "config.json")["train"])
    if src_cfg.ddpg.hidden != config.ddpg.hidden:
        raise RunError(
            f"{src} has networks {src_cfg.ddpg.hidden}, this run {config.ddpg.hidden}: cannot transfer"
        )
    src_rewards = read_json(src / "config.json")["rewards"]
    n_src = src_cfg.seeds * len(src_rewards)
    src_limits, src_params = make_stage(src_cfg.stage, reward=src_cfg.reward)
    src_init, _ = make_train(src_cfg, src_limits)
    template = jax.eval_shape(jax.vmap(src_init, in_axes=(0, None)),
                              jnp.zeros((n_src, 2), jnp.uint32), src_params)
    template = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), template)
    src_ts, _ = load_checkpoint(src / "checkpoint.msgpack", template)
    n_dst = ts.obs.shape[0]
    idx = np.arange(n_dst) % n_src
    agent = jax.tree_util.tree_map(lambda x: np.asarray(x)[idx], src_ts.agent)
    return jax.device_put(agent, sharding)


# ---------------------------------------------------------------------------------------------
# What train.py runs
# ---------------------------------------------------------------------------------------------

STAGE_STEPS = {"free": 6_000, "ppz": 40_000, "dense": 60_000, "swarm": 10_000, "traffic": 10_000}
"""Default training budget per stage, parallel steps per seed (``--steps`` overrides)."""

TRAIN_STAGES = ("free", "ppz", "dense", "swarm", "traffic")
"""Stages ``train.py`` trains on. In ``swarm`` and ``traffic`` 10 UAVs share one policy; the
capacity sweep's shipped policy ends its curriculum in ``traffic``."""


def config_from_args(args, stage: str) -> TrainConfig:
    """The ``TrainConfig`` that ``train.py``'s arguments describe for ``stage``."""
    ddpg = PRESETS[args.preset]
    base = TrainConfig(ddpg=ddpg)
    steps = args.steps if args.steps is not None else STAGE_STEPS.get(stage, base.steps)
    ups = args.updates_per_step if args.updates_per_step is not None else (
        4 if args.preset == "default" else 1)
    chunk = min(args.chunk_steps, steps)
    return TrainConfig(
        stage=stage, reward=args.reward, preset=args.preset, n_envs=args.envs, steps=steps,
        chunk_steps=chunk, updates_per_step=ups, learning_starts=min(2_000, ddpg.buffer_size),
        seeds=args.seeds, seed=args.seed, eval_episodes=args.eval_episodes, ddpg=ddpg,
    )


def _print_summary(summary: dict, log=print) -> None:
    for lane in summary["lanes"]:
        lo, hi = lane["success_ci95"]
        r = lane["rates"]
        log(f"  seed {lane['seed']} ({lane['reward']}): success {lane['success_rate']:.1%} "
            f"[95% CI {lo:.1%}, {hi:.1%}]  collision {r['collided']:.1%}  PPZ {r['entered_ppz']:.1%}  "
            f"exit {r['exited']:.1%}  time-out {r['timed_out']:.1%}  ({lane['uav_flights']} flights)")
    if len(summary["lanes"]) > 1:
        log(f"  mean success {summary['success_rate_mean']:.1%} +- {summary['success_rate_std']:.1%} "
            "(std over lanes)")


def run_cli(args) -> int:
    """Run what ``train.py``'s parsed ``args`` ask for; returns the exit status."""
    from jaxuam.runio import RunError, load_actor, write_json

    if args.evaluate:
        run = Path(args.evaluate)
        actor, hidden, _ = load_actor(run)
        result = evaluate(actor, hidden, args.stage, args.eval_episodes, seed=args.seed,
                          reward=args.reward)
        lo, hi = result["success_ci95"]
        print(f"{run} on {args.stage}: success {result['success_rate']:.1%} [95% CI {lo:.1%}, {hi:.1%}] "
              f"over {result['uav_flights']} flights; " +
              ", ".join(f"{k} {v:.1%}" for k, v in result["rates"].items() if k != "arrived"))
        write_json(run / f"eval_{args.stage}.json", result)
        return 0

    if args.resume:
        from jaxuam.runio import read_json

        run = Path(args.resume)
        if not run.is_dir():
            raise RunError(f"no run folder {run}")
        saved = read_json(run / "config.json")
        try:
            config = TrainConfig.from_json(saved["train"])
        except (KeyError, TypeError) as err:
            raise RunError(f"{run / 'config.json'} is not a jaxuam training config: {err}") from err
        summary = train(config, run, resume=True, rewards=saved.get("rewards"),
                        progress=not args.no_progress)
        _print_summary(summary)
        return 0

    stages = args.curriculum.split(",") if args.curriculum else [args.stage]
    for s in stages:
        if s not in TRAIN_STAGES:
            raise RunError(f"cannot train on stage {s!r}; training stages are {', '.join(TRAIN_STAGES)}")
    if args.compare_rewards and len(stages) > 1:
        raise RunError("--compare-rewards trains one stage; it cannot be combined with --curriculum")
    rewards = ["dot", "distance"] if args.compare_rewards else None
    init_from = Path(args.init_from) if args.init_from else None
    if init_from is not None and not (init_from / "checkpoint.msgpack").exists():
        raise RunError(f"--init-from {init_from}: no trained run there (checkpoint.msgpack missing)")
    default_out = f"runs/{'-'.join(stages)}-{'compare' if rewards else args.reward}-seed{args.seed}"
    root = Path(args.out or default_out)
    for stage in stages:
        out = root / stage if len(stages) > 1 else root
        config = config_from_args(args, stage)
        summary = train(config, out, init_from=init_from, rewards=rewards,
                        progress=not args.no_progress)
        print(f"{stage}: wrote {out} (train {summary['train_wall_s']:.0f} s)")
        _print_summary(summary)
        init_from = out
    return 0
