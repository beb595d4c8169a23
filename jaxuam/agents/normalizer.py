"""Running observation statistics for the networks' standardisation (``NetSpec.stat_of_column``).

Every new transition's observation updates a running mean and variance per statistic (Chan et
al.'s parallel update). The columns of one value of a slot set share a statistic and count only
where the slot is present; presence flags are never standardised.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.agents.networks import NetSpec

Stats = dict
"""``{"mean": (n,), "var": (n,), "count": (n,)}`` float32 arrays, n = ``NetSpec.n_stats``."""


def init_stats(spec: NetSpec) -> Stats:
    """Mean 0, variance 1, count 0: standardisation starts as the identity."""
    n = spec.n_stats
    return {"mean": jnp.zeros(n), "var": jnp.ones(n), "count": jnp.zeros(n)}


def _column_weights(obs: jax.Array, valid: jax.Array, spec: NetSpec) -> jax.Array:
    """(N, size) weight of every value: the row's validity, times the slot's presence in a set."""
    w = jnp.broadcast_to(valid.astype(jnp.float32)[:, None], obs.shape)
    for start, k, width, present in spec.sets:
        cut = slice(start, start + k * width)
        slots = obs[:, cut].reshape(-1, k, width)
        here = (slots[..., present] > 0.5).astype(jnp.float32)
        w = w.at[:, cut].multiply(jnp.repeat(here, width, axis=1))
    raw = np.asarray(spec.raw_columns, dtype=int)
    return w.at[:, raw].set(0.0) if raw.size else w


def update_stats(stats: Stats, obs: jax.Array, valid: jax.Array, spec: NetSpec) -> Stats:
    """Fold the rows of ``obs`` (N, size) where ``valid`` (N,) into the running statistics."""
    w = _column_weights(obs, valid, spec)
    seg = np.asarray(spec.stat_of_column)
    n = jax.ops.segment_sum(jnp.sum(w, 0), seg, spec.n_stats)
    s1 = jax.ops.segment_sum(jnp.sum(w * obs, 0), seg, spec.n_stats)
    mean_b = s1 / jnp.maximum(n, 1.0)
    dev = obs - mean_b[seg]
    m2_b = jax.ops.segment_sum(jnp.sum(w * dev * dev, 0), seg, spec.n_stats)
    total = stats["count"] + n
    delta = mean_b - stats["mean"]
    frac = n / jnp.maximum(total, 1.0)
    mean = stats["mean"] + delta * frac
    m2 = stats["var"] * stats["count"] + m2_b + delta**2 * stats["count"] * frac
    var = jnp.where(total > 0, m2 / jnp.maximum(total, 1.0), 1.0)
    keep = n == 0  # nothing new: the old statistics stay (a first batch replaces the identity)
    return {
        "mean": jnp.where(keep, stats["mean"], mean),
        "var": jnp.where(keep, stats["var"], var),
        "count": total,
    }


def as_variables(stats: Stats) -> dict:
    """The ``"obs_norm"`` collection the networks read (``networks.ObsEncoder``)."""
    return {"encoder": {"mean": stats["mean"], "var": stats["var"]}}
