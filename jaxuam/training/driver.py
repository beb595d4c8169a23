"""The Python driver around the jitted loop: lanes, chunks, checkpoints, the final policy.

Python runs once per chunk: the progress line, ``metrics.csv`` and an atomic checkpoint that holds
the whole training state and the metrics history, so a run killed at any moment loses at most one
chunk and ``--resume`` ends with the same numbers as a run never stopped.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.agents.ddpg import DDPG, AgentState
from jaxuam.agents.networks import NetSpec, PolicyNet
from jaxuam.airspace.sensing import OBS_LAYOUTS
from jaxuam.cli import (
    MEMORY_SHARE,
    InputError,
    OutputFolder,
    Progress,
    available_memory_bytes,
    check_fits,
    format_duration,
)
from jaxuam.config import ACTION_SIZE, EnvLimits
from jaxuam.distributed import gather, is_writer, put
from jaxuam.plots import TRAINING_FIGURES
from jaxuam.runio import (
    RunError,
    load_checkpoint,
    read_json,
    save_checkpoint,
    save_policy,
    write_csv,
    write_json,
)
from jaxuam.tally import OUTCOMES
from jaxuam.training.config import TrainConfig
from jaxuam.training.evaluate import estimate as evaluate_estimate
from jaxuam.training.evaluate import evaluate
from jaxuam.training.inloop_eval import EvalSet, make_eval_set
from jaxuam.training.lanes import lane_mesh, lanes_of, per_lane
from jaxuam.training.loop import TrainState, make_train
from jaxuam.training.mixture import BuiltGroup, build, mixture_of

LAST_POLICY_DIR = "last"
"""Sub-folder of a run with the policy at the end of training (the run folder's own is the best)."""

RUN_FILES = ("config.json", "metrics.csv", "checkpoint.msgpack", "policy.msgpack", "policy.json",
             f"{LAST_POLICY_DIR}/policy.msgpack", f"{LAST_POLICY_DIR}/policy.json",
             "eval.json", *TRAINING_FIGURES)
"""The files a training run writes."""

UAV_STEP_S = 40e-6
"""Seconds per UAV-step of training per entity it checks against (about 1 + others / 10), for
time estimates; measured on the free stage (``benchmarks/bench_train.py``, 2-core machine)."""

UPDATE_FLOP_RATE = 4.7e10
"""FLOP/s of a scanned DDPG update on this 2-core machine (``benchmarks/bench_train.py``)."""


class TrainingDivergedError(RuntimeError):
    """A NaN or infinite loss: training stopped, the last good checkpoint is kept."""


def buffer_bytes(config: TrainConfig, n_lanes: int, obs_size: int) -> int:
    """Memory of the replay buffers of all lanes (float32 transitions), bytes."""
    per_transition = 4 * (2 * obs_size + ACTION_SIZE + 2)
    return config.ddpg.buffer_size * per_transition * n_lanes


def update_macs(config: TrainConfig, obs_size: int) -> float:
    """Multiply-adds of one forward pass of actor and critics for one transition (approximate).

    The set encoder adds its two layers per slot.
    """
    d = config.ddpg
    widths = (obs_size, *d.hidden)
    layers = sum(a * b for a, b in zip(widths[:-1], widths[1:], strict=True))
    spec = NetSpec.of(OBS_LAYOUTS[config.obs_layout])
    f = d.encoder_features
    encoder = sum(k * (w * f + f * f) for _, k, w, _ in spec.sets)
    return (1 + d.n_critics) * (layers + encoder) + d.hidden[-1] * (ACTION_SIZE + 1)


def estimate(config: TrainConfig, groups: tuple[BuiltGroup, ...],
             n_lanes: int) -> tuple[float, float]:
    """(bytes of memory, seconds) a run will take, its final evaluation included, from its shapes."""
    obs_size = groups[0].limits.obs_size
    env_bytes, step_s = 0.0, 0.0
    for g in groups:
        lim = g.limits
        u, k = lim.max_uavs, lim.max_uavs + lim.max_static + lim.max_dynamic + lim.max_ppz
        env_bytes += n_lanes * g.n_envs * u * (k * 48 + 8 * obs_size)
        step_s += g.n_envs * u * UAV_STEP_S * (1 + k / 10)
    eval_bytes, eval_s = 0.0, 0.0
    for stage in mixture_of(config.stage).eval_stages:
        b, t = evaluate_estimate(stage, config.eval_episodes)
        eval_bytes, eval_s = max(eval_bytes, b), eval_s + t
    need = buffer_bytes(config, n_lanes, obs_size) + env_bytes + eval_bytes
    d = config.ddpg
    update_s = 10 * d.batch_size * update_macs(config, obs_size) / UPDATE_FLOP_RATE
    step_s += d.updates_per_step * update_s
    return need, config.steps * n_lanes * step_s + n_lanes * eval_s


@dataclass
class Setup:
    """What a run's chunks need: lanes, groups, params tables per lane, the jitted functions."""

    config: TrainConfig
    lanes: list[dict]
    groups: tuple[BuiltGroup, ...]
    evals: EvalSet | None
    lane_params: Any
    sharding: Any
    init: Any
    chunk: Any
    n_chunks: int

    @property
    def limits(self) -> EnvLimits:
        """The first group's limits (its layout is every group's)."""
        return self.groups[0].limits


def policy_net(config: TrainConfig) -> PolicyNet:
    """The actor network a run of ``config`` trains."""
    d = config.ddpg
    return PolicyNet(tuple(d.hidden), config.obs_layout, d.encoder_features, d.obs_norm)


def build_groups(config: TrainConfig, reward: str | None = None) -> tuple[BuiltGroup, ...]:
    """The airspace groups of ``config`` (``training.mixture``) with ``reward``'s destination term."""
    return build(config.stage, config.obs_layout, config.n_envs, reward or config.reward)


def make_program(config: TrainConfig, groups: tuple[BuiltGroup, ...]):
    """``(init, chunk, evals)`` of ``config``: the loop of one lane and its in-loop evaluation."""
    n_chunks = math.ceil(config.steps / config.chunk_steps)
    evals = None
    if config.eval_every > 0:
        evals = make_eval_set(groups, policy_net(config), config.eval_during, config.seed, n_chunks)
    init, chunk = make_train(config, groups, evals)
    return init, chunk, evals


def setup(config: TrainConfig, rewards: list[str]) -> Setup:
    """Lanes, groups and the jitted ``init`` and ``chunk`` of every lane, sharded over devices."""
    lanes = lanes_of(config.seed, config.seeds, rewards)
    groups = build_groups(config)
    tables = [tuple(g.table for g in build_groups(config, lane["reward"])) for lane in lanes]
    lane_params = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *tables)
    init, chunk, evals = make_program(config, groups)
    sharding = lane_mesh(len(lanes))
    return Setup(
        config=config, lanes=lanes, groups=groups, evals=evals,
        lane_params=put(lane_params, sharding), sharding=sharding,
        init=jax.jit(per_lane(init, sharding), out_shardings=sharding),
        chunk=jax.jit(per_lane(chunk, sharding), out_shardings=(sharding, sharding),
                      donate_argnums=0),
        n_chunks=math.ceil(config.steps / config.chunk_steps),
    )


