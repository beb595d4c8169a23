"""A training checkpoint small enough to commit: everything but the replay buffer and the airspaces.

``checkpoint.msgpack`` holds the whole ``TrainState``, replay buffer included (hundreds of MB), so
a run can continue only on the machine that ran it. ``release.msgpack``, written beside it at
every checkpoint, keeps what the learning itself needs: the agent (actor, critics, their
targets, both optimiser states, the observation statistics, the update count), the best policy
so far and its score, the step and chunk counters, the PRNG key and the anchor. A run resumed
from it (``train.py --resume RUN`` where RUN holds ``release.msgpack`` but no
``checkpoint.msgpack``) starts fresh airspaces and an empty replay buffer, which refills by
flying the policy: the critic and the actor wait for ``learning_starts`` transitions as at the
start of a run, and everything after that is the same code. The run is therefore not
bit-identical to one never stopped, only continued from the same learner.
"""

from __future__ import annotations

from pathlib import Path

from jaxuam.runtime.runio import load_checkpoint, save_checkpoint
from jaxuam.training.loop import TrainState

RELEASE_FILE = "release.msgpack"
"""The small checkpoint's file name in a run folder."""

KEPT = ("agent", "env_steps", "key", "best", "best_score", "chunks", "anchor")
"""The ``TrainState`` fields a release checkpoint keeps (the rest are refilled on resume)."""


def kept(ts: TrainState) -> dict:
    """The fields of ``ts`` a release checkpoint holds."""
    return {name: getattr(ts, name) for name in KEPT}


def save_release(path: Path, ts: TrainState, meta: dict) -> None:
    """Write ``ts``'s kept fields and ``meta`` (chunks done, history) to ``path`` atomically."""
    save_checkpoint(path, kept(ts), meta)


def load_release(path: Path, shapes: TrainState) -> tuple[dict, dict]:
    """The kept fields of the release at ``path`` and its meta (chunks done, history).

    ``shapes`` is the run's ``TrainState`` (arrays or ``jax.ShapeDtypeStruct``, as from
    ``jax.eval_shape``): the file is checked against it without compiling anything. ``RunError``
    (from ``load_checkpoint``) when the file is missing, damaged or of another run's shapes.
    Resume with ``fresh_state.replace(**fields)``.
    """
    return load_checkpoint(path, kept(shapes))
