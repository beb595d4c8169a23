"""Greedy evaluation inside the jitted training program: fixed episodes of every cell of the mix.

Every ``eval_every`` chunks the current greedy policy flies the same ``episodes`` airspaces of
every cell of every group (the rollout engine, vmapped, one ``while_loop`` per group). The success
share of each cell goes to ``metrics.csv`` as ``eval_<cell>``; the *score* is the mean over the
groups of the mean success over each group's cells, so a group's many traffic cells weigh as much
as the single-UAV stages together. The best-scoring policy is kept beside the last one.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.agents.networks import PolicyNet
from jaxuam.airspace.state import ABSENT
from jaxuam.config import EnvLimits, EnvParams
from jaxuam.control.policy import PolicyController
from jaxuam.evaluation.compaction import COMPACT_FACTORS
from jaxuam.evaluation.rollout import fly
from jaxuam.evaluation.tally import ended
from jaxuam.training.mixture import BuiltGroup

EVAL_SEED_OFFSET = 20_000
"""The in-loop evaluation's episodes are drawn from seed ``config.seed + EVAL_SEED_OFFSET``."""


@dataclass(frozen=True)
class GroupEval:
    """One group's evaluation episodes: ``episodes`` airspaces of each of its cells."""

    limits: EnvLimits
    keys: jax.Array
    params: EnvParams
    cell_of_episode: np.ndarray
    cells: tuple[str, ...]


@dataclass(frozen=True)
class EvalSet:
    """The evaluation episodes of every group, the policy network, and when to evaluate."""

    groups: tuple[GroupEval, ...]
    net: PolicyNet
    last_chunk: int

    @property
    def cells(self) -> tuple[str, ...]:
        """Every cell's name, group by group."""
        return tuple(c for g in self.groups for c in g.cells)

    @property
    def keys(self) -> tuple[str, ...]:
        """The metric keys the evaluation returns."""
        return ("eval_score", "eval_collided", *(f"eval_{c}" for c in self.cells))

    def skipped(self) -> dict:
        """The metrics of a chunk without evaluation: -1 everywhere."""
        return {k: jnp.full((), -1.0) for k in self.keys}


def _episode_params(g: BuiltGroup, episodes: int) -> tuple[EnvParams, np.ndarray]:
    """Per-episode scenario leaves (cells repeated ``episodes`` times); the rest shared scalars."""
    n_cells = len(g.weights)
    cell_of = np.repeat(np.arange(n_cells), episodes)
    base = g.base_of(g.table)
    scenario = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[cell_of], g.table.scenario)
    return base.replace(scenario=scenario), cell_of


def make_eval_set(groups: tuple[BuiltGroup, ...], net: PolicyNet, episodes: int, seed: int,
                  last_chunk: int) -> EvalSet:
    """``episodes`` fixed airspaces of every cell, drawn from ``seed + EVAL_SEED_OFFSET``."""
    key = jax.random.PRNGKey(seed + EVAL_SEED_OFFSET)
    out = []
    for i, g in enumerate(groups):
        params, cell_of = _episode_params(g, episodes)
        keys = jax.random.split(jax.random.fold_in(key, i), len(cell_of))
        out.append(GroupEval(g.limits, keys, params, cell_of, tuple(c.name for c in g.group.cells)))
    return EvalSet(tuple(out), net, last_chunk)


def evaluate_greedy(evals: EvalSet, policy: dict) -> dict:
    """Fly the greedy ``policy`` on every evaluation episode; the metrics of ``EvalSet.keys``."""
    controller = PolicyController(evals.net)
    out, group_means, collided, flights = {}, [], 0.0, 0.0
    for g in evals.groups:
        flown = fly(g.limits, controller, policy, g.keys, g.params, compact=COMPACT_FACTORS)
        status = flown.state.status
        active = jnp.sum(status != ABSENT, axis=1).astype(jnp.float32)
        arrived = jnp.sum(ended(status, "success"), axis=1).astype(jnp.float32)
        seg = jnp.asarray(g.cell_of_episode)
        per_cell = (jax.ops.segment_sum(arrived, seg, len(g.cells))
                    / jnp.maximum(jax.ops.segment_sum(active, seg, len(g.cells)), 1.0))
        out.update({f"eval_{c}": per_cell[i] for i, c in enumerate(g.cells)})
        group_means.append(jnp.mean(per_cell))
        collided += jnp.sum(ended(status, "collision")).astype(jnp.float32)
        flights += jnp.sum(active)
    return {"eval_score": jnp.mean(jnp.stack(group_means)),
            "eval_collided": collided / jnp.maximum(flights, 1.0), **out}
