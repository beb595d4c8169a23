"""jaxuam: a JAX-vectorised urban-air-mobility airspace simulator and DDPG trainer.

Importing jaxuam before jax quietens XLA's C++ log (``runtime.compile_cache.quiet_xla_log``):
XLA reads its log level once, when jax loads it, so the commands could not do it later.
"""

from jaxuam.runtime.compile_cache import quiet_xla_log

quiet_xla_log()

from jaxuam.airspace import AirspaceEnv, AirspaceState, AutoResetEnv  # noqa: E402
from jaxuam.airspace.stages import make_stage  # noqa: E402
from jaxuam.config import EnvLimits, EnvParams  # noqa: E402

__version__ = "0.1.0"
__all__ = ["AirspaceEnv", "AirspaceState", "AutoResetEnv", "EnvLimits", "EnvParams", "make_stage"]
