"""DVRT: direct volume rendering with a 3D texture (seed 000 §3, after [Gel96]).

Two stages, as in the seed:

1. **Texture.** Voxels are *classified* into an RGBA texture from the transfer functions and
   the material definitions (a material is a range of values with illumination coefficients);
   a voxel is *reflecting* when its gradient magnitude reaches its material's threshold (a
   boundary between materials) and *ambient* otherwise. Gradients are quantised to a table of
   unit vectors (an icosphere subdivided ``gradient_levels`` times); a *reflection table* gives
   the diffuse and specular terms of every table vector for the current light and view. An
   ambient texel is the transfer-function colour times the material's ambient coefficient; a
   reflecting texel adds the diffuse and specular terms from the table.
2. **Sampling.** Planes perpendicular to the view direction cut the bounding cube (side = the
   volume's diagonal) at the user's sample distance; each plane is sampled only inside its
   *texture polygon* (the plane ∩ the box of the texture's visible texels), back to front,
   trilinearly, blending
   into an RGBA image and setting a Z image to the plane depth wherever a sample has
   non-zero opacity. Parallel projection.

The two invalidation events are explicit and counted (``DVRTRenderer.counters``):
a transfer-function, material or gradient-parameter change *reclassifies*; a light or view
change *rebuilds the reflection table* (only when shading is on). Both rebuild the texture.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from slicefem.rendering.camera import ParallelCamera, orbit_camera
from slicefem.rendering.reference import ClipPlane, RenderedImage, plane_depths
from slicefem.rendering.transfer import TransferFunction, TransferFunction2D
from slicefem.volume import ImageVolume

__all__ = ["DVRTRenderer", "Material", "dvrt_render", "texture_polygon", "unit_vector_table"]


@dataclass(frozen=True, slots=True)
class Material:
    """A range of values with its illumination coefficients (the seed's ``AddMaterial``).

    Attributes
    ----------
    value_range : (float, float)
        Voxels with ``lo <= value <= hi`` belong to the material (first match wins).
    ambient, diffuse, specular, specular_power : float
    gradient_threshold : float
        Voxels of the material with ``|grad| >= gradient_threshold`` are reflecting.
    name : str
    """

    value_range: tuple[float, float]
    ambient: float = 0.3
    diffuse: float = 0.7
    specular: float = 0.2
    specular_power: float = 10.0
    gradient_threshold: float = 0.0
    name: str = "material"


def unit_vector_table(levels: int = 3) -> NDArray[np.float64]:
    """Unit vectors of an icosahedron subdivided ``levels`` times, (n, 3)
    (12, 42, 162, 642, 2562, ... vectors).

    Examples
    --------
    >>> unit_vector_table(2).shape
    (162, 3)
    """
    t = (1.0 + 5 ** 0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]],
                 dtype=float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                  [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                  [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                  [8, 6, 7], [9, 8, 1]])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(levels):
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        ue, inv = np.unique(e, axis=0, return_inverse=True)
        mid = v[ue[:, 0]] + v[ue[:, 1]]
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = inv.reshape(3, -1).T + len(v)
        v = np.vstack([v, mid])
        a, b, c = f[:, 0], f[:, 1], f[:, 2]
        ab, bc, ca = m[:, 0], m[:, 1], m[:, 2]
        f = np.concatenate([np.c_[a, ab, ca], np.c_[b, bc, ab], np.c_[c, ca, bc],
                            np.c_[ab, bc, ca]])
    return v


def texture_polygon(bounds: ArrayLike, point: ArrayLike, normal: ArrayLike) -> NDArray:
    """The polygon where the plane through ``point`` with ``normal`` cuts the box
    ``bounds`` (xmin..zmax): (k, 3) vertices in order around the polygon, k in 0, 3..6."""
    b = np.asarray(bounds, dtype=float).reshape(6)
    lo, hi = b[:3], b[3:]
    n = np.asarray(normal, dtype=float)
    p0 = np.asarray(point, dtype=float)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    edges = [(i, j) for i in range(8) for j in range(i + 1, 8)
             if np.count_nonzero(corners[i] != corners[j]) == 1]
    s = (corners - p0) @ n
    pts = []
    for i, j in edges:
        if (s[i] <= 0 <= s[j]) or (s[j] <= 0 <= s[i]):
            if s[i] == s[j]:
                pts += [corners[i], corners[j]]
            else:
                t = s[i] / (s[i] - s[j])
                pts.append(corners[i] + t * (corners[j] - corners[i]))
    if len(pts) < 3:
        return np.zeros((0, 3))
    pts = np.unique(np.round(np.array(pts), 12), axis=0)
    if len(pts) < 3:
        return np.zeros((0, 3))
    c = pts.mean(axis=0)
    u = pts[0] - c
    if np.linalg.norm(u) == 0:
        return np.zeros((0, 3))
    u /= np.linalg.norm(u)
    v = np.cross(n / np.linalg.norm(n), u)
    ang = np.arctan2((pts - c) @ v, (pts - c) @ u)
    return pts[np.argsort(ang)]


@numba.njit(cache=True, parallel=True, fastmath=False)
def _sample_planes(tex, origin, spacing, shape, focal, dvec, rvec, uvec, pix, h, w,
                   depths, polys, npoly, step, unit, clip_o, clip_n, stop, rgba, zimg):
    """Back-to-front plane sampling: ``depths`` are sorted far to near."""
    nplanes = depths.shape[0]
    expo = step / unit
    for row in numba.prange(h):
        yrow = h / 2.0 - (row + 0.5)
        for k in range(nplanes):
            m = npoly[k]
            if m < 3:
                continue
            # span of the texture polygon on this row (polygon in pixel units)
            cmin = 1e300
            cmax = -1e300
            for e in range(m):
                x0 = polys[k, e, 0]
                y0 = polys[k, e, 1]
                x1 = polys[k, (e + 1) % m, 0]
                y1 = polys[k, (e + 1) % m, 1]
                if (y0 <= yrow <= y1) or (y1 <= yrow <= y0):
                    if y1 == y0:
                        xa = min(x0, x1)
                        xb = max(x0, x1)
                    else:
                        t = (yrow - y0) / (y1 - y0)
                        xa = x0 + t * (x1 - x0)
                        xb = xa
                    cmin = min(cmin, xa)
                    cmax = max(cmax, xb)
            if cmax < cmin:
                continue
            c0 = max(0, int(np.ceil(cmin + w / 2.0 - 0.5 - 1e-9)))
            c1 = min(w - 1, int(np.floor(cmax + w / 2.0 - 0.5 + 1e-9)))
            tk = depths[k]
            for col in range(c0, c1 + 1):
                if tk >= stop[row, col]:
                    continue
                xc = (col + 0.5 - w / 2.0) * pix
                yc = yrow * pix
                px = focal[0] + tk * dvec[0] + xc * rvec[0] + yc * uvec[0]
                py = focal[1] + tk * dvec[1] + xc * rvec[1] + yc * uvec[1]
                pz = focal[2] + tk * dvec[2] + xc * rvec[2] + yc * uvec[2]
                clipped = False
                for q in range(clip_o.shape[0]):
                    if ((px - clip_o[q, 0]) * clip_n[q, 0] + (py - clip_o[q, 1]) * clip_n[q, 1]
                            + (pz - clip_o[q, 2]) * clip_n[q, 2]) < 0.0:
                        clipped = True
                        break
                if clipped:
                    continue
                fx = min(max((px - origin[0]) / spacing[0], 0.0), shape[0] - 1.0)
                fy = min(max((py - origin[1]) / spacing[1], 0.0), shape[1] - 1.0)
                fz = min(max((pz - origin[2]) / spacing[2], 0.0), shape[2] - 1.0)
                i0 = min(int(fx), shape[0] - 2) if shape[0] > 1 else 0
                j0 = min(int(fy), shape[1] - 2) if shape[1] > 1 else 0
                k0 = min(int(fz), shape[2] - 2) if shape[2] > 1 else 0
                ax = fx - i0
                ay = fy - j0
                az = fz - k0
                i1 = min(i0 + 1, shape[0] - 1)
                j1 = min(j0 + 1, shape[1] - 1)
                k1 = min(k0 + 1, shape[2] - 1)
                s0 = 0.0
                s1 = 0.0
                s2 = 0.0
                s3 = 0.0
                for corner in range(8):
                    ii = i1 if corner & 1 else i0
                    jj = j1 if corner & 2 else j0
                    kk = k1 if corner & 4 else k0
                    wt = ((ax if corner & 1 else 1.0 - ax) * (ay if corner & 2 else 1.0 - ay)
                          * (az if corner & 4 else 1.0 - az))
                    if wt == 0.0:
                        continue
                    s0 += wt * tex[ii, jj, kk, 0]
                    s1 += wt * tex[ii, jj, kk, 1]
                    s2 += wt * tex[ii, jj, kk, 2]
                    s3 += wt * tex[ii, jj, kk, 3]
                if s3 <= 0.0:
                    continue
                a_unit = min(s3, 1.0)
                a = 1.0 - (1.0 - a_unit) ** expo
                sc = a / a_unit
                rgba[row, col, 0] = s0 * sc + (1.0 - a) * rgba[row, col, 0]
                rgba[row, col, 1] = s1 * sc + (1.0 - a) * rgba[row, col, 1]
                rgba[row, col, 2] = s2 * sc + (1.0 - a) * rgba[row, col, 2]
                rgba[row, col, 3] = a + (1.0 - a) * rgba[row, col, 3]
                zimg[row, col] = tk


def _upsampled(values: NDArray, f: int) -> NDArray:
    """Trilinear upsampling by ``f`` keeping the corner samples ((n - 1) f + 1 per axis)."""
    if f == 1:
        return values
    from scipy import ndimage
    shape = [(n - 1) * f + 1 for n in values.shape]
    coords = np.meshgrid(*[np.arange(m) / f for m in shape], indexing="ij", sparse=False)
    return ndimage.map_coordinates(values, coords, order=1, mode="nearest", prefilter=False)


class DVRTRenderer:
    """The 3D-texture renderer with its cached texture and invalidation events.

    Parameters
    ----------
    volume : ImageVolume
    tf : TransferFunction or TransferFunction2D
    materials : sequence of Material, optional
        Default: one material over the whole value range with ``tf.shading``'s coefficients
        and ``gradient_threshold`` = 5% of the largest gradient magnitude.
    shade : bool, default: False
        Directional lighting through the reflection table (the seed's ``ShadeOn``).
    gradient_levels : int, default: 3
        Refinement of the unit-vector table (642 vectors at 3).
    light_direction : (3,) float or None
        Direction the light travels, in world coordinates; None: a headlight along the view.
    second : ImageVolume, optional
        The second field of a value × field 2D transfer function.
    supersample : int, default: 1
        Texture resolution relative to the data (the values are trilinearly upsampled
        before classification): 2 brings the texture method closer to post-classified ray
        casting at 8x the texture memory.

    Attributes
    ----------
    counters : dict
        ``gradients``, ``classifications``, ``reflection_tables``, ``textures``,
        ``renders``: how many times each stage ran.
    """

    def __init__(self, volume: ImageVolume, tf: TransferFunction | TransferFunction2D, *,
                 materials=None, shade: bool = False, gradient_levels: int = 3,
                 light_direction: ArrayLike | None = None,
                 second: ImageVolume | None = None, supersample: int = 1) -> None:
        self.volume = volume
        f = int(supersample)
        if f < 1:
            raise ValueError(f"supersample must be >= 1; got {supersample}")
        self.supersample = f
        self._values = _upsampled(np.asarray(volume.values, dtype=np.float64), f)
        self._tex_spacing = np.asarray(volume.spacing, float) / f
        self._tf = tf
        self._materials = None if materials is None else tuple(materials)
        self._second = None if second is None else second.with_values(
            _upsampled(np.asarray(second.values, dtype=np.float64), f))
        self.shade = bool(shade)
        self._levels = int(gradient_levels)
        self._light = None if light_direction is None else np.asarray(light_direction, float)
        self._view: NDArray | None = None
        self.counters = dict.fromkeys(
            ("gradients", "classifications", "reflection_tables", "textures", "renders"), 0)
        self._grad_ok = self._class_ok = self._refl_ok = self._tex_ok = False
        self.timings: dict[str, float] = {}

    # -- events -------------------------------------------------------------------------
    def set_transfer_function(self, tf: TransferFunction | TransferFunction2D) -> None:
        """New transfer function: reclassify on the next render."""
        self._tf = tf
        self._class_ok = self._tex_ok = False

    def set_materials(self, materials) -> None:
        self._materials = tuple(materials)
        self._class_ok = self._tex_ok = False

    def set_gradient_levels(self, levels: int) -> None:
        """New gradient quantisation: re-quantise and reclassify."""
        self._levels = int(levels)
        self._grad_ok = self._class_ok = self._refl_ok = self._tex_ok = False

    def set_light(self, direction: ArrayLike | None) -> None:
        """New light: rebuild the reflection table (when shading) on the next render."""
        self._light = None if direction is None else np.asarray(direction, float)
        if self.shade:
            self._refl_ok = self._tex_ok = False

    def set_view(self, direction: ArrayLike) -> None:
        """New view direction: rebuild the reflection table (when shading)."""
        d = np.asarray(direction, float) / np.linalg.norm(direction)
        if self._view is not None and np.allclose(d, self._view, atol=1e-12):
            return
        self._view = d
        if self.shade:
            self._refl_ok = self._tex_ok = False

    # -- stages -------------------------------------------------------------------------
    def _gradients(self) -> None:
        t = time.perf_counter()
        g = np.stack(np.gradient(self._values, *self._tex_spacing), axis=-1)
        self._gmag = np.linalg.norm(g, axis=-1)
        self._table = unit_vector_table(self._levels)
        nz = self._gmag > 0
        unit = np.zeros_like(g)
        unit[nz] = g[nz] / self._gmag[nz, None]
        _, idx = cKDTree(self._table).query(unit.reshape(-1, 3))
        self._gidx = idx.reshape(self._values.shape).astype(np.int32)
        self._grad_ok = True
        self.counters["gradients"] += 1
        self.timings["gradients"] = time.perf_counter() - t

    def _default_materials(self) -> tuple[Material, ...]:
        sh = self._tf.shading
        gmax = float(self._gmag.max()) if self._gmag.size else 0.0
        return (Material((-np.inf, np.inf), sh.ambient, sh.diffuse, sh.specular,
                         sh.specular_power, 0.05 * gmax, "default"),)

    def _classify(self) -> None:
        t = time.perf_counter()
        tf = self._tf
        if isinstance(tf, TransferFunction2D):
            if tf.second == "gradient_magnitude":
                base = tf.lookup(self._values, self._gmag)
            else:
                if self._second is None:
                    raise ValueError(f"the 2D transfer function needs the field {tf.second!r}")
                base = tf.lookup(self._values, np.asarray(self._second.values, float))
        else:
            base = tf.rgba(self._values, self._gmag if tf.gradient_opacity is not None
                           else None)
        self._base = base
        mats = self._materials or self._default_materials()
        self._mats = mats
        mid = np.full(self._values.shape, len(mats), dtype=np.int32)  # len = none
        for i in range(len(mats) - 1, -1, -1):
            lo, hi = mats[i].value_range
            mid[(self._values >= lo) & (self._values <= hi)] = i
        thr = np.array([m.gradient_threshold for m in mats] + [np.inf])
        self._mid = mid
        self._reflecting = self._gmag >= thr[mid]
        self._class_ok = True
        self.counters["classifications"] += 1
        self.timings["classification"] = time.perf_counter() - t

    def _reflection_table(self) -> None:
        t = time.perf_counter()
        view = self._view if self._view is not None else np.array([0.0, 0.0, -1.0])
        light = self._light if self._light is not None else view
        lvec = -light / np.linalg.norm(light)      # towards the light
        evec = -view                                # towards the eye
        hvec = (lvec + evec) / max(np.linalg.norm(lvec + evec), 1e-12)
        nl = np.abs(self._table @ lvec)             # two-sided, as VTK's volume shading
        nh = np.abs(self._table @ hvec)
        rows = []
        for m in self._mats:
            rows.append(np.stack([m.ambient + m.diffuse * nl,
                                  m.specular * nh ** m.specular_power], axis=-1))
        rows.append(np.stack([np.ones_like(nl), np.zeros_like(nl)], axis=-1))  # no material
        self._refl = np.stack(rows)                  # (n_mat + 1, n_vectors, 2)
        self._refl_ok = True
        self.counters["reflection_tables"] += 1
        self.timings["reflection_table"] = time.perf_counter() - t

    def _texture(self) -> None:
        t = time.perf_counter()
        rgb = self._base[..., :3].copy()
        a = self._base[..., 3]
        if self.shade:
            amb = np.array([m.ambient for m in self._mats] + [1.0])[self._mid]
            terms = self._refl[self._mid, self._gidx]            # (..., 2)
            refl = self._reflecting
            factor = np.where(refl, terms[..., 0], amb)
            spec = np.where(refl, terms[..., 1], 0.0)
            rgb = np.clip(rgb * factor[..., None] + spec[..., None], 0.0, 1.0)
        tex = np.empty(self._values.shape + (4,), dtype=np.float32)
        tex[..., :3] = rgb * a[..., None]
        tex[..., 3] = a
        self._tex = tex
        # the box of visible texels, one texel wider (trilinear samples outside it are
        # exactly transparent): the texture polygons are cut from this box
        nz = np.nonzero(a > 0)
        if nz[0].size:
            lo = np.array([max(int(i.min()) - 1, 0) for i in nz])
            hi = np.array([min(int(i.max()) + 1, n - 1) for i, n in zip(nz, a.shape)])
            org = np.asarray(self.volume.origin, float)
            self._visible = np.r_[org + lo * self._tex_spacing, org + hi * self._tex_spacing]
        else:
            self._visible = None
        self._tex_ok = True
        self.counters["textures"] += 1
        self.timings["texture"] = time.perf_counter() - t

    @property
    def texture(self) -> NDArray[np.float32]:
        """The premultiplied RGBA texture (nx, ny, nz, 4), opacity per unit distance."""
        self._update()
        return self._tex

    def _update(self) -> None:
        if not self._grad_ok:
            self._gradients()
        if not self._class_ok:
            self._classify()
        if self.shade and not self._refl_ok:
            self._reflection_table()
        if not self._tex_ok:
            self._texture()

    def render(self, camera: ParallelCamera, *, sample_distance: float = 0.5,
               clip_planes: tuple[ClipPlane, ...] = (),
               stop_depth: NDArray | None = None) -> RenderedImage:
        """Render one frame; only the invalidated stages run again.

        ``stop_depth`` (h, w): depth (from the focal plane) of opaque geometry per pixel;
        samples at or behind it are skipped, so the image composites correctly over it.
        """
        t_all = time.perf_counter()
        self.set_view(camera.direction)
        self._update()
        t = time.perf_counter()
        h, w = camera.size
        vol = self.volume
        depths = plane_depths(vol, camera, sample_distance)[::-1]  # back to front
        pix = camera.pixel_size
        polys = np.zeros((len(depths), 6, 2))
        npoly = np.zeros(len(depths), dtype=np.int64)
        for k, tk in enumerate(depths):
            if self._visible is None:
                break
            poly = texture_polygon(self._visible, camera.focal + tk * camera.direction,
                                   camera.direction)
            if len(poly) >= 3:
                rel = poly - camera.focal
                polys[k, :len(poly), 0] = rel @ camera.right / pix
                polys[k, :len(poly), 1] = rel @ camera.up / pix
                npoly[k] = len(poly)
        rgba = np.zeros((h, w, 4))
        zimg = np.full((h, w), np.inf)
        co = np.array([c.origin for c in clip_planes], float).reshape(-1, 3)
        cn = np.array([c.normal for c in clip_planes], float).reshape(-1, 3)
        _sample_planes(self._tex, vol.origin, self._tex_spacing,
                       np.array(self._values.shape, np.int64),
                       camera.focal, camera.direction, camera.right, camera.up, pix, h, w,
                       depths, polys, npoly, float(sample_distance),
                       float(self._tf.unit_distance), co, cn,
                       (np.full((h, w), np.inf) if stop_depth is None
                        else np.asarray(stop_depth, float).reshape(h, w)), rgba, zimg)
        self.counters["renders"] += 1
        self.timings["sampling"] = time.perf_counter() - t
        self.timings["frame"] = time.perf_counter() - t_all
        return RenderedImage(rgba, zimg, {
            "renderer": "dvrt", "mapper": "dvrt", "sample_distance": sample_distance,
            "n_planes": int(len(depths)), "shade": self.shade,
            "n_unit_vectors": int(len(self._table)), "counters": dict(self.counters),
            "supersample": self.supersample,
            "timings": dict(self.timings)})


def dvrt_render(volume: ImageVolume, tf, camera: ParallelCamera | None = None, *,
                sample_distance: float = 0.5, shade: bool = False, materials=None,
                clip_planes: tuple[ClipPlane, ...] = (), second: ImageVolume | None = None,
                size: tuple[int, int] = (128, 128), **kw) -> RenderedImage:
    """One-shot DVRT render (see :class:`DVRTRenderer` to keep the texture between frames)."""
    cam = camera or orbit_camera(volume.bounds, size=size)
    r = DVRTRenderer(volume, tf, materials=materials, shade=shade, second=second, **kw)
    return r.render(cam, sample_distance=sample_distance, clip_planes=clip_planes)


