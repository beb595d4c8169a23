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
from jaxuam.separation import total_severity
from jaxuam.stats import poisson_interval, wilson_interval

OUTCOMES = tuple(STATUS_NAMES[c] for c in (ARRIVED, COLLIDED, ENTERED_PPZ, EXITED, TIMED_OUT))
"""How a UAV flight can end: ``arrived``, ``collided``, ``entered_ppz``, ``exited``, ``timed_out``."""

EFFICIENCY_DIGITS = 4
"""Decimals of the reported path efficiency: XLA may compile a program's float arithmetic
differently with its structure, so distances flown can differ in the last bit between layouts."""


def outcome_arrays(flown: Flown) -> dict[str, jax.Array]:
    """Per-airspace results of a rollout, airspaces first.

    ``status``, the log's per-UAV fields, ``origin`` and ``dest`` (U, 2), ``placed`` (3,): the
    static, dynamic and PPZ entities actually placed, and the pair log's counts: ``conflicts``,
    ``los_events``, ``los_severity_sum`` and ``los_severity_max`` (``jaxuam.separation``).
    """
    s, log = flown.state, flown.log
    out = {
        "status": s.status, "origin": s.origin, "dest": s.dest,
        "placed": jnp.stack([jnp.sum(s.static_active, axis=-1), jnp.sum(s.dyn_active, axis=-1),
                             jnp.sum(s.ppz_active, axis=-1)], axis=-1),
    }
    for name in ("flown_m", "flight_steps", "collided_uav", "collided_obstacle", "episode_return"):
        out[name] = getattr(log, name)
    out.update(conflicts=log.pairs.conflicts, los_events=log.pairs.los_events,
               los_severity_sum=total_severity(log.pairs), los_severity_max=log.pairs.severity_max)
    return out


PER_UAV_OUTCOMES = ("status", "origin", "dest", "flown_m", "flight_steps", "collided_uav",
                    "collided_obstacle", "episode_return")
"""The ``outcome_arrays`` with a UAV axis (second, after the airspaces)."""


def pad_uavs(out: dict[str, jax.Array], n_uavs: int) -> dict[str, jax.Array]:
    """``outcome_arrays`` of airspaces flown with fewer UAV slots, padded to ``n_uavs`` slots.

    The padding reads as absent UAVs: status ``ABSENT``, every other value 0.
    """
    padded = dict(out)
    for name in PER_UAV_OUTCOMES:
        x = out[name]
        width = [(0, 0)] * x.ndim
        width[1] = (0, n_uavs - x.shape[1])
        padded[name] = jnp.pad(x, width, constant_values=ABSENT if name == "status" else 0)
    return padded


def rate(k: int, n: int) -> dict:
    """``k`` of ``n`` as ``{"rate", "ci95": [lo, hi] (Wilson), "count"}``."""
    lo, hi = wilson_interval(int(k), int(n))
    return {"rate": int(k) / n if n else float("nan"), "ci95": [lo, hi], "count": int(k)}


def min_flight_time_s(trip_m: np.ndarray, physics) -> np.ndarray:
    """Shortest time to fly a straight trip from rest to the arrival radius, seconds.

    Full acceleration along the trip (the per-axis limit allows ``a / max(|cos|, |sin|)`` in its
    direction) up to the speed limit, then full speed; ``trip_m`` (..., 2) are the trip vectors.
    """
    a0, v = float(physics.max_accel_mps2), float(physics.max_speed_mps)
    length = np.linalg.norm(trip_m, axis=-1)
    axis = np.max(np.abs(trip_m), axis=-1) / np.maximum(length, 1e-9)
    a = a0 / np.maximum(axis, 1e-9)
    d = np.clip(length - float(physics.arrival_radius_m), 0.0, None)
    ramp_m = v * v / (2.0 * a)
    return np.where(d <= ramp_m, np.sqrt(2.0 * d / a), v / a + (d - ramp_m) / v)


def _mean(x: np.ndarray, digits: int | None = None) -> float:
    if not x.size:
        return float("nan")
    m = float(np.mean(x))
    return round(m, digits) if digits is not None else m


