"""Synthetic inputs with known geometry: a layered molar and analytic solids.

Every phantom is defined *analytically*: :meth:`Phantom.region_at` classifies any point,
and it is the single source of truth for the contour stack (:meth:`Phantom.stack`, whose
vertices lie exactly on the analytic boundary), the label volume
(:meth:`Phantom.label_volume`) and the CT-like volume (:meth:`Phantom.ct_volume`). Exact
section areas (:meth:`Phantom.slice_areas`) and volumes of the continuous solid
(:attr:`Phantom.volumes`) let later stages measure their own error.

========================  ====================================================================
name                      what
========================  ====================================================================
``tooth``                 molar, labels enamel ⊃ dentin ⊃ pulp; two roots merging into the
                          crown, pulp chamber splitting into two canals closed before the apices;
                          ``support=True`` adds "pdl" (0.2 mm around the roots) and "bone" (a
                          block up to the alveolar crest 1.25 mm below the enamel)
``cylinder``              radius ``radius``, height ``height``
``cone``                  base ``radius`` at z=0, apex at ``height``
``sphere``                radius ``radius`` centred at the origin
``hollow_cylinder``       a tube: two ``solid`` contours per slice (``radius``, ``inner_radius``)
``y_branch``              one disc that splits into two going up (``radius``, ``trunk``,
                          ``height``, ``slope``)
``torus_lying``           axis along z: annulus sections (``major``, ``minor``)
``torus_standing``        axis along x: two lobes per slice that merge near the top and bottom
========================  ====================================================================

Most sections are unions of convex *blobs* (ellipses and superellipses whose parameters vary
smoothly with z). Blobs that overlap always share a known point, so their union is
star-shaped about it: the contour is traced by rays from that point and its area is
``1/2 ∫ r(θ)^2 dθ``, integrated piecewise between the angles where the outermost blob changes
(Gauss–Legendre on each smooth piece, so the area is exact to rounding).

Examples
--------
>>> from slicefem import phantoms
>>> tooth = phantoms.get("tooth")
>>> tooth.labels
('enamel', 'dentin', 'pulp')
>>> stack = tooth.stack()
>>> stack.labels == tooth.labels
True
>>> cyl = phantoms.get("cylinder", radius=2.0, height=3.0)
>>> round(cyl.volumes["solid"], 6)
37.699112
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slicefem.contours import ContourStack

__all__ = ["HU", "NAMES", "Phantom", "get"]

NAMES = (
    "tooth",
    "cylinder",
    "cone",
    "sphere",
    "hollow_cylinder",
    "y_branch",
    "torus_lying",
    "torus_standing",
)

#: HU-like intensity of each label in :meth:`Phantom.ct_volume` (unknown labels: ``"solid"``).
HU = {
    "air": -1000.0,
    "soft_tissue": 40.0,
    "pulp": 30.0,
    "pdl": 40.0,
    "dentin": 1500.0,
    "enamel": 2500.0,
    "bone": 1000.0,
    "solid": 1200.0,
}

_GL_X, _GL_W = np.polynomial.legendre.leggauss(24)
_GL64_X, _GL64_W = np.polynomial.legendre.leggauss(64)


def _smooth_quad(f: Callable[[NDArray], NDArray], a: float, b: float) -> float:
    """∫_a^b f by 64-point Gauss–Legendre after a quintic change of variable that makes
    square-root behaviour at either end smooth."""
    t = 0.5 * (_GL64_X + 1.0)
    u = t**3 * (10.0 - 15.0 * t + 6.0 * t * t)
    du = 30.0 * t * t * (1.0 - t) ** 2 * 0.5 * _GL64_W
    return float((b - a) * np.dot(du, f(a + (b - a) * u)))


# ============================================================================ blobs
@dataclass(frozen=True)
class _Blob:
    """A convex superellipse ``|x-cx|^n/a^n + |y-cy|^n/b^n < 1`` whose parameters vary with z.

    ``params(z) -> (cx, cy, a, b)`` is vectorised; ``a <= 0`` or ``b <= 0`` means absent.
    Superellipses with ``n != 2`` are only traced from their centre.
    """

    params: Callable[[NDArray], tuple[NDArray, NDArray, NDArray, NDArray]]
    n: float = 2.0

    def at(self, z: float) -> tuple[float, float, float, float]:
        cx, cy, a, b = self.params(np.asarray(float(z)))
        return float(cx), float(cy), float(a), float(b)

    def present(self, z: float) -> bool:
        _, _, a, b = self.at(z)
        return a > 0 and b > 0

    def inside(self, x: NDArray, y: NDArray, z: NDArray) -> NDArray[np.bool_]:
        cx, cy, a, b = (np.broadcast_to(v, x.shape) for v in self.params(z))
        ok = (a > 0) & (b > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            f = np.abs((x - cx) / a) ** self.n + np.abs((y - cy) / b) ** self.n
        return ok & (f < 1.0)

    def area(self, z: float) -> float:
        _, _, a, b = self.at(z)
        if a <= 0 or b <= 0:
            return 0.0
        n = self.n
        return 4.0 * a * b * math.gamma(1 + 1 / n) ** 2 / math.gamma(1 + 2 / n)

    def exit(self, z: float, p: tuple[float, float], theta: NDArray,
             prm: tuple[float, float, float, float] | None = None) -> NDArray:
        """Distance from ``p`` (inside the blob) to its boundary along angle ``theta``."""
        cx, cy, a, b = self.at(z) if prm is None else prm
        c, s = np.cos(theta), np.sin(theta)
        if self.n == 2.0:
            dx, dy = p[0] - cx, p[1] - cy
            qa = (c / a) ** 2 + (s / b) ** 2
            qb = 2.0 * (dx * c / a**2 + dy * s / b**2)
            qc = (dx / a) ** 2 + (dy / b) ** 2 - 1.0
            return (-qb + np.sqrt(np.maximum(qb * qb - 4 * qa * qc, 0.0))) / (2 * qa)
        if abs(p[0] - cx) > 1e-12 * a or abs(p[1] - cy) > 1e-12 * b:
            raise ValueError("superellipses are traced from their centre only")
        n = self.n
        return (np.abs(c / a) ** n + np.abs(s / b) ** n) ** (-1.0 / n)

    def loop(self, z: float, k: int) -> NDArray[np.float64]:
        """``k`` boundary vertices, counter-clockwise."""
        cx, cy, a, b = self.at(z)
        t = 2.0 * np.pi * np.arange(k) / k
        if self.n == 2.0:
            return np.c_[cx + a * np.cos(t), cy + b * np.sin(t)]
        r = self.exit(z, (cx, cy), t)
        return np.c_[cx + r * np.cos(t), cy + r * np.sin(t)]


def _ellipse(fn: Callable) -> _Blob:
    return _Blob(fn, 2.0)


def _star_radius(blobs: Sequence[_Blob], z: float, p, theta: NDArray) -> NDArray:
    return np.max([b.exit(z, p, theta) for b in blobs], axis=0)


def _star_area(blobs: Sequence[_Blob], z: float, p, n_grid: int = 512) -> float:
    """Area of the union of convex blobs that all contain ``p``."""
    if len(blobs) == 1:
        return blobs[0].area(z)
    prm = [b.at(z) for b in blobs]

    def radii(t: NDArray) -> NDArray:
        return np.array([b.exit(z, p, t, q) for b, q in zip(blobs, prm)])

    th = 2.0 * np.pi * np.arange(n_grid) / n_grid
    win = radii(th).argmax(axis=0)
    ch = np.flatnonzero(win != np.roll(win, -1))
    if len(ch) == 0:
        return blobs[int(win[0])].area(z)
    lo, hi = th[ch].copy(), th[ch] + 2.0 * np.pi / n_grid
    ia, ib = win[ch], win[(ch + 1) % n_grid]
    cols = np.arange(len(ch))

    def diff(t: NDArray) -> NDArray:
        rr = radii(t)
        return rr[ia, cols] - rr[ib, cols]

    f_lo = diff(lo)
    for _ in range(12):  # bisection, then secant steps on the smooth difference
        mid = 0.5 * (lo + hi)
        f = diff(mid)
        left = np.sign(f) == np.sign(f_lo)
        lo = np.where(left, mid, lo)
        f_lo = np.where(left, f, f_lo)
        hi = np.where(left, hi, mid)
    f_hi = diff(hi)
    for _ in range(4):
        den = f_hi - f_lo
        ok = den != 0
        new = np.where(ok, hi - f_hi * (hi - lo) / np.where(ok, den, 1.0), hi)
        lo, f_lo, hi, f_hi = hi, f_hi, new, diff(new)
    lo = hi
    sw = 0.5 * (lo + hi)  # switch angles, ascending; blob ib[i] wins on [sw[i], sw[i+1]]
    ends = np.r_[sw[1:], sw[0] + 2.0 * np.pi]
    t = 0.5 * (ends - sw)[:, None] * _GL_X + 0.5 * (ends + sw)[:, None]  # (m, n_gl)
    r = radii(t.ravel()).reshape(len(blobs), *t.shape)[ib, cols]
    return float(np.sum(0.25 * (ends - sw) * (r**2 @ _GL_W)))


@dataclass(frozen=True)
class _Component:
    """Blobs whose union is one simply connected region, star-shaped about ``centre``."""

    blobs: tuple[_Blob, ...]
    centre: tuple[float, float] | None = None

    def loop(self, z: float, k: int) -> NDArray[np.float64]:
        if len(self.blobs) == 1:
            return self.blobs[0].loop(z, k)
        t = 2.0 * np.pi * np.arange(k) / k
        r = _star_radius(self.blobs, z, self.centre, t)
        return np.c_[self.centre[0] + r * np.cos(t), self.centre[1] + r * np.sin(t)]

    def area(self, z: float) -> float:
        return _star_area(self.blobs, z, self.centre)


@dataclass(frozen=True)
class _Layer:
    """The set bounded by the contours of one label at one nesting depth.

    ``fill`` is the label the layer's inside takes (``None`` for a hole of ``label``);
    ``components(z)`` lists its simply connected parts at height ``z``.
    """

    label: str
    blobs: tuple[_Blob, ...]
    components: Callable[[float], list[_Component]]
    hole: bool = False

    def parts(self, z: float) -> list[_Component]:
        """The components at height ``z``, without blobs absent there."""
        out = []
        for comp in self.components(z):
            blobs = tuple(b for b in comp.blobs if b.present(z))
            if blobs:
                out.append(_Component(blobs, comp.centre))
        return out

    def inside(self, x: NDArray, y: NDArray, z: NDArray) -> NDArray[np.bool_]:
        out = np.zeros(x.shape, dtype=bool)
        for b in self.blobs:
            out |= b.inside(x, y, z)
        return out


# ============================================================================ geometries
class _Geometry:
    """Analytic geometry in its own units; :class:`Phantom` scales it."""

    labels: tuple[str, ...] = ("solid",)
    z_range: tuple[float, float] = (0.0, 1.0)
    events: tuple[float, ...] = ()  # heights where the topology changes (kept off slices)
    breaks: tuple[float, ...] = ()  # heights where the section areas are not smooth
    volume_closed_form: dict[str, float] | None = None
    surface_closed_form: float | None = None
    default_slices: int = 20
    default_points: int = 64

    def region_at(self, x: NDArray, y: NDArray, z: NDArray) -> NDArray[np.int64]:
        raise NotImplementedError

    def loops(self, z: float, k: int) -> list[tuple[str, NDArray[np.float64]]]:
        raise NotImplementedError

    def areas(self, z: float) -> NDArray[np.float64]:
        raise NotImplementedError


class _LayeredGeometry(_Geometry):
    """Nested layers (outer → inner); a point takes the fill of its innermost layer."""

    layers: tuple[_Layer, ...] = ()

    def region_at(self, x, y, z):
        out = np.zeros(x.shape, dtype=np.int64)
        for layer in self.layers:
            fill = 0 if layer.hole else self.labels.index(layer.label) + 1
            out[layer.inside(x, y, z)] = fill
        return out

    def loops(self, z, k):
        return [(layer.label, comp.loop(z, k)) for layer in self.layers
                for comp in layer.parts(z)]

    def areas(self, z):
        out = np.zeros(len(self.labels))
        present = []
        for layer in self.layers:
            comps = layer.parts(z)
            if comps:
                present.append((layer, sum(c.area(z) for c in comps)))
        for i, (layer, a) in enumerate(present):
            inner = present[i + 1][1] if i + 1 < len(present) else 0.0
            if not layer.hole:
                out[self.labels.index(layer.label)] += a - inner
        return out


def _single(blob: _Blob) -> Callable[[float], list[_Component]]:
    return lambda z: [_Component((blob,))] if blob.present(z) else []


def _circle(radius: Callable[[NDArray], NDArray], cx: float = 0.0) -> _Blob:
    def params(z):
        r = radius(np.asarray(z, dtype=np.float64))
        return np.full_like(r, cx), np.zeros_like(r), r, r

    return _ellipse(params)


def _inside_open(z: NDArray, lo: float, hi: float) -> NDArray[np.bool_]:
    return (z > lo) & (z < hi)


class _Cylinder(_LayeredGeometry):
    def __init__(self, radius: float = 5.0, height: float = 10.0) -> None:
        self.z_range = (0.0, height)
        disc = _circle(lambda z: np.where(_inside_open(z, 0.0, height), radius, 0.0))
        self.layers = (_Layer("solid", (disc,), _single(disc)),)
        self.volume_closed_form = {"solid": math.pi * radius**2 * height}
        self.surface_closed_form = 2 * math.pi * radius * (radius + height)


class _Cone(_LayeredGeometry):
    def __init__(self, radius: float = 5.0, height: float = 10.0) -> None:
        self.z_range = (0.0, height)
        disc = _circle(lambda z: np.where(_inside_open(z, 0.0, height),
                                          radius * (1.0 - z / height), 0.0))
        self.layers = (_Layer("solid", (disc,), _single(disc)),)
        self.volume_closed_form = {"solid": math.pi * radius**2 * height / 3.0}
        self.surface_closed_form = math.pi * radius * (radius + math.hypot(radius, height))


class _Sphere(_LayeredGeometry):
    def __init__(self, radius: float = 5.0) -> None:
        self.z_range = (-radius, radius)
        disc = _circle(lambda z: np.sqrt(np.maximum(radius**2 - z**2, 0.0)))
        self.layers = (_Layer("solid", (disc,), _single(disc)),)
        self.volume_closed_form = {"solid": 4.0 / 3.0 * math.pi * radius**3}
        self.surface_closed_form = 4.0 * math.pi * radius**2


class _HollowCylinder(_LayeredGeometry):
    def __init__(self, radius: float = 5.0, inner_radius: float = 3.0,
                 height: float = 10.0) -> None:
        if not 0 < inner_radius < radius:
            raise ValueError(f"need 0 < inner_radius < radius; got {inner_radius}, {radius}")
        self.z_range = (0.0, height)
        outer = _circle(lambda z: np.where(_inside_open(z, 0.0, height), radius, 0.0))
        inner = _circle(lambda z: np.where(_inside_open(z, 0.0, height), inner_radius, 0.0))
        self.layers = (_Layer("solid", (outer,), _single(outer)),
                       _Layer("solid", (inner,), _single(inner), hole=True))
        self.volume_closed_form = {"solid": math.pi * (radius**2 - inner_radius**2) * height}
        self.surface_closed_form = (2 * math.pi * height * (radius + inner_radius)
                                    + 2 * math.pi * (radius**2 - inner_radius**2))


class _YBranch(_LayeredGeometry):
    """A trunk disc that splits into two sheared-cylinder branches going up."""

    def __init__(self, radius: float = 2.0, trunk: float = 4.0, height: float = 12.0,
                 slope: float = 0.5) -> None:
        r, zb, h, s = radius, trunk, height, slope
        if not (0 < zb < h and s > 0):
            raise ValueError("need 0 < trunk < height and slope > 0")
        self.z_range = (0.0, h)
        z_split = zb + r / s
        self.events = (zb, z_split) if z_split < h else (zb,)

        def half(z):
            return s * np.maximum(np.asarray(z, float) - zb, 0.0)

        def disc(sign):
            def params(z):
                z = np.asarray(z, dtype=np.float64)
                rr = np.where(_inside_open(z, 0.0, h), r, 0.0)
                return sign * half(z), np.zeros_like(z), rr, rr

            return _ellipse(params)

        left, right = disc(-1.0), disc(1.0)

        def comps(z):
            if not left.present(z):
                return []
            d = float(half(z))
            if d == 0.0:
                return [_Component((right,))]
            if d < r:
                return [_Component((left, right), (0.0, 0.0))]
            return [_Component((left,)), _Component((right,))]

        self.layers = (_Layer("solid", (left, right), comps),)
        # ∫ lens area over the merging range = (r/s) ∫_0^1 2 r^2 (acos u - u sqrt(1-u^2)) du
        lens = 4.0 / 3.0 * r**3 / s if z_split <= h else None
        if lens is not None:
            vol = math.pi * r**2 * zb + 2 * math.pi * r**2 * (h - zb) - lens
            self.volume_closed_form = {"solid": vol}


class _TorusLying(_LayeredGeometry):
    def __init__(self, major: float = 4.0, minor: float = 1.5) -> None:
        if not 0 < minor < major:
            raise ValueError(f"need 0 < minor < major; got {minor}, {major}")
        big, small = major, minor
        self.z_range = (-small, small)

        def w(z):
            return np.sqrt(np.maximum(small**2 - np.asarray(z, float) ** 2, 0.0))

        outer = _circle(lambda z: np.where(w(z) > 0, big + w(z), 0.0))
        inner = _circle(lambda z: np.where(w(z) > 0, big - w(z), 0.0))
        self.layers = (_Layer("solid", (outer,), _single(outer)),
                       _Layer("solid", (inner,), _single(inner), hole=True))
        self.volume_closed_form = {"solid": 2 * math.pi**2 * big * small**2}
        self.surface_closed_form = 4 * math.pi**2 * big * small


class _TorusStanding(_Geometry):
    """Torus with its axis along x: ``x^2 + (sqrt(y^2 + z^2) - R)^2 < r^2``."""

    def __init__(self, major: float = 4.0, minor: float = 1.5) -> None:
        if not 0 < minor < major:
            raise ValueError(f"need 0 < minor < major; got {minor}, {major}")
        self.big, self.small = major, minor
        self.z_range = (-(major + minor), major + minor)
        self.events = (-(major - minor), major - minor)
        self.breaks = (-major, major)
        self.volume_closed_form = {"solid": 2 * math.pi**2 * major * minor**2}
        self.surface_closed_form = 4 * math.pi**2 * major * minor

    def region_at(self, x, y, z):
        rho = np.sqrt(y**2 + z**2)
        return (x**2 + (rho - self.big) ** 2 < self.small**2).astype(np.int64)

    def loops(self, z, k):
        big, small, az = self.big, self.small, abs(z)
        if az >= big + small:
            return []
        if az < big - small:  # two lobes, y > 0 and y < 0: phi runs once around the tube
            phi = 2.0 * np.pi * np.arange(k) / k
            x = small * np.cos(phi)
            y = np.sqrt((big + small * np.sin(phi)) ** 2 - z**2)
            upper = np.c_[x, y]
            lower = np.c_[x, -y][::-1]
            return [("solid", upper), ("solid", lower)]
        # one region: phi in [phi0, pi - phi0] traces y > 0, mirrored back along y < 0
        phi0 = math.asin((az - big) / small)
        m = k // 2 + 1
        t = np.linspace(0.0, 1.0, m)  # cluster phi at the ends, where y ~ sqrt(phi - phi0)
        phi = phi0 + (np.pi - 2.0 * phi0) * t * t * (3.0 - 2.0 * t)
        x = small * np.cos(phi)
        y = np.sqrt(np.maximum((big + small * np.sin(phi)) ** 2 - z**2, 0.0))
        top = np.c_[x, y]
        bottom = np.c_[x, -y][::-1][1:-1]
        return [("solid", np.concatenate([top, bottom]))]

    def areas(self, z):
        big, small, az = self.big, self.small, abs(z)
        if az >= big + small:
            return np.zeros(1)
        # For each x, sqrt(y^2+z^2) spans [R - w, R + w] (w = sqrt(r^2 - x^2)) cut at |z|:
        # the y extent is 2 (sqrt((R+w)^2 - z^2) - sqrt(max(R-w, |z|)^2 - z^2)). Integrate
        # x over [0, r] (symmetry), split where R - w = |z|, on smooth pieces.
        def height(x):
            w = np.sqrt(np.maximum(small**2 - x**2, 0.0))
            hi = np.sqrt(np.maximum((big + w) ** 2 - z**2, 0.0))
            lo = np.sqrt(np.maximum(np.maximum(big - w, az) ** 2 - z**2, 0.0))
            return 2.0 * (hi - lo)

        cuts = [0.0, small]
        if big - small < az:  # where R - w = |z| (|z| < R) or R + w = |z| (|z| >= R)
            xc = math.sqrt(max(small**2 - (big - az) ** 2, 0.0))
            cuts = [0.0, xc] if az >= big else [0.0, xc, small]
        total = sum(_smooth_quad(height, a, b) for a, b in zip(cuts[:-1], cuts[1:]))
        return np.array([2.0 * total])


class _Tooth(_LayeredGeometry):
    """A two-rooted molar (mm): apex at z=0, crown top at z=20, crown ~10.6 mm wide."""

    labels = ("enamel", "dentin", "pulp")
    default_slices = 30
    default_points = 96

    # Heights (chosen off round numbers so regular slice grids avoid them).
    Z_TOP, Z_CEJ, Z_F, Z_H = 20.0, 12.4, 8.8, 15.9  # top, cemento-enamel junction, furcation, bulge
    Z_CE, Z_CH, Z_PT, Z_DT = 1.15, 11.3, 14.2, 18.3  # canal ends, chamber, pulp roof, DEJ top
    AX_F, AY_F = 2.1, 3.5  # root semi-axes at the furcation
    BX_C, BY_C, BX_M, BY_M, N_BODY = 4.25, 3.95, 5.3, 4.7, 2.6  # crown cervical / maximal
    T_C, T_H = 0.25, 1.1  # enamel thickness at the CEJ and at the bulge
    PAX, PAY, CHX, CHY = 0.45, 1.0, 2.2, 1.8  # canal and chamber semi-axes
    # support (support=True): PDL thickness, alveolar crest, bone block (n=4 superellipse)
    PDL, Z_CREST, Z_BONE, BONE_X, BONE_Y, N_BONE = 0.2, 11.15, -1.95, 6.45, 5.45, 4.0

    def __init__(self, support: bool = False) -> None:
        self.z_range = (self.Z_BONE if support else 0.0, self.Z_TOP)
        left, right = self._root(-1.0), self._root(1.0)
        body_low = _Blob(self._body(lambda z: z <= self.Z_CEJ), self.N_BODY)
        body_high = _Blob(self._body(lambda z: z > self.Z_CEJ), self.N_BODY)
        dej = _Blob(self._dej, self.N_BODY)
        cl, cr = self._canal(-1.0), self._canal(1.0)
        self.z_ps = self._pulp_split()
        origin = (0.0, 0.0)

        def enamel(z):
            return [_Component((body_high,))] if body_high.present(z) else []

        def dentin(z):
            if z <= 0.0 or z >= self.Z_DT:
                return []
            if z < self.Z_F:
                return [_Component((left,)), _Component((right,))]
            if z <= self.Z_CEJ:
                return [_Component((left, right, body_low), origin)]
            return [_Component((dej,))]

        def pulp(z):
            if z <= self.Z_CE or z >= self.Z_PT:
                return []
            if z < self.z_ps:
                return [_Component((cl,)), _Component((cr,))]
            if z <= self.Z_CH:
                return [_Component((cl, cr), origin)]
            return [_Component((cr,))]

        layers = [
            _Layer("enamel", (body_high,), enamel),
            _Layer("dentin", (left, right, body_low, dej), dentin),
            _Layer("pulp", (cl, cr), pulp),
        ]
        self.events = (self.Z_F, self.z_ps, self.Z_CEJ)
        self.breaks = (self.Z_CE, self.Z_CH, self.Z_PT, self.Z_H, self.Z_DT)
        if support:
            self.labels = ("enamel", "dentin", "pulp", "pdl", "bone")
            layers = [*self._support_layers(), *layers]
            self.events = (*self.events, self.z_fp, self.Z_CREST)
            self.breaks = (*self.breaks, -self.PDL, 0.0)
        self.layers = tuple(layers)

    def _support_layers(self) -> list[_Layer]:
        """Bone block from Z_BONE to the crest, holding a PDL layer around the roots."""
        d = self.PDL

        def pdl_root(sign):
            def params(z):
                z = np.asarray(z, dtype=np.float64)
                g = self._g((z + d) / (self.Z_F + d))
                on = (z > -d) & (z <= self.Z_CREST)
                return sign * self._c(z), np.zeros_like(z), \
                    np.where(on, (self.AX_F + d) * g, 0.0), np.where(on, (self.AY_F + d) * g, 0.0)

            return _ellipse(params)

        def pdl_body(z):
            z = np.asarray(z, dtype=np.float64)
            bx, by = self._body_axes(z)
            on = (z > self.Z_F) & (z <= self.Z_CREST)
            return np.zeros_like(z), np.zeros_like(z), np.where(on, bx + d, 0.0), \
                np.where(on, by + d, 0.0)

        def bone_params(z):
            z = np.asarray(z, dtype=np.float64)
            on = (z > self.Z_BONE) & (z <= self.Z_CREST)
            return np.zeros_like(z), np.zeros_like(z), np.where(on, self.BONE_X, 0.0), \
                np.where(on, self.BONE_Y, 0.0)

        pl, pr = pdl_root(-1.0), pdl_root(1.0)
        pb = _Blob(pdl_body, self.N_BODY)
        bone = _Blob(bone_params, self.N_BONE)
        from scipy.optimize import brentq

        def gap(z):
            _, _, a, _ = pr.at(z)
            return self._c(z) - a

        self.z_fp = float(brentq(gap, 1.0, self.Z_F, xtol=1e-14))  # PDL sleeves merge

        def pdl(z):
            if z <= -d or z > self.Z_CREST:
                return []
            if z < self.z_fp:
                return [_Component((pl,)), _Component((pr,))]
            return [_Component((pl, pr, pb), (0.0, 0.0))]

        return [_Layer("bone", (bone,), _single(bone)), _Layer("pdl", (pl, pr, pb), pdl)]

    # -- profiles (vectorised in z) ---------------------------------------------------
    @staticmethod
    def _g(u):
        """Root/canal taper: 0 at the tip (rounded, ~sqrt), 1 with zero slope at u=1."""
        u = np.clip(u, 0.0, 1.0)
        return np.sqrt(u) * (1.5 - 0.5 * u)

    @staticmethod
    def _dome(q, p=2.5):
        q = np.clip(q, 0.0, 1.0)
        return (1.0 - q**p) ** (1.0 / p)

    def _c(self, z):
        return self.AX_F + 0.1 * (self.Z_F - z)

    def _root(self, sign):
        def params(z):
            z = np.asarray(z, dtype=np.float64)
            g = self._g(z / self.Z_F)
            on = (z > 0.0) & (z <= self.Z_CEJ)
            return sign * self._c(z), np.zeros_like(z), np.where(on, self.AX_F * g, 0.0), \
                np.where(on, self.AY_F * g, 0.0)

        return _ellipse(params)

    def _body_axes(self, z):
        z = np.asarray(z, dtype=np.float64)
        v = np.clip((z - self.Z_F) / (self.Z_CEJ - self.Z_F), 0.0, 1.0)
        low = np.sqrt(v * (2.0 - v))
        up = np.sin(0.5 * np.pi * np.clip((z - self.Z_CEJ) / (self.Z_H - self.Z_CEJ), 0, 1))
        dome = self._dome((z - self.Z_H) / (self.Z_TOP - self.Z_H))
        bx = np.where(z <= self.Z_CEJ, self.BX_C * low,
                      np.where(z <= self.Z_H, self.BX_C + (self.BX_M - self.BX_C) * up,
                               self.BX_M * dome))
        by = np.where(z <= self.Z_CEJ, self.BY_C * low,
                      np.where(z <= self.Z_H, self.BY_C + (self.BY_M - self.BY_C) * up,
                               self.BY_M * dome))
        on = (z > self.Z_F) & (z < self.Z_TOP)
        return np.where(on, bx, 0.0), np.where(on, by, 0.0)

    def _body(self, where):
        def params(z):
            z = np.asarray(z, dtype=np.float64)
            bx, by = self._body_axes(z)
            on = where(z)
            return np.zeros_like(z), np.zeros_like(z), np.where(on, bx, 0.0), \
                np.where(on, by, 0.0)

        return params

    def _dej(self, z):
        z = np.asarray(z, dtype=np.float64)
        bx, by = self._body_axes(z)
        t = self.T_C + (self.T_H - self.T_C) * np.clip(
            (z - self.Z_CEJ) / (self.Z_H - self.Z_CEJ), 0.0, 1.0)
        dome = self._dome((z - self.Z_H) / (self.Z_DT - self.Z_H))
        dx = np.where(z <= self.Z_H, bx - t, (self.BX_M - self.T_H) * dome)
        dy = np.where(z <= self.Z_H, by - t, (self.BY_M - self.T_H) * dome)
        on = (z > self.Z_CEJ) & (z < self.Z_DT)
        return np.zeros_like(z), np.zeros_like(z), np.where(on, dx, 0.0), np.where(on, dy, 0.0)

    def _canal_params(self, z):
        z = np.asarray(z, dtype=np.float64)
        g = self._g((z - self.Z_CE) / (self.Z_F - self.Z_CE))
        s = np.clip((z - self.Z_F) / (self.Z_CH - self.Z_F), 0.0, 1.0)
        s = s * s * (3.0 - 2.0 * s)
        dome = self._dome((z - self.Z_CH) / (self.Z_PT - self.Z_CH))
        low, mid = z <= self.Z_F, z <= self.Z_CH
        cp = np.where(low, self._c(z), np.where(mid, self._c(z) * (1 - s), 0.0))
        ax = np.where(low, self.PAX * g, np.where(mid, self.PAX + (self.CHX - self.PAX) * s,
                                                  self.CHX * dome))
        ay = np.where(low, self.PAY * g, np.where(mid, self.PAY + (self.CHY - self.PAY) * s,
                                                  self.CHY * dome))
        on = (z > self.Z_CE) & (z < self.Z_PT)
        return cp, np.where(on, ax, 0.0), np.where(on, ay, 0.0)

    def _canal(self, sign):
        def params(z):
            cp, ax, ay = self._canal_params(z)
            return sign * cp, np.zeros_like(cp), ax, ay

        return _ellipse(params)

    def _pulp_split(self) -> float:
        from scipy.optimize import brentq

        def gap(z):
            cp, ax, _ = self._canal_params(z)
            return float(cp - ax)

        return float(brentq(gap, self.Z_F, self.Z_CH, xtol=1e-14))


_GEOMETRIES: dict[str, Callable[..., _Geometry]] = {
    "tooth": _Tooth,
    "cylinder": _Cylinder,
    "cone": _Cone,
    "sphere": _Sphere,
    "hollow_cylinder": _HollowCylinder,
    "y_branch": _YBranch,
    "torus_lying": _TorusLying,
    "torus_standing": _TorusStanding,
}


# ============================================================================ public
def _switch_signature(geo: _Geometry, z: float) -> tuple:
    """Which blobs are outermost where, per component: changes mark kinks of area(z)."""
    th = 2.0 * np.pi * np.arange(1024) / 1024
    sig = []
    for layer in getattr(geo, "layers", ()):
        for comp in layer.parts(z):
            if len(comp.blobs) > 1:
                r = np.array([b.exit(z, comp.centre, th) for b in comp.blobs])
                w = r.argmax(axis=0)
                sig.append(int(np.count_nonzero(w != np.roll(w, -1))))
            else:
                sig.append(0)
    return tuple(sig)


def _kinks(geo: _Geometry, a: float, b: float, n_scan: int = 64) -> list[float]:
    """Heights in ``(a, b)`` where the outermost-blob pattern changes (to ~1e-12)."""
    zs = np.linspace(a, b, n_scan + 1)[1:-1]
    sig = [_switch_signature(geo, float(z)) for z in zs]
    out = []
    for i in range(len(zs) - 1):
        if sig[i] != sig[i + 1]:
            lo, hi, s_lo = float(zs[i]), float(zs[i + 1]), sig[i]
            for _ in range(34):
                mid = 0.5 * (lo + hi)
                if _switch_signature(geo, mid) == s_lo:
                    lo = mid
                else:
                    hi = mid
            out.append(0.5 * (lo + hi))
    return out


@functools.lru_cache(maxsize=64)
def _integrated_volumes(name: str, params: tuple, n_gauss: int = 32) -> tuple[float, ...]:
    """Volumes by Gauss–Legendre between the events and kinks of the section areas.

    A quintic change of variable on every piece flattens the square-root behaviour of
    the areas at domes and tips; the result agrees with adaptive quadrature to ~1e-10.
    """
    geo = _GEOMETRIES[name](**dict(params))
    z0, z1 = geo.z_range
    cuts = sorted({z0, z1, *(e for e in geo.events if z0 < e < z1), *geo.breaks})
    pieces = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        inner = _kinks(geo, a, b)
        pieces += list(zip([a, *inner], [*inner, b]))
    x, w = np.polynomial.legendre.leggauss(n_gauss)
    t = 0.5 * (x + 1.0)
    u = t**3 * (10.0 - 15.0 * t + 6.0 * t * t)
    du = 30.0 * t * t * (1.0 - t) ** 2 * 0.5 * w
    total = np.zeros(len(geo.labels))
    for a, b in pieces:
        for ui, wi in zip(u, du):
            total += wi * (b - a) * geo.areas(a + (b - a) * ui)
    return tuple(float(v) for v in total)


@dataclass(frozen=True)
class Phantom:
    """A synthetic object with analytic geometry; build one with :func:`get`.

    Attributes
    ----------
    name : str
    labels : tuple of str
        Region names; region id ``i + 1`` is ``labels[i]`` (as in :class:`ContourStack`).
    z_range : (float, float)
        Lowest and highest z of the solid.
    params : dict
        The shape parameters used (before scaling by ``size``).
    size : float
        Scale factor applied to every length.
    """

    name: str
    labels: tuple[str, ...]
    z_range: tuple[float, float]
    params: dict = field(default_factory=dict, compare=False)
    size: float = 1.0
    _geo: _Geometry = field(default=None, repr=False, compare=False)  # type: ignore[assignment]

    # ------------------------------------------------------------------ stacks
    def slice_heights(self, slice_spacing: float | None = None) -> NDArray[np.float64]:
        """The slice heights :meth:`stack` uses: regular, centred in ``z_range``.

        Heights within ``1e-6`` of a topological event (two contours touching) are moved
        off it by ``1e-4 * size``.
        """
        z0, z1 = self.z_range
        length = z1 - z0
        if slice_spacing is None:
            n = self._geo.default_slices
            h = length / n
        else:
            h = float(slice_spacing)
            if not h > 0:
                raise ValueError(f"slice_spacing must be positive; got {slice_spacing}")
            n = int(math.floor(length / h + 1e-9))
            if n < 1:
                raise ValueError(f"slice_spacing {h:g} is larger than the height {length:g}")
        z = z0 + 0.5 * (length - (n - 1) * h) + h * np.arange(n)
        for e in self._geo.events:
            e = e * self.size
            near = np.abs(z - e) < 1e-6 * self.size
            z[near] = e + 1e-4 * self.size
        return z

    def stack(self, slice_spacing: float | None = None,
              points_per_contour: int | None = None) -> ContourStack:
        """The contour stack of the phantom (vertices on the analytic boundary).

        Parameters
        ----------
        slice_spacing : float, optional
            Distance between slices (default: ``z`` extent / 30 for the tooth, / 20 for
            the solids). Slices are centred in :attr:`z_range`.
        points_per_contour : int, optional
            Vertices of every contour (default 96 for the tooth, 64 for the solids).

        Returns
        -------
        ContourStack
            Labels in :attr:`labels` order; ``source`` is ``"phantom:<name>"``.
        """
        k = int(points_per_contour or self._geo.default_points)
        if k < 3:
            raise ValueError(f"points_per_contour must be at least 3; got {k}")
        zs = self.slice_heights(slice_spacing)
        contours, labels, keep = [], [], []
        for z in zs:
            loops = self._geo.loops(float(z) / self.size, k)
            if loops:
                keep.append(float(z))
                contours.append([lp * self.size for _, lp in loops])
                labels.append([lab for lab, _ in loops])
        return ContourStack.from_arrays(keep, contours, labels, label_order=self.labels,
                                        source=f"phantom:{self.name}")

    def section(self, z: float, points_per_contour: int | None = None
                ) -> list[tuple[str, NDArray[np.float64]]]:
        """The contours of the section at any height ``z``: ``[(label, (k, 2) loop)]``."""
        k = int(points_per_contour or self._geo.default_points)
        return [(lab, lp * self.size) for lab, lp in self._geo.loops(float(z) / self.size, k)]

    # ------------------------------------------------------------------ analytic truth
    def region_at(self, x: ArrayLike, y: ArrayLike, z: ArrayLike) -> NDArray[np.int64]:
        """Region id (1-based, 0 = void) of points of the continuous solid; broadcasts."""
        x, y, z = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) / self.size
                                        for v in (x, y, z)))
        return self._geo.region_at(x, y, z)

    def slice_areas(self, z: float) -> NDArray[np.float64]:
        """Exact area of each label of the section at height ``z``, ``(n_regions,)``."""
        return np.asarray(self._geo.areas(float(z) / self.size)) * self.size**2

    @property
    def volumes(self) -> dict[str, float]:
        """Volume of each label of the continuous solid (closed form or integrated exactly)."""
        vol = self._geo.volume_closed_form
        if vol is None:
            key = tuple(sorted(self.params.items()))
            vals = _integrated_volumes(self.name, key)
            vol = dict(zip(self.labels, vals))
        return {k: v * self.size**3 for k, v in vol.items()}

    @property
    def surface_area(self) -> float | None:
        """Area of the outer surface (closed form), or ``None`` where there is none."""
        s = self._geo.surface_closed_form
        return None if s is None else s * self.size**2

    @property
    def bounds(self) -> NDArray[np.float64]:
        """``[xmin, ymin, zmin, xmax, ymax, zmax]`` of the solid (from dense sections)."""
        z0, z1 = self.z_range
        zs = z0 + (z1 - z0) * (np.arange(400) + 0.5 * math.sqrt(2.0)) / 401
        pts = [lp for z in zs for _, lp in self._geo.loops(float(z) / self.size, 256)]
        pts = np.concatenate(pts) * self.size
        return np.r_[pts.min(axis=0), z0, pts.max(axis=0), z1]

    # ------------------------------------------------------------------ volumes
    def _grid(self, spacing: float | ArrayLike, margin: float):
        from slicefem.volume import ImageVolume  # noqa: F401 (import check)

        sp = np.broadcast_to(np.asarray(spacing, dtype=np.float64), (3,)).copy()
        if (sp <= 0).any():
            raise ValueError(f"spacing must be positive; got {sp.tolist()}")
        b = self.bounds
        lo, hi = b[:3] - margin, b[3:] + margin
        n = np.ceil((hi - lo) / sp).astype(int) + 1
        origin = 0.5 * (lo + hi) - 0.5 * sp * (n - 1)
        axes = [origin[i] + sp[i] * np.arange(n[i]) for i in range(3)]
        return sp, origin, axes

    def _labels_on(self, axes) -> NDArray[np.int64]:
        x, y = np.meshgrid(axes[0], axes[1], indexing="ij")
        out = np.empty((len(axes[0]), len(axes[1]), len(axes[2])), dtype=np.uint8)
        for k, z in enumerate(axes[2]):
            out[:, :, k] = self.region_at(x, y, np.full_like(x, z))
        return out

    def label_volume(self, spacing: float | ArrayLike = 0.25) -> Any:
        """The phantom sampled at voxel centres: region ids on a regular grid.

        Parameters
        ----------
        spacing : float or (3,) float, default: 0.25

        Returns
        -------
        slicefem.volume.ImageVolume
            ``uint8`` region ids (0 = void), two voxels of void around the object;
            ``meta["labels"]`` is :attr:`labels`.
        """
        from slicefem.volume import ImageVolume

        sp, origin, axes = self._grid(spacing, 2.0 * float(np.max(spacing)))
        vals = self._labels_on(axes)
        return ImageVolume(vals, spacing=sp, origin=origin, name="label",
                           meta={"labels": self.labels, "phantom": self.name})

    def ct_volume(self, spacing: float | ArrayLike = 0.25, noise: float = 20.0,
                  seed: int = 0) -> Any:
        """A CT-like intensity volume (HU-like ``float32``) of the phantom.

        Air (-1000) around a block of soft tissue (40) that encloses the object with a
        1.5 mm margin; the labels take :data:`HU` values; a Gaussian blur of 0.6 voxel and
        Gaussian noise of standard deviation ``noise`` follow.

        Returns
        -------
        slicefem.volume.ImageVolume
            ``meta["labels"]``, ``meta["hu"]`` (label → HU) and ``meta["soft_tissue_box"]``.
        """
        from scipy.ndimage import gaussian_filter

        from slicefem.volume import ImageVolume

        pad = 1.5 * self.size
        sp, origin, axes = self._grid(spacing, pad + 3.0 * float(np.max(spacing)))
        lab = self._labels_on(axes)
        hu = np.array([HU["air"]] + [HU.get(n, HU["solid"]) for n in self.labels])
        b = self.bounds
        box = [(ax >= b[i] - pad) & (ax <= b[i + 3] + pad) for i, ax in enumerate(axes)]
        tissue = box[0][:, None, None] & box[1][None, :, None] & box[2][None, None, :]
        vals = np.where(lab > 0, hu[lab], np.where(tissue, HU["soft_tissue"], HU["air"]))
        vals = gaussian_filter(vals.astype(np.float64), sigma=0.6)
        if noise > 0:
            vals = vals + np.random.default_rng(seed).normal(0.0, noise, vals.shape)
        return ImageVolume(vals.astype(np.float32), spacing=sp, origin=origin, name="HU",
                           meta={"labels": self.labels, "phantom": self.name,
                                 "hu": dict(zip(("void", *self.labels), hu.tolist())),
                                 "soft_tissue_box": np.r_[b[:3] - pad, b[3:] + pad].tolist()})


def get(name: str, *, size: float = 1.0, **params: Any) -> Phantom:
    """Build phantom ``name`` (one of :data:`NAMES`).

    Parameters
    ----------
    name : str
    size : float, default: 1.0
        Scale applied to every length (the tooth is ~20 mm tall at ``size=1``).
    **params
        Shape parameters of the phantom (see the module table), in unscaled units.

    Examples
    --------
    >>> p = get("sphere", radius=2.0)
    >>> p.z_range
    (-2.0, 2.0)
    """
    if name not in _GEOMETRIES:
        raise ValueError(f"unknown phantom {name!r}; choose one of {', '.join(NAMES)}")
    size = float(size)
    if not size > 0:
        raise ValueError(f"size must be positive; got {size}")
    try:
        geo = _GEOMETRIES[name](**params)
    except TypeError as err:
        raise ValueError(f"phantom {name!r}: {err}") from None
    z0, z1 = geo.z_range
    return Phantom(name=name, labels=tuple(geo.labels), z_range=(z0 * size, z1 * size),
                   params=dict(params), size=size, _geo=geo)
