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
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.agents.ddpg import DDPG, AgentState
from jaxuam.agents.networks import NetSpec, PolicyNet
from jaxuam.config import ACTION_SIZE, EnvLimits
from jaxuam.errors import TooLargeError
from jaxuam.evaluation.tally import OUTCOMES
from jaxuam.host import MEMORY_SHARE, available_memory_bytes, peak_rss_bytes
from jaxuam.plots import TRAINING_FIGURES
from jaxuam.runtime import sizing
from jaxuam.runtime.distributed import gather, is_writer, put
from jaxuam.runtime.folder import INCOMPLETE, OutputFolder
from jaxuam.runtime.runio import (
    Policy,
    RunError,
    load_checkpoint,
    load_policy_dir,
    read_json,
    save_checkpoint,
    save_policy,
    write_csv,
    write_json,
)
from jaxuam.runtime.sizing import check_fits, format_duration
from jaxuam.training.config import TrainConfig
from jaxuam.training.evaluate import estimate as evaluate_estimate
from jaxuam.training.evaluate import evaluate
from jaxuam.training.inloop_eval import EvalSet, make_eval_set
from jaxuam.training.lanes import lane_mesh, lanes_of, per_lane
from jaxuam.training.loop import TrainState, make_train, uses_teacher, was_evaluated
from jaxuam.training.mixture import BuiltGroup, build, mixture_of
from jaxuam.training.release import RELEASE_FILE, load_release, save_release
from jaxuam.training.stopping import StopRule, target_reached

LAST_POLICY_DIR = "last"
"""Sub-folder of a run with the policy at the end of training (the run folder's own is the best)."""

RUN_FILES = ("config.json", "metrics.csv", "checkpoint.msgpack", RELEASE_FILE, "policy.msgpack",
             "policy.json",
             f"{LAST_POLICY_DIR}/policy.msgpack", f"{LAST_POLICY_DIR}/policy.json",
             "eval.json", *TRAINING_FIGURES)
"""The files a training run writes."""


class ProgressLine(Protocol):
    """Where a run reports its progress (the CLI passes ``jaxuam.runtime.cli.Progress``)."""

    def phase(self, name: str) -> None:
        """A new phase of the run begins."""

    def update(self, done: float, total: float, text: str = "") -> None:
        """``done`` of ``total`` units of the current phase."""

    def close(self) -> None:
        """The line is finished."""


class SilentProgress:
    """A ``ProgressLine`` that shows nothing."""

    def phase(self, name: str) -> None:
        """Nothing."""

    def update(self, done: float, total: float, text: str = "") -> None:
        """Nothing."""

    def close(self) -> None:
        """Nothing."""


class TrainingDivergedError(RuntimeError):
    """A NaN or infinite loss: training stopped, the last good checkpoint is kept."""


@dataclass
class RunStatus:
    """How far a run has got on disk, updated as it goes (the CLI words an interruption from it).

    Attributes:
        folder: the claimed output folder (``None``: nothing claimed yet, or not process 0).
        checkpoint_chunk: chunks that the folder's checkpoint holds (0: no checkpoint yet).
        n_chunks: chunks of the whole run.
    """

    folder: OutputFolder | None = None
    checkpoint_chunk: int = 0
    n_chunks: int = 0


def estimate(config: TrainConfig, groups: tuple[BuiltGroup, ...],
             n_lanes: int) -> tuple[float, float]:
    """(bytes of memory, seconds) a run will take, from its shapes (``jaxuam.runtime.sizing.training``).

    Seconds on this machine as loaded now: set-up, compilation, training and the final evaluation.
    """
    evaluations = [evaluate_estimate(stage, config.eval_episodes, runs=n_lanes)
                   for stage in mixture_of(config.stage).eval_stages]
    return sizing.training(config.ddpg, policy_net(config).spec, config.steps,
                           [(g.limits, g.n_envs) for g in groups], n_lanes, evaluations,
                           teacher=uses_teacher(config))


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
        evals = make_eval_set(groups, policy_net(config), config.eval_during, config.seed, n_chunks,
                              config.eval_flights)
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
            **{k: (v if v == v else "") for k, v in m.items() if k.startswith("eval_")},
        })
    return rows


