"""The commands' compilation cache and the sweep's kept programs: where, when off, what a key holds."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuam.runtime import compile_cache, program_cache


@pytest.mark.parametrize("value", ["off", "0", "OFF", "no", "false", "none"])
def test_the_cache_is_off_by_flag_or_environment(monkeypatch, value):
    monkeypatch.delenv(compile_cache.CACHE_ENV, raising=False)
    assert compile_cache.cache_dir(disabled=True) is None
    monkeypatch.setenv(compile_cache.CACHE_ENV, value)
    assert compile_cache.cache_dir() is None and compile_cache.enable() is None


def test_the_cache_folder_is_the_users_cache_or_the_one_named(monkeypatch, tmp_path):
    monkeypatch.delenv(compile_cache.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache.cache_dir() == tmp_path / "xdg" / "jaxuam" / "xla"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert compile_cache.cache_dir() == Path.home() / ".cache" / "jaxuam" / "xla"
    monkeypatch.setenv(compile_cache.CACHE_ENV, str(tmp_path / "mine"))
    assert compile_cache.cache_dir() == tmp_path / "mine"


def test_a_folder_jax_was_given_is_kept(monkeypatch, tmp_path):
    monkeypatch.setenv(compile_cache.CACHE_ENV, str(tmp_path / "mine"))
    given = jax.config.jax_compilation_cache_dir  # the test session's (conftest)
    assert given and compile_cache.enable() == Path(given)
    assert jax.config.jax_compilation_cache_dir == given and not (tmp_path / "mine").exists()


def test_xla_log_is_quiet_unless_the_user_set_it(monkeypatch):
    monkeypatch.delenv("TF_CPP_MIN_LOG_LEVEL", raising=False)
    compile_cache.quiet_xla_log()
    assert compile_cache.os.environ["TF_CPP_MIN_LOG_LEVEL"] == "3"
    monkeypatch.setenv("TF_CPP_MIN_LOG_LEVEL", "0")
    compile_cache.quiet_xla_log()
    assert compile_cache.os.environ["TF_CPP_MIN_LOG_LEVEL"] == "0"


def test_importing_jaxuam_quietens_xla_before_jax_reads_its_log_level():
    """XLA reads the level when jax is imported (jax sets 1 if unset): jaxuam must come first."""
    env = {k: v for k, v in os.environ.items() if k != "TF_CPP_MIN_LOG_LEVEL"}
    probe = ("import os, sys; import jaxuam; assert 'TF_CPP_MIN_LOG_LEVEL' in os.environ; "
             "print(os.environ['TF_CPP_MIN_LOG_LEVEL'])")
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "3"
    out = subprocess.run([sys.executable, "-c", probe], env={**env, "TF_CPP_MIN_LOG_LEVEL": "0"},
                         capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "0"


def _program(scale: float):
    return jax.jit(lambda x: jnp.cumsum(x * scale) + jnp.sin(x))


def test_a_kept_program_is_loaded_and_computes_the_same(tmp_path):
    x = jnp.arange(7.0)
    key = program_cache.program_key("test-cumsum", (2.0, "a"), (x,))
    first, loaded = program_cache.compiled("test-cumsum", key, _program(2.0), (x,))
    assert not loaded and program_cache.is_kept("test-cumsum", key)
    again, loaded = program_cache.compiled("test-cumsum", key, _program(2.0), (x,))
    assert loaded
    np.testing.assert_array_equal(np.asarray(again(x)), np.asarray(first(x)))


def test_a_key_changes_with_every_input_but_not_with_memory_addresses():
    x, y = jnp.zeros(3), jnp.zeros(4)

    def f():
        pass

    base = program_cache.program_key("p", (1.0, np.arange(3)), (x,))
    assert program_cache.program_key("p", (1.0, np.arange(3)), (x,)) == base
    assert program_cache.program_key("q", (1.0, np.arange(3)), (x,)) != base
    assert program_cache.program_key("p", (1.5, np.arange(3)), (x,)) != base
    assert program_cache.program_key("p", (1.0, np.arange(3) + 1), (x,)) != base  # array bytes
    assert program_cache.program_key("p", (1.0, np.arange(3)), (y,)) != base  # shapes
    assert program_cache.describe(f) == program_cache.describe(f)
    assert b" at 0x" not in program_cache.describe(f) and b"function" in program_cache.describe(f)


def test_a_damaged_entry_is_removed_and_compiled_again():
    x = jnp.arange(5.0)
    key = program_cache.program_key("test-damaged", (), (x,))
    program_cache.compiled("test-damaged", key, _program(3.0), (x,))
    path = program_cache.path_of("test-damaged", key)
    path.write_bytes(path.read_bytes()[:100])  # as if read while another process wrote it
    program, loaded = program_cache.compiled("test-damaged", key, _program(3.0), (x,))
    assert not loaded and np.allclose(program(x), _program(3.0)(x))
    # JAX's compilation cache served that compilation (the test session's cache is on), so it is
    # not rewritten from it; the damaged entry is gone, not loaded again.
    assert not program_cache.is_kept("test-damaged", key)


def test_a_program_the_compilation_cache_served_is_run_but_not_kept():
    # The same XLA program under a second key, as after a change to the package's source: JAX's
    # compilation cache serves it, and serialised again it would lack its kernels (loading it
    # would fail with "Function ... not found" when it runs).
    x = jnp.arange(6.0)
    first = program_cache.program_key("test-served", ("before",), (x,))
    program_cache.compiled("test-served", first, _program(5.0), (x,))
    second = program_cache.program_key("test-served", ("after",), (x,))
    program, loaded = program_cache.compiled("test-served", second, _program(5.0), (x,))
    assert not loaded and np.allclose(program(x), _program(5.0)(x))
    assert not program_cache.is_kept("test-served", second)
    kept, loaded = program_cache.compiled("test-served", first, _program(5.0), (x,))
    assert loaded and np.allclose(kept(x), _program(5.0)(x))  # the one compiled here runs whole


def test_a_compiled_program_that_would_not_fit_is_refused_before_flying(monkeypatch):
    from jaxuam.runtime import sizing
    from jaxuam.sweep.run import check_programs_fit, xla_bytes

    x = jnp.ones((1000, 100))
    held = xla_bytes(jax.jit(lambda a: a @ a.T).lower(x).compile(), 2)
    assert held >= 2 * (x.size + 1000 * 1000) * 4  # arguments and outputs, on both devices
    monkeypatch.setattr(sizing, "available_memory_bytes", lambda: 2**30)
    check_programs_fit([{"xla_bytes": held}, {"xla_bytes": None}])
    with pytest.raises(sizing.TooLargeError, match=r"largest program holds 1\.0 GiB"):
        check_programs_fit([{"xla_bytes": 2**30}])


def test_a_kept_program_is_estimated_at_a_share_of_a_compiled_one_loop_by_loop():
    from jaxuam.runtime import sizing
    from jaxuam.sweep import spec as sweep_spec

    spec = sweep_spec.SweepSpec(ns=(1, 4), densities=(sweep_spec.Density(0, 0, 0),),
                                controllers=("straight", "mvp"), episodes=5)
    first, fly_s = sweep_spec.estimate(spec, 2)
    again, fly_again = sweep_spec.estimate(spec, 2, [True] * 3)  # one class: a reset, 2 flights
    loop = sizing.SWEEP_LOOP_BYTES * (1 - sizing.LOADED_LOOP_SHARE)
    assert first - again == pytest.approx(3 * loop) and fly_s == fly_again  # one loop each
    assert sweep_spec.estimate(spec, 2, [True, True, False])[0] == pytest.approx(first - 2 * loop)
    wide = sweep_spec.SweepSpec(ns=(64,), densities=(sweep_spec.Density(0, 0, 0),),
                                controllers=("straight",), episodes=5)
    stages = sizing.sweep([(wide.class_limits(64), 5, 5, 0.0, (2, 4))], 1, [(1, False), (5, False)])
    assert stages[0] - sizing.sweep([(wide.class_limits(64), 5, 5, 0.0, (2, 4))], 1,
                                    [(1, False), (1, False)])[0] == pytest.approx(
        4 * sizing.SWEEP_LOOP_BYTES)  # a flight of five stages holds five loops
    kept = sizing.sweep_compile([(None, 0, True), ("mvp", 2, True)], 0)
    fresh = sizing.sweep_compile([(None, 0, False), ("mvp", 2, False)], 0)
    assert kept < 0.1 * fresh
    on_map = sizing.sweep_compile([(None, 0, False), ("planner", 2, False)], 191)
    assert on_map > sizing.sweep_compile([(None, 0, False), ("planner", 2, False)], 0)


def test_a_key_holds_the_versions_and_the_devices_kind(monkeypatch):
    from importlib.metadata import version

    key = program_cache.platform_key()
    for part in (jax.__version__, version("flax"), version("optax"), jax.devices()[0].device_kind):
        assert part in key
    x = jnp.zeros(3)
    base = program_cache.program_key("p", (), (x,))
    monkeypatch.setattr(program_cache, "platform_key", lambda: key + "|another platform version")
    assert program_cache.program_key("p", (), (x,)) != base
    assert f"|{sorted(d.id for d in x.sharding.device_set)}" in program_cache._signature((x,)).decode()


def test_a_damaged_entry_is_not_counted_as_kept_nor_loaded():
    x = jnp.arange(4.0)
    key = program_cache.program_key("test-zeroed", (), (x,))
    program_cache.compiled("test-zeroed", key, _program(7.0), (x,))
    path = program_cache.path_of("test-zeroed", key)
    path.write_bytes(bytes(path.stat().st_size))  # zeroed in place, its size unchanged
    assert not program_cache.is_kept("test-zeroed", key)  # the estimate then counts a compile


def test_an_entry_that_cannot_be_removed_or_is_a_folder_never_stops_a_run(monkeypatch):
    x = jnp.arange(3.0)
    key = program_cache.program_key("test-folder", (), (x,))
    path = program_cache.path_of("test-folder", key)
    path.mkdir(parents=True)
    (path / "inside").write_text("not a program")
    program, loaded = program_cache.compiled("test-folder", key, _program(2.5), (x,))
    assert not loaded and np.allclose(program(x), _program(2.5)(x))
    key = program_cache.program_key("test-stuck", (), (x,))
    path = program_cache.path_of("test-stuck", key)
    path.write_bytes(b"damaged")

    def refuse(*_, **__):
        raise PermissionError(13, "Permission denied")
    with monkeypatch.context() as m:  # a read-only folder: nothing removed, nothing renamed
        m.setattr(Path, "unlink", refuse)
        m.setattr(os, "replace", refuse)
        program, loaded = program_cache.compiled("test-stuck", key, _program(3.5), (x,))
    assert not loaded and np.allclose(program(x), _program(3.5)(x))
    for tmp in path.parent.glob("*.tmp"):
        tmp.unlink()
    key = program_cache.program_key("test-full", (), (x,))
    with monkeypatch.context() as m:  # a full disk, or a kill, at the rename
        m.setattr(os, "replace", refuse)
        program_cache.compiled("test-full", key, _program(4.5), (x,))
    assert not list(path.parent.glob("*.tmp"))  # the failed write left nothing behind


def test_programs_live_in_one_folder_per_source_and_old_ones_go_past_the_limit(tmp_path):
    import time

    root, current = tmp_path / "programs", tmp_path / "programs" / "current"
    for age, name in enumerate(("newest", "middle", "oldest")):
        (root / name).mkdir(parents=True)
        (root / name / f"p{SUFFIX}").write_bytes(bytes(1000))
        os.utime(root / name, (time.time() - 100 * (age + 1),) * 2)
    current.mkdir()
    (current / f"p{SUFFIX}").write_bytes(bytes(1000))
    (current / f"fresh{SUFFIX}.tmp").write_bytes(b"being written")
    stale = current / f"stale{SUFFIX}.tmp"
    stale.write_bytes(b"left by a kill")
    os.utime(stale, (time.time() - 2 * program_cache.STALE_TMP_S,) * 2)
    (root / f"flat{SUFFIX}").write_bytes(b"an entry of format 2")
    program_cache.prune(root, current, max_bytes=2500)
    assert sorted(p.name for p in root.iterdir()) == ["current", "newest"]
    assert sorted(p.name for p in current.iterdir()) == [f"fresh{SUFFIX}.tmp", f"p{SUFFIX}"]
    assert program_cache.path_of("p", "k").parent.name == program_cache.source_digest()[:16]


SUFFIX = program_cache.SUFFIX


def test_a_cache_folder_is_created_owner_only_and_one_others_may_write_is_refused(tmp_path):
    fresh = tmp_path / "a" / "cache"
    assert compile_cache.folder_problem(fresh) is None and fresh.stat().st_mode & 0o777 == 0o700
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    assert "may be written by other users (chmod go-w" in compile_cache.folder_problem(shared)
    afile = tmp_path / "programs"
    afile.write_text("")
    assert "is a file, not a folder" in compile_cache.folder_problem(afile)


def test_a_cache_folder_that_cannot_be_used_is_one_line_and_the_run_goes_on(tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    probe = "from jaxuam.runtime import compile_cache; print(compile_cache.enable())"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True,
                         env={**env, compile_cache.CACHE_ENV: str(shared)})
    assert out.stdout.strip() == "None"
    assert out.stderr.strip().splitlines() == [
        f"compilation cache off: {shared} may be written by other users (chmod go-w {shared})"]


def test_jaxs_own_damaged_entries_are_removed_once_and_whole_ones_read_once(tmp_path, monkeypatch):
    from jax._src import compilation_cache as jax_cache

    whole = jax_cache.compress_executable(b"a compiled program" * 100)
    (tmp_path / "jit_f-good-cache").write_bytes(whole)
    (tmp_path / "jit_f-empty-cache").write_bytes(b"")  # a kill during JAX's write
    (tmp_path / "jit_f-cut-cache").write_bytes(whole[: len(whole) // 2])
    (tmp_path / "jit_f-zeroed-cache").write_bytes(bytes(len(whole)))
    removed = compile_cache.check_entries(tmp_path)
    assert sorted(removed) == ["jit_f-cut-cache", "jit_f-empty-cache", "jit_f-zeroed-cache"]
    assert sorted(p.name for p in tmp_path.glob("*-cache")) == ["jit_f-good-cache"]

    def unread(_):
        raise AssertionError("an entry found whole before was read again")
    monkeypatch.setattr(jax_cache, "decompress_executable", unread)
    assert compile_cache.check_entries(tmp_path) == []
