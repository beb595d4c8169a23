"""The pure-JAX airspace simulator (see ``env.py`` for the API)."""

from jaxuam.airspace.env import ActionSpace, AirspaceEnv, AutoResetEnv, ObsSpace
from jaxuam.airspace.sensing import OBS_LAYOUTS, OBS_SLICES, SENTINEL, ObsLayout, observe
from jaxuam.airspace.state import (
    ABSENT,
    ARRIVED,
    COLLIDED,
    END_STATES,
    ENTERED_PPZ,
    EXITED,
    FLYING,
    STATUS_NAMES,
    TIMED_OUT,
    AirspaceState,
)

__all__ = [
    "ABSENT", "ARRIVED", "COLLIDED", "END_STATES", "ENTERED_PPZ", "EXITED", "FLYING", "OBS_LAYOUTS",
    "OBS_SLICES", "SENTINEL", "STATUS_NAMES", "TIMED_OUT", "ActionSpace", "AirspaceEnv",
    "AirspaceState", "AutoResetEnv", "ObsLayout", "ObsSpace", "observe",
]