def start(config: TrainConfig, s: Setup, out_dir: Path, resumed: tuple | None, source: Any,
          rewards: list[str], log) -> tuple[TrainState, list[dict], int]:
    """The state to train from: fresh, ``resumed`` or with the agent of a transfer ``source``.

    ``resumed`` comes from ``read_resume_point``, ``source`` is ``(folder, read_transfer_source)``.
    """
    if resumed is not None:
        ts, history, done = resumed
        log(f"resuming {out_dir} after chunk {done}/{s.n_chunks}")
        if isinstance(ts, dict):  # a release checkpoint: fresh airspaces and replay buffer
            log(f"from {RELEASE_FILE}: the learner as it was; the replay buffer refills by flying "
                f"the policy ({config.learning_starts:,} transitions before learning goes on)")
            ts = s.init(lane_keys(s), s.lane_params).replace(**ts)
        return put(ts, s.sharding), history, done
    ts = s.init(lane_keys(s), s.lane_params)
    if is_writer():
        write_json(out_dir / "config.json", {"train": config.to_json(), "rewards": rewards})
    if source is not None:
        src, agent = source
        ts = with_source(ts, agent, len(s.lanes), s.sharding)
        what = "agent" if isinstance(agent, AgentState) else "policy (fresh critics)"
        log(f"transfer learning: starting from the {what} of {src}")
    return ts, [], 0


def lane_keys(s: Setup) -> jax.Array:
    """The PRNG key of every lane (from its seed), laid out over the lanes' devices."""
    return put(jnp.stack([jax.random.PRNGKey(lane["seed"]) for lane in s.lanes]), s.sharding)


def read_resume_point(s: Setup, out_dir: Path,
                      target: float | None = None) -> tuple[Any, list[dict], int]:
    """(state, metrics history, chunks done) of ``out_dir``'s checkpoint; ``RunError`` if unusable.

    The checkpoint is read and checked against the run's shapes without compiling anything.
    Without ``checkpoint.msgpack`` the small ``release.msgpack`` is read instead (a run carried
    to another machine, ``training.release``): the state is then the dict of its kept fields.

    A finished run (no ``INCOMPLETE`` marker) whose checkpoint holds every chunk, or that
    stopped at its success target, is refused: nothing is left to resume. One stopped by
    ``--max-minutes`` continues to its last chunk.
    """
    template = jax.eval_shape(s.init, lane_keys(s), s.lane_params)
    path = out_dir / "checkpoint.msgpack"
    if not path.is_file() and (out_dir / RELEASE_FILE).is_file():
        path = out_dir / RELEASE_FILE
        ts, meta = load_release(path, template)
    else:
        ts, meta = load_checkpoint(path, template)
    done, history = meta.get("chunks_done"), meta.get("history")
    if not (isinstance(done, int) and 0 < done <= s.n_chunks and isinstance(history, list)):
        raise RunError(f"checkpoint {path} does not match this run "
                       f"(chunks done {done!r} of {s.n_chunks})")
    finished = not (out_dir / INCOMPLETE).exists()
    if done == s.n_chunks and finished:
        raise RunError(f"{out_dir} is a finished run (all {done} chunks and its evaluation): "
                       f"nothing to resume; --init-from {out_dir} starts a new run from it")
    reached = None if target is None else target_reached(history, target)
    if reached is not None and finished:
        raise RunError(f"{out_dir} is a finished run: {reached}; nothing to resume; "
                       f"--init-from {out_dir} starts a new run from it")
    return ts, history, done


