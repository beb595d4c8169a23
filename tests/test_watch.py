"""Watching flights: the renderer's pixels, the gymnasium render modes, the replay command, and
the map commands' refusals (one line, exit 2, before anything compiles)."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ROOT
from PIL import Image

from jaxuam import replay
from jaxuam.airspace import AirspaceEnv
from jaxuam.airspace.state import ABSENT, FLYING
from jaxuam.maps import read_map
from jaxuam.maps.stage import map_stage
from jaxuam.render import COLOURS, frame_of_state, render_rgb
from jaxuam.sweep import cli as sweep_cli
from jaxuam.sweep import spec as sweep_spec
from jaxuam.training import cli as train_cli

SQUARE = {"type": "FeatureCollection", "crs": "local-metres", "features": [
    {"type": "Feature", "properties": {"kind": "boundary"}, "geometry": {
        "type": "Polygon", "coordinates": [[[0, 0], [4_000, 0], [4_000, 2_000], [0, 2_000],
                                            [0, 0]]]}},
    *({"type": "Feature", "properties": {"kind": "vertiport"},
       "geometry": {"type": "Point", "coordinates": c}} for c in ([300, 300], [3_700, 1_700])),
    {"type": "Feature", "properties": {"kind": "ppz", "radius_m": 300},
     "geometry": {"type": "Point", "coordinates": [1_000, 1_500]}},
    {"type": "Feature", "properties": {"kind": "obstacle", "radius_m": 150},
     "geometry": {"type": "Point", "coordinates": [3_000, 500]}},
]}
"""A 4 km x 2 km map: two vertiports, a 300 m PPZ, a 150 m obstacle."""


@pytest.fixture(scope="module")
def square(tmp_path_factory):
    path = tmp_path_factory.mktemp("square") / "square.geojson"
    path.write_text(json.dumps(SQUARE))
    return str(path)


def _pixel(img: np.ndarray, x_m: float, y_m: float, extent=(4_000, 2_000)) -> np.ndarray:
    h, w = img.shape[:2]
    return img[int((1 - y_m / extent[1]) * h), int(x_m / extent[0] * w)].astype(int)


def _hex(name: str) -> np.ndarray:
    c = COLOURS[name].lstrip("#")
    return np.array([int(c[i:i + 2], 16) for i in (0, 2, 4)])


def test_a_frame_draws_each_entity_where_the_state_has_it(square):
    limits, params = map_stage(read_map(square), 3)
    _, st = AirspaceEnv(limits).reset(jax.random.PRNGKey(0), params)
    st = st.replace(pos=jnp.array([[2_000.0, 1_000.0], [600.0, 400.0], [700.0, 400.0]]),
                    status=jnp.array([FLYING, FLYING, FLYING]))  # UAVs 1 and 2: 100 m apart
    img = render_rgb(frame_of_state(st, limits, 1.0), width_px=800)
    assert img.shape == (400, 800, 3) and img.dtype == np.uint8
    assert np.all(_pixel(img, 2_600, 1_000) == 255)  # empty sky is the background
    ppz = _pixel(img, 1_000, 1_500)  # a translucent red disc: red stays, green and blue drop
    assert ppz[0] > 230 and ppz[1] < 210 and ppz[2] < 210
    assert np.abs(_pixel(img, 3_000, 500) - _hex("static")).max() < 30
    assert np.abs(_pixel(img, 2_000, 1_000) - _hex("uav")).max() < 30
    assert np.abs(_pixel(img, 600, 400) - _hex("los")).max() < 30  # in a loss of separation
    st = st.replace(status=jnp.array([FLYING, ABSENT, ABSENT]))
    img = render_rgb(frame_of_state(st, limits, 1.0), width_px=800)
    assert np.all(_pixel(img, 600, 400) == 255)  # an absent UAV is not drawn


def test_check_env_passes_with_a_render_mode_and_frames_are_collected():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env
    from gymnasium.wrappers import RenderCollection

    import jaxuam.gym_env  # noqa: F401  (registers the id)

    env = gym.make("jaxuam/Airspace-v0", stage="ppz", render_mode="rgb_array")
    check_env(env.unwrapped)
    collected = RenderCollection(env)
    collected.reset(seed=3)
    for _ in range(3):
        collected.step(collected.action_space.sample())
    frames = collected.render()
    assert len(frames) == 4 and {f.shape for f in frames} == {(400, 400, 3)}
    assert not np.array_equal(frames[0], frames[-1])  # the UAV moved
    plain = gym.make("jaxuam/Airspace-v0", stage="free")
    plain.reset(seed=0)
    assert plain.render() is None
    with pytest.warns(UserWarning, match="render_mode"), pytest.raises(ValueError, match="rgb_array"):
        gym.make("jaxuam/Airspace-v0", stage="free", render_mode="ansi")


def test_record_video_writes_a_video(tmp_path):
    pytest.importorskip("moviepy")  # RecordVideo's own dependency (not in the pinned test set)
    import gymnasium as gym
    from gymnasium.wrappers import RecordVideo

    import jaxuam.gym_env  # noqa: F401

    env = RecordVideo(gym.make("jaxuam/Airspace-v0", stage="free", render_mode="rgb_array"),
                      str(tmp_path / "videos"), episode_trigger=lambda e: True)
    env.reset(seed=0)
    for _ in range(5):
        env.step(env.action_space.sample())
    env.close()
    assert list((tmp_path / "videos").glob("*.mp4"))


def test_replay_writes_an_animation_and_the_tracks(square, tmp_path, capsys):
    out = tmp_path / "flight.gif"
    code = replay.main(["--map", square, "--n", "3", "--controllers", "straight,planner",
                        "--out", str(out), "--every", "20", "--width-px", "200"])
    assert code == 0, capsys.readouterr().err
    with Image.open(out) as gif:
        assert gif.n_frames > 3 and gif.size[0] >= 400  # two panels of 200 px
    assert (tmp_path / "flight_tracks.png").stat().st_size > 10_000
    text = capsys.readouterr().out
    assert "straight: arrived" in text and "planner: arrived" in text


@pytest.mark.parametrize("argv, message", [
    (["--out", "x.avi"], "write a .gif or .mp4"),
    (["--density", "lots"], "--density: cannot read"),
    (["--density", "0s0d0p"], "--density 0s0d0p: the map holds 1s0d1p of its own"),
    (["--sweep", "/nonexistent"], "no finished sweep"),
    (["--area", "3x5"], "--area and --map"),
])
def test_replay_refuses_bad_input_in_one_line(square, tmp_path, capsys, argv, message):
    argv = ["--map", square, *argv] if "--sweep" not in argv else argv
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "a.gif")]
    assert replay.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_a_density_on_a_map_counts_the_maps_own_entities_as_the_sweep_labels_them():
    own = (1, 0, 1)  # SQUARE's obstacle and PPZ
    assert replay.parse_density("1s0d1p", own) == sweep_spec.Density(0, 0, 0)
    assert replay.parse_density("4s2d1p", own) == sweep_spec.Density(3, 2, 0)
    assert replay.parse_density(None, own) == sweep_spec.Density(0, 0, 0)
    assert replay.parse_density("15s2d0p") == sweep_spec.Density(15, 2, 0)  # no map


def test_bad_maps_exit_2_before_compiling_in_both_commands(tmp_path, capsys):
    bad = tmp_path / "bad.geojson"
    bad.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"kind": "vertiport"},
         "geometry": {"type": "Point", "coordinates": [1, 2]}},
        {"type": "Feature", "properties": {"kind": "ppz"},
         "geometry": {"type": "Point", "coordinates": [1, 2]}}]}))
    for main, argv in ((sweep_cli.main, ["--out", str(tmp_path / "s")]),
                       (train_cli.main, ["--out", str(tmp_path / "t")])):
        assert main(["--map", str(bad), *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 2  # one line per problem: no radius, only one vertiport
        assert "radius_m" in err[0] and "at least two vertiports" in err[1]
        assert not (tmp_path / "s").exists() and not (tmp_path / "t").exists()


def test_a_map_replaces_area_and_stage_flags(square, tmp_path, capsys):
    assert sweep_cli.main(["--map", square, "--area", "10x10", "--out", str(tmp_path)]) == 2
    assert "--area and --map" in capsys.readouterr().err
    assert train_cli.main(["--map", square, "--stage", "ppz", "--out", str(tmp_path)]) == 2
    assert "--stage and --map" in capsys.readouterr().err


def test_the_example_city_map_reads_and_lasts_as_its_trips_need():
    m = read_map(ROOT / "examples" / "city.geojson")
    assert len(m.vertiports) == 12 and 40_000 < m.width_m < 50_000 and m.projection_error_m < 1.0
    _, params = map_stage(m, 40)
    assert int(params.physics.max_steps) == 1086  # twice its longest trip (38 km) at 70 m/s


def test_an_mp4_without_ffmpeg_is_refused_in_one_line(square, tmp_path, capsys, monkeypatch):
    from matplotlib import animation

    monkeypatch.setattr(replay, "use_bundled_ffmpeg", lambda: None)
    monkeypatch.setattr(animation.writers, "is_available", lambda name: False)
    assert replay.main(["--map", square, "--out", str(tmp_path / "a.mp4")]) == 2
    err = capsys.readouterr().err
    assert "needs ffmpeg" in err and len(err.strip().splitlines()) == 1


def test_replay_refuses_an_unreadable_area_in_one_line(tmp_path, capsys):
    assert replay.main(["--area", "3x5", "--out", str(tmp_path / "a.gif")]) == 2
    err = capsys.readouterr().err
    assert "only square airspaces" in err and len(err.strip().splitlines()) == 1


def test_a_density_that_cannot_fit_a_map_is_refused_before_placement_is_measured(
        tmp_path, capsys, monkeypatch):
    from jaxuam.runtime import sizing

    # The zones of 100,000 obstacles cover the city many times over: refused by their share,
    # before the placement measurement (which would allocate 108 GB) runs.
    city = str(ROOT / "examples" / "city.geojson")
    assert sweep_cli.main(["--map", city, "--static", "100000", "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "density 100000s0d0p cannot be placed" in err[0], err
    # On a 200 km x 200 km map they pass that share; the measurement's memory is checked first.
    side = 200_000
    big = tmp_path / "big.geojson"
    big.write_text(json.dumps({**SQUARE, "features": [
        {**SQUARE["features"][0], "geometry": {"type": "Polygon", "coordinates": [
            [[0, 0], [side, 0], [side, side], [0, side], [0, 0]]]}},
        *SQUARE["features"][1:3]]}))
    monkeypatch.setattr(sizing, "available_memory_bytes", lambda: 16 * 2**30)
    assert sweep_cli.main(["--map", str(big), "--static", "100000", "--n", "1,2",
                           "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "can be placed (256 resets) needs at least 90.8 GiB" in err[0], err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def _replay_refuses(argv: list[str], capsys) -> str:
    assert replay.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("python -m jaxuam.replay: error: "), err
    return err[0]


SWEEP_SPEC = {"ns": [1, 2, 5], "densities": [{"static": 0, "dynamic": 0, "ppz": 0}],
              "controllers": ["straight"], "episodes": 2, "flights": None, "min_episodes": 20,
              "episodes_per_n": {"1": 2, "2": 2, "5": 2}, "area_m": 10_000.0, "height_m": None,
              "map": None, "seed": 3, "placement": "uniform"}
"""The ``spec`` of a finished sweep's ``sweep.json`` (as ``sweep.cli.summary`` writes it)."""


