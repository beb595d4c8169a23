"""A ``gymnasium.Env`` adapter: one UAV in one airspace, numpy in and out.

``JaxUamEnv`` wraps ``AirspaceEnv`` for single-agent libraries (Stable-Baselines3, CleanRL,
gymnasium's vector wrappers). It is the slow, one-airspace-at-a-time path: for training at scale
use ``AirspaceEnv`` directly under ``jax.vmap``. Install the extra with ``pip install jaxuam[gym]``::

    from jaxuam.gym_env import JaxUamEnv

    env = JaxUamEnv("dense")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

Importing this module also registers it with gymnasium as ``jaxuam/Airspace-v0`` (``ENV_ID``);
keyword arguments of ``gym.make`` / ``gym.make_vec`` go to ``JaxUamEnv``::

    import gymnasium as gym
    import jaxuam.gym_env  # noqa: F401  (registers the id)

    env = gym.make("jaxuam/Airspace-v0", stage="ppz")
    envs = gym.make_vec("jaxuam/Airspace-v0", num_envs=8, vectorization_mode="sync", stage="free")

With only gymnasium imported, ``gym.make("jaxuam.gym_env:jaxuam/Airspace-v0", ...)`` imports this
module first (gymnasium 1.x has no plugin entry points: a registered id needs its module imported).
``vectorization_mode="async"`` needs workers that start a fresh interpreter: pass
``vector_kwargs={"context": "spawn"}`` (or ``"forkserver"``). A worker *forked* from a process that
imported JAX (gymnasium's default context on Linux) would hang on its first JAX call, since the
JAX threads' locks are copied held. ``gym.make_vec`` / ``AsyncVectorEnv`` build one environment in
the parent first (for its spaces): that one refuses a forking context with one line that says so
(``RuntimeError``), so the caller sees it before any worker is forked (``_check_not_forking``);
an environment built in any other forked process refuses to start with the same line. For many
airspaces at once the native path is ``jaxuam.AirspaceEnv`` under ``jax.vmap`` (docs/benchmarks.md).

The id has no ``max_episode_steps``, so ``gym.make`` adds no ``TimeLimit``: the environment
truncates by itself at ``max_steps`` (800), and an event on the last step stays a termination.

``terminated`` is an event (arrival, collision, PPZ entry, exit); ``truncated`` is the time-out at
``max_steps``. The jitted ``reset`` / ``step`` are compiled once per ``EnvLimits`` and shared by
every instance (params are traced arguments, so both reward kinds share one program).
"""

from __future__ import annotations

import functools
import multiprocessing
import os
import sys
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

try:
    import gymnasium as gym
    from gymnasium import spaces
except ImportError as exc:  # pragma: no cover - exercised only without the extra installed
    raise ImportError(
        "jaxuam.gym_env needs gymnasium, which is not installed: pip install jaxuam[gym]"
    ) from exc

from jaxuam.airspace.env import AirspaceEnv
from jaxuam.airspace.sensing import world_action
from jaxuam.airspace.stages import make_stage
from jaxuam.airspace.state import STATUS_NAMES, AirspaceState
from jaxuam.config import ACTION_SIZE, EnvLimits, EnvParams

ENV_ID = "jaxuam/Airspace-v0"
"""The gymnasium id under which ``JaxUamEnv`` is registered."""

IMPORT_PID = os.getpid()
"""The process that imported this module (and JAX); a different one is a forked child."""

FORKED_WORKER = (
    "JaxUamEnv cannot run in a forked process (JAX is multithreaded and would hang there): use "
    "gym.make_vec(..., vectorization_mode='async', vector_kwargs={'context': 'spawn'}), or "
    "vectorization_mode='sync', or jaxuam.AirspaceEnv under jax.vmap for many airspaces at once"
)
"""The one line a forked worker raises (and the parent, for a vector env that would fork)."""

CALLER_FRAMES = 16
"""How far up the call stack ``_check_not_forking`` looks for an ``AsyncVectorEnv`` being built."""


