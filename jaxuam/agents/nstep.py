"""n-step returns for a batch of parallel UAV slots: a window of the last n steps per slot.

Every step pushes one transition per slot (``valid``: the UAV was flying, so the transition is
real; ``ended``: its episode ended on that step, by an event or the time-out). The window then
emits, for the step that is now n - 1 steps old, the transition

    obs_t, action_t, R = sum_{k<m} gamma^k r_{t+k}, next_obs_{t+m-1}, discount = prod_{k<m} d_{t+k}

where ``m <= n`` stops at the first step that ended the episode and ``d`` is each step's own
discount (gamma, or 0 on termination): a time-out inside the window bootstraps from its final
observation, a termination does not. Transitions are emitted n - 1 steps late; the last n - 1 of
a run are never emitted.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxuam.agents.replay import Transition, empty


@struct.dataclass
class Window:
    """The last n steps of every slot, oldest first: leading axis n, then the B slots."""

    steps: Transition
    valid: jax.Array
    ended: jax.Array


def init_window(n: int, batch: int, obs_size: int, action_size: int,
                labels: bool = False) -> Window:
    """An empty window (nothing valid) of ``n`` steps for ``batch`` slots (teacher ``labels``)."""
    steps = empty((n, batch), obs_size, action_size, labels)
    return Window(steps, jnp.zeros((n, batch), bool), jnp.zeros((n, batch), bool))


def push(window: Window, step: Transition, valid: jax.Array,
         ended: jax.Array) -> tuple[Window, Transition, jax.Array]:
    """Append one step; return (window, the n-step transitions of the oldest step, their validity)."""
    shift = lambda old, new: jnp.concatenate([old[1:], new[None]], axis=0)  # noqa: E731
    steps = jax.tree_util.tree_map(shift, window.steps, step)
    window = Window(steps, shift(window.valid, valid), shift(window.ended, ended))
    return window, _oldest_return(window), window.valid[0]


def _oldest_return(window: Window) -> Transition:
    """The n-step transition that starts at the window's oldest step (module docstring).

    One ``lax.scan`` over the window's steps, oldest first, carrying the discounted sum, the
    product of the discounts so far, whether the episode is still running, and the bootstrap
    discount and next observation of the last step reached.
    """
    s = window.steps
    n = s.reward.shape[0]

    def add_step(carry, k):
        ret, scale, alive, boot, next_obs = carry
        ret = ret + jnp.where(alive, scale * s.reward[k], 0.0)
        last = alive & (window.ended[k] | (k == n - 1))
        boot = jnp.where(last, scale * s.discount[k], boot)
        next_obs = jnp.where(last[:, None], s.next_obs[k], next_obs)
        return (ret, scale * s.discount[k], alive & ~window.ended[k], boot, next_obs), None

    zero = jnp.zeros_like(s.reward[0])
    start = (zero, jnp.ones_like(zero), jnp.ones_like(zero, dtype=bool), zero, s.next_obs[0])
    (ret, _, _, boot, next_obs), _ = jax.lax.scan(add_step, start, jnp.arange(n))
    first = lambda x: None if x is None else x[0]  # noqa: E731
    return Transition(obs=s.obs[0], action=s.action[0], reward=ret, next_obs=next_obs,
                      discount=boot, label=first(s.label), labelled=first(s.labelled))
