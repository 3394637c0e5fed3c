"""Better element shapes with the geometry kept: :func:`improve`.

What is kept (the *constraint facets*): every boundary face, every face between two
regions, and every face lying in an input slice plane (these are interior faces, but
they carry the exact sections) or in the plane of a flat cap inside a slab
(:func:`slice_planes`). Their union never changes: points may be *added* on
them, none is moved off them, so the sections at the input slices stay exact.

Steps, each accepted only when every volume stays positive, every region keeps its
volume, the kept geometry checks out and the worst shape is not worse than before; of the
candidates, the best one that passes :func:`slicefem.meshing.verify.verify` (when the stack
is given; run on the best candidates in turn, not on every one) is kept:

1. **Refine the slice planes.** At each slice and cap plane, the in-plane faces are re-triangulated
   (Triangle, every old vertex kept, the contour / interface edges kept whole, ``-YY``)
   to triangles of about the local slab thickness (or the size field), so the flat slabs
   can hold well-shaped tets. Where a vertex close to such an edge leaves a flat triangle
   on it, points are added on that edge only (graded from the vertex's foot), and the
   facets beside it (boundary and interfaces between the slices) are split at them. New
   points lie in the plane inside the old faces or on their edges.
   Between the slices, coplanar side facets are joined into planar patches (the
   rectangle or trapezoid of two needle triangles between two like contours); where
   the patches are well-cornered, their slanted edges are split to about the contour
   spacing and each patch is re-triangulated in its plane, so the needles become
   well-shaped triangles (:func:`_refine_side_facets`; new points on the old faces).
2. **Re-mesh the cells** between the constraint facets, one cell at a time (the facets
   between cells are fixed, so the cells' meshes conform), on the surface of step 1 and,
   where it differs, on the one with every well-cornered side patch refined, also beside
   a needle (each mesh is a candidate); a cell whose side facets have a ring of vertices
   between the slices, with needles at it, is first cut there by a flat triangulated
   facet (:func:`_cut_cells`: the tooth's pulp canals). Gmsh with the Netgen optimiser
   on the cell's fixed surfaces, taken as generated and after more passes of its tet
   optimiser, Netgen's and Relocate3D, the better of the two per cell; Gmsh runs in
   child processes (two side by side on big inputs), and a cell where it fails, crashes
   or runs past its CPU-time budget (:func:`_cell_budget`: the same cells on a busy
   machine as on a quiet one) gets TetGen ``-pYq`` with the facets kept as they are (the
   report lists these fallbacks). Void cells have no tets and are not meshed.
3. **Place, then flips and smoothing in rounds** on the mesher's output: the movable
   vertices of the poor tets placed where their star's worst angle is largest
   (:func:`optimise_worst`, a direct search), then
   :func:`slicefem.meshing._optimise.optimise`: edge removals and 2-3 flips driven by the
   worst dihedral angle, interior vertices smoothed (an independent set at a time, a
   move kept only where the star's worst angle and its shortfall below 30° do not get
   worse; :func:`smooth_interior`) and placed again, in rounds; points added inside
   slice-plane facets slide in their plane. Then the tail: the vertices of every tet
   below 30 deg placed again, a move kept where the star's worst angle does not fall and
   its shortfall below 30 deg shrinks, with flips between, while the 1st percentile rises.
4. **Edge splits** on the chosen candidate (:func:`slicefem.meshing._optimise.refine`):
   the edges of the tets below 30 deg that lie on no kept face get a vertex, placed where
   its star's worst angle is largest (a split kept only where that beats the ring's worst
   before and the worst radius ratio stays at least the ring's, or 0.1), then step 3's
   flips and smoothing again (dropped for the cycle where they take the radius ratio below
   that floor); two cycles at most, and at most ``growth`` (default half) of the
   candidate's tets added, worst rings first. The new points
   lie strictly inside a cell. The result replaces the candidate when its worst angle is
   not lower, it scores higher and it passes the same checks and the verification.

The boundary's own triangles limit what any tet touching them can reach: a needle
boundary triangle (contours sampled much finer than the slice spacing) forces a poor tet.
:func:`geometric_bound` reports that limit (the best radius ratio / dihedral angle a tet
on each facet triangle could have) so the report says what the kept geometry allows.
"""

from __future__ import annotations

import importlib
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from slicefem._errors import InputError, MeshingError
from slicefem.mesh import TET_FACES, TetMesh, tet_volumes
from slicefem.meshing import _search
from slicefem.meshing.quality import (min_dihedral_arrays, quality_summary, tet_quality,
                                      tet_quality_arrays)
from slicefem.meshing.resample import resampled
from slicefem.meshing.sizing import SizeField, parse_size

__all__ = [
    "ImproveReport",
    "constraint_faces",
    "geometric_bound",
    "improve",
    "kept_geometry",
    "optimise_worst",
    "slice_planes",
]

log = logging.getLogger(__name__)

_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


# ---------------------------------------------------------------------------- report
@dataclass(frozen=True, slots=True)
class ImproveReport:
    """What :func:`improve` did.

    Attributes
    ----------
    before, after : dict
        :func:`slicefem.meshing.quality.quality_summary` of the input and the result.
    steps : list of dict
        One entry per step: ``name``, ``accepted``, ``reason``, ``time_s``, ``n_tets``,
        ``min_dihedral``, ``p1_dihedral``, ``min_radius_ratio``.
    geometry : dict
        :func:`kept_geometry` of the result against the input.
    bound : dict
        :func:`geometric_bound` of the kept facets.
    verification : dict or None
        ``VerificationReport.to_dict()`` of the result when a stack was given.
    deviation : float or None
        With a tolerance: the measured largest distance (symmetric Hausdorff) of the
        resampled contours from the input.
    resampling : dict or None
        With a tolerance: the report of :func:`slicefem.meshing.resample.resampled`
        (deviation per label, points before and after, ...).
    targets : dict
        ``min_dihedral`` and ``p1_dihedral`` asked for, and whether they were reached.
    time_s : float
    """

    before: dict[str, Any]
    after: dict[str, Any]
    steps: list[dict[str, Any]] = field(default_factory=list)
    geometry: dict[str, Any] = field(default_factory=dict)
    bound: dict[str, Any] = field(default_factory=dict)
    verification: dict[str, Any] | None = None
    deviation: float | None = None
    resampling: dict[str, Any] | None = None
    targets: dict[str, Any] = field(default_factory=dict)
    time_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict."""
        return {"before": self.before, "after": self.after, "steps": self.steps,
                "geometry": self.geometry, "bound": self.bound,
                "verification": self.verification, "deviation": self.deviation,
                "resampling": self.resampling,
                "targets": self.targets, "time_s": self.time_s}

    def summary(self) -> str:
        """A one-screen table of quality before and after."""
        rows = [("tets", "n_tets", "count", "{:.0f}")]
        lines = [f"{'measure':<22}{'before':>12}{'after':>12}"]
        for label, key, stat, fmt in rows + [
                ("min dihedral (deg)", "min_dihedral", "min", "{:.2f}"),
                ("1% dihedral (deg)", "min_dihedral", "p1", "{:.2f}"),
                ("median dihedral", "min_dihedral", "median", "{:.2f}"),
                ("max dihedral (deg)", "max_dihedral", "max", "{:.2f}"),
                ("min radius ratio", "radius_ratio", "min", "{:.4f}"),
                ("1% radius ratio", "radius_ratio", "p1", "{:.4f}"),
                ("min scaled Jacobian", "scaled_jacobian", "min", "{:.4f}")]:
            b, a = self.before[key][stat], self.after[key][stat]
            lines.append(f"{label:<22}{fmt.format(b):>12}{fmt.format(a):>12}")
        for s in self.steps:
            lines.append(f"step {s['name']:<14} {'kept' if s['accepted'] else 'refused':<8} "
                         f"{s.get('reason', '')} ({s['time_s']:.2f} s)")
        g = self.geometry
        if g:
            lines.append(f"geometry kept: {'yes' if g.get('kept') else 'NO'} (old facet points "
                         f"{g.get('old_points_kept')}/{g.get('old_points')}, "
                         f"{g.get('added_points', 0)} added, max off-facet "
                         f"{g.get('max_added_distance', 0.0):.2g})")
        if self.bound:
            b = self.bound
            lines.append(f"kept geometry allows: min dihedral <= {min(b['min_dihedral'], b['min_wedge']):.2f}"
                         f" deg (sharpest wedge {b['min_wedge']:.2f} deg, {b['wedges_below_10']} wedge"
                         f" edges < 10 deg), radius ratio <= {b['radius_ratio']:.4f}")
        if self.verification is not None:
            lines.append(f"verification: {'PASSED' if self.verification['passed'] else 'FAILED'}")
        if self.resampling is not None:
            r = self.resampling
            per = ", ".join(f"{lab} {d:.3g}" for lab, d in r["deviation_per_label"].items())
            lines.append(f"tolerance {r['tolerance']:.4g}: contours resampled ({r['input_points']}"
                         f" -> {r['resampled_points']} points), deviation from the input "
                         f"{r['deviation']:.4g} ({per}); checked against the resampled contours")
        return "\n".join(lines)


def _cross2(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]


# ---------------------------------------------------------------------------- faces
@dataclass(frozen=True, slots=True)
class _Faces:
    """Unique faces of a tet mesh: outward of ``t0``; ``t1 = -1`` on the boundary."""

    faces: NDArray[np.int64]
    t0: NDArray[np.int64]
    t1: NDArray[np.int64]


def _unique_faces(tets: NDArray[np.int64]) -> _Faces:
    allf = tets[:, TET_FACES].reshape(-1, 3)
    key = np.sort(allf, axis=1)
    if len(key) and int(key.max()) < 1 << 21:  # one int64 per face: a 1-D sort
        key = (key[:, 0] << 42) | (key[:, 1] << 21) | key[:, 2]
        _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    else:
        _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    order = np.argsort(inv, kind="stable")
    starts = np.r_[0, np.flatnonzero(np.diff(inv[order])) + 1]
    occ0 = order[starts]
    two = cnt[inv[occ0]] >= 2
    occ1 = np.full(len(occ0), -1)
    occ1[two] = order[starts[two] + 1]
    return _Faces(allf[occ0], occ0 // 4, np.where(occ1 >= 0, occ1 // 4, -1))


def slice_planes(mesh: TetMesh, stack: Any = None) -> NDArray[np.float64]:
    """Heights of the planes whose faces are kept.

    Parameters
    ----------
    mesh : TetMesh
    stack : ContourStack, optional
        Its slice heights when given, and the *cap planes*: every height at which a
        boundary or interface face of the mesh lies flat (where a region ends inside a
        slab, the reconstruction closes it with a flat cap there; its faces are
        re-triangulated like a slice's, which is what lets thin strips between the cap's
        edge and a contour get well-shaped triangles). Otherwise every height at which
        some face of the mesh lies flat (a conservative superset of the input slices).

    Returns
    -------
    (k,) float, sorted
    """
    uf = _unique_faces(mesh.tets)
    z = mesh.points[uf.faces][:, :, 2]
    flat = (z == z[:, :1]).all(axis=1)
    if stack is None:
        return np.unique(z[flat, 0])
    r0 = mesh.region[uf.t0]
    surf = (uf.t1 < 0) | (r0 != mesh.region[np.maximum(uf.t1, 0)])
    return np.unique(np.r_[np.asarray(stack.z, float), z[flat & surf, 0]])


def _plane_index(points: NDArray[np.float64], faces: NDArray[np.int64], planes: NDArray[np.float64],
                 tol: float) -> NDArray[np.int64]:
    """Index of the plane each face lies in, or -1."""
    if len(planes) == 0:
        return np.full(len(faces), -1)
    z = points[faces][:, :, 2]
    k = np.clip(np.searchsorted(planes, z[:, 0]), 0, len(planes) - 1)
    km = np.clip(k - 1, 0, len(planes) - 1)
    k = np.where(np.abs(planes[km] - z[:, 0]) < np.abs(planes[k] - z[:, 0]), km, k)
    on = (np.abs(z - planes[k][:, None]) <= tol).all(axis=1)
    return np.where(on, k, -1)


def _tol(mesh: TetMesh) -> float:
    ext = float(np.ptp(mesh.points, axis=0).max()) if mesh.n_points else 1.0
    return 1e-9 * max(ext, 1e-300)


def constraint_faces(mesh: TetMesh, planes: NDArray[np.float64] | None = None
                     ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """The faces :func:`improve` keeps: boundary, interfaces, slice-plane faces.

    Parameters
    ----------
    mesh : TetMesh
    planes : (k,) float, optional
        Slice heights (default :func:`slice_planes` of the mesh).

    Returns
    -------
    faces : (f, 3) int
        Outward of ``t0``.
    t0, t1 : (f,) int
        The tets on either side (``t1 = -1`` on the boundary).
    """
    planes = slice_planes(mesh) if planes is None else np.asarray(planes, float)
    uf, keep, *_ = _kept_faces(mesh, planes)
    return uf.faces[keep], uf.t0[keep], uf.t1[keep]


def _kept_faces(mesh: TetMesh, planes: NDArray[np.float64]):  # noqa: ANN202
    """Every face of the mesh (:func:`_unique_faces`), which of them are kept, and per
    face the regions on both sides (0 outside) and its slice plane (-1: none)."""
    uf = _unique_faces(mesh.tets)
    r0 = mesh.region[uf.t0]
    r1 = np.where(uf.t1 >= 0, mesh.region[np.maximum(uf.t1, 0)], 0)
    pk = _plane_index(mesh.points, uf.faces, planes, _tol(mesh))
    return uf, (uf.t1 < 0) | (r0 != r1) | (pk >= 0), r0, r1, pk


# ---------------------------------------------------------------------------- geometry checks
def _tri_point_dist2(p: NDArray[np.float64], tri: NDArray[np.float64]) -> NDArray[np.float64]:
    """Squared distance of points ``(n, 3)`` to their triangles ``(n, 3, 3)`` (Ericson)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp, cp = p - b, p - c
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v, w = vb / denom, vc / denom
        q = a + ab * v[:, None] + ac * w[:, None]  # interior
        # Edges and vertices.
        t_ab = np.clip(d1 / (d1 - d3), 0, 1)
        t_ac = np.clip(d2 / (d2 - d6), 0, 1)
        t_bc = np.clip((d4 - d3) / ((d4 - d3) + (d5 - d6)), 0, 1)
    cand = np.stack([q, a + ab * np.nan_to_num(t_ab)[:, None], a + ac * np.nan_to_num(t_ac)[:, None],
                     b + (c - b) * np.nan_to_num(t_bc)[:, None]], axis=1)
    inside = (va >= 0) & (vb >= 0) & (vc >= 0) & (denom > 0)
    d = ((cand - p[:, None]) ** 2).sum(axis=2)
    d[:, 0] = np.where(inside, d[:, 0], np.inf)
    return d.min(axis=1)


