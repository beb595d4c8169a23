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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization

from jaxuam.errors import UserError

POLICY_FORMAT = "jaxuam-policy-2"
"""Identifies a policy file's format: ``obs_layout`` names the observation layout it was trained on
(``jaxuam-policy-1`` files predate layouts and were all trained on the paper's)."""

POLICY_FORMATS = ("jaxuam-policy-1", POLICY_FORMAT)
"""Policy formats this version reads, oldest first."""


PRETRAINED_DIR = Path(__file__).resolve().parent.parent / "pretrained"
"""The shipped policy (``policy.msgpack`` + ``policy.json``; how it was made: ``PROVENANCE.md``)."""


class RunError(UserError):
    """A run folder, checkpoint or policy that cannot be used (the CLI exits with status 2)."""


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, then replace).

    The file gets the permissions of any newly created file, ``0o666 & ~umask`` (``tempfile.mkstemp``
    would make it 0600 whatever the umask): the temporary file is opened with mode 0o666 and the
    kernel applies the process umask (and a default ACL, if the folder has one) at creation, so
    the umask is never changed, even for a moment.
    """
    path = Path(path)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):  # a fresh random name each try; a clash is all but impossible
        tmp = str(path.parent / f".{path.name}.{os.urandom(6).hex()}.tmp")
        try:
            fd = os.open(tmp, flags, 0o666)
            break
        except FileExistsError:
            continue
    else:
        raise FileExistsError(f"no free temporary file name next to {path}")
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
    """Write ``rows`` as CSV, atomically.

    The columns are every key of any row, in the order they first appear; a row without one
    leaves it blank (a run resumed by a version that logs a new metric).
    """
    buf = io.StringIO()
    if rows:
        columns = list(dict.fromkeys(k for row in rows for k in row))
        writer = csv.DictWriter(buf, fieldnames=columns, restval="")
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
            f"checkpoint {path} is corrupt or does not match this configuration: {_one_line(err)}"
        ) from err
    _check_shapes(template, state, path)
    return state, meta


def _check_shapes(template: Any, state: Any, path: Path) -> None:
    """``RunError`` unless ``state`` has ``template``'s structure, and each array its shape and dtype.

    ``template``'s leaves may be arrays or ``jax.ShapeDtypeStruct``.
    """
    t_leaves, t_def = jax.tree_util.tree_flatten(template)
    s_leaves, s_def = jax.tree_util.tree_flatten(state)
    if t_def != s_def:
        raise RunError(f"{path} does not match this configuration (it holds other arrays)")
    for t, s in zip(t_leaves, s_leaves, strict=True):
        shape, dtype = tuple(getattr(t, "shape", np.shape(t))), np.dtype(getattr(t, "dtype", None)
                                                                       or np.asarray(t).dtype)
        if np.shape(s) != shape:
            raise RunError(
                f"checkpoint {path} does not match this configuration "
                f"(array of shape {np.shape(s)} where {shape} is expected)"
            )
        if np.asarray(s).dtype != dtype:
            raise RunError(f"{path} does not match this configuration (an array of "
                           f"{np.asarray(s).dtype} where {dtype} is expected)")


def save_policy(run_dir: Path, actor_params: Any, meta: dict) -> None:
    """Write ``policy.msgpack`` (actor parameters) and ``policy.json`` (layout and provenance)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(run_dir / "policy.msgpack", serialization.to_bytes(jax.device_get(actor_params)))
    write_json(run_dir / "policy.json", {"format": POLICY_FORMAT, **meta})


def load_policy_meta(path: Path) -> dict:
    """Read and check ``policy.json`` of a run folder (or of the folder holding it).

    A ``jaxuam-policy-1`` file is read as the paper layout it was trained on (``obs_layout``
    then held a description; it moves to ``obs_fields``).
    """
    path = Path(path)
    meta_path = path / "policy.json" if path.is_dir() else path
    meta = read_json(meta_path)
    if not isinstance(meta, dict) or meta.get("format") not in POLICY_FORMATS:
        raise RunError(f"{meta_path} is not a jaxuam policy (format {' or '.join(POLICY_FORMATS)} "
                       "expected)")
    if meta["format"] == POLICY_FORMATS[0]:
        meta = {**meta, "format": POLICY_FORMAT, "obs_layout": "paper",
                "obs_fields": meta.get("obs_layout")}
    return meta


