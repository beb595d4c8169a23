"""Train a DDPG pilot for a jaxuam stage (thin CLI over ``jaxuam.training``).

Examples::

    python train.py --stage free                         # dot-product reward, default preset
    python train.py --stage free --compare-rewards       # both rewards in one call (paper Fig. 3)
    python train.py --stage ppz --out runs/ppz
    python train.py --stage dense --init-from runs/ppz   # transfer learning (paper, Training)
    python train.py --curriculum ppz,dense --out runs/cur
    python train.py --resume runs/ppz                    # continue a stopped run
    python train.py --evaluate runs/cur/dense --stage crossing

Exit status: 0 on success, 2 on bad input (with one line saying why), 3 if training diverged.
"""

from __future__ import annotations

import argparse
import sys


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="train.py",
        description="Train (or evaluate) a DDPG pilot in the jaxuam airspace simulator.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--stage", default="free", help="stage to train or evaluate on: free, ppz, dense "
                   "swarm or traffic (training), or also crossing (--evaluate)")
    p.add_argument("--reward", default="dot", choices=["dot", "distance"],
                   help="destination term of the reward: dot product (Eq. 7) or distance (Eq. 6)")
    p.add_argument("--preset", default="default", choices=["default", "paper"],
                   help="learner hyper-parameters: ours (fast on CPU) or the paper's Table 1")
    p.add_argument("--steps", type=int, default=None,
                   help="parallel environment steps per seed (default: the stage's budget)")
    p.add_argument("--envs", type=int, default=64, help="airspaces stepped in parallel per seed")
    p.add_argument("--seeds", type=int, default=1, help="seeds trained at once (vmapped)")
    p.add_argument("--seed", type=int, default=0, help="first seed")
    p.add_argument("--updates-per-step", type=int, default=None,
                   help="gradient updates per parallel step (default: the preset's)")
    p.add_argument("--chunk-steps", type=int, default=250,
                   help="parallel steps per jitted chunk (one log row and checkpoint each)")
    p.add_argument("--eval-episodes", type=int, default=1000, help="greedy evaluation episodes")
    p.add_argument("--out", default=None, help="run folder (default runs/<stage>-<reward>-seed<seed>)")
    p.add_argument("--init-from", default=None, metavar="RUN",
                   help="start from the trained agent of run folder RUN (transfer learning)")
    p.add_argument("--curriculum", default=None, metavar="S1,S2",
                   help="train stages one after another, each from the last (e.g. ppz,dense)")
    p.add_argument("--resume", default=None, metavar="RUN", help="continue the stopped run RUN")
    p.add_argument("--compare-rewards", action="store_true",
                   help="train with both rewards in one call and draw the paper's Figure 3")
    p.add_argument("--evaluate", default=None, metavar="RUN",
                   help="evaluate the policy of RUN on --stage instead of training")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    """Parse arguments and run; returns the exit status."""
    parser = _parser()
    args = parser.parse_args(argv)

    def bad(msg: str) -> int:
        print(f"train.py: error: {msg}", file=sys.stderr)
        return 2

    from jaxuam.config import STAGES

    if args.stage not in STAGES:
        return bad(f"unknown stage {args.stage!r}; choose one of {', '.join(STAGES)}")
    for name in ("envs", "seeds", "chunk_steps", "eval_episodes"):
        if getattr(args, name) < 1:
            return bad(f"--{name.replace('_', '-')} must be >= 1")
    if args.steps is not None and args.steps < 1:
        return bad("--steps must be >= 1")
    if args.updates_per_step is not None and args.updates_per_step < 1:
        return bad("--updates-per-step must be >= 1")
    exclusive = [n for n in ("evaluate", "resume", "curriculum") if getattr(args, n)]
    if len(exclusive) > 1:
        return bad(f"--{exclusive[0]} and --{exclusive[1]} cannot be combined")

    from jaxuam.hostdevices import set_cpu_devices

    set_cpu_devices()
    from jaxuam.runio import RunError
    from jaxuam.training import TrainingDivergedError, run_cli

    try:
        return run_cli(args)
    except RunError as err:
        return bad(str(err))
    except ValueError as err:
        return bad(str(err))
    except TrainingDivergedError as err:
        print(f"train.py: {err}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("\ntrain.py: interrupted; continue with --resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
