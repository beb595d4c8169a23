"""Shared helpers for the simulator tests: hand-made airspaces and once-compiled env functions.

Compilation dominates the run time on CPU, so every jitted function lives in a module-level cache
keyed by the (hashable) static limits: each distinct ``EnvLimits`` is compiled once for the whole
session. Counts are data, so the stage presets ``free``, ``ppz``, ``dense`` and ``crossing`` all run
on the ``dense`` limits (``SHARED_LIMITS``) with their own params.

The helpers are plain functions; test modules import them with ``from conftest import ...``.

The tests compile with LLVM's optimisation level 0 and XLA CPU's loop emitters in place of its
newer MLIR fusion emitters (``TEST_XLA_FLAGS``, here and in every subprocess): XLA's own passes
(fusion, simplification) run as always, only the machine code is made differently and is less
optimised, and compiling, which dominates the suite, takes about half the time (the emitters alone
more than halve XLA's backend compile of a traffic rollout). Commands and benchmarks keep XLA's
defaults. Sharded and unsharded programs agree to the bit only with the fusion emitters (a sweep on
two devices or in two processes differs from one in the last bits of its float columns without
them), so the subprocesses that compare such runs keep them: the sweeps at level 0 only
(``SHARD_EQUAL_XLA_FLAGS``), the training runs with all of XLA's defaults (``xla_defaults``).
"""

from __future__ import annotations

import atexit
import csv
import dataclasses
import functools
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuam.airspace import ABSENT, FLYING, AirspaceEnv, AirspaceState
from jaxuam.airspace.stages import make_stage
from jaxuam.config import EnvLimits, EnvParams, Physics, as_float32
from jaxuam.runtime.compile_cache import CACHE_ENV

TEST_XLA_FLAGS = "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false"
"""XLA flags of the test session and its subprocesses (set here, before JAX starts a backend)."""

SHARD_EQUAL_XLA_FLAGS = "--xla_backend_optimization_level=0"
"""XLA flags of the sweep subprocesses whose cells are compared, bit for bit, with those of a sweep
on another number of devices or processes (``subprocess_env(shard_equal=True)``)."""

os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {TEST_XLA_FLAGS}".strip()
os.environ[CACHE_ENV] = "off"  # a command run in a test keeps out of the user's cache folder

G = 9.80665
MAX_ACCEL = 0.3 * G
MAX_SPEED = 70.0
KEY = jax.random.PRNGKey(0)

# --------------------------------------------------------------------------------------------
# Hand-made airspaces: 3 UAV slots, 2 static, 2 dynamic and 2 PPZ slots, all in a 10 km square.
# --------------------------------------------------------------------------------------------
HAND_LIMIT_FIELDS = {"max_uavs": 3, "max_static": 2, "max_dynamic": 2, "max_ppz": 2}
HAND_LIMITS = EnvLimits(**HAND_LIMIT_FIELDS)
HAND_ENV = AirspaceEnv(HAND_LIMITS)
_HAND_STEP = jax.jit(HAND_ENV.step)
_HAND_OBSERVE = jax.jit(HAND_ENV.observe)

# Where absent UAV slots sit: deliberately non-zero, so "absent reads zeros" is a real check.
_ABSENT_POS = (1234.0, 4321.0)
_ABSENT_VEL = (7.0, -3.0)
_ABSENT_DEST = (5000.0, 5000.0)


@functools.cache
def _hand_params_cached(reward: str, physics_items: tuple) -> EnvParams:
    _, params = make_stage(
        "free",
        reward=reward,
        limits_overrides=HAND_LIMIT_FIELDS,
        scenario_overrides={"n_uavs": 3, "n_static": 2, "n_dynamic": 2, "n_ppz": 2},
    )
    if physics_items:
        params = params.replace(physics=params.physics.replace(**dict(physics_items)))
    return as_float32(params)


def hand_params(reward: str = "dot", **physics) -> EnvParams:
    """Params for hand-made states (counts do not matter after reset); physics fields overridable."""
    return _hand_params_cached(reward, tuple(sorted(physics.items())))


