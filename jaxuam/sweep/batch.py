"""Which airspace goes where: the sweep's batch over UAV classes, controller slices and devices.

Each controller gets its own slice of airspaces, so no airspace pays for another controller's
computation (a ``vmap`` over a ``switch`` would compute every branch), and within it each UAV
class (``SweepSpec.uav_classes``) its own: an airspace of 3 UAVs is not padded to the sweep's 64.
The slices are padded to a multiple of the device count and interleaved so that every device
holds an equal share of every slice. The same (N, density, episode) draws the same airspace for
every controller (its key depends on those and the seed only), so the controllers are compared on
identical episodes, and a cell's result does not depend on which other cells are in the sweep (up
to the last float bits of distances and returns, which the padded shapes can change). On every
device the slices of one class hold the same episodes in the same order, so the sweep resets
them once for all controllers.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import numpy as np

from jaxuam.sweep.spec import Density, SweepSpec


@dataclass(frozen=True)
class UavClass:
    """One UAV class of the batch: its slot count and each controller slice's airspaces per device."""

    max_uavs: int
    local: int


@dataclass(frozen=True)
class Batch:
    """Host-side description of the global batch (numpy arrays of length ``B``).

    On every device, for each UAV class (ascending) and in it for each controller, one
    slice of ``UavClass.local`` airspaces, one after the other: slice ``g * n_controllers + c``.
    """

    keys: np.ndarray  # (B, 2) uint32 PRNG keys
    counts: np.ndarray  # (B, 4) int32: n_uavs, n_static, n_dynamic, n_ppz
    cell: np.ndarray  # (B,) index into spec.cells()
    episode: np.ndarray  # (B,) episode number within its cell
    valid: np.ndarray  # (B,) False for padding
    classes: tuple[UavClass, ...]
    n_controllers: int
    n_devices: int

    @property
    def per_device(self) -> int:
        """Airspaces on each device."""
        return self.n_controllers * sum(g.local for g in self.classes)

    def slice_rows(self, index: int) -> np.ndarray:
        """Global row indices of slice ``index`` (every device's share)."""
        sizes = [g.local for g in self.classes for _ in range(self.n_controllers)]
        start = int(np.sum(sizes[:index]))
        return np.concatenate([np.arange(d * self.per_device + start,
                                         d * self.per_device + start + sizes[index])
                               for d in range(self.n_devices)])


def _cell_key(seed: int, n: int, density: Density) -> jax.Array:
    """The key the episodes of one (N, density) are folded from."""
    key = jax.random.PRNGKey(seed)
    for v in (n, density.static, density.dynamic, density.ppz):
        key = jax.random.fold_in(key, v)
    return key


def episode_key(seed: int, n: int, density: Density, episode: int) -> np.ndarray:
    """The PRNG key of one airspace; independent of the controller and of the other cells."""
    return np.asarray(jax.random.fold_in(_cell_key(seed, n, density), episode))


def episode_keys(seed: int, n: int, density: Density, episodes: int) -> np.ndarray:
    """(episodes, 2) ``episode_key`` of episodes ``0 .. episodes - 1`` of one cell, in one call."""
    fold = jax.vmap(jax.random.fold_in, in_axes=(None, 0))
    return np.asarray(fold(_cell_key(seed, n, density), np.arange(episodes, dtype=np.uint32)))


def _slice_cells(spec: SweepSpec, cells: list, controller: str, uav_class: int) -> list[int]:
    """Indices into ``cells`` of one controller's cells in one UAV class, in order."""
    return [i for i, (c, _, n) in enumerate(cells) if c == controller and spec.uav_class(n) == uav_class]


def _padding(n_rows: int, n_devices: int) -> int:
    """Copies of a slice's last airspace that make its ``n_rows`` a multiple of the devices."""
    return -n_rows % n_devices


