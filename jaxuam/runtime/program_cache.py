"""Compiled programs kept across runs, beside the compilation cache: a second run skips tracing too.

JAX's persistent compilation cache (``jaxuam.runtime.compile_cache``) saves XLA's compilation,
but every run still traces and lowers its programs in Python, which is most of what is left of a
cached sweep's compile time (a slice's rollout traces the environment once per compaction stage).
``compiled`` keeps each compiled program whole (``jax.experimental.serialize_executable``) in
``<compilation cache>/programs/``, under a key of everything that shapes the program: the source
of the ``jaxuam`` package, the jax and jaxlib versions, the backend and its devices, the program's
name and its Python-level inputs (``describe``), and its arguments' shapes, dtypes and shardings.
A run that finds its key loads the program instead of tracing, lowering and compiling it. Used
only where the compilation cache is on and in a single process.

Kept safe: the key holds everything that changes a compiled program (above, and the devices'
kind and platform version, the devices the arguments are laid on, the flax and optax versions).
Entries live in one sub-folder per source digest (``programs/<digest>/``); once they hold more
than ``MAX_BYTES`` the sub-folders used least recently go, never the current one. An entry is
its payload's SHA-256 and the payload, written to a temporary file and renamed (several
processes may share the folder; a temporary file a kill left behind is removed after
``STALE_TMP_S``); a damaged, foreign or unreadable entry is never loaded, is removed where it
can be, and the program is compiled again: no entry ever stops a run. Folders are created
owner-only, and a folder another user owns or others may write is not used (one line on stderr):
loading an entry unpickles it, so the folder is as trusted as the code.

Only a program XLA compiled in this process is kept. One that JAX's compilation cache served
(the same XLA program kept by an earlier run under another key, say before a change to the
package's source) runs, but serialised again it lacks its compiled kernels, and loading it later
fails with "Function ... not found". ``compiled`` watches JAX's cache-hit event for that;
``FORMAT`` is in every key, so entries an earlier version kept that way are never loaded.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import re
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jaxuam.runtime.compile_cache import folder_problem

FOLDER_NAME = "programs"
"""The sub-folder of the compilation cache that holds the compiled programs."""

SUFFIX = ".jaxprogram"
"""The file suffix of one compiled program."""

FORMAT = "3"
"""Version of what an entry holds, in every key: 3 is a checksummed payload in a digest folder."""

MAX_BYTES = 1 << 30
"""Kept programs beyond this many bytes (1 GiB; the 20 programs of ``--n 1..64`` take 41 MB)
lose their least recently used source digests' sub-folders, the current one excepted."""

STALE_TMP_S = 3600.0
"""A temporary entry older than this (seconds) was left by a killed write and is removed."""

DIGEST_CHARS = 16
"""Characters of the source digest that name its sub-folder."""

CACHE_HIT_EVENT = "/jax/compilation_cache/cache_hits"
"""The ``jax.monitoring`` event JAX records when its compilation cache serves a compilation."""

_cache_hits = [0]
"""Compilations JAX's compilation cache served in this process (``_count_cache_hits``)."""


def _on_event(event: str, **_: object) -> None:
    """``jax.monitoring`` listener: count the compilation cache's hits."""
    if event == CACHE_HIT_EVENT:
        _cache_hits[0] += 1


@functools.cache
def _count_cache_hits() -> None:
    """Register ``_on_event`` once per process."""
    jax.monitoring.register_event_listener(_on_event)


@functools.cache
def source_digest() -> str:
    """SHA-256 of every ``.py`` file of the ``jaxuam`` package (paths and contents)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def folder() -> Path | None:
    """The program folder of this source, or ``None``.

    ``None``: no compilation cache, several processes, or a folder that cannot be trusted
    (``usable``).
    """
    base = jax.config.jax_compilation_cache_dir
    if not base or jax.process_count() > 1:
        return None
    root = Path(base) / FOLDER_NAME
    return root / source_digest()[:DIGEST_CHARS] if usable(root) else None


@functools.cache
def usable(root: Path) -> bool:
    """Whether ``root`` may hold programs (``folder_problem``).

    Asked once per process: one line on stderr if not; if so the folder is tidied (``prune``).
    """
    problem = folder_problem(root)
    if problem is not None:
        print(f"kept programs off: {problem}", file=sys.stderr)
        return False
    prune(root, root / source_digest()[:DIGEST_CHARS])
    return True


def _size(path: Path) -> int:
    """Bytes of the files under ``path`` (0 for what cannot be read)."""
    try:
        return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
    except OSError:
        return 0


def _remove(path: Path) -> None:
    """Remove the file or folder ``path`` if it can be; never raise."""
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    except OSError:
        pass


def prune(root: Path, current: Path, max_bytes: int = MAX_BYTES) -> None:
    """Tidy ``root``, the folder of every source digest's programs.

    Entries outside a digest folder (older formats) and stale temporary files go, then the least
    recently used digest folders but ``current`` while all hold more than ``max_bytes``.
    """
    now = time.time()
    try:
        children = list(root.iterdir())
    except OSError:
        return
    for child in children:
        if not child.is_dir():
            _remove(child)
            continue
        for tmp in child.glob("*.tmp"):
            try:
                if now - tmp.stat().st_mtime > STALE_TMP_S:
                    _remove(tmp)
            except OSError:
                pass
    others = sorted((c for c in root.iterdir() if c.is_dir() and c != current),
                    key=lambda c: c.stat().st_mtime)
    total = sum(_size(c) for c in others) + (_size(current) if current.is_dir() else 0)
    for old in others:
        if total <= max_bytes:
            break
        total -= _size(old)
        _remove(old)


def describe(obj: Any) -> bytes:
    """Bytes that identify ``obj`` for a key: arrays by their bytes, anything else by its repr.

    Memory addresses (``<function f at 0x...>``) are left out of reprs: the source digest covers
    the code.
    """
    leaves, tree = jax.tree_util.tree_flatten(obj)
    out = [str(tree).encode()]
    for leaf in leaves:
        if isinstance(leaf, (np.ndarray, jax.Array, np.generic)):
            a = np.asarray(leaf)
            out += [str((a.shape, a.dtype)).encode(), a.tobytes()]
        else:
            out.append(re.sub(r" at 0x[0-9a-fA-F]+", "", repr(leaf)).encode())
    return b"\x00".join(out)


def _signature(args: Sequence[Any]) -> bytes:
    """Shapes, dtypes, shardings and the devices of ``args``' leaves."""
    parts = []
    for leaf in jax.tree_util.tree_leaves(args):
        sharding = getattr(leaf, "sharding", None)
        spec = getattr(sharding, "spec", None)
        devices = sorted(d.id for d in getattr(sharding, "device_set", ()))
        parts.append(f"{tuple(leaf.shape)}|{leaf.dtype}|{spec}|{devices}")
    return "\n".join(parts).encode()