def load_policy(path: Path, template: Any) -> tuple[Any, dict]:
    """Load the actor parameters and metadata of a run folder's policy into ``template``.

    ``template``'s leaves may be ``jax.ShapeDtypeStruct`` (``PolicyNet.shapes``): the file is then
    read and checked without starting JAX, and the parameters come back as numpy arrays.
    """
    path = Path(path)
    run_dir = path if path.is_dir() else path.parent
    meta = load_policy_meta(run_dir)
    try:
        raw = serialization.msgpack_restore((run_dir / "policy.msgpack").read_bytes())
        params = serialization.from_state_dict(template, raw)
    except FileNotFoundError as err:
        raise RunError(f"no policy.msgpack in {run_dir}") from err
    except Exception as err:
        raise RunError(f"{run_dir / 'policy.msgpack'} is corrupt or has another shape: "
                       f"{_one_line(err)}") from err
    _check_shapes(template, params, run_dir / "policy.msgpack")
    return params, meta


def _one_line(err: Exception) -> str:
    """An exception's message on one line (for a refusal), cut to a readable length."""
    text = " ".join(str(err).split())
    return text if len(text) <= 200 else text[:197] + "..."


@dataclass(frozen=True)
class Policy:
    """A trained actor loaded from a run folder.

    Attributes:
        params: the actor's variables (a pytree; with its observation statistics if it has them).
        net: what the network is (``jaxuam.agents.networks.PolicyNet``).
        meta: the whole ``policy.json``.
        source: the folder it came from.
    """

    params: Any
    net: Any
    meta: dict
    source: Path

    @property
    def hidden(self) -> tuple[int, ...]:
        """Hidden-layer widths."""
        return self.net.hidden

    @property
    def obs_layout(self) -> str:
        """The observation layout it was trained on."""
        return self.net.obs_layout


def load_policy_dir(run_dir: Path, obs_layout: str | None = None) -> Policy:
    """Load a run folder's policy, checked against the layout ``obs_layout`` it must fly with.

    Raises ``RunError`` for a missing folder or file, a corrupt file, an unknown layout, or a
    layout (or size) other than ``obs_layout``'s (when given).
    """
    from jaxuam.agents.networks import PolicyNet, short_repr
    from jaxuam.config import ACTION_SIZE
    from jaxuam.layouts import OBS_LAYOUTS

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunError(f"no run folder {run_dir}")
    meta = load_policy_meta(run_dir)
    layout = meta.get("obs_layout")
    if not isinstance(layout, str) or layout not in OBS_LAYOUTS:
        raise RunError(f"policy of {run_dir} was trained on observation layout {short_repr(layout)}, "
                       f"which this simulator does not have ({', '.join(OBS_LAYOUTS)})")
    size = OBS_LAYOUTS[layout].size
    if meta.get("obs_size") != size or meta.get("action_size") != ACTION_SIZE:
        raise RunError(f"policy of {run_dir} expects observations of size "
                       f"{short_repr(meta.get('obs_size'))} and actions of size "
                       f"{short_repr(meta.get('action_size'))}; layout {layout!r} of this "
                       f"simulator has {size} and {ACTION_SIZE}")
    if obs_layout is not None and layout != obs_layout:
        raise RunError(f"policy of {run_dir} was trained on observation layout {layout!r}; this "
                       f"environment uses {obs_layout!r}")
    try:
        net = PolicyNet.from_meta(meta)
    except ValueError as err:
        raise RunError(f"{run_dir / 'policy.json'} does not describe a network: {err}") from err
    params, _ = load_policy(run_dir, net.shapes())
    return Policy(params, net, meta, run_dir)
