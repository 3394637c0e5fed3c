"""Baselines for the reconstruction benchmark, measured in the same run.

* :func:`cgal_slab_delaunay` — the lower bound: the bare CGAL 3D Delaunay of the input
  contour points, slab by slab (two slices at a time), with the tets extracted to numpy
  arrays. No Steiner points, no classification, no cutting. Given the reconstruction's
  slice point sets instead, the same on the points it triangulates (Steiner points
  included): the Delaunay it cannot avoid once its points are chosen.
* :func:`rasterised_pipeline` — what a user does today without slicefem: rasterise the
  contours into a voxel mask (one voxel layer per slice), marching cubes
  (scikit-image), then TetGen on the extracted surface. One material (the union of all
  labels), like the usual surface-based route.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from slicefem.contours import ContourStack
from slicefem.mesh import TetMesh

__all__ = ["cgal_delaunay_tets", "cgal_slab_delaunay", "rasterised_pipeline"]


def cgal_delaunay_tets(points: NDArray[np.float64]) -> tuple[NDArray[np.int64], float, float]:
    """CGAL Delaunay of ``points`` with the finite tets as an ``(m, 4)`` index array.

    Returns ``(tets, t_insert, t_extract)``. Insertion and extraction are the
    reconstruction's own (:mod:`slicefem.meshing._slab`: CGAL's text dump parsed by numpy,
    vertex order mapped back through the dump's exact coordinates), so the lower bound pays
    exactly what the reconstruction pays for its Delaunay step.
    """
    from slicefem.meshing._slab import finite_cells, triangulate

    pts = np.ascontiguousarray(points, dtype=np.float64)
    t0 = time.perf_counter()
    dt = triangulate(pts)
    t1 = time.perf_counter()
    tets = finite_cells(dt, pts)
    return tets, t1 - t0, time.perf_counter() - t1


def cgal_slab_delaunay(stack: ContourStack, slice_xy: list[NDArray[np.float64]] | None = None
                       ) -> dict[str, Any]:
    """The bare CGAL Delaunay of each slab's contour points, tets as arrays.

    Parameters
    ----------
    stack : ContourStack
    slice_xy : list of (n_k, 2) arrays, optional
        Other points per slice instead of the contour points (the benchmark passes the
        reconstruction's own slice point sets, Steiner points included: the Delaunay the
        reconstruction cannot avoid once it has chosen its points).

    Returns
    -------
    dict
        ``insert``, ``extract``, ``total`` (s), ``n_tets`` (sum over slabs), ``n_points``.
    """
    if slice_xy is None:
        slice_xy = [np.concatenate(s.loops) for s in stack.slices]
    pts = [np.c_[xy, np.full(len(xy), s.z)] for xy, s in zip(slice_xy, stack.slices)]
    t_ins = t_ext = 0.0
    n_tets = 0
    t0 = time.perf_counter()
    for k in range(stack.n_slices - 1):
        tets, a, b = cgal_delaunay_tets(np.concatenate([pts[k], pts[k + 1]]))
        t_ins += a
        t_ext += b
        n_tets += len(tets)
    return {"insert": t_ins, "extract": t_ext, "total": time.perf_counter() - t0,
            "n_tets": n_tets, "n_points": sum(len(p) for p in pts)}


def _orient(points: NDArray[np.float64], tets: NDArray[np.int64]) -> NDArray[np.int64]:
    p = points[tets]
    v = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))
    tets = tets.copy()
    tets[v < 0] = tets[v < 0][:, [1, 0, 2, 3]]
    return tets


def rasterised_pipeline(stack: ContourStack, pixel: float, *, tetgen_quality: bool = True
                        ) -> tuple[TetMesh, dict[str, Any]]:
    """Rasterise → marching cubes → TetGen, the usual route from contours to a tet mesh.

    Parameters
    ----------
    stack : ContourStack
    pixel : float
        In-plane voxel size. The z spacing is the slice spacing (one voxel layer per
        slice; the slices must be evenly spaced), padded with an empty layer at both ends.
    tetgen_quality : bool, default: True
        TetGen's quality refinement (``-q``), as a user would run it for FE.

    Returns
    -------
    mesh : TetMesh
        One region (the union of all labels), in the stack's coordinates.
    info : dict
        Stage times (s) ``rasterise``, ``marching_cubes``, ``tetgen``, ``total``; counts.
    """
    import tetgen
    from skimage.measure import marching_cubes

    t0 = time.perf_counter()
    zs = stack.z
    h = np.diff(zs)
    if len(h) and np.ptp(h) > 1e-3 * h.mean():
        raise ValueError("rasterised_pipeline needs evenly spaced slices")
    b = stack.bounds
    x = np.arange(b[0] - pixel, b[3] + 2 * pixel, pixel)
    y = np.arange(b[1] - pixel, b[4] + 2 * pixel, pixel)
    X, Y = np.meshgrid(x, y)                         # (ny, nx)
    vol = np.zeros((stack.n_slices + 2, len(y), len(x)), np.uint8)
    for k, s in enumerate(stack.slices):
        vol[k + 1] = s.region_at(X, Y) > 0
    t1 = time.perf_counter()
    dz = float(h.mean()) if len(h) else pixel
    verts, faces, _, _ = marching_cubes(vol.astype(np.float32), 0.5, spacing=(dz, pixel, pixel))
    # (z, y, x) → (x, y, z) in stack coordinates
    verts = np.c_[verts[:, 2] + x[0], verts[:, 1] + y[0], verts[:, 0] + zs[0] - dz]
    t2 = time.perf_counter()
    tg = tetgen.TetGen(verts, faces.astype(np.int32))
    nodes, elems = tg.tetrahedralize(quality=tetgen_quality, minratio=1.5)[:2]
    t3 = time.perf_counter()
    mesh = TetMesh(nodes, _orient(nodes, elems.astype(np.int64)))
    info = {"rasterise": t1 - t0, "marching_cubes": t2 - t1, "tetgen": t3 - t2,
            "total": t3 - t0, "n_voxels": int(vol.size), "n_surface_faces": int(len(faces)),
            "n_tets": mesh.n_tets, "pixel": pixel}
    return mesh, info
