"""Actor and critic: an observation encoder and an MLP head (paper, DDPG steps 1-2: 300, 400 units).

The encoder follows the observation layout (``NetSpec.of(layout)``):

* a flat layout (the paper's 8 values) goes to the head as it is;
* a layout with slot sets (the radar's neighbours) is read as sets: every slot goes through the
  same small MLP, the slots marked empty by their presence flag are masked out, and a max over the
  slots pools the set (deep sets, Zaheer et al. 2017). The result does not depend on the order of
  the slots, and the parameters do not depend on their number: a network trained with K slots
  runs on any other K.

With ``normalize`` the networks standardise their input with running statistics kept in the
variable collection ``"obs_norm"`` (``jaxuam.agents.normalizer``), so a saved actor carries them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from jaxuam.layouts import get_layout

FINAL_INIT_SCALE = 3e-3
"""The actor's final-layer weights are drawn from U(-3e-3, 3e-3) (DDPG, Lillicrap et al. 2016)."""

NORM_CLIP = 5.0
"""Standardised inputs are clipped to +-this many standard deviations."""

NORM_EPS = 1e-4
"""Added to the running variance before its square root (a constant input stays finite)."""


@dataclass(frozen=True)
class NetSpec:
    """How a network reads an observation layout (static, hashable).

    Attributes:
        size: values per observation.
        own: column indices outside any slot set, in order.
        sets: per slot set ``(start, slots, width, present)``: first column, slot count, values
            per slot and the index of the presence flag inside a slot.
        stat_of_column: per column the index of its running statistic; the columns of one value
            of a set share one statistic (the slots are interchangeable).
        n_stats: number of statistics.
        raw_columns: columns never standardised (presence flags).
    """

    size: int
    own: tuple[int, ...]
    sets: tuple[tuple[int, int, int, int], ...]
    stat_of_column: tuple[int, ...]
    n_stats: int
    raw_columns: tuple[int, ...]

    @staticmethod
    def of(layout) -> NetSpec:
        """The spec of an ``ObsLayout`` (``jaxuam.airspace.sensing``)."""
        slices, by_field = layout.slices, {s.field: s for s in layout.sets}
        own: list[int] = []
        sets, stat, raw = [], [0] * layout.size, []
        n_stats = 0
        for f in layout.fields:
            cols = range(layout.size)[slices[f.name]]
            if f.name not in by_field:
                for c in cols:
                    own.append(c)
                    stat[c], n_stats = n_stats, n_stats + 1
                continue
            ss = by_field[f.name]
            sets.append((cols.start, ss.slots, ss.width, ss.present))
            for i, c in enumerate(cols):
                stat[c] = n_stats + i % ss.width
                if i % ss.width == ss.present:
                    raw.append(c)
            n_stats += ss.width
        return NetSpec(layout.size, tuple(own), tuple(sets), tuple(stat), n_stats, tuple(raw))

    @staticmethod
    def flat(size: int) -> NetSpec:
        """A layout without sets: every column its own value."""
        cols = tuple(range(size))
        return NetSpec(size, cols, (), cols, size, ())


def symmetric_uniform(scale: float = FINAL_INIT_SCALE) -> nn.initializers.Initializer:
    """Initializer drawing from U(-scale, scale), unlike ``nn.initializers.uniform``'s [0, scale)."""

    def init(key: jax.Array, shape, dtype=jnp.float32) -> jax.Array:
        return jax.random.uniform(key, shape, dtype, minval=-scale, maxval=scale)

    return init


def standardize(obs: jax.Array, mean: jax.Array, var: jax.Array, spec: NetSpec) -> jax.Array:
    """``(obs - mean) / sqrt(var + eps)`` per column's statistic, clipped; presence flags raw."""
    idx = np.asarray(spec.stat_of_column)
    z = jnp.clip((obs - mean[idx]) / jnp.sqrt(var[idx] + NORM_EPS), -NORM_CLIP, NORM_CLIP)
    if not spec.raw_columns:
        return z
    raw = np.zeros(spec.size, bool)
    raw[list(spec.raw_columns)] = True
    return jnp.where(raw, obs, z)


class SetEncoder(nn.Module):
    """Masked deep-sets encoder: (..., slots, width) slots and (..., slots) mask -> (..., features)."""

    features: int = 64

    @nn.compact
    def __call__(self, slots: jax.Array, mask: jax.Array) -> jax.Array:
        """Max over the present slots of a shared two-layer MLP (zeros when none is present)."""
        h = nn.relu(nn.Dense(self.features)(slots))
        h = nn.relu(nn.Dense(self.features)(h))
        return jnp.max(jnp.where(mask[..., None], h, 0.0), axis=-2)


class ObsEncoder(nn.Module):
    """The observation as the head reads it: own values, then one pooled vector per slot set."""

    spec: NetSpec
    features: int = 64
    normalize: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        """Standardise (with ``normalize``), then pool every set; a flat layout passes through."""
        spec = self.spec
        raw = obs
        if self.normalize:
            mean = self.variable("obs_norm", "mean", jnp.zeros, (spec.n_stats,))
            var = self.variable("obs_norm", "var", jnp.ones, (spec.n_stats,))
            obs = standardize(obs, mean.value, var.value, spec)
        if not spec.sets:
            return obs
        parts = [obs[..., np.asarray(spec.own)]]
        for start, k, width, present in spec.sets:
            cut = slice(start, start + k * width)
            slots = obs[..., cut].reshape(obs.shape[:-1] + (k, width))
            mask = raw[..., cut].reshape(obs.shape[:-1] + (k, width))[..., present] > 0.5
            parts.append(SetEncoder(self.features)(slots, mask))
        return jnp.concatenate(parts, axis=-1)


