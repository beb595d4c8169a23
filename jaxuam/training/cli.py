"""``train.py`` / ``jaxuam-train``: train, resume or evaluate a DDPG pilot.

Bad input (including a run that cannot fit, or an output folder that holds another run) gets one
line and exit status 2; a diverged run exit status 3; Ctrl-C exit status 130 with what was kept.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

from jaxuam.agents.ddpg import DDPGConfig
from jaxuam.airspace.stages import STAGE_REGISTRY, stage_names
from jaxuam.config import PAPER_REWARDS, REWARD_KINDS
from jaxuam.layouts import OBS_LAYOUTS
from jaxuam.maps.geojson import MapError, read_map
from jaxuam.maps.stage import register_map_stage
from jaxuam.runtime import cli, compile_cache, distributed, sizing
from jaxuam.runtime.folder import INCOMPLETE, OutputFolder
from jaxuam.training.config import TrainConfig
from jaxuam.training.driver import RunStatus
from jaxuam.training.inloop_eval import KEEP_BY
from jaxuam.training.presets import PRESET_LAYOUTS, PRESET_REWARDS, PRESETS
from jaxuam.training.stopping import TARGET_HOLD_EVALS

PROG = cli.prog_name("train.py")

MAP_UAVS = 10
"""UAVs per airspace of a run on a map (``--uavs``), as the ``swarm`` stage's."""


def parser() -> argparse.ArgumentParser:
    """The command-line interface; defaults come from ``TrainConfig`` and the presets."""
    d = TrainConfig()
    budgets = ", ".join(f"{s.name} {s.train_steps:,}" for s in STAGE_REGISTRY.values() if s.trainable)
    p = argparse.ArgumentParser(
        prog=PROG, formatter_class=cli.HelpFormatter,
        description="Train (or evaluate) a DDPG pilot in the jaxuam airspace simulator.",
    )
    p.add_argument("--stage", default=d.stage, action=_Given, help="stage to train on: "
                   + ", ".join(stage_names(trainable=True)) + "; --evaluate also takes "
                   + ", ".join(stage_names(trainable=False, mixture=False)))
    p.add_argument("--map", default=None, metavar="GEOJSON", type=cli.path_arg,
                   help="train (or --evaluate) on a map's airspace instead of a stage: --uavs "
                   "UAVs flying between its vertiports among its zones and obstacles")
    p.add_argument("--uavs", type=int, default=MAP_UAVS, help="UAVs per airspace on --map")
    p.add_argument("--reward", default=None, choices=list(REWARD_KINDS),
                   help="destination term of the reward: dot product (Eq. 7), distance (Eq. 6), "
                        "progress (distance gained per longest step; beyond the paper) or route "
                        "(progress along the planner's route, less 0.1 per step; beyond the paper); "
                        "default: the preset's (" + ", ".join(
                            f"{k} {v}" for k, v in PRESET_REWARDS.items()) + ")")
    p.add_argument("--preset", default=d.preset, choices=sorted(PRESETS),
                   help="learner hyper-parameters: ours (fast on CPU) or the paper's Table 1")
    p.add_argument("--steps", type=int, default=None,
                   help=f"parallel environment steps per seed (default: the stage's budget: {budgets})")
    p.add_argument("--envs", type=int, default=d.n_envs, help="airspaces stepped in parallel per seed")
    p.add_argument("--seeds", type=int, default=d.seeds, help="seeds trained at once (lanes)")
    p.add_argument("--seed", type=int, default=d.seed, help="first seed")
    p.add_argument("--obs-layout", default=None, choices=sorted(OBS_LAYOUTS),
                   help="observation layout (default: the preset's: " + ", ".join(
                       f"{k} {v}" for k, v in PRESET_LAYOUTS.items()) + ")")
    p.add_argument("--ddpg", default=None, metavar="KEY=VALUE,...",
                   help="change learner hyper-parameters of the preset, e.g. "
                   "twin_critics=true,n_step=3 (fields of DDPGConfig)")
    for flag, what in (("los", "other UAV inside the 150 m protected zone"),
                       ("conflict", "predicted conflict (closest approach < 150 m within 30 s)")):
        p.add_argument(f"--{flag}-cost", type=float, default=getattr(d, f"{flag}_cost"),
                       metavar="REWARD", help=f"charge per step for each {what}, times its depth "
                       "(default %(default)s: none; a radar layout)")
    add_eval_flags(p, d)
    targets = ", ".join(f"{s.name} {100 * s.target_success:g}%%" for s in STAGE_REGISTRY.values()
                        if s.target_success is not None)  # %% in argparse help is one %
    p.add_argument("--target", type=_target, default="stage", metavar="SUCCESS|none",
                   help="stop once the in-loop evaluation of every seed holds this greedy success "
                   f"{TARGET_HOLD_EVALS} times in a row; 'none': train every step (default: on "
                   f"the stage's own budget its target: {targets}; with --steps none)")
    p.add_argument("--updates-per-step", type=int, default=None,
                   help="gradient updates per parallel step (default: the preset's: " + ", ".join(
                       f"{k} {v.updates_per_step}" for k, v in PRESETS.items()) + ")")
    p.add_argument("--chunk-steps", type=int, default=d.chunk_steps,
                   help="parallel steps per jitted chunk (one log row and checkpoint each)")
    p.add_argument("--eval-episodes", type=int, default=d.eval_episodes,
                   help="greedy evaluation episodes")
    add_run_flags(p, d)
    distributed.add_flags(p)
    return p


