"""Transfer functions as plain data: 1D colour/opacity, gradient opacity, 2D tables, presets.

A transfer function maps a sample to colour and opacity. The opacity is stated *per unit
distance* ``unit_distance`` (world units): a sample taken with step ``d`` gets the corrected
opacity ``1 - (1 - a) ** (d / unit_distance)`` (VTK's scalar opacity unit distance; we never
rely on pyvista's default).

JSON (``save``/``load``)::

    {"kind": "1d", "name": "bone", "unit_distance": 1.0,
     "color": [[value, r, g, b], ...], "opacity": [[value, a], ...],
     "gradient_opacity": [[|grad|, factor], ...] | null,
     "shading": {"ambient": .., "diffuse": .., "specular": .., "specular_power": ..}}
    {"kind": "2d", "name": .., "second": "gradient_magnitude" | <field name>,
     "value_range": [lo, hi], "second_range": [lo, hi], "unit_distance": ..,
     "rgba": [[[r, g, b, a], ...], ...]}        # (n_value, n_second, 4)
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slicefem._atomic import atomic_path
from slicefem._errors import InputError

__all__ = [
    "PRESETS",
    "Shading",
    "TransferFunction",
    "TransferFunction2D",
    "corrected_opacity",
    "load_transfer_function",
    "preset",
    "save_transfer_function",
]


def corrected_opacity(alpha: ArrayLike, step: float, unit_distance: float) -> NDArray:
    """Opacity of a step of length ``step`` for an opacity ``alpha`` per ``unit_distance``.

    Examples
    --------
    >>> float(corrected_opacity(0.5, 2.0, 1.0))
    0.75
    """
    a = np.clip(np.asarray(alpha, dtype=np.float64), 0.0, 1.0)
    return 1.0 - (1.0 - a) ** (float(step) / float(unit_distance))


@dataclass(frozen=True, slots=True)
class Shading:
    """Phong coefficients (VTK's volume property / the seed's material illumination)."""

    ambient: float = 0.2
    diffuse: float = 0.7
    specular: float = 0.2
    specular_power: float = 10.0

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _points(a: ArrayLike, ncol: int, name: str) -> NDArray[np.float64]:
    p = np.asarray(a, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != ncol or p.shape[0] < 1:
        raise InputError(f"{name} must have shape (k, {ncol}) with k >= 1; got {p.shape}")
    if not np.isfinite(p).all():
        raise InputError(f"{name} must be finite")
    if np.any(np.diff(p[:, 0]) < 0):
        raise InputError(f"{name}: values (first column) must be non-decreasing")
    if np.any(p[:, 1:] < 0) or np.any(p[:, 1:] > 1):
        raise InputError(f"{name}: colours/opacities must lie in [0, 1]")
    p = np.ascontiguousarray(p)
    p.flags.writeable = False
    return p


@dataclass(frozen=True, slots=True, eq=False)
class TransferFunction:
    """A 1D transfer function with optional gradient opacity.

    Attributes
    ----------
    color : (k, 4) float
        ``[value, r, g, b]`` rows, piecewise linear in RGB (VTK's RGB space).
    opacity : (k, 2) float
        ``[value, alpha]`` rows, piecewise linear; alpha per ``unit_distance``.
    gradient_opacity : (k, 2) float or None
        ``[|grad value|, factor]`` rows (gradient in value units per world unit).
    unit_distance : float, default: 1.0
        World length the opacities refer to.
    shading : Shading
    name : str

    Examples
    --------
    >>> tf = TransferFunction([[0, 0, 0, 0], [1, 1, 1, 1]], [[0, 0], [1, 0.5]])
    >>> tf.rgba([0.5]).round(3).tolist()
    [[0.5, 0.5, 0.5, 0.25]]
    """

    color: NDArray[np.float64]
    opacity: NDArray[np.float64]
    gradient_opacity: NDArray[np.float64] | None = None
    unit_distance: float = 1.0
    shading: Shading = field(default_factory=Shading)
    name: str = "custom"

    def __post_init__(self) -> None:
        object.__setattr__(self, "color", _points(self.color, 4, "color"))
        object.__setattr__(self, "opacity", _points(self.opacity, 2, "opacity"))
        if self.gradient_opacity is not None:
            g = _points(self.gradient_opacity, 2, "gradient_opacity")
            object.__setattr__(self, "gradient_opacity", g)
        if not (float(self.unit_distance) > 0):
            raise InputError(f"unit_distance must be > 0; got {self.unit_distance}")
        object.__setattr__(self, "unit_distance", float(self.unit_distance))
        if isinstance(self.shading, dict):
            object.__setattr__(self, "shading", Shading(**self.shading))

    @property
    def value_range(self) -> tuple[float, float]:
        """The span of the colour and opacity points."""
        lo = min(self.color[0, 0], self.opacity[0, 0])
        hi = max(self.color[-1, 0], self.opacity[-1, 0])
        return float(lo), float(hi)

    def rgb(self, values: ArrayLike) -> NDArray[np.float64]:
        """Colour of each value, (..., 3)."""
        v = np.asarray(values, dtype=np.float64)
        c = self.color
        return np.stack([np.interp(v, c[:, 0], c[:, i]) for i in (1, 2, 3)], axis=-1)

    def alpha(self, values: ArrayLike) -> NDArray[np.float64]:
        """Opacity per unit distance of each value, (...)."""
        v = np.asarray(values, dtype=np.float64)
        return np.interp(v, self.opacity[:, 0], self.opacity[:, 1])

    def gradient_factor(self, gmag: ArrayLike) -> NDArray[np.float64]:
        """Gradient-opacity factor of each gradient magnitude (1 when there is none)."""
        g = np.asarray(gmag, dtype=np.float64)
        if self.gradient_opacity is None:
            return np.ones_like(g)
        go = self.gradient_opacity
        return np.interp(g, go[:, 0], go[:, 1])

    def rgba(self, values: ArrayLike, gmag: ArrayLike | None = None) -> NDArray[np.float64]:
        """``[r, g, b, a]`` of each value (non-premultiplied), (..., 4)."""
        a = self.alpha(values)
        if gmag is not None and self.gradient_opacity is not None:
            a = a * self.gradient_factor(gmag)
        return np.concatenate([self.rgb(values), a[..., None]], axis=-1)

    def shifted(self, delta: float) -> TransferFunction:
        """The function moved by ``delta`` along the value axis (the clinicians' shift)."""
        c = self.color.copy()
        c[:, 0] += delta
        o = self.opacity.copy()
        o[:, 0] += delta
        return dataclasses.replace(self, color=c, opacity=o)

    def scaled_opacity(self, factor: float) -> TransferFunction:
        """Opacities multiplied by ``factor`` (clipped to 1)."""
        o = self.opacity.copy()
        o[:, 1] = np.clip(o[:, 1] * factor, 0, 1)
        return dataclasses.replace(self, opacity=o)

    def with_unit_distance(self, unit_distance: float) -> TransferFunction:
        return dataclasses.replace(self, unit_distance=unit_distance)

    def to_dict(self) -> dict:
        return {
            "kind": "1d", "name": self.name, "unit_distance": self.unit_distance,
            "color": self.color.tolist(), "opacity": self.opacity.tolist(),
            "gradient_opacity": (None if self.gradient_opacity is None
                                 else self.gradient_opacity.tolist()),
            "shading": self.shading.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> TransferFunction:
        try:
            return cls(color=d["color"], opacity=d["opacity"],
                       gradient_opacity=d.get("gradient_opacity"),
                       unit_distance=d.get("unit_distance", 1.0),
                       shading=Shading(**d.get("shading", {})), name=d.get("name", "custom"))
        except (KeyError, TypeError) as err:
            raise InputError(f"not a 1D transfer function: {err}") from err


@dataclass(frozen=True, slots=True, eq=False)
class TransferFunction2D:
    """A 2D transfer function: an RGBA table over (value, second quantity).

    Attributes
    ----------
    rgba : (n_value, n_second, 4) float
        Non-premultiplied colour and opacity (per ``unit_distance``) on a regular grid;
        looked up bilinearly, clamped at the edges.
    value_range, second_range : (2,) float
        What the first and last rows/columns of the table stand for.
    second : str, default: "gradient_magnitude"
        The second axis: the gradient magnitude of the value, or the name of another field
        on the same grid (e.g. ``"von_mises"``).
    """

    rgba: NDArray[np.float64]
    value_range: tuple[float, float]
    second_range: tuple[float, float]
    second: str = "gradient_magnitude"
    unit_distance: float = 1.0
    shading: Shading = field(default_factory=Shading)
    name: str = "custom-2d"

    def __post_init__(self) -> None:
        t = np.asarray(self.rgba, dtype=np.float64)
        if t.ndim != 3 or t.shape[2] != 4 or t.shape[0] < 2 or t.shape[1] < 1:
            raise InputError(f"rgba must have shape (n_value>=2, n_second>=1, 4); got {t.shape}")
        if not np.isfinite(t).all() or t.min() < 0 or t.max() > 1:
            raise InputError("rgba entries must be finite and in [0, 1]")
        t = np.ascontiguousarray(t)
        t.flags.writeable = False
        object.__setattr__(self, "rgba", t)
        for nm in ("value_range", "second_range"):
            lo, hi = (float(x) for x in getattr(self, nm))
            if not hi > lo:
                raise InputError(f"{nm} must be increasing; got {(lo, hi)}")
            object.__setattr__(self, nm, (lo, hi))
        object.__setattr__(self, "unit_distance", float(self.unit_distance))
        if isinstance(self.shading, dict):
            object.__setattr__(self, "shading", Shading(**self.shading))

    @classmethod
    def from_1d(cls, tf: TransferFunction, second_range: tuple[float, float] = (0.0, 1.0), *,
                n_value: int = 256, n_second: int = 2, value_range=None,
                second: str = "gradient_magnitude") -> TransferFunction2D:
        """The 1D function as a table constant along the second axis (gradient opacity, if
        any and ``second`` is the gradient magnitude, multiplies in)."""
        vr = tf.value_range if value_range is None else value_range
        v = np.linspace(vr[0], vr[1], n_value)
        s = np.linspace(second_range[0], second_range[1], n_second)
        base = tf.rgba(v)
        t = np.repeat(base[:, None, :], n_second, axis=1)
        if second == "gradient_magnitude" and tf.gradient_opacity is not None:
            t[..., 3] *= tf.gradient_factor(s)[None, :]
        return cls(t, vr, second_range, second, tf.unit_distance, tf.shading, tf.name + "-2d")

    @classmethod
    def from_regions(cls, tf: TransferFunction, regions: list[dict], *,
                     second_range: tuple[float, float], second: str = "gradient_magnitude",
                     n_value: int = 256, n_second: int = 64, value_range=None
                     ) -> TransferFunction2D:
        """Colour by ``tf``; opacity from rectangular widgets, each a dict
        ``{"value": [lo, hi], "second": [lo, hi], "opacity": a, "color": [r, g, b]?}``
        (overlapping widgets take the maximum opacity; a widget colour overrides ``tf``'s)."""
        vr = tf.value_range if value_range is None else value_range
        v = np.linspace(vr[0], vr[1], n_value)
        s = np.linspace(second_range[0], second_range[1], n_second)
        t = np.zeros((n_value, n_second, 4))
        t[..., :3] = tf.rgb(v)[:, None, :]
        for r in regions:
            inside = ((v[:, None] >= r["value"][0]) & (v[:, None] <= r["value"][1])
                      & (s[None, :] >= r["second"][0]) & (s[None, :] <= r["second"][1]))
            a = float(r["opacity"])
            if "color" in r:
                t[inside, :3] = np.asarray(r["color"], dtype=float)
            t[..., 3] = np.where(inside, np.maximum(t[..., 3], a), t[..., 3])
        return cls(t, vr, second_range, second, tf.unit_distance, tf.shading, tf.name + "-2d")

    def lookup(self, values: ArrayLike, second: ArrayLike) -> NDArray[np.float64]:
        """Bilinear ``[r, g, b, a]`` of each (value, second) pair, (..., 4)."""
        v, s = np.broadcast_arrays(np.asarray(values, dtype=np.float64),
                                   np.asarray(second, dtype=np.float64))
        nv, ns = self.rgba.shape[:2]
        fv = np.clip((v - self.value_range[0]) / (self.value_range[1] - self.value_range[0]),
                     0, 1) * (nv - 1)
        fs = (np.clip((s - self.second_range[0]) / (self.second_range[1] - self.second_range[0]),
                      0, 1) * (ns - 1)) if ns > 1 else np.zeros_like(v)
        i0 = np.minimum(np.floor(fv).astype(np.intp), nv - 2)
        j0 = np.minimum(np.floor(fs).astype(np.intp), max(ns - 2, 0))
        j1 = np.minimum(j0 + 1, ns - 1)
        wv = (fv - i0)[..., None]
        ws = (fs - j0)[..., None] if ns > 1 else np.zeros_like(wv)
        t = self.rgba
        return ((1 - wv) * (1 - ws) * t[i0, j0] + wv * (1 - ws) * t[i0 + 1, j0]
                + (1 - wv) * ws * t[i0, j1] + wv * ws * t[i0 + 1, j1])

    def shifted(self, delta: float) -> TransferFunction2D:
        """Moved by ``delta`` along the value axis."""
        lo, hi = self.value_range
        return dataclasses.replace(self, value_range=(lo + delta, hi + delta))

    def to_dict(self) -> dict:
        return {"kind": "2d", "name": self.name, "second": self.second,
                "value_range": list(self.value_range), "second_range": list(self.second_range),
                "unit_distance": self.unit_distance, "shading": self.shading.to_dict(),
                "rgba": np.round(self.rgba, 6).tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> TransferFunction2D:
        try:
            return cls(d["rgba"], tuple(d["value_range"]), tuple(d["second_range"]),
                       d.get("second", "gradient_magnitude"), d.get("unit_distance", 1.0),
                       Shading(**d.get("shading", {})), d.get("name", "custom-2d"))
        except (KeyError, TypeError) as err:
            raise InputError(f"not a 2D transfer function: {err}") from err


AnyTF = TransferFunction | TransferFunction2D


def save_transfer_function(tf: AnyTF, path: str | os.PathLike[str]) -> Path:
    """Write ``tf`` as JSON (atomically)."""
    target = Path(path)
    with atomic_path(target) as tmp:
        tmp.write_text(json.dumps(tf.to_dict(), indent=1))
    return target


def load_transfer_function(path: str | os.PathLike[str]) -> AnyTF:
    """Read a 1D or 2D transfer function JSON written by :func:`save_transfer_function`."""
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except json.JSONDecodeError as err:
        raise InputError(f"{p}: not JSON: {err}") from err
    kind = d.get("kind", "1d") if isinstance(d, dict) else None
    if kind == "1d":
        return TransferFunction.from_dict(d)
    if kind == "2d":
        return TransferFunction2D.from_dict(d)
    raise InputError(f"{p}: unknown transfer function kind {kind!r}")


# Presets in Hounsfield units. Values are ours (shapes follow common CT practice: soft
# tissue transparent, bone ramps in from ~150 HU, enamel/dentin above ~1200 HU).
_PRESETS: dict[str, dict] = {
    "bone": {
        "color": [[-1000, 0, 0, 0], [150, 0.55, 0.25, 0.15], [400, 0.88, 0.78, 0.60],
                  [1200, 1.0, 0.97, 0.90], [3000, 1, 1, 1]],
        "opacity": [[-1000, 0], [150, 0], [400, 0.35], [1200, 0.8], [3000, 0.85]],
        "gradient_opacity": None,
        "shading": {"ambient": 0.25, "diffuse": 0.8, "specular": 0.2, "specular_power": 12},
    },
    "teeth": {
        "color": [[-1000, 0, 0, 0], [1400, 0.80, 0.65, 0.50], [1900, 0.96, 0.92, 0.84],
                  [2600, 1, 1, 1], [3000, 1, 1, 1]],
        "opacity": [[-1000, 0], [1250, 0], [1700, 0.5], [2500, 0.95], [3000, 0.95]],
        "gradient_opacity": None,
        "shading": {"ambient": 0.3, "diffuse": 0.7, "specular": 0.3, "specular_power": 20},
    },
    # Ours, for CBCT (grey values are not calibrated HU; soft tissue barely visible, bone
    # translucent, teeth and metal opaque; gradient opacity suppresses noisy flat regions).
    "dental-cbct": {
        "color": [[-1000, 0, 0, 0], [-200, 0.50, 0.30, 0.25], [300, 0.80, 0.55, 0.40],
                  [900, 0.93, 0.86, 0.72], [1600, 1.0, 0.98, 0.93], [3000, 0.8, 0.9, 1.0]],
        "opacity": [[-1000, 0], [-200, 0], [100, 0.004], [300, 0.08], [900, 0.25],
                    [1600, 0.9], [3000, 1.0]],
        "gradient_opacity": [[0, 0.3], [40, 0.8], [150, 1.0]],
        "shading": {"ambient": 0.3, "diffuse": 0.7, "specular": 0.25, "specular_power": 15},
    },
}
PRESETS = tuple(_PRESETS)


def preset(name: str, *, shift: float = 0.0, unit_distance: float = 1.0) -> TransferFunction:
    """A named preset (``"bone"``, ``"teeth"``, ``"dental-cbct"``), shifted by ``shift`` HU.

    Examples
    --------
    >>> tf = preset("bone", shift=100)
    >>> float(tf.opacity[1, 0])
    250.0
    """
    if name not in _PRESETS:
        raise InputError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    d = dict(_PRESETS[name], name=name, unit_distance=unit_distance)
    return TransferFunction.from_dict(d).shifted(shift)
