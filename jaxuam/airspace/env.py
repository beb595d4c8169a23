"""The airspace environment: gymnax-style pure ``reset`` / ``step``, and an auto-reset wrapper.

One ``AirspaceEnv`` holds only static limits; everything else is an explicit argument, so
``jax.jit`` and ``jax.vmap`` (over keys, states, actions and params) work as usual::

    env = AirspaceEnv(limits)
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)

Arrays are per UAV: ``action`` (U, 2) in [-1, 1] (scaled to +-0.3 g), ``obs`` (U, size) in the
layout ``limits.obs_layout`` (``observation_space`` says its size, names, slices and bounds),
``reward``, ``terminated`` (an event ended the UAV this step) and ``truncated`` (it timed out this
step) (U,). Step order: dynamics -> events -> reward -> sensing (``docs/design.md``, "A step").
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.airspace.departures import release
from jaxuam.airspace.dynamics import integrate_uavs, move_dynamic, sanitize_action
from jaxuam.airspace.events import detect
from jaxuam.airspace.geometry import unit
from jaxuam.airspace.mapped import draw_airspace
from jaxuam.airspace.pads import port_points, sequence
from jaxuam.airspace.reward import destination_term, reward_eq8
from jaxuam.airspace.sensing import sense
from jaxuam.airspace.state import FLYING, AirspaceState
from jaxuam.config import ACTION_SIZE, EnvLimits, EnvParams

StepResult = tuple[jax.Array, AirspaceState, jax.Array, jax.Array, jax.Array, dict]


@dataclass(frozen=True)
class ObsSpace:
    """What one UAV's observation is: its layout's name, size, value names, slices and bounds."""

    layout: str
    size: int
    names: tuple[str, ...]
    slices: dict[str, slice]
    low: np.ndarray
    high: np.ndarray


@dataclass(frozen=True)
class ActionSpace:
    """One UAV's action: ``size`` values in [low, high], scaled by the environment to +-0.3 g."""

    size: int = ACTION_SIZE
    low: float = -1.0
    high: float = 1.0


@dataclass(frozen=True)
class AirspaceEnv:
    """A batch-free airspace with static ``limits``; vmap it for many airspaces."""

    limits: EnvLimits

    def observation_space(self, params: EnvParams) -> ObsSpace:
        """The observation of one UAV in this environment's layout (bounds hold for ``params``)."""
        layout = self.limits.layout
        low, high = layout.bounds(max(self.limits.extent_m), params)
        return ObsSpace(layout.name, layout.size, layout.names, layout.slices, low, high)

    def action_space(self) -> ActionSpace:
        """The action of one UAV."""
        return ActionSpace()

    def reset(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, AirspaceState]:
        """Draw a fresh airspace. Returns (obs (U, size), state)."""
        state = draw_airspace(key, self.limits, params)
        return self.observe(state, params), state

    def observe(self, state: AirspaceState, params: EnvParams) -> jax.Array:
        """(U, size) observation of ``state`` in this environment's layout."""
        return sense(state, params, self.limits).obs

    def _vertiports(self, state: AirspaceState, dt_s: float) -> AirspaceState:
        """A map's vertiports after a step: pads sequenced (if so), waiting UAVs released."""
        scene = self.limits.scene
        if scene is None:
            return state
        if scene.sequenced:  # its pads sequence landings and take-offs
            state = sequence(state, port_points(scene), dt_s)
        return release(state, scene, dt_s)  # a map's UAVs wait at their vertiports

    def step(self, key: jax.Array, state: AirspaceState, action: jax.Array,
             params: EnvParams) -> StepResult:
        """Advance one ``dt_s`` step. ``key`` is unused here (the auto-reset wrapper uses it).

        Returns ``(obs, state, reward, terminated, truncated, info)``. ``info`` holds, per UAV (U,):
        ``flying`` (flying at the start of the step: the transition is real), one bool per event
        (``arrived``, ``collided`` split into ``collided_static`` / ``collided_dynamic`` /
        ``collided_uav``, ``entered_ppz``, ``exited``, ``timed_out``), ``bad_action`` (the action
        was NaN or infinite and counted as zero), ``min_uav_separation_m`` and
        ``nearest_obstacle_m``; and the scalars ``done`` (no UAV is flying any more) and
        ``neighbour_overflow`` (a neighbour grid of this step's collision checks or sensing
        overflowed: its results may miss a neighbour; always false with dense pairs).
        """
        del key
        ph = params.physics
        flying = state.status == FLYING
        act, bad = sanitize_action(action)
        pos1, vel1 = integrate_uavs(state.pos, state.vel, act, flying, ph)
        offset1, dir1, turn_offset, turn_frac = move_dynamic(
            state.dyn_offset, state.dyn_dir, state.dyn_speed, state.dyn_half_path, ph
        )
        turn_pos = state.dyn_center + turn_offset[:, None] * state.dyn_axis
        time1 = state.time + 1
        moved = state.replace(pos=pos1, vel=vel1, dyn_offset=offset1, dyn_dir=dir1, time=time1)
        ev = detect(
            state.status, state.pos, pos1, state.dest, state.static_pos, state.static_active,
            state.static_radius_m, state.dyn_pos, turn_pos, turn_frac, moved.dyn_pos,
            state.dyn_active, state.ppz_pos, state.ppz_active, state.ppz_radius_m,
            time1, self.limits.extent_m, params, self.limits.neighbours,
        )
        new_state = self._vertiports(moved.replace(status=ev.status), ph.dt_s)
        sensed = sense(new_state, params, self.limits)
        # The step's direction from the integrated displacement, not pos1 - pos0: positions near
        # 10 km hold ~1e-3 m in float32, too coarse for the direction of a slow UAV.
        e_move = unit(jnp.where(flying[:, None], 0.5 * (state.vel + vel1), 0.0))
        max_step_m = params.physics.max_speed_mps * params.physics.dt_s
        dest_r = destination_term(state.pos, pos1, e_move, state.dest, max_step_m, params.reward)
        reward = jnp.where(flying, reward_eq8(ev, dest_r, sensed, e_move, params.reward), 0.0)
        terminated = ev.collided | ev.entered_ppz | ev.exited | ev.arrived
        info = {
            "flying": flying,
            "arrived": ev.arrived,
            "collided": ev.collided,
            "collided_static": ev.collided_static,
            "collided_dynamic": ev.collided_dynamic,
            "collided_uav": ev.collided_uav,
            "entered_ppz": ev.entered_ppz,
            "exited": ev.exited,
            "timed_out": ev.timed_out,
            "bad_action": bad & flying,
            "min_uav_separation_m": ev.min_uav_separation_m,
            "nearest_obstacle_m": sensed.nearest_obstacle_m,
            "done": new_state.done,
            "neighbour_overflow": ev.overflow | sensed.overflow,
        }
        return sensed.obs, new_state, reward.astype(jnp.float32), terminated, ev.timed_out, info