def _encode(net: nn.Module, obs: jax.Array) -> jax.Array:
    """``obs`` through the network's ``ObsEncoder`` when it has sets or standardises, else as is.

    Called inside a compact ``__call__``; the submodule is named ``encoder`` (policy files and
    the ``obs_norm`` collection use that name).
    """
    if net.spec is None or not (net.spec.sets or net.normalize):
        return obs
    return ObsEncoder(net.spec, net.features, net.normalize, name="encoder")(obs)


class Actor(nn.Module):
    """Deterministic policy: observation (..., size) -> action (..., 2) in [-1, 1] (tanh).

    The environment scales the action to +-0.3 g per axis (paper Eq. 4). ``spec=None`` is a flat
    observation (the parameters are then those of a plain MLP).
    """

    hidden: Sequence[int] = (300, 400)
    action_dim: int = 2
    spec: NetSpec | None = None
    features: int = 64
    normalize: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        """Return the action for ``obs``."""
        x = _encode(self, obs)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        # Small final weights of both signs: the initial policy outputs near-zero accelerations.
        return jnp.tanh(nn.Dense(self.action_dim, kernel_init=symmetric_uniform())(x))


class Critic(nn.Module):
    """Action value Q(s, a): observation (..., size) and action (..., 2) -> (...,).

    ``layernorm`` puts a LayerNorm after every hidden layer's affine map (before the ReLU).
    """

    hidden: Sequence[int] = (300, 400)
    spec: NetSpec | None = None
    features: int = 64
    normalize: bool = False
    layernorm: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """Return Q(obs, action)."""
        x = jnp.concatenate([_encode(self, obs), action], axis=-1)
        for width in self.hidden:
            x = nn.Dense(width)(x)
            x = nn.relu(nn.LayerNorm()(x) if self.layernorm else x)
        return nn.Dense(1)(x)[..., 0]


@dataclass(frozen=True)
class PolicyNet:
    """What a saved actor is: its widths, the layout it reads, its encoder and standardisation.

    ``policy.json`` records it (``meta`` / ``from_meta``); files that predate the encoder and the
    standardisation read as ``features=64, normalize=False``.
    """

    hidden: tuple[int, ...]
    obs_layout: str = "paper"
    features: int = 64
    normalize: bool = False

    @property
    def spec(self) -> NetSpec:
        """How the network reads its layout."""
        return NetSpec.of(get_layout(self.obs_layout))

    def module(self) -> Actor:
        """The flax actor (its variables come in as the policy's weights)."""
        return Actor(hidden=tuple(self.hidden), spec=self.spec, features=self.features,
                     normalize=self.normalize)

    def template(self) -> dict:
        """Variables of the right structure and shapes (to load a file into)."""
        return self.module().init(jax.random.PRNGKey(0), jnp.zeros((1, self.spec.size)))

    def shapes(self) -> dict:
        """``template``'s structure with ``jax.ShapeDtypeStruct`` leaves.

        Nothing is allocated or computed (no JAX backend is started), so a file can be checked
        before anything runs.
        """
        return jax.eval_shape(self.template)

    def meta(self) -> dict:
        """The ``policy.json`` fields that describe the network."""
        return {"hidden": list(self.hidden), "obs_layout": self.obs_layout,
                "encoder_features": self.features, "obs_norm": self.normalize}

    @staticmethod
    def from_meta(meta: dict) -> PolicyNet:
        """Inverse of ``meta``; ``ValueError`` naming the field when it is malformed or missing.

        ``hidden`` must be 1 to ``MAX_POLICY_LAYERS`` widths and ``encoder_features`` one width,
        each an integer in [1, ``MAX_POLICY_WIDTH``].
        """
        if "hidden" not in meta:
            raise ValueError("'hidden' is missing")
        hidden = meta["hidden"]
        if not isinstance(hidden, list) or not 1 <= len(hidden) <= MAX_POLICY_LAYERS:
            raise ValueError(f"'hidden' must be a list of 1 to {MAX_POLICY_LAYERS} layer widths, "
                             f"got {short_repr(hidden)}")
        widths = tuple(_width(w, "'hidden' widths must be integers") for w in hidden)
        features = _width(meta.get("encoder_features", 64), "'encoder_features' must be an integer")
        normalize = meta.get("obs_norm", False)
        if not isinstance(normalize, bool):
            raise ValueError(f"'obs_norm' must be true or false, got {short_repr(normalize)}")
        layout = meta.get("obs_layout")
        if not isinstance(layout, str):
            raise ValueError(f"'obs_layout' must be a layout name, got {short_repr(layout)}")
        return PolicyNet(widths, layout, features, normalize)


MAX_POLICY_LAYERS = 8
"""Most hidden layers a saved policy may describe (the paper's has 2)."""

MAX_POLICY_WIDTH = 4096
"""Widest layer a saved policy may describe (the paper's widest is 400)."""


def _width(value: Any, rule: str) -> int:
    """A layer width from JSON: an integer (not a bool) in [1, ``MAX_POLICY_WIDTH``].

    ``rule`` starts the message of a refusal (``"'hidden' widths must be integers"``).
    """
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_POLICY_WIDTH:
        raise ValueError(f"{rule} in [1, {MAX_POLICY_WIDTH}], got {short_repr(value)}")
    return value


def short_repr(value: Any) -> str:
    """``repr`` of a (JSON) value, cut to one short line for a message."""
    text = " ".join(repr(value).split())
    return text if len(text) <= 60 else text[:57] + "..."