def slice_flights(spec: SweepSpec, n_devices: int) -> list[int]:
    """UAV flights of every slice of ``build_batch``'s layout (in slice order), padding included."""
    cells, flights = spec.cells(), []
    for u in spec.uav_classes:
        for c in spec.controllers:
            ns = [cells[i][2] for i in _slice_cells(spec, cells, c, u)]
            pad = _padding(sum(spec.episodes_of(n) for n in ns), n_devices)
            flights.append(sum(n * spec.episodes_of(n) for n in ns) + pad * ns[-1])
    return flights


Episode = tuple[Density, int, int]
"""One (density, N, episode) of a sweep: the same airspace for every controller."""


def _controller_slice(spec: SweepSpec, cells: list, controller: str, uav_class: int,
                      keys_of: dict, n_devices: int, only: set[Episode] | None = None,
                      ) -> tuple[int, dict[str, np.ndarray]] | None:
    """The airspaces of one controller in one UAV class: (airspaces per device, arrays).

    Padded to a multiple of the devices with copies of the last airspace. ``only``: keep just
    these episodes (``None`` when none of the class's is among them).
    """
    idx = _slice_cells(spec, cells, controller, uav_class)
    per_cell = np.array([spec.episodes_of(cells[i][2]) for i in idx])
    cell_ids = np.repeat(np.array(idx), per_cell)
    episodes = np.concatenate([np.arange(e) for e in per_cell])
    keys = np.concatenate([keys_of[(cells[i][1], cells[i][2])] for i in idx])
    counts = np.repeat(np.array([[cells[i][2], cells[i][1].static, cells[i][1].dynamic,
                                  cells[i][1].ppz] for i in idx], np.int32), per_cell, axis=0)
    if only is not None:
        keep = np.array([(cells[c][1], cells[c][2], int(e)) in only
                         for c, e in zip(cell_ids, episodes, strict=True)], bool)
        if not keep.any():
            return None
        cell_ids, episodes, keys, counts = (a[keep] for a in (cell_ids, episodes, keys, counts))
    pad = _padding(len(cell_ids), n_devices)
    local = (len(cell_ids) + pad) // n_devices
    valid = np.concatenate([np.ones(len(cell_ids), bool), np.zeros(pad, bool)])
    take = np.concatenate([np.arange(len(cell_ids)), np.full(pad, len(cell_ids) - 1)])
    return local, {"keys": keys[take], "counts": counts[take], "cell": cell_ids[take],
                   "episode": episodes[take], "valid": valid}


def build_batch(spec: SweepSpec, n_devices: int, only: set[Episode] | None = None) -> Batch:
    """Lay out every cell's episodes over UAV classes, controller slices and devices.

    ``only``: just these (density, N, episode), for every controller (a redo of some
    airspaces); the classes without any are left out.
    """
    cells = spec.cells()
    keys_of = {}
    for _, d, n in cells:
        if (d, n) not in keys_of:
            keys_of[(d, n)] = episode_keys(spec.seed, n, d, spec.episodes_of(n))
    classes, slices = [], []
    for u in spec.uav_classes:
        parts = [_controller_slice(spec, cells, c, u, keys_of, n_devices, only)
                 for c in spec.controllers]
        if parts[0] is None:
            continue
        classes.append(UavClass(u, parts[0][0]))
        slices += parts
    rows = {"keys": [], "counts": [], "cell": [], "episode": [], "valid": []}
    for dev in range(n_devices):
        for local, arrays in slices:
            for name, arr in arrays.items():
                rows[name].append(arr[dev * local:(dev + 1) * local])
    return Batch(
        keys=np.concatenate(rows["keys"]).astype(np.uint32),
        counts=np.concatenate(rows["counts"]).astype(np.int32),
        cell=np.concatenate(rows["cell"]),
        episode=np.concatenate(rows["episode"]),
        valid=np.concatenate(rows["valid"]),
        classes=tuple(classes),
        n_controllers=len(spec.controllers),
        n_devices=n_devices,
    )
