"""Checks of a configuration before its run compiles: ``validate``.

Every field's range, in Python, and whether the placement of ``jaxuam.airspace.scenario`` can
honour the entity counts asked for: a model of that placement (``expected_unplaced``) where it is
sure, a measurement on a few hundred resets where it is not (``measured_unplaced``, which compiles
only the reset). Works on concrete, possibly batched, params; raises ``ValueError`` naming the
field and its allowed range.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.airspace.mapped import draw_airspace
from jaxuam.airspace.neighbours import environment_reach_m
from jaxuam.config import REWARD_KINDS, EnvLimits, EnvParams, as_float32
from jaxuam.errors import TooLargeError
from jaxuam.host import MEMORY_SHARE, available_memory_bytes

MAX_UNPLACED_SHARE = 0.01
"""A configuration in which more than this share of any kind of entity would be left out by
placement (or of destinations drawn without the endpoint spacing) is refused before its run
compiles: its entity counts would not hold."""

ENTITY_KINDS = ("static obstacles", "dynamic obstacles", "PPZs")
"""The kinds of entity that placement may leave out, in the order of ``AirspaceState``."""

MEASURE_ABOVE = 1e-6
"""Where the model gives more than this share left out of an entity kind, placement is measured.
The model is optimistic: it takes the 2 N endpoints as independent and uniform, but the origins
sit on a grid and the destinations keep 300 m apart, so they cover more of the airspace than
uniform points would. Measured for 3 PPZs in 10 km x 10 km (1,024 resets against the model):
20 UAVs 0 against 1.3e-6, 21 UAVs 0.033% against 6.2e-6 (53 times), 23 UAVs 0.29% against
7.9e-5 (37 times), 25 UAVs 0.85% against 5.9e-4 (14 times), 29 UAVs 4.9% against 0.96%. Below
one in a million the model is sure by any of these factors."""

PLACEMENT_RESETS = 256
"""Resets that measure placement (``measured_unplaced``): a 1% share of 3 entities is 7.7 of
768 (binomial standard deviation 0.36 points)."""

PLACEMENT_SEED = 0
"""The measuring resets' seed."""

MEASURE_BYTES_PER_CANDIDATE = 28
"""Bytes the placement measurement holds at least per (reset, drawn entity slot, candidate)
(``measure_bytes_at_least``). XLA's temporaries of the measurement (``memory_analysis``) for
100,000 static obstacles on a 200 km map over 256 resets: 108.1 GB among 2 UAVs (31 bytes each),
167.5 GB among 20 (48 bytes)."""