def _check_not_forking() -> None:
    """``RuntimeError(FORKED_WORKER)`` when an ``AsyncVectorEnv`` that forks is building this env.

    ``AsyncVectorEnv.__init__`` builds one environment in the parent (for the spaces) before it
    starts its workers. Its workers build theirs outside any error handling: a forked worker's
    refusal is printed by the worker, and the parent sees only a ``BrokenPipeError`` or
    ``ConnectionResetError`` on the closed pipe. So the parent's environment refuses first.
    """
    from gymnasium.vector import AsyncVectorEnv

    frame = sys._getframe(2)  # the caller of JaxUamEnv.__init__
    for _ in range(CALLER_FRAMES):
        if frame is None:
            return
        owner = frame.f_locals.get("self") if frame.f_code.co_name == "__init__" else None
        if isinstance(owner, AsyncVectorEnv):
            context = getattr(owner, "context", None)
            if multiprocessing.get_context(context).get_start_method() == "fork":
                raise RuntimeError(FORKED_WORKER)
            return
        frame = frame.f_back

RENDER_WIDTH_PX = 400
"""Width of a rendered frame, pixels (the height follows the airspace's aspect)."""

RENDER_FPS = 10
"""Frames per second of ``"human"`` mode and of recorded videos (one step is 1 s of flight)."""

EVENT_KEYS = (
    "arrived", "collided", "collided_static", "collided_dynamic", "collided_uav", "entered_ppz",
    "exited", "timed_out", "bad_action",
)
"""Boolean flags of ``step``'s info dict (for the single UAV, this step)."""


@functools.cache
def _compiled(limits: EnvLimits) -> tuple[Callable, Callable]:
    """Jitted (reset, step) for ``limits``, each returning only what the adapter needs.

    ``reset(key, params) -> (key', obs (U, obs_size), state)`` and
    ``step(key, state, action, params) -> (key', obs, state, reward, terminated, truncated, info)``.
    Each splits the key it is given and hands back the unused half, so no key is used twice.
    """
    env = AirspaceEnv(limits)

    def reset(key: jax.Array, params: EnvParams):
        key, sub = jax.random.split(key)
        obs, state = env.reset(sub, params)
        return key, obs, state

    def step(key: jax.Array, state: AirspaceState, action: jax.Array, params: EnvParams):
        key, sub = jax.random.split(key)
        action = world_action(limits.obs_layout, state, action)  # the observation's frame
        obs, state, reward, terminated, truncated, info = env.step(sub, state, action, params)
        info = {k: info[k] for k in (*EVENT_KEYS, "nearest_obstacle_m")}
        return key, obs, state, reward, terminated, truncated, info

    return jax.jit(reset), jax.jit(step)


def _single_uav_stage(stage: str, reward: str, limits_overrides: dict | None,
                      scenario_overrides: dict | None) -> tuple[EnvLimits, EnvParams]:
    """``make_stage``'s limits and params, refused unless they fly exactly one UAV."""
    if reward == "route":
        raise ValueError(
            "reward 'route' is the trainer's: its progress along the planner's route is added by "
            "jaxuam.training (the environment alone pays only the time cost); use 'dot', "
            "'distance' or 'progress'"
        )
    if stage == "swarm":
        raise ValueError(
            "JaxUamEnv is single-agent: stage 'swarm' flies several UAVs per airspace; use "
            "jaxuam.AirspaceEnv for multi-UAV airspaces, or one of 'free', 'ppz', 'dense', "
            "'crossing'"
        )
    limits, params = make_stage(
        stage, reward=reward, limits_overrides=limits_overrides,
        scenario_overrides=scenario_overrides,
    )
    if limits.layout.needs_plan:
        raise ValueError(
            f"layout {limits.obs_layout!r} shows a flight plan, which the environment does not "
            "file (the ddpg controller and the trainer do: jaxuam.airspace.plan); use 'radar' "
            "or 'paper'"
        )
    n_uavs = int(np.asarray(params.scenario.n_uavs))
    if limits.max_uavs != 1 or n_uavs != 1:
        raise ValueError(
            f"JaxUamEnv is single-agent: needs max_uavs == 1 and n_uavs == 1, got "
            f"max_uavs={limits.max_uavs}, n_uavs={n_uavs}; use jaxuam.AirspaceEnv instead"
        )
    return limits, params