def make_state(
    uavs: list[dict],
    static: list[tuple[float, float]] = (),
    dyn: list[dict] = (),
    ppz: list[tuple[float, float]] = (),
    time: int = 0,
    limits: EnvLimits = HAND_LIMITS,
) -> AirspaceState:
    """A hand-made airspace.

    ``uavs``: dicts with ``pos`` and optional ``vel`` (default 0), ``dest`` (default 3 km east of
    ``pos``) and ``status`` (default FLYING); remaining slots are ABSENT. ``static`` / ``ppz``:
    positions of active entities. ``dyn``: dicts with ``center`` and optional ``axis`` (1, 0),
    ``offset`` 0, ``speed`` 0, ``dir`` +1, ``half_path`` 500. Unused slots are inactive.
    """
    U, S, D, P = limits.max_uavs, limits.max_static, limits.max_dynamic, limits.max_ppz
    assert len(uavs) <= U and len(static) <= S and len(dyn) <= D and len(ppz) <= P
    pos = np.tile(np.float32(_ABSENT_POS), (U, 1))
    vel = np.tile(np.float32(_ABSENT_VEL), (U, 1))
    dest = np.tile(np.float32(_ABSENT_DEST), (U, 1))
    status = np.full((U,), ABSENT, np.int32)
    for i, u in enumerate(uavs):
        pos[i] = u["pos"]
        vel[i] = u.get("vel", (0.0, 0.0))
        dest[i] = u.get("dest", (u["pos"][0] + 3000.0, u["pos"][1]))
        status[i] = u.get("status", FLYING)
    static_pos = np.zeros((S, 2), np.float32)
    static_active = np.zeros((S,), bool)
    for i, p in enumerate(static):
        static_pos[i], static_active[i] = p, True
    ppz_pos = np.zeros((P, 2), np.float32)
    ppz_active = np.zeros((P,), bool)
    for i, p in enumerate(ppz):
        ppz_pos[i], ppz_active[i] = p, True
    dyn_center = np.zeros((D, 2), np.float32)
    dyn_axis = np.tile(np.float32([1.0, 0.0]), (D, 1))
    dyn_half = np.full((D,), 500.0, np.float32)
    dyn_speed = np.full((D,), 30.0, np.float32)
    dyn_offset = np.zeros((D,), np.float32)
    dyn_dir = np.ones((D,), np.float32)
    dyn_active = np.zeros((D,), bool)
    for i, d in enumerate(dyn):
        dyn_center[i] = d["center"]
        dyn_axis[i] = d.get("axis", (1.0, 0.0))
        dyn_half[i] = d.get("half_path", 500.0)
        dyn_speed[i] = d.get("speed", 0.0)
        dyn_offset[i] = d.get("offset", 0.0)
        dyn_dir[i] = d.get("dir", 1.0)
        dyn_active[i] = True
    j = jnp.asarray
    return AirspaceState(
        time=jnp.asarray(time, jnp.int32),
        pos=j(pos), vel=j(vel), origin=j(pos), dest=j(dest), status=j(status),
        static_pos=j(static_pos), static_active=j(static_active),
        static_radius_m=jnp.full((S,), Physics().obstacle_safety_m, jnp.float32),
        dyn_center=j(dyn_center), dyn_axis=j(dyn_axis), dyn_half_path=j(dyn_half),
        dyn_speed=j(dyn_speed), dyn_offset=j(dyn_offset), dyn_dir=j(dyn_dir),
        dyn_active=j(dyn_active), ppz_pos=j(ppz_pos), ppz_active=j(ppz_active),
        ppz_radius_m=jnp.full((P,), Physics().ppz_safety_m, jnp.float32),
    )


