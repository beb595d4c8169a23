"""One-line descriptions of what a sweep flies (its map, its policies), for its output and JSON."""

from __future__ import annotations

from jaxuam.sweep.spec import SweepSpec


def describe_map(spec: SweepSpec) -> str:
    """One line on the map a sweep flies: its file, contents, SHA-256 and projection error."""
    sc = spec.scene
    return (f"map {spec.map_path} ({sc.name}: {spec.area_m / 1000:,.1f} km x "
            f"{spec.height_m / 1000:,.1f} km, {len(sc.vertiports)} vertiports, {len(sc.static)} "
            f"obstacles, {len(sc.dyn_a)} dynamic, {len(sc.ppz)} PPZs; sha256 "
            f"{spec.map_sha256[:12]}..., projection error {spec.map_projection_error_m:.2f} m)")


def describe_policy(policy) -> str | None:
    """``folder (trained on stage)`` of a loaded policy."""
    if policy is None:
        return None
    return f"{policy.source} (trained on {policy.meta.get('stage', '?')})"