def chunk_rows(metrics: dict, chunk_index: int, config: TrainConfig, lanes: list[dict],
               steps_per_s: float, previous: list[dict]) -> list[dict]:
    """One CSV row per lane from a chunk's metric sums (arrays with a leading lane axis).

    ``parallel_steps`` counts the lane's loop iterations, ``env_steps`` its airspace-steps
    (``parallel_steps x n_envs``) and ``uav_transitions`` the flying-UAV transitions it stored,
    all cumulative; ``previous`` is the history so far.
    """
    rows = []
    for i, lane in enumerate(lanes):
        m = {k: float(np.asarray(v)[i]) for k, v in metrics.items()}
        ep, upd = max(m["episodes"], 1.0), max(m["updates"], 1.0)
        before = sum(int(r["uav_transitions_chunk"]) for r in previous if r["lane"] == i)
        parallel = chunk_index * config.chunk_steps
        rows.append({
            "chunk": chunk_index, "lane": i, "seed": lane["seed"], "reward": lane["reward"],
            "parallel_steps": parallel, "env_steps": parallel * config.n_envs,
            "uav_transitions": before + int(m["uav_steps"]),
            "uav_transitions_chunk": int(m["uav_steps"]),
            "episodes": int(m["episodes"]),
            **{f"{k}_rate": m[k] / ep for k in OUTCOMES},
            "success_rate": m["arrived"] / ep,
            "mean_return": m["return_sum"] / ep,
            "critic_loss": m["critic_loss"] / upd,
            "actor_loss": m["actor_loss"] / upd,
            "q_mean": m["q_mean"] / upd,
            "updates": int(m["updates"]),
            "steps_per_s": steps_per_s,
            # In-loop evaluation (blank in chunks without one).
            **{k: (v if v >= 0 else "") for k, v in m.items() if k.startswith("eval_")},
        })
    return rows