def full_action(action, n: int = HAND_LIMITS.max_uavs) -> jnp.ndarray:
    """(n, 2) float32 action array; ``action`` is None (zeros), one (2,) pair, or rows to pad."""
    out = np.zeros((n, 2), np.float32)
    if action is not None:
        a = np.asarray(action, np.float32)
        if a.ndim == 1:
            out[0] = a
        else:
            out[: a.shape[0]] = a
    return jnp.asarray(out)


def hand_step(state: AirspaceState, action=None, params: EnvParams | None = None):
    """One jitted step of a hand-made airspace. Returns (obs, state, reward, term, trunc, info)."""
    params = hand_params() if params is None else params
    return _HAND_STEP(KEY, state, full_action(action), params)


def hand_observe(state: AirspaceState, params: EnvParams | None = None) -> np.ndarray:
    """(U, 8) observation of a hand-made airspace, as numpy."""
    params = hand_params() if params is None else params
    return np.asarray(_HAND_OBSERVE(state, params))


# --------------------------------------------------------------------------------------------
# Stage presets and their compiled functions.
# --------------------------------------------------------------------------------------------
SHARED_LIMIT_FIELDS = {"max_static": 18, "max_dynamic": 2, "max_ppz": 3}
SHARED_LIMITS = make_stage("dense")[0]
assert SHARED_LIMITS == EnvLimits(**SHARED_LIMIT_FIELDS)
SINGLE_STAGES = ("free", "ppz", "dense", "crossing")


@functools.cache
def stage(name: str, reward: str = "dot", n_uavs: int | None = None,
          max_uavs: int | None = None, native: bool = False) -> tuple[EnvLimits, EnvParams]:
    """(limits, params) of a stage; single-UAV stages share ``SHARED_LIMITS`` (same program)
    unless ``native`` asks for the preset's own limits."""
    limits_o: dict = {}
    scen_o: dict = {}
    if name in SINGLE_STAGES and not native:
        limits_o.update(SHARED_LIMIT_FIELDS)
    if max_uavs is not None:
        limits_o["max_uavs"] = max_uavs
    if n_uavs is not None:
        scen_o["n_uavs"] = n_uavs
    return make_stage(name, reward=reward, limits_overrides=limits_o, scenario_overrides=scen_o)


def _rollout(env: AirspaceEnv, key: jax.Array, params: EnvParams, actions: jax.Array) -> dict:
    """Reset with ``key`` and step through ``actions`` (T, U, 2). Returns per-step arrays."""
    obs0, s0 = env.reset(key, params)

    def body(s, a):
        obs, s1, r, term, trunc, info = env.step(key, s, a, params)
        return s1, {
            "status": s1.status, "pos": s1.pos, "vel": s1.vel, "time": s1.time,
            "dyn_offset": s1.dyn_offset, "dyn_dir": s1.dyn_dir, "obs": obs, "reward": r,
            "terminated": term, "truncated": trunc, "bad_action": info["bad_action"],
        }

    _, traj = jax.lax.scan(body, s0, actions)
    return {"init": s0, "obs0": obs0, **traj}


@functools.cache
def compiled(limits: EnvLimits) -> SimpleNamespace:
    """Jitted ``reset``, ``step``, 256-key ``vreset`` and ``rollout`` of one set of limits."""
    env = AirspaceEnv(limits)
    return SimpleNamespace(
        env=env,
        reset=jax.jit(env.reset),
        step=jax.jit(env.step),
        vreset=jax.jit(jax.vmap(env.reset, in_axes=(0, None))),
        rollout=jax.jit(functools.partial(_rollout, env)),
    )


def keys(n: int, seed: int = 0) -> jax.Array:
    """``n`` independent PRNG keys."""
    return jax.random.split(jax.random.PRNGKey(seed), n)


def to_np(tree):
    """A pytree of jax arrays as numpy arrays."""
    return jax.tree_util.tree_map(np.asarray, tree)


def trees_equal(a, b) -> bool:
    """Exact equality of two pytrees of arrays (same structure)."""
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb, strict=True)
    )