def add_eval_flags(p: argparse.ArgumentParser, d: TrainConfig) -> None:
    """The flags of ``parser`` that say how the in-loop evaluation flies and keeps a policy."""
    p.add_argument("--eval-every", type=int, default=d.eval_every,
                   help="chunks between evaluations inside training (0: none); the best policy "
                   "is kept (policy.*) beside the last (last/policy.*)")
    p.add_argument("--eval-during", type=int, default=d.eval_during,
                   help="episodes per stage (mixture cell) of those evaluations, at least")
    p.add_argument("--eval-flights", type=int, default=d.eval_flights, metavar="FLIGHTS",
                   help="UAV flights per cell of those evaluations, at least: a cell of n UAVs "
                   "flies max(--eval-during, FLIGHTS / n) airspaces (default %(default)s: "
                   "--eval-during everywhere)")
    p.add_argument("--keep-by", default=d.keep_by, choices=KEEP_BY,
                   help="which in-loop summary keeps a policy: score (mean success over the "
                   "groups) or margin (the weakest stage's lower 95%% bound less its target; "
                   "docs/training.md) (default %(default)s)")


def add_run_flags(p: argparse.ArgumentParser, d: TrainConfig) -> None:
    """The flags of ``parser`` that say what a run does with its folders, checkpoints and time."""
    p.add_argument("--out", default=None, type=cli.path_arg,
                   help="run folder (default: runs/<stage>-<reward>-seed<seed>; "
                   "with --evaluate: runs/eval-<stage>-seed<seed>)")
    p.add_argument("--overwrite", action="store_true", help="replace the run in --out")
    p.add_argument("--init-from", default=None, metavar="RUN", type=cli.path_arg,
                   help="start from the trained agent of run folder RUN (transfer learning), or "
                   "from the actor of a policy folder such as jaxuam/pretrained (fresh critics)")
    p.add_argument("--curriculum", default=None, metavar="S1,S2",
                   help="train stages one after another, each from the last (e.g. ppz,dense)")
    p.add_argument("--resume", default=None, metavar="RUN", type=cli.path_arg,
                   help="continue the stopped run RUN")
    p.add_argument("--compare-rewards", action="store_true",
                   help="train with both rewards in one call and draw the paper's Figure 3")
    p.add_argument("--evaluate", default=None, metavar="RUN", type=cli.path_arg,
                   help="evaluate the policy of RUN on --stage instead of training (writes to --out)")
    p.add_argument("--checkpoint-every-s", type=float, default=d.checkpoint_every_s,
                   help="seconds between checkpoints (0: after every chunk; the last is always "
                   "saved): a crash loses at most this much training")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="stop training after this many minutes (compilation included), then "
                   "evaluate and save as usual; eval.json records the steps reached")
    p.add_argument("--accept-long-run", action="store_true",
                   help=cli.LONG_RUN_HELP)
    p.add_argument("--no-progress", action="store_true", help="no progress line")
    cli.add_compile_cache_flag(p)