def start(config: TrainConfig, s: Setup, out_dir: Path, resume: bool, init_from: Path | None,
          rewards: list[str], log) -> tuple[TrainState, list[dict], int]:
    """The state to train from: fresh, resumed from the checkpoint, or transferred from a run."""
    keys = put(jnp.stack([jax.random.PRNGKey(lane["seed"]) for lane in s.lanes]), s.sharding)
    ts = s.init(keys, s.lane_params)
    if resume:
        ts, meta = load_checkpoint(out_dir / "checkpoint.msgpack", gather(ts))
        log(f"resuming {out_dir} after chunk {meta['chunks_done']}/{s.n_chunks}")
        return put(ts, s.sharding), meta["history"], meta["chunks_done"]
    if is_writer():
        write_json(out_dir / "config.json", {"train": config.to_json(), "rewards": rewards})
    if init_from is not None:
        ts = ts.replace(agent=transfer_agent(Path(init_from), ts, config, s.sharding))
        log(f"transfer learning: starting from the agent of {init_from}")
    return ts, [], 0


def run_chunks(s: Setup, config: TrainConfig, ts: TrainState, history: list[dict], start_chunk: int,
               out_dir: Path, bar: Progress, should_stop=None) -> TrainState:
    """Train from chunk ``start_chunk`` to the end, checkpointing every ``checkpoint_every_s``.

    ``should_stop()``, when given, is asked after every chunk; true ends the training there.
    """
    ckpt = out_dir / "checkpoint.msgpack"
    saved_chunk, saved_at = start_chunk, time.perf_counter()
    bar.phase(f"training {config.stage}")
    for c in range(start_chunk, s.n_chunks):
        t0 = time.perf_counter()
        ts, metrics = s.chunk(ts, s.lane_params)
        metrics = gather(metrics)
        dt = time.perf_counter() - t0
        losses = np.concatenate([np.ravel(metrics[k]) for k in ("critic_loss", "actor_loss", "q_mean")])
        if not np.all(np.isfinite(losses)):
            bar.close()
            kept = (f"the last good checkpoint (after chunk {saved_chunk}) is kept in {ckpt}"
                    if saved_chunk > 0 else "no checkpoint had been written yet")
            raise TrainingDivergedError(
                f"a loss became NaN or infinite in chunk {c + 1}; training stopped; {kept}"
            )
        rate = config.chunk_steps * config.n_envs * len(s.lanes) / dt
        rows = chunk_rows(metrics, c + 1, config, s.lanes, rate, history)
        history.extend(rows)
        stop = should_stop is not None and should_stop()
        due = time.perf_counter() - saved_at >= config.checkpoint_every_s
        if due or stop or c + 1 == s.n_chunks:
            state = gather(ts)  # every process takes part; process 0 writes
            if is_writer():
                save_checkpoint(ckpt, state, {"chunks_done": c + 1, "history": history})
            saved_chunk, saved_at = c + 1, time.perf_counter()
        if is_writer():
            write_csv(out_dir / "metrics.csv", history)
        succ = float(np.mean([r["success_rate"] for r in rows]))
        bar.update(c + 1 - start_chunk, s.n_chunks - start_chunk,
                   f"chunk {c + 1}/{s.n_chunks}, success {succ:.1%}, {rate:,.0f} env-steps/s")
        if stop:
            break
    bar.close()
    return ts


def policy_meta(config: TrainConfig, limits: EnvLimits, lane: int, lanes: list[dict],
                success: float, which: str = "best") -> dict:
    """``policy.json`` of a lane's policy: the network, the layout it expects, how it was made.

    ``which``: ``"best"`` (the best in-loop evaluation) or ``"last"`` (the end of training).
    """
    layout = limits.layout
    return {
        **policy_net(config).meta(),
        "obs_size": layout.size, "obs_fields": layout.describe(),
        "action_size": ACTION_SIZE,
        "action_layout": f"(ax, ay) in [-1, 1] in the {layout.action_frame}, scaled by the "
                         "environment to +-0.3 g",
        "stage": config.stage, "lane": lane, **lanes[lane], "which": which,
        "eval_success_rate": success,
    }