# --------------------------------------------------------------------------------------------
# Training tests: a persistent compilation cache, a small shared run configuration.
# --------------------------------------------------------------------------------------------
_COMPILE_CACHE: list[str] = []

SHARED_CACHE_ENV = "JAXUAM_TEST_XLA_CACHE"
"""Set by the session's first process (``pytest_configure``): the compilation cache folder every
xdist worker and subprocess of the session shares, so a program one worker compiled is not
compiled again by the other."""


def pytest_configure(config) -> None:
    """In the controlling process (not an xdist worker): make the session's shared cache folder.

    The workers start after this and inherit it through the environment; it is removed when the
    controlling process exits.
    """
    if hasattr(config, "workerinput") or os.environ.get(SHARED_CACHE_ENV):
        return
    path = tempfile.mkdtemp(prefix="jaxuam-test-xla-cache-")
    atexit.register(shutil.rmtree, path, True)
    os.environ[SHARED_CACHE_ENV] = path


def compilation_cache_dir() -> str:
    """Turn on JAX's persistent compilation cache in the session's shared folder (once a process).

    Every ``train()`` call builds new closures, and every subprocess starts cold, so without the
    cache the training tests would compile the same programs again and again. With it each
    distinct program compiles once per session, whichever worker meets it first; subprocesses
    share it through ``subprocess_env``. JAX writes an entry in place: a worker that reads one
    while the other still writes it finds it damaged, warns and compiles (the entry's checksum
    fails), so sharing costs at worst a compilation. The folder is removed when the session ends.
    """
    if not _COMPILE_CACHE:
        path = os.environ.get(SHARED_CACHE_ENV) or tempfile.mkdtemp(prefix="jaxuam-test-xla-cache-")
        if not os.environ.get(SHARED_CACHE_ENV):
            atexit.register(shutil.rmtree, path, True)
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        _COMPILE_CACHE.append(path)
    return _COMPILE_CACHE[0]


def subprocess_env(n_devices: int | None = None, share_cache: bool = True,
                   xla_defaults: bool = False, shard_equal: bool = False) -> dict:
    """Environment for a Python subprocess: CPU backend, the session's compilation cache (unless
    ``share_cache`` is false: for a process that runs while this one compiles, as the cache does
    not lock its files; such a process uses no cache, the user's neither), ``TEST_XLA_FLAGS``
    (unless ``xla_defaults``: a program compiled as the commands compile it, or ``shard_equal``:
    ``SHARD_EQUAL_XLA_FLAGS``, for a run compared bit for bit with one on another number of
    devices) and, if given, ``n_devices`` host devices."""
    env = dict(os.environ)
    for name in ("XLA_FLAGS", "JAX_COMPILATION_CACHE_DIR", CACHE_ENV):
        env.pop(name, None)
    env["JAX_PLATFORMS"] = "cpu"
    if share_cache:
        env["JAX_COMPILATION_CACHE_DIR"] = compilation_cache_dir()
        env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    else:  # no cache at all: not the user's either
        env[CACHE_ENV] = "off"
    flags = [] if xla_defaults else [SHARD_EQUAL_XLA_FLAGS if shard_equal else TEST_XLA_FLAGS]
    if n_devices is not None:
        flags.append(f"--xla_force_host_platform_device_count={n_devices}")
    env["XLA_FLAGS"] = " ".join(flags)
    return env


def small_ddpg():
    """Learner of the training tests: (16, 16) networks, batch 64, 20k-transition buffer, plain
    DDPG (the default preset's switches off: one-step returns, one critic, no teacher)."""
    from jaxuam.training.presets import PRESETS

    return PRESETS["default"].replace(
        hidden=(16, 16), batch_size=64, buffer_size=20_000, gamma=0.9, updates_per_step=4,
        noise_std=0.3, obs_norm=False, critic_layernorm=False, twin_critics=False,
        target_noise=0.0, policy_delay=1, n_step=1, bc_weight=0.0,
    )


