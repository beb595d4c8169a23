"""Run-folder files: atomic writes, msgpack checkpoints and policies, the metrics CSV.

Nothing here unpickles: checkpoints and policies are ``flax.serialization`` msgpack with a JSON
file beside them. Every file is written to a temporary file and moved into place with
``os.replace``, so a run killed at any moment leaves either the old file or the new one.
"""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization

POLICY_FORMAT = "jaxuam-policy-1"
"""Identifies a policy file's layout; bumped if the observation or action layout ever changes."""


class RunError(Exception):
    """A run folder, checkpoint or policy that cannot be used (the CLI exits with status 2)."""


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, then replace)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def _json_default(x: Any) -> Any:
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x)}")


def read_json(path: Path) -> Any:
    """Read a JSON file; a missing or corrupt file raises ``RunError``."""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError as err:
        raise RunError(f"missing file {path}") from err
    except (OSError, ValueError) as err:
        raise RunError(f"cannot read {path}: {err}") from err


def write_csv(path: Path, rows: list[dict]) -> None:
    """Write ``rows`` (dicts with the same keys) as CSV, atomically."""
    buf = io.StringIO()
    if rows:
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def save_checkpoint(path: Path, state: Any, meta: dict) -> None:
    """Save a training state pytree and a JSON-able ``meta`` dict in one msgpack file."""
    payload = {
        "state": serialization.to_state_dict(jax.device_get(state)),
        "meta": json.dumps(meta, default=_json_default),
    }
    atomic_write_bytes(path, serialization.msgpack_serialize(payload))


def load_checkpoint(path: Path, template: Any) -> tuple[Any, dict]:
    """Load a checkpoint saved by ``save_checkpoint`` into the structure of ``template``."""
    try:
        payload = serialization.msgpack_restore(Path(path).read_bytes())
        state = serialization.from_state_dict(template, payload["state"])
        meta = json.loads(payload["meta"])
    except FileNotFoundError as err:
        raise RunError(f"no checkpoint at {path}") from err
    except Exception as err:  # msgpack / structure errors: the file is corrupt or foreign
        raise RunError(
            f"checkpoint {path} is corrupt or does not match this configuration: {err}"
        ) from err
    _check_shapes(template, state, path)
    return state, meta


def _check_shapes(template: Any, state: Any, path: Path) -> None:
    t_leaves, _ = jax.tree_util.tree_flatten(template)
    s_leaves, _ = jax.tree_util.tree_flatten(state)
    for t, s in zip(t_leaves, s_leaves, strict=True):
        if np.shape(t) != np.shape(s):
            raise RunError(
                f"checkpoint {path} does not match this configuration "
                f"(array of shape {np.shape(s)} where {np.shape(t)} is expected)"
            )


def save_policy(run_dir: Path, actor_params: Any, meta: dict) -> None:
    """Write ``policy.msgpack`` (actor parameters) and ``policy.json`` (layout and provenance)."""
    run_dir = Path(run_dir)
    atomic_write_bytes(run_dir / "policy.msgpack", serialization.to_bytes(jax.device_get(actor_params)))
    write_json(run_dir / "policy.json", {"format": POLICY_FORMAT, **meta})


def load_policy_meta(path: Path) -> dict:
    """Read and check ``policy.json`` of a run folder (or of the folder holding it)."""
    path = Path(path)
    meta_path = path / "policy.json" if path.is_dir() else path
    meta = read_json(meta_path)
    if not isinstance(meta, dict) or meta.get("format") != POLICY_FORMAT:
        raise RunError(f"{meta_path} is not a jaxuam policy (format {POLICY_FORMAT!r} expected)")
    return meta


def load_policy(path: Path, template: Any) -> tuple[Any, dict]:
    """Load the actor parameters and metadata of a run folder's policy into ``template``."""
    path = Path(path)
    run_dir = path if path.is_dir() else path.parent
    meta = load_policy_meta(run_dir)
    try:
        params = serialization.from_bytes(template, (run_dir / "policy.msgpack").read_bytes())
    except FileNotFoundError as err:
        raise RunError(f"no policy.msgpack in {run_dir}") from err
    except Exception as err:
        raise RunError(f"{run_dir / 'policy.msgpack'} is corrupt or has another shape: {err}") from err
    _check_shapes(template, params, run_dir / "policy.msgpack")
    return params, meta


def load_actor(run_dir: Path) -> tuple[Any, tuple[int, ...], dict]:
    """Load a run folder's policy as (actor parameters, hidden layer widths, metadata).

    Raises ``RunError`` for a missing folder or file, a corrupt file, or a policy whose observation
    or action layout is not this simulator's.
    """
    import jax.numpy as jnp

    from jaxuam.agents.networks import Actor
    from jaxuam.config import ACTION_SIZE, OBS_SIZE

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunError(f"no run folder {run_dir}")
    meta = load_policy_meta(run_dir)
    if meta.get("obs_size") != OBS_SIZE or meta.get("action_size") != ACTION_SIZE:
        raise RunError(f"policy of {run_dir} expects observations of size {meta.get('obs_size')} and "
                       f"actions of size {meta.get('action_size')}; this simulator has {OBS_SIZE} "
                       f"and {ACTION_SIZE}")
    try:
        hidden = tuple(int(w) for w in meta["hidden"])
    except (KeyError, TypeError, ValueError) as err:
        raise RunError(f"{run_dir / 'policy.json'} has no valid 'hidden' layer list: {err}") from err
    template = Actor(hidden=hidden).init(jax.random.PRNGKey(0), jnp.zeros((1, OBS_SIZE)))
    params, _ = load_policy(run_dir, template)
    return params, hidden, meta
