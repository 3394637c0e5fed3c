"""A numpy emission–absorption reference renderer (the ground truth for the others).

Rays leave the pixel centres of a :class:`~slicefem.rendering.camera.ParallelCamera` and are
sampled on view-aligned planes anchored at the volume centre (depths ``k * d`` for integer
``k``), restricted to the volume's bounding box; samples are trilinear. Each sample is
classified by the transfer function (post-classification by default), its opacity corrected
for the step ``d`` (``1 - (1 - a) ** (d / unit_distance)``) and composited
(premultiplied colour, over black).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from slicefem.rendering.camera import ParallelCamera
from slicefem.rendering.transfer import TransferFunction, TransferFunction2D, corrected_opacity
from slicefem.volume import ImageVolume

__all__ = ["ClipPlane", "RenderedImage", "plane_depths", "reference_render",
           "gradient_magnitude"]


@dataclass(frozen=True, slots=True)
class ClipPlane:
    """Keeps the half-space ``(x - origin) . normal >= 0`` (VTK keeps the side the normal
    points to)."""

    origin: tuple[float, float, float]
    normal: tuple[float, float, float]

    def keep(self, pts: NDArray[np.float64]) -> NDArray[np.bool_]:
        n = np.asarray(self.normal, dtype=float)
        return (pts - np.asarray(self.origin, dtype=float)) @ n >= 0.0


@dataclass(frozen=True, slots=True)
class RenderedImage:
    """An image with its depth and what made it.

    Attributes
    ----------
    rgba : (h, w, 4) float
        Premultiplied colour and opacity in [0, 1] (what you see over black in ``rgb``).
    depth : (h, w) float
        Depth along the view direction (world units from the focal plane) of the nearest
        sample that contributed; ``inf`` where nothing did.
    info : dict
        The renderer, mapper, sample distance, timings, etc.
    """

    rgba: NDArray[np.float64]
    depth: NDArray[np.float64]
    info: dict = field(default_factory=dict)

    @property
    def rgb(self) -> NDArray[np.float64]:
        return self.rgba[..., :3]

    def to_uint8(self, background=(0.0, 0.0, 0.0)) -> NDArray[np.uint8]:
        """RGB over ``background`` as 8-bit."""
        bg = np.asarray(background, dtype=float)
        out = self.rgba[..., :3] + (1.0 - self.rgba[..., 3:4]) * bg
        return np.clip(np.round(out * 255.0), 0, 255).astype(np.uint8)


def gradient_magnitude(volume: ImageVolume) -> NDArray[np.float64]:
    """|grad value| in value units per world unit (central differences), (nx, ny, nz)."""
    g = np.gradient(np.asarray(volume.values, dtype=np.float64), *volume.spacing)
    return np.sqrt(g[0] ** 2 + g[1] ** 2 + g[2] ** 2)


def plane_depths(volume: ImageVolume, camera: ParallelCamera, step: float) -> NDArray:
    """Depths (from the focal plane, along the view) of the sampling planes crossing the
    volume's bounding cube, anchored so that a plane passes through the volume centre;
    sorted front to back."""
    b = volume.bounds
    centre = 0.5 * (b[:3] + b[3:])
    radius = 0.5 * float(np.linalg.norm(b[3:] - b[:3]))
    c = float((centre - camera.focal) @ camera.direction)
    k = np.arange(-int(np.floor(radius / step)), int(np.floor(radius / step)) + 1)
    return c + k * step


def _box_interval(origins: NDArray, d: NDArray, lo: NDArray, hi: NDArray):
    """Ray parameters [t0, t1] of the box for rays ``origins + t d``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        ta = (lo - origins) * inv
        tb = (hi - origins) * inv
    ta = np.where(np.isfinite(ta), ta, np.where((origins >= lo) & (origins <= hi), -np.inf,
                                                np.inf))
    tb = np.where(np.isfinite(tb), tb, np.where((origins >= lo) & (origins <= hi), np.inf,
                                                -np.inf))
    t0 = np.max(np.minimum(ta, tb), axis=-1)
    t1 = np.min(np.maximum(ta, tb), axis=-1)
    return t0, t1


def _sample(arr: NDArray, coords: NDArray) -> NDArray:
    return ndimage.map_coordinates(arr, coords, order=1, mode="nearest", prefilter=False)


