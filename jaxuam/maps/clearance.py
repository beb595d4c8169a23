"""A map's vertiports kept clear: no obstacle, PPZ or other vertiport within the separation of a pad.

A UAV departs from its vertiport and lands on one; an obstacle standing on a pad, or close enough
that a UAV taking off is already inside its safety distance, turns every departure from that pad
into a collision (measured: MVP lost 42% of its flights to one obstacle on a pad). So a map is
refused where a vertiport is closer than ``LOS_SEPARATION_M`` (the protected zone's radius) to the
edge of an obstacle's or a PPZ's safety radius, or to a dynamic obstacle's path, or to another
vertiport (two UAVs departing at once from the two pads would start in loss of separation).
"""

from __future__ import annotations

import numpy as np

from jaxuam.config import LOS_SEPARATION_M, Physics

CLEARANCE_M = LOS_SEPARATION_M
"""The least gap between a vertiport and the safety radius of anything else on the map, metres."""


def segment_distance_m(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from point ``p`` to the segment ``a``-``b`` (metres, all (2,))."""
    ab = b - a
    t = 0.0 if not np.any(ab) else float(np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def crowded_vertiports(vertiports: np.ndarray, names: list[str], static: np.ndarray,
                       static_radius_m: np.ndarray, static_names: list[str], ppz: np.ndarray,
                       ppz_radius_m: np.ndarray, ppz_names: list[str], dyn_a: np.ndarray,
                       dyn_b: np.ndarray, dyn_names: list[str]) -> list[str]:
    """One line per vertiport that something stands too close to (module docstring).

    Positions are metres in the map's frame; ``*_names`` say where each entity is in the file.
    """
    out = []
    dyn_radius_m = Physics().obstacle_safety_m
    for i, (v, where) in enumerate(zip(vertiports, names, strict=True)):
        for j in range(i + 1, len(vertiports)):
            gap = float(np.linalg.norm(v - vertiports[j]))
            if gap < CLEARANCE_M:
                out.append(f"{where}: {gap:,.0f} m from the vertiport {names[j]}; vertiports must "
                           f"be at least {CLEARANCE_M:,.0f} m apart (the separation)")
        for kind, centres, radii, labels in (("obstacle", static, static_radius_m, static_names),
                                             ("PPZ", ppz, ppz_radius_m, ppz_names)):
            for c, r, label in zip(centres, radii, labels, strict=True):
                gap = float(np.linalg.norm(v - c)) - float(r)
                if gap < CLEARANCE_M:
                    out.append(_too_close(where, kind, label, float(np.linalg.norm(v - c)),
                                          float(r)))
        for a, b, label in zip(dyn_a, dyn_b, dyn_names, strict=True):
            d = segment_distance_m(v, a, b)
            if d - dyn_radius_m < CLEARANCE_M:
                out.append(_too_close(where, "dynamic obstacle's path", label, d, dyn_radius_m))
    return out


def _too_close(where: str, kind: str, label: str, distance_m: float, radius_m: float) -> str:
    """The line for a vertiport ``distance_m`` from an entity of safety radius ``radius_m``."""
    state = "inside" if distance_m < radius_m else "near"
    return (f"{where}: {state} the {kind} {label} ({distance_m:,.0f} m from it, safety radius "
            f"{radius_m:,.0f} m); a vertiport must be at least {CLEARANCE_M:,.0f} m clear of "
            "every safety radius (a UAV taking off there would start in conflict)")
