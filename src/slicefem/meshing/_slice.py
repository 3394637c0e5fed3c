"""Slice point sets for the reconstruction (spec Step 1).

For each slice: a conforming Delaunay triangulation (Shewchuk's Triangle, switches
``p`` + ``D``, never moving an input point) that contains every contour edge, possibly
split into sub-edges; quality interior points (``q`` + a per-face area bound); a coarse
exterior frame of void points, rotated from slice to slice so that xy positions never
repeat; and, in a second pass, *void points* taken from the neighbour slices (the
circumcentres of the neighbour's in-domain triangles that fall outside this slice's
regions, spec Step 1b-3): they give a region with no partner a mid-slab end instead of
a zero-volume sheet or a terrace.

Only the point sets and the contour sub-edges are used downstream: the triangulation
used for classification is read back from the slab Delaunay (spec Step 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
import triangle
from numpy.typing import NDArray

from slicefem.contours import ContourStack, Slice

__all__ = ["SlicePoints", "slice_point_sets"]

#: Number of vertices of the exterior frame polygon.
FRAME_VERTICES = 24
#: Jitter of free Steiner points, as a fraction of the spacing, and its seed.
JITTER = 0.05
JITTER_SEED = 20261212
#: Minimum angle (degrees) of Triangle's quality refinement.
MIN_ANGLE = 25


@dataclass(frozen=True, slots=True)
class SlicePoints:
    """The final point set of one slice.

    Attributes
    ----------
    xy : (n, 2) float
        Points: contour vertices first (in loop order), then Steiner and void points.
    edges : (e, 2) int
        Contour sub-edges, local indices (unoriented).
    edge_loop : (e,) int
        Contour index of each sub-edge.
    tri : (t, 3) int
        Triangle's triangulation (local indices) — a reference only.
    tri_fill : (t,) int
        Region id of each of ``tri`` (0 = void).
    """

    xy: NDArray[np.float64]
    edges: NDArray[np.int64]
    edge_loop: NDArray[np.int64]
    tri: NDArray[np.int64]
    tri_fill: NDArray[np.int64]


def _spacing(stack: ContourStack, size: float | None) -> NDArray[np.float64]:
    """Target interior spacing per slice: ``size`` or max(local slab height, edge length)."""
    z = stack.z
    edge = np.concatenate(
        [np.linalg.norm(np.roll(lp, -1, axis=0) - lp, axis=1) for s in stack.slices for lp in s.loops]
    )
    s_med = float(np.median(edge))
    if size is not None:
        return np.full(len(z), float(size))
    if len(z) == 1:
        return np.full(1, s_med)
    h = np.diff(z)
    h_loc = np.minimum(np.r_[h[0], h], np.r_[h, h[-1]])
    return np.maximum(h_loc, s_med)


def _frame(stack: ContourStack, k: int, spacing: float) -> NDArray[np.float64]:
    b = stack.bounds
    centre = 0.5 * (b[:2] + b[3:5])
    radius = 0.5 * float(np.hypot(b[3] - b[0], b[4] - b[1]))
    radius = 1.25 * radius + 2.0 * spacing
    # Rotate by an irrational fraction of the vertex angle so frames never repeat in xy.
    phase = (k * 0.6180339887498949 % 1.0) * 2 * np.pi / FRAME_VERTICES
    t = phase + np.arange(FRAME_VERTICES) * 2 * np.pi / FRAME_VERTICES
    return centre + radius * np.c_[np.cos(t), np.sin(t)]


def _triangulate(sl: Slice, frame: NDArray[np.float64], extra: NDArray[np.float64],
                 spacing: float, k: int = 0) -> SlicePoints:
    loops = sl.loops
    n_c = np.array([len(lp) for lp in loops], dtype=np.int64)
    start = np.r_[0, np.cumsum(n_c)[:-1]]
    xy = np.concatenate([*loops, frame, extra.reshape(-1, 2)])
    seg = []
    marker = []
    for c, (s0, n) in enumerate(zip(start, n_c)):
        i = np.arange(n)
        seg.append(np.c_[s0 + i, s0 + (i + 1) % n])
        marker.append(np.full(n, c + 2))
    f0 = int(n_c.sum())
    i = np.arange(len(frame))
    seg.append(np.c_[f0 + i, f0 + (i + 1) % len(frame)])
    marker.append(np.ones(len(frame), dtype=np.int64))
    # One seed per face (inside contour c, outside its children) with its fill and an
    # area bound; the exterior (fill 0) is left to the quality bound alone.
    area_in = np.sqrt(3.0) / 4.0 * spacing**2
    regions = []
    for c in range(sl.n_loops):
        p = sl.face_polygon(c).representative_point()
        regions.append([p.x, p.y, float(sl.fill[c]), area_in])
    outer = shapely.Polygon(frame, [lp for lp, par in zip(loops, sl.parent) if par < 0])
    p = outer.representative_point()
    regions.append([p.x, p.y, 0.0, -1.0])
    pslg = {
        "vertices": xy,
        "segments": np.concatenate(seg),
        "segment_markers": np.concatenate(marker)[:, None],
        "regions": np.array(regions, dtype=np.float64),
    }
    out = triangle.triangulate(pslg, f"pDq{MIN_ANGLE}aAQ")
    v = np.asarray(out["vertices"], dtype=np.float64)
    if not np.array_equal(v[: len(xy)], xy):
        raise RuntimeError("Triangle moved an input vertex")  # pragma: no cover
    # Jitter the free Steiner points (never an input vertex, never a point on a contour):
    # Triangle's refinement of regular contours places interior points radially aligned
    # with the neighbour's contour vertices, which gives near-flat slab tets. Then
    # triangulate again (conforming Delaunay, no refinement) so that every contour
    # sub-edge is a Delaunay edge of the jittered set (Triangle splits encroached ones).
    vm = np.asarray(out["vertex_markers"]).ravel()
    free = np.flatnonzero(vm[len(xy):] == 0) + len(xy)
    if len(free):
        rng = np.random.default_rng([JITTER_SEED, k])
        v = v.copy()
        v[free] += rng.uniform(-JITTER, JITTER, (len(free), 2)) * spacing
        pslg2 = {
            "vertices": v,
            "segments": np.asarray(out["segments"], dtype=np.int64),
            "segment_markers": np.asarray(out["segment_markers"], dtype=np.int64).reshape(-1, 1),
            "regions": pslg["regions"],
        }
        out = triangle.triangulate(pslg2, "pDAQ")
        v2 = np.asarray(out["vertices"], dtype=np.float64)
        if not np.array_equal(v2[: len(v)], v):
            raise RuntimeError("Triangle moved an input vertex")  # pragma: no cover
        v = v2
    segs = np.asarray(out["segments"], dtype=np.int64)
    mk = np.asarray(out["segment_markers"], dtype=np.int64).ravel()
    on_contour = mk >= 2
    segs, loop = segs[on_contour], mk[on_contour] - 2
    return SlicePoints(
        xy=v,
        edges=segs,
        edge_loop=loop,
        tri=np.asarray(out["triangles"], dtype=np.int64),
        tri_fill=np.rint(np.asarray(out["triangle_attributes"]).ravel()).astype(np.int64),
    )


def _void_points(donor: SlicePoints, target: Slice, spacing: float) -> NDArray[np.float64]:
    """Circumcentres of ``donor``'s in-domain triangles lying outside ``target``'s
    regions, at least ``spacing / 2`` from its contours, thinned to one per cell of a
    ``spacing / 2`` grid (deterministic)."""
    tri = donor.tri[donor.tri_fill > 0]
    if len(tri) == 0:
        return np.empty((0, 2))
    p = donor.xy[tri]
    a, b, c = p[:, 0], p[:, 1], p[:, 2]
    ba, ca = b - a, c - a
    d = 2.0 * (ba[:, 0] * ca[:, 1] - ba[:, 1] * ca[:, 0])
    ok = np.abs(d) > 0
    ba, ca, a, d = ba[ok], ca[ok], a[ok], d[ok]
    b2, c2 = (ba**2).sum(1), (ca**2).sum(1)
    cc = a + np.c_[(ca[:, 1] * b2 - ba[:, 1] * c2) / d, (ba[:, 0] * c2 - ca[:, 0] * b2) / d]
    if len(cc) == 0:
        return cc
    solid = shapely.union_all([shapely.Polygon(lp) for lp, par in zip(target.loops, target.parent)
                               if par < 0])
    inside_any = shapely.contains_xy(solid, cc[:, 0], cc[:, 1]) if not solid.is_empty else \
        np.zeros(len(cc), bool)
    # Inside an outer contour of the target: only points in its void faces (holes) qualify.
    keep = ~inside_any
    if inside_any.any():
        fill = target.region_at(cc[inside_any, 0], cc[inside_any, 1])
        keep[np.flatnonzero(inside_any)[fill == 0]] = True
    cc = cc[keep]
    if len(cc) == 0:
        return cc
    rings = shapely.MultiLineString([np.r_[lp, lp[:1]] for lp in target.loops])
    dist = shapely.distance(shapely.points(cc), rings)
    cc = cc[dist >= 0.5 * spacing]
    # Also keep away from the donor's own points projected (identical xy is legal but
    # degenerate) — circumcentres are never donor vertices, so only thin here.
    cell = np.floor(cc / (0.5 * spacing)).astype(np.int64)
    _, first = np.unique(cell, axis=0, return_index=True)
    return cc[np.sort(first)]


def slice_point_sets(stack: ContourStack, *, size: float | None = None,
                     void_points: bool = True) -> list[SlicePoints]:
    """Point sets of every slice (spec Step 1a–1c).

    Parameters
    ----------
    stack : ContourStack
    size : float, optional
        Interior spacing; default max(local slab height, median contour edge length).
    void_points : bool, default: True
        Add the neighbours' circumcentres outside this slice's regions (Step 1b-3).

    Returns
    -------
    list of SlicePoints
    """
    spacing = _spacing(stack, size)
    frames = [_frame(stack, k, spacing[k]) for k in range(stack.n_slices)]
    first = [_triangulate(sl, frames[k], np.empty((0, 2)), spacing[k], k)
             for k, sl in enumerate(stack.slices)]
    if not void_points or stack.n_slices < 2:
        return first
    out = []
    for k, sl in enumerate(stack.slices):
        extra = [_void_points(first[j], sl, spacing[k]) for j in (k - 1, k + 1)
                 if 0 <= j < stack.n_slices]
        extra = np.concatenate(extra) if extra else np.empty((0, 2))
        if len(extra):
            # drop points that repeat (both neighbours may propose the same circumcentre)
            cell = np.floor(extra / (0.5 * spacing[k])).astype(np.int64)
            _, keep = np.unique(cell, axis=0, return_index=True)
            extra = extra[np.sort(keep)]
            out.append(_triangulate(sl, frames[k], extra, spacing[k], k))
        else:
            out.append(first[k])
    return out
