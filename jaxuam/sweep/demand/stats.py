"""From a demand sweep's flights to per-cell rows and the capacity in flights per hour.

A cell's flights are its **measured flights** (due in the window, ``evaluation.demand``); every
rate is ``tally``'s, so its interval is by airspace (an airspace's flights share its traffic);
conflicts and LoS are those that began in the window, per flight hour flown in it. A measured
flight that never ended (still on the ground or in the air at the run's cap) counts as a time-out
and as ``unfinished``.

The **capacity** of a (controller, density) is where UAV success falls through the threshold as
the demand grows, read off the swept demands by interpolation in log demand (``crossing``: the
demands double, and the figures draw them on a log axis, so the line drawn is the line read):
the point estimate where the success rate crosses, the interval where its upper and lower 95% bounds
cross (the demands at which the cell's interval holds the threshold; pointwise bounds inverted,
as a calibration curve's inverse prediction interval is read). ``conservative`` is the burst
sweep's rule: the highest swept demand up to which every lower bound stays at the threshold.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxuam.airspace.state import ABSENT, ARRIVED, TIMED_OUT
from jaxuam.evaluation.demand import DemandTimes
from jaxuam.evaluation.tally import ground_delay, tally
from jaxuam.sweep.demand.run import Rows
from jaxuam.sweep.demand.spec import DemandSpec


def is_measured(out: dict[str, np.ndarray], times: DemandTimes) -> np.ndarray:
    """(K, F) bool: each airspace's flights due in the window (and placed)."""
    d = out["depart_step"]
    return out["placed"] & (d >= times.warmup_steps) & (d < times.horizon_steps)


def _mean_interval(x: np.ndarray) -> list[float]:
    """A normal 95% interval of the mean of per-airspace values ``x`` (K,)."""
    if len(x) < 2:
        return [float("nan"), float("nan")]
    half = 1.96 * float(np.std(x, ddof=1)) / np.sqrt(len(x))
    return [float(np.mean(x)) - half, float(np.mean(x)) + half]


def cell_row(spec: DemandSpec, out: dict[str, np.ndarray]) -> dict:
    """The statistics of one cell from its airspaces' outputs (``run._outputs``, K rows)."""
    times, physics = spec.times, spec.params.physics
    dt_s = float(physics.dt_s)
    m = is_measured(out, times)
    ended = out["ended_step"] >= 0
    status = np.where(m, np.where(ended, out["status"], TIMED_OUT), ABSENT)
    window_h = out["window_uav_steps"].astype(np.float64) * dt_s / 3600.0
    counted = tally({"status": status, "collided_uav": out["collided_uav"],
                     "collided_obstacle": out["collided_obstacle"],
                     "flight_steps": out["flight_steps"], "flown_m": out["flown_m"],
                     "origin": out["origin"], "dest": out["dest"],
                     "conflicts": out["window_conflicts"], "los_events": out["window_los_events"],
                     "los_severity_sum": out["window_los_severity_sum"],
                     "los_severity_max": out["severity_max"]}, physics, exposure_h=window_h)
    released = m & (out["released_step"] >= 0)
    delay_s = ((out["released_step"] - out["depart_step"]) * dt_s)[released]
    window_s = (times.horizon_steps - times.warmup_steps) * dt_s
    held = out["window_uav_steps"] * dt_s / window_s / spec.area_100km2  # UAVs per 100 km²
    arrived = (status == ARRIVED).sum(axis=1)
    in_window = (out["depart_step"] >= times.warmup_steps) & (out["depart_step"] < times.horizon_steps)
    return {
        **counted,
        "measured_flights": int(m.sum()),
        "unfinished": int((m & ~ended).sum()),
        "unplaced": int((in_window & ~out["placed"]).sum()),
        "no_slot": int((m & out["no_slot"]).sum()),
        "beyond_window": int((m & out["beyond_window"]).sum()),
        "not_released": int((m & (out["released_step"] < 0)).sum()),
        "stream_short": int(out["short"].sum()),
        **ground_delay(delay_s),
        "density_held_per_100km2": float(held.mean()),
        "density_held_per_100km2_ci95": _mean_interval(held),
        "throughput_per_h_100km2": float(arrived.sum() / (len(arrived) * spec.hours
                                                           * spec.area_100km2)),
        **_holding(out, m, dt_s, window_s),
        "window_flight_hours": float(window_h.sum()),
        "horizon_started": int(out["window_started"].sum()),
        "horizon_ended": int(out["window_ended"].sum()),
        "horizon_airborne": int(out["window_airborne"].sum()),
        "loop_steps": int(out["steps"].max()),
    }


