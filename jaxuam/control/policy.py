"""``ddpg``: the trained actor network (the paper's method) as a controller.

It sees only its observation, in the layout it was trained on (``obs_layout``); the rollout
engine builds that observation, and a policy whose layout the environment does not have is
refused when it is loaded (``jaxuam.runtime.runio.load_policy_dir``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax

from jaxuam.agents.networks import Actor, PolicyNet
from jaxuam.airspace.sensing import world_action
from jaxuam.airspace.state import AirspaceState
from jaxuam.config import EnvParams
from jaxuam.control.base import Entry, Memory, register


@dataclass(frozen=True)
class PolicyController:
    """A deterministic actor network ``obs -> action``; its variables are the weights."""

    net: PolicyNet
    name: str = "ddpg"

    @property
    def obs_layout(self) -> str:
        """The layout the network reads (the engine builds the observation in it)."""
        return self.net.obs_layout

    @property
    def actor(self) -> Actor:
        """The flax module (its variables come in as ``weights``)."""
        return self.net.module()

    def init(self, state: AirspaceState, params: EnvParams) -> Memory:
        """No memory."""
        del state, params
        return ()

    def act(self, weights: Any, memory: Memory, state: AirspaceState, obs: jax.Array,
            params: EnvParams) -> tuple[jax.Array, Memory]:
        """The greedy action of the actor for every UAV's observation, in the world frame."""
        del params
        return world_action(self.obs_layout, state, self.actor.apply(weights, obs)), memory


def _build(policy) -> tuple[PolicyController, Any]:
    return PolicyController(policy.net), policy.params


register(Entry("ddpg", _build, "the trained DDPG actor network (the paper's method)",
               colour="tab:blue", rank=0, needs_policy=True))
