"""A user's airspace from a GeoJSON map file (RFC 7946): read, project, validate.

A map is a ``FeatureCollection``. Each feature's ``properties.kind`` says what it is:

* ``"vertiport"``: a ``Point``; optional ``"name"`` and ``"weight"`` (its share of the demand,
  default 1);
* ``"ppz"``: a ``Point`` with ``"radius_m"``, the zone's safety radius in metres;
* ``"obstacle"``: a ``Point``, optional ``"radius_m"`` (default: the model's obstacle safety
  distance, ``Physics.obstacle_safety_m``);
* ``"dynamic"``: a two-position ``LineString`` the obstacle shuttles along, with ``"speed_mps"``;
* ``"boundary"``: an optional ``Polygon`` whose bounding box is the airspace (else the bounding
  box of every feature, or the collection's ``"bbox"``).

Coordinates are longitude / latitude (WGS 84, RFC 7946; longitudes in [-180, 180], latitudes in
[-90, 90]), projected about the map's centre (``projection``), or metres when the collection's
top-level ``"crs"`` property is ``"local-metres"``. The airspace's south-west corner is the origin
of the metric frame. A map file is a regular file of at most ``MAX_MAP_BYTES``.

``read_map(path)`` returns an ``AirspaceMap`` or raises ``MapError`` listing every problem found,
one line each (the command-line tools print them and exit with status 2).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxuam.config import FixedScene, Physics
from jaxuam.errors import InputError, UserError
from jaxuam.maps.clearance import crowded_vertiports
from jaxuam.maps.projection import Projection, local_projection

KINDS = ("vertiport", "ppz", "obstacle", "dynamic", "boundary")
"""The feature kinds a map may hold."""

LOCAL_METRES = "local-metres"
"""The ``crs`` property value of a map whose coordinates are metres already."""

MAX_VERTIPORTS = 256
MAX_PPZ = 32
MAX_STATIC = 512
MAX_DYNAMIC = 64
"""The most entities of each kind a map may hold: the static limits its airspaces are compiled
with (a PPZ costs the planner's route graph 12 vertices, an obstacle 4; the graph's set-up costs
the cube of its vertices)."""

MAX_SIDE_M = 200_000.0
"""The longest side of a map's airspace, metres (a larger one is refused); also the largest
``radius_m`` of a zone."""

MAX_SPEED_MPS = 340.0
"""The fastest a dynamic obstacle may move, m/s: the speed of sound (nothing that shares an
urban airspace is faster; a larger ``speed_mps`` is a typo, and 1e308 is infinite in float32)."""

MAX_MAP_BYTES = 64 * 2**20
"""The largest map file read, bytes (the example city is 40 kB; a map holds at most a few hundred
features, ``MAX_STATIC`` and the others)."""

LONGITUDE_RANGE = (-180.0, 180.0)
LATITUDE_RANGE = (-90.0, 90.0)
"""The longitudes and latitudes of a map in degrees (WGS 84)."""


class MapError(UserError, ValueError):
    """A map file that cannot be used: ``problems`` holds one line per problem."""

    def __init__(self, path: str, problems: list[str]):
        self.problems = [f"{path}: {p}" for p in problems]
        super().__init__("\n".join(self.problems))


@dataclass(frozen=True)
class AirspaceMap:
    """A validated map in metres, the airspace's south-west corner at (0, 0).

    Attributes:
        width_m, height_m: the airspace's extent east and north, metres.
        vertiports: (V, 2) positions, metres; ``vertiport_names`` (V,), ``weights`` (V,) summing
            to 1 (the demand model's share of each).
        ppz: (P, 2) PPZ centres, metres; ``ppz_radius_m`` (P,) their safety radii.
        static: (S, 2) obstacles, metres; ``static_radius_m`` (S,).
        dyn_a, dyn_b: (D, 2) the two ends of each dynamic obstacle's path, metres;
            ``dyn_speed_mps`` (D,).
        projection_error_m: the largest error of a distance between two of the map's points
            that the projection makes, metres (0 for a map in local metres).
        sha256: the SHA-256 of the file's bytes (hex), so that a result names the map it came
            from.
    """

    width_m: float
    height_m: float
    vertiports: np.ndarray
    vertiport_names: tuple[str, ...]
    weights: np.ndarray
    ppz: np.ndarray
    ppz_radius_m: np.ndarray
    static: np.ndarray
    static_radius_m: np.ndarray
    dyn_a: np.ndarray
    dyn_b: np.ndarray
    dyn_speed_mps: np.ndarray
    projection_error_m: float
    name: str = "map"
    sha256: str = ""

    def scene(self) -> FixedScene:
        """The map's fixed entities as the simulator holds them (``EnvLimits.scene``)."""
        def pts(a: np.ndarray) -> tuple[tuple[float, float], ...]:
            return tuple((float(x), float(y)) for x, y in a)

        def vals(a: np.ndarray) -> tuple[float, ...]:
            return tuple(float(v) for v in a)

        return FixedScene(
            name=self.name, vertiports=pts(self.vertiports), weights=vals(self.weights),
            ppz=pts(self.ppz), ppz_radius_m=vals(self.ppz_radius_m), static=pts(self.static),
            static_radius_m=vals(self.static_radius_m), dyn_a=pts(self.dyn_a),
            dyn_b=pts(self.dyn_b), dyn_speed_mps=vals(self.dyn_speed_mps))


def _number(value, name: str, where: str, problems: list[str], positive: bool = True,
            most: float = math.inf):
    """``value`` as a float, or ``None`` with a problem noted (above ``most`` too)."""
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or (positive and value <= 0):
        problems.append(f"{where}: {name} must be a {'positive ' if positive else ''}number, "
                        f"got {value!r}")
        return None
    if value > most:
        problems.append(f"{where}: {name} must be at most {most:,g}, got {value!r}")
        return None
    return float(value)


def _position(coords, where: str, problems: list[str], degrees: bool):
    """A ``[x, y]`` (or ``[x, y, z]``) position as a float pair, or ``None``.

    ``degrees``: the position is (longitude, latitude), each in its range.
    """
    if (not isinstance(coords, list) or len(coords) not in (2, 3)
            or not all(isinstance(c, int | float) and not isinstance(c, bool)
                       and math.isfinite(c) for c in coords)):
        problems.append(f"{where}: a position is [x, y], got {coords!r}")
        return None
    x, y = float(coords[0]), float(coords[1])
    if degrees and not _in_degrees(x, y, where, problems):
        return None
    return x, y


def _in_degrees(lon: float, lat: float, where: str, problems: list[str]) -> bool:
    """Whether (``lon``, ``lat``) are a longitude and a latitude; a problem noted if not."""
    ok = True
    for name, value, (lo, hi) in (("longitude", lon, LONGITUDE_RANGE),
                                  ("latitude", lat, LATITUDE_RANGE)):
        if not lo <= value <= hi:
            problems.append(f"{where}: {name} {value:g} is outside [{lo:g}, {hi:g}] (a map in "
                            f"metres says \"crs\": \"{LOCAL_METRES}\")")
            ok = False
    return ok


def _read_bytes(path: Path) -> bytes:
    """The file's bytes: a regular file of at most ``MAX_MAP_BYTES``, else ``MapError``.

    Checked before it is opened (a FIFO would block the open, ``/dev/zero`` never ends), and
    read no further than one byte past the limit.
    """
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            raise MapError(str(path), ["not a regular file; a map is a GeoJSON file"])
        with open(path, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):  # replaced since
                raise MapError(str(path), ["not a regular file; a map is a GeoJSON file"])
            raw = f.read(MAX_MAP_BYTES + 1)
    except OSError as e:
        raise MapError(str(path), [f"cannot read the file: {e.strerror}"]) from None
    if len(raw) > MAX_MAP_BYTES:
        raise MapError(str(path), [f"larger than {MAX_MAP_BYTES // 2**20} MiB; a map holds at most "
                                   f"{MAX_VERTIPORTS + MAX_PPZ + MAX_STATIC + MAX_DYNAMIC + 1} "
                                   "features"])
    return raw


def _load(path: Path) -> dict:
    """The file's JSON object; ``MapError`` if it cannot be read or is not a FeatureCollection."""
    raw = _read_bytes(path)
    try:
        data = json.loads(raw.decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        raise MapError(str(path), [f"not JSON: {e}"]) from None
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        raise MapError(str(path), ["a map is a GeoJSON FeatureCollection (\"type\": "
                                   "\"FeatureCollection\")"])
    if not isinstance(data.get("features"), list):
        raise MapError(str(path), ["\"features\" must be a list"])
    return data


def _feature(f, i: int, problems: list[str]) -> tuple[str, dict, str, object] | None:
    """(kind, properties, geometry type, coordinates) of feature ``i``, or ``None``."""
    where = f"feature {i}"
    if not isinstance(f, dict) or f.get("type") != "Feature":
        problems.append(f"{where}: not a GeoJSON Feature")
        return None
    props = f.get("properties") or {}
    geom = f.get("geometry") or {}
    kind = props.get("kind") if isinstance(props, dict) else None
    name = props.get("name") if isinstance(props, dict) else None
    where = f"feature {i}" + (f" ({name})" if isinstance(name, str) else "")
    if kind not in KINDS:
        problems.append(f"{where}: unknown kind {kind!r} (one of {', '.join(KINDS)})")
        return None
    expected = {"dynamic": "LineString", "boundary": "Polygon"}.get(kind, "Point")
    if not isinstance(geom, dict) or geom.get("type") != expected:
        got = geom.get("type") if isinstance(geom, dict) else None
        problems.append(f"{where}: a {kind} is a {expected}, got {got!r}")
        return None
    return kind, props, where, geom.get("coordinates")


def _collect(data: dict, problems: list[str], degrees: bool) -> dict:
    """Every feature's positions (file coordinates) and properties, by kind.

    ``degrees``: positions are longitudes and latitudes (else metres).
    """
    out = {k: [] for k in KINDS}
    for i, f in enumerate(data["features"]):
        got = _feature(f, i, problems)
        if got is None:
            continue
        kind, props, where, coords = got
        if kind == "dynamic":
            if not isinstance(coords, list) or len(coords) != 2:
                problems.append(f"{where}: a dynamic obstacle's path is a LineString of two "
                                "positions (it shuttles along a straight segment)")
                continue
            ends = [_position(c, where, problems, degrees) for c in coords]
            speed = _number(props.get("speed_mps"), "speed_mps", where, problems,
                            most=MAX_SPEED_MPS)
            if None not in ends and speed is not None:
                out[kind].append((ends, speed, where))
        elif kind == "boundary":
            ring = coords[0] if isinstance(coords, list) and coords else None
            pts = ([_position(c, where, problems, degrees) for c in ring]
                   if isinstance(ring, list) else [])
            if len(pts) < 4:
                problems.append(f"{where}: a boundary Polygon needs a closed ring of positions")
            if len(pts) < 4 or None in pts:  # a bad position is its own problem
                continue
            out[kind].append((pts, where))
        else:
            p = _position(coords, where, problems, degrees)
            if p is None:
                continue
            if kind == "ppz":
                r = _number(props.get("radius_m"), "radius_m", where, problems, most=MAX_SIDE_M)
            elif kind == "obstacle":
                given = props.get("radius_m")
                r = (Physics().obstacle_safety_m if given is None
                     else _number(given, "radius_m", where, problems, most=MAX_SIDE_M))
            else:
                r = _number(props.get("weight", 1.0), "weight", where, problems)
            if r is not None:
                name = props.get("name")
                out[kind].append((p, r, name if isinstance(name, str) else None, where))
    return out


def _bounds(data: dict, found: dict, problems: list[str],
            degrees: bool) -> tuple[float, ...] | None:
    """(west, south, east, north) in file coordinates: the boundary's, the bbox's or the features'."""
    if found["boundary"]:
        if len(found["boundary"]) > 1:
            problems.append("more than one boundary Polygon")
        xs, ys = zip(*found["boundary"][0][0], strict=True)
        return min(xs), min(ys), max(xs), max(ys)
    box = data.get("bbox")
    if isinstance(box, list) and len(box) == 4 and all(isinstance(b, int | float) for b in box):
        ok = all(math.isfinite(b) for b in box)
        if not ok:
            problems.append(f"bbox: its values must be finite numbers, got {box!r}")
        elif degrees:  # both corners checked, each problem noted
            ok = all([_in_degrees(box[0], box[1], "bbox", problems),
                      _in_degrees(box[2], box[3], "bbox", problems)])
        if ok:
            return tuple(float(b) for b in box)  # else the features' bounds, the map refused
    pts = ([p for p, *_ in found["vertiport"] + found["ppz"] + found["obstacle"]]
           + [e for ends, *_ in found["dynamic"] for e in ends])
    if not pts:
        return None
    xs, ys = zip(*pts, strict=True)
    return min(xs), min(ys), max(xs), max(ys)


def read_map(path: str | Path) -> AirspaceMap:
    """Read, project and validate the map at ``path`` (module docstring); ``MapError`` if bad."""
    path = Path(path)
    data = _load(path)
    problems: list[str] = []
    props = data.get("properties")
    metres = (data.get("crs") == LOCAL_METRES
              or (isinstance(props, dict) and props.get("crs") == LOCAL_METRES))
    found = _collect(data, problems, degrees=not metres)
    bounds = _bounds(data, found, problems, degrees=not metres)
    if bounds is None:
        raise MapError(str(path), [*problems, "the map holds no positions"])
    problems += _check_counts(found)
    if problems:
        raise MapError(str(path), problems)
    try:
        proj = local_projection(bounds, metres)
    except (ValueError, OverflowError, ZeroDivisionError) as e:  # degenerate bounds
        raise MapError(str(path), [f"its bounds {bounds} cannot be projected ({e})"]) from None
    name = data.get("name") if isinstance(data.get("name"), str) else path.stem
    m = _to_metres(found, proj, name)
    problems += check_map(m, found, bounds)
    if problems:
        raise MapError(str(path), problems)
    return dataclasses.replace(m, sha256=hashlib.sha256(path.read_bytes()).hexdigest())


def _check_counts(found: dict) -> list[str]:
    """Problems with how many entities of each kind the map holds."""
    out = []
    if len(found["vertiport"]) < 2:
        out.append(f"a map needs at least two vertiports, it has {len(found['vertiport'])}")
    total = sum(w for _, w, *_ in found["vertiport"])
    if not math.isfinite(total):
        out.append(f"the vertiports' weights sum to {total} (more than a float holds); only their "
                   "ratios matter: give smaller ones")
    for kind, most in (("vertiport", MAX_VERTIPORTS), ("ppz", MAX_PPZ),
                       ("obstacle", MAX_STATIC), ("dynamic", MAX_DYNAMIC)):
        if len(found[kind]) > most:
            out.append(f"{len(found[kind])} {kind} features, more than the {most} the static "
                       "limits allow")
    return out


def _to_metres(found: dict, proj: Projection, name: str) -> AirspaceMap:
    """The collected features in the metric frame (unchecked)."""
    def pts(items):
        return np.array([proj.to_metres(*p) for p, *_ in items], np.float64).reshape(-1, 2)

    def radii(items):
        return np.array([r for _, r, *_ in items], np.float64)

    weights = radii(found["vertiport"])
    names = tuple(n or f"V{i}" for i, (_, _, n, _) in enumerate(found["vertiport"]))
    dyn = found["dynamic"]
    return AirspaceMap(
        width_m=proj.width_m, height_m=proj.height_m,
        vertiports=pts(found["vertiport"]), vertiport_names=names,
        weights=weights / weights.sum(),
        ppz=pts(found["ppz"]), ppz_radius_m=radii(found["ppz"]),
        static=pts(found["obstacle"]), static_radius_m=radii(found["obstacle"]),
        dyn_a=np.array([proj.to_metres(*e[0]) for e, *_ in dyn], np.float64).reshape(-1, 2),
        dyn_b=np.array([proj.to_metres(*e[1]) for e, *_ in dyn], np.float64).reshape(-1, 2),
        dyn_speed_mps=np.array([s for _, s, _ in dyn], np.float64),
        projection_error_m=proj.error_m, name=name,
    )


def check_map(m: AirspaceMap, found: dict, bounds: tuple[float, ...]) -> list[str]:
    """Problems of a projected map: its size, positions outside it, crowded vertiports.

    Crowded: ``jaxuam.maps.clearance``.
    """
    out = []
    if not (0 < m.width_m <= MAX_SIDE_M and 0 < m.height_m <= MAX_SIDE_M):
        out.append(f"the airspace is {m.width_m / 1000:,.1f} km x {m.height_m / 1000:,.1f} km; "
                   f"each side must be positive and at most {MAX_SIDE_M / 1000:,.0f} km")
    for kind, where_pts in (("vertiport", m.vertiports), ("ppz", m.ppz), ("obstacle", m.static)):
        for (_, _, _, where), (x, y) in zip(found[kind], where_pts, strict=True):
            if not (0 <= x <= m.width_m and 0 <= y <= m.height_m):
                out.append(f"{where}: outside the airspace's bounds {bounds}")
    for (_, _, where), a, b in zip(found["dynamic"], m.dyn_a, m.dyn_b, strict=True):
        if not all(0 <= p[0] <= m.width_m and 0 <= p[1] <= m.height_m for p in (a, b)):
            out.append(f"{where}: its path leaves the airspace's bounds {bounds}")
    def labels(kind: str) -> list[str]:
        return [item[-1] for item in found[kind]]

    out += crowded_vertiports(m.vertiports, labels("vertiport"), m.static, m.static_radius_m,
                              labels("obstacle"), m.ppz, m.ppz_radius_m, labels("ppz"), m.dyn_a,
                              m.dyn_b, labels("dynamic"))
    return out


def read_map_arg(path: str | None, conflicting: object = None, flag: str = "") -> AirspaceMap | None:
    """The map a command's ``--map`` names, or ``None`` without one.

    ``MapError`` (one line per problem) for a file that cannot be used; ``InputError`` when
    ``flag`` (which the map replaces) is given too (``conflicting`` not ``None``).
    """
    if path is None:
        return None
    if conflicting is not None:
        raise InputError(f"{flag} and --map: the map gives the airspace; give one of them")
    return read_map(path)
