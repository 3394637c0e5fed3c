"""From contours and meshes to grids: signed distances, label volumes, resampled FE fields.

Pure numpy/scipy/numba (no VTK), so the renderers and the tests can use them anywhere.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from slicefem.mesh import TetMesh
from slicefem.volume import ImageVolume

__all__ = ["grid_for_bounds", "label_volume_from_mesh", "locate_in_tets",
           "resample_field", "signed_distance_volume"]


def grid_for_bounds(bounds: ArrayLike, spacing: float | ArrayLike, margin: float = 0.0
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple[int, int, int]]:
    """``(origin, spacing, shape)`` of a grid covering ``bounds`` plus ``margin``."""
    b = np.asarray(bounds, dtype=float).reshape(6)
    sp = np.broadcast_to(np.asarray(spacing, dtype=float), (3,)).copy()
    lo = b[:3] - margin
    hi = b[3:] + margin
    shape = tuple(int(s) for s in np.floor((hi - lo) / sp + 1e-9).astype(int) + 1)
    return lo, sp, shape  # type: ignore[return-value]


def signed_distance_volume(stack, spacing: float | ArrayLike, *, labels=None,
                           margin: float | None = None) -> ImageVolume:
    """Signed distance to the solid of a contour stack (negative inside), on a grid.

    In each slice the region (all filled regions, or those named in ``labels``) is
    rasterised and its 2D signed distance taken (exact Euclidean distance transform);
    between slices the distances are interpolated linearly in z (the distance-based,
    "shape-based" interpolation of the seed); beyond the first and last slice the
    distance grows with the distance to that slice.

    Parameters
    ----------
    stack : ContourStack
    spacing : float or (3,) float
    labels : sequence of str, optional
    margin : float, optional
        Padding around the stack's bounds (default: 3 voxels).

    Returns
    -------
    ImageVolume
        ``name="signed_distance"``, in the stack's units.
    """
    sp = np.broadcast_to(np.asarray(spacing, dtype=float), (3,)).copy()
    b = np.asarray(stack.bounds, dtype=float).reshape(6)
    m = 3.0 * float(sp.max()) if margin is None else float(margin)
    origin, sp, shape = grid_for_bounds(b, sp, m)
    xs = origin[0] + sp[0] * np.arange(shape[0])
    ys = origin[1] + sp[1] * np.arange(shape[1])
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    if labels is None:
        keep = set(range(1, len(stack.labels) + 1))
    else:
        keep = {stack.labels.index(lab) + 1 for lab in labels}
    sdf2 = []
    for s in stack.slices:
        reg = s.region_at(X, Y).reshape(X.shape)
        inside = np.isin(reg, list(keep))
        if inside.all() or not inside.any():
            big = float(np.hypot(*(sp[:2] * shape[:2])))
            sdf2.append(np.full(X.shape, -big if inside.all() else big))
            continue
        d_out = ndimage.distance_transform_edt(~inside, sampling=sp[:2])
        d_in = ndimage.distance_transform_edt(inside, sampling=sp[:2])
        sdf2.append(np.where(inside, -d_in + 0.5 * sp[:2].min(), d_out - 0.5 * sp[:2].min()))
    sdf2 = np.array(sdf2)
    zs = np.asarray(stack.z, dtype=float)
    zg = origin[2] + sp[2] * np.arange(shape[2])
    out = np.empty(shape)
    for k, z in enumerate(zg):
        if z <= zs[0]:
            out[:, :, k] = np.maximum(sdf2[0], zs[0] - z) if z < zs[0] else sdf2[0]
        elif z >= zs[-1]:
            out[:, :, k] = np.maximum(sdf2[-1], z - zs[-1]) if z > zs[-1] else sdf2[-1]
        else:
            i = int(np.searchsorted(zs, z) - 1)
            t = (z - zs[i]) / (zs[i + 1] - zs[i])
            out[:, :, k] = (1 - t) * sdf2[i] + t * sdf2[i + 1]
    return ImageVolume(out, sp, origin, "signed_distance",
                       {"source": getattr(stack, "source", None), "labels": sorted(keep)})


@numba.njit(cache=True)
def _locate(points, tets, origin, spacing, shape, eps, tet_id, bary):
    for t in range(tets.shape[0]):
        a = points[tets[t, 0]]
        m = np.empty((3, 3))
        for r in range(3):
            for c in range(3):
                m[r, c] = points[tets[t, c + 1], r] - a[r]
        det = (m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
               - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
               + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]))
        if det == 0.0:
            continue
        inv = np.linalg.inv(m)
        lo = np.empty(3, np.int64)
        hi = np.empty(3, np.int64)
        for d in range(3):
            mn = min(points[tets[t, 0], d], points[tets[t, 1], d], points[tets[t, 2], d],
                     points[tets[t, 3], d])
            mx = max(points[tets[t, 0], d], points[tets[t, 1], d], points[tets[t, 2], d],
                     points[tets[t, 3], d])
            lo[d] = max(0, int(np.ceil((mn - origin[d]) / spacing[d] - 1e-9)))
            hi[d] = min(shape[d] - 1, int(np.floor((mx - origin[d]) / spacing[d] + 1e-9)))
        for i in range(lo[0], hi[0] + 1):
            px = origin[0] + i * spacing[0] - a[0]
            for j in range(lo[1], hi[1] + 1):
                py = origin[1] + j * spacing[1] - a[1]
                for k in range(lo[2], hi[2] + 1):
                    if tet_id[i, j, k] >= 0:
                        continue
                    pz = origin[2] + k * spacing[2] - a[2]
                    l1 = inv[0, 0] * px + inv[0, 1] * py + inv[0, 2] * pz
                    l2 = inv[1, 0] * px + inv[1, 1] * py + inv[1, 2] * pz
                    l3 = inv[2, 0] * px + inv[2, 1] * py + inv[2, 2] * pz
                    l0 = 1.0 - l1 - l2 - l3
                    if l0 >= -eps and l1 >= -eps and l2 >= -eps and l3 >= -eps:
                        tet_id[i, j, k] = t
                        bary[i, j, k, 0] = l0
                        bary[i, j, k, 1] = l1
                        bary[i, j, k, 2] = l2
                        bary[i, j, k, 3] = l3


def locate_in_tets(mesh: TetMesh, origin: ArrayLike, spacing: ArrayLike,
                   shape: tuple[int, int, int], eps: float = 1e-10
                   ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """For each grid point, the tet containing it (-1 outside) and its barycentric
    coordinates: ``(tet_id (nx, ny, nz), bary (nx, ny, nz, 4))``."""
    tet_id = np.full(shape, -1, dtype=np.int64)
    bary = np.zeros(tuple(shape) + (4,))
    _locate(np.ascontiguousarray(mesh.points, float), np.ascontiguousarray(mesh.tets),
            np.asarray(origin, float), np.asarray(spacing, float),
            np.asarray(shape, np.int64), float(eps), tet_id, bary)
    return tet_id, bary


def label_volume_from_mesh(mesh: TetMesh, spacing: float | ArrayLike, *,
                           margin: float = 0.0, origin=None, shape=None) -> ImageVolume:
    """Region id of the tet containing each grid point (0 outside), uint8/int32 volume.

    Examples
    --------
    >>> import numpy as np
    >>> p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> v = label_volume_from_mesh(TetMesh(p, [[0, 1, 2, 3]]), 0.25)
    >>> int(v.values.sum())   # grid points with i + j + k <= 4
    35
    """
    if origin is None or shape is None:
        origin, sp, shape = grid_for_bounds(mesh.bounds, spacing, margin)
    else:
        sp = np.broadcast_to(np.asarray(spacing, dtype=float), (3,)).copy()
    tet_id, _ = locate_in_tets(mesh, origin, sp, shape)
    lab = np.where(tet_id >= 0, mesh.region[np.maximum(tet_id, 0)], 0)
    dtype = np.uint8 if lab.max(initial=0) < 256 else np.int32
    return ImageVolume(lab.astype(dtype), sp, origin, "label",
                       {"label_names": dict(mesh.region_names)})


def resample_field(mesh: TetMesh, field: str, spacing: float | ArrayLike, *,
                   margin: float = 0.0, origin=None, shape=None, fill: float = 0.0
                   ) -> tuple[ImageVolume, ImageVolume]:
    """An FE field on a grid: point data interpolated linearly in each tet (exact for P1),
    cell data constant per tet; vectors/tensors by their magnitude.

    Returns
    -------
    values : ImageVolume
        ``fill`` outside the mesh.
    mask : ImageVolume
        uint8, 1 where the grid point lies in the mesh (the validity mask).
    """
    if field in mesh.point_data:
        a, where = np.asarray(mesh.point_data[field], float), "point"
    elif field in mesh.cell_data:
        a, where = np.asarray(mesh.cell_data[field], float), "cell"
    else:
        raise ValueError(f"field {field!r} not on the mesh; it has "
                         f"{sorted(set(mesh.point_data) | set(mesh.cell_data))}")
    if a.ndim > 1:
        a = np.linalg.norm(a.reshape(len(a), -1), axis=1)
    if origin is None or shape is None:
        origin, sp, shape = grid_for_bounds(mesh.bounds, spacing, margin)
    else:
        sp = np.broadcast_to(np.asarray(spacing, dtype=float), (3,)).copy()
    tet_id, bary = locate_in_tets(mesh, origin, sp, shape)
    inside = tet_id >= 0
    t = np.maximum(tet_id, 0)
    if where == "point":
        vals = np.einsum("...k,...k->...", bary, a[mesh.tets[t]])
    else:
        vals = a[t]
    vals = np.where(inside, vals, fill)
    return (ImageVolume(vals, sp, origin, field, {"location": where}),
            ImageVolume(inside.astype(np.uint8), sp, origin, "mask"))
