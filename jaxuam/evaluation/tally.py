"""The one tally of how flights ended: outcome rates with 95% intervals, safety and efficiency.

Evaluation, the demo and every cell of the capacity sweep count through ``tally``, from the
per-airspace arrays of ``outcome_arrays`` (numpy, airspaces first). ``METRICS`` is the table of
every number it gives (what it is over, its interval, its figure); the sweep's statistics, its
figures, the training metrics and the in-loop evaluation (``ended``, inside ``jit``) read it.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.airspace.state import ABSENT, ARRIVED, COLLIDED, ENTERED_PPZ, EXITED, STATUS_NAMES, TIMED_OUT
from jaxuam.evaluation.intervals import rate_interval, share_interval
from jaxuam.evaluation.rollout import Flown
from jaxuam.evaluation.separation import total_severity


@dataclass(frozen=True)
class Metric:
    """One number of a tally row (and a column of the sweep's ``cells.csv``).

    Attributes:
        key: its name in the row. A rate is ``{rate, ci95, count}`` (the CSV's ``key``,
            ``key_lo``, ``key_hi``); a Poisson rate has its interval beside it as ``key_ci95``.
        of: what it is counted over or averaged over.
        interval: ``"wilson"`` (a share's 95% interval), ``"poisson"`` (a count per exposure)
            or ``""`` (none); both by airspace (``intervals.share_interval`` and
            ``rate_interval``: the design effect of the airspaces' flights is ``key_deff``).
        status: for the share of flights that ended one way, that end status (else ``None``).
        label: the axis label of its figure against traffic density (``""``: no figure).
        stem: the file stem of that figure (``density_<stem>.png``).
    """

    key: str
    of: str
    interval: str = ""
    status: int | None = None
    label: str = ""
    stem: str = ""


METRICS = (
    Metric("episodes", "airspaces"),
    Metric("uav_flights", "UAV flights"),
    Metric("success", "UAV flights", "wilson", ARRIVED, "UAV success rate", "success"),
    Metric("collision", "UAV flights", "wilson", COLLIDED, "UAV collision rate", "collision"),
    Metric("collision_uav", "UAV flights", "wilson"),
    Metric("collision_obstacle", "UAV flights", "wilson"),
    Metric("ppz_entry", "UAV flights", "wilson", ENTERED_PPZ),
    Metric("exit", "UAV flights", "wilson", EXITED),
    Metric("timeout", "UAV flights", "wilson", TIMED_OUT),
    Metric("all_arrived", "airspaces", "wilson"),
    Metric("flight_hours", "UAV flights"),
    Metric("conflicts", "UAV pairs"),
    Metric("los_events", "UAV pairs"),
    Metric("conflicts_per_flight_hour", "flight hours", "poisson", None,
           "conflicts per flight hour", "conflicts_per_hour"),
    Metric("los_per_flight_hour", "flight hours", "poisson", None,
           "losses of separation per flight hour", "los_per_hour"),
    Metric("ipr", "conflicts", "wilson", None,
           "intrusion prevention rate (conflicts - LoS) / conflicts", "ipr"),
    Metric("dep", "the baseline's conflicts (added per sweep cell, ``sweep.stats``)", "", None,
           "domino effect parameter (vs straight flight)", "dep"),
    Metric("los_severity_mean", "LoS events", "", None, "mean LoS severity (1 - closest / 150 m)",
           "los_severity"),
    Metric("los_severity_max", "LoS events"),
    Metric("path_efficiency", "arrivals", "", None, "path efficiency (arrivals)", "path_efficiency"),
    Metric("time_efficiency", "arrivals", "", None, "time efficiency (arrivals)", "time_efficiency"),
    Metric("mean_flight_time_s", "arrivals"),
    Metric("mean_return", "UAV flights (when the returns are given)"),
)
"""Every number a tally row holds, in its order; the figures against density read it too."""

OUTCOME_METRICS = tuple(m for m in METRICS if m.status is not None)
"""The share of flights that ended each way: ``success``, ``collision``, ``ppz_entry``, ..."""

OUTCOMES = tuple(STATUS_NAMES[m.status] for m in OUTCOME_METRICS)
"""How a UAV flight can end: ``arrived``, ``collided``, ``entered_ppz``, ``exited``, ``timed_out``."""

FIGURE_METRICS = tuple(m for m in METRICS if m.stem)
"""The metrics drawn against traffic density, one figure each."""


def ended(status: jax.Array, key: str) -> jax.Array:
    """Where a flight ended as the outcome metric ``key`` counts (numpy or jax, inside ``jit``)."""
    return status == next(m.status for m in OUTCOME_METRICS if m.key == key)


EFFICIENCY_DIGITS = 4
"""Decimals of the reported path efficiency: XLA may compile a program's float arithmetic
differently with its structure, so distances flown can differ in the last bit between layouts."""


def outcome_arrays(flown: Flown) -> dict[str, jax.Array]:
    """Per-airspace results of a rollout, airspaces first.

    ``status``, the log's per-UAV fields, ``origin``, ``dest`` and ``final_pos`` (U, 2; a UAV's
    position when it ended: where it collided, for one that did), ``placed`` (3,): the
    static, dynamic and PPZ entities actually placed, and the pair log's counts: ``conflicts``,
    ``los_events``, ``los_severity_sum`` and ``los_severity_max`` (``jaxuam.evaluation.separation``),
    and ``neighbour_overflow`` (a neighbour grid overflowed: the episode must be flown again
    with more slots, ``jaxuam.evaluation.neighbourhood``); with sequenced pads also per UAV
    ``held_steps`` and ``takeoff_step`` (``airspace.pads.Pads``).
    """
    s, log = flown.state, flown.log
    out = {
        "status": s.status, "origin": s.origin, "dest": s.dest, "final_pos": s.pos,
        "placed": jnp.stack([jnp.sum(s.static_active, axis=-1), jnp.sum(s.dyn_active, axis=-1),
                             jnp.sum(s.ppz_active, axis=-1)], axis=-1),
    }
    for name in ("flown_m", "flight_steps", "collided_uav", "collided_obstacle", "episode_return"):
        out[name] = getattr(log, name)
    out.update(conflicts=log.pairs.conflicts, los_events=log.pairs.los_events,
               los_severity_sum=total_severity(log.pairs), los_severity_max=log.pairs.severity_max,
               neighbour_overflow=log.neighbour_overflow)
    if s.pads is not None:  # a map whose pads sequence: holding and take-off times
        out.update(held_steps=s.pads.held_steps, takeoff_step=s.pads.takeoff_step)
    return out


TALLY_FIELDS = ("status", "collided_uav", "collided_obstacle", "flight_steps", "flown_m", "origin",
                "dest", "conflicts", "los_events", "los_severity_sum", "los_severity_max")
"""The ``outcome_arrays`` that ``tally`` reads (``episode_return`` too, when given)."""

PER_UAV_OUTCOMES = ("status", "origin", "dest", "final_pos", "flown_m", "flight_steps", "collided_uav",
                    "collided_obstacle", "episode_return")
"""The ``outcome_arrays`` with a UAV axis (second, after the airspaces)."""


PAD_OUTCOMES = ("held_steps", "takeoff_step")
"""The per-UAV ``outcome_arrays`` of an airspace with sequenced pads."""


def pad_uavs(out: dict[str, jax.Array], n_uavs: int) -> dict[str, jax.Array]:
    """``outcome_arrays`` of airspaces flown with fewer UAV slots, padded to ``n_uavs`` slots.

    The padding reads as absent UAVs: status ``ABSENT``, every other value 0.
    """
    padded = dict(out)
    for name in PER_UAV_OUTCOMES + tuple(k for k in PAD_OUTCOMES if k in out):
        x = out[name]
        width = [(0, 0)] * x.ndim
        width[1] = (0, n_uavs - x.shape[1])
        padded[name] = jnp.pad(x, width, constant_values=ABSENT if name == "status" else 0)
    return padded


def rate(hits: np.ndarray, trials: np.ndarray) -> dict:
    """The pooled share of per-airspace ``hits`` of ``trials`` (both (K,)).

    ``{"rate", "ci95": [lo, hi], "count", "deff"}``: the interval by airspace
    (``intervals.share_interval``) and its design effect.
    """
    k, n = int(np.sum(hits)), int(np.sum(trials))
    lo, hi, deff = share_interval(hits, trials)
    return {"rate": k / n if n else float("nan"), "ci95": [lo, hi], "count": k, "deff": deff}


BY_AIRSPACE = "success_by_airspace"
"""The cell-row key of each airspace's arrivals and flights (``success_by_airspace``): the
capacity's bootstrap resamples them (``sweep.capacity``); ``sweep.json`` keeps them, ``cells.csv``
does not."""


def success_by_airspace(status: np.ndarray) -> dict[str, list[int]]:
    """Each airspace's arrivals (``hits``) and flights (``flights``), from ``status`` (K, U)."""
    status = np.asarray(status)
    return {"hits": ended(status, "success").sum(axis=1).astype(int).tolist(),
            "flights": (status != ABSENT).sum(axis=1).astype(int).tolist()}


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


def _separation(out: dict, hours: np.ndarray) -> dict:
    """Conflicts and losses of separation of a set of airspaces (``jaxuam.evaluation.separation``).

    ``hours`` (K,): each airspace's flight hours (the exposure of the rates per flight hour).
    """
    per_conflicts = np.asarray(out["conflicts"]).astype(np.int64)
    per_los = np.asarray(out["los_events"]).astype(np.int64)
    conflicts, los = int(per_conflicts.sum()), int(per_los.sum())
    flight_h = float(hours.sum())
    row = {"conflicts": conflicts, "los_events": los}
    for name, count, per in (("conflicts", conflicts, per_conflicts), ("los", los, per_los)):
        lo, hi, _ = rate_interval(per, hours)
        row[f"{name}_per_flight_hour"] = count / flight_h if flight_h > 0 else float("nan")
        row[f"{name}_per_flight_hour_ci95"] = [lo, hi]
    # Intrusion prevention rate: the share of conflicts that did not become a loss (a LoS with
    # no conflict flagged before it is possible, so each airspace's count is floored at zero).
    row["ipr"] = rate(np.maximum(per_conflicts - per_los, 0), per_conflicts)
    severity = float(np.asarray(out["los_severity_sum"], np.float64).sum())
    row["los_severity_mean"] = severity / los if los else float("nan")
    row["los_severity_max"] = float(np.max(out["los_severity_max"], initial=0.0))
    return row


def tally(out: dict[str, np.ndarray], physics, exposure_h: np.ndarray | None = None) -> dict:
    """Rates, safety and efficiency figures of a set of airspaces (``outcome_arrays``).

    ``physics`` gives the time step, arrival radius and limits (``jaxuam.config.Physics``).
    Every interval is by airspace, the unit that is independent (``intervals``: the flights of
    one airspace share its fate). Returns a JSON-ready dict: ``episodes``, ``uav_flights``; per
    outcome ``{rate, ci95, count, deff}`` (``success``, ``collision`` split into
    ``collision_uav`` / ``collision_obstacle``, ``ppz_entry``, ``exit``, ``timeout``, and
    ``all_arrived`` per airspace); ``flight_hours``;
    conflicts and losses of separation (LoS), each per flight hour with a Poisson interval, the
    intrusion prevention rate ``ipr`` = (conflicts - LoS) / conflicts, the mean and worst LoS
    severity; ``path_efficiency`` (straight-line distance less the arrival radius over the
    distance flown) and ``time_efficiency`` (``min_flight_time_s`` over the flight time), both
    means over arrivals; ``mean_flight_time_s`` of arrivals; ``mean_return`` per flight when the
    returns are given. ``exposure_h`` (K,): the flight hours each airspace's conflicts and LoS
    are counted over (default: its flights' own; the demand sweep's: its measurement window's).
    """
    dt_s = float(physics.dt_s)
    status = np.asarray(out["status"])
    present = status != ABSENT
    flights = int(present.sum())
    arrived, collided = ended(status, "success"), ended(status, "collision")
    hit_uav = collided & np.asarray(out["collided_uav"])
    steps = np.asarray(out["flight_steps"])
    hours = np.where(present, steps, 0).sum(axis=1).astype(np.float64) * dt_s / 3600.0
    flight_h = float(hours.sum())
    trip = (np.asarray(out["dest"]) - np.asarray(out["origin"])).astype(np.float64)
    flown = np.asarray(out["flown_m"]).astype(np.float64)
    straight_m = np.clip(np.linalg.norm(trip, axis=-1) - float(physics.arrival_radius_m), 0.0, None)
    ftime = steps[arrived] * dt_s
    per_airspace = present.sum(axis=1)

    def share(hit: np.ndarray) -> dict:  # flights of each airspace that ended so, by airspace
        return rate(hit.sum(axis=1), per_airspace)

    row = {
        "episodes": len(status), "uav_flights": flights,
        **{m.key: share(ended(status, m.key)) for m in OUTCOME_METRICS},
        "collision_uav": share(hit_uav),
        "collision_obstacle": share(collided & ~hit_uav),
        "all_arrived": rate(np.all(arrived | ~present, axis=1), np.ones(len(status))),
        "flight_hours": flight_h,
        **_separation(out, hours if exposure_h is None else np.asarray(exposure_h, np.float64)),
        "path_efficiency": _mean(straight_m[arrived] / np.maximum(flown[arrived], 1e-6),
                                 EFFICIENCY_DIGITS),
        "time_efficiency": _mean(min_flight_time_s(trip, physics)[arrived]
                                 / np.maximum(ftime, dt_s), EFFICIENCY_DIGITS),
        "mean_flight_time_s": _mean(ftime),
    }
    if "episode_return" in out:
        row["mean_return"] = _mean(np.asarray(out["episode_return"])[present])
    return in_table_order(row)


def in_table_order(row: dict) -> dict:
    """``row`` with its keys in ``METRICS`` order, a Poisson interval after its rate."""
    out = {}
    for m in METRICS:
        if m.key in row:
            out[m.key] = row[m.key]
            if m.interval == "poisson":
                out[f"{m.key}_ci95"] = row[f"{m.key}_ci95"]
    unknown = set(row) - set(out)
    if unknown:
        raise KeyError(f"tally keys not in METRICS: {sorted(unknown)}")
    return out


def tally_flown(flown: Flown, params) -> dict:
    """``tally`` of a finished rollout (shared ``params``: their physics)."""
    out = {k: np.asarray(v) for k, v in jax.device_get(outcome_arrays(flown)).items()}
    return tally(out, params.physics)


def outcome_counts(row: dict) -> dict[str, int]:
    """The five outcome counts of a ``tally`` row, by ``OUTCOMES`` name."""
    return {STATUS_NAMES[m.status]: row[m.key]["count"] for m in OUTCOME_METRICS}


DELAY_QUANTILE = 0.95
"""The upper ground-delay quantile a row reports (with the mean)."""


def ground_delay(delay_s: np.ndarray) -> dict[str, float]:
    """A row's ground-delay columns: the mean and the ``DELAY_QUANTILE`` of ``delay_s`` (s).

    NaN where there are no delays (no flight took off).
    """
    return {"ground_delay_mean_s": float(delay_s.mean()) if delay_s.size else float("nan"),
            f"ground_delay_p{round(100 * DELAY_QUANTILE)}_s":
                float(np.quantile(delay_s, DELAY_QUANTILE)) if delay_s.size else float("nan")}
