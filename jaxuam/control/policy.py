"""``ddpg``: the trained actor network (the paper's method) as a controller.

It sees only its observation, in the layout it was trained on (``obs_layout``); the rollout
engine builds that observation, and a policy whose layout the environment does not have is
refused when it is loaded (``jaxuam.runtime.runio.load_policy_dir``).

A layout that shows a flight plan (``ObsLayout.needs_plan``: ``"route"``) gets one: when an
episode starts the controller files every UAV's plan, the ``planner``'s shortest route around
every zone (``Planner.init``), keeps it as its memory, and writes its next waypoints into the
observation before the network reads it (``jaxuam.airspace.plan``). It flies by the network
alone; the plan is information, not control.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax

from jaxuam.agents.networks import Actor, PolicyNet
from jaxuam.airspace.plan import with_plan
from jaxuam.airspace.sensing import world_action
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvLimits, EnvParams
from jaxuam.control.base import Entry, Memory, register
from jaxuam.control.planner import Planner, advance
from jaxuam.layouts import ObsLayout, get_layout


def read_plan(layout: ObsLayout, obs: jax.Array, plan: Memory, pos: jax.Array,
              dest: jax.Array, params: EnvParams, where: jax.Array) -> tuple[jax.Array, Memory]:
    """(``obs`` with ``plan``'s next waypoints in its plan fields, the plan moved on).

    ``plan`` is a planner's memory, ``(waypoints (U, W, 2), next (U,))``; its next waypoints move
    on to ``pos`` (U, 2) first. Only the rows ``where`` (U,) is true change. One airspace; the
    trainer vmaps it over its airspaces.
    """
    waypoints, nxt = plan
    nxt = advance(waypoints, nxt, pos)
    obs = with_plan(layout, obs, pos, dest, waypoints, nxt, params.sensing.position_scale_m,
                    where)
    return obs, (waypoints, nxt)


@dataclass(frozen=True)
class PolicyController:
    """A deterministic actor network ``obs -> action``; its variables are the weights.

    ``limits`` (bound by the rollout engine) is needed only by a layout that shows a plan. It
    reads no neighbour grid of its own (``far_grid``): its observation is the environment's.
    """

    net: PolicyNet
    name: str = "ddpg"
    limits: EnvLimits | None = None
    far_grid: bool = False

    @property
    def obs_layout(self) -> str:
        """The layout the network reads (the engine builds the observation in it)."""
        return self.net.obs_layout

    @property
    def actor(self) -> Actor:
        """The flax module (its variables come in as ``weights``)."""
        return self.net.module()

    def init(self, state: AirspaceState, params: EnvParams) -> Memory:
        """Every UAV's filed plan if the layout shows one (the planner's routes), else none."""
        if not get_layout(self.obs_layout).needs_plan:
            return ()
        return Planner(limits=self.limits).init(state, params)

    def init_flights(self, state: AirspaceState, params: EnvParams, origin: jax.Array,
                     dest: jax.Array) -> Memory:
        """``init``'s memory for F flights (F, 2) m (``control.base.flight_memory``)."""
        if not get_layout(self.obs_layout).needs_plan:
            return ()
        return Planner(limits=self.limits).init_flights(state, params, origin, dest)

    def observe(self, memory: Memory, state: AirspaceState, obs: jax.Array,
                params: EnvParams) -> tuple[jax.Array, Memory]:
        """(what the network reads, the memory moved on).

        ``obs`` with the plan's next waypoints (moved on to the UAVs' positions) in its plan
        fields; ``obs`` itself if the layout shows no plan.
        """
        layout = get_layout(self.obs_layout)
        if not layout.needs_plan:
            return obs, memory
        return read_plan(layout, obs, memory, state.pos, state.dest, params, state.active)

    def act(self, weights: Any, memory: Memory, state: AirspaceState, obs: jax.Array,
            params: EnvParams) -> tuple[jax.Array, Memory]:
        """The greedy action of the actor for every UAV's observation (``observe``), world frame."""
        obs, memory = self.observe(memory, state, obs, params)
        return world_action(self.obs_layout, state, self.actor.apply(weights, obs)), memory


def _build(policy) -> tuple[PolicyController, Any]:
    return PolicyController(policy.net), policy.params


register(Entry("ddpg", _build, "the trained DDPG actor network (the paper's method)",
               colour="tab:blue", rank=0, needs_policy=True))