def small_config(**changes):
    """The training tests' run: 2 seeds x 8 airspaces, 200-step chunks, 4 updates per step.

    Updates start at 2000 transitions, i.e. in the second chunk (1600 per chunk and seed). It is
    exactly what ``train.py`` makes of ``SMALL_CLI_ARGS`` when the default preset is
    ``small_ddpg()``, so the CLI tests reuse the same compiled programs. ``steps`` and ``seed``
    may change without recompiling.
    """
    from jaxuam.training.config import TrainConfig

    base = TrainConfig(
        stage="free", reward="dot", preset="default", n_envs=8, steps=600, chunk_steps=200,
        learning_starts=2000, seeds=2, seed=0, eval_episodes=64, eval_every=0,
        obs_layout="paper", checkpoint_every_s=0.0, ddpg=small_ddpg(), target=None,
    )
    return dataclasses.replace(base, **changes)


SMALL_CLI_ARGS = ["--stage", "free", "--reward", "dot", "--envs", "8", "--chunk-steps", "200",
                  "--seeds", "2", "--eval-episodes", "64", "--eval-every", "0", "--obs-layout", "paper",
                  "--checkpoint-every-s", "0", "--no-progress"]
"""``train.py`` flags of ``small_config()`` (add ``--steps``; patch the default preset)."""


def patch_stage(monkeypatch, physics: dict | None = None, reward: dict | None = None):
    """Make the trainer (driver and evaluation) build its stages with some numbers changed.

    Params are data, so the compiled programs stay the same; leaves keep their dtypes. Returns
    the patched ``make_stage``.
    """
    import jaxuam.training.evaluate as evaluate
    import jaxuam.training.mixture as mixture

    original = mixture.make_stage

    def cast(tree, changes):
        return tree.replace(**{
            k: jnp.asarray(v, dtype=jnp.asarray(getattr(tree, k)).dtype) for k, v in changes.items()
        })

    def patched(*args, **kwargs):
        limits, params = original(*args, **kwargs)
        return limits, params.replace(
            physics=cast(params.physics, physics or {}), reward=cast(params.reward, reward or {})
        )

    monkeypatch.setattr(mixture, "make_stage", patched)
    monkeypatch.setattr(evaluate, "make_stage", patched)
    return patched


def read_metrics(path: Path, drop: tuple[str, ...] = ("steps_per_s",)) -> list[dict]:
    """Rows of a run's metrics.csv as dicts of strings, without the wall-clock columns."""
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(f)]


def quiet(*_args, **_kwargs) -> None:
    """A ``log`` that drops messages."""


@pytest.fixture(scope="session", autouse=True)
def _session_compilation_cache():
    """One persistent compilation cache for the whole session: tests that compile the same
    program (the same sweep or rollout shapes in several tests) compile it once."""
    compilation_cache_dir()


# --------------------------------------------------------------------------------------------
# End-to-end runs that several test files compare against: one subprocess each per session.
# --------------------------------------------------------------------------------------------
ROOT = Path(__file__).resolve().parents[1]


def benchmark_module(name: str):
    """The script ``benchmarks/<name>.py`` imported as a module (the folder is not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up while it executes
    spec.loader.exec_module(module)
    return module

SMALL_SWEEP_ARGS = ["--n", "1,4", "--static", "0,3", "--dynamic", "0,1", "--ppz", "0,1",
                    "--flights", "20", "--seed", "3", "--no-progress"]
"""``sweep_capacity.py`` flags of the small end-to-end sweep (every controller unless given)."""


def sweep_script(out: Path, n_devices: int, *extra: str):
    """``sweep_capacity.py SMALL_SWEEP_ARGS --out out *extra`` in a subprocess; it must succeed.

    Compiled with ``SHARD_EQUAL_XLA_FLAGS``: the tests compare its cells across device and
    process counts."""
    proc = subprocess.run(
        [sys.executable, str(ROOT / "sweep_capacity.py"), *SMALL_SWEEP_ARGS, "--out", str(out),
         *extra], env=subprocess_env(n_devices, shard_equal=True), capture_output=True, text=True,
        timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    return proc


@pytest.fixture(scope="session")
def small_sweep_one_device(tmp_path_factory):
    """The small sweep of every controller on one device, with its figures: (folder, process)."""
    out = tmp_path_factory.mktemp("small_sweep") / "one"
    return out, sweep_script(out, 1)


def read_cells(out: Path) -> list[dict]:
    """The rows of a sweep's ``cells.csv`` as dicts of strings."""
    with open(out / "cells.csv") as f:
        return list(csv.DictReader(f))