@pytest.mark.parametrize("saved, message", [
    ([], "does not record a sweep's spec (no 'spec' object)"),
    ({"spec": {k: v for k, v in SWEEP_SPEC.items() if k != "seed"}}, "(no 'seed')"),
    ({"spec": {**SWEEP_SPEC, "ns": "1..2"}}, "('ns' is '1..2')"),
])
def test_replay_of_a_sweep_whose_record_is_malformed_is_one_line(tmp_path, capsys, saved, message):
    (tmp_path / "sweep.json").write_text(json.dumps(saved))
    line = _replay_refuses(["--sweep", str(tmp_path), "--controllers", "straight", "--n", "1",
                            "--out", str(tmp_path / "a.gif")], capsys)
    assert message in line


@pytest.mark.parametrize("argv, message", [
    (["--n", "7"], "--n 7: the sweep {run} flew N = 1..2, 5"),
    (["--density", "1s0d0p"], "--density 1s0d0p: the sweep {run} flew 0s0d0p"),
    (["--episode", "2"], "--episode 2: the sweep {run} flew episodes 0..1 of N = 1"),
    (["--controllers", "straight,mvp"], "--controllers mvp: the sweep {run} flew straight"),
    (["--area", "10x10"], "--area and --sweep: the sweep gives the airspace (10 km x 10 km)"),
    (["--map", "x.geojson"], "--map and --sweep: the sweep gives the airspace"),
    (["--seed", "4"], "--seed 4: the sweep {run} flew seed 3"),
    (["--placement", "trip"], "--placement trip: the sweep {run} flew placement uniform"),
])
def test_replay_of_a_sweep_flies_only_what_the_sweep_flew(tmp_path, capsys, argv, message):
    (tmp_path / "sweep.json").write_text(json.dumps({"spec": SWEEP_SPEC}))
    base = {"--n": "1", "--controllers": "straight", "--out": str(tmp_path / "a.gif")}
    base.update(dict(zip(argv[::2], argv[1::2], strict=True)))
    line = _replay_refuses(["--sweep", str(tmp_path), *(x for kv in base.items() for x in kv)],
                           capsys)
    assert message.format(run=tmp_path) in line


