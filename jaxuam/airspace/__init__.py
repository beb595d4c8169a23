"""The pure-JAX airspace simulator (see ``env.py`` for the API)."""

from jaxuam.airspace.env import AirspaceEnv, AutoResetEnv
from jaxuam.airspace.sensing import OBS_SLICES, SENTINEL, observe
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
    "ABSENT", "ARRIVED", "COLLIDED", "END_STATES", "ENTERED_PPZ", "EXITED", "FLYING", "OBS_SLICES",
    "SENTINEL", "STATUS_NAMES", "TIMED_OUT", "AirspaceEnv", "AirspaceState", "AutoResetEnv",
    "observe",
]
