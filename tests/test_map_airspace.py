"""A map's airspace: fixed zones where the file puts them, UAVs between vertiports, departures
spaced, per-zone radii in every rule, a rectangular airspace, and the commands that fly it."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuam.airspace import AirspaceEnv
from jaxuam.airspace.departures import release
from jaxuam.airspace.state import ABSENT, ENTERED_PPZ, EXITED, FLYING, TIMED_OUT, WAITING
from jaxuam.config import LOS_SEPARATION_M
from jaxuam.control import make_controller
from jaxuam.evaluation.trajectory import record_episode
from jaxuam.maps import read_map
from jaxuam.maps.stage import map_stage

ROUND_TRIP_TOL_M = 1e-3
"""Metres a map entity may move between the file (local metres) and the airspace (float32)."""


def _point(kind, x, y, **props):
    return {"type": "Feature", "geometry": {"type": "Point", "coordinates": [x, y]},
            "properties": {"kind": kind, **props}}


def _map(*features, w=20_000, h=10_000):
    ring = [[0, 0], [w, 0], [w, h], [0, h], [0, 0]]
    boundary = {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [ring]},
                "properties": {"kind": "boundary"}}
    return {"type": "FeatureCollection", "crs": "local-metres", "features": [boundary, *features]}


TOWN = _map(
    _point("vertiport", 2_000, 2_000, weight=1), _point("vertiport", 18_000, 8_000, weight=1),
    _point("vertiport", 2_000, 8_000, weight=6),
    _point("ppz", 10_000, 5_000, radius_m=2_000),
    _point("obstacle", 6_000, 3_000, radius_m=120), _point("obstacle", 14_000, 7_000),
    {"type": "Feature", "geometry": {"type": "LineString", "coordinates": [[6_000, 8_000],
                                                                             [7_000, 8_000]]},
     "properties": {"kind": "dynamic", "speed_mps": 25.0}},
)
"""A 20 km x 10 km town: three vertiports (the third six times as busy), a 2 km PPZ between
them, a 120 m obstacle and a default one, one dynamic obstacle."""


@pytest.fixture(scope="module")
def town(tmp_path_factory):
    path = tmp_path_factory.mktemp("town") / "town.geojson"
    path.write_text(json.dumps(TOWN))
    return str(path), read_map(path)


def _reset(m, n, key=0, **kw):
    limits, params = map_stage(m, n, **kw)
    return limits, params, jax.jit(AirspaceEnv(limits).reset)(jax.random.PRNGKey(key), params)[1]


def test_a_map_round_trips_into_the_airspace(town):
    _, m = town
    limits, params, st = _reset(m, 6, extra=(2, 0, 0))
    assert limits.extent_m == (20_000, 10_000) and limits.max_static == 4
    np.testing.assert_allclose(st.ppz_pos[:1], m.ppz, atol=ROUND_TRIP_TOL_M)
    np.testing.assert_allclose(st.ppz_radius_m[:1], [2_000])
    np.testing.assert_allclose(st.static_pos[:2], m.static, atol=ROUND_TRIP_TOL_M)
    np.testing.assert_allclose(st.static_radius_m, [120, 50, 50, 50])  # 2 drawn at the default
    assert bool(np.all(st.static_active[:2])) and int(np.sum(st.static_active)) == 4
    ends = np.stack([st.dyn_center - st.dyn_half_path[:, None] * st.dyn_axis,
                     st.dyn_center + st.dyn_half_path[:, None] * st.dyn_axis], axis=1)[0]
    np.testing.assert_allclose(sorted(ends.tolist()), [[6_000, 8_000], [7_000, 8_000]],
                               atol=ROUND_TRIP_TOL_M)
    assert float(st.dyn_speed[0]) == 25.0
    assert int(params.physics.max_steps) == 800  # twice 16.5 km at 70 m/s is less than 800 s


def test_uavs_fly_between_two_different_vertiports_drawn_by_weight(town):
    _, m = town
    limits, params = map_stage(m, 64)
    states = jax.jit(jax.vmap(lambda k: AirspaceEnv(limits).reset(k, params)[1]))(
        jax.random.split(jax.random.PRNGKey(1), 50))
    ports = np.asarray(m.vertiports, np.float32)
    o = np.argmin(np.linalg.norm(np.asarray(states.origin)[..., None, :] - ports, axis=-1), -1)
    d = np.argmin(np.linalg.norm(np.asarray(states.dest)[..., None, :] - ports, axis=-1), -1)
    np.testing.assert_allclose(np.asarray(states.origin), ports[o], atol=ROUND_TRIP_TOL_M)
    assert not np.any(o == d)
    share = np.bincount(o.ravel(), minlength=3) / o.size
    np.testing.assert_allclose(share, [1 / 8, 1 / 8, 6 / 8], atol=0.02)


def test_one_uav_per_vertiport_leaves_at_once_the_rest_wait(town):
    _, m = town
    _, _, st = _reset(m, 12)
    status = np.asarray(st.status)
    origins = {tuple(p) for p in np.asarray(st.origin).round(3).tolist()}
    assert int(np.sum(status == FLYING)) == len(origins)
    assert int(np.sum(status == WAITING)) == 12 - len(origins)


def test_a_waiting_uav_leaves_only_once_its_vertiport_is_clear(town):
    _, m = town
    _, _, st = _reset(m, 12)
    port = np.asarray(st.origin)[int(np.flatnonzero(np.asarray(st.status) == WAITING)[0])]
    same = np.flatnonzero(np.all(np.asarray(st.origin) == port, axis=1))
    first, second = same[0], same[1]
    for gap_m, leaves in ((LOS_SEPARATION_M - 1.0, False), (LOS_SEPARATION_M + 1.0, True)):
        moved = st.replace(pos=st.pos.at[first].set(jnp.asarray(port) + jnp.array([gap_m, 0.0])))
        assert (int(release(moved).status[second]) == FLYING) == leaves
        assert all(int(release(moved).status[k]) == WAITING for k in same[2:])  # one at a time


def test_every_departure_keeps_the_separation_from_the_last(town):
    _, m = town
    limits, params = map_stage(m, 16)
    controller, _ = make_controller("straight")
    traj = record_episode(limits, params, controller, jax.random.PRNGKey(5))
    status, pos = traj["status"], traj["pos"]
    left = (status[1:] == FLYING) & (status[:-1] == WAITING)  # (T, U): departed at t + 1
    assert left.sum() >= 16 - 3
    for t, i in zip(*np.nonzero(left), strict=True):
        others = status[t + 1] == FLYING
        others[i] = False
        gaps = np.linalg.norm(pos[t + 1][others] - traj["origin"][i], axis=-1)
        assert np.all(gaps >= LOS_SEPARATION_M)


def test_waiting_uavs_are_no_obstacles_and_time_out_unflown(town):
    _, m = town
    limits, params, st = _reset(m, 12)
    env = AirspaceEnv(limits)
    waiting = np.asarray(st.status) == WAITING
    port = np.asarray(st.origin)[np.argmax(waiting)]
    # A flying UAV passes right over the waiting ones: no collision, they are on the ground.
    st = st.replace(pos=st.pos.at[0].set(jnp.asarray(port) - jnp.array([30.0, 0.0])),
                    vel=st.vel.at[0].set(jnp.array([60.0, 0.0])), status=st.status.at[0].set(FLYING))
    _, after, *_ = env.step(jax.random.PRNGKey(0), st, jnp.zeros((12, 2)), params)
    assert int(after.status[0]) == FLYING
    end = st.replace(time=params.physics.max_steps - 1)
    _, after, *_ = env.step(jax.random.PRNGKey(0), end, jnp.zeros((12, 2)), params)
    assert np.all(np.asarray(after.status)[waiting] == TIMED_OUT)


def test_a_zones_own_radius_decides_its_entry_and_how_it_is_sensed(town):
    _, m = town
    limits, params, st = _reset(m, 1)
    env = AirspaceEnv(limits)
    at = jnp.array([[10_000.0 - 1_900.0, 5_000.0]])  # 1.9 km from the 2 km PPZ's centre
    inside = st.replace(pos=at - jnp.array([[60.0, 0.0]]), vel=jnp.array([[60.0, 0.0]]),
                        status=jnp.array([FLYING]))
    _, after, *_ = env.step(jax.random.PRNGKey(0), inside, jnp.zeros((1, 2)), params)
    assert int(after.status[0]) == ENTERED_PPZ  # a 1 km zone (the model's) would not be entered
    # Sensed as a zone of the model's radius (1 km) whose edge is as near: 1 km nearer.
    far = st.replace(pos=jnp.array([[10_000.0 - 3_000.0, 5_000.0]]), status=jnp.array([FLYING]))
    model = far.replace(ppz_pos=far.ppz_pos.at[0].set(jnp.array([9_000.0, 5_000.0])),
                        ppz_radius_m=far.ppz_radius_m.at[0].set(params.physics.ppz_safety_m))
    for layout in ("paper", "radar"):
        lim = limits.__class__(**{**vars(limits), "obs_layout": layout})
        a, b = (np.asarray(AirspaceEnv(lim).observe(s, params)) for s in (far, model))
        np.testing.assert_allclose(a, b, atol=1e-5)


def test_the_airspace_is_the_maps_rectangle(town):
    _, m = town
    limits, params, st = _reset(m, 1)
    env = AirspaceEnv(limits)

    def status_after(pos, vel):
        s = st.replace(pos=jnp.array([pos]), vel=jnp.array([vel]), status=jnp.array([FLYING]))
        return int(env.step(jax.random.PRNGKey(0), s, jnp.zeros((1, 2)), params)[1].status[0])

    assert status_after([19_950.0, 1_000.0], [-1.0, 0.0]) == FLYING  # east of 10 km: inside
    assert status_after([15_000.0, 9_980.0], [0.0, 60.0]) == EXITED  # north of 10 km: out


def test_the_planner_goes_round_a_large_zone_of_the_map(town):
    _, m = town
    limits, params = map_stage(m, 8)
    controller, _ = make_controller("planner")
    traj = record_episode(limits, params, controller, jax.random.PRNGKey(2))
    final = traj["status"][-1]
    assert not np.any(final == ENTERED_PPZ) and np.sum(final != ABSENT) == 8
    gap = np.linalg.norm(traj["pos"] - np.asarray(m.ppz[0]), axis=-1)
    assert gap[traj["status"] == FLYING].min() > 2_000.0


MAP_SWEEP_ARGS = ["--n", "1,5", "--static", "0,3", "--dynamic", "0,1", "--flights", "10",
                  "--controllers", "straight,mvp_radar", "--no-figures", "--no-progress", "--seed",
                  "7"]
"""``sweep_capacity.py`` flags (beside ``--map``) of the map sweep run end to end."""


def _map_sweep(path: str, out, devices: int) -> list[dict]:
    """``sweep_capacity.py --map path MAP_SWEEP_ARGS`` on ``devices`` devices: its cells."""
    import subprocess
    import sys

    from conftest import ROOT, read_cells, subprocess_env

    proc = subprocess.run([sys.executable, str(ROOT / "sweep_capacity.py"), "--map", path,
                           *MAP_SWEEP_ARGS, "--out", str(out)],
                          env=subprocess_env(devices, shard_equal=True), capture_output=True,
                          text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert f"on {devices} device(s)" in proc.stdout
    return read_cells(out)


@pytest.fixture(scope="module")
def map_sweep_one_device(town, tmp_path_factory):
    """(folder, cells) of the map sweep on one device, compiled as a sweep compared across
    devices is."""
    out = tmp_path_factory.mktemp("map_sweep") / "d1"
    return out, _map_sweep(town[0], out, 1)


def test_a_map_sweep_counts_the_maps_entities_and_replays_a_cell(town, map_sweep_one_device,
                                                                  tmp_path):
    path, _ = town
    out, cells = map_sweep_one_device
    assert len(cells) == 2 * 2 * 2  # 2 loads x 2 densities x 2 controllers
    assert {int(r["episodes"]) for r in cells} == {20}  # ceil(10 / N), at least 20 airspaces
    for r in cells:  # the map's 2 obstacles, 1 PPZ and 1 dynamic one, and those drawn on top
        assert float(r["placed_static"]) == int(r["n_static"]) and int(r["n_static"]) in (2, 5)
        assert float(r["placed_ppz"]) == int(r["n_ppz"]) == 1
        assert float(r["placed_dynamic"]) == int(r["n_dynamic"])
    assert {r["density"] for r in cells} == {"2s1d1p", "5s2d1p"}  # the map's entities counted
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["spec"]["map"] == path and summary["spec"]["height_m"] == 10_000
    import hashlib  # the result names the map's bytes, and its projection error (metres: none)
    from pathlib import Path

    assert summary["spec"]["map_sha256"] == hashlib.sha256(Path(path).read_bytes()).hexdigest()
    assert summary["spec"]["map_projection_error_m"] == 0.0
    assert summary["spec"]["density_labels"] == ["2s1d1p", "5s2d1p"]
    # A cell of that sweep replays from its folder (the map, seed and placement read back).
    from PIL import Image

    from jaxuam import replay

    gif = tmp_path / "cell.gif"
    assert replay.main(["--sweep", str(out), "--n", "5", "--density", "5s2d1p",
                        "--episode", "2", "--controllers", "straight", "--out", str(gif),
                        "--every", "25", "--width-px", "200"]) == 0
    with Image.open(gif) as img:
        assert img.n_frames > 2


@pytest.mark.slow
def test_a_map_sweep_gives_the_same_cells_on_one_and_two_devices(town, map_sweep_one_device,
                                                                 tmp_path):
    assert _map_sweep(town[0], tmp_path / "d2", 2) == map_sweep_one_device[1]


def test_a_map_trains_as_a_stage_and_a_saved_run_finds_it_again(town):
    from jaxuam.airspace.stages import STAGE_REGISTRY, make_stage
    from jaxuam.training import cli as train_cli
    from jaxuam.training.config import TrainConfig

    path, m = town
    args = train_cli.parser().parse_args(["--map", path, "--uavs", "4", "--steps", "500"])
    try:
        train_cli.check_args(args)
        config = train_cli.config_from_args(args, args.stage)
        assert config.stage == "map-town-4" and config.map_path == path
        limits, params = make_stage(config.stage)
        assert limits.scene == m.scene() and limits.extent_m == (20_000, 10_000)
        assert int(params.scenario.n_uavs) == 4
        del STAGE_REGISTRY[config.stage]  # a fresh process: the saved config registers it again
        assert TrainConfig.from_json(config.to_json()) == config and config.stage in STAGE_REGISTRY
    finally:  # the built-in registry stays as other tests (of this worker) expect it
        STAGE_REGISTRY.pop("map-town-4", None)


def _map_run(tmp_path, path: str, uavs: int):
    """A run folder as the trainer starts it on ``path`` (its config.json only), and its config."""
    from jaxuam.training import cli as train_cli

    args = train_cli.parser().parse_args(["--map", path, "--uavs", str(uavs)])
    train_cli.check_args(args)
    config = train_cli.config_from_args(args, args.stage)
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"train": config.to_json()}))
    return run, config


def test_a_map_run_records_its_map_and_resume_refuses_an_edited_one(town, tmp_path, capsys):
    import hashlib

    from jaxuam.airspace.stages import STAGE_REGISTRY
    from jaxuam.training import cli as train_cli

    src, _ = town
    path = tmp_path / "town.geojson"  # a copy this test may edit
    path.write_text(Path(src).read_text())
    try:
        run, config = _map_run(tmp_path, str(path), 4)
        assert config.map_sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
        assert config.map_projection_error_m == 0.0  # local metres
        moved = json.loads(path.read_text())
        moved["features"][1]["geometry"]["coordinates"] = [5_000, 2_000]  # a vertiport moved 3 km
        path.write_text(json.dumps(moved))
        STAGE_REGISTRY.pop(config.stage, None)  # as in a fresh process
        assert train_cli.main(["--resume", str(run)]) == 2
        err = capsys.readouterr().err
        assert "the file has changed since" in err and config.map_sha256[:12] in err
        assert len(err.strip().splitlines()) == 1
    finally:
        STAGE_REGISTRY.pop("map-town-4", None)


def test_evaluating_a_map_run_flies_its_own_uav_count_unless_told(town, tmp_path):
    from jaxuam.airspace.stages import STAGE_REGISTRY
    from jaxuam.training import cli as train_cli

    path, _ = town
    try:
        run, _ = _map_run(tmp_path, path, 5)
        args = train_cli.parser().parse_args(["--evaluate", str(run), "--map", path])
        train_cli.check_args(args)
        assert args.uavs == 5 and args.stage == "map-town-5"
        args = train_cli.parser().parse_args(["--evaluate", str(run), "--map", path, "--uavs", "3"])
        train_cli.check_args(args)
        assert args.uavs == 3 and args.stage == "map-town-3"
    finally:
        for n in (3, 5):
            STAGE_REGISTRY.pop(f"map-town-{n}", None)