def test_replay_checks_where_it_writes_before_flying(square, tmp_path, capsys):
    folder = tmp_path / "taken.gif"
    folder.mkdir()
    line = _replay_refuses(["--map", square, "--out", str(folder)], capsys)
    assert line.endswith(f"--out {folder}: {folder} is a folder")
    assert list(folder.iterdir()) == [] and len(list(tmp_path.iterdir())) == 1
    if Path("/proc/self").is_dir():  # a folder nobody can write in, root included
        assert "cannot write in /proc" in _replay_refuses(["--map", square, "--out",
                                                          "/proc/a.gif"], capsys)


def test_replay_sizes_are_refused_before_flying(square, tmp_path, capsys, monkeypatch):
    from jaxuam.runtime import sizing

    out = ["--out", str(tmp_path / "a.gif")]
    assert "--width-px must be in [100, 4000], got 100000" in _replay_refuses(
        ["--map", square, "--width-px", "100000", *out], capsys)
    monkeypatch.setattr(sizing, "available_memory_bytes", lambda: 16 * 2**30)
    assert "this replay needs about" in _replay_refuses(["--map", square, "--n", "100000", *out],
                                                        capsys)
    # Every frame of a .gif is held until the end: 1,087 frames of two 4,000 px panels.
    city = str(ROOT / "examples" / "city.geojson")
    assert "this replay needs about" in _replay_refuses(
        ["--map", city, "--every", "1", "--width-px", "4000", *out], capsys)
    assert list(tmp_path.iterdir()) == []


