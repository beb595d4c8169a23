"""``mvp.resolve`` against BlueSky's state-based detection and MVP resolution in 2-D.

The reference below is BlueSky's rule written out for one pair in float64, with trigonometry
(``statebased.py``: a conflict is a CPA inside the protected zone, entered within the look-ahead,
not yet left; ``mvp.py``: the intrusion measured before the head-on substitution, the tangent
correction for an intruder outside the zone, division by ``|t_cpa|``). Each geometry is one of
the places where the project's MVP used to differ from BlueSky.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from jaxuam.airspace.stages import make_stage
from jaxuam.control.guidance import Intruders
from jaxuam.control.mvp import (
    MVP_HEAD_ON_M,
    MVP_LOOKAHEAD_S,
    MVP_PZ_FACTOR_OBSTACLE,
    MVP_RESO_FACTOR,
    resolve,
)

SAFETY_M = 50.0
RPZ_M = MVP_PZ_FACTOR_OBSTACLE * SAFETY_M  # 100 m


def bluesky_velocity(rel, v_own, v_int):
    """The ownship's new velocity (m/s) after BlueSky's MVP for one intruder (2-D, float64)."""
    drel, v_own = np.asarray(rel, float), np.asarray(v_own, float)
    vrel = np.asarray(v_int, float) - v_own
    dist = np.hypot(*drel)
    vrel2 = max(vrel @ vrel, 1e-6)
    tcpa = -(drel @ vrel) / vrel2
    dcpa = drel + vrel * tcpa
    d = np.hypot(*dcpa)
    half = np.sqrt(max(RPZ_M**2 - d * d, 0.0) / vrel2)
    if not (d < RPZ_M and tcpa + half > 0.0 and tcpa - half < MVP_LOOKAHEAD_S):
        return v_own  # no conflict
    reach = RPZ_M * MVP_RESO_FACTOR
    intrusion = reach - d  # before the head-on substitution
    if d <= MVP_HEAD_ON_M:
        d = MVP_HEAD_ON_M
        dcpa = np.array([drel[1], -drel[0]]) / dist * d
    if reach < dist and d < dist:
        erratum = np.cos(np.arcsin(reach / dist) - np.arcsin(d / dist))
        intrusion = reach / erratum - d
    return v_own - intrusion * dcpa / (abs(tcpa) * d)


def project_velocity(rel, v_own, v_int, **kw):
    _, params = make_stage("swarm")
    one = lambda x: jnp.asarray([[x]], jnp.float32)  # noqa: E731
    it = Intruders(rx=one(rel[0]), ry=one(rel[1]), wx=one(v_int[0]), wy=one(v_int[1]),
                   radius=jnp.asarray([SAFETY_M]), is_ppz=jnp.asarray([False]),
                   is_uav=jnp.asarray([True]), fixed=jnp.asarray([False]), mask=jnp.asarray([[True]]))
    vx, vy = resolve(params, jnp.asarray([v_own[0]], jnp.float32),
                     jnp.asarray([v_own[1]], jnp.float32), it, **kw)
    return np.array([float(vx[0]), float(vy[0])])


GEOMETRIES = {
    # Crossing at right angles, CPA 40 m off, intruder 1.1 km away: the tangent correction.
    "crossing": ((800.0, -760.0), (20.0, 0.0), (0.0, 20.0)),
    # Head-on, 3 m miss distance, intruder far: the 10 m guard, intrusion after it (outside).
    "head-on far": ((1500.0, 3.0), (35.0, 0.0), (-35.0, 0.0)),
    # Head-on inside the zone, 4 m miss: the intrusion is taken before the 10 m substitution.
    "head-on inside": ((60.0, 4.0), (30.0, 0.0), (-30.0, 0.0)),
    # Inside the zone, CPA 0.4 s ahead: BlueSky divides by 0.4 s (not by the 1 s time step).
    "cpa in 0.4 s": ((24.0, 30.0), (30.0, 0.0), (-30.0, 0.0)),
    # Inside the zone and past the CPA, still in conflict until it leaves: BlueSky resolves.
    "past the cpa": ((-30.0, 20.0), (25.0, 0.0), (-5.0, 0.0)),
    # A CPA outside the protected zone: no conflict, the nominal velocity is kept.
    "clear": ((900.0, 300.0), (30.0, 0.0), (-30.0, 0.0)),
}


@pytest.mark.parametrize("name", list(GEOMETRIES))
def test_resolution_is_bluesky_s(name):
    rel, v_own, v_int = GEOMETRIES[name]
    expected = bluesky_velocity(rel, v_own, v_int)
    if name != "clear":
        assert np.hypot(*(expected - np.asarray(v_own))) > 1.0  # a real resolution
    np.testing.assert_allclose(project_velocity(rel, v_own, v_int), expected, atol=1e-3,
                               rtol=1e-5)


def test_the_project_s_resume_at_cpa_rule_stops_resolving_past_the_cpa():
    rel, v_own, v_int = GEOMETRIES["past the cpa"]
    np.testing.assert_array_equal(project_velocity(rel, v_own, v_int, resume_at_cpa=True), v_own)
    rel, v_own, v_int = GEOMETRIES["crossing"]  # before the CPA both rules resolve alike
    np.testing.assert_allclose(project_velocity(rel, v_own, v_int, resume_at_cpa=True),
                               project_velocity(rel, v_own, v_int), atol=1e-6)