def platform_key() -> str:
    """The versions and devices a compiled program depends on, beyond its own inputs."""
    from importlib.metadata import PackageNotFoundError, version

    import jaxlib

    def installed(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "-"

    devices = jax.devices()
    kinds = ",".join(f"{d.platform}:{d.id}:{d.device_kind}" for d in devices)
    platform = getattr(devices[0].client, "platform_version", "") if devices else ""
    return "|".join((jax.__version__, jaxlib.__version__, installed("flax"), installed("optax"),
                     kinds, platform))


def program_key(name: str, parts: Sequence[Any], args: Sequence[Any]) -> str:
    """The key of program ``name`` built from ``parts`` and called with ``args``."""
    h = hashlib.sha256()
    for item in (FORMAT, source_digest(), platform_key(), str(jax.config.jax_enable_x64),
                 os.environ.get("XLA_FLAGS", ""), name):
        h.update(item.encode() + b"\x00")
    for part in parts:
        h.update(describe(part) + b"\x01")
    h.update(_signature(args))
    return h.hexdigest()[:40]


def _payload(path: Path) -> bytes | None:
    """The payload of the entry at ``path`` if it is whole (its checksum holds), else ``None``."""
    try:
        data = path.read_bytes()
    except OSError:  # absent, unreadable, or a folder
        return None
    digest, payload = data[:32], data[32:]
    return payload if len(data) > 32 and hashlib.sha256(payload).digest() == digest else None


def _load(path: Path):
    """The compiled program at ``path``, or ``None`` when absent, damaged or unloadable."""
    from jax.experimental import serialize_executable

    payload = _payload(path)
    if payload is None:
        return None
    try:
        return serialize_executable.deserialize_and_load(*pickle.loads(payload))
    except Exception:  # noqa: BLE001 - a foreign entry is compiled again
        return None


def _store(path: Path, program) -> None:
    """Write ``program`` to ``path`` whole (a temporary file renamed); a failure leaves no entry.

    A program that cannot be serialised (one with closed-over constants) is not kept; a full
    disk or a folder that cannot be written keeps nothing and leaves no temporary file.
    """
    from jax.experimental import serialize_executable

    try:
        payload = pickle.dumps(serialize_executable.serialize(program))
    except (ValueError, NotImplementedError, pickle.PicklingError, TypeError):
        return
    tmp = None
    try:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(hashlib.sha256(payload).digest() + payload)
        os.replace(tmp, path)
    except OSError:
        if tmp is not None:
            _remove(Path(tmp))


def path_of(name: str, key: str) -> Path | None:
    """The file of program ``name`` under ``key``, or ``None`` without a program folder."""
    root = folder()
    return None if root is None else root / f"{name}-{key}{SUFFIX}"


def is_kept(name: str, key: str) -> bool:
    """Whether program ``name`` under ``key`` was kept whole by an earlier run."""
    path = path_of(name, key)
    return path is not None and _payload(path) is not None


def compiled(name: str, key: str, fn: Callable, args: Sequence[Any]):
    """``(program, loaded)``: ``fn`` (a ``jax.jit`` function) compiled for ``args``.

    Loaded (``loaded`` true) when kept under ``key`` (``program_key``: of every Python-level input
    ``fn`` was built from, and of ``args``), else compiled and kept, unless JAX's compilation
    cache served the compilation (not whole: the module's docstring). Without a program folder
    (``folder``) this is ``fn.lower(*args).compile()``. An entry that does not load is removed
    where it can be; it never stops the run.
    """
    path = path_of(name, key)
    if path is None:
        return fn.lower(*args).compile(), False
    program = _load(path)
    if program is not None:
        _touch(path.parent)
        return program, True
    if path.exists() or path.is_symlink():
        _remove(path)  # an entry that did not load is not tried again
    _count_cache_hits()
    hits = _cache_hits[0]
    program = fn.lower(*args).compile()
    if _cache_hits[0] == hits:
        _store(path, program)
    return program, False


def _touch(folder_path: Path) -> None:
    """Mark a digest folder as used now (``prune`` keeps the most recently used)."""
    try:
        os.utime(folder_path)
    except OSError:
        pass
