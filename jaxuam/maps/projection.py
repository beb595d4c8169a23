"""Longitude / latitude to the airspace's metric frame, and the error that costs.

A map's longitudes and latitudes (WGS 84) are projected by the azimuthal equidistant projection
about the map's centre on the unit sphere, its east axis then scaled by the ellipsoid's radius of
curvature along the prime vertical ``N`` and its north axis by the meridian's ``M`` there (so
both agree with the ellipsoid to first order at the centre, and the meridians converge as they
do). A plate carree about the centre latitude would err by ``tan(lat0) dlat`` along the
parallels: 105 m across a 45 km x 25 km map at 50 degrees north. The airspace is the smallest
rectangle round the projected bounds; its south-west corner is the origin.

``error_m`` says what the projection costs for one map: the largest difference, over every pair
of points of a ``GRID`` x ``GRID`` grid spanning the map, between the projected distance and the
distance on the ellipsoid (the mid-latitude formula, itself within about a metre of the geodesic
at a city's size). For a 45 km x 25 km map at 50 degrees north it is 0.4 m, for 200 km x 200 km
39 m.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from itertools import combinations

A_M = 6_378_137.0
"""WGS 84 semi-major axis, metres."""

F = 1.0 / 298.257223563
"""WGS 84 flattening."""

E2 = F * (2.0 - F)
"""First eccentricity squared."""

GRID = 5
"""Points per axis of the grid the error is measured on."""


def radii_m(lat_deg: float) -> tuple[float, float]:
    """(meridional ``M``, prime-vertical ``N``) radii of curvature at ``lat_deg``, metres."""
    s = math.sin(math.radians(lat_deg))
    w = math.sqrt(1.0 - E2 * s * s)
    return A_M * (1.0 - E2) / w**3, A_M / w


def ellipsoid_distance_m(a: tuple[float, float], b: tuple[float, float]) -> float:
    """Distance between two (lon, lat) points in degrees, by the mid-latitude formula, metres."""
    lat_m = (a[1] + b[1]) / 2.0
    m, n = radii_m(lat_m)
    dx = n * math.cos(math.radians(lat_m)) * math.radians(b[0] - a[0])
    dy = m * math.radians(b[1] - a[1])
    return math.hypot(dx, dy)


def _azimuthal(lon0: float, lat0: float, rx_m: float, ry_m: float):
    """``f(lon, lat) -> (x, y)``, metres: the azimuthal equidistant projection about (lon0, lat0).

    On the unit sphere, then east scaled by ``rx_m`` and north by ``ry_m``.
    """
    p0, s0, c0 = math.radians(lon0), math.sin(math.radians(lat0)), math.cos(math.radians(lat0))

    def f(lon: float, lat: float) -> tuple[float, float]:
        dl = math.radians(lon) - p0
        s1, c1 = math.sin(math.radians(lat)), math.cos(math.radians(lat))
        cos_c = max(-1.0, min(1.0, s0 * s1 + c0 * c1 * math.cos(dl)))
        c = math.acos(cos_c)
        k = 1.0 if c < 1e-12 else c / math.sin(c)
        return rx_m * k * c1 * math.sin(dl), ry_m * k * (c0 * s1 - s0 * c1 * math.cos(dl))

    return f


@dataclass(frozen=True)
class Projection:
    """File coordinates to metres, the airspace's south-west corner at (0, 0).

    Attributes:
        project: (u, v) file coordinates -> (x, y) metres about the map's centre.
        x0_m, y0_m: where the airspace's south-west corner falls, metres about the centre.
        width_m, height_m: the airspace's extent, metres.
        error_m: the projection's largest distance error over the map (module docstring).
    """

    project: Callable[[float, float], tuple[float, float]]
    x0_m: float
    y0_m: float
    width_m: float
    height_m: float
    error_m: float

    def to_metres(self, u: float, v: float) -> tuple[float, float]:
        """A position in file coordinates, in the airspace's metric frame."""
        x, y = self.project(u, v)
        return x - self.x0_m, y - self.y0_m


EDGE_POINTS = 33
"""Points per edge of the bounds projected to find the rectangle round them."""


def local_projection(bounds: tuple[float, ...], metres: bool) -> Projection:
    """The projection of a map with ``bounds`` (west, south, east, north) in its own coordinates.

    ``metres``: the coordinates are metres already (no projection, no error).
    """
    west, south, east, north = bounds
    if metres:
        return Projection(lambda u, v: (u, v), west, south, east - west, north - south, 0.0)
    lon0, lat0 = (west + east) / 2.0, (south + north) / 2.0
    m, n = radii_m(lat0)
    f = _azimuthal(lon0, lat0, n, m)
    t = [i / (EDGE_POINTS - 1) for i in range(EDGE_POINTS)]
    edge = ([(west + (east - west) * a, south) for a in t] + [(west + (east - west) * a, north)
            for a in t] + [(west, south + (north - south) * a) for a in t]
            + [(east, south + (north - south) * a) for a in t])
    xs, ys = zip(*(f(*p) for p in edge), strict=True)
    grid = [(west + (east - west) * i / (GRID - 1), south + (north - south) * j / (GRID - 1))
            for i in range(GRID) for j in range(GRID)]
    error = max(abs(math.dist(f(*a), f(*b)) - ellipsoid_distance_m(a, b))
                for a, b in combinations(grid, 2))
    return Projection(f, min(xs), min(ys), max(xs) - min(xs), max(ys) - min(ys), error)
