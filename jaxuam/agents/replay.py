"""A fixed-size circular replay buffer that lives in the training state (on the device).

Writes compact the valid transitions of a batch (``cumsum`` positions, ``mode="drop"`` for the
rest); samples are uniform over the written slots with ``randint`` (with replacement), never a
sort or ``choice`` over the buffer. A *split* replay is a tuple of such buffers, each written by
a static part of every batch and sampled for a fixed share of every draw (``add_split``,
``sample_split``): a kind of transition that is rare in the stream keeps its share of the
updates.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class Transition:
    """A batch of transitions (leading axis N).

    ``discount`` is ``gamma`` where the critic bootstraps (flying on, or truncated by the time-out)
    and 0 where an event terminated the UAV. With a teacher (``jaxuam.training.teacher``),
    ``label`` (N, action size) is the teacher's action on ``obs`` in the policy's frame and
    ``labelled`` (N,) 1.0 where it is known (else 0.0); without, both are ``None``.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    discount: jax.Array
    label: jax.Array | None = None
    labelled: jax.Array | None = None


@struct.dataclass
class ReplayBuffer:
    """Circular storage of ``capacity`` transitions; ``ptr`` is the next slot to write."""

    data: Transition
    ptr: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        """Number of slots (static)."""
        return self.data.reward.shape[0]


def empty(shape: tuple[int, ...], obs_size: int, action_size: int,
          labels: bool = False) -> Transition:
    """Zero transitions of leading shape ``shape`` (float32), with label fields if ``labels``."""
    f32 = jnp.float32
    return Transition(
        obs=jnp.zeros((*shape, obs_size), f32),
        action=jnp.zeros((*shape, action_size), f32),
        reward=jnp.zeros(shape, f32),
        next_obs=jnp.zeros((*shape, obs_size), f32),
        discount=jnp.zeros(shape, f32),
        label=jnp.zeros((*shape, action_size), f32) if labels else None,
        labelled=jnp.zeros(shape, f32) if labels else None,
    )


def init_buffer(capacity: int, obs_size: int, action_size: int,
                labels: bool = False) -> ReplayBuffer:
    """An empty buffer of ``capacity`` slots (float32), holding teacher labels if ``labels``."""
    data = empty((capacity,), obs_size, action_size, labels)
    return ReplayBuffer(data=data, ptr=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def add(buffer: ReplayBuffer, batch: Transition, valid: jax.Array) -> ReplayBuffer:
    """Write the transitions of ``batch`` where ``valid`` (N,) is true, in order, wrapping around.

    ``N`` must not exceed the capacity.
    """
    cap = buffer.capacity
    offset = jnp.cumsum(valid.astype(jnp.int32)) - 1
    idx = jnp.where(valid, (buffer.ptr + offset) % cap, cap)  # cap is out of range: dropped
    data = jax.tree_util.tree_map(
        lambda store, new: store.at[idx].set(new.astype(store.dtype), mode="drop"),
        buffer.data, batch,
    )
    n_new = jnp.sum(valid.astype(jnp.int32))
    return ReplayBuffer(
        data=data, ptr=(buffer.ptr + n_new) % cap, size=jnp.minimum(buffer.size + n_new, cap)
    )


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """``batch_size`` transitions drawn uniformly, with replacement, from the written slots."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree_util.tree_map(lambda x: x[idx], buffer.data)


Replay = ReplayBuffer | tuple[ReplayBuffer, ...]
"""One buffer, or a split replay: one buffer per part."""


def split_by_shares(total: int, shares: tuple[float, ...]) -> tuple[int, ...]:
    """``total`` (slots or draws) split by ``shares`` (summing to 1), the last part the rest."""
    first = [int(round(total * share)) for share in shares[:-1]]
    return (*first, total - sum(first))


def add_split(buffers: tuple[ReplayBuffer, ...], batch: Transition, valid: jax.Array,
              part: np.ndarray) -> tuple[ReplayBuffer, ...]:
    """Write row ``i`` of ``batch`` (where ``valid``) to buffer ``part[i]`` (static, (N,))."""
    return tuple(add(b, batch, valid & jnp.asarray(part == k)) for k, b in enumerate(buffers))


def sample_split(buffers: tuple[ReplayBuffer, ...], key: jax.Array,
                 sizes: tuple[int, ...]) -> Transition:
    """``sizes[k]`` transitions from buffer ``k`` each (``sample``), concatenated in that order."""
    keys = jax.random.split(key, len(buffers))
    draws = [sample(b, k, n) for b, k, n in zip(buffers, keys, sizes, strict=True) if n > 0]
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *draws)


def stored(replay: Replay) -> jax.Array:
    """Transitions held, over every part of a split replay."""
    if isinstance(replay, ReplayBuffer):
        return replay.size
    return sum(b.size for b in replay)