def _target(text: str) -> float | str | None:
    """``--target``: a success rate in [0, 1], ``none``, or ``stage`` (the stage's own, the default)."""
    if text.strip().lower() in ("none", "stage"):
        return None if text.strip().lower() == "none" else "stage"
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a success rate in [0, 1] or 'none', got {text!r}")
    return value


def given_flags(argv: list[str] | None) -> set[str]:
    """The flags (``dest`` names) that the command line ``argv`` gives, defaults left out."""
    p = parser()
    for action in p._actions:
        action.default = argparse.SUPPRESS
    return set(vars(p.parse_known_args(argv)[0]))


def _given(args: argparse.Namespace) -> set[str]:
    """``args.given`` (``main`` sets it), else the flags whose values are not the defaults."""
    given = getattr(args, "given", None)
    if given is not None:
        return given
    defaults = vars(parser().parse_args([]))
    return {k for k, v in vars(args).items() if k in defaults and v != defaults[k]}


def _flags(names) -> str:
    return ", ".join(f"--{n.replace('_', '-')}" for n in names)


TRAINING_FLAGS = ("steps", "envs", "seeds", "obs_layout", "ddpg", "eval_every", "eval_during",
                  "eval_flights", "keep_by",
                  "target", "updates_per_step", "chunk_steps", "checkpoint_every_s",
                  "max_minutes", "los_cost", "conflict_cost")
"""Flags of how a run trains: none applies to ``--evaluate``."""

RESUME_KEEPS = ("stage", "map", "uavs", "reward", "preset", "seed", "eval_episodes", "out",
                "overwrite", *(f for f in TRAINING_FLAGS
                               if f not in ("checkpoint_every_s", "max_minutes")))
"""Flags a resumed run takes from its ``config.json`` (its folder is ``--resume``'s): refused.
``--checkpoint-every-s`` and ``--max-minutes`` say what this call does, and apply."""


def check_mode_flags(args: argparse.Namespace) -> None:
    """``InputError`` for a flag that ``--resume`` or ``--evaluate`` would not use.

    A resumed run continues with the settings it was started with; an evaluation flies the
    policy as trained (its own observation layout and network) on ``--stage`` or ``--map``.
    """
    given = _given(args)
    if args.resume:
        dropped = [f for f in RESUME_KEEPS if f in given]
        if dropped:
            raise cli.InputError(
                f"{_flags(dropped)}: --resume continues {args.resume} with the settings it was "
                f"started with ({Path(args.resume) / 'config.json'}); to change them start a new "
                f"run (--init-from {args.resume} starts from its agent)")
    if args.evaluate:
        dropped = [f for f in TRAINING_FLAGS if f in given]
        if dropped:
            raise cli.InputError(
                f"{_flags(dropped)}: --evaluate trains nothing; it flies the policy of "
                f"{args.evaluate} as trained (its own observation layout and network) on --stage "
                "or --map, with --eval-episodes, --seed and --reward")


