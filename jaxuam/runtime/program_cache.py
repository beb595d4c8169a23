"""Compiled programs kept across runs, beside the compilation cache: a second run skips tracing too.

JAX's persistent compilation cache (``jaxuam.runtime.compile_cache``) saves XLA's compilation,
but every run still traces and lowers its programs in Python, which is most of what is left of a
cached sweep's compile time (a slice's rollout traces the environment once per compaction stage).
``compiled`` keeps each compiled program whole (``jax.experimental.serialize_executable``) in
``<compilation cache>/programs/``, under a key of everything that shapes the program: the source
of the ``jaxuam`` package, the jax and jaxlib versions, the backend and its devices, the program's
name and its Python-level inputs (``describe``), and its arguments' shapes, dtypes and shardings.
A run that finds its key loads the program instead of tracing, lowering and compiling it. Used
only where the compilation cache is on and in a single process; an entry that cannot be loaded is
removed and compiled again. Entries are written to a temporary file and renamed, so several
processes may share the folder.

Only a program XLA compiled in this process is kept. One that JAX's compilation cache served
(the same XLA program kept by an earlier run under another key, say before a change to the
package's source) runs, but serialised again it lacks its compiled kernels, and loading it later
fails with "Function ... not found". ``compiled`` watches JAX's cache-hit event for that;
``FORMAT`` is in every key, so entries an earlier version kept that way are never loaded.

Loading an entry unpickles it: the folder is as trusted as the code (it is the user's own cache
folder).
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import re
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

FOLDER_NAME = "programs"
"""The sub-folder of the compilation cache that holds the compiled programs."""

SUFFIX = ".jaxprogram"
"""The file suffix of one compiled program."""

FORMAT = "2"
"""Version of what an entry holds, in every key: 2 keeps only programs compiled in the process."""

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
    """Where compiled programs are kept, or ``None`` (no compilation cache, or several processes)."""
    base = jax.config.jax_compilation_cache_dir
    if not base or jax.process_count() > 1:
        return None
    return Path(base) / FOLDER_NAME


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
    """Shapes, dtypes and shardings of ``args``' leaves."""
    parts = []
    for leaf in jax.tree_util.tree_leaves(args):
        sharding = getattr(leaf, "sharding", None)
        spec = getattr(sharding, "spec", None)
        parts.append(f"{tuple(leaf.shape)}|{leaf.dtype}|{spec}")
    return "\n".join(parts).encode()


def program_key(name: str, parts: Sequence[Any], args: Sequence[Any]) -> str:
    """The key of program ``name`` built from ``parts`` and called with ``args``."""
    import jaxlib

    h = hashlib.sha256()
    devices = ",".join(f"{d.platform}:{d.id}" for d in jax.devices())
    for item in (FORMAT, source_digest(), jax.__version__, jaxlib.__version__, devices,
                 str(jax.config.jax_enable_x64), os.environ.get("XLA_FLAGS", ""), name):
        h.update(item.encode() + b"\x00")
    for part in parts:
        h.update(describe(part) + b"\x01")
    h.update(_signature(args))
    return h.hexdigest()[:40]


def _load(path: Path):
    """The compiled program at ``path``, or ``None`` when absent or unloadable."""
    from jax.experimental import serialize_executable

    try:
        return serialize_executable.deserialize_and_load(*pickle.loads(path.read_bytes()))
    except Exception:  # noqa: BLE001 - a damaged or foreign entry is compiled again
        return None


def _store(path: Path, program) -> None:
    """Write ``program`` to ``path`` whole (a temporary file renamed); a failure leaves no entry.

    A program that cannot be serialised (one with closed-over constants) is not kept.
    """
    from jax.experimental import serialize_executable

    try:
        data = pickle.dumps(serialize_executable.serialize(program))
    except (ValueError, NotImplementedError, pickle.PicklingError, TypeError):
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except OSError:
        pass


def path_of(name: str, key: str) -> Path | None:
    """The file of program ``name`` under ``key``, or ``None`` without a program folder."""
    root = folder()
    return None if root is None else root / f"{name}-{key}{SUFFIX}"


def is_kept(name: str, key: str) -> bool:
    """Whether program ``name`` under ``key`` was kept by an earlier run."""
    path = path_of(name, key)
    return path is not None and path.exists()


def compiled(name: str, key: str, fn: Callable, args: Sequence[Any]):
    """``(program, loaded)``: ``fn`` (a ``jax.jit`` function) compiled for ``args``.

    Loaded (``loaded`` true) when kept under ``key`` (``program_key``: of every Python-level input
    ``fn`` was built from, and of ``args``), else compiled and kept, unless JAX's compilation
    cache served the compilation (not whole: the module's docstring). Without a program folder
    (``folder``) this is ``fn.lower(*args).compile()``.
    """
    path = path_of(name, key)
    if path is None:
        return fn.lower(*args).compile(), False
    program = _load(path) if path.exists() else None
    if program is not None:
        return program, True
    path.unlink(missing_ok=True)  # an entry that did not load is not tried again
    _count_cache_hits()
    hits = _cache_hits[0]
    program = fn.lower(*args).compile()
    if _cache_hits[0] == hits:
        _store(path, program)
    return program, False
