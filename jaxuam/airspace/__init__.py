"""The pure-JAX airspace simulator (see ``env.py`` for the API).

Importing the package registers every observation layout (``jaxuam.layouts``) and every stage
(``stages``): ``radar``, ``plan`` and ``sensing`` register theirs when imported.
"""

from jaxuam.airspace import plan, radar, stages  # noqa: F401  (register layouts, the stages)
from jaxuam.airspace.env import ActionSpace, AirspaceEnv, AutoResetEnv, ObsSpace
from jaxuam.airspace.sensing import OBS_SLICES, SENTINEL, observe
from jaxuam.airspace.state import (
    ABSENT,
    ARRIVED,
    COLLIDED,
    END_STATES,
    ENTERED_PPZ,
    EXITED,
    FLYING,
    HOLDING,
    STATUS_NAMES,
    TIMED_OUT,
    WAITING,
    AirspaceState,
)

__all__ = [
    "ABSENT", "ARRIVED", "COLLIDED", "END_STATES", "ENTERED_PPZ", "EXITED", "FLYING", "OBS_SLICES",
    "HOLDING", "SENTINEL", "STATUS_NAMES", "TIMED_OUT", "WAITING", "ActionSpace", "AirspaceEnv",
    "AirspaceState", "AutoResetEnv", "ObsSpace", "observe",
]
