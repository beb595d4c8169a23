"""The one tally of how flights ended: outcome rates with 95% intervals, safety and efficiency.

Evaluation, the demo and every cell of the capacity sweep count through ``tally``, from the
per-airspace arrays of ``outcome_arrays`` (numpy, airspaces first).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.airspace.state import ABSENT, ARRIVED, COLLIDED, ENTERED_PPZ, EXITED, STATUS_NAMES, TIMED_OUT
from jaxuam.rollout import Flown
from jaxuam.stats import poisson_interval, wilson_interval

OUTCOMES = tuple(STATUS_NAMES[c] for c in (ARRIVED, COLLIDED, ENTERED_PPZ, EXITED, TIMED_OUT))
"""How a UAV flight can end: ``arrived``, ``collided``, ``entered_ppz``, ``exited``, ``timed_out``."""

EFFICIENCY_DIGITS = 4
"""Decimals of the reported path efficiency: XLA may compile a program's float arithmetic
differently with its structure, so distances flown can differ in the last bit between layouts."""


def outcome_arrays(flown: Flown) -> dict[str, jax.Array]:
    """Per-airspace results of a rollout, airspaces first.

    ``status``, the log's fields but ``in_los``, ``origin`` and ``dest`` (U, 2), and ``placed``
    (3,): the static, dynamic and PPZ entities actually placed.
    """
    s, log = flown.state, flown.log
    out = {
        "status": s.status, "origin": s.origin, "dest": s.dest,
        "placed": jnp.stack([jnp.sum(s.static_active, axis=-1), jnp.sum(s.dyn_active, axis=-1),
                             jnp.sum(s.ppz_active, axis=-1)], axis=-1),
    }
    for name in ("flown_m", "flight_steps", "collided_uav", "collided_obstacle", "los_events",
                 "episode_return"):
        out[name] = getattr(log, name)
    return out


def rate(k: int, n: int) -> dict:
    """``k`` of ``n`` as ``{"rate", "ci95": [lo, hi] (Wilson), "count"}``."""
    lo, hi = wilson_interval(int(k), int(n))
    return {"rate": int(k) / n if n else float("nan"), "ci95": [lo, hi], "count": int(k)}


def tally(out: dict[str, np.ndarray], dt_s: float, arrival_radius_m: float) -> dict:
    """Rates and safety figures of a set of airspaces (``outcome_arrays``, airspaces first).

    Returns a JSON-ready dict: ``episodes``, ``uav_flights``; per outcome ``{rate, ci95,
    count}`` (``success``, ``collision`` split into ``collision_uav`` / ``collision_obstacle``,
    ``ppz_entry``, ``exit``, ``timeout``, and ``all_arrived`` per airspace); ``flight_hours``,
    ``los_events``, ``los_per_flight_hour`` with its Poisson interval; ``path_efficiency``
    (straight-line distance less the arrival radius over the distance flown, arrivals only);
    ``mean_flight_time_s`` of arrivals; ``mean_return`` per flight when the returns are given.
    """
    status = np.asarray(out["status"])
    present = status != ABSENT
    flights = int(present.sum())
    arrived, collided = status == ARRIVED, status == COLLIDED
    hit_uav = collided & np.asarray(out["collided_uav"])
    steps = np.asarray(out["flight_steps"])
    flight_h = float(steps[present].sum()) * dt_s / 3600.0
    los = int(np.asarray(out["los_events"]).sum())
    los_lo, los_hi = poisson_interval(los, flight_h)
    trip = np.linalg.norm(np.asarray(out["dest"]) - np.asarray(out["origin"]), axis=-1)
    flown = np.asarray(out["flown_m"]).astype(np.float64)
    eff = np.clip(trip - arrival_radius_m, 0.0, None)[arrived] / np.maximum(flown[arrived], 1e-6)
    ftime = steps[arrived] * dt_s
    row = {
        "episodes": len(status), "uav_flights": flights,
        "success": rate(arrived.sum(), flights),
        "collision": rate(collided.sum(), flights),
        "collision_uav": rate(hit_uav.sum(), flights),
        "collision_obstacle": rate((collided & ~hit_uav).sum(), flights),
        "ppz_entry": rate((status == ENTERED_PPZ).sum(), flights),
        "exit": rate((status == EXITED).sum(), flights),
        "timeout": rate((status == TIMED_OUT).sum(), flights),
        "all_arrived": rate(np.all(arrived | ~present, axis=1).sum(), len(status)),
        "los_events": los, "flight_hours": flight_h,
        "los_per_flight_hour": los / flight_h if flight_h > 0 else float("nan"),
        "los_per_flight_hour_ci95": [los_lo, los_hi],
        "path_efficiency": round(float(eff.mean()), EFFICIENCY_DIGITS) if eff.size else float("nan"),
        "mean_flight_time_s": float(ftime.mean()) if ftime.size else float("nan"),
    }
    if "episode_return" in out:
        returns = np.asarray(out["episode_return"])[present]
        row["mean_return"] = float(returns.mean()) if returns.size else float("nan")
    return row


def tally_flown(flown: Flown, params) -> dict:
    """``tally`` of a finished rollout (shared ``params``: their time step and arrival radius)."""
    out = {k: np.asarray(v) for k, v in jax.device_get(outcome_arrays(flown)).items()}
    ph = params.physics
    return tally(out, float(ph.dt_s), float(ph.arrival_radius_m))


def outcome_counts(row: dict) -> dict[str, int]:
    """The five outcome counts of a ``tally`` row, by ``OUTCOMES`` name."""
    keys = ("success", "collision", "ppz_entry", "exit", "timeout")
    return {name: row[k]["count"] for name, k in zip(OUTCOMES, keys, strict=True)}