class _Given(argparse.Action):
    """Store the value and note that the flag was given (``--stage`` with ``--map`` is refused)."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        setattr(namespace, self.dest + "_given", True)


def use_map(args: argparse.Namespace) -> None:
    """Set ``--stage`` to the stage of ``--map`` (registered here), if a map is given.

    ``MapError`` for a bad map file; ``InputError`` for ``--stage`` with ``--map``.
    """
    if args.map is None and "uavs" in _given(args):
        raise cli.InputError("--uavs sets the UAVs per airspace of --map; a stage has its own")
    if args.map is None or getattr(args, "map_stage", None) is not None:  # none, or done
        return
    if getattr(args, "stage_given", False):
        raise cli.InputError("--stage and --map: the map is the airspace; give one of them")
    if args.evaluate and "uavs" not in _given(args):
        args.uavs = run_uavs(Path(args.evaluate), args.uavs)
    if args.uavs < 1:
        raise cli.InputError("--uavs must be >= 1")
    try:
        args.stage = args.map_stage = register_map_stage(args.map, args.uavs)
    except ValueError as err:
        if isinstance(err, MapError):
            raise
        raise cli.InputError(str(err)) from err


def run_uavs(run: Path, default: int) -> int:
    """The UAVs per airspace ``run`` was trained with on a map, else ``default``."""
    from jaxuam.maps.stage import map_stage_uavs
    from jaxuam.runtime.runio import RunError, read_json

    try:
        config = read_json(run / "config.json")["train"]
        return map_stage_uavs(str(config["stage"])) if config.get("map_path") else default
    except (RunError, OSError, ValueError, KeyError, TypeError):
        return default  # not a run folder: load_policy_dir says so


def check_args(args: argparse.Namespace) -> None:
    """Refuse malformed arguments (``InputError``) before anything is built."""
    if args.map is not None and args.curriculum:  # before the map's stage is registered
        raise cli.InputError("--curriculum and --map: a curriculum trains stages one after "
                             "another, --map trains the map's airspace; give one of them (a "
                             "map's run may start from a stage's with --init-from)")
    use_map(args)
    if args.stage not in STAGE_REGISTRY:
        raise cli.InputError(f"unknown stage {args.stage!r}; choose one of "
                             f"{', '.join(STAGE_REGISTRY)}")
    if args.evaluate and STAGE_REGISTRY[args.stage].mixture is not None:
        raise cli.InputError(f"--evaluate flies one stage ({', '.join(stage_names(mixture=False))}), "
                             f"not the mixture {args.stage!r}")
    if args.eval_every < 0:
        raise cli.InputError("--eval-every must be >= 0")
    if args.target not in ("stage", None) and args.eval_every == 0:
        raise cli.InputError("--target needs the in-loop evaluation (--eval-every > 0)")
    for flag, unused in (("--eval-flights", args.eval_flights != TrainConfig.eval_flights),
                         ("--keep-by", args.keep_by != TrainConfig.keep_by)):
        if unused and args.eval_every == 0:
            raise cli.InputError(f"{flag} needs the in-loop evaluation (--eval-every > 0)")
    if args.max_minutes is not None and not args.max_minutes > 0:
        raise cli.InputError("--max-minutes must be > 0")
    for name in ("envs", "seeds", "chunk_steps", "eval_episodes", "eval_during", "steps",
                 "updates_per_step"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise cli.InputError(f"--{name.replace('_', '-')} must be >= 1")
    exclusive = [n for n in ("evaluate", "resume", "curriculum") if getattr(args, n)]
    if len(exclusive) > 1:
        raise cli.InputError(f"--{exclusive[0]} and --{exclusive[1]} cannot be combined")
    if args.compare_rewards and args.curriculum:
        raise cli.InputError("--compare-rewards trains one stage; it cannot be combined with "
                             "--curriculum")
    if args.compare_rewards and args.reward is not None:
        raise cli.InputError("--compare-rewards trains the paper's two rewards ("
                             f"{', '.join(PAPER_REWARDS)}); --reward has no effect with it")
    mode = "--evaluate" if args.evaluate else "--resume" if args.resume else None
    for name in ("init_from", "compare_rewards"):
        if mode and getattr(args, name):
            raise cli.InputError(f"--{name.replace('_', '-')} has no effect with {mode}")
    check_mode_flags(args)
    cli.check_seed(args.seed, args.seeds)  # the reward lanes of --compare-rewards share the seeds


def ddpg_overrides(text: str | None) -> dict:
    """``"twin_critics=true,n_step=3"`` -> ``{"twin_critics": True, "n_step": 3}`` (typed by field)."""
    if not text:
        return {}
    fields = {f.name: f for f in DDPGConfig.__dataclass_fields__.values()}
    out = {}
    for item in text.split(","):
        name, eq, value = (part.strip() for part in item.partition("="))
        if not eq or name not in fields:
            raise cli.InputError(f"--ddpg {item!r}: expected KEY=VALUE with KEY one of "
                                 f"{', '.join(sorted(fields))}")
        if name in out:
            raise cli.InputError(f"--ddpg {name} is given twice; give each key once")
        default = getattr(DDPGConfig(), name)
        try:
            if isinstance(default, bool):
                if value.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(value)
                out[name] = value.lower() in ("true", "1")
            elif isinstance(default, tuple):
                out[name] = tuple(int(w) for w in value.split("x"))
            else:
                out[name] = type(default)(value)
        except ValueError as err:
            raise cli.InputError(f"--ddpg {name}: cannot read {value!r} as "
                                 f"{type(default).__name__} (tuples as 64x64)") from err
    return out


def chosen_reward(args: argparse.Namespace) -> str:
    """The reward a run trains with.

    ``--reward``, else the first of the paper's two with ``--compare-rewards`` (its lanes), else
    the preset's (``PRESET_REWARDS``).
    """
    if args.reward is not None:
        return args.reward
    return PAPER_REWARDS[0] if args.compare_rewards else PRESET_REWARDS[args.preset]


def config_from_args(args: argparse.Namespace, stage: str) -> TrainConfig:
    """The ``TrainConfig`` that ``train.py``'s arguments describe for ``stage``."""
    ddpg = PRESETS[args.preset]
    if args.updates_per_step is not None:
        ddpg = ddpg.replace(updates_per_step=args.updates_per_step)
    try:
        ddpg = ddpg.replace(**ddpg_overrides(args.ddpg))
        return TrainConfig.for_stage(
            stage, steps=args.steps, reward=chosen_reward(args), preset=args.preset, n_envs=args.envs,
            chunk_steps=args.chunk_steps,
            learning_starts=min(TrainConfig.learning_starts, ddpg.buffer_size),
            seeds=args.seeds, seed=args.seed, eval_episodes=args.eval_episodes,
            obs_layout=args.obs_layout, eval_every=args.eval_every, target=args.target,
            eval_during=args.eval_during, eval_flights=args.eval_flights, keep_by=args.keep_by,
            checkpoint_every_s=args.checkpoint_every_s, ddpg=ddpg,
            los_cost=args.los_cost, conflict_cost=args.conflict_cost, **map_record(args.map),
        )
    except ValueError as err:
        raise cli.InputError(str(err)) from err


