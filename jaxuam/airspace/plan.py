"""A UAV's filed flight plan as observation values, and the ``"route"`` layout that shows them.

U-space's strategic deconfliction gives every flight a filed plan before it leaves. The
``"route"`` layout is the radar's (``jaxuam.airspace.radar``) followed by the plan's next two
waypoints: where the UAV should head now and where after that, so a policy sees the detour a PPZ
behind a PPZ asks for, which its radar cannot.

**Values** (4): ``wp1`` is the plan's next waypoint, ``wp2`` the one after it (the destination
again on the last leg), each minus the UAV's position, turned into the UAV's destination frame
(``radar.frame_of``) and divided by ``position_scale_m``.

**Who fills them.** The environment does not know plans: its encoder writes the *direct* route,
both waypoints on the destination (``(d / scale, 0)`` in the destination frame). Whoever holds a
plan writes it over those values with ``with_plan``: the ``ddpg`` controller of a route-layout
policy plans with the ``planner``'s route graph when an episode starts (``jaxuam.control.policy``),
and the trainer uses its teacher's routes (``jaxuam.training.loop``). A plan is the ``planner``
controller's memory: ``waypoints`` (U, W, 2) ending with the destination repeated, and ``nxt``
(U,) the index of each UAV's next waypoint.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuam.airspace.radar import RADAR_LAYOUT, RADAR_SLOTS, encode_radar, frame_of, turn
from jaxuam.airspace.state import AirspaceState
from jaxuam.layouts import ObsField, ObsLayout, register_layout

PLAN_WAYPOINTS = 2
"""Waypoints of the plan the layout shows (the next one and the one after)."""


def next_waypoints(waypoints: jax.Array, nxt: jax.Array) -> jax.Array:
    """(U, PLAN_WAYPOINTS, 2) the next waypoints of each UAV's plan, metres (world frame)."""
    last = waypoints.shape[1] - 1
    idx = jnp.minimum(nxt[:, None] + jnp.arange(PLAN_WAYPOINTS)[None, :], last)
    return jnp.take_along_axis(waypoints, idx[..., None], axis=1)


def plan_values(pos: jax.Array, dest: jax.Array, waypoints: jax.Array, nxt: jax.Array,
                position_scale_m: jax.Array) -> jax.Array:
    """(U, 2 * PLAN_WAYPOINTS) the plan's values of UAVs at ``pos`` (U, 2) bound for ``dest``."""
    c, s = frame_of(pos, dest)
    rel = next_waypoints(waypoints, nxt) - pos[:, None, :]  # (U, P, 2)
    x, y = turn(rel[..., 0], rel[..., 1], c, s)
    return (jnp.stack([x, y], axis=-1) / position_scale_m).reshape(pos.shape[0], -1)


def direct_plan(dest: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The plan of flying straight to ``dest`` (U, 2): one waypoint, the destination."""
    return dest[:, None, :], jnp.zeros(dest.shape[:1], jnp.int32)


def with_plan(layout: ObsLayout, obs: jax.Array, pos: jax.Array, dest: jax.Array,
              waypoints: jax.Array, nxt: jax.Array, position_scale_m: jax.Array,
              where: jax.Array) -> jax.Array:
    """``obs`` (U, size) with the plan's values written into ``layout.plan_fields``.

    Only the rows ``where`` (U,) is true change (an absent UAV's row stays zero; a UAV whose
    plan is not known yet keeps the direct route). ``obs`` of a layout without plan fields is
    returned unchanged.
    """
    if not layout.needs_plan:
        return obs
    slices = layout.slices
    start = slices[layout.plan_fields[0]].start
    stop = slices[layout.plan_fields[-1]].stop
    values = plan_values(pos, dest, waypoints, nxt, position_scale_m).astype(obs.dtype)
    return obs.at[:, start:stop].set(jnp.where(where[:, None], values, obs[:, start:stop]))


def _encode_route(state: AirspaceState, sensed, params, limits) -> jax.Array:
    """The radar's values, then the direct route's plan values (module docstring)."""
    se = params.sensing
    near = None if sensed is None else sensed.near
    radar = encode_radar(state, params, limits, **RADAR_SLOTS, near=near)
    plan = plan_values(state.pos, state.dest, *direct_plan(state.dest), se.position_scale_m)
    return jnp.concatenate([radar, plan], axis=-1)

ROUTE_LAYOUT = register_layout(ObsLayout(
    name="route",
    fields=(
        *RADAR_LAYOUT.fields,
        ObsField("wp1", 2, "dest", "next waypoint of the flight plan - position, destination "
                                    "frame / position_scale_m"),
        ObsField("wp2", 2, "dest", "the waypoint after it (the destination on the last leg), "
                                    "the same way"),
    ),
    encode=_encode_route,
    sets=RADAR_LAYOUT.sets,
    to_world=RADAR_LAYOUT.to_world,
    from_world=RADAR_LAYOUT.from_world,
    action_frame=RADAR_LAYOUT.action_frame,
    plan_fields=("wp1", "wp2"),
))
"""The route layout: the radar's 73 values and the flight plan's 4 (77 values)."""
