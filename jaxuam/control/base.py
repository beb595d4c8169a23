"""The controller protocol and the registry every controller joins.

A controller flies the UAVs of one airspace. It is two pure functions and some static fields:

* ``init(state, params) -> memory``: its memory at the start of an episode (any pytree whose
  leaves have the UAV axis first, so that a rollout can drop the slots of UAVs that have ended:
  ``jaxuam.evaluation.compaction``; ``()`` for a controller without memory);
* ``act(weights, memory, state, obs, params) -> (action, memory)``: ``action`` (U, 2) in
  [-1, 1] per UAV (the environment scales it to +-0.3 g); ``weights`` are its traced parameters
  (a policy's network parameters; ``None`` for the baselines), so one compiled rollout serves
  every policy of the same architecture.

``obs`` is the observation in ``obs_layout`` (the rollout engine builds it in the layout the
controller asks for; ``None``: any layout, the controller reads the state). The baselines see the
whole state, as a ground station with surveillance would; a policy sees only its observation.

A controller that needs the airspace's static limits (the planner: its size; every baseline:
the neighbour grids) declares a field ``limits``; the rollout engine fills it in before flying
(``bind_limits``). On neighbour grids the rollout checks the far grid (``guidance.intruders(...,
"far")``) for an overflow at every step, unless the controller declares ``far_grid = False``: it
never reads that grid (``reads_far_grid``).

A sustained-demand run (``jaxuam.evaluation.demand``) gives each new flight of a slot the memory
``flight_memory`` computes for it: ``init_flights(state, params, origin, dest)`` where the
controller has one (the planner: one route graph for every flight), else ``init`` of the airspace
with those flights as its UAVs. Either way a UAV's memory may depend only on its own flight and
the map, not on the other UAVs.

``register`` adds a controller to ``REGISTRY`` under its name; ``make_controller`` builds one.
Every module of the ``jaxuam.control`` package is imported when the package is, so a new
controller is one file that calls ``register`` (plus its test).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import jax
import jax.numpy as jnp

from jaxuam import registry
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvParams

Memory = Any
"""A controller's memory between steps: any pytree, the UAV axis first in every leaf."""


class Controller(Protocol):
    """What the rollout engine needs of a controller (see the module docstring)."""

    name: str
    obs_layout: str | None

    def init(self, state: AirspaceState, params: EnvParams) -> Memory:
        """Memory at the start of an episode, for one airspace."""

    def act(self, weights: Any, memory: Memory, state: AirspaceState, obs: jax.Array,
            params: EnvParams) -> tuple[jax.Array, Memory]:
        """(U, 2) actions in [-1, 1] for one airspace, and the new memory."""


@dataclass(frozen=True)
class Stateless:
    """A controller without memory or weights, from ``fn(state, obs, params, limits) -> action``.

    ``limits``: the airspace's ``EnvLimits`` (bound by the rollout engine; ``None`` until then:
    a baseline then checks pairs densely).
    """

    name: str
    fn: Callable[[AirspaceState, jax.Array, EnvParams, Any], jax.Array]
    obs_layout: str | None = None
    limits: Any = None
    far_grid: bool = True

    def init(self, state: AirspaceState, params: EnvParams) -> Memory:
        """No memory."""
        del state, params
        return ()

    def act(self, weights: Any, memory: Memory, state: AirspaceState, obs: jax.Array,
            params: EnvParams) -> tuple[jax.Array, Memory]:
        """``fn``'s action; the memory stays empty."""
        del weights
        return self.fn(state, obs, params, self.limits), memory


@dataclass(frozen=True)
class Entry:
    """A registered controller.

    Attributes:
        name: its name on the command line and in tables.
        build: ``build(policy) -> (controller, weights)``; ``policy`` is a loaded policy
            (``jaxuam.runtime.runio.Policy``) for controllers that need one, else ``None``.
        description: one line for ``--help`` and the README.
        colour: its matplotlib colour in every figure.
        rank: position in default lists (the sweep's default controllers, figure legends).
        needs_policy: whether ``build`` needs a trained policy.
    """

    name: str
    build: Callable[[Any], tuple[Controller, Any]]
    description: str
    colour: str
    rank: int
    needs_policy: bool = False


REGISTRY: dict[str, Entry] = {}
"""Every controller by name (filled by the modules of ``jaxuam.control`` as they are imported)."""


def register(entry: Entry) -> Entry:
    """Add ``entry`` to ``REGISTRY``; a second registration under the same name is an error."""
    return registry.add(REGISTRY, entry.name, entry, "controller")


def register_stateless(fn: Callable, *, name: str, description: str, colour: str,
                       rank: int, far_grid: bool = True) -> Entry:
    """Register ``fn(state, obs, params, limits) -> action``: a controller without memory.

    ``far_grid``: ``fn`` may read the far neighbour grid (see the module docstring).
    """
    controller = Stateless(name, fn, far_grid=far_grid)
    return register(Entry(name, lambda _policy: (controller, None), description, colour, rank))


def reads_far_grid(controller: Controller) -> bool:
    """Whether ``controller`` may read the far neighbour grid (``far_grid``; by default yes)."""
    return bool(getattr(controller, "far_grid", True))


def bind_limits(controller: Controller, limits: Any) -> Controller:
    """``controller`` with its ``limits`` field set, if it has one (else unchanged)."""
    if dataclasses.is_dataclass(controller) and any(
            f.name == "limits" for f in dataclasses.fields(controller)):
        return dataclasses.replace(controller, limits=limits)
    return controller


def flight_memory(controller: Controller, state: AirspaceState, params: EnvParams,
                  origin: jax.Array, dest: jax.Array) -> Memory:
    """Memory (F-leading) of F flights from ``origin`` to ``dest`` (F, 2) m in airspace ``state``.

    ``controller.init_flights`` if it has one, else ``init`` of ``state`` with those F flights
    as its UAVs (flying from their origins, at rest).
    """
    if hasattr(controller, "init_flights"):
        return controller.init_flights(state, params, origin, dest)
    flights = state.replace(pos=origin, vel=jnp.zeros_like(origin), origin=origin, dest=dest,
                            status=jnp.zeros(origin.shape[:1], jnp.int32))  # FLYING
    return controller.init(flights, params)


def controller_names() -> tuple[str, ...]:
    """Registered controller names, by rank."""
    return tuple(e.name for e in sorted(REGISTRY.values(), key=lambda e: (e.rank, e.name)))


def make_controller(name: str, policy: Any = None) -> tuple[Controller, Any]:
    """Build the controller ``name``: ``(controller, weights)``.

    Raises:
        ValueError: an unknown name, or a controller that needs a policy built without one.
    """
    entry = registry.find(REGISTRY, name, "controller", controller_names())
    if entry.needs_policy and policy is None:
        raise ValueError(f"controller {name!r} needs a trained policy")
    return entry.build(policy)
