"""Which airspace goes where: the sweep's batch over controller slices and devices.

Each controller gets its own slice of airspaces, so no airspace pays for another controller's
computation (a ``vmap`` over a ``switch`` would compute every branch). The slices are padded to a
multiple of the device count and interleaved so that every device holds an equal share of every
slice. The same (N, density, episode) draws the same airspace for every controller (its key
depends on those and the seed only), so the controllers are compared on identical episodes, and
a cell's result does not depend on which other cells are in the sweep.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import numpy as np

from jaxuam.sweep.spec import Density, SweepSpec


@dataclass(frozen=True)
class Batch:
    """Host-side description of the global batch (numpy arrays of length ``B``).

    ``local_sizes[c]`` airspaces of controller ``c`` sit on every device, one after the other;
    device ``d`` holds rows ``[d * L, (d + 1) * L)`` with ``L = sum(local_sizes)``.
    """

    keys: np.ndarray  # (B, 2) uint32 PRNG keys
    counts: np.ndarray  # (B, 4) int32: n_uavs, n_static, n_dynamic, n_ppz
    cell: np.ndarray  # (B,) index into spec.cells()
    episode: np.ndarray  # (B,) episode number within its cell
    valid: np.ndarray  # (B,) False for padding
    local_sizes: tuple[int, ...]
    n_devices: int


def episode_key(seed: int, n: int, density: Density, episode: int) -> np.ndarray:
    """The PRNG key of one airspace; independent of the controller and of the other cells."""
    key = jax.random.PRNGKey(seed)
    for v in (n, density.static, density.dynamic, density.ppz, episode):
        key = jax.random.fold_in(key, v)
    return np.asarray(key)


def build_batch(spec: SweepSpec, n_devices: int) -> Batch:
    """Lay out every cell's episodes over controller slices and devices."""
    cells = spec.cells()
    keys_of = {}
    for _, d, n in cells:
        if (d, n) not in keys_of:
            keys_of[(d, n)] = np.stack(
                [episode_key(spec.seed, n, d, e) for e in range(spec.episodes)]
            )
    per_ctrl = []
    for c in spec.controllers:
        idx = [i for i, cell in enumerate(cells) if cell[0] == c]
        cell_ids = np.repeat(np.array(idx), spec.episodes)
        episodes = np.tile(np.arange(spec.episodes), len(idx))
        keys = np.concatenate([keys_of[(cells[i][1], cells[i][2])] for i in idx])
        counts = np.repeat(
            np.array([[cells[i][2], cells[i][1].static, cells[i][1].dynamic, cells[i][1].ppz]
                      for i in idx], np.int32), spec.episodes, axis=0)
        local = math.ceil(len(cell_ids) / n_devices)
        pad = local * n_devices - len(cell_ids)
        valid = np.concatenate([np.ones(len(cell_ids), bool), np.zeros(pad, bool)])
        take = np.concatenate([np.arange(len(cell_ids)), np.full(pad, len(cell_ids) - 1)])
        per_ctrl.append((local, {"keys": keys[take], "counts": counts[take], "cell": cell_ids[take],
                                 "episode": episodes[take], "valid": valid}))
    rows = {"keys": [], "counts": [], "cell": [], "episode": [], "valid": []}
    for dev in range(n_devices):
        for local, arrays in per_ctrl:
            for name, arr in arrays.items():
                rows[name].append(arr[dev * local:(dev + 1) * local])
    return Batch(
        keys=np.concatenate(rows["keys"]).astype(np.uint32),
        counts=np.concatenate(rows["counts"]).astype(np.int32),
        cell=np.concatenate(rows["cell"]),
        episode=np.concatenate(rows["episode"]),
        valid=np.concatenate(rows["valid"]),
        local_sizes=tuple(p[0] for p in per_ctrl),
        n_devices=n_devices,
    )