def _dist_to_faces(q: NDArray[np.float64], points: NDArray[np.float64], faces: NDArray[np.int64],
                   k: int = 24) -> NDArray[np.float64]:
    """Distance of query points to a triangle set.

    First over the triangles of the ``k`` nearest centroids; then, for a point where a
    triangle further away could still be nearer (its distance is more than the ``k``-th
    centroid distance less the largest triangle radius, and more than rounding), over
    every triangle whose centroid is within that distance plus the largest radius. Long
    needle triangles (contours sampled far finer than the slices) have their centroids
    far from most of their points: the ``k`` nearest alone gave points lying on such a
    face a distance of the contour spacing (hollow tooth: 573 of 14,451 points)."""
    from scipy.spatial import cKDTree

    if len(q) == 0:
        return np.zeros(0)
    tri = points[faces]
    cen = tri.mean(axis=1)
    tree = cKDTree(cen)
    k = min(k, len(faces))
    dk, idx = tree.query(q, k=k)
    idx = idx.reshape(len(q), k)
    best = np.full(len(q), np.inf)
    for j in range(k):
        best = np.minimum(best, _tri_point_dist2(q, tri[idx[:, j]]))
    d = np.sqrt(best)
    r_max = float(np.linalg.norm(tri - cen[:, None], axis=2).max())
    eps = 1e-14 * max(float(np.ptp(points, axis=0).max()), 1e-300)
    again = np.flatnonzero((d > eps) & (d > np.reshape(dk, (len(q), k))[:, -1] - r_max))
    for chunk in np.array_split(again, max(1, len(again) // 256)):
        if len(chunk) == 0:
            continue
        near = tree.query_ball_point(q[chunk], d[chunk] + r_max)
        cnt = np.array([len(x) for x in near])
        who = np.repeat(chunk, cnt)
        cand = np.concatenate([np.asarray(x, np.int64) for x in near])
        d2 = _tri_point_dist2(q[who], tri[cand])
        np.minimum.at(best, who, d2)
    return np.sqrt(best)


def _split_facets(mesh: TetMesh, planes: NDArray[np.float64]
                  ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Kept faces split into boundary/interface faces and interior slice-plane faces."""
    f, t0, t1 = constraint_faces(mesh, planes)
    r0 = mesh.region[t0]
    r1 = np.where(t1 >= 0, mesh.region[np.maximum(t1, 0)], 0)
    surf = r0 != r1
    return f[surf], f[~surf]


def _dist_to_faces_planar(q: NDArray[np.float64], points: NDArray[np.float64], faces: NDArray[np.int64],
                          planes: NDArray[np.float64], tol: float) -> NDArray[np.float64]:
    """Distance of points to a triangle set; exact 2D location for points in a plane."""
    from matplotlib.tri import Triangulation

    out = np.full(len(q), np.inf)
    if len(q) == 0 or len(faces) == 0:
        return out
    fk = _plane_index(points, faces, planes, tol)
    qk = _plane_index(q, np.arange(len(q))[:, None].repeat(3, axis=1), planes, tol) \
        if len(planes) else np.full(len(q), -1)
    for k in np.unique(qk[qk >= 0]):
        sel = np.flatnonzero(qk == k)
        f = faces[fk == k]
        if len(f) == 0:
            continue
        used = np.unique(f)
        loc = np.full(len(points), -1)
        loc[used] = np.arange(len(used))
        lf = loc[f]
        xy = points[used, :2]
        pp = xy[lf]
        cw = _cross2(pp[:, 1] - pp[:, 0], pp[:, 2] - pp[:, 0]) < 0
        lf[cw] = lf[cw][:, ::-1]
        try:
            finder = Triangulation(xy[:, 0], xy[:, 1], lf).get_trifinder()
            hit = np.asarray(finder(q[sel, 0], q[sel, 1])) >= 0
        except (ValueError, RuntimeError):
            hit = np.zeros(len(sel), bool)
        out[sel[hit]] = np.abs(q[sel[hit], 2] - planes[k])
    rest = ~np.isfinite(out)
    if rest.any():
        out[rest] = _dist_to_faces(q[rest], points, faces, k=64)
    return out


def kept_geometry(old: TetMesh, new: TetMesh, planes: NDArray[np.float64] | None = None, *,
                  atol: float | None = None) -> dict[str, Any]:
    """Check that ``new`` keeps the boundary, interfaces and slice faces of ``old``.

    The boundary and interface faces of ``new`` must contain every point of those of
    ``old`` at the same coordinates, and any other point on them must lie on an old
    boundary/interface face; points on interior slice-plane faces of ``new`` must lie on
    the old slice-plane faces (they may slide in the plane: the section stays the same);
    region volumes and the boundary area must not change.

    Parameters
    ----------
    old, new : TetMesh
    planes : (k,) float, optional
        Slice heights (default: detected on ``old``).
    atol : float, optional
        Distance within which a point lies on an old face (default ``1e-9 ×`` the extent).

    Returns
    -------
    dict
        ``kept`` (bool); ``old_points`` / ``old_points_kept`` (boundary and interface
        points of ``old`` found again on the boundary/interfaces of ``new``);
        ``added_points`` (other points on the boundary/interfaces of ``new``);
        ``max_added_distance`` (largest distance of those from the old boundary/interface
        faces); ``max_plane_distance`` (largest distance of new slice-plane points from
        the old slice-plane faces); ``volume_error`` (largest relative change of a region
        volume); ``boundary_area_error``.
    """
    planes = slice_planes(old) if planes is None else np.asarray(planes, float)
    atol = _tol(old) if atol is None else float(atol)
    so, io_ = _split_facets(old, planes)
    sn, in_ = _split_facets(new, planes)
    po = np.unique(so.ravel())
    pn = np.unique(sn.ravel())
    ko = {x.tobytes() for x in old.points[po]}
    kn = {x.tobytes(): i for i, x in zip(pn, new.points[pn], strict=True)}
    kept_pts = sum(1 for k in ko if k in kn)
    added = np.array([i for k, i in kn.items() if k not in ko], np.int64)
    dist = (_dist_to_faces_planar(new.points[added], old.points, so, planes, atol) if len(added)
            else np.zeros(0))
    okeys = {x.tobytes() for x in old.points}
    pin = np.unique(in_.ravel()) if len(in_) else np.zeros(0, np.int64)
    moved = np.array([i for i in pin if new.points[i].tobytes() not in okeys], np.int64)
    pd = (_dist_to_faces_planar(new.points[moved], old.points, np.r_[io_, so], planes, atol)
          if len(moved) else np.zeros(0))
    vo, vn = old.region_volumes(), new.region_volumes()
    verr = max((abs(vn.get(k, 0.0) - v) / max(abs(v), 1e-300) for k, v in vo.items()), default=0.0)
    ao, an = old.surface().area, new.surface().area
    out = {
        "old_points": len(ko), "old_points_kept": kept_pts, "added_points": len(added),
        "max_added_distance": float(dist.max()) if len(dist) else 0.0,
        "plane_points_moved_or_added": len(moved),
        "max_plane_distance": float(pd.max()) if len(pd) else 0.0,
        "volume_error": float(verr), "boundary_area_error": float(abs(an - ao) / max(ao, 1e-300)),
    }
    out["kept"] = bool(kept_pts == len(ko) and out["max_added_distance"] <= atol
                       and out["max_plane_distance"] <= atol
                       and verr <= 1e-9 and out["boundary_area_error"] <= 1e-9
                       and set(vn) == set(vo))
    return out


def geometric_bound(mesh: TetMesh, planes: NDArray[np.float64] | None = None) -> dict[str, float]:
    """The best shape a tet on each kept facet triangle could have, worst over facets.

    A tet with a facet triangle as a face has radius ratio and dihedral angles bounded by
    that triangle's shape: the best apex (above the circumcentre) gives the bound
    computed here. With needle boundary triangles (contours sampled much finer than the
    slice spacing), no method that keeps the boundary can do better.

    Returns
    -------
    dict
        ``radius_ratio``, ``min_dihedral`` (degrees): the min over facet triangles (an
        interior one on the side of the cell that reaches less far from it) of the best
        value found on that triangle with the apex inside that cell (:func:`_facet_bound`,
        :func:`_cell_reach`); ``p1_radius_ratio``,
        ``p1_min_dihedral``: their 1st percentiles; ``min_wedge`` and the counts of wedge
        edges below 10 and 25 degrees (:func:`_wedge_angles`).
    """
    planes = slice_planes(mesh) if planes is None else np.asarray(planes, float)
    f, t0, t1 = constraint_faces(mesh, planes)
    if len(f) == 0:
        return {"radius_ratio": 1.0, "min_dihedral": 70.53, "p1_radius_ratio": 1.0,
                "p1_min_dihedral": 70.53}
    # An interior facet (slice plane, interface) from the side whose cell reaches less far
    # (a thin slab on one side only): the other side's apexes, mirrored, include these.
    two = np.flatnonzero(t1 >= 0)
    tri = mesh.points[np.r_[f, f[two][:, ::-1]]]
    reach = _cell_reach(mesh, planes, tri, np.r_[t0, t1[two]])
    r1 = reach[len(f):]
    other = r1 < reach[two]
    tri, reach = tri[:len(f)], reach[:len(f)]
    tri[two[other]] = tri[two[other]][:, ::-1]
    reach[two[other]] = r1[other]
    best_rr, best_dih = _facet_bound(tri, reach)
    wedge = _wedge_angles(mesh, planes)
    return {"radius_ratio": float(best_rr.min()), "min_dihedral": float(best_dih.min()),
            "p1_radius_ratio": float(np.percentile(best_rr, 1)),
            "p1_min_dihedral": float(np.percentile(best_dih, 1)),
            "min_wedge": float(wedge.min()) if len(wedge) else 180.0,
            "wedges_below_10": int((wedge < 10).sum()), "wedges_below_25": int((wedge < 25).sum()),
            "n_wedges": int(len(wedge))}


def _cell_reach(mesh: TetMesh, planes: NDArray[np.float64], tri: NDArray[np.float64],
                t0: NDArray[np.int64]) -> NDArray[np.float64]:
    """How far from each kept facet ``tri`` (outward of tet ``t0``) the apex of a tet on
    it can lie: the tet is inside the facet's cell, so within the cell's bounding box.
    Thin slabs (slices 0.002 apart under in-plane edges of 0.1) limit the apex to the
    slab: without this the bound let it rise as high as the triangle is wide (5.6 deg
    where no tet in the slab can reach 1)."""
    uf, keep, *_ = _kept_faces(mesh, planes)
    ncell, cell = _cells(mesh, uf, keep)
    p = mesh.points[mesh.tets]
    lo = np.full((ncell, 3), np.inf)
    hi = np.full((ncell, 3), -np.inf)
    np.minimum.at(lo, cell, p.min(axis=1))
    np.maximum.at(hi, cell, p.max(axis=1))
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    un = n / np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
    c = cell[t0]
    # the box corner furthest on the inner side (-n) of the facet's plane
    low = np.minimum(lo[c] * un, hi[c] * un).sum(axis=1)
    return np.maximum(np.einsum("ij,ij->i", tri[:, 0], un) - low, 0.0)


def _facet_bound(tri: NDArray[np.float64], reach: NDArray[np.float64] | None = None
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per triangle ``(n, 3, 3)``: the best radius ratio and min dihedral angle (degrees)
    found over apex positions of a tet on it.

    The apexes tried: above the circumcentre and the centroid (what suits a well-shaped
    triangle), and near each edge (what suits a needle: the tet of its short edge, an
    apex close to that edge and the far vertex has a well-shaped cross-section, so large
    dihedral angles, though its radius ratio stays poor). A search, so the true best is
    at least this. ``reach`` (per triangle): the largest height an apex can have (its
    cell's extent, :func:`_cell_reach`); every height tried is cut to it, and the apexes
    above the circumcentre and the centroid are tried at it too.
    """
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    nn = np.linalg.norm(n, axis=1)
    un = n / np.maximum(nn, 1e-300)[:, None]
    ab, ac = b - a, c - a
    cc = a + (np.einsum("ij,ij->i", ac, ac)[:, None] * np.cross(n, ab)
              + np.einsum("ij,ij->i", ab, ab)[:, None] * np.cross(ac, n)) / (2 * nn ** 2)[:, None]
    emean = (np.linalg.norm(ab, axis=1) + np.linalg.norm(ac, axis=1)
             + np.linalg.norm(c - b, axis=1)) / 3
    best_rr = np.zeros(len(tri))
    best_dih = np.zeros(len(tri))
    pts = np.zeros((len(tri) * 4, 3))
    tets = np.arange(len(tri) * 4).reshape(-1, 4)
    pts[0::4], pts[1::4], pts[2::4] = a, c, b

    top = np.full(len(tri), np.inf) if reach is None else np.asarray(reach, float)

    def trial(base: NDArray[np.float64], height: NDArray[np.float64]) -> None:
        # on the side of -n: positive with the order (a, c, b)
        pts[3::4] = base - un * np.minimum(height, top)[:, None]
        q = tet_quality_arrays(pts, tets)
        np.maximum(best_rr, q["radius_ratio"], out=best_rr)
        np.maximum(best_dih, q["min_dihedral"], out=best_dih)

    for base in (cc, tri.mean(axis=1)):
        for hf in (0.2, 0.35, 0.5, 0.7, 0.82, 1.0, 1.3, 1.7):
            trial(base, hf * emean)
        if reach is not None:
            trial(base, top)
    for j in range(3):
        u, v, w = tri[:, j], tri[:, (j + 1) % 3], tri[:, (j + 2) % 3]
        e = v - u
        le = np.linalg.norm(e, axis=1)
        d = np.cross(un, e) / np.maximum(le, 1e-300)[:, None]  # in-plane, across the edge
        d *= np.sign(np.einsum("ij,ij->i", d, w - u))[:, None]  # towards the third vertex
        mid = 0.5 * (u + v)
        for al in (0.0, 0.3, 0.6):
            for be in (0.5, np.sqrt(3) / 2, 1.2):  # sqrt(3)/2: an equilateral cross-section
                trial(mid + (al * le)[:, None] * d, be * le)
    return best_rr, best_dih


def _wedge_angles(mesh: TetMesh, planes: NDArray[np.float64]) -> NDArray[np.float64]:
    """Interior angle (degrees) at every edge where two kept facets of one cell meet.

    A tet at such an edge has its dihedral angle there at most this angle, so sharp
    wedges of the kept geometry (a surface meeting a slice plane at a small angle)
    bound the reachable quality whatever the mesher.
    """
    uf, keep, *_ = _kept_faces(mesh, planes)
    _, cell = _cells(mesh, uf, keep)
    f = uf.faces[keep]
    t0, t1 = uf.t0[keep], uf.t1[keep]
    # One record per (face, side): the face oriented outward of that side's cell.
    recs_f = np.r_[f, f[t1 >= 0][:, ::-1]]
    recs_c = np.r_[cell[t0], cell[t1[t1 >= 0]]]
    n = mesh.n_points
    P = mesh.points
    rows = []
    for j in range(3):
        u, v, w = recs_f[:, j], recs_f[:, (j + 1) % 3], recs_f[:, (j + 2) % 3]
        rows.append((np.minimum(u, v) * n + np.maximum(u, v), u, v, w, np.arange(len(recs_f))))
    key = np.concatenate([r[0] for r in rows])
    U = np.concatenate([r[1] for r in rows])
    V = np.concatenate([r[2] for r in rows])
    W = np.concatenate([r[3] for r in rows])
    R = np.concatenate([r[4] for r in rows])
    C = recs_c[R]
    order = np.lexsort((C, key))
    key, U, V, W, R, C = key[order], U[order], V[order], W[order], R[order], C[order]
    same = (key[1:] == key[:-1]) & (C[1:] == C[:-1])
    starts = np.flatnonzero(same)
    # Only pairs (exactly two records of one cell at an edge).
    cnt_ok = np.ones(len(starts), bool)
    cnt_ok &= ~np.isin(starts - 1, starts)
    cnt_ok &= ~np.isin(starts + 1, starts)
    i, k = starts[cnt_ok], starts[cnt_ok] + 1
    if len(i) == 0:
        return np.zeros(0)
    e = P[V[i]] - P[U[i]]
    e /= np.linalg.norm(e, axis=1)[:, None]

    def perp(idx: NDArray[np.int64]) -> NDArray[np.float64]:
        d = P[W[idx]] - P[U[idx]]
        d -= np.einsum("ij,ij->i", d, e)[:, None] * e
        return d / np.maximum(np.linalg.norm(d, axis=1), 1e-300)[:, None]

    d1, d2 = perp(i), perp(k)
    fa = recs_f[R[i]]
    n1 = np.cross(P[fa[:, 1]] - P[fa[:, 0]], P[fa[:, 2]] - P[fa[:, 0]])
    phi = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", d1, d2), -1, 1)))
    inward = np.einsum("ij,ij->i", d2, n1) < 0
    return np.where(inward | (phi > 179.999), phi, 360.0 - phi)


# ---------------------------------------------------------------------------- step 1: planes
def _cells(mesh: TetMesh, faces: _Faces, keep: NDArray[np.bool_]) -> tuple[int, NDArray[np.int64]]:
    """Connected components of tets through faces that are not kept."""
    free = ~keep & (faces.t1 >= 0)
    a, b = faces.t0[free], faces.t1[free]
    g = coo_matrix((np.ones(len(a)), (a, b)), shape=(mesh.n_tets, mesh.n_tets))
    return connected_components(g, directed=False)


#: The plane refinement makes at most about this many triangles per vertex of a plane
#: (over its bounding box) from the slab thickness: slabs 1e-3 of the width apart would
#: ask for millions, where the boundary's needles bound the shapes anyway.
_PLANE_TRIANGLES = 10


def _switch_number(x: float) -> str:
    """``x`` as Triangle's switch parser reads it: digits and a dot only (it stops at an
    exponent, so ``a2.9e-06`` would be a maximum area of 2.9)."""
    return np.format_float_positional(float(x), trim="-")


def _refine_plane(xy: NDArray[np.float64], tri: NDArray[np.int64], seg: NDArray[np.int64],
                  max_area: Callable[[NDArray[np.float64]], NDArray[np.float64]],
                  min_angle: float) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
    """Re-triangulate a planar facet set; returns new xy, triangles and the old triangle
    each new one lies in (``-1``: outside, dropped by the caller)."""
    import triangle
    from matplotlib.tri import Triangulation

    amax0 = float(np.min(max_area(xy)))
    data = {"vertices": xy, "segments": seg}
    out = triangle.triangulate(data, f"pYYQq{_switch_number(min_angle)}a{_switch_number(amax0)}")
    # Graded: refine where the wanted area is smaller (a few passes).
    for _ in range(6):
        v, t = out["vertices"], out["triangles"]
        c = v[t].mean(axis=1)
        want = max_area(c)
        p = v[t]
        area = 0.5 * np.abs(_cross2(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
        if (area <= 1.5 * want).all() or np.allclose(want, amax0):
            break
        out = triangle.triangulate({"vertices": v, "triangles": t, "segments": out.get("segments", seg),
                                    "triangle_max_area": want}, f"rpYYQq{_switch_number(min_angle)}a")
    v, t = out["vertices"], out["triangles"]
    if len(v) < len(xy) or not np.array_equal(v[:len(xy)], xy):
        raise MeshingError("plane refinement lost or moved an input vertex")
    return v, t, None


def _finder(xy: NDArray[np.float64], tri: NDArray[np.int64]):
    from matplotlib.tri import Triangulation

    return Triangulation(xy[:, 0], xy[:, 1], tri).get_trifinder()


def _refined_facets(mesh: TetMesh, planes: NDArray[np.float64], size: SizeField | None,
                    plane_factor: float, min_angle: float = 28.0, replane: bool = True,
                    unspread: bool = False):
    """Step 1: the kept facets with the slice planes re-triangulated, and the side
    patches refined (see :func:`_refine_side_facets`).

    Returns points (old + new), facet faces, per face the cells on both sides, the number
    of cells and the cell of each tet; with ``unspread``, also ``(points, faces, cells)``
    of the surface with the side patches refined without ``spread``, from the same plane
    refinement.
    """
    uf, keep, r0, r1, pk = _kept_faces(mesh, planes)
    ncell, cell = _cells(mesh, uf, keep)
    c0 = cell[uf.t0]
    c1 = np.where(uf.t1 >= 0, cell[np.maximum(uf.t1, 0)], -1)
    pair = np.sort(np.c_[c0, c1], axis=1)

    n = mesh.n_points
    ek = lambda e: np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])  # noqa: E731
    other = keep & (pk < 0)
    of = uf.faces[other]
    other_edges = np.unique(ek(np.r_[of[:, [0, 1]], of[:, [1, 2]], of[:, [2, 0]]])) if len(of) else np.zeros(0, np.int64)

    points = [mesh.points]
    n_new = n
    out_faces = [of]
    out_pairs = [pair[other]]
    split: dict[int, dict[int, NDArray[np.float64]]] = {}  # segment key -> added point ids
    dz = np.diff(planes)
    for k in np.unique(pk[pk >= 0]):
        sel = np.flatnonzero(pk == k)
        f = uf.faces[sel]
        used = np.unique(f)
        loc = np.full(n, -1)
        loc[used] = np.arange(len(used))
        lf = loc[f]
        xy = mesh.points[used, :2]
        z0 = float(planes[k])
        # Orient CCW in xy for matplotlib.
        p = xy[lf]
        cw = _cross2(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]) < 0
        lf[cw] = lf[cw][:, ::-1]
        # Segments: facet-set boundary edges, edges between faces of different cell pairs,
        # and edges shared with any other kept facet.
        e = np.r_[f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]
        owner = np.tile(np.arange(len(f)), 3)
        key = ek(e)
        order = np.argsort(key, kind="stable")
        ks = key[order]
        uk, st, cnt = np.unique(ks, return_index=True, return_counts=True)
        fp = pair[sel]
        first_face = owner[order[st]]
        second_face = np.where(cnt >= 2, owner[order[np.minimum(st + 1, len(order) - 1)]], first_face)
        differ = (fp[first_face] != fp[second_face]).any(axis=1)
        is_seg = (cnt == 1) | differ | np.isin(uk, other_edges)
        se = np.c_[uk[is_seg] // n, uk[is_seg] % n]
        seg = loc[se]
        thick = [dz[i] for i in (k - 1, k) if 0 <= i < len(dz)]
        h_plane = plane_factor * (min(thick) if thick else float(np.ptp(xy, axis=0).max()))
        area_of = lambda h: np.sqrt(3.0) / 4.0 * h * h  # noqa: E731
        # at most about _PLANE_TRIANGLES triangles per plane vertex over its bounding box
        # from the slab thickness (a size field asks for what it asks)
        h_plane = max(h_plane, float(np.sqrt(np.prod(np.ptp(xy, axis=0))
                                             / (_PLANE_TRIANGLES * len(xy)) / area_of(1.0))))

        side_r = np.c_[r0[sel], r1[sel]]
        finder = None
        if size is not None and any(r.kind == "region" for r in size.refinements):
            from matplotlib.tri import Triangulation

            finder = Triangulation(xy[:, 0], xy[:, 1], lf).get_trifinder()

        def max_area(c2, z0=z0, h_plane=h_plane, finder=finder, side_r=side_r):
            h = np.full(len(c2), h_plane)
            if size is not None:
                p3 = np.c_[c2, np.full(len(c2), z0)]
                if finder is None:
                    h = np.minimum(h, size(p3))
                else:
                    w = np.asarray(finder(c2[:, 0], c2[:, 1]), np.int64)
                    ra = np.where(w >= 0, side_r[np.maximum(w, 0), 0], 0)
                    rb = np.where(w >= 0, side_r[np.maximum(w, 0), 1], 0)
                    h = np.minimum(h, np.minimum(size(p3, ra), size(p3, rb)))
            return area_of(h)

        # Points inside the plane, within one region (not on a segment, not on a cap or
        # an interface face), are not part of the geometry: re-triangulate without them.
        keep_v = np.ones(len(used), bool)
        if replane:
            keep_v[:] = False
            keep_v[seg.ravel()] = True
            surf_face = (r0[sel] != r1[sel])
            keep_v[lf[surf_face].ravel()] = True
        kidx = np.flatnonzero(keep_v)
        kloc = np.full(len(used), -1)
        kloc[kidx] = np.arange(len(kidx))
        finder_old = _finder(xy, lf)
        v, t, kseg, orig, n_split = _refine_plane_split(xy[kidx], kloc[seg], finder_old, max_area,
                                                        min_angle)
        cc = v[t].mean(axis=1)
        where = np.asarray(finder_old(cc[:, 0], cc[:, 1]), np.int64)
        inside = where >= 0
        t, where = t[inside], where[inside]
        new_xy = v[len(kidx):]
        gid = np.r_[used[kidx], n_new + np.arange(len(new_xy))]
        if n_split:  # the input segments' points, for the facets beside them
            for (a, b), r in zip(kseg, orig, strict=True):
                for q in (a, b):
                    if q >= len(kidx):
                        key = int(ek(se[r:r + 1])[0])
                        split.setdefault(key, {})[int(gid[q])] = new_xy[q - len(kidx)]
        n_new += len(new_xy)
        points.append(np.c_[new_xy, np.full(len(new_xy), z0)])
        out_faces.append(gid[t])
        out_pairs.append(fp[where])
    base = np.concatenate(points)

    def surface(spread: bool):  # noqa: ANN202
        P, f0, p0 = _refine_side_facets(base, of, pair[other], split, ek, planes, _tol(mesh),
                                        min_angle, size, np.c_[r0[other], r1[other]], spread)
        return (P, np.concatenate([f0, *out_faces[1:]]).astype(np.int64),
                np.concatenate([p0, *out_pairs[1:]]))

    P, F, pairs = surface(True)
    if unspread:
        return P, F, pairs, ncell, cell, surface(False)
    return P, F, pairs, ncell, cell


#: Rounds of segment splitting per plane (:func:`_segment_points`).
_SPLIT_ROUNDS = 3
#: A plane triangle whose longest side is a segment gets points on it when the best min
#: dihedral angle of a tet on it (:func:`_facet_bound`) is below this (degrees): an angle
#: above about 165 degrees. Not for less: every point on a contour edge also splits the
#: boundary triangles beside it into thinner ones (the cylinder phantom with 120 degrees:
#: min dihedral 28.8 -> 23.9, radius ratio 0.20 -> 0.09).
_SPLIT_BELOW = 25.0


def _refine_plane_split(xy: NDArray[np.float64], seg: NDArray[np.int64], finder: Callable,
                        max_area: Callable[[NDArray[np.float64]], NDArray[np.float64]],
                        min_angle: float):
    """:func:`_refine_plane` with points added on the segments where its flattest
    triangles (inside the old faces: ``finder`` of the centroid ``>= 0``) need them, in
    rounds (:func:`_segment_points`).

    Returns ``v, t`` (``v``: ``xy``, the points added on segments, then Triangle's), the
    segments ``seg2``, the input segment ``orig`` each lies on, and the count added."""
    orig = np.arange(len(seg))
    kxy = xy
    v, t, _ = _refine_plane(kxy, None, seg, max_area, min_angle)
    for _ in range(_SPLIT_ROUNDS):
        cc = v[t].mean(axis=1)
        inside = np.asarray(finder(cc[:, 0], cc[:, 1]), np.int64) >= 0
        add, row = _segment_points(v, t[inside], seg)
        if len(add) == 0:
            break
        seg, orig = _split_segments(seg, orig, row, len(kxy), add, v)
        kxy = np.r_[kxy, add]
        v, t, _ = _refine_plane(kxy, None, seg, max_area, min_angle)
    return v, t, seg, orig, len(kxy) - len(xy)


def _segment_points(v: NDArray[np.float64], t: NDArray[np.int64], seg: NDArray[np.int64]
                    ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Points to add on segments, and the segment (row of ``seg``) each lies on.

    Triangle keeps the segments whole (``-YY``: no needles on the walls beside them), so
    a vertex close to a segment gives a flat triangle (an angle near 180 degrees) that
    bounds every tet on it. For the flattest such triangle of each segment (where the
    bound is below :data:`_SPLIT_BELOW`): points on
    the segment at ``d, 2d, 4d, ...`` either side of the vertex's foot (``d`` its distance
    from the segment), so Triangle can close the gap with well-shaped triangles.
    """
    p = v[t]
    e = np.stack([p[:, 2] - p[:, 1], p[:, 0] - p[:, 2], p[:, 1] - p[:, 0]], axis=1)  # opposite vertex j
    le = np.linalg.norm(e, axis=2)
    j = le.argmax(axis=1)
    i = np.arange(len(t))
    a, b, w = t[i, (j + 1) % 3], t[i, (j + 2) % 3], t[i, j]
    lo, l1, l2 = le[i, j], le[i, (j + 1) % 3], le[i, (j + 2) % 3]
    cos_w = (l1 ** 2 + l2 ** 2 - lo ** 2) / np.maximum(2 * l1 * l2, 1e-300)
    flat = np.degrees(np.arccos(np.clip(cos_w, -1, 1))) > 150.0  # (bound > 40 deg below)
    if flat.any():
        flat[flat] = _facet_bound(np.c_[p[flat].reshape(-1, 2),
                                        np.zeros(3 * int(flat.sum()))].reshape(-1, 3, 3))[1] < _SPLIT_BELOW
    n = len(v)
    skey = {int(k): r for r, k in enumerate(np.minimum(seg[:, 0], seg[:, 1]) * n
                                            + np.maximum(seg[:, 0], seg[:, 1]))}
    best: dict[int, tuple[float, int]] = {}
    for k in np.flatnonzero(flat):
        r = skey.get(int(min(a[k], b[k]) * n + max(a[k], b[k])))
        if r is not None and (r not in best or cos_w[k] < best[r][0]):
            best[r] = (float(cos_w[k]), int(k))
    pts, rows = [], []
    for r, (_, k) in sorted(best.items()):
        u, x = v[seg[r, 0]], v[seg[r, 1]]
        L = float(np.linalg.norm(x - u))
        d_u = float(np.dot(v[w[k]] - u, x - u)) / L  # the foot, from u
        dist = abs(float(_cross2((x - u)[None], (v[w[k]] - u)[None])[0])) / L
        if not dist > 1e-9 * L:
            continue
        offs = []
        for side, room in ((-1.0, d_u), (1.0, L - d_u)):
            o = dist
            while 1.5 * o <= room:
                offs.append(d_u + side * o)
                o *= 2
        for o in sorted(offs):
            pts.append(u + (x - u) * (o / L))
            rows.append(r)
    return np.array(pts).reshape(-1, 2), np.array(rows, np.int64)


def _split_segments(seg: NDArray[np.int64], orig: NDArray[np.int64], row: NDArray[np.int64],
                    first: int, add: NDArray[np.float64], v: NDArray[np.float64]
                    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Segments with the points ``add`` (to be numbered from ``first``) on rows ``row``
    split into chains; ``orig`` carried along."""
    out, out_o = [], []
    by_row: dict[int, list[int]] = {}
    for q, r in enumerate(row):
        by_row.setdefault(int(r), []).append(first + q)
    for r, (a, b) in enumerate(seg):
        if r not in by_row:
            out.append((a, b))
            out_o.append(orig[r])
            continue
        chain = _chain(a, b, by_row[r], lambda q: add[q - first] - v[a], v[b] - v[a])
        out += list(zip(chain[:-1], chain[1:], strict=True))
        out_o += [orig[r]] * (len(chain) - 1)
    return np.array(out, np.int64), np.array(out_o, np.int64)


def _chain(a: int, b: int, mids, offset: Callable, d: NDArray[np.float64]) -> list[int]:
    """``[a, *mids, b]`` with ``mids`` (points on the edge ``a``-``b``) in order along
    ``d`` = b - a; ``offset(q)`` is point ``q`` less point ``a``."""
    return [a, *sorted(mids, key=lambda q: float(np.dot(offset(q), d))), b]


def _fan_split(P: NDArray[np.float64], faces: NDArray[np.int64], pairs: NDArray[np.int64],
               split: dict[int, dict[int, NDArray[np.float64]]], ek: Callable
               ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The non-plane facets with their in-plane edge split at the added points: a fan
    from the opposite vertex (same orientation, same cells on both sides)."""
    keys = np.stack([ek(faces[:, [0, 1]]), ek(faces[:, [1, 2]]), ek(faces[:, [2, 0]])], axis=1)
    hit = np.isin(keys, np.fromiter(split, np.int64, len(split)))
    if (hit.sum(axis=1) > 1).any():
        raise MeshingError("a facet between the slices has two edges in one plane")
    rows = np.flatnonzero(hit.any(axis=1))
    new_f, new_p = [], []
    for r in rows:
        j = int(np.flatnonzero(hit[r])[0])
        a, b, c = faces[r, j], faces[r, (j + 1) % 3], faces[r, (j + 2) % 3]
        chain = _chain(a, b, split[int(keys[r, j])], lambda q: P[q] - P[a], P[b] - P[a])
        for x, y in zip(chain[:-1], chain[1:], strict=True):
            new_f.append((x, y, c))
            new_p.append(pairs[r])
    keep = np.ones(len(faces), bool)
    keep[rows] = False
    return (np.r_[faces[keep], np.array(new_f, np.int64).reshape(-1, 3)],
            np.r_[pairs[keep], np.array(new_p, np.int64).reshape(-1, 2)])


#: A patch of coplanar side facets gets points on its slanted edges only where every
#: corner of it is at least this (degrees): a patch with a sharp corner (a lone needle
#: facet between two slices) keeps one needle whatever points its edges get, and more
#: of them (offset circles with every slanted edge split: min / 1% dihedral
#: 16.2/20.1 -> 10.1/17.0 deg).
_PATCH_MIN_CORNER = 40.0


def _refine_side_facets(P: NDArray[np.float64], faces: NDArray[np.int64], pairs: NDArray[np.int64],
                        split: dict[int, dict[int, NDArray[np.float64]]], ek: Callable,
                        planes: NDArray[np.float64], tol: float, min_angle: float,
                        size: SizeField | None = None, regions: NDArray[np.int64] | None = None,
                        spread: bool = True
                        ) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
    """The facets between the slices (boundary, interfaces) refined with points on them.

    Side facets that are coplanar (to rounding), oriented alike, with the same cells on
    both sides and joined through a slanted edge (not in a slice plane) that no other
    facet shares form a *patch* (:func:`_side_patches`): a planar polygon, e.g. the
    rectangle of two needle triangles between two identical contours. Where every
    corner of a patch is at least :data:`_PATCH_MIN_CORNER`, and so for every patch
    beside it through a slanted edge, in turn, its slanted edges get points
    (:func:`_edge_params`: a rule of the edge alone, so the patches on both sides of an
    edge get the same ones) and the patch is re-triangulated in its plane (Triangle,
    every old vertex and the edges' points kept, ``-YY``: new points inside only): the
    needles become triangles of about the contour spacing. The in-plane edges (contours, interfaces) carry only the points
    the plane refinement put there (``split``). The other facets are fanned at those
    (:func:`_fan_split`) and otherwise kept.

    ``size`` (with ``regions``, the regions on both sides of each facet) caps the
    spacing. With ``spread`` false, every refinable patch is refined, also beside one
    that is not (its edge there stays whole): a surface :func:`improve` tries as well.

    Returns points (``P`` then the new ones), faces (same orientation as the facet each
    lies in) and their cell pairs."""
    if len(faces) == 0:
        return P, faces, pairs
    n0 = len(P)
    vk = _plane_index(P, np.arange(n0)[:, None].repeat(3, axis=1), planes, tol)
    e = np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1)  # (f, 3, 2)
    keys = ek(e.reshape(-1, 2)).reshape(-1, 3)
    inplane = (vk[e[..., 0]] >= 0) & (vk[e[..., 0]] == vk[e[..., 1]])
    label, merged, refinable = _side_patches(P, faces, pairs, keys, inplane)
    # The slanted edges between patches get points only where every patch on them is
    # refined: refinable, and so are all the patches beside it, through its slanted
    # edges, in turn (a patch with one edge split and another whole gets flat triangles:
    # offset circles, square-circle and merge min dihedral 16.2, 17.4, 18.8 deg ->
    # 14.8, 16.0, 16.9 deg without this rule).
    bnd = ~inplane & ~merged
    bk = keys[bnd]
    blab = label[np.nonzero(bnd)[0]]
    uk, inv = np.unique(bk, return_inverse=True)
    inv = inv.reshape(-1)
    good = refinable.copy()
    while True:  # a patch beside one that is not refined is not refined either
        edge_ok = np.ones(len(uk), bool)
        np.logical_and.at(edge_ok, inv, good[blab])
        if not spread:
            break
        new_good = good.copy()
        np.logical_and.at(new_good, blab, edge_ok[inv])
        if (new_good == good).all():
            break
        good = new_good
    be = e[bnd]
    ok_edge = dict(zip(uk.tolist(), edge_ok.tolist(), strict=True))
    ends = {k: (min(a, b), max(a, b)) for k, (a, b) in zip(bk.tolist(), be.tolist(), strict=True)}
    if not any(ok_edge.values()):
        return (P, *_fan_split(P, faces, pairs, split, ek)) if split else (P, faces, pairs)
    h = _vertex_sizes(P, e, keys, inplane, split)
    if size is not None:
        fp = P[faces].reshape(-1, 3)
        for side in (0, 1):
            reg = np.repeat(regions[:, side], 3) if regions is not None else None
            np.minimum.at(h, faces.ravel(), size(fp, reg))
    new_pts = [P]
    n_new = n0
    chains: dict[int, list[int]] = {}
    for k, yes in ok_edge.items():
        a, b = ends[k]
        t = _edge_params(float(np.linalg.norm(P[b] - P[a])), float(h[a]), float(h[b])) if yes else []
        chains[k] = [a, *range(n_new, n_new + len(t)), b]
        if len(t):
            new_pts.append(P[a] + np.asarray(t)[:, None] * (P[b] - P[a]))
            n_new += len(t)
    P = np.concatenate(new_pts)
    new_pts = [P]
    redo = np.zeros(len(faces), bool)
    for f, j in zip(*np.nonzero(bnd), strict=True):
        redo[f] |= len(chains[int(keys[f, j])]) > 2
    redo_lab = np.unique(label[redo])
    redo = np.isin(label, redo_lab)
    out_f, out_p = [], []
    if split:
        kf, kp = _fan_split(P, faces[~redo], pairs[~redo], split, ek)
    else:
        kf, kp = faces[~redo], pairs[~redo]
    out_f.append(kf)
    out_p.append(kp)
    area_of = np.sqrt(3.0) / 4.0
    for lab in redo_lab.tolist():
        fs = np.flatnonzero(label == lab)
        segs = []
        for f in fs:
            for j in range(3):
                if merged[f, j]:
                    continue
                k = int(keys[f, j])
                if inplane[f, j]:
                    a, b = int(e[f, j, 0]), int(e[f, j, 1])
                    ch = _chain(a, b, split.get(k, {}), lambda q, a=a: P[q] - P[a], P[b] - P[a])
                else:
                    ch = chains[k]
                segs += list(zip(ch[:-1], ch[1:], strict=True))
        seg = np.array(segs, np.int64)
        used = np.unique(np.r_[faces[fs].ravel(), seg.ravel()])
        loc = np.full(len(P), -1)
        loc[used] = np.arange(len(used))
        a, b, c = P[faces[fs[0]]]
        nrm = np.cross(b - a, c - a)
        nrm /= np.linalg.norm(nrm)
        e1 = (b - a) / np.linalg.norm(b - a)
        e2 = np.cross(nrm, e1)
        xy = (P[used] - a) @ np.c_[e1, e2]
        hmax = float(np.max(h[faces[fs]]))
        v, t, _ = _refine_plane(xy, None, loc[seg], lambda c2, hm=hmax: np.full(len(c2), area_of * hm * hm),
                                min_angle)
        # Triangle fills the patch's outline; only a patch with a hole (an island of other
        # facets inside) has triangles to drop: their area tells.
        lf = loc[faces[fs]]
        tri_area = lambda x, tt: 0.5 * np.abs(_cross2(x[tt[:, 1]] - x[tt[:, 0]],  # noqa: E731
                                                      x[tt[:, 2]] - x[tt[:, 0]])).sum()
        if abs(tri_area(v, t) - tri_area(xy, lf)) > 1e-9 * tri_area(xy, lf):
            cc = v[t].mean(axis=1)
            t = t[np.asarray(_finder(xy, lf)(cc[:, 0], cc[:, 1]), np.int64) >= 0]
        gid = np.r_[used, n_new + np.arange(len(v) - len(used))]
        if len(v) > len(used):
            new_pts.append(a + v[len(used):, :1] * e1 + v[len(used):, 1:] * e2)
            n_new += len(v) - len(used)
        out_f.append(gid[t])
        out_p.append(np.repeat(pairs[fs[:1]], len(t), axis=0))
    return np.concatenate(new_pts), np.concatenate(out_f).astype(np.int64), np.concatenate(out_p)


def _side_patches(P: NDArray[np.float64], faces: NDArray[np.int64], pairs: NDArray[np.int64],
                  keys: NDArray[np.int64], inplane: NDArray[np.bool_]
                  ) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.bool_]]:
    """Coplanar side facets joined into patches (see :func:`_refine_side_facets`).

    Returns the patch of each facet, which facet edges lie inside their patch (``(f, 3)``)
    and per patch whether every corner is at least :data:`_PATCH_MIN_CORNER`."""
    nf = len(faces)
    tri = P[faces]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1), 1e-300)[:, None]
    flat_k = keys.ravel()
    owner = np.repeat(np.arange(nf), 3)
    order = np.argsort(flat_k, kind="stable")
    ks = flat_k[order]
    uk, st, cnt = np.unique(ks, return_index=True, return_counts=True)
    two = (cnt == 2) & ~inplane.ravel()[order[st]]
    fa, fb = owner[order[st[two]]], owner[order[st[two] + 1]]
    ext = float(np.ptp(P, axis=0).max()) if len(P) else 1.0
    off = np.abs(np.einsum("ijk,ik->ij", tri[fb] - tri[fa, :1], nrm[fa])).max(axis=1)
    join = ((pairs[fa] == pairs[fb]).all(axis=1) & (np.einsum("ij,ij->i", nrm[fa], nrm[fb]) > 0)
            & (off <= 1e-12 * ext))
    g = coo_matrix((np.ones(int(join.sum())), (fa[join], fb[join])), shape=(nf, nf))
    npatch, label = connected_components(g, directed=False)
    merged = np.zeros(3 * nf, bool)
    merged[order[st[two][join]]] = True
    merged[order[st[two][join] + 1]] = True
    merged = merged.reshape(nf, 3)
    # Corner angles: per patch and vertex, the sum of its facets' angles there.
    ang = np.empty((nf, 3))
    for j in range(3):
        u = tri[:, (j + 1) % 3] - tri[:, j]
        w = tri[:, (j + 2) % 3] - tri[:, j]
        ang[:, j] = np.degrees(np.arctan2(np.linalg.norm(np.cross(u, w), axis=1),
                                          np.einsum("ij,ij->i", u, w)))
    n = len(P)
    pv = (np.repeat(label, 3) * n + faces.ravel())
    upv, inv = np.unique(pv, return_inverse=True)
    total = np.bincount(inv.reshape(-1), weights=ang.ravel())
    on_bnd = np.zeros(len(upv), bool)
    # A vertex is on its patch's boundary where one of its facet edges there is not merged.
    for j in range(3):
        for side in (j, (j + 1) % 3):
            hit = ~merged[:, j]
            on_bnd[inv.reshape(nf, 3)[hit, side]] = True
    corner = np.full(npatch, 360.0)
    np.minimum.at(corner, upv[on_bnd] // n, total[on_bnd])
    return label, merged, corner >= _PATCH_MIN_CORNER


def _vertex_sizes(P: NDArray[np.float64], e: NDArray[np.int64], keys: NDArray[np.int64],
                  inplane: NDArray[np.bool_], split: dict[int, dict[int, NDArray[np.float64]]]
                  ) -> NDArray[np.float64]:
    """The wanted edge length at each vertex of the side facets: the mean length of its
    in-plane facet edges (the contour spacing), pieces between the points the plane
    refinement added counted as edges; at a vertex between the slices, the mean over its
    facet neighbours that have one (twice); ``inf`` where that leaves none."""
    hsum = np.zeros(len(P))
    hcnt = np.zeros(len(P))
    seen: set[int] = set()
    for f, j in zip(*np.nonzero(inplane), strict=True):
        k = int(keys[f, j])
        if k in seen:
            continue
        seen.add(k)
        a, b = int(e[f, j, 0]), int(e[f, j, 1])
        ch = np.asarray(_chain(a, b, split.get(k, {}), lambda q, a=a: P[q] - P[a], P[b] - P[a]))
        ln = np.linalg.norm(P[ch[1:]] - P[ch[:-1]], axis=1)
        for end in (ch[1:], ch[:-1]):
            np.add.at(hsum, end, ln)
            np.add.at(hcnt, end, 1)
    h = np.where(hcnt > 0, hsum / np.maximum(hcnt, 1), np.inf)
    # Vertices between the slices: the mean over their facet neighbours that have one.
    ab = e.reshape(-1, 2)
    for _ in range(2):
        miss = ~np.isfinite(h)
        if not miss[ab].any():
            break
        src, dst = np.r_[ab[:, 0], ab[:, 1]], np.r_[ab[:, 1], ab[:, 0]]
        ok = miss[dst] & np.isfinite(h[src])
        s2 = np.bincount(dst[ok], weights=h[src[ok]], minlength=len(P))
        c2 = np.bincount(dst[ok], minlength=len(P))
        h = np.where(miss & (c2 > 0), s2 / np.maximum(c2, 1), h)
    return h


def _edge_params(length: float, ha: float, hb: float) -> list[float]:
    """Where a slanted edge of ``length`` with wanted sizes ``ha``, ``hb`` at its ends
    gets points (fractions from the ``ha`` end, interior ones): ``n`` pieces, ``n`` the
    rounded integral of ``1/h`` along it (``h`` linear from ``ha`` to ``hb``), their
    lengths graded geometrically from about ``ha`` to about ``hb``. None where a size is
    unknown (``inf``)."""
    if not (0 < ha < np.inf and 0 < hb < np.inf):
        return []
    r = hb / ha
    same = abs(r - 1.0) < 1e-9
    n = int(round(length / ha if same else length * np.log(r) / (hb - ha)))
    if n <= 1:
        return []
    i = np.arange(1, n) / n
    return (i if same else (r ** i - 1.0) / (r - 1.0)).tolist()


# ---------------------------------------------------------------------------- step 2: volume
#: A cell is cut at a height between the slices (:func:`_cut_cells`) where at least this
#: fraction of its facets with an edge there are needles (shortest edge below a quarter
#: of the next: a corner below about 14 degrees) with that edge the short one.
_CUT_NEEDLES = 0.5


def _cut_cells(mesh: TetMesh, cell: NDArray[np.int64], P: NDArray[np.float64], F: NDArray[np.int64],
               pairs: NDArray[np.int64], ncell: int, planes: NDArray[np.float64], seeds: NDArray[np.float64],
               seed_region: NDArray[np.int64], plane_factor: float, min_angle: float):  # noqa: ANN201
    """Cells cut by flat facets at the heights between the slices where their side facets
    have a closed ring of vertices and no facet crosses it (the reconstruction's rings
    half-way between two slices: the tooth's pulp canals), where the facets at the ring
    are needles (:data:`_CUT_NEEDLES`). The cut is the ring's polygon re-triangulated in
    its plane (Triangle, as a slice plane); its faces lie inside one region, so they are
    not kept and the mesh after keeps the geometry as before.

    A needle facet bounds a good tet only with the fourth vertex near its short edge
    (:func:`_facet_bound`); at a slice plane the plane's triangles put points there, at a
    ring between the slices Gmsh put none (the demo tooth's two canal cells between 2.5
    and 3.5, Gmsh optimised: 240 and 250 of 683 and 651 tets below 10 deg, min 3.48 and
    3.89 deg; cut at the ring: 97 and 95 of 1274 and 1276, min 4.30 and 4.12 deg; the
    whole tooth after improve: 1509 -> 693 tets below 10 deg, 1st percentile 9.68 ->
    11.96 deg, min 3.68 either way (a canal cell with slice planes at both ends), tets
    122,667 -> 150,274; improve 97 -> 125 s).

    Returns ``P, F, pairs, ncell, seeds, seed_region, cell_volume, parent`` with the
    pieces as new cells (``P`` then the cuts' inner points; the cell volumes from the
    tets of ``mesh`` clipped at the cuts; ``parent``: the cell each piece is of)."""
    from scipy.spatial import ConvexHull

    cell_volume = np.bincount(cell, weights=np.abs(mesh.volumes), minlength=ncell)
    if len(F) == 0:
        return P, F, pairs, ncell, seeds, seed_region, cell_volume, np.arange(ncell)
    z = P[:, 2]
    fz = z[F]
    zlo, zhi = fz.min(axis=1), fz.max(axis=1)
    tri = P[F]
    le = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2)  # edges 01, 12, 20
    ls = np.sort(le, axis=1)
    # a needle, and which of its edges is the short one
    short = np.where(ls[:, 0] < 0.25 * ls[:, 1], np.argmin(le, axis=1), -1)
    new_p, new_f, new_pairs = [P], [], []
    n_new = len(P)
    pairs = pairs.copy()
    seeds, seed_region = list(seeds), list(seed_region)
    vol = list(cell_volume)
    parent = list(range(ncell))
    for c in range(ncell):
        fc = np.flatnonzero((pairs == c).any(axis=1))
        if len(fc) == 0:
            continue
        lo, hi = float(zlo[fc].min()), float(zhi[fc].max())
        cand = np.unique(fz[fc])
        cand = cand[(cand > lo) & (cand < hi)]
        if len(planes):
            cand = cand[np.min(np.abs(planes[:, None] - cand[None]), axis=0) > 1e-9 * max(hi - lo, 1e-300)]
        # no facet crosses the height (#(zlo < z) - #(zhi <= z) + #flat at z = 0), none lies in it
        flat = zlo[fc] == zhi[fc]
        crossing = (np.searchsorted(np.sort(zlo[fc]), cand, "left") - np.searchsorted(np.sort(zhi[fc]), cand, "right")
                    + np.isin(cand, zlo[fc][flat]))
        cand = cand[(crossing == 0) & ~np.isin(cand, zlo[fc][flat])]
        # the cell's facet edges (01, 12, 20), each with its facet, whether it is flat, and
        # whether it is its needle's short edge: at a ring those are a contour sampled finer
        # than the slice spacing (the canal), not the flat needles of a thin slab (their
        # long edge is on the ring)
        Fc = F[fc]
        e = np.concatenate([Fc[:, [0, 1]], Fc[:, [1, 2]], Fc[:, [2, 0]]])
        ez = z[e[:, 0]]
        flat_e = ez == z[e[:, 1]]
        e_facet = np.tile(np.arange(len(fc)), 3)
        e_short = short[fc[e_facet]] == np.repeat(np.arange(3), len(fc))
        cuts = []
        for zm in cand.tolist():
            on = flat_e & (ez == zm)
            at = e_facet[on]
            if len(at) == 0 or len(np.unique(at[e_short[on]])) < _CUT_NEEDLES * len(np.unique(at)):
                continue
            seg = np.unique(np.sort(e[on], axis=1), axis=0)
            if len(seg) < 3 or (np.bincount(seg.ravel()) % 2 == 1).any():
                continue  # not closed loops
            cuts.append((zm, seg))
        if not cuts:
            continue
        tcell = np.flatnonzero(cell == c)
        p3 = mesh.points[mesh.tets[tcell]]
        levels = [lo] + [zm for zm, _ in cuts] + [hi]
        thick = np.diff(levels)
        ids = [c]
        for k, (zm, seg) in enumerate(cuts):
            vs = np.unique(seg)
            loc = np.full(len(P), -1)
            loc[vs] = np.arange(len(vs))
            xy = P[vs, :2]
            # as a slice plane's (and at most about _PLANE_TRIANGLES per ring vertex)
            area = np.sqrt(3.0) / 4.0 * (plane_factor * float(min(thick[k], thick[k + 1]))) ** 2
            area = max(area, float(np.prod(np.ptp(xy, axis=0))) / (_PLANE_TRIANGLES * len(xy)))
            try:
                v, t, _ = _refine_plane(xy, None, loc[seg], lambda c2, a=area: np.full(len(c2), a), min_angle)
            except (MeshingError, RuntimeError, ValueError):
                break
            # keep the triangles inside the loops (even-odd)
            cc = v[t].mean(axis=1)
            a, b = xy[loc[seg[:, 0]]], xy[loc[seg[:, 1]]]
            up = (a[None, :, 1] > cc[:, None, 1]) != (b[None, :, 1] > cc[:, None, 1])
            with np.errstate(divide="ignore", invalid="ignore"):
                xc = a[None, :, 0] + (cc[:, None, 1] - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) \
                    / (b[None, :, 1] - a[None, :, 1])
            t = t[(up & (cc[:, None, 0] < xc)).sum(axis=1) % 2 == 1]
            if len(t) == 0:
                break
            gid = np.r_[vs, n_new + np.arange(len(v) - len(xy))]
            new_p.append(np.c_[v[len(xy):], np.full(len(v) - len(xy), zm)])
            n_new += len(v) - len(xy)
            nid = ncell + len(new_pairs)
            new_f.append(gid[t])
            new_pairs.append((ids[-1], nid))
            ids.append(nid)
            # the piece above the cut: its facets, its volume (the cell's tets clipped)
            above = fc[zlo[fc] >= zm]
            for side in (0, 1):
                hit = above[pairs[above, side] == ids[-2]]
                pairs[hit, side] = nid
            h = p3[:, :, 2] - zm
            below = np.where((h <= 0).all(axis=1), np.abs(mesh.volumes[tcell]), 0.0)
            for i in np.flatnonzero((h < 0).any(axis=1) & (h > 0).any(axis=1)):
                q = [p3[i, j] for j in range(4) if h[i, j] <= 0]
                q += [p3[i, j] + (p3[i, l] - p3[i, j]) * (h[i, j] / (h[i, j] - h[i, l]))
                      for j in range(4) for l in range(4) if h[i, j] < 0 < h[i, l]]
                below[i] = ConvexHull(np.asarray(q)).volume
            v_prev = vol[ids[-2]]
            # the piece below this cut: the volume below it less the pieces below that
            v_lower = float(below.sum()) - sum(vol[x] for x in ids[:-2])
            vol.append(v_prev - v_lower)
            vol[ids[-2]] = v_lower
            # the pieces' seeds (TetGen's region points): just below and above the centre
            # of the cut's largest triangle, inside the cell's section there
            tri_c = v[t[np.argmax(np.abs(_cross2(v[t][:, 1] - v[t][:, 0], v[t][:, 2] - v[t][:, 0])))]]
            dz = 1e-3 * float(min(thick[k], thick[k + 1]))
            seeds[ids[-2]] = np.r_[tri_c.mean(axis=0), zm - dz]
            seeds.append(np.r_[tri_c.mean(axis=0), zm + dz])
            seed_region.append(seed_region[c])
            parent.append(c)
    if not new_pairs:
        return P, F, pairs, ncell, np.asarray(seeds), np.asarray(seed_region), cell_volume, np.asarray(parent)
    F2 = np.concatenate([F, *new_f]).astype(np.int64)
    pairs2 = np.concatenate([pairs, np.repeat(np.asarray(new_pairs, np.int64), [len(f) for f in new_f], axis=0)])
    return (np.concatenate(new_p), F2, np.sort(pairs2, axis=1), ncell + len(new_pairs),
            np.asarray(seeds), np.asarray(seed_region), np.asarray(vol), np.asarray(parent))


def _cell_seeds(mesh: TetMesh, cell: NDArray[np.int64], ncell: int) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """An interior point (the incentre of the best-shaped tet) and the region of each cell."""
    rr = tet_quality(mesh)["radius_ratio"]
    order = np.lexsort((-rr, cell))
    _, first = np.unique(cell[order], return_index=True)
    best = order[first]
    p = mesh.points[mesh.tets[best]]
    fa = np.linalg.norm(np.cross(p[:, TET_FACES[:, 1]] - p[:, TET_FACES[:, 0]],
                                 p[:, TET_FACES[:, 2]] - p[:, TET_FACES[:, 0]]), axis=2)
    inc = (fa[:, :, None] * p).sum(axis=1) / fa.sum(axis=1)[:, None]
    return inc, mesh.region[best]


def _orient(points: NDArray[np.float64], tets: NDArray[np.int64]) -> NDArray[np.int64]:
    tets = np.asarray(tets, np.int64).copy()
    neg = tet_volumes(points, tets) < 0
    tets[neg] = tets[neg][:, [0, 2, 1, 3]]
    return tets


def _mesh_tetgen(P, F, pairs, seeds, cell_region, cell_maxvol, radius_edge, min_dihedral):
    import tetgen

    used = np.unique(F)
    remap = np.full(len(P), -1)
    remap[used] = np.arange(len(used))
    tg = tetgen.TetGen(P[used], remap[F].astype(np.int32))
    for c, s in enumerate(seeds):
        tg.add_region(int(c + 1), [float(x) for x in s], float(cell_maxvol[c]) if cell_maxvol is not None else 0.0)
    sw = f"pYq{radius_edge:g}/{min_dihedral:g}AQ" + ("a" if cell_maxvol is not None else "")
    out = tg.tetrahedralize(switches=sw)
    nodes, elem, attr = out[0], out[1], out[2]
    attr = np.asarray(attr).reshape(-1).astype(np.int64)
    if not np.array_equal(nodes[:len(used)], P[used]):
        raise MeshingError("TetGen moved an input point")
    if attr.size and attr.max() > len(cell_region):
        raise MeshingError(f"TetGen gave region attribute {int(attr.max())} for {len(cell_region)} cells")
    keep = attr > 0
    gid = np.r_[used, len(P) + np.arange(len(nodes) - len(used))]
    allp = np.r_[P, nodes[len(used):]]
    tets = gid[np.asarray(elem, np.int64)[keep]]
    return allp, tets, cell_region[attr[keep] - 1]


_GMSH_OPTIMIZE = (("", 5), ("Netgen", 2), ("Relocate3D", 3))


def _mesh_gmsh(P, F, pairs, ncell, cell_region, size, algorithm=1, optimize=_GMSH_OPTIMIZE):
    """Gmsh on the fixed facets: ``[(points, tets, region)]`` as generated, then (with
    ``optimize``) after the extra optimisation passes."""
    import gmsh

    used_cells = np.unique(pairs[pairs >= 0])
    sp, sinv = np.unique(pairs, axis=0, return_inverse=True)
    sinv = sinv.reshape(-1)
    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("improve")
        added = np.zeros(len(P), bool)
        for s in range(len(sp)):
            gmsh.model.addDiscreteEntity(2, s + 1)
            ff = F[sinv == s]
            nodes = np.unique(ff)
            new = nodes[~added[nodes]]
            added[new] = True
            if len(new):
                gmsh.model.mesh.addNodes(2, s + 1, (new + 1).tolist(), P[new].ravel().tolist())
            gmsh.model.mesh.addElementsByType(s + 1, 2, [], (ff + 1).ravel().tolist())
        vols = []
        for c in used_cells:
            surfs = (np.flatnonzero((sp == c).any(axis=1)) + 1).tolist()
            sl = gmsh.model.geo.addSurfaceLoop(surfs)
            vols.append((int(c), gmsh.model.geo.addVolume([sl])))
        gmsh.model.geo.synchronize()
        gmsh.option.setNumber("Mesh.Algorithm3D", algorithm)
        gmsh.option.setNumber("Mesh.OptimizeThreshold", 0.6)
        gmsh.option.setNumber("Mesh.Optimize", 1)
        gmsh.option.setNumber("Mesh.OptimizeNetgen", 1)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 1)
        if size is not None:
            gmsh.model.mesh.setSizeCallback(
                lambda dim, tag, x, y, z, lc: float(min(lc, size(np.array([[x, y, z]]))[0])))
        def extract():
            nt, xyz, _ = gmsh.model.mesh.getNodes()
            nt = nt.astype(np.int64)
            xyz = xyz.reshape(-1, 3)
            # Match the facet points by exact coordinates (gmsh may renumber nodes).
            lookup = {P[i].tobytes(): i for i in np.flatnonzero(added)}
            idx = np.array([lookup.get(x.tobytes(), -1) for x in xyz], np.int64)
            if (idx >= 0).sum() != int(added.sum()):
                raise MeshingError("gmsh moved or dropped a facet point")
            extra = idx < 0
            idx[extra] = len(P) + np.arange(int(extra.sum()))
            allp = np.r_[P, xyz[extra]]
            tag2idx = np.full(int(nt.max()) + 1, -1)
            tag2idx[nt] = idx
            tets, region = [], []
            for c, v in vols:
                _, en = gmsh.model.mesh.getElementsByType(4, v)
                t = tag2idx[en.reshape(-1, 4).astype(np.int64)]
                tets.append(t)
                region.append(np.full(len(t), cell_region[c]))
            return allp, np.concatenate(tets), np.concatenate(region)

        try:
            gmsh.model.mesh.generate(3)
            out = [extract()]
            if optimize:
                # More optimisation passes than generate's: gmsh's own tet optimiser,
                # Netgen's, then relocation of the interior nodes (the fixed surfaces stay).
                # Not always better (the 24-point crown: min 8.6 -> 6.9 deg): both are kept.
                for method, n_iter in optimize:
                    gmsh.model.mesh.optimize(method, niter=n_iter)
                out.append(extract())
        except Exception as err:  # gmsh raises plain Exception
            raise MeshingError(f"gmsh: {err}") from err
    finally:
        gmsh.finalize()
    return out


class _GmshWorker:
    """Gmsh in a child process (``python -c``, so no ``__main__`` guard is needed): it
    segfaults or loops on some cells (a root slab of the hollow tooth), which then cost
    that cell only, never the run. Requests and results are pickled over a pipe."""

    def __init__(self) -> None:
        import subprocess
        import sys
        from multiprocessing.connection import Connection
        from pathlib import Path

        r_req, w_req = os.pipe()
        r_out, w_out = os.pipe()
        src = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [src, *filter(None, [os.environ.get("PYTHONPATH")])]))
        self.proc = subprocess.Popen(
            [sys.executable, "-c", f"from slicefem.meshing.improve import _serve; _serve({r_req}, {w_out})"],
            pass_fds=(r_req, w_out), env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        self.started = time.monotonic()
        os.close(r_req)
        os.close(w_out)
        self.req, self.out = Connection(w_req, readable=False), Connection(r_out, writable=False)

    def submit(self, args: tuple) -> None:
        """Send ``_mesh_gmsh(*args)`` to the child (collect it with :meth:`result`)."""
        if not self.alive:  # never write to a dead child's pipe (SIGPIPE where not ignored)
            self.close()
            raise MeshingError(f"gmsh: the mesher process died (exit {self.proc.poll()})")
        try:
            self.req.send(args)
        except OSError as err:
            self.close()
            raise MeshingError(f"gmsh: the mesher process died (exit {self.proc.poll()})") from err

    def result(self) -> Any:
        """The submitted call's result; MeshingError on failure or crash (the child is then
        gone: make a new worker)."""
        try:
            ok, res = self.out.recv()
        except (EOFError, OSError) as err:
            self.close()
            raise MeshingError(f"gmsh: the mesher process died (exit {self.proc.poll()})") from err
        if not ok:
            raise MeshingError(res)
        return res

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        for conn in (self.req, self.out):
            if not conn.closed:
                conn.close()

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def cpu_seconds(self) -> float:
        """User + system CPU seconds the child has used so far (Linux ``/proc``; elsewhere
        wall-clock seconds since it started, the best stand-in)."""
        try:
            with open(f"/proc/{self.proc.pid}/stat", "rb") as fh:
                # fields after the parenthesised command name: utime, stime are 12th, 13th
                fields = fh.read().rsplit(b")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, ValueError, IndexError):
            return time.monotonic() - self.started


def _serve(r: int, w: int) -> None:
    """The child side of :class:`_GmshWorker`."""
    from multiprocessing.connection import Connection

    try:  # Linux: die with the parent (a Gmsh call can outlive it otherwise)
        import ctypes

        ctypes.CDLL("libc.so.6").prctl(1, 9)  # PR_SET_PDEATHSIG, SIGKILL
    except (OSError, AttributeError):
        pass

    req, out = Connection(r, writable=False), Connection(w, readable=False)
    while True:
        try:
            args = req.recv()
        except EOFError:
            return
        try:
            out.send((True, _mesh_gmsh(*args)))
        except Exception as err:  # reported to the parent, which falls back for the cell
            out.send((False, f"{type(err).__name__}: {err}"[:500]))


#: Below this many facets in all, the cells are meshed by one Gmsh process.
PARALLEL_MIN_FACETS = 20_000
#: How often (s) the cell loop looks at the Gmsh children's clocks.
_POLL_S = 0.5
#: A child past this many times its CPU budget in wall clock is given up on too (one that
#: hangs without computing).
_WALL_FACTOR = 10.0


def _cell_budget(n_facets: int) -> float:
    """CPU seconds a Gmsh child may spend on a cell of ``n_facets`` facets before the cell
    goes to the next mesher. Counted in the child's CPU time, not wall clock, so the choice
    does not depend on how busy the machine is (the same cells fall back on a loaded machine
    as on a quiet one)."""
    return 60.0 + 0.02 * n_facets


def _mesh_cells(P, F, pairs, ncell, seeds, cell_region, cell_volume, size, maxvol, mesher,
                radius_edge, min_dihedral, notes, workers=None):
    """Step 2, one cell at a time (the facets between cells are fixed, so the cells' meshes
    conform). Per cell, the first of these whose mesh has exactly the cell's facets as its
    boundary and the cell's volume: Gmsh Delaunay (the better of its mesh as generated and
    after the extra optimisation), Gmsh HXT, TetGen ``-pYq`` (``mesher`` picks which comes
    first). Gmsh runs in ``workers`` child processes (default: up to 2, one per core, from
    :data:`PARALLEL_MIN_FACETS` facets on), one cell each at a time; TetGen in this
    process. The result does not depend on
    ``workers``: the cells are put together in their order. ``notes`` gets one line per
    fallback. Returns ``(points, tets, region)``: ``P`` followed by the added points."""
    from collections import deque
    from multiprocessing.connection import wait

    chain = {"gmsh": (1, 10, "tetgen"), "auto": (1, 10, "tetgen"), "hxt": (10, 1, "tetgen"),
             "tetgen": ("tetgen", 1, 10)}[mesher]
    used_cells = np.unique(pairs[pairs >= 0])
    on_cell = [[] for _ in range(ncell)]
    for side in (0, 1):
        ok = pairs[:, side] >= 0
        for f, c in zip(np.flatnonzero(ok), pairs[ok, side], strict=True):
            on_cell[c].append(f)
    job = {}
    for c in used_cells:
        fc = np.asarray(on_cell[c], np.int64)
        used = np.unique(F[fc])
        loc = np.full(len(P), -1)
        loc[used] = np.arange(len(used))
        job[c] = (fc, used, loc[F[fc]], np.sort(np.where(pairs[fc] == c, 0, -1), axis=1))
    stage = dict.fromkeys(used_cells, 0)
    why = {c: [] for c in used_cells}
    res = {}
    todo = deque(used_cells)
    if workers is None:  # a second process costs its start (~1 s): worth it on big inputs
        workers = min(2, os.cpu_count() or 1) if len(F) >= PARALLEL_MIN_FACETS else 1
    pool: list[_GmshWorker | None] = [None] * max(1, int(workers))
    # pool slot -> (cell, mesher, CPU budget, child CPU s and wall clock at the start)
    busy: dict[int, tuple[Any, Any, float, float, float]] = {}

    def done(c, how, out=None, err=None):
        if out is not None:
            try:
                _check_cell(out[0], out[1], job[c][2], float(cell_volume[c]))
                res[c] = out
                return
            except (MeshingError, RuntimeError, ValueError) as e:
                err = e
        name = {1: "gmsh", 10: "hxt"}.get(how, how)
        why[c].append(f"{name}: {str(err)[:120]}")
        stage[c] += 1
        if stage[c] == len(chain):
            raise MeshingError(f"cell {c} ({len(job[c][0])} facets): no mesher kept its facets "
                               f"({'; '.join(why[c])})")
        todo.appendleft(c)

    try:
        while todo or busy:
            for _ in range(len(todo)):  # start what can start
                c = todo.popleft()
                how = chain[stage[c]]
                fc, used, lf, lp = job[c]
                if how == "tetgen":
                    try:
                        out = _mesh_tetgen(P[used], lf, None, seeds[[c]], cell_region[[c]],
                                           None if maxvol is None else maxvol[[c]], radius_edge,
                                           min_dihedral)
                    except (MeshingError, RuntimeError, ValueError) as err:
                        done(c, how, err=err)
                    else:
                        done(c, how, out)
                    continue
                slot = next((i for i in range(len(pool)) if i not in busy), None)
                if slot is None:
                    todo.append(c)
                    continue
                try:
                    if pool[slot] is None or not pool[slot].alive:
                        pool[slot] = _GmshWorker()
                    pool[slot].submit((P[used], lf, lp, 1, cell_region[[c]], size, how))
                except MeshingError as err:
                    done(c, how, err=err)
                    continue
                budget = _cell_budget(len(fc))
                busy[slot] = (c, how, budget, pool[slot].cpu_seconds(), time.monotonic())
            if not busy:
                continue
            wait([pool[i].out for i in busy], timeout=_POLL_S)
            for slot in list(busy):
                c, how, budget, cpu0, wall0 = busy[slot]
                w = pool[slot]
                if w.out.poll():
                    del busy[slot]
                    try:
                        outs = w.result()
                    except MeshingError as err:
                        done(c, how, err=err)
                    else:
                        done(c, how, max(outs, key=lambda o: _cell_score(o[0], o[1], min_dihedral)))
                elif (w.cpu_seconds() - cpu0 > budget
                      or time.monotonic() - wall0 > _WALL_FACTOR * budget):
                    del busy[slot]
                    w.close()
                    done(c, how, err=MeshingError(f"gmsh: no result within {budget:.0f} CPU s"))
    finally:
        for w in pool:
            if w is not None:
                w.close()
    extra, tets, region = [], [], []
    n_extra = len(P)
    for c in used_cells:
        if why[c]:
            notes.append(f"cell {c} ({len(job[c][0])} facets): {'; '.join(why[c])}; the next mesher instead")
        p, t, r = res[c]
        used = job[c][1]
        gid = np.r_[used, n_extra + np.arange(len(p) - len(used))]
        n_extra += len(p) - len(used)
        extra.append(p[len(used):])
        tets.append(gid[t])
        region.append(r)
    return np.concatenate([P, *extra]), np.concatenate(tets), np.concatenate(region)


def _check_cell(points: NDArray[np.float64], tets: NDArray[np.int64], facets: NDArray[np.int64],
                volume: float) -> None:
    """MeshingError unless a cell's tets have exactly its facets as their boundary and its
    volume (a mesher may split a facet it cannot recover, or fold tets over each other)."""
    allf = np.sort(tets[:, TET_FACES].reshape(-1, 3), axis=1)
    u, cnt = np.unique(allf, axis=0, return_counts=True)
    want = np.unique(np.sort(facets, axis=1), axis=0)
    got = u[cnt == 1]
    if (cnt > 2).any() or len(got) != len(want) or not np.array_equal(got, want):
        raise MeshingError(f"the cell's facets changed ({len(got)} boundary faces for "
                           f"{len(want)} facets)")
    v = float(np.abs(tet_volumes(points, tets)).sum())
    if abs(v - volume) > 1e-9 * max(volume, 1e-300):
        raise MeshingError(f"the cell's volume changed by {abs(v - volume) / volume:.2g} (relative)")


def _cell_score(points, tets, min_dihedral: float) -> float:
    """How close a cell's mesh is to the targets (min dihedral, 1st percentile of 25 deg)."""
    d = min_dihedral_arrays(points, _orient(points, tets))[0]
    return min(float(d.min()) / max(min_dihedral, 1e-9), float(np.percentile(d, 1)) / 25.0)


def _compact(points, tets, region, names) -> TetMesh:
    tets = _orient(points, tets)
    used = np.unique(tets)
    remap = np.full(len(points), -1)
    remap[used] = np.arange(len(used))
    return TetMesh(points[used], remap[tets], region, names)


# ---------------------------------------------------------------------------- step 3: smoothing
def smooth_interior(mesh: TetMesh, fixed: NDArray[np.bool_], *, sweeps: int = 4,
                    planar: NDArray[np.bool_] | None = None, target: float = 0.0) -> TetMesh:
    """Move interior vertices where the worst dihedral angle of their star improves.

    With ``target > 0`` a move is also kept where the star's worst angle is not worse and
    its shortfall below ``target`` (sum of squared degrees) gets smaller, and small steps
    along the axes are tried besides the ideal-apex position (a pattern search).

    Parameters
    ----------
    mesh : TetMesh
    fixed : (n_points,) bool
        Points that must not move (every point on a kept facet).
    sweeps : int, default: 4
    planar : (n_points,) bool, optional
        Points (not fixed) that may move only in their ``z`` plane: points added inside
        a slice-plane facet, away from its edges. All tets around them stay positive,
        so their in-plane faces keep covering the same polygon.
    target : float, default: 0
        Dihedral angle (degrees) below which a star's tets count as poor; 0: only the
        worst angle counts.

    Returns
    -------
    TetMesh
        Same connectivity; only points with ``fixed == False`` moved, every tet positive.
    """
    pts = mesh.points.copy()
    tets = mesh.tets
    n = mesh.n_points
    free = ~fixed
    if not free.any():
        return mesh
    # Vertex → tets incidence.
    vt = np.repeat(np.arange(len(tets)), 4)
    vv = tets.ravel()
    order = np.argsort(vv, kind="stable")
    vv_s, vt_s = vv[order], vt[order]
    # Greedy colouring of free vertices on the edge graph (independent sets move together).
    e = tets[:, _EDGES].reshape(-1, 2)
    adj = coo_matrix((np.ones(len(e) * 2), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                     shape=(n, n)).tocsr()
    colour = _search.greedy_colouring(np.flatnonzero(free)[np.argsort(-np.diff(adj.indptr)[free], kind="stable")],
                                      adj.indptr, adj.indices, n)
    for _ in range(sweeps):
        moved_any = False
        for c in range(colour.max() + 1):
            vs = np.flatnonzero(colour == c)
            if len(vs) == 0:
                continue
            inc = colour[vv_s] == c
            tv, tt = vv_s[inc], vt_s[inc]
            q_old = min_dihedral_arrays(pts, tets[tt])[0]
            worst_old = np.full(n, np.inf)
            np.minimum.at(worst_old, tv, q_old)
            # Candidates: mean of the ideal apex positions over the star, and the centroid
            # of the neighbours.
            T = tets[tt]
            loc = (T == tv[:, None]).argmax(axis=1)
            opp = TET_FACES[loc]  # outward face opposite the vertex
            fpts = pts[np.take_along_axis(T, opp, axis=1)]
            nrm = np.cross(fpts[:, 1] - fpts[:, 0], fpts[:, 2] - fpts[:, 0])
            area2 = np.linalg.norm(nrm, axis=1)
            el = (np.linalg.norm(fpts[:, 1] - fpts[:, 0], axis=1) + np.linalg.norm(fpts[:, 2] - fpts[:, 1], axis=1)
                  + np.linalg.norm(fpts[:, 0] - fpts[:, 2], axis=1)) / 3
            ideal = fpts.mean(axis=1) - nrm / np.maximum(area2, 1e-300)[:, None] * (np.sqrt(2 / 3) * el)[:, None]
            w = 1.0 / np.maximum(q_old, 1e-3) ** 2
            acc = np.zeros((n, 3))
            wsum = np.zeros(n)
            np.add.at(acc, tv, ideal * w[:, None])
            np.add.at(wsum, tv, w)
            cand_a = acc[vs] / wsum[vs][:, None]
            if planar is not None:
                cand_a[:, 2] = np.where(planar[vs], pts[vs, 2], cand_a[:, 2])
            best_q = worst_old[vs]
            # Second criterion: the star's shortfall below ``target`` (sum of squares), so a
            # move that lifts the star's other poor tets, its worst one not worse, is kept.
            pen = np.zeros(n)
            np.add.at(pen, tv, np.maximum(target - q_old, 0.0) ** 2)
            best_pen = pen[vs]
            # Star size: mean edge length of the faces opposite the vertex.
            hsum = np.zeros(n)
            np.add.at(hsum, tv, el)
            hv = (hsum / np.maximum(np.bincount(tv, minlength=n), 1))[vs]
            moves = [alpha * (cand_a - pts[vs]) for alpha in (1.0, 0.5, 0.25)]
            if target > 0:  # and a pattern search along the axes
                for step in (0.1, 0.03):
                    for ax in range(3):
                        for sg in (1.0, -1.0):
                            dv = np.zeros((len(vs), 3))
                            dv[:, ax] = sg * step * hv
                            moves.append(dv)
            trials = np.stack([pts[vs] + dv for dv in moves])
            if planar is not None:
                trials[:, :, 2] = np.where(planar[vs], pts[vs, 2], trials[:, :, 2])
            cnt = np.bincount(tv, minlength=n)[vs]
            best_pos = _search.try_positions(pts, tets, tt, np.r_[0, np.cumsum(cnt)], vs, trials,
                                             best_q, best_pen, target)
            changed = (best_pos != pts[vs]).any(axis=1)
            if changed.any():
                moved_any = True
                pts[vs] = best_pos
        if not moved_any:
            break
    return TetMesh(pts, tets, mesh.region, mesh.region_names, mesh.point_data, mesh.cell_data)


#: The steps of :func:`optimise_worst`'s search, in units of the star's mean edge length.
_PLACE_STEPS = np.array([0.3, 0.15, 0.07, 0.03, 0.01])


def optimise_worst(mesh: TetMesh, fixed: NDArray[np.bool_], *, planar: NDArray[np.bool_] | None = None,
                   rounds: int = 4, below: float = 15.0, n_dirs: int = 48, seed: int = 0,
                   target: float = 0.0) -> TetMesh:
    """Place the movable vertices of the poor tets where their star's worst dihedral angle
    is largest (a direct search: ``n_dirs`` directions at shrinking steps).

    Each round takes the movable vertices of the tets below ``below`` degrees, worst star
    first, as a set of vertices no two of which share a tet, and moves each to the best
    position found; a move is kept only where the star's worst angle rises and every tet
    of the star stays positive. The vertices on kept facets stay (``fixed``) or slide in
    their plane (``planar``), as in :func:`smooth_interior`.

    With ``target > 0`` the star's shortfall below ``target`` (sum of squared degrees) is
    a second criterion, as in :func:`smooth_interior`: a move is kept where the worst
    angle rises and the shortfall does not grow, or the worst angle is not lower and the
    shortfall shrinks. This lifts the tail (the many tets between the worst one and the
    target), where maximising the worst angle alone lowers the star's other tets towards
    it (measured after :func:`slicefem.meshing._optimise.optimise`: ``below=30``
    without the shortfall lowered the 1st percentile of y_split, merge and cone by 0.4-0.8
    deg).

    Returns
    -------
    TetMesh
        Same connectivity; only points with ``fixed == False`` moved; the worst angle of
        a moved vertex's star not lower (so neither the mesh's), with ``target`` its
        shortfall not larger.
    """
    pts = mesh.points.copy()
    tets = mesh.tets
    n = mesh.n_points
    free = ~fixed
    planar = np.zeros(n, bool) if planar is None else planar
    vv = tets.ravel()
    order = np.argsort(vv, kind="stable")
    vv_s, vt_s = vv[order], np.repeat(np.arange(len(tets)), 4)[order]
    starts = np.searchsorted(vv_s, np.arange(n + 1))
    dirs = _search.directions(n_dirs, seed)
    # With a target: a vertex whose search found no move and whose star has not changed
    # since would find none again (the search depends on its star only); it waits until a
    # neighbour moves, so the tets it held go to other vertices (the 1st percentile of the
    # eight small cases of ``_optimise.optimise`` up 0.1-0.5 deg more, no worst angle
    # lower; without a target this changes the worst-first path: y_split, merge 18.1 ->
    # 14.0 deg).
    stale = np.zeros(n, bool)
    for _ in range(rounds):
        d = min_dihedral_arrays(pts, tets)[0]
        cand = np.unique(tets[d < below].ravel())
        cand = cand[free[cand] & ~stale[cand]]
        if len(cand) == 0:
            break
        worst_v = np.full(n, np.inf)
        np.minimum.at(worst_v, vv, np.repeat(d, 4))
        pen_v = np.zeros(n)
        if target > 0:
            np.add.at(pen_v, vv, np.repeat(np.maximum(target - d, 0.0) ** 2, 4))
        vs = _search.independent_set(cand[np.argsort(worst_v[cand], kind="stable")], starts, vt_s,
                                     len(tets))
        cnt = starts[vs + 1] - starts[vs]
        off = np.r_[0, np.cumsum(cnt)]
        inc = np.repeat(starts[vs] - off[:-1], cnt) + np.arange(off[-1])
        tv, tt = vv_s[inc], vt_s[inc]
        T = tets[tt]
        el = np.linalg.norm(pts[T[:, 0]] - pts[T[:, 1]], axis=1)
        hsum = np.zeros(n)
        np.add.at(hsum, tv, el)
        hv = hsum[vs] / np.bincount(tv, minlength=n)[vs]
        best_q, best_p = worst_v[vs].copy(), pen_v[vs].copy()
        best = _search.place(pts, tets, tt, off, vs, hv, dirs, _PLACE_STEPS, planar[vs], best_q, best_p,
                             target)
        moved = vs[(best != pts[vs]).any(axis=1)]
        pts[vs] = best
        if target > 0:
            stale[vs] = True
            stale[tets[np.isin(tets, moved).any(axis=1)].ravel()] = False
    return TetMesh(pts, tets, mesh.region, mesh.region_names, mesh.point_data, mesh.cell_data)


def _movable(old: TetMesh, new: TetMesh, planes: NDArray[np.float64]
             ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Which points of ``new`` may move: ``fixed`` (points on non-plane facets, on the
    edges where plane facets meet other facets or change region pair, and original points
    of cap faces) and ``planar`` (the other slice-plane points: they slide in the plane)."""
    f, t0, t1 = constraint_faces(new, planes)
    on_facet = np.zeros(new.n_points, bool)
    on_facet[f.ravel()] = True
    pk = _plane_index(new.points, f, planes, _tol(new))
    fixed = np.zeros(new.n_points, bool)
    fixed[f[pk < 0].ravel()] = True
    # Edges of plane faces that are segments (shared with non-plane facets, or between
    # plane faces of different region pairs) pin their endpoints.
    fp = f[pk >= 0]
    r0 = new.region[t0[pk >= 0]]
    r1 = np.where(t1[pk >= 0] >= 0, new.region[np.maximum(t1[pk >= 0], 0)], 0)
    cls = np.sort(np.c_[r0, r1], axis=1) @ np.array([1 << 20, 1])
    n = new.n_points
    e = np.r_[fp[:, [0, 1]], fp[:, [1, 2]], fp[:, [2, 0]]]
    key = np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])
    c3 = np.tile(cls, 3)
    order = np.lexsort((c3, key))
    ks, cs = key[order], c3[order]
    uk, st, cnt = np.unique(ks, return_index=True, return_counts=True)
    mixed = np.zeros(len(uk), bool)
    mixed |= cnt == 1
    last = st + cnt - 1
    mixed |= cs[st] != cs[last]
    bad_e = uk[mixed]
    fixed[bad_e // n] = True
    fixed[bad_e % n] = True
    # Original points of boundary or interface faces (caps) never move; original points
    # inside a slice plane, within one region, may slide in the plane.
    okeys = {x.tobytes() for x in old.points}
    orig = np.array([x.tobytes() in okeys for x in new.points])
    outer = np.zeros(new.n_points, bool)
    outer[fp[(r0 != r1)].ravel()] = True
    fixed |= orig & outer
    planar = on_facet & ~fixed
    return fixed, planar


# ---------------------------------------------------------------------------- driver
def _step_stats(m: TetMesh) -> dict[str, float]:
    q = tet_quality(m)
    return {"n_tets": int(m.n_tets), "min_dihedral": float(q["min_dihedral"].min()),
            "p1_dihedral": float(np.percentile(q["min_dihedral"], 1)),
            "min_radius_ratio": float(q["radius_ratio"].min())}


def improve(
    mesh: TetMesh,
    stack: Any = None,
    *,
    min_dihedral: float = 12.0,
    tolerance: float | None = None,
    size: float | str | SizeField | None = None,
    max_steps: int = 4,
    growth: float = 0.5,
    mesher: str = "auto",
    radius_edge: float = 1.3,
    plane_factor: float = 1.3,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[TetMesh, ImproveReport]:
    """Raise element quality without moving the geometry.

    Parameters
    ----------
    mesh : TetMesh
        A slice-exact mesh (e.g. ``reconstruct(stack).mesh``).
    stack : ContourStack, optional
        The input it represents: gives the slice heights, and every result is checked
        with :func:`slicefem.meshing.verify.verify` against it (a result that fails is
        refused).
    min_dihedral : float, default: 12
        The dihedral angle (degrees) the meshers aim at.
    tolerance : float, optional
        Allow the contours to move by up to this distance: they are resampled towards
        the slice spacing (:func:`slicefem.meshing.resample.resampled`), reconstructed,
        then improved with that geometry kept, and every result is checked against the
        resampled contours. Needs ``stack``. The measured deviation is in the report.
    size : float, str or SizeField, optional
        Wanted edge length (see :func:`slicefem.meshing.sizing.parse_size`).
    max_steps : int, default: 4
        Rounds of placing, flips and smoothing in steps 3 and 4, or the sweeps of plain
        smoothing where no cell mesh came out (0: none of these).
    growth : float, default: 0.5
        Step 4's edge splits may add at most this fraction of the candidate's tets (the
        worst rings first; 0: no splits). On the demo tooth (session 14) 0.5 took
        150,274 tets to 211,425 and those below 25 deg from 12,682 to 8,310; with no
        cap and no radius-ratio floor the mesh doubled and that count did not fall (the
        1st percentile rose only because the added tets dilute it).
    mesher : {"auto", "gmsh", "hxt", "tetgen"}, default: "auto"
        The volume mesher of step 2, per cell: Gmsh Delaunay with the Netgen optimiser
        (``"auto"``, ``"gmsh"``), Gmsh HXT, each with TetGen for the cells it fails on, or
        TetGen ``-pYq`` everywhere.
    radius_edge : float, default: 1.3
        TetGen's radius–edge bound.
    plane_factor : float, default: 1.3
        In-plane edge length as a multiple of the local slab thickness (about √2: the
        edge of a regular tet whose opposite edges lie in the two planes).
    workers : int, optional
        Gmsh child processes meshing cells side by side (default: up to 2, one per
        core, on inputs with many facets); the result is the same for any number.
    progress : callable, optional
        Called with the name of each step as it starts.

    Returns
    -------
    (TetMesh, ImproveReport)
        The input itself when no step could be accepted.

    Raises
    ------
    InputError
        If ``tolerance`` is given without ``stack`` or is not a positive finite
        distance, ``growth`` is not a finite number >= 0, or ``mesher`` is unknown.
    """
    t_start = time.perf_counter()
    if mesher not in ("auto", "gmsh", "hxt", "tetgen"):
        raise InputError(f"mesher must be 'auto', 'gmsh', 'hxt' or 'tetgen'; got {mesher!r}")
    if not (np.isfinite(growth) and growth >= 0):
        raise InputError(f"growth must be a finite fraction >= 0; got {growth!r}")
    names = {v: k for k, v in mesh.region_names.items()}
    size = parse_size(size, names)
    deviation = resampling = None
    before = quality_summary(mesh)
    original = mesh
    if tolerance is not None:
        if stack is None:
            raise InputError("a tolerance needs the contour stack (--contours)")
        reconstruct = importlib.import_module("slicefem.meshing.reconstruct").reconstruct

        stack, resampling = resampled(stack, tolerance)
        deviation = resampling["deviation"]
        if progress:
            progress("reconstruct")
        mesh = reconstruct(stack, verify=False).mesh  # every result is verified below
    planes = slice_planes(mesh, stack)
    steps: list[dict[str, Any]] = []

    checked: dict[int, tuple[bool, str, Any, Any, TetMesh]] = {}  # holds m: ids stay unique

    def check(m: TetMesh, full: bool = True) -> tuple[bool, str, Any]:
        """Positive volumes and the geometry kept; with ``full``, also ``verify`` against
        the stack (the slowest check: run on the chosen candidate only)."""
        if id(m) in checked and (checked[id(m)][3] is not None or not full or stack is None
                                 or not checked[id(m)][0]):
            return checked[id(m)][:3]
        rep = None
        if id(m) in checked:
            out = checked[id(m)][:3]
        elif m.n_tets == 0:
            out = (False, "empty", None)
        elif (m.volumes <= 0).any():
            out = (False, f"{int((m.volumes <= 0).sum())} tets not positive", None)
        else:
            g = kept_geometry(mesh, m, planes)
            out = (True, "ok", g)
            if not g["kept"]:
                out = (False, f"geometry not kept: {g}", g)
        if out[0] and full and stack is not None:
            verify = importlib.import_module("slicefem.meshing.verify").verify
            rep = verify(m, stack)
            if not rep.passed:
                out = (False, f"verify failed: {', '.join(rep.failed)}", out[2])
        checked[id(m)] = (*out, rep, m)
        return out

    in_stats = _step_stats(mesh)
    p1_target = 25.0

    def score(st: dict) -> float:
        return min(st["min_dihedral"] / max(min_dihedral, 1e-9), st["p1_dihedral"] / p1_target)

    def gains(st: dict, ref: dict) -> bool:  # worst angle not lower, score higher
        return st["min_dihedral"] >= ref["min_dihedral"] - 1e-9 and score(st) > score(ref) + 1e-12

    def attempt(name: str, fn: Callable[[], TetMesh]) -> TetMesh | None:
        if progress:
            progress(name)
        t0 = time.perf_counter()
        try:
            cand = fn()
            ok, why, _ = check(cand, full=False)
        except Exception as err:  # any mesher failure refuses this step, never the run
            cand, ok, why = None, False, f"{type(err).__name__}: {err}"
        entry: dict[str, Any] = {"name": name, "time_s": time.perf_counter() - t0,
                                 "accepted": False, "reason": why[:300]}
        if ok:
            entry.update(_step_stats(cand))
        log.info("improve step %s: %s", name, entry)
        steps.append(entry)
        return cand if ok else None

    candidates: list[tuple[TetMesh, dict[str, Any]]] = []
    P = F = pairs = alt = None
    try:
        P, F, pairs, ncell, cell, alt = _refined_facets(mesh, planes, size, plane_factor,
                                                        unspread=True)
        if len(alt[1]) == len(F) and np.array_equal(alt[1], F):
            alt = None
        seeds, seed_region = _cell_seeds(mesh, cell, ncell)
    except (MeshingError, RuntimeError, ValueError) as err:
        steps.append({"name": "planes", "accepted": False, "reason": str(err)[:300], "time_s": 0.0})

    def polish(m: TetMesh, name: str) -> None:
        """The poor tets' vertices placed (:func:`optimise_worst`), then flips and
        smoothing in rounds and the tail step; the mesher's output and the result are
        the candidates.

        (The smoothing passes run before as candidates of their own, target 0 and 30 deg,
        gained nothing the rounds do not reach: y_split, two_to_two, merge min / 1%
        13.59/20.95, 10.57/20.77, 18.03/20.94 against 13.71/20.79, 10.57/20.50,
        13.55/20.78; the quick tooth 1.94/10.67 against 1.94/10.74. Without the placing
        first the tooth's worst tet stays at 1.38 deg.)"""
        candidates.append((m, steps[-1]))
        if max_steps > 0:
            fixed, planar = _movable(mesh, m, planes)
            optimise = importlib.import_module("slicefem.meshing._optimise").optimise
            fl = attempt(name + "+flip", lambda: optimise(
                optimise_worst(m, fixed, planar=planar, rounds=max_steps),
                constraint_faces(m, planes)[0], fixed, planar=planar, rounds=max_steps))
            if fl is not None:
                candidates.append((fl, steps[-1]))

    if P is not None:
        maxvol = None
        if size is not None:
            cen = mesh.points[mesh.tets].mean(axis=1)
            hc = size(cen, mesh.region)
            hmin = np.full(ncell, np.inf)
            np.minimum.at(hmin, cell, hc)
            maxvol = np.where(np.isfinite(hmin), hmin ** 3 / (6 * np.sqrt(2)), 0.0)
        which = "gmsh" if mesher == "auto" else mesher
        # The surface of step 1, and where it differs the one with every well-cornered
        # side patch refined (also beside needles): neither is better everywhere (y_split
        # min / 1% 15.2/24.2 and 18.0/25.9 deg; offset circles 16.2/20.1 and 14.8/20.1).
        # Each with the cells cut at their needle rings (:func:`_cut_cells`).
        for name, (PP, FF, pp) in ((which, (P, F, pairs)), (which + "/patches", alt)):
            notes: list[str] = []

            def cells(PP=PP, FF=FF, pp=pp, notes=notes) -> TetMesh:
                P2, F2, p2, n2, s2, r2, v2, parent = _cut_cells(mesh, cell, PP, FF, pp, ncell, planes, seeds,
                                                                seed_region, plane_factor, 28.0)
                return _compact(*_mesh_cells(P2, F2, p2, n2, s2, r2, v2, size,
                                             None if maxvol is None else maxvol[parent], mesher,
                                             radius_edge, min_dihedral, notes, workers), mesh.region_names)

            m2 = attempt(name, cells)
            if notes:
                steps[-1]["fallbacks"] = notes
            if m2 is not None:
                polish(m2, name)
            if alt is None:
                break
    if max_steps > 0 and not candidates:
        fixed, planar = _movable(mesh, mesh, planes)
        sm = attempt("smooth", lambda: smooth_interior(mesh, fixed, sweeps=max_steps, planar=planar))
        if sm is not None:
            candidates.append((sm, steps[-1]))

    # Keep the best candidate that passes the verification, and only if it is better than
    # the input and its worst tet is no worse than the input's.
    current = mesh
    best_entry = None
    eligible = [(score(e), e["min_dihedral"], i) for i, (_, e) in enumerate(candidates)
                if gains(e, in_stats)]
    for _, _, i in sorted(eligible, reverse=True):
        cand, entry = candidates[i]
        ok, why, _ = check(cand)
        if ok:
            current, best_entry = cand, entry
            break
        entry["reason"] = why[:300]
    for _, entry in candidates:
        if entry is best_entry:
            entry.update(accepted=True, reason="best")
        elif entry["reason"] == "ok":
            entry["reason"] = "not the best" if best_entry is not None else "not better than the input"
    if max_steps > 0 and growth > 0 and best_entry is not None:
        # Step 4: edge splits with the new points placed, then flips and smoothing again,
        # on the chosen mesh only (see :func:`slicefem.meshing._optimise.refine`).
        fixed, planar = _movable(mesh, current, planes)
        refine = importlib.import_module("slicefem.meshing._optimise").refine
        sp = attempt(f"{best_entry['name']}+split", lambda: refine(
            current, constraint_faces(current, planes)[0], fixed, planar=planar, below=30.0,
            cycles=2, rounds=max_steps, growth=growth))
        if sp is not None and gains(steps[-1], best_entry):
            ok, why, _ = check(sp)
            if ok:
                best_entry.update(accepted=False, reason="split after")
                current, best_entry = sp, steps[-1]
                best_entry.update(accepted=True, reason="best")
            else:
                steps[-1]["reason"] = why[:300]
        elif sp is not None:
            steps[-1]["reason"] = "no gain"

    ok, why, g = check(current)
    verification = None
    if stack is not None:
        rep_v = checked[id(current)][3]
        if rep_v is None:
            rep_v = importlib.import_module("slicefem.meshing.verify").verify(current, stack)
        verification = rep_v.to_dict()
    after = quality_summary(current)
    report = ImproveReport(
        before=before, after=after, steps=steps, geometry=g or {}, bound=geometric_bound(current, planes),
        verification=verification, deviation=deviation, resampling=resampling,
        targets={"min_dihedral": min_dihedral, "p1_dihedral": 25.0,
                 "reached": bool(after["min_dihedral"]["min"] >= min_dihedral
                                 and after["min_dihedral"]["p1"] >= 25.0)},
        time_s=time.perf_counter() - t_start)
    if current is mesh and tolerance is None:
        return original, report
    return current, report
