"""From per-airspace outcomes to per-cell statistics (the capacity: ``sweep.capacity``)."""

from __future__ import annotations

import numpy as np

from jaxuam.config import LOS_SEPARATION_M
from jaxuam.evaluation.tally import BY_AIRSPACE, TALLY_FIELDS, success_by_airspace, tally
from jaxuam.sweep.batch import Batch
from jaxuam.sweep.spec import SweepSpec, base_params

BASELINE = "straight"
"""The controller whose conflicts are the "without resolution" of the domino effect parameter."""



def cell_stats(spec: SweepSpec, batch: Batch, out: dict[str, np.ndarray]) -> list[dict]:
    """One row per cell: every rate with its 95% interval by airspace, LoS per hour, efficiency."""
    physics = base_params(spec).physics
    rows = []
    for ci, (ctrl, dens, n) in enumerate(spec.cells()):
        # The cell's airspaces in episode order, whatever the device layout, so that float sums
        # add in the same order on any number of devices.
        sel = np.flatnonzero((batch.cell == ci) & batch.valid)
        sel = sel[np.argsort(batch.episode[sel], kind="stable")]
        counted = tally({k: out[k][sel] for k in TALLY_FIELDS}, physics)
        placed = out["placed"][sel]
        held = dens.plus(spec.fixed_counts)
        rows.append({
            # On a map the counts are the airspace's: the map's own and the random ones on top.
            "controller": ctrl, "density": spec.label(dens),
            "n_static": held.static, "n_dynamic": held.dynamic, "n_ppz": held.ppz,
            "n_uavs": n,
            **traffic_density(n, spec.area_m2),
            **counted,
            BY_AIRSPACE: success_by_airspace(out["status"][sel]),
            # Mean entities actually placed per airspace (placement leaves out an entity that has
            # no candidate spot clear of every origin and destination).
            "placed_static": float(placed[:, 0].mean()),
            "placed_dynamic": float(placed[:, 1].mean()),
            "placed_ppz": float(placed[:, 2].mean()),
            **(map_stats(spec, {k: out[k][sel] for k in MAP_FIELDS if k in out})
               if spec.scene is not None else {}),
        })
    add_domino_effect(rows)
    return rows


MAP_FIELDS = ("status", "collided_uav", "final_pos", "held_steps", "takeoff_step")
"""The outcome arrays ``map_stats`` reads (the last two only where the pads sequence)."""

NEAR_PORT_M = (500.0, 1000.0)
"""Distances from a vertiport a map cell counts its UAV-UAV collisions within (``map_stats``):
about the approach ring (400 m, ``airspace.pads``) and the airspace it funnels into."""


def map_stats(spec: SweepSpec, out: dict[str, np.ndarray]) -> dict:
    """A map cell's extra columns: where its UAV-UAV collisions were, holding and ground delay.

    ``collision_uav_within_<r>m_of_port_share``: of the UAV-UAV collisions, the share within
    each ``NEAR_PORT_M`` of a vertiport (from where the UAVs ended); with sequenced pads
    (``airspace.pads``) ``held_share`` (the flights that held, by airspace), ``holding_mean_s``
    (of those), ``not_departed`` (the flights still on the ground at the time-out) and the
    ground delay of the flights that took off (mean and 95th percentile, s: all are due at
    step 0).
    """
    from jaxuam.airspace.state import ABSENT, COLLIDED
    from jaxuam.evaluation.tally import ground_delay, rate

    dt_s = float(base_params(spec).physics.dt_s)
    ports = np.asarray(spec.scene.vertiports, np.float64)
    hit = (out["status"] == COLLIDED) & out["collided_uav"]
    gap = np.linalg.norm(out["final_pos"][hit][:, None, :] - ports[None], axis=-1).min(-1)
    row = {f"collision_uav_within_{round(r)}m_of_port_share":
           float(np.mean(gap < r)) if gap.size else float("nan") for r in NEAR_PORT_M}
    if "held_steps" in out:
        present = out["status"] != ABSENT
        held = out["held_steps"] * present
        took = present & (out["takeoff_step"] >= 0)
        delay = out["takeoff_step"][took] * dt_s
        row.update(held_share=rate((held > 0).sum(axis=1), present.sum(axis=1)),
                   not_departed=rate((present & (out["takeoff_step"] < 0)).sum(axis=1),
                                     present.sum(axis=1)),
                   holding_mean_s=float(held[held > 0].mean() * dt_s) if (held > 0).any()
                   else 0.0,
                   **ground_delay(delay))
    return row


def traffic_density(n_uavs: int, area_m2: float) -> dict[str, float]:
    """Two densities of N UAVs in an airspace of ``area_m2`` square metres.

    ``uavs_per_100km2``; ``traffic_density``, dimensionless: the expected number of UAVs inside
    one loss-of-separation disc (radius ``LOS_SEPARATION_M``) were the N spread uniformly,
    ``N pi S^2 / A``, so that airspaces of different sizes compare.
    """
    area_m2 = float(area_m2)
    return {"uavs_per_100km2": n_uavs * 1e8 / area_m2,
            "traffic_density": n_uavs * np.pi * LOS_SEPARATION_M**2 / area_m2}


def add_domino_effect(rows: list[dict]) -> None:
    """Give every row its domino effect parameter ``dep`` (NaN without a baseline or conflicts).

    DEP = (conflicts with resolution - conflicts without) / conflicts without, on the same
    episodes; "without" is the ``BASELINE`` controller's row of the same density and N.
    """
    without = {(r["density"], r["n_uavs"]): r["conflicts"] for r in rows
               if r["controller"] == BASELINE}
    for r in rows:
        base = without.get((r["density"], r["n_uavs"]), 0)
        r["dep"] = (r["conflicts"] - base) / base if base else float("nan")


def flat_row(row: dict) -> dict:
    """A cell row flattened for CSV: ``success`` becomes four columns; no per-airspace lists.

    ``success``, ``success_lo``, ``success_hi`` and ``success_deff`` (the design effect its
    interval by airspace carries).
    """
    flat = {}
    for k, v in row.items():
        if k == BY_AIRSPACE:  # per airspace: sweep.json only
            continue
        if isinstance(v, dict) and "rate" in v:
            flat[k] = v["rate"]
            flat[f"{k}_lo"], flat[f"{k}_hi"] = v["ci95"]
            flat[f"{k}_deff"] = v["deff"]
        elif isinstance(v, list):
            flat[f"{k}_lo"], flat[f"{k}_hi"] = v
        else:
            flat[k] = v
    return flat
