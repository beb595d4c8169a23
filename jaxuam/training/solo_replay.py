"""The replay of a training run: one buffer, or one for the single-UAV airspaces and one for the rest.

A mixture with dense traffic writes about 20 UAVs' transitions for every single UAV's (the
``separation`` mixture: 40 single-UAV airspaces beside 24 of 4 to 64 UAVs), so drawn uniformly
the obstacle stages are a few percent of every batch and their skills drift while the traffic's
are learned. With ``DDPGConfig.solo_share`` the single-UAV groups' transitions go to a buffer of
their own that fills that share of every batch (and of the capacity); the rest to the other
(``agents.replay.add_split``, ``sample_split``). Without it the replay is one buffer, as before.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.agents.ddpg import DDPGConfig
from jaxuam.agents.replay import (
    Replay,
    ReplayBuffer,
    Transition,
    add,
    add_split,
    init_buffer,
    sample,
    sample_split,
    split_by_shares,
    stored,
)
from jaxuam.training.mixture import BuiltGroup

SOLO, REST = 0, 1
"""The parts of a split replay: the single-UAV airspaces' transitions, and the others'."""


def _shares(cfg: DDPGConfig) -> tuple[float, float]:
    """The solo and the rest part's shares of the capacity and of every batch."""
    return cfg.solo_share, 1.0 - cfg.solo_share


def parts(cfg: DDPGConfig, groups: tuple[BuiltGroup, ...]) -> np.ndarray | None:
    """(slots,) the part each UAV slot's transitions go to; ``None`` for one buffer.

    The slots are in the loop's order: group by group, airspace by airspace.

    ``ValueError`` for a split of a mixture without both kinds of group, or one whose solo part
    cannot hold one step's transitions.
    """
    if cfg.solo_share == 0.0:
        return None
    part = np.concatenate([np.full(g.n_envs * g.limits.max_uavs,
                                   SOLO if g.limits.max_uavs == 1 else REST) for g in groups])
    if len(set(part.tolist())) < 2:
        raise ValueError("solo_share splits the replay between single-UAV airspaces and the "
                         "others; this run's airspaces are all of one kind")
    caps = split_by_shares(cfg.buffer_size, _shares(cfg))
    for k, cap in enumerate(caps):
        if cap < int(np.sum(part == k)):
            raise ValueError(f"buffer_size {cfg.buffer_size} at solo_share {cfg.solo_share} "
                             f"leaves {cap} slots for {int(np.sum(part == k))} transitions a step")
    return part


def init_replay(cfg: DDPGConfig, part: np.ndarray | None, obs_size: int, action_size: int,
                labels: bool) -> Replay:
    """The empty replay: one buffer of ``buffer_size``, or a solo and a rest buffer."""
    if part is None:
        return init_buffer(cfg.buffer_size, obs_size, action_size, labels)
    caps = split_by_shares(cfg.buffer_size, _shares(cfg))
    return tuple(init_buffer(c, obs_size, action_size, labels) for c in caps)


def write(replay: Replay, batch: Transition, valid: jax.Array, part: np.ndarray | None) -> Replay:
    """``replay`` with the ``valid`` rows of ``batch`` written, each to its part."""
    if isinstance(replay, ReplayBuffer):
        return add(replay, batch, valid)
    return add_split(replay, batch, valid, part)


def draw(replay: Replay, key: jax.Array, cfg: DDPGConfig) -> Transition:
    """One batch of ``batch_size``: uniform, or ``solo_share`` of it from the solo part."""
    if isinstance(replay, ReplayBuffer):
        return sample(replay, key, cfg.batch_size)
    sizes = split_by_shares(cfg.batch_size, _shares(cfg))
    return sample_split(replay, key, sizes)


def ready(replay: Replay, learning_starts: int) -> jax.Array:
    """Whether updates may start: ``learning_starts`` transitions held, and some in every part."""
    enough = stored(replay) >= learning_starts
    if isinstance(replay, ReplayBuffer):
        return enough
    return enough & jnp.all(jnp.stack([b.size > 0 for b in replay]))
