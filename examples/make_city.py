"""Write ``examples/city.geojson``: a synthetic city of 45 km x 25 km in the spirit of the paper's.

    python examples/make_city.py [--out examples/city.geojson]

Deterministic (numpy seed 7). In longitude / latitude about 50.1 N 8.7 E (a made-up city, not a
survey of a real one): a dozen vertiports (a hub downtown, suburban ports, one at the airport's
edge), an airport under a 3 km PPZ, four hospitals under 1 km PPZs, a field of 150 towers
downtown (50 m safety radius each) and 30 more scattered, and six dynamic obstacles (cranes and
service drones) shuttling along short straight paths.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

CENTRE = (8.70, 50.10)
"""(longitude, latitude) of the city's centre, degrees."""

SIZE_M = (45_000.0, 25_000.0)
"""The airspace, east by north, metres."""

M_PER_DEG_LAT = 111_200.0
"""Metres per degree of latitude, about (the map is in degrees; its reader projects it)."""


def _deg(x_m: float, y_m: float) -> list[float]:
    """Metres east and north of the centre as [longitude, latitude], rounded to 1e-6 degrees."""
    lon = CENTRE[0] + x_m / (M_PER_DEG_LAT * math.cos(math.radians(CENTRE[1])))
    return [round(lon, 6), round(CENTRE[1] + y_m / M_PER_DEG_LAT, 6)]


def _point(kind: str, x_m: float, y_m: float, **props) -> dict:
    return {"type": "Feature", "geometry": {"type": "Point", "coordinates": _deg(x_m, y_m)},
            "properties": {"kind": kind, **props}}


VERTIPORTS = [  # (name, x, y metres from the centre, demand weight)
    ("Downtown Hub", 0, 0, 4.0), ("Old Town", -3_500, 1_500, 2.0),
    ("Riverside", 2_500, -2_500, 2.0), ("University", -6_000, -4_000, 1.5),
    ("Business Park", 7_500, 3_500, 2.0), ("West Gate", -15_000, 2_000, 1.0),
    ("East Harbour", 15_500, -3_000, 1.0), ("North Hills", 2_000, 9_500, 1.0),
    ("South Fields", -4_000, -9_500, 1.0), ("Lakeside", -19_000, -7_500, 0.5),
    ("Airport Terminal", 16_000, 7_000, 2.0), ("Fairground", 9_000, -8_000, 1.0),
]

AIRPORT = ("Airport", 19_500, 7_500, 3_000.0)
HOSPITALS = [("City Hospital", -1_500, -5_000), ("St. Mary", 5_000, 6_500),
             ("West Clinic", -11_000, -1_000), ("Children's Hospital", 11_500, 1_500)]


def city(seed: int = 7) -> dict:
    """The map as a GeoJSON FeatureCollection (a dict)."""
    rng = np.random.default_rng(seed)
    w, h = SIZE_M[0] / 2, SIZE_M[1] / 2
    features = [{"type": "Feature", "properties": {"kind": "boundary", "name": "city airspace"},
                 "geometry": {"type": "Polygon", "coordinates": [[
                     _deg(-w, -h), _deg(w, -h), _deg(w, h), _deg(-w, h), _deg(-w, -h)]]}}]
    features += [_point("vertiport", x, y, name=n, weight=wt) for n, x, y, wt in VERTIPORTS]
    name, x, y, r = AIRPORT
    features.append(_point("ppz", x, y, name=name, radius_m=r))
    features += [_point("ppz", x, y, name=n, radius_m=1_000.0) for n, x, y in HOSPITALS]
    ports = np.array([(x, y) for _, x, y, _ in VERTIPORTS], float)
    towers = []
    while len(towers) < 180:  # 150 downtown (a 4 km disc), 30 anywhere; 300 m from any port
        downtown = len(towers) < 150
        p = (rng.normal(0.0, 2_000.0, 2) if downtown
             else rng.uniform([-w + 500, -h + 500], [w - 500, h - 500]))
        zones = [(AIRPORT[1], AIRPORT[2], AIRPORT[3])] + [(x, y, 1_000.0) for _, x, y in HOSPITALS]
        if (np.min(np.linalg.norm(ports - p, axis=1)) > 300.0
                and all(math.hypot(p[0] - zx, p[1] - zy) > zr + 100.0 for zx, zy, zr in zones)):
            towers.append(p)
    features += [_point("obstacle", float(x), float(y), name=f"tower {i}")
                 for i, (x, y) in enumerate(towers)]
    for i in range(6):
        cx, cy = rng.uniform([-w / 2, -h / 2], [w / 2, h / 2])
        angle = rng.uniform(0.0, math.pi)
        dx, dy = 500.0 * math.cos(angle), 500.0 * math.sin(angle)
        features.append({"type": "Feature", "properties": {
            "kind": "dynamic", "name": f"crane {i}", "speed_mps": round(float(rng.uniform(20, 50)), 1)},
            "geometry": {"type": "LineString",
                         "coordinates": [_deg(cx - dx, cy - dy), _deg(cx + dx, cy + dy)]}})
    return {"type": "FeatureCollection", "name": "a synthetic city", "features": features}


def main() -> None:
    """Write the map."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(Path(__file__).with_name("city.geojson")))
    out = Path(p.parse_args().out)
    out.write_text(json.dumps(city(), indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