def map_record(path: str | None) -> dict:
    """``TrainConfig``'s map fields of ``--map``: its path, SHA-256 and projection error."""
    if path is None:
        return {}
    m = read_map(path)
    return {"map_path": path, "map_sha256": m.sha256,
            "map_projection_error_m": m.projection_error_m}


def check_map_unchanged(run: Path, config: TrainConfig) -> None:
    """``RunError`` when the map file a run trained on is not the one it was started with."""
    from jaxuam.runtime.runio import RunError

    if not config.map_path or not config.map_sha256:
        return
    now = read_map(config.map_path).sha256
    if now != config.map_sha256:
        raise RunError(f"{run} trained on {config.map_path} as it was (sha256 "
                       f"{config.map_sha256[:12]}...); the file has changed since (sha256 "
                       f"{now[:12]}...): resuming would train on another airspace. Put the map "
                       "back, or start a new run on it (--init-from keeps the agent)")


def print_summary(summary: dict, log=print) -> None:
    """One line per lane of a run's final evaluation."""
    for lane in summary["lanes"]:
        if "stages" in lane:
            log(f"  seed {lane['seed']} ({lane['reward']}): mean success "
                f"{lane['success_rate']:.1%} over {len(lane['stages'])} stages")
            for stage, result in lane["stages"].items():
                print_summary({"lanes": [{**result, "seed": stage, "reward": lane["reward"]}]},
                              log)
            continue
        lo, hi = lane["success_ci95"]
        r = lane["rates"]
        log(f"  seed {lane['seed']} ({lane['reward']}): success {lane['success_rate']:.1%} "
            f"[95% CI {lo:.1%}, {hi:.1%}]  collision {r['collided']:.1%}  PPZ {r['entered_ppz']:.1%}  "
            f"exit {r['exited']:.1%}  time-out {r['timed_out']:.1%}  ({lane['uav_flights']} flights)")
    if len(summary["lanes"]) > 1:
        log(f"  mean success {summary['success_rate_mean']:.1%} +- {summary['success_rate_std']:.1%} "
            "(std over lanes)")