def lane_policies(s: Setup, ts: TrainState) -> list[dict]:
    """Per lane ``{"best", "last", "best_score"}``: its kept and its final actor variables.

    Without in-loop evaluation (or before the first) the best is the last.
    """
    kept, score, agent = gather((ts.best, ts.best_score, ts.agent))
    learner = DDPG(s.config.ddpg, NetSpec.of(s.limits.layout))
    final = learner.policy_variables(agent)
    out = []
    for i in range(len(s.lanes)):
        take = lambda tree, i=i: jax.tree_util.tree_map(lambda x: x[i], tree)  # noqa: E731
        last = take(final)
        best = take(kept) if score[i] >= 0 else last
        out.append({"best": best, "last": last, "best_score": float(score[i])})
    return out


def _evaluate_lane(config: TrainConfig, policy: dict, lane: dict) -> dict:
    """The final greedy evaluation of one lane's policy on every evaluation stage."""
    net = policy_net(config)
    by_stage = {stage: evaluate(policy, net, stage, config.eval_episodes,
                                seed=10_000 + lane["seed"], reward=lane["reward"])
                for stage in mixture_of(config.stage).eval_stages}
    rates = [r["success_rate"] for r in by_stage.values()]
    if len(by_stage) == 1:
        return {**lane, **next(iter(by_stage.values()))}
    return {**lane, "success_rate": float(np.mean(rates)), "stages": by_stage}


def finish(config: TrainConfig, s: Setup, ts: TrainState, history: list[dict], out_dir: Path,
           train_wall_s: float) -> dict:
    """Evaluate every lane's best policy, keep the best lane's (and its last), write eval.json."""
    from jaxuam.plots import plot_training

    t0 = time.perf_counter()
    policies = lane_policies(s, ts)
    evals = [{**_evaluate_lane(config, p["best"], lane), "in_loop_best_score": p["best_score"]}
             for p, lane in zip(policies, s.lanes, strict=True)]
    best = int(np.argmax([e["success_rate"] for e in evals]))
    rates = np.array([e["success_rate"] for e in evals])
    summary = {
        "stage": config.stage, "lanes": evals, "best_lane": best,
        "parallel_steps": int(max((r["parallel_steps"] for r in history), default=0)),
        "success_rate_mean": float(rates.mean()), "success_rate_std": float(rates.std()),
        "train_wall_s": train_wall_s, "eval_wall_s": time.perf_counter() - t0,
    }
    if not is_writer():  # every process evaluates (on its own devices); process 0 writes
        return summary
    save_policy(out_dir, policies[best]["best"],
                policy_meta(config, s.limits, best, s.lanes, evals[best]["success_rate"]))
    save_policy(out_dir / LAST_POLICY_DIR, policies[best]["last"],
                policy_meta(config, s.limits, best, s.lanes, -1.0, which="last"))
    write_json(out_dir / "eval.json", summary)
    plot_training(history, out_dir)
    return summary