@dataclass(frozen=True)
class AutoResetEnv:
    """Wraps an ``AirspaceEnv``: an airspace whose UAVs have all ended starts afresh.

    ``step`` returns the reward, ``terminated``, ``truncated`` and ``info`` of the step that ended
    the episode, but the observation and state of the new episode; the last observation of the
    old episode is in ``info["final_obs"]`` (needed to bootstrap time-outs) and its UAVs'
    positions after the step in ``info["final_pos"]`` (metres).
    """

    env: AirspaceEnv

    @property
    def limits(self) -> EnvLimits:
        """The wrapped environment's static limits."""
        return self.env.limits

    def observation_space(self, params: EnvParams) -> ObsSpace:
        """Same as ``AirspaceEnv.observation_space``."""
        return self.env.observation_space(params)

    def action_space(self) -> ActionSpace:
        """Same as ``AirspaceEnv.action_space``."""
        return self.env.action_space()

    def reset(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, AirspaceState]:
        """Same as ``AirspaceEnv.reset``."""
        return self.env.reset(key, params)

    def step(self, key: jax.Array, state: AirspaceState, action: jax.Array,
             params: EnvParams, reset_params: EnvParams | None = None) -> StepResult:
        """Step, then reset (with ``key``) if no UAV is flying any more.

        The new airspace is drawn with ``reset_params`` (default ``params``): a training mixture
        draws its next kind of airspace there (``jaxuam.training.mixture``).
        """
        key_step, key_reset = jax.random.split(key)
        obs, new_state, reward, terminated, truncated, info = self.env.step(
            key_step, state, action, params
        )
        reset_params = params if reset_params is None else reset_params
        reset_obs, reset_state_ = self.env.reset(key_reset, reset_params)
        done = new_state.done
        state_out = jax.tree_util.tree_map(
            lambda r, s: jnp.where(done, r, s), reset_state_, new_state
        )
        obs_out = jnp.where(done, reset_obs, obs)
        info = {**info, "final_obs": obs, "final_pos": new_state.pos}
        return obs_out, state_out, reward, terminated, truncated, info