def run_evaluate(args: argparse.Namespace, session: Session) -> int:
    """``--evaluate RUN``: fly RUN's policy on ``--stage``; write ``eval_<stage>.json`` to ``--out``."""
    from jaxuam.runtime.runio import load_policy_dir, write_json
    from jaxuam.training.evaluate import estimate as evaluate_estimate
    from jaxuam.training.evaluate import evaluate

    run = Path(args.evaluate)
    policy = load_policy_dir(run)
    out = Path(args.out or f"runs/eval-{args.stage}-seed{args.seed}")
    name = f"eval_{args.stage}.json"
    if out.resolve() == run.resolve():
        raise cli.InputError(f"--out {out} is the policy's own folder; evaluations go elsewhere")
    need, seconds = evaluate_estimate(args.stage, args.eval_episodes)
    sizing.check_fits(f"evaluating {args.eval_episodes:,} episodes", need, seconds, args.accept_long_run)
    print(f"evaluating {run} on {args.stage} ({STAGE_REGISTRY[args.stage].doc}): "
          f"{args.eval_episodes:,d} episodes, estimated {sizing.format_duration(seconds)}, "
          f"{need / 2**30:.1f} GiB", flush=True)
    folder = OutputFolder(out, (name,))
    writer = distributed.is_writer()  # every process evaluates; process 0 writes
    if writer:
        folder.claim(overwrite=args.overwrite)
        session.run.folder = folder
    bar = cli.Progress(writer and not args.no_progress)
    try:
        result = evaluate(policy.params, policy.net, args.stage, args.eval_episodes,
                          seed=args.seed, reward=chosen_reward(args), progress=bar)
    finally:
        bar.close()
    if not writer:
        return 0
    result["policy"] = str(run)
    lo, hi = result["success_ci95"]
    print(f"{run} on {args.stage}: success {result['success_rate']:.1%} [95% CI {lo:.1%}, {hi:.1%}] "
          f"over {result['uav_flights']} flights; " +
          ", ".join(f"{k} {v:.1%}" for k, v in result["rates"].items() if k != "arrived"))
    write_json(out / name, result)
    folder.finish()
    print(f"wrote {out / name}")
    if result["reward"] == "route":
        print(f"note: its mean_return is {result['mean_return_of']}")
    return 0


def run_resume(args: argparse.Namespace, session: Session) -> int:
    """``--resume RUN``: continue a stopped run from its last checkpoint."""
    from jaxuam.runtime.runio import RunError, read_json
    from jaxuam.training.driver import read_config, train

    run = Path(args.resume)
    if not run.is_dir():
        raise RunError(f"no run folder {run}")
    config = read_config(run)
    check_map_unchanged(run, config)
    if "checkpoint_every_s" in _given(args):  # this call's checkpoints: the numbers are the same
        config = config.replace(checkpoint_every_s=args.checkpoint_every_s)
    summary = train(config, run, resume=True, rewards=read_json(run / "config.json").get("rewards"),
                    progress=cli.Progress(not args.no_progress),
                    accept_long_run=args.accept_long_run,
                    max_train_s=None if args.max_minutes is None else 60 * args.max_minutes,
                    status=session.run)
    if distributed.is_writer():
        print_summary(summary)
    return 0


def training_stages(args: argparse.Namespace) -> list[str]:
    """The stages ``args`` train, one after another; ``InputError`` for one that cannot train."""
    stages = args.curriculum.split(",") if args.curriculum else [args.stage]
    trainable = stage_names(trainable=True)
    for s in stages:
        if s not in trainable:
            raise cli.InputError(f"cannot train on stage {s!r}; training stages are "
                                 f"{', '.join(trainable)}")
    return stages


def run_folders(args: argparse.Namespace) -> list[Path]:
    """The run folder of every stage ``args`` train (one per stage of a curriculum)."""
    stages = training_stages(args)
    reward = "compare" if args.compare_rewards else chosen_reward(args)
    root = Path(args.out or f"runs/{'-'.join(stages)}-{reward}-seed{args.seed}")
    return [root / stage for stage in stages] if len(stages) > 1 else [root]


def run_training(args: argparse.Namespace, session: Session) -> int:
    """Train one stage, or a curriculum of stages each from the last."""
    from jaxuam.training.driver import train

    rewards = list(PAPER_REWARDS) if args.compare_rewards else None
    init_from = Path(args.init_from) if args.init_from else None
    for stage, out in zip(training_stages(args), run_folders(args), strict=True):
        session.run = RunStatus()  # a new stage: nothing of it on disk yet
        summary = train(config_from_args(args, stage), out, init_from=init_from, rewards=rewards,
                        overwrite=args.overwrite, progress=cli.Progress(not args.no_progress),
                        accept_long_run=args.accept_long_run,
                        max_train_s=None if args.max_minutes is None else 60 * args.max_minutes,
                        status=session.run)
        session.finished.append(out)
        if distributed.is_writer():
            print(f"{stage}: wrote {out} (train {summary['train_wall_s']:.0f} s)")
            print_summary(summary)
        init_from = out
    return 0