def test_replay_of_a_sweep_flies_its_vertiports_as_the_sweep_did(tmp_path, capsys):
    city = str(ROOT / "examples" / "city.geojson")
    sequenced = {**SWEEP_SPEC, "map": city, "vertiports": "sequenced"}  # the map's zones only
    (tmp_path / "sweep.json").write_text(json.dumps({"spec": sequenced}))
    argv = ["--sweep", str(tmp_path), "--n", "1", "--controllers", "straight", "--density",
            "180s6d5p"]
    spec, _ = replay.spec_of(replay.parser().parse_args(argv))
    assert spec.scene.sequenced
    line = _replay_refuses([*argv, "--vertiports", "free", "--out", str(tmp_path / "a.gif")],
                           capsys)
    assert "--vertiports free: the sweep" in line and "flew vertiports sequenced" in line
    (tmp_path / "sweep.json").write_text(json.dumps({"spec": {**sequenced, "vertiports": None}}))
    spec, _ = replay.spec_of(replay.parser().parse_args(argv))
    assert not spec.scene.sequenced  # recorded before vertiports were, or free: free pads
    assert not replay.spec_of(replay.parser().parse_args(
        ["--map", city, "--density", "180s6d5p"]))[0].scene.sequenced
    assert replay.spec_of(replay.parser().parse_args(
        ["--map", city, "--density", "180s6d5p", "--vertiports", "sequenced"]))[0].scene.sequenced
