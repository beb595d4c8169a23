"""Map files: GeoJSON read into metres (both coordinate kinds) and every malformed case refused."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from jaxuam.maps import MapError, read_map
from jaxuam.maps.geojson import MAX_PPZ
from jaxuam.maps.projection import ellipsoid_distance_m, local_projection


def _point(kind: str, x: float, y: float, **props) -> dict:
    return {"type": "Feature", "geometry": {"type": "Point", "coordinates": [x, y]},
            "properties": {"kind": kind, **props}}


def _boundary(w: float, s: float, e: float, n: float) -> dict:
    ring = [[w, s], [e, s], [e, n], [w, n], [w, s]]
    return {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [ring]},
            "properties": {"kind": "boundary"}}


def _dynamic(a, b, speed=30.0) -> dict:
    return {"type": "Feature", "geometry": {"type": "LineString", "coordinates": [a, b]},
            "properties": {"kind": "dynamic", "speed_mps": speed}}


def _metres_map(*features) -> dict:
    return {"type": "FeatureCollection", "crs": "local-metres",
            "features": [_boundary(0, 0, 20_000, 10_000), *features]}


def _write(tmp_path, data) -> str:
    path = tmp_path / "map.geojson"
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return str(path)


GOOD = _metres_map(
    _point("vertiport", 1_000, 1_000, name="north", weight=3),
    _point("vertiport", 19_000, 9_000),
    _point("ppz", 10_000, 5_000, radius_m=1_500),
    _point("obstacle", 5_000, 5_000, radius_m=80),
    _point("obstacle", 6_000, 5_000),
    _dynamic([12_000, 2_000], [13_000, 2_000], 25.0),
)


def test_a_map_in_metres_reads_back_where_it_was_drawn(tmp_path):
    m = read_map(_write(tmp_path, GOOD))
    assert (m.width_m, m.height_m) == (20_000, 10_000) and m.projection_error_m == 0.0
    np.testing.assert_array_equal(m.vertiports, [[1_000, 1_000], [19_000, 9_000]])
    assert m.vertiport_names == ("north", "V1")
    np.testing.assert_allclose(m.weights, [0.75, 0.25])
    np.testing.assert_array_equal(m.ppz, [[10_000, 5_000]])
    np.testing.assert_array_equal(m.ppz_radius_m, [1_500])
    np.testing.assert_array_equal(m.static_radius_m, [80, 50])  # 50 m: the model's default
    np.testing.assert_array_equal(m.dyn_a, [[12_000, 2_000]])
    np.testing.assert_array_equal(m.dyn_speed_mps, [25.0])


def test_a_map_in_degrees_keeps_its_distances(tmp_path):
    west, south, east, north = 8.0, 49.9, 8.63, 50.12  # about 45 km x 24 km
    a, b = (8.05, 49.95), (8.6, 50.1)
    data = {"type": "FeatureCollection", "features": [
        _boundary(west, south, east, north), _point("vertiport", *a), _point("vertiport", *b)]}
    m = read_map(_write(tmp_path, data))
    assert 44_000 < m.width_m < 46_000 and 24_000 < m.height_m < 25_000
    assert 0.0 < m.projection_error_m < 2.0
    flown = float(np.linalg.norm(m.vertiports[1] - m.vertiports[0]))
    assert flown == pytest.approx(ellipsoid_distance_m(a, b), abs=m.projection_error_m + 1.0)
    assert np.all((m.vertiports >= 0) & (m.vertiports <= [m.width_m, m.height_m]))


def test_the_plate_carree_error_is_what_the_projection_avoids():
    # About a 45 km x 25 km box at 50 degrees north, the error stays under a metre.
    proj = local_projection((8.0, 49.89, 8.63, 50.11), metres=False)
    assert proj.error_m < 1.0
    big = local_projection((8.0, 49.1, 10.8, 50.9), metres=False)  # about 200 km
    assert 10.0 < big.error_m < 100.0
    assert math.isclose(local_projection((0, 0, 10, 5), metres=True).width_m, 10)


@pytest.mark.parametrize("data, message", [
    ("{not json", "not JSON"),
    ({"type": "Feature"}, "FeatureCollection"),
    (_metres_map(_point("helipad", 1, 1), _point("vertiport", 2, 2), _point("vertiport", 3, 3)),
     "unknown kind 'helipad'"),
    (_metres_map(_point("ppz", 5_000, 5_000), _point("vertiport", 1, 1),
                 _point("vertiport", 9_000, 9_000)), "radius_m must be a positive number"),
    (_metres_map(_point("ppz", 5_000, 5_000, radius_m=1_000),
                 _point("vertiport", 5_500, 5_000, name="clinic"), _point("vertiport", 1, 1)),
     "(clinic): inside the PPZ feature 1"),
    (_metres_map(_point("vertiport", 1, 1)), "at least two vertiports, it has 1"),
    (_metres_map(_point("vertiport", 1, 1), _point("vertiport", 2, 2),
                 *[_point("ppz", 9_000, 9_000, radius_m=10)] * (MAX_PPZ + 1)),
     f"{MAX_PPZ + 1} ppz features, more than the {MAX_PPZ}"),
    (_metres_map(_point("vertiport", 1, 1), _point("vertiport", 25_000, 2)),
     "outside the airspace's bounds"),
    ({"type": "FeatureCollection", "crs": "local-metres", "features": [
        _boundary(0, 0, 300_000, 1_000), _point("vertiport", 1, 1), _point("vertiport", 2, 2)]},
     "each side must be positive and at most 200 km"),
    (_metres_map(_point("vertiport", 1, 1), _point("vertiport", 2, 2),
                 {**_dynamic([1, 1], [2, 2]), "geometry": {
                     "type": "LineString", "coordinates": [[1, 1], [2, 2], [3, 3]]}}),
     "LineString of two positions"),
    (_metres_map(_point("vertiport", 1, 1), _point("vertiport", 2, 2),
                 _dynamic([1, 1], [2, 2], speed=-3)), "speed_mps must be a positive number"),
    (_metres_map(_point("vertiport", "a", 1), _point("vertiport", 2, 2), _point("vertiport", 3, 3)),
     "a position is [x, y]"),
    (_metres_map(_point("vertiport", 1, 1), _point("vertiport", 2, 2),
                 _dynamic([1, 1], [2, 2], speed=1e308)), "speed_mps must be at most 340"),
    (_metres_map(_point("vertiport", 1, 1, weight=1e308), _point("vertiport", 2, 2, weight=1e308)),
     "weights sum to inf"),
    (_metres_map(_point("vertiport", 1, 1), _point("vertiport", 2, 2),
                 _point("obstacle", 5, 5, radius_m=1e308)), "radius_m must be at most 200,000"),
    ({"type": "FeatureCollection", "features": [
        _point("vertiport", 1e308, 50.0), _point("vertiport", 8.7, 50.1),
        _point("vertiport", 8.6, 50.0)]}, "feature 0: longitude 1e+308 is outside [-180, 180]"),
    ({"type": "FeatureCollection", "bbox": [8.5, 50.0, 1e308, 50.2], "features": [
        _point("vertiport", 8.6, 50.05), _point("vertiport", 8.7, 50.1)]},
     "bbox: longitude 1e+308 is outside [-180, 180]"),
    ({"type": "FeatureCollection", "features": [
        _point("vertiport", 500.0, 50.0), _point("vertiport", 500.1, 50.05)]},
     "feature 0: longitude 500 is outside [-180, 180]"),
    ({"type": "FeatureCollection", "features": [
        _point("vertiport", 8.6, 95.0), _point("vertiport", 8.7, 95.05)]},
     "feature 0: latitude 95 is outside [-90, 90]"),
    ({"type": "FeatureCollection", "features": [
        _boundary(8.6, 50.0, 8.7, 100.0), _point("vertiport", 8.6, 50.05),
        _point("vertiport", 8.7, 50.1)]}, "feature 0: latitude 100 is outside [-90, 90]"),
])
def test_a_malformed_map_is_refused_with_one_line_per_problem(tmp_path, data, message):
    with pytest.raises(MapError) as err:
        read_map(_write(tmp_path, data))
    assert message in str(err.value)
    assert all(line.startswith(str(tmp_path)) for line in err.value.problems)


def test_a_map_file_that_is_not_a_regular_file_or_too_large_is_refused_unread(tmp_path,
                                                                               monkeypatch):
    import jaxuam.maps.geojson as geojson

    for path in ("/dev/zero", str(tmp_path)):  # /dev/zero would be read for ever
        with pytest.raises(MapError, match="not a regular file"):
            read_map(path)
    monkeypatch.setattr(geojson, "MAX_MAP_BYTES", 100)
    with pytest.raises(MapError, match="larger than"):
        read_map(_write(tmp_path, GOOD))


def test_every_problem_of_a_map_is_listed(tmp_path):
    data = _metres_map(_point("helipad", 1, 1), _point("ppz", 5_000, 5_000))
    with pytest.raises(MapError) as err:
        read_map(_write(tmp_path, data))
    text = str(err.value)
    assert "unknown kind" in text and "radius_m" in text and "two vertiports" in text
    assert len(err.value.problems) == 3


_PADS = (_point("vertiport", 1_000, 1_000, name="north"), _point("vertiport", 19_000, 9_000))


@pytest.mark.parametrize("near, message", [
    (_point("obstacle", 1_000, 1_000), "(north): inside the obstacle feature 3"),
    (_point("obstacle", 1_150, 1_000), "(north): near the obstacle feature 3 (150 m from it, "
                                       "safety radius 50 m)"),
    (_point("ppz", 1_000, 2_100, radius_m=1_000), "(north): near the PPZ feature 3"),
    (_dynamic([900, 1_100], [2_000, 1_100]), "(north): near the dynamic obstacle's path "
                                             "feature 3 (100 m"),
    (_point("vertiport", 1_000, 1_000), "(north): 0 m from the vertiport feature 3"),
    (_point("vertiport", 1_100, 1_000), "(north): 100 m from the vertiport feature 3; "
                                        "vertiports must be at least 150 m apart"),
])
def test_a_vertiport_with_something_within_the_separation_is_refused(tmp_path, near, message):
    with pytest.raises(MapError) as err:
        read_map(_write(tmp_path, _metres_map(*_PADS, near)))
    assert message in str(err.value)
    assert len(err.value.problems) == 1  # one line per problem


def test_a_vertiport_clear_by_the_separation_is_accepted(tmp_path):
    clear = (_point("obstacle", 1_201, 1_000), _point("ppz", 1_000, 2_151, radius_m=1_000),
             _dynamic([900, 1_201], [2_000, 1_201]), _point("vertiport", 1_000, 849))
    assert len(read_map(_write(tmp_path, _metres_map(*_PADS, *clear))).vertiports) == 3


def test_every_crowded_vertiport_is_its_own_line_and_the_sweep_refuses_it(tmp_path, capsys):
    from jaxuam.sweep import cli as sweep_cli

    data = _metres_map(*_PADS, _point("obstacle", 19_000, 9_000), _point("vertiport", 1_000, 1_050))
    path = _write(tmp_path, data)
    assert sweep_cli.main(["--map", path, "--n", "1,2", "--out", str(tmp_path / "out")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and "(north): 50 m from the vertiport" in lines[0]
    assert "feature 2: inside the obstacle feature 3" in lines[1]
    assert not (tmp_path / "out").exists()
