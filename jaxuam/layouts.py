"""Observation layouts: the type that describes one, and the registry that names them.

A layout (``ObsLayout``) names its fields, their widths and bounds, and holds the function that
encodes them inside ``jit``. ``EnvLimits.obs_layout`` picks one by name from ``OBS_LAYOUTS``. A
layout is registered by the module that holds its encoder (``register_layout``): the paper's in
``jaxuam.airspace.sensing``, the radar's in ``jaxuam.airspace.radar``, the route's (radar plus the
flight plan) in ``jaxuam.airspace.plan``; the plain reference model
(``jaxuam.reference``) registers an encoder under the same name, and a test checks that both know
the same names. This module imports nothing of the simulator, so the configuration can name
layouts without importing the simulator.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from jaxuam import registry


@dataclass(frozen=True)
class ObsField:
    """One named group of observation values: ``width`` values, each in ``[-bound, bound]``.

    ``bound`` is a number, or ``"dest"``: the destination-vector bound that depends on the
    airspace size (``ObsLayout.bounds``).
    """

    name: str
    width: int
    bound: float | str
    meaning: str


@dataclass(frozen=True)
class SlotSet:
    """A field made of ``slots`` interchangeable slots, each holding the named ``values``.

    The value ``"present"`` is the slot's 1 / 0 presence flag (the mask of empty slots); a
    permutation-invariant network reads the field as a set (``jaxuam.agents.networks``).
    """

    field: str
    slots: int
    values: tuple[str, ...]

    @property
    def width(self) -> int:
        """Values per slot."""
        return len(self.values)

    @property
    def present(self) -> int:
        """Index of the presence flag inside a slot."""
        return self.values.index("present")


@dataclass(frozen=True)
class ObsLayout:
    """An observation layout: its fields in order and the function that encodes them.

    ``encode(state, sensed, params, limits) -> (U, size)`` runs inside ``jit``; ``sense`` zeroes
    absent UAVs' rows afterwards. ``sets`` names the fields that are sets of slots.
    ``to_world(state, action) -> action`` turns a policy's (U, 2) action from the frame its
    observation is in (``action_frame``, in words) into the world frame the environment steps in
    (identity for a world-frame layout): a policy that sees the world turned must steer in the
    same turned frame. ``from_world(state, action)`` is its inverse (a teacher's world-frame
    action turned into the policy's frame, ``jaxuam.training.teacher``).

    ``plan_fields`` names the fields, one per waypoint, that a UAV's filed flight plan fills
    (``jaxuam.airspace.plan``): ``encode`` alone reads the direct route (the destination), and
    whoever holds the plan (the policy controller, the trainer) writes its waypoints over them.
    """

    name: str
    fields: tuple[ObsField, ...]
    encode: Callable[[Any, Any, Any, Any], Any]
    sets: tuple[SlotSet, ...] = ()
    to_world: Callable[[Any, Any], Any] = lambda state, action: action
    from_world: Callable[[Any, Any], Any] = lambda state, action: action
    action_frame: str = "world frame"
    plan_fields: tuple[str, ...] = ()

    @property
    def size(self) -> int:
        """Values per UAV."""
        return sum(f.width for f in self.fields)

    @property
    def needs_plan(self) -> bool:
        """Whether some of its values come from a flight plan (``plan_fields``)."""
        return bool(self.plan_fields)

    @property
    def slices(self) -> dict[str, slice]:
        """Where each field sits in the observation vector."""
        out, start = {}, 0
        for f in self.fields:
            out[f.name] = slice(start, start + f.width)
            start += f.width
        return out

    @property
    def names(self) -> tuple[str, ...]:
        """One name per value: ``dest_x``, ``dest_y``; ``dest_dist``; ``obstacles0_rel_x``, ...

        A field of one value is its name, of two ``_x`` / ``_y``, a set ``<field><slot>_<value>``,
        anything else ``<field>_<i>``.
        """
        sets = {s.field: s for s in self.sets}
        out: list[str] = []
        for f in self.fields:
            if f.name in sets:
                ss = sets[f.name]
                out += [f"{f.name}{k}_{v}" for k in range(ss.slots) for v in ss.values]
            elif f.width == 1:
                out.append(f.name)
            else:
                suffixes = ("x", "y") if f.width == 2 else tuple(str(i) for i in range(f.width))
                out += [f"{f.name}_{s}" for s in suffixes]
        return tuple(out)

    def bounds(self, area_m: float, params) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) float32 bounds of every value, for ``area_m`` and ``params``.

        The destination vector ``(dest - pos) / position_scale_m``: the destination lies inside
        ``[0, area_m]^2``, a flying UAV too except on the step that ends it by exiting, which moves
        it at most ``max_speed_mps * dt_s`` past the border (the trapezoidal step moves
        ``(|v| + |v'|) / 2 * dt``), so ``|d_f| <= sqrt(2) (area_m + v_max dt) / scale``, a bound
        on the norm and hence on each component.
        """
        ph, se = params.physics, params.sensing
        reach_m = area_m + float(ph.max_speed_mps) * float(ph.dt_s)
        dest_bound = math.sqrt(2.0) * reach_m / float(se.position_scale_m)
        high = np.concatenate([
            np.full(f.width, dest_bound if f.bound == "dest" else f.bound, np.float32)
            for f in self.fields
        ])
        return -high, high

    def describe(self) -> list[str]:
        """One line per field (``policy.json`` records it)."""
        return [f"{f.name} ({f.width}): {f.meaning}" for f in self.fields]


OBS_LAYOUTS: dict[str, ObsLayout] = {}
"""Every registered observation layout by name (``register_layout``)."""


def register_layout(layout: ObsLayout) -> ObsLayout:
    """Add ``layout`` to ``OBS_LAYOUTS`` under its name; ``ValueError`` if the name is taken."""
    return registry.add(OBS_LAYOUTS, layout.name, layout, "observation layout")


def get_layout(name: str) -> ObsLayout:
    """The layout registered as ``name``; ``ValueError`` naming the known ones otherwise."""
    return registry.find(OBS_LAYOUTS, name, "obs_layout", sorted(OBS_LAYOUTS))