SMALL_DDPG_FLAG = ("hidden=16x16,batch_size=64,buffer_size=20000,gamma=0.9,updates_per_step=4,"
                   "noise_std=0.3,obs_norm=false,critic_layernorm=false,twin_critics=false,"
                   "target_noise=0.0,policy_delay=1,n_step=1,bc_weight=0")
"""``train.py --ddpg`` of ``small_ddpg()``: ``SMALL_CLI_ARGS`` + ``--steps 600`` + this flag is
``small_config()`` from the command line (tested in ``test_train_cli``)."""


_SUBPROCESS_RUN = """
import json, sys
from pathlib import Path
import jax
from jaxuam.training.config import TrainConfig
from jaxuam.training.driver import train
assert jax.device_count() == int(sys.argv[3]), jax.devices()
train(TrainConfig.from_json(json.loads(sys.argv[1])), Path(sys.argv[2]))
"""


def start_small_run(out, n_devices: int, share_cache: bool) -> subprocess.Popen:
    """``small_config()`` in a subprocess with ``n_devices`` devices, compiled with XLA's defaults.

    The sharding tests compare such runs bit for bit: a sharded and an unsharded program agree
    to the bit as the commands compile them, not at ``TEST_XLA_FLAGS``' optimisation level.
    """
    return subprocess.Popen(
        [sys.executable, "-c", _SUBPROCESS_RUN, json.dumps(small_config().to_json()), str(out),
         str(n_devices)],
        env=subprocess_env(n_devices, share_cache=share_cache, xla_defaults=True),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def finish_small_run(proc: subprocess.Popen, n_devices: int) -> None:
    stdout, stderr = proc.communicate(timeout=500)
    assert proc.returncode == 0, stderr[-3000:]
    assert f"on {n_devices} device(s)" in stdout, stdout


@pytest.fixture(scope="session")
def two_device_run(tmp_path_factory):
    """``small_config()`` (2 seeds) in a subprocess with 2 host devices: one seed per device.

    ``test_training`` starts it with its first test (``_start_early``) so that it compiles
    while the other tests run; it has its own compilation cache because it runs concurrently
    with this process. ``test_training`` compares it with one device and with two processes.
    """
    out = tmp_path_factory.mktemp("two_devices")
    proc = start_small_run(out, 2, share_cache=False)
    state = {"done": False}

    def result():
        if not state["done"]:
            finish_small_run(proc, 2)
            state["done"] = True
        return out

    yield result
    if proc.poll() is None:
        proc.kill()
        proc.communicate()


def free_port() -> int:
    """A TCP port on localhost that nothing listens on now (for a coordinator)."""
    import socket

    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def random_walk(n: int, side_m: float, steps: int, seed: int, ends: dict[int, int]):
    """Random positions (m) and velocities (m/s) of ``n`` UAVs for ``steps`` steps, as jax arrays
    ``(pos, vel, flying)`` per step; at step ``t`` of ``ends``, ``ends[t]`` more of the UAVs still
    flying end (chosen at random)."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, side_m, (n, 2)).astype(np.float32)
    vel = rng.normal(0, 20, (n, 2)).astype(np.float32)
    flying = np.ones((n,), bool)
    for t in range(steps):
        pos = pos + vel
        vel = vel + rng.normal(0, 5, (n, 2)).astype(np.float32)
        if t in ends:
            flying[rng.choice(np.flatnonzero(flying), ends[t], replace=False)] = False
        yield jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(flying)