class JaxUamEnv(gym.Env):
    """One UAV flying to its destination in one airspace of a stage preset.

    Observation (obs_size,) float32 in the layout ``limits.obs_layout`` (``jaxuam.airspace.sensing``;
    the paper's 8 values: destination vector, nearest obstacle, nearest PPZ, velocity), bounded by
    ``AirspaceEnv.observation_space``. Action (2,) float32 in [-1, 1]: acceleration per axis as a
    fraction of 0.3 g (NaN / infinite actions count as zero and set ``info["bad_action"]``), in the
    observation's frame: the world's for the paper layout, the destination frame (along and left of
    the trip) for the radar layout (``jaxuam.airspace.radar.action_to_world``).

    Attributes:
        stage: the stage preset's name.
        limits: the static ``EnvLimits`` of the stage.
        params: the ``EnvParams`` of the stage (float32 leaves).
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array", "human"], "render_fps": RENDER_FPS}

    def __init__(
        self,
        stage: str = "free",
        reward: str = "dot",
        render_mode: str | None = None,
        *,
        limits_overrides: dict | None = None,
        scenario_overrides: dict | None = None,
    ) -> None:
        """Build the stage with ``jaxuam.config.make_stage``.

        Args:
            stage: ``"free"``, ``"ppz"``, ``"dense"`` or ``"crossing"`` (``"swarm"`` is multi-UAV
                and refused).
            reward: ``"dot"`` (Eq. 7), ``"distance"`` (Eq. 6) or ``"progress"`` destination term
                (``"route"`` is refused: its potential term needs the trainer).
            render_mode: ``None``, ``"rgb_array"`` (``render()`` returns the frame, (H, W, 3)
                uint8, ``RENDER_WIDTH_PX`` wide: ``jaxuam.render``) or ``"human"`` (the frame
                shown in a matplotlib window after every ``reset`` and ``step``).
            limits_overrides: ``EnvLimits`` fields to change (``max_uavs`` must stay 1).
            scenario_overrides: ``Scenario`` fields to change (``n_uavs`` must stay 1).

        Raises:
            ValueError: a multi-UAV stage or configuration, an unknown stage, reward or field, the
                route reward, or an unknown render mode.
            RuntimeError: built in a forked process, or by an ``AsyncVectorEnv`` that forks its
                workers (``FORKED_WORKER``).
        """
        if os.getpid() != IMPORT_PID:
            raise RuntimeError(FORKED_WORKER)
        _check_not_forking()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported; choose one of "
                             f"{', '.join(self.metadata['render_modes'])} or None")
        limits, params = _single_uav_stage(stage, reward, limits_overrides, scenario_overrides)
        self.stage = stage
        self.render_mode = render_mode
        self.limits: EnvLimits = limits
        self.params: EnvParams = params
        self._reset_fn, self._step_fn = _compiled(limits)
        self._key: jax.Array | None = None
        self._state: AirspaceState | None = None
        self._done = True
        self._window = None
        # Raw key words of the default PRNG implementation (2 uint32 for threefry).
        self._key_shape = jax.random.key_data(jax.random.key(0)).shape

        # Size and bounds of the observation belong to the environment's layout; the bounds hold
        # exactly in real arithmetic (see ``ObsLayout.bounds``).
        obs_space = AirspaceEnv(limits).observation_space(params)
        self._obs_low = np.asarray(obs_space.low, np.float32)
        self._obs_high = np.asarray(obs_space.high, np.float32)
        self.observation_space = spaces.Box(
            self._obs_low, self._obs_high, (obs_space.size,), np.float32
        )
        act = AirspaceEnv(limits).action_space()
        self.action_space = spaces.Box(act.low, act.high, (act.size,), np.float32)

    @property
    def state(self) -> AirspaceState:
        """The JAX state of the current episode (for ``jaxuam.control`` controllers, rendering)."""
        if self._state is None:
            raise RuntimeError("call reset() first")
        return self._state

    def _to_numpy_obs(self, obs: np.ndarray) -> np.ndarray:
        # The unit vectors and the speed cap are computed in float32: a component may come out
        # one ulp beyond +-1. Clipping to the declared bounds removes only that rounding (the
        # bounds hold exactly in real arithmetic, see __init__), and returns a fresh array.
        return np.clip(np.asarray(obs, np.float32)[0], self._obs_low, self._obs_high)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a new episode: a new airspace (origin, destination, obstacles, PPZs).

        The JAX key of the episode is drawn from ``self.np_random`` (seeded by ``seed``), so the
        same seed gives the same episode, and later unseeded resets continue that stream.
        ``options`` is accepted for API compatibility and ignored.

        Returns:
            (observation (obs_size,) float32, info) with info ``{"time": 0, "status": "flying"}``.
        """
        super().reset(seed=seed)
        del options
        words = self.np_random.integers(0, 2**32, size=self._key_shape, dtype=np.uint32)
        key = jax.random.wrap_key_data(words)
        self._key, obs, self._state = self._reset_fn(key, self.params)
        self._done = False
        if self.render_mode == "human":
            self._show()
        return self._to_numpy_obs(jax.device_get(obs)), {"time": 0, "status": STATUS_NAMES[0]}

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance one ``dt_s`` (1 s) step with ``action`` (2,) in [-1, 1] (clipped beyond).

        Returns:
            ``(obs, reward, terminated, truncated, info)``: ``terminated`` when an event ended the
            flight (arrival, collision, PPZ entry, exit), ``truncated`` at the time-out. ``info``
            holds python scalars: one bool per event in ``EVENT_KEYS`` (``bad_action``: the action
            was NaN or infinite and counted as zero), ``nearest_obstacle_m`` (float, inf when
            none), ``time`` (steps taken) and ``status`` (a name from ``STATUS_NAMES``).

        Raises:
            RuntimeError: before ``reset`` or after the episode has ended.
            ValueError: an action that is not 2 numbers.
        """
        if self._state is None or self._key is None:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError("the episode has ended (terminated or truncated): call reset()")
        act = np.asarray(action, dtype=np.float32)
        if act.size != ACTION_SIZE:
            raise ValueError(f"action must have {ACTION_SIZE} values, got shape {act.shape}")
        out = self._step_fn(self._key, self._state, act.reshape(1, ACTION_SIZE), self.params)
        self._key, self._state = out[0], out[2]
        obs, reward, terminated, truncated, info, time, status = jax.device_get(
            (out[1], out[3], out[4], out[5], out[6], self._state.time, self._state.status)
        )
        terminated, truncated = bool(terminated[0]), bool(truncated[0])
        self._done = terminated or truncated
        info_out: dict[str, Any] = {k: bool(info[k][0]) for k in EVENT_KEYS}
        info_out["nearest_obstacle_m"] = float(info["nearest_obstacle_m"][0])
        info_out["time"] = int(time)
        info_out["status"] = STATUS_NAMES[int(status[0])]
        if self.render_mode == "human":
            self._show()
        return self._to_numpy_obs(obs), float(reward[0]), terminated, truncated, info_out

    def render(self) -> np.ndarray | None:
        """The current frame: (H, W, 3) uint8 in ``"rgb_array"`` mode; ``None`` otherwise.

        ``jaxuam.render`` draws it: zones, obstacles, the UAV and its protected circle, a clock.
        In ``"human"`` mode the frame is shown after every ``reset`` and ``step``.
        """
        if self.render_mode != "rgb_array":
            return None
        return self._frame()

    def _frame(self) -> np.ndarray:
        from jaxuam.render import frame_of_state, render_rgb

        state = jax.device_get(self.state)
        return render_rgb(frame_of_state(state, self.limits, float(self.params.physics.dt_s)),
                          RENDER_WIDTH_PX)

    def _show(self) -> None:
        import matplotlib.pyplot as plt

        frame = self._frame()
        if self._window is None:
            plt.ion()
            fig, ax = plt.subplots()
            ax.set_axis_off()
            self._window = (fig, ax.imshow(frame))
        else:
            self._window[1].set_data(frame)
        plt.pause(1.0 / RENDER_FPS)

    def close(self) -> None:
        """Close the window of ``"human"`` mode, if one is open."""
        if self._window is not None:
            import matplotlib.pyplot as plt

            plt.close(self._window[0])
            self._window = None


def register_envs() -> None:
    """Register ``JaxUamEnv`` with gymnasium as ``ENV_ID``; a no-op if it is already registered.

    Called on import. No ``max_episode_steps``: the environment truncates by itself (see the
    module docstring), and a ``TimeLimit`` at the same step would also mark as truncated an episode
    that an event ends on its last step.
    """
    if ENV_ID in gym.registry:
        return
    gym.register(id=ENV_ID, entry_point="jaxuam.gym_env:JaxUamEnv")


register_envs()
