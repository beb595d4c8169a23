"""jaxuam: a JAX-vectorised urban-air-mobility airspace simulator and DDPG trainer."""

from jaxuam.airspace import AirspaceEnv, AirspaceState, AutoResetEnv
from jaxuam.airspace.stages import make_stage
from jaxuam.config import EnvLimits, EnvParams

__version__ = "0.1.0"
__all__ = ["AirspaceEnv", "AirspaceState", "AutoResetEnv", "EnvLimits", "EnvParams", "make_stage"]