def check_inputs(args: argparse.Namespace) -> None:
    """Every check of ``args``, and of the files they name, that needs no JAX device.

    Run before joining other processes, so that bad input is refused at once (``InputError``).

    The run's size (memory, time) and its checkpoints are checked later, still before the output
    folder is touched or anything compiles.
    """
    from jaxuam.runtime.runio import RunError, load_policy_dir
    from jaxuam.training.driver import check_transfer_source, read_config

    check_args(args)
    try:
        if args.evaluate:
            load_policy_dir(Path(args.evaluate))
        elif args.resume:
            read_config(Path(args.resume))
        else:
            configs = [config_from_args(args, stage) for stage in training_stages(args)]
            if args.init_from:
                check_transfer_source(Path(args.init_from), configs[0])
            elif configs[0].ddpg.anchor_weight > 0:
                raise cli.InputError("--ddpg anchor_weight holds the actor near the policy the "
                                     "run starts from: give that policy with --init-from")
    except RunError as err:
        raise cli.InputError(str(err)) from err


def run(args: argparse.Namespace, session: Session | None = None) -> int:
    """Run what the parsed ``args`` ask for; returns the exit status.

    ``session`` is kept up to date with what the run has put on disk.
    """
    from jaxuam.runtime.runio import RunError
    from jaxuam.training.driver import TrainingDivergedError

    session = session if session is not None else Session()
    check_args(args)
    try:
        if args.evaluate:
            return run_evaluate(args, session)
        if args.resume:
            return run_resume(args, session)
        return run_training(args, session)
    except (RunError, ValueError) as err:
        raise cli.InputError(str(err)) from err
    except TrainingDivergedError as err:
        print(f"{PROG}: {err}", file=sys.stderr)
        return 3


def main(argv: list[str] | None = None) -> int:
    """Parse arguments and run; returns the exit status."""
    from jaxuam.runtime.hostdevices import set_cpu_devices

    args = parser().parse_args(argv)
    args.given = given_flags(argv)
    set_cpu_devices()
    session = Session()

    def go() -> int:
        check_inputs(args)
        compile_cache.enable(args.no_compile_cache)
        distributed.join(args)
        code = run(args, session)
        distributed.leave()
        return code

    return cli.main_wrapper(PROG, go, lambda: interrupted(args, session))


@dataclass
class Session:
    """What this command has put on disk so far: the run it is in, and the stages finished."""

    run: RunStatus = field(default_factory=RunStatus)
    finished: list[Path] = field(default_factory=list)


def interrupted(args: argparse.Namespace, session: Session) -> str:
    """What an interrupted command of ``args`` left, in words, and what ``--resume`` would do.

    A training run stopped before its first checkpoint holds nothing to resume: its files are
    removed (the folder is as before, less what ``--overwrite`` removed).
    """
    run, done = session.run, session.finished
    before = f"finished: {', '.join(map(str, done))}; " if done else ""
    folder = run.folder
    if folder is None or not folder.claimed:
        return before + "nothing was written"
    if args.evaluate:
        return folder.interrupted()
    if run.checkpoint_chunk == 0:
        folder.abandon()
        first = (f"after {args.checkpoint_every_s:g} s of training" if args.checkpoint_every_s > 0
                 else "after the first chunk")
        return (f"{before}no checkpoint had been written yet (the first is written {first}), so "
                f"there is nothing to resume: {folder.kept()}")
    k, n = run.checkpoint_chunk, run.n_chunks
    then = ("runs the final evaluation" if k == n else
            f"trains chunks {k + 1}..{n}, then evaluates")
    return (f"{before}{folder.path} is marked {INCOMPLETE} and keeps its checkpoint after chunk "
            f"{k}/{n}: --resume {folder.path} {then}")


if __name__ == "__main__":
    sys.exit(main())