def _check_int(name: str, value: object, lo: int, hi: int | None) -> None:
    """Raise ``ValueError`` unless ``value`` is an integer in ``[lo, hi]`` (``hi=None``: no cap)."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "iu" and not (
        arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr))
    ):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    bad = arr < lo if hi is None else (arr < lo) | (arr > hi)
    if np.any(bad):
        allowed = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{name} must be {allowed}, got {value!r}")


def _first_bad(value: object, bad: np.ndarray) -> str:
    """The value to quote in an error: the scalar itself, or the first bad element of a batch."""
    arr = np.asarray(value)
    if arr.ndim == 0:
        return repr(arr.item())
    index = tuple(int(i) for i in np.argwhere(np.broadcast_to(bad, arr.shape))[0])
    return f"{arr[index].item()!r} (at index {index} of a batch of shape {arr.shape})"


def _float_array(name: str, value: object) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a number, got {value!r}") from err


def _check_finite(name: str, value: object) -> None:
    """Raise ``ValueError`` unless every element of ``value`` is finite (not NaN, not +-inf)."""
    bad = ~np.isfinite(_float_array(name, value))
    if np.any(bad):
        raise ValueError(f"{name} must be finite, got {_first_bad(value, bad)}")


def _check_positive(name: str, value: object) -> None:
    arr = _float_array(name, value)
    bad = ~(np.isfinite(arr) & (arr > 0))
    if np.any(bad):
        raise ValueError(f"{name} must be a finite number > 0, got {_first_bad(value, bad)}")


def _check_non_negative(name: str, value: object) -> None:
    arr = _float_array(name, value)
    bad = ~(np.isfinite(arr) & (arr >= 0))
    if np.any(bad):
        raise ValueError(f"{name} must be a finite number >= 0, got {_first_bad(value, bad)}")


def _check_fraction_range(name: str, lo: object, hi: object) -> None:
    lo_a, hi_a = _float_array(f"{name}_t_lo", lo), _float_array(f"{name}_t_hi", hi)
    # Written as "not (all good)" so that a NaN fails instead of slipping through a comparison.
    if not np.all((lo_a >= 0) & (hi_a <= 1) & (lo_a <= hi_a)):
        raise ValueError(f"{name}_t_lo / {name}_t_hi must satisfy 0 <= lo <= hi <= 1, got {lo}, {hi}")


_POSITIVE_FIELDS = {
    "physics": (
        "dt_s", "max_accel_mps2", "max_speed_mps", "arrival_radius_m", "obstacle_safety_m",
        "ppz_safety_m", "dyn_speed_min_mps", "dyn_half_path_m",
    ),
    "scenario": ("min_trip_m",),
    "sensing": ("obstacle_range_m", "ppz_range_m", "position_scale_m", "radar_range_m"),
    "reward": (),
}
"""Float fields that must be > 0 (and finite)."""

_NON_NEGATIVE_FIELDS = {
    "scenario": ("endpoint_clearance_m", "endpoint_spacing_m", "static_lateral_m",
                 "ppz_lateral_m"),
}
"""Float fields that must be >= 0 (and finite): clearances and lateral offsets."""


def _float_field_names(obj: object) -> tuple[str, ...]:
    """The fields of a params dataclass declared ``float`` (ints are checked by ``_check_int``)."""
    return tuple(f.name for f in dataclasses.fields(obj) if f.type in ("float", float))


def _check_float_fields(params: EnvParams) -> None:
    """Every float field of every params group: finite, and > 0 or >= 0 where that is required."""
    for group in ("physics", "scenario", "sensing", "reward"):
        obj = getattr(params, group)
        positive = _POSITIVE_FIELDS.get(group, ())
        non_negative = _NON_NEGATIVE_FIELDS.get(group, ())
        for name in _float_field_names(obj):
            value = getattr(obj, name)
            if name in positive:
                _check_positive(name, value)
            elif name in non_negative:
                _check_non_negative(name, value)
            else:
                _check_finite(name, value)


def validate(limits: EnvLimits, params: EnvParams) -> None:
    """Check a configuration in Python, before anything compiles.

    Works on concrete (possibly batched) params. Raises ``ValueError`` naming the field and its
    allowed range: counts over the maxima, non-finite numbers (NaN or infinite, in any float
    field), non-positive sizes, negative clearances or offsets, impossible placements.
    """
    sc, ph = params.scenario, params.physics
    _check_int("n_uavs", sc.n_uavs, 1, limits.max_uavs)
    _check_int("n_static", sc.n_static, 0, limits.max_static)
    _check_int("n_dynamic", sc.n_dynamic, 0, limits.max_dynamic)
    _check_int("n_ppz", sc.n_ppz, 0, limits.max_ppz)
    _check_int("uniform_placement", sc.uniform_placement, 0, 1)
    _check_int("max_steps", ph.max_steps, 1, None)
    _check_int("reward kind", params.reward.kind, 0, len(REWARD_KINDS) - 1)
    _check_int("route_exact", params.reward.route_exact, 0, 1)
    # From here on every float is finite, so the comparisons below cannot be fooled by a NaN.
    _check_float_fields(params)
    if np.any(np.asarray(ph.dyn_speed_max_mps) < np.asarray(ph.dyn_speed_min_mps)):
        raise ValueError("dyn_speed_max_mps must be >= dyn_speed_min_mps")
    # A dynamic obstacle turns back at most once per step (dynamics.move_dynamic).
    min_half_path = np.asarray(ph.dyn_speed_max_mps) * np.asarray(ph.dt_s) / 2.0
    if np.any(np.asarray(ph.dyn_half_path_m) < min_half_path):
        raise ValueError(
            f"dyn_half_path_m must be >= dyn_speed_max_mps * dt_s / 2 = {np.max(min_half_path):g} m "
            f"(one turn-back per step), got {ph.dyn_half_path_m}"
        )
    for name in ("static", "dyn", "ppz"):
        _check_fraction_range(name, getattr(sc, f"{name}_t_lo"), getattr(sc, f"{name}_t_hi"))
    n_max = int(np.max(np.asarray(sc.n_uavs)))
    if limits.scene is None and n_max > 1 and n_max > limits.origin_slots:
        raise ValueError(
            f"n_uavs={n_max} cannot be placed: origins {limits.origin_spacing_m:g} m apart fit "
            f"{limits.origin_slots} UAVs in a {limits.area_m / 1000:g} x {limits.area_m / 1000:g} km "
            f"airspace with a {limits.edge_margin_m:g} m edge margin; n_uavs must be in "
            f"[1, {limits.origin_slots}] here (or enlarge area_m)"
        )
    _check_placeable(limits, params)
    _check_grids(limits, params)
    # The farthest corner of the usable square is at least usable * sqrt(2) / 2 from any point in
    # it: that is the longest trip the destination draw can always honour.
    longest_sure_trip = limits.usable_m * math.sqrt(2.0) / 2.0
    if limits.scene is None and np.any(np.asarray(sc.min_trip_m) > longest_sure_trip):
        raise ValueError(
            f"min_trip_m must be in (0, {longest_sure_trip:.0f}] for a {limits.area_m:g} m airspace, "
            f"got {sc.min_trip_m}"
        )


def _check_grids(limits: EnvLimits, params: EnvParams) -> None:
    """A near grid narrower than the environment's reach would miss collisions and neighbours.

    The controllers' reaches (APF's influence, MVP's far grid) are checked where controllers
    fly (``evaluation.neighbourhood.check_neighbours``, which the sweep's grids satisfy by
    construction).
    """
    grids = limits.neighbours
    if grids is None:
        return
    # Every reach grows with the numbers it is made of (speeds, ranges, zones): the largest of a
    # batch of params is the widest reach.
    largest = jax.tree_util.tree_map(lambda x: np.max(np.asarray(x)), params)
    reach = environment_reach_m(largest, limits)
    if grids.near_m < reach:
        raise ValueError(f"the neighbour grid's near_m = {grids.near_m:g} m is narrower than the "
                         f"{reach:g} m that sensing and collisions reach; build it with "
                         "jaxuam.evaluation.neighbourhood.pick_neighbours")


def _check_placeable(limits: EnvLimits, params: EnvParams) -> None:
    """Refuse counts that placement could not honour (``MAX_UNPLACED_SHARE``).

    The model (``expected_unplaced``) decides where it is sure: below ``MEASURE_ABOVE``, and over
    the limit (it errs low). Between the two the placement itself is measured on
    ``PLACEMENT_RESETS`` resets (``measured_unplaced``) and decides.
    """
    n = int(np.max(np.asarray(params.scenario.n_uavs)))
    if limits.scene is not None:  # a map's UAVs share its vertiports: the model does not apply
        sc = params.scenario
        asked = [np.max(np.asarray(c)) for c in (sc.n_static, sc.n_dynamic, sc.n_ppz)]
        expected, doubtful = {}, [k for k, a in zip(ENTITY_KINDS, asked, strict=True) if a > 0]
    else:
        expected = expected_unplaced(limits, params)
        # The model errs low: over the limit it is believed, under it but above MEASURE_ABOVE
        # measured.
        doubtful = [k for k in ENTITY_KINDS
                    if MEASURE_ABOVE < expected.get(k, 0.0) <= MAX_UNPLACED_SHARE]
    if doubtful:  # sure not to fit: refused before the measurement compiles
        _check_measure_fits(measure_bytes_at_least(limits, params), "at least ")
    measured = measured_unplaced(limits, params) if doubtful else {}
    for kind, share in {**expected, **measured}.items():
        if share > MAX_UNPLACED_SHARE:
            how = (f"{share:.1%} of them were left out over {PLACEMENT_RESETS} resets"
                   if kind in measured else f"about {share:.1%} of them would be left out")
            raise ValueError(
                f"{kind} cannot be placed as asked: with {n} UAVs in a {limits.area_m / 1000:g} x "
                f"{limits.area_m / 1000:g} km airspace {how}, finding no spot clear of every "
                f"origin and destination (more than {MAX_UNPLACED_SHARE:.0%}); use fewer UAVs or "
                f"{kind}, or a larger area"
            )


def measured_unplaced(limits: EnvLimits, params: EnvParams,
                      resets: int = PLACEMENT_RESETS) -> dict[str, float]:
    """Share of each kind of entity asked for that ``resets`` resets left out (compiles ``reset``).

    Batched params are measured row by row and the worst row is returned. The resets are drawn
    from ``PLACEMENT_SEED``, so the answer is the same on every run, and it is kept: a command
    that validates the same configuration twice (a stage, then the sweep built on it) measures
    once.
    """
    params = as_float32(params)
    key = (limits, resets, tuple((x.dtype.str, x.shape, x.tobytes())
                                 for x in jax.tree_util.tree_leaves(params)))
    if key not in _MEASURED:
        _MEASURED[key] = _measure(limits, params, resets)
    return dict(_MEASURED[key])


def measure_bytes_at_least(limits: EnvLimits, params: EnvParams,
                           resets: int = PLACEMENT_RESETS) -> float:
    """The least memory ``measured_unplaced``'s draws hold, bytes (``MEASURE_BYTES_PER_CANDIDATE``).

    Every reset of every row of ``params``, each drawn entity slot (a map's own are not drawn)
    and each of its candidates. More UAVs add to it (their endpoints); the measurement checks
    XLA's own figure once compiled.
    """
    leaves = jax.tree_util.tree_leaves(params)
    rows = math.prod(np.broadcast_shapes(*(np.shape(x) for x in leaves)))
    scene = limits.scene
    fixed = 0 if scene is None else len(scene.static) + len(scene.dyn_a) + len(scene.ppz)
    drawn = limits.max_static + limits.max_dynamic + limits.max_ppz - fixed
    candidates = limits.placement_candidates + limits.uniform_candidates
    return float(MEASURE_BYTES_PER_CANDIDATE) * resets * rows * drawn * candidates


def _check_measure_fits(need_bytes: float, about: str = "") -> None:
    """``TooLargeError`` (a ``ValueError``) for a placement measurement that cannot fit in memory."""
    have = available_memory_bytes()
    if need_bytes > MEMORY_SHARE * have:
        raise TooLargeError(
            f"checking where the obstacles and PPZs asked for can be placed ({PLACEMENT_RESETS} "
            f"resets) needs {about}{need_bytes / 2**30:,.1f} GiB of memory but "
            f"{have / 2**30:.1f} GiB is available; ask for fewer, or fewer UAVs")


_MEASURED: dict[tuple, dict[str, float]] = {}
"""``measured_unplaced``'s answers in this process, by limits, resets and params."""


def _measure(limits: EnvLimits, params: EnvParams, resets: int) -> dict[str, float]:
    """``measured_unplaced`` without its memory: compile the reset and draw."""
    leaves = jax.tree_util.tree_leaves(params)
    shape = np.broadcast_shapes(*(np.shape(x) for x in leaves))
    rows = jax.tree_util.tree_map(lambda x: np.broadcast_to(x, shape).reshape(-1), params)
    keys = jax.random.split(jax.random.PRNGKey(PLACEMENT_SEED), resets)

    scene = limits.scene
    fixed = (0, 0, 0) if scene is None else (len(scene.static), len(scene.dyn_a), len(scene.ppz))

    def placed(row: EnvParams) -> jax.Array:  # the drawn ones only (a map's are always there)
        state = jax.vmap(lambda k: draw_airspace(k, limits, row))(keys)
        return jnp.stack([jnp.sum(state.static_active) - fixed[0] * resets,
                          jnp.sum(state.dyn_active) - fixed[1] * resets,
                          jnp.sum(state.ppz_active) - fixed[2] * resets]).astype(jnp.float32)

    compiled = jax.jit(jax.vmap(placed)).lower(rows).compile()
    use = compiled.memory_analysis()  # None where the backend does not say
    if use is not None:
        _check_measure_fits(use.temp_size_in_bytes + use.argument_size_in_bytes
                            + use.output_size_in_bytes)
    got = np.asarray(compiled(rows))  # (rows, 3)
    sc = rows.scenario
    asked = np.stack([sc.n_static, sc.n_dynamic, sc.n_ppz], axis=-1).astype(np.float64) * resets
    short = np.where(asked > 0, 1.0 - got / np.maximum(asked, 1.0), 0.0).max(axis=0)
    return {kind: float(s) for kind, s, a in zip(ENTITY_KINDS, short, asked.max(axis=0), strict=True)
            if a > 0}


def expected_unplaced(limits: EnvLimits, params: EnvParams) -> dict[str, float]:
    """Expected share left out, per kind of entity, and of destinations drawn without spacing.

    A model for the check before compiling, not the draw itself: the ``2 N`` endpoints (N the
    largest UAV count) are taken as independent and uniform over the usable square of area
    ``A``; a uniform candidate is clear when it is outside every endpoint's exclusion area
    ``a`` (a disc of radius safety + clearance; a dynamic obstacle's swept stadium), so
    ``P(clear) = (1 - a / A)^(2N)`` and an entity is left out when none of its
    ``uniform_candidates`` is clear (the along-trip candidates, tried first, are ignored: the
    model errs on the side of refusing). A destination goes unspaced when none of its candidates
    is both ``min_trip_m`` from its origin (worst case: an origin at the centre) and
    ``endpoint_spacing_m`` from the other endpoints.
    """
    sc, ph = params.scenario, params.physics
    n = int(np.max(np.asarray(sc.n_uavs)))
    area = limits.usable_m**2

    def left_out(excluded_m2: float, candidates: int, also: float = 1.0) -> float:
        p_clear = also * max(1.0 - excluded_m2 / area, 0.0) ** (2 * n)
        return (1.0 - p_clear) ** candidates

    clear = float(np.max(np.asarray(sc.endpoint_clearance_m)))
    counts = {"static obstacles": sc.n_static, "dynamic obstacles": sc.n_dynamic, "PPZs": sc.n_ppz}
    half = float(np.max(np.asarray(ph.dyn_half_path_m)))
    radius = {"static obstacles": float(np.max(np.asarray(ph.obstacle_safety_m))) + clear,
              "dynamic obstacles": float(np.max(np.asarray(ph.obstacle_safety_m))) + clear,
              "PPZs": float(np.max(np.asarray(ph.ppz_safety_m))) + clear}
    out = {}
    for kind, count in counts.items():
        if int(np.max(np.asarray(count))) > 0:
            r = radius[kind]
            swept = 4.0 * half * r if kind == "dynamic obstacles" else 0.0
            out[kind] = left_out(np.pi * r * r + swept, limits.uniform_candidates)
    if n > 1:
        trip = float(np.max(np.asarray(sc.min_trip_m)))
        far = max(1.0 - np.pi * trip * trip / area, 0.0)
        spacing = float(np.max(np.asarray(sc.endpoint_spacing_m)))
        out["destinations"] = left_out(np.pi * spacing * spacing,
                                       limits.destination_candidates + limits.spacing_candidates,
                                       also=far)
    return out