def reference_render(volume: ImageVolume, tf: TransferFunction | TransferFunction2D,
                     camera: ParallelCamera, *, sample_distance: float = 0.5,
                     mode: str = "composite", second: ImageVolume | None = None,
                     clip_planes: tuple[ClipPlane, ...] = (), classify: str = "post",
                     order: str = "front_to_back") -> RenderedImage:
    """Render ``volume`` by straightforward ray marching (slow, exact to the model).

    Parameters
    ----------
    volume : ImageVolume
    tf : TransferFunction or TransferFunction2D
        A 2D function's second axis is the gradient magnitude or, when ``tf.second`` names
        a field, ``second`` (a volume on the same grid).
    camera : ParallelCamera
    sample_distance : float
        Step between sampling planes, world units.
    mode : {"composite", "mip", "minip"}
    clip_planes : tuple of ClipPlane
        Samples outside any plane's kept half-space are transparent.
    classify : {"post", "pre"}
        Interpolate values then classify ("post"), or classify voxels into premultiplied
        RGBA and interpolate that ("pre", the texture method's model).
    order : {"front_to_back", "back_to_front"}
        Compositing order (the two give the same image up to rounding).

    Returns
    -------
    RenderedImage
    """
    if mode not in ("composite", "mip", "minip"):
        raise ValueError(f"mode must be composite, mip or minip; got {mode!r}")
    if sample_distance <= 0:
        raise ValueError(f"sample_distance must be > 0; got {sample_distance}")
    vals = np.asarray(volume.values, dtype=np.float64)
    h, w = camera.size
    pix = camera.pixel_points().reshape(-1, 3)
    d = camera.direction
    lo, hi = volume.bounds[:3], volume.bounds[3:]
    t0, t1 = _box_interval(pix, d, lo, hi)
    depths = plane_depths(volume, camera, sample_distance)
    if order == "back_to_front":
        depths = depths[::-1]
    elif order != "front_to_back":
        raise ValueError(f"order must be front_to_back or back_to_front; got {order!r}")
    unit = tf.unit_distance
    is2d = isinstance(tf, TransferFunction2D)
    aux = None
    if is2d and tf.second != "gradient_magnitude":
        if second is None or second.shape != volume.shape:
            raise ValueError(f"the 2D transfer function needs the field {tf.second!r} on the "
                             "volume's grid (argument second)")
        aux = np.asarray(second.values, dtype=np.float64)
    elif (is2d and tf.second == "gradient_magnitude") or (
            not is2d and tf.gradient_opacity is not None):
        aux = gradient_magnitude(volume)
    pre = None
    if classify == "pre":
        if is2d:
            rgba = tf.lookup(vals, aux)
        else:
            rgba = tf.rgba(vals, aux)
        rgba[..., :3] *= rgba[..., 3:4]
        pre = [rgba[..., i] for i in range(4)]
    elif classify != "post":
        raise ValueError(f"classify must be post or pre; got {classify!r}")

    n = pix.shape[0]
    col = np.zeros((n, 3))
    acc = np.zeros(n)
    depth = np.full(n, np.inf)
    extreme = np.full(n, -np.inf if mode == "mip" else np.inf)
    hit = np.zeros(n, dtype=bool)
    for tk in depths:
        inside = (tk >= t0) & (tk <= t1)
        if not inside.any():
            continue
        idx = np.flatnonzero(inside)
        pts = pix[idx] + tk * d
        if clip_planes:
            keep = np.ones(idx.size, dtype=bool)
            for cp in clip_planes:
                keep &= cp.keep(pts)
            idx, pts = idx[keep], pts[keep]
            if idx.size == 0:
                continue
        coords = ((pts - volume.origin) / volume.spacing).T
        if mode != "composite":
            v = _sample(vals, coords)
            if mode == "mip":
                extreme[idx] = np.maximum(extreme[idx], v)
            else:
                extreme[idx] = np.minimum(extreme[idx], v)
            hit[idx] = True
            depth[idx] = np.minimum(depth[idx], tk)
            continue
        if pre is not None:
            s = np.stack([_sample(c, coords) for c in pre], axis=-1)
            a_unit = np.clip(s[:, 3], 0.0, 1.0)
            a = corrected_opacity(a_unit, sample_distance, unit)
            with np.errstate(divide="ignore", invalid="ignore"):
                scale = np.where(a_unit > 0, a / a_unit, 0.0)
            c = s[:, :3] * scale[:, None]
        else:
            v = _sample(vals, coords)
            if is2d:
                rgba = tf.lookup(v, _sample(aux, coords))
            else:
                rgba = tf.rgba(v, None if aux is None else _sample(aux, coords))
            a = corrected_opacity(rgba[:, 3], sample_distance, unit)
            c = rgba[:, :3] * a[:, None]
        if order == "front_to_back":
            tr = (1.0 - acc[idx])[:, None]
            col[idx] += tr * c
            acc[idx] += tr[:, 0] * a
            nz = a > 0
            depth[idx[nz]] = np.minimum(depth[idx[nz]], tk)
        else:
            col[idx] = c + (1.0 - a)[:, None] * col[idx]
            acc[idx] = a + (1.0 - a) * acc[idx]
            nz = a > 0
            depth[idx[nz]] = tk
    if mode != "composite":
        ev = np.where(hit, extreme, 0.0)
        if is2d:
            rgba = tf.lookup(ev, np.zeros_like(ev))
        else:
            rgba = tf.rgba(ev)
        a = np.where(hit, rgba[:, 3], 0.0)
        col = rgba[:, :3] * a[:, None]
        acc = a
        depth = np.where(hit & (a > 0), depth, np.inf)
    img = np.concatenate([col, acc[:, None]], axis=1).reshape(h, w, 4)
    info = {"renderer": "reference", "mode": mode, "sample_distance": sample_distance,
            "n_planes": int(len(depths)), "classify": classify}
    if mode != "composite":
        info["extreme_value"] = np.where(hit, extreme, np.nan).reshape(h, w)
    return RenderedImage(img, depth.reshape(h, w), info)