def _holding(out: dict[str, np.ndarray], m: np.ndarray, dt_s: float, window_s: float) -> dict:
    """Holding at the approach fixes (``airspace.pads``; zeros where the pads do not sequence).

    ``held_share``: the measured flights that held (by airspace); ``holding_mean_s``: their mean
    time held; ``holding_uavs_mean``: the UAVs in the holding stacks, averaged over the window.
    """
    from jaxuam.evaluation.tally import rate

    held = np.where(m, out["held_steps"], 0)
    return {"held_share": rate((held > 0).sum(axis=1), m.sum(axis=1)),
            "holding_mean_s": float(held[held > 0].mean() * dt_s) if (held > 0).any() else 0.0,
            "holding_uavs_mean": float(out["window_held_uav_steps"].mean() * dt_s / window_s)}


def cell_stats(spec: DemandSpec, rows: Rows, outs: dict[tuple[str, float], dict]) -> list[dict]:
    """One row per (controller, density, demand), in ``spec.cells()`` order."""
    table = []
    for label, dens, demand in spec.cells():
        out = outs[(label, demand)]
        di = spec.sweep.densities.index(dens)
        sel = np.flatnonzero((rows.density == di) & rows.valid)
        sel = sel[np.argsort(rows.episode[sel], kind="stable")]
        cell = {k: np.asarray(v)[sel] for k, v in out.items()}
        placed = cell["placed_zones"]
        table.append({"controller": label, "density": spec.sweep.label(dens),
                      "demand_per_h_100km2": demand, "uav_slots": spec.slots(demand),
                      "stream_slots": spec.n_flights(demand),
                      **cell_row(spec, cell),
                      "placed_static": float(placed[:, 0].mean()),
                      "placed_dynamic": float(placed[:, 1].mean()),
                      "placed_ppz": float(placed[:, 2].mean())})
    return table


def crossing(demands: np.ndarray, values: np.ndarray, threshold: float) -> float | None:
    """The demand where ``values`` first fall below ``threshold``, interpolated in log demand.

    ``None``: they never do in the swept range; ``demands[0]`` when the first is already below
    (the crossing lies at or under the lowest demand).
    """
    below = np.flatnonzero(values < threshold)
    if below.size == 0:
        return None
    i = int(below[0])
    if i == 0:
        return float(demands[0])
    d0, d1, v0, v1 = demands[i - 1], demands[i], values[i - 1], values[i]
    return float(d0 * (d1 / d0) ** ((v0 - threshold) / (v0 - v1)))


@dataclass(frozen=True)
class DemandCapacity:
    """The capacity of one (controller, density), flights per hour per 100 km².

    ``point``, ``lo``, ``hi``: the crossings of the success rate and of its lower and upper 95%
    bounds (``None``: above the swept range); ``conservative``: the highest demand up to which
    every lower bound holds the threshold (0: not even the lowest); ``top``, ``bottom``: the
    swept range.
    """

    point: float | None
    lo: float | None
    hi: float | None
    conservative: float
    top: float
    bottom: float

    @staticmethod
    def _fmt(v: float | None, top: float, bottom: float) -> str:
        if v is None:
            return f">{top:g}"
        return f"<={bottom:g}" if v == bottom else f"{v:.0f}"

    @property
    def label(self) -> str:
        """``830 [610, 1150]``; ``>2000`` above the range; ``<=250`` at or under its bottom."""
        if self.point is None and self.lo is None:
            return f">{self.top:g}"
        f = self._fmt
        return (f"{f(self.point, self.top, self.bottom)} [{f(self.lo, self.top, self.bottom)}, "
                f"{f(self.hi, self.top, self.bottom)}]")


def capacity(rows: list[dict], threshold: float) -> dict[tuple[str, str], DemandCapacity]:
    """Per (controller, density): its ``DemandCapacity`` at ``threshold``."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["controller"], r["density"]), []).append(r)
    out = {}
    for key, group in groups.items():
        group = sorted(group, key=lambda r: r["demand_per_h_100km2"])
        d = np.array([r["demand_per_h_100km2"] for r in group], float)
        p = np.array([r["success"]["rate"] for r in group])
        lo = np.array([r["success"]["ci95"][0] for r in group])
        hi = np.array([r["success"]["ci95"][1] for r in group])
        cons = 0.0
        for r, low in zip(group, lo, strict=True):
            if low < threshold:
                break
            cons = r["demand_per_h_100km2"]
        out[key] = DemandCapacity(crossing(d, p, threshold), crossing(d, lo, threshold),
                                  crossing(d, hi, threshold), cons, float(d[-1]), float(d[0]))
    return out
