"""Greedy evaluation of a policy: the rollout engine on fresh airspaces, counted by the one tally.

``train.py --evaluate`` and the end of every training run use it; the capacity sweep flies the
same engine, so both give the same numbers for the same policy and episodes.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import numpy as np

from jaxuam.agents.networks import PolicyNet
from jaxuam.airspace.stages import make_stage
from jaxuam.config import EnvLimits, EnvParams
from jaxuam.control.policy import PolicyController
from jaxuam.evaluation.rollout import make_rollout
from jaxuam.evaluation.tally import OUTCOMES, outcome_arrays, outcome_counts, tally_flown
from jaxuam.runtime import sizing


@functools.cache
def _runner(limits: EnvLimits, controller: PolicyController):
    """The jitted rollout of one policy architecture (compiled once per limits and network)."""
    return make_rollout(limits, controller)


def fly_policy(actor_params: Any, net: PolicyNet, limits: EnvLimits, params: EnvParams,
               keys: jax.Array, progress=None) -> dict:
    """The greedy policy in the airspaces drawn from ``keys``: the ``tally`` of their outcomes.

    ``limits`` must use the policy's layout ``net.obs_layout``. ``progress`` (a
    ``jaxuam.runtime.cli.Progress``, optional) is told when compiling and flying start.
    """
    if limits.obs_layout != net.obs_layout:
        raise ValueError(f"the policy reads layout {net.obs_layout!r}, the limits give "
                         f"{limits.obs_layout!r}")
    rollout = _runner(limits, PolicyController(net))
    if progress is None:
        return tally_flown(rollout(keys, params, actor_params), params)
    progress.phase(f"compiling the evaluation ({keys.shape[0]:,d} airspaces)")
    compiled = rollout.lower(keys, params, actor_params).compile()
    progress.phase(f"flying {keys.shape[0]:,d} airspaces")
    return tally_flown(compiled(keys, params, actor_params), params)


def stage_outcomes(actor_params: Any, net: PolicyNet, stage: str, episodes: int,
                   seed: int) -> dict[str, np.ndarray]:
    """The greedy policy's outcome arrays (``tally.outcome_arrays``), airspaces first.

    The airspaces are the ``episodes`` of ``stage`` drawn from ``seed``, those ``evaluate`` flies.
    """
    limits, params = make_stage(stage, limits_overrides={"obs_layout": net.obs_layout})
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    flown = _runner(limits, PolicyController(net))(keys, params, actor_params)
    return {k: np.asarray(v) for k, v in jax.device_get(outcome_arrays(flown)).items()}


def return_of(reward: str) -> str:
    """What an evaluation's ``mean_return`` sums for ``reward``: the environment's reward.

    For ``route`` that is not what the trainer pays: its progress along the planner's route is
    added by the trainer alone (``jaxuam.training.shaping``), which carries the routes; a greedy
    evaluation flies without them.
    """
    if reward == "route":
        return ("the environment's part of the route reward only: the terminal rewards and the "
                "time cost per step, without the progress along the planner's route that the "
                "trainer adds (jaxuam.training.shaping; metrics.csv's mean_return has it)")
    return f"the {reward} reward, as the environment pays it in training"


def estimate(stage: str, episodes: int, runs: int = 1) -> tuple[float, float]:
    """(bytes, seconds) of ``runs`` evaluations of ``episodes`` airspaces of ``stage`` (sizing)."""
    return sizing.evaluation(make_stage(stage)[0], episodes, runs)


def evaluate(actor_params: Any, net: PolicyNet, stage: str, episodes: int = 1000,
             seed: int = 0, reward: str = "dot", progress=None) -> dict:
    """Greedy policy on ``episodes`` fresh airspaces of ``stage``: outcome shares and a 95% CI.

    The policy sees observations in its own layout ``net.obs_layout``.

    Returns a JSON-ready dict: per-outcome ``counts`` and ``rates``, ``success_rate`` with its
    95% interval by airspace ``success_ci95`` (``evaluation.intervals``: Wilson's on the flights
    the airspaces are worth) and its design effect ``success_deff``, the mean episode return, and
    the whole ``tally``. ``reward`` is the reward the returns are summed in; ``mean_return_of``
    says what that is (``return_of``: for ``route``, not the return the trainer pays).
    ``progress``: as ``fly_policy``'s.
    """
    limits, params = make_stage(stage, reward=reward,
                                limits_overrides={"obs_layout": net.obs_layout})
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    row = fly_policy(actor_params, net, limits, params, keys, progress)
    n = row["uav_flights"]
    counts = outcome_counts(row)
    return {
        "stage": stage,
        "episodes": episodes,
        "uav_flights": n,
        "counts": counts,
        "rates": {k: counts[k] / max(n, 1) for k in OUTCOMES},
        "success_rate": counts["arrived"] / max(n, 1),
        "success_ci95": row["success"]["ci95"],
        "success_deff": row["success"]["deff"],
        "mean_return": row["mean_return"],
        "reward": reward,
        "mean_return_of": return_of(reward),
        "eval_seed": seed,
        "tally": row,
    }