def run_chunks(s: Setup, config: TrainConfig, ts: TrainState, history: list[dict], start_chunk: int,
               out_dir: Path, bar: ProgressLine, stop: StopRule | None = None,
               status: RunStatus | None = None) -> tuple[TrainState, dict | None]:
    """Train from chunk ``start_chunk`` to the end, checkpointing every ``checkpoint_every_s``.

    ``stop.check(history)``, when given, is asked after every chunk; a reason ends the training
    there. Returns the state and, for a run that stopped early, ``{"after_chunk", "of_chunks",
    "reason"}``. ``status.checkpoint_chunk`` follows every checkpoint written.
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
        reason = stop.check(history) if stop is not None and c + 1 < s.n_chunks else None
        due = time.perf_counter() - saved_at >= config.checkpoint_every_s
        if due or reason or c + 1 == s.n_chunks:
            state = gather(ts)  # every process takes part; process 0 writes
            if is_writer():
                meta = {"chunks_done": c + 1, "history": history}
                save_checkpoint(ckpt, state, meta)
                save_release(out_dir / RELEASE_FILE, state, meta)
            saved_chunk, saved_at = c + 1, time.perf_counter()
            if status is not None:
                status.checkpoint_chunk = saved_chunk
        if is_writer():
            write_csv(out_dir / "metrics.csv", history)
        succ = float(np.mean([r["success_rate"] for r in rows]))
        bar.update(c + 1 - start_chunk, s.n_chunks - start_chunk,
                   f"chunk {c + 1}/{s.n_chunks}, success {succ:.1%}, {rate:,.0f} env-steps/s")
        if reason:
            bar.close()
            return ts, {"after_chunk": c + 1, "of_chunks": s.n_chunks, "reason": reason}
    bar.close()
    return ts, None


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
        best = take(kept) if was_evaluated(float(score[i]), s.config.keep_by) else last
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
           train_wall_s: float, stopped: dict | None = None,
           estimated_bytes: float | None = None) -> dict:
    """Evaluate every lane's best policy, keep the best lane's (and its last), write eval.json.

    ``stopped``: why and where the run stopped before its last chunk (``eval.json`` keeps it);
    ``eval.json``'s ``memory`` holds the process's peak so far beside ``estimated_bytes``.
    """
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
        **({"stopped_early": stopped} if stopped is not None else {}),
        "memory": {"estimated_bytes": estimated_bytes, "peak_rss_bytes": peak_rss_bytes()},
    }
    if not is_writer():  # every process evaluates (on its own devices); process 0 writes
        return summary
    save_policy(out_dir, policies[best]["best"],
                policy_meta(config, s.limits, best, s.lanes, evals[best]["success_rate"]))
    save_policy(out_dir / LAST_POLICY_DIR, policies[best]["last"],
                policy_meta(config, s.limits, best, s.lanes, -1.0, which="last"))
    write_json(out_dir / "eval.json", summary)
    plot_training(history, out_dir, config.stage)
    return summary


def announce(config: TrainConfig, s: Setup, rewards: list[str], seconds: float, log,
             need_bytes: float | None = None) -> None:
    """Say what the run trains, on what, for how long, and when it would stop early.

    ``need_bytes``: its estimated memory, said beside the time.
    """
    if config.ddpg.tau == 1.0:
        log("note: tau = 1 (as printed in the paper's Table 1): the target networks are copies of "
            "the online networks after every update")
    log(f"training {config.stage} ({', '.join(rewards)} reward) with the {config.preset} preset: "
        f"{len(s.lanes)} lane(s) x {config.n_envs} airspaces, {config.steps:,} steps in "
        f"{s.n_chunks} chunks on {s.sharding.mesh.devices.size} device(s); estimated "
        f"{format_duration(seconds)} with compilation and the final evaluation"
        + ("" if need_bytes is None else f", {need_bytes / 2**30:.1f} GiB of memory")
        + ("" if config.target is None else
           f"; it stops early once its in-loop success holds {config.target:.1%}"))


def train(config: TrainConfig, out_dir: Path, *, init_from: Path | None = None,
          resume: bool = False, overwrite: bool = False, rewards: list[str] | None = None,
          progress: ProgressLine | None = None, accept_long_run: bool = False,
          max_train_s: float | None = None,
          log=print, status: RunStatus | None = None) -> dict:
    """Train (or continue) a run in ``out_dir``; returns the final evaluation summary.

    ``max_train_s``: stop training after the chunk that passes this many seconds (compilation
    included), then evaluate and save as usual; ``eval.json`` records the steps reached. A run
    also stops once its in-loop evaluation holds ``config.target`` (``training.stopping``);
    ``eval.json``'s ``stopped_early`` says where and why.
    ``status`` (a ``RunStatus``) is kept up to date with what is on disk.

    ``train_wall_s`` counts the chunks (compilation included), not the final evaluation.
    Every check (sizes, the checkpoint to resume, the transfer source) comes before the output
    folder is touched and before anything compiles: a refused run changes nothing on disk.

    Raises:
        TooLargeError: a run that cannot fit in memory or would run too long.
        FolderError: an output folder that holds another run (unless ``overwrite``) or cannot
            be written.
        RunError: an unusable checkpoint or transfer source, or a finished run to resume.
        TrainingDivergedError: a NaN or infinite loss.
    """
    out_dir = Path(out_dir)
    status = status if status is not None else RunStatus()
    rewards = lane_rewards(config, rewards)
    need, seconds = check_run_fits(config, rewards, max_train_s, accept_long_run)
    s = setup(config, rewards)
    resumed = read_resume_point(s, out_dir, config.target) if resume else None
    if resumed is not None:  # announce the chunks left, not the whole run
        left = max(config.steps - resumed[2] * config.chunk_steps, 1)
        seconds = estimate(config.replace(steps=left), s.groups, len(s.lanes))[1]
    source = None
    if init_from is not None and not resume:
        source = (Path(init_from), read_transfer_source(Path(init_from), config))
    folder = OutputFolder(out_dir, RUN_FILES)
    if is_writer():
        folder.claim(overwrite=overwrite, resume=resume,
                     hint=f" or --resume {out_dir} to continue it")
        status.folder = folder
    else:
        log = _quiet
    status.n_chunks = s.n_chunks
    status.checkpoint_chunk = resumed[2] if resumed is not None else 0
    ts, history, done = start(config, s, out_dir, resumed, source, rewards, log)
    announce(config, s, rewards, seconds, log, need)
    t0 = time.perf_counter()
    rule = StopRule(config.target, max_train_s, started=t0)
    bar = progress if progress is not None else SilentProgress()
    ts, stopped = run_chunks(s, config, ts, history, done, out_dir, bar, stop=rule, status=status)
    if stopped is not None:
        log(f"stopped after chunk {stopped['after_chunk']} of {stopped['of_chunks']}: "
            f"{stopped['reason']}")
    summary = finish(config, s, ts, history, out_dir, time.perf_counter() - t0, stopped, need)
    log(f"peak memory {summary['memory']['peak_rss_bytes'] / 2**30:.1f} GiB (estimated "
        f"{need / 2**30:.1f} GiB)")
    if is_writer():
        folder.finish()
    return summary


def lane_rewards(config: TrainConfig, rewards: list[str] | None) -> list[str]:
    """The reward kind of every lane (``[config.reward]`` unless given), checked.

    ``ValueError`` for a lane with the route reward in a run whose ``config.reward`` is not
    ``route``: the route's progress term is added only where the routes are carried.
    """
    rewards = rewards or [config.reward]
    if "route" in rewards and config.reward != "route":
        raise ValueError("a lane with the route reward needs config.reward 'route': the route's "
                         "progress term is added only where the routes are carried")
    return rewards


def check_run_fits(config: TrainConfig, rewards: list[str], max_train_s: float | None,
                   accept_long_run: bool) -> tuple[float, float]:
    """Refuse a run whose buffers or state cannot fit, or that would run too long.

    Returns its estimated (bytes of memory, seconds).

    Raises ``TooLargeError`` (``jaxuam.runtime.sizing.check_fits``).
    """
    groups = build_groups(config)
    n_lanes = config.seeds * len(rewards)
    need, seconds = estimate(config, groups, n_lanes)
    if max_train_s is not None:
        seconds = min(seconds, max_train_s + estimate(config.replace(steps=1), groups, n_lanes)[1])
    obs_size = groups[0].limits.obs_size
    buffers = sizing.replay_bytes(config.ddpg.buffer_size, obs_size, n_lanes, config.ddpg.clones)
    have = available_memory_bytes()
    if buffers > MEMORY_SHARE * have:
        raise TooLargeError(
            f"the replay buffers need {buffers / 2**30:.1f} GiB ({n_lanes} x "
            f"{config.ddpg.buffer_size:,} transitions) but only {have / 2**30:.1f} GiB of memory is "
            "available; lower the buffer size or the number of seeds"
        )
    check_fits(f"training {n_lanes} lane(s) x {config.n_envs} airspaces for {config.steps:,} steps",
               need, seconds, accept_long_run)
    return need, seconds


def _quiet(*_args) -> None:
    """The log of a process other than 0: it prints nothing."""


def check_transfer_source(src: Path, config: TrainConfig) -> tuple[TrainConfig | None, int]:
    """The config and lane count of transfer source ``src``; ``RunError`` if it cannot be used.

    ``src`` is a run folder (its checkpoint: the whole agent of every lane) or a policy folder
    (``policy.json`` and ``policy.msgpack`` only, such as ``jaxuam/pretrained``: its actor; the
    critics start fresh), whose config is then ``None``. Reads only the JSON files (and sees that
    the checkpoint is there): the CLI runs it before anything else; ``read_transfer_source``
    reads the weights themselves.
    """
    if not (src / "checkpoint.msgpack").is_file():
        if (src / "policy.json").is_file():
            check_policy_source(src, config)
            return None, 1
        raise RunError(f"--init-from {src}: no trained run there (checkpoint.msgpack missing) "
                       "and no policy (policy.json missing)")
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


def check_policy_source(src: Path, config: TrainConfig) -> Policy:
    """The policy of folder ``src``, checked: ``RunError`` unless it is the actor ``config`` trains."""
    policy = load_policy_dir(src)
    net = policy.net
    if net != policy_net(config):
        raise RunError(f"--init-from {src}: its policy is the network {net}, this run trains "
                       f"{policy_net(config)}: cannot transfer")
    if net.normalize:
        raise RunError(f"--init-from {src}: a policy with observation standardisation keeps no "
                       "running counts; start from its run folder instead")
    return policy


def read_transfer_source(src: Path, config: TrainConfig) -> AgentState | dict:
    """What run ``src`` passes on (transfer learning); ``RunError`` if unusable.

    A run folder: the final agent of every lane, numpy arrays with the lanes first. A policy
    folder: its actor's variables (``check_transfer_source``). Read and checked without
    compiling anything.
    """
    if not (src / "checkpoint.msgpack").is_file() and (src / "policy.json").is_file():
        return check_policy_source(src, config).params
    src_cfg, n_src = check_transfer_source(src, config)
    src_groups = build_groups(src_cfg)
    src_init, _, _ = make_program(src_cfg, src_groups)
    template = jax.eval_shape(jax.vmap(src_init, in_axes=(0, None)),
                              jax.ShapeDtypeStruct((n_src, 2), jnp.uint32),
                              tuple(g.table for g in src_groups))
    src_ts, _ = load_checkpoint(src / "checkpoint.msgpack", template)
    return src_ts.agent


def with_source(ts: TrainState, source: AgentState | dict, n_lanes: int, sharding) -> TrainState:
    """``ts`` (every lane) starting from a transfer source (``read_transfer_source``).

    An agent: lane ``k`` takes the source's lane ``k mod n``. An actor: every lane's actor and
    target actor become it; the critics, optimisers and statistics stay fresh. A run with an
    anchor (``DDPGConfig.anchor_weight``) is anchored to that actor.
    """
    if isinstance(source, AgentState):
        n_src = jax.tree_util.tree_leaves(source)[0].shape[0]
        idx = np.arange(n_lanes) % n_src
        agent = jax.tree_util.tree_map(lambda x: np.asarray(x)[idx], source)
        ts = ts.replace(agent=put(agent, sharding))
        actor = agent.actor
    else:
        actor = {"params": jax.tree_util.tree_map(
            lambda x: np.broadcast_to(np.asarray(x), (n_lanes,) + np.shape(x)), source["params"])}
        # Separate puts: the actor, its target and the anchor are separate buffers (the chunk
        # donates them).
        ts = ts.replace(agent=ts.agent.replace(actor=put(actor, sharding),
                                               target_actor=put(actor, sharding)))
    return ts if ts.anchor is None else ts.replace(anchor=put(actor, sharding))


def read_config(run: Path) -> TrainConfig:
    """The ``TrainConfig`` of a run folder; ``RunError`` when it is missing or malformed."""
    saved = read_json(Path(run) / "config.json")
    try:
        return TrainConfig.from_json(saved["train"])
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise RunError(f"{Path(run) / 'config.json'} is not a jaxuam training config: "
                       f"{err}") from err
