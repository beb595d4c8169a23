"""When a training run stops before its last chunk: its in-loop evaluation holds a target, or time.

``train`` asks ``StopRule.check`` after every chunk with the metrics so far; a reason (a sentence)
ends the training there, and the run evaluates and saves as usual, with the reason in
``eval.json``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

TARGET_HOLD_EVALS = 2
"""In-loop evaluations in a row that must reach the target before a run stops: one lucky score
of 32 episodes per cell is not enough."""


def target_reached(history: list[dict], target: float, hold: int = TARGET_HOLD_EVALS) -> str | None:
    """Why to stop, if the last ``hold`` in-loop evaluations of every lane reached ``target``.

    ``history`` holds the ``metrics.csv`` rows (one per chunk and lane); a chunk without an
    evaluation has a blank ``eval_score``.
    """
    scores: dict[int, list[float]] = {}
    for row in history:
        value = row.get("eval_score", "")
        if value != "" and float(value) >= 0.0:
            scores.setdefault(int(row["chunk"]), []).append(float(value))
    chunks = sorted(scores)[-hold:]
    if len(chunks) < hold or min(min(scores[c]) for c in chunks) < target:
        return None
    worst = min(min(scores[c]) for c in chunks)
    return (f"the in-loop evaluation reached the target success {target:.1%} in {hold} evaluations "
            f"in a row (chunks {', '.join(str(c) for c in chunks)}; lowest {worst:.1%})")


@dataclass
class StopRule:
    """The run's reasons to stop early: a success target (``None``: none) and a time limit."""

    target: float | None = None
    max_train_s: float | None = None
    started: float = field(default_factory=time.perf_counter)

    def check(self, history: list[dict]) -> str | None:
        """A reason to stop after the chunk just written to ``history``, or ``None``."""
        if self.target is not None:
            reason = target_reached(history, self.target)
            if reason is not None:
                return reason
        if self.max_train_s is not None and time.perf_counter() - self.started > self.max_train_s:
            return f"--max-minutes: {self.max_train_s / 60:g} min of training had passed"
        return None
