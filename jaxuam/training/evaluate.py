"""Greedy evaluation of a policy: the rollout engine on fresh airspaces, counted by the one tally.

``train.py --evaluate`` and the end of every training run use it; the capacity sweep flies the
same engine, so both give the same numbers for the same policy and episodes.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import numpy as np

from jaxuam.config import EnvLimits, EnvParams, make_stage
from jaxuam.control.policy import PolicyController
from jaxuam.rollout import make_rollout
from jaxuam.tally import OUTCOMES, outcome_arrays, outcome_counts, tally


@functools.cache
def _runner(limits: EnvLimits, controller: PolicyController):
    """Jitted ``(keys, params, weights) -> outcome_arrays`` (one compile per limits and network)."""
    rollout = make_rollout(limits, controller)
    return jax.jit(lambda keys, params, weights: outcome_arrays(rollout(keys, params, weights)))


def fly_policy(actor_params: Any, hidden: tuple[int, ...], limits: EnvLimits, params: EnvParams,
               keys: jax.Array) -> dict:
    """The greedy policy in the airspaces drawn from ``keys``: the ``tally`` of their outcomes."""
    run = _runner(limits, PolicyController(tuple(hidden), limits.obs_layout))
    out = jax.device_get(run(keys, params, actor_params))
    ph = params.physics
    return tally({k: np.asarray(v) for k, v in out.items()}, float(ph.dt_s),
                 float(ph.arrival_radius_m))


def evaluate(actor_params: Any, hidden: tuple[int, ...], stage: str, episodes: int = 1000,
             seed: int = 0, reward: str = "dot", obs_layout: str = "paper") -> dict:
    """Greedy policy on ``episodes`` fresh airspaces of ``stage``: outcome shares and a 95% CI.

    The policy sees observations in ``obs_layout``, the layout it was trained on.

    Returns a JSON-ready dict: per-outcome ``counts`` and ``rates``, ``success_rate`` with its
    Wilson 95% interval ``success_ci95``, the mean episode return, and the whole ``tally``.
    """
    limits, params = make_stage(stage, reward=reward, limits_overrides={"obs_layout": obs_layout})
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    row = fly_policy(actor_params, hidden, limits, params, keys)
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
        "mean_return": row["mean_return"],
        "eval_seed": seed,
        "tally": row,
    }