def _separation(out: dict, flight_h: float) -> dict:
    """Conflicts and losses of separation of a set of airspaces (``jaxuam.separation``)."""
    conflicts = int(np.asarray(out["conflicts"]).sum())
    los = int(np.asarray(out["los_events"]).sum())
    row = {"conflicts": conflicts, "los_events": los}
    for name, count in (("conflicts", conflicts), ("los", los)):
        lo, hi = poisson_interval(count, flight_h)
        row[f"{name}_per_flight_hour"] = count / flight_h if flight_h > 0 else float("nan")
        row[f"{name}_per_flight_hour_ci95"] = [lo, hi]
    # Intrusion prevention rate: the share of conflicts that did not become a loss (a LoS with
    # no conflict flagged before it is possible, so the count is floored at zero).
    row["ipr"] = rate(max(conflicts - los, 0), conflicts)
    severity = float(np.asarray(out["los_severity_sum"], np.float64).sum())
    row["los_severity_mean"] = severity / los if los else float("nan")
    row["los_severity_max"] = float(np.max(out["los_severity_max"], initial=0.0))
    return row


def tally(out: dict[str, np.ndarray], physics) -> dict:
    """Rates, safety and efficiency figures of a set of airspaces (``outcome_arrays``).

    ``physics`` gives the time step, arrival radius and limits (``jaxuam.config.Physics``).
    Returns a JSON-ready dict: ``episodes``, ``uav_flights``; per outcome ``{rate, ci95,
    count}`` (``success``, ``collision`` split into ``collision_uav`` / ``collision_obstacle``,
    ``ppz_entry``, ``exit``, ``timeout``, and ``all_arrived`` per airspace); ``flight_hours``;
    conflicts and losses of separation (LoS), each per flight hour with a Poisson interval, the
    intrusion prevention rate ``ipr`` = (conflicts - LoS) / conflicts, the mean and worst LoS
    severity; ``path_efficiency`` (straight-line distance less the arrival radius over the
    distance flown) and ``time_efficiency`` (``min_flight_time_s`` over the flight time), both
    means over arrivals; ``mean_flight_time_s`` of arrivals; ``mean_return`` per flight when the
    returns are given.
    """
    dt_s = float(physics.dt_s)
    status = np.asarray(out["status"])
    present = status != ABSENT
    flights = int(present.sum())
    arrived, collided = status == ARRIVED, status == COLLIDED
    hit_uav = collided & np.asarray(out["collided_uav"])
    steps = np.asarray(out["flight_steps"])
    flight_h = float(steps[present].sum()) * dt_s / 3600.0
    trip = (np.asarray(out["dest"]) - np.asarray(out["origin"])).astype(np.float64)
    flown = np.asarray(out["flown_m"]).astype(np.float64)
    straight_m = np.clip(np.linalg.norm(trip, axis=-1) - float(physics.arrival_radius_m), 0.0, None)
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
        "flight_hours": flight_h,
        **_separation(out, flight_h),
        "path_efficiency": _mean(straight_m[arrived] / np.maximum(flown[arrived], 1e-6),
                                 EFFICIENCY_DIGITS),
        "time_efficiency": _mean(min_flight_time_s(trip, physics)[arrived]
                                 / np.maximum(ftime, dt_s), EFFICIENCY_DIGITS),
        "mean_flight_time_s": _mean(ftime),
    }
    if "episode_return" in out:
        row["mean_return"] = _mean(np.asarray(out["episode_return"])[present])
    return row


def tally_flown(flown: Flown, params) -> dict:
    """``tally`` of a finished rollout (shared ``params``: their physics)."""
    out = {k: np.asarray(v) for k, v in jax.device_get(outcome_arrays(flown)).items()}
    return tally(out, params.physics)


def outcome_counts(row: dict) -> dict[str, int]:
    """The five outcome counts of a ``tally`` row, by ``OUTCOMES`` name."""
    keys = ("success", "collision", "ppz_entry", "exit", "timeout")
    return {name: row[k]["count"] for name, k in zip(OUTCOMES, keys, strict=True)}
