"""The route reward's potential term: how far along the planner's route a step took a UAV.

The ``route`` reward kind (``jaxuam.config.REWARD_KINDS``) has the environment pay the paper's
terminal rewards and a time cost per step; the trainer adds, per flying UAV,
``route_weight * (Phi(s') - Phi(s))`` with ``Phi = -(metres to go along the UAV's planned
route) / (longest step)``. A step at full speed along the route earns ``route_weight``; hovering
earns nothing and pays the time cost; a detour off the route pays what it lengthens the way.
``Phi(s')`` of a UAV that ended is taken where it ended (not 0), so ending far from the
destination also costs its distance.

Potential-based shaping proper (Ng, Harada and Russell 1999) is ``gamma Phi(s') - Phi(s)``
(``RewardParams.route_exact = 1``). It keeps the optimal policy of the terminal rewards, and
with them their weakness here: its discounted sum telescopes to ``-Phi(s_0)`` for every flight,
so arriving after ``T`` steps is worth only about ``gamma^T R1`` (0.05 R1 at gamma 0.97 and 100
steps) more than hovering until the time-out; on ``ppz`` its training success fell from 67% to
16-24% within 4 minutes. Without the ``gamma`` the sum is the discounted progress along the
route: arriving soon is what pays.

The route is the teacher's (``jaxuam.training.teacher``): for a radar pilot a training signal
only, never an observation (the shipped ``ddpg`` sees nothing of it). Only a policy of the
``"route"`` layout reads a plan, its next two waypoints (``jaxuam.airspace.plan``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuam.config import EnvParams
from jaxuam.control.planner import advance, route_to_go_m
from jaxuam.training.teacher import TeacherState


def potential(teacher: TeacherState, pos: jax.Array, params: EnvParams) -> jax.Array:
    """(E, U) ``Phi`` of UAVs at ``pos`` (E, U, 2): minus the route still to fly, in longest steps.

    The next waypoints are moved on to ``pos`` first; ``route_weight`` is applied by ``shaping``.
    """
    waypoints, nxt = teacher.memory
    nxt = jax.vmap(advance)(waypoints, nxt, pos)
    to_go_m = jax.vmap(route_to_go_m)(waypoints, nxt, pos)
    ph = params.physics
    return -to_go_m / (ph.max_speed_mps * ph.dt_s)


def shaping(teacher: TeacherState, pos0: jax.Array, pos1: jax.Array, gamma: float,
            params: EnvParams) -> jax.Array:
    """(E, U) the potential term of a step from ``pos0`` to ``pos1`` (both (E, U, 2), metres).

    ``gamma`` is the learner's discount, used with ``route_exact``. 0 in airspaces whose route
    is pending (not planned yet for this episode).
    """
    rp = params.reward
    g = jnp.where(rp.route_exact == 1, gamma, 1.0)
    term = g * potential(teacher, pos1, params) - potential(teacher, pos0, params)
    weighted = rp.route_weight * term
    return jnp.where(teacher.pending[:, None], 0.0, weighted)