def train(config: TrainConfig, out_dir: Path, *, init_from: Path | None = None,
          resume: bool = False, overwrite: bool = False, rewards: list[str] | None = None,
          progress: bool = True, accept_long_run: bool = False, max_train_s: float | None = None,
          log=print) -> dict:
    """Train (or continue) a run in ``out_dir``; returns the final evaluation summary.

    ``max_train_s``: stop training after the chunk that passes this many seconds (compilation
    included), then evaluate and save as usual; ``eval.json`` records the steps reached.

    ``train_wall_s`` counts the chunks (compilation included), not the final evaluation.

    Raises:
        InputError: a run that cannot fit in memory or would run too long, an output folder
            that holds another run (unless ``overwrite``) or cannot be written.
        RunError: an unusable checkpoint or transfer source.
        TrainingDivergedError: a NaN or infinite loss.
    """
    out_dir = Path(out_dir)
    rewards = rewards or [config.reward]
    groups = build_groups(config)
    n_lanes = config.seeds * len(rewards)
    need, seconds = estimate(config, groups, n_lanes)
    if max_train_s is not None:
        seconds = min(seconds, max_train_s + estimate(config.replace(steps=1), groups, n_lanes)[1])
    obs_size = groups[0].limits.obs_size
    buffers, have = buffer_bytes(config, n_lanes, obs_size), available_memory_bytes()
    if buffers > MEMORY_SHARE * have:
        raise InputError(
            f"the replay buffers need {buffers / 2**30:.1f} GiB ({n_lanes} x "
            f"{config.ddpg.buffer_size:,} transitions) but only {have / 2**30:.1f} GiB of memory is "
            "available; lower the buffer size or the number of seeds"
        )
    check_fits(f"training {n_lanes} lane(s) x {config.n_envs} airspaces for {config.steps:,} steps",
               need, seconds, accept_long_run)
    if init_from is not None and not resume:
        check_transfer_source(Path(init_from), config)
    folder = OutputFolder(out_dir, RUN_FILES)
    if is_writer():
        folder.claim(overwrite=overwrite, resume=resume,
                     hint=f" or --resume {out_dir} to continue it")
    else:
        log = _quiet
    s = setup(config, rewards)
    ts, history, done = start(config, s, out_dir, resume, init_from, rewards, log)
    if config.ddpg.tau == 1.0:
        log("note: tau = 1 (as printed in the paper's Table 1): the target networks are copies of "
            "the online networks after every update")
    log(f"training {config.stage} ({', '.join(rewards)} reward) with the {config.preset} preset: "
        f"{n_lanes} lane(s) x {config.n_envs} airspaces, {config.steps:,} steps in {s.n_chunks} "
        f"chunks on {s.sharding.mesh.devices.size} device(s); estimated {format_duration(seconds)}")
    t0 = time.perf_counter()
    stop = None if max_train_s is None else (lambda: time.perf_counter() - t0 > max_train_s)
    ts = run_chunks(s, config, ts, history, done, out_dir, Progress(progress), should_stop=stop)
    summary = finish(config, s, ts, history, out_dir, time.perf_counter() - t0)
    if is_writer():
        folder.finish()
    return summary


def _quiet(*_args) -> None:
    """The log of a process other than 0: it prints nothing."""


def check_transfer_source(src: Path, config: TrainConfig) -> tuple[TrainConfig, int]:
    """The config and lane count of transfer source ``src``; ``RunError`` if it cannot be used.

    Run before the output folder is claimed or anything compiles.
    """
    if not (src / "checkpoint.msgpack").is_file():
        raise RunError(f"--init-from {src}: no trained run there (checkpoint.msgpack missing)")
    src_cfg = read_config(src)
    if src_cfg.ddpg.hidden != config.ddpg.hidden:
        raise RunError(
            f"{src} has networks {src_cfg.ddpg.hidden}, this run {config.ddpg.hidden}: cannot transfer"
        )
    if policy_net(src_cfg) != policy_net(config):
        raise RunError(f"{src} trains the network {policy_net(src_cfg)}, this run "
                       f"{policy_net(config)}: cannot transfer")
    rewards = read_json(src / "config.json").get("rewards") or [src_cfg.reward]
    return src_cfg, src_cfg.seeds * len(rewards)


def transfer_agent(src: Path, ts: TrainState, config: TrainConfig, sharding) -> AgentState:
    """The final agent of run ``src`` for every lane of ``ts`` (paper: transfer learning)."""
    src_cfg, n_src = check_transfer_source(src, config)
    src_groups = build_groups(src_cfg)
    src_init, _, _ = make_program(src_cfg, src_groups)
    template = jax.eval_shape(jax.vmap(src_init, in_axes=(0, None)),
                              jnp.zeros((n_src, 2), jnp.uint32),
                              tuple(g.table for g in src_groups))
    template = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), template)
    src_ts, _ = load_checkpoint(src / "checkpoint.msgpack", template)
    idx = np.arange(ts.env_steps.shape[0]) % n_src
    agent = jax.tree_util.tree_map(lambda x: np.asarray(x)[idx], src_ts.agent)
    return put(agent, sharding)


def read_config(run: Path) -> TrainConfig:
    """The ``TrainConfig`` of a run folder; ``RunError`` when it is missing or malformed."""
    saved = read_json(Path(run) / "config.json")
    try:
        return TrainConfig.from_json(saved["train"])
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise RunError(f"{Path(run) / 'config.json'} is not a jaxuam training config: "
                       f"{err}") from err
