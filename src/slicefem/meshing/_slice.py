"""Slice point sets for the reconstruction (spec Step 1).

For each slice: a conforming Delaunay triangulation (Shewchuk's Triangle, switches
``p`` + ``D``, never moving an input point) that contains every contour edge, possibly
split into sub-edges; interior Steiner points (jittered hexagonal grids, at the target
spacing near the contours and coarser deeper inside, or Triangle's quality refinement
``q`` + area bound); a coarse exterior frame of
void points, rotated from slice to slice so that xy positions never repeat; and, in a second pass, *void points* taken from the neighbour slices (the
circumcentres of the neighbour's in-domain triangles that fall outside this slice's
regions, spec Step 1b-3): they give a region with no partner a mid-slab end instead of
a zero-volume sheet or a terrace; and the Boissonnat–Geiger neighbour Voronoi vertices
(spec Step 1b-1): circumcentres of the neighbour's *contours-only* Delaunay triangles
outside a region there, falling inside it here — medial-axis points of the neighbour's
gaps and concavities, which put a vertex of this slice under each saddle of a
bifurcation. Free grid points closer than half the spacing to these points give way.

Only the point sets and the contour sub-edges are used downstream: the triangulation
used for classification is read back from the slab Delaunay (spec Step 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
import triangle
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from slicefem.contours import ContourStack, Slice

__all__ = ["SlicePoints", "slice_point_sets"]

#: Number of vertices of the exterior frame polygon.
FRAME_VERTICES = 24
#: Jitter of free Steiner points, as a fraction of the spacing, and its seed.
JITTER = 0.05
JITTER_SEED = 20261212
#: Void points keep this clearance (times the spacing) from the target contours.
VOID_CLEARANCE = 0.5
#: Neighbour points closer than this (times the spacing) are one point.
DUPLICATE = 1e-6
#: Minimum angle (degrees) of Triangle's quality refinement.
MIN_ANGLE = 25
#: Interior grading: the grid spacing doubles where the distance to the contours passes
#: ``GRADE_BAND`` times the current spacing, at most ``GRADE_LEVELS`` times.
GRADE_BAND = 2.0
GRADE_LEVELS = 4
#: More than ``HULL_MARGIN`` spacings outside the convex hull of the contours of a slice
#: and of its neighbour slices (the far exterior: no region of the slab lies there, its
#: tets are removed) the grid starts at level ``EXTERIOR_LEVEL``: its points only cut the
#: hulls' long Voronoi edges. (Without the margin the surface tets next to convex
#: contours change, and random two-label stacks fail verification 10 times as often.)
EXTERIOR_LEVEL = 3
HULL_MARGIN = 3.0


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


def _frame(stack: ContourStack, k: int, spacing: float,
           bounds: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """The exterior frame of slice ``k`` (``bounds``: ``stack.bounds``, if at hand)."""
    b = stack.bounds if bounds is None else bounds
    centre = 0.5 * (b[:2] + b[3:5])
    radius = 0.5 * float(np.hypot(b[3] - b[0], b[4] - b[1]))
    radius = 1.25 * radius + 2.0 * spacing
    # Rotate by an irrational fraction of the vertex angle so frames never repeat in xy.
    phase = (k * 0.6180339887498949 % 1.0) * 2 * np.pi / FRAME_VERTICES
    t = phase + np.arange(FRAME_VERTICES) * 2 * np.pi / FRAME_VERTICES
    return centre + radius * np.column_stack((np.cos(t), np.sin(t)))


def _near_hull(stack: ContourStack, k: int, margin: float) -> shapely.Polygon:
    """Convex hull of the contour vertices of slice ``k`` and of its neighbour slices,
    grown by ``margin``."""
    near = stack.slices[max(k - 1, 0):k + 2]
    pts = shapely.MultiPoint(np.concatenate([lp for sl in near for lp in sl.loops]))
    return pts.convex_hull.buffer(margin)


def _grid_points(sl: Slice, frame: NDArray[np.float64], spacing: float, k: int,
                 tree: cKDTree | None = None,
                 hull: shapely.Polygon | None = None) -> NDArray[np.float64]:
    """Graded, jittered hexagonal grids of Steiner points (regions, holes, gaps and the
    exterior alike, inside the frame): spacing ``spacing`` up to ``GRADE_BAND * spacing``
    from the contours, then doubling each time the distance doubles, at most
    ``GRADE_LEVELS`` times; none closer than half its spacing to a contour, to the
    frame or to a point of a finer grid, and outside ``hull`` (if given) none finer
    than level ``EXTERIOR_LEVEL``. The number of Steiner points is then of the
    order of the contour points (times the levels), not of the area over
    ``spacing**2``. Rotated, shifted and jittered per slice so that no xy position
    repeats from slice to slice. ``tree``: :func:`_contour_tree` of ``sl`` at
    ``spacing``, if already built."""
    tree = _contour_tree(sl, spacing) if tree is None else tree
    rng = np.random.default_rng([JITTER_SEED, k])
    pts = np.concatenate(sl.loops)
    lo, hi = pts.min(0), pts.max(0)
    f_lo, f_hi = frame.min(0), frame.max(0)
    # every level's jittered grid first (the random stream in level order), then the
    # pointwise filters over all levels at once, then the finer-grid clearance level by
    # level
    steps = spacing * 2.0 ** np.arange(GRADE_LEVELS + 1)
    d_min = np.concatenate(([0.5 * spacing], GRADE_BAND * steps[:-1]))
    d_max = np.concatenate((GRADE_BAND * steps[:-1], [np.inf]))
    grids = []
    for level, step in enumerate(steps):
        a = np.maximum(lo - d_max[level], f_lo)
        b = np.minimum(hi + d_max[level], f_hi)
        dy = step * np.sqrt(3.0) / 2.0
        ny = int(np.ceil((b[1] - a[1]) / dy)) + 1
        nx = int(np.ceil((b[0] - a[0]) / step)) + 1
        if nx * ny > 4_000_000:
            raise ValueError(f"interior spacing {spacing:g} is too small for the slice extent")
        off = rng.uniform(0, 1, 2)
        iy, ix = np.indices((ny, nx))
        x = a[0] + (ix + 0.5 * (iy % 2) + off[0]) * step
        y = a[1] + (iy + off[1]) * dy
        g = np.column_stack((x.ravel(), y.ravel()))
        g += rng.uniform(-JITTER, JITTER, g.shape) * step
        grids.append(g)
    lev = np.repeat(np.arange(GRADE_LEVELS + 1), [len(g) for g in grids])
    g = np.concatenate(grids)
    frame_poly = shapely.Polygon(frame)
    ok = shapely.contains_xy(frame_poly, g[:, 0], g[:, 1])
    g, lev = g[ok], lev[ok]
    # the search stops at the largest finite d_max (inf beyond: dropped either way)
    d = np.full(len(g), np.inf)
    last = lev == GRADE_LEVELS
    d[~last], _ = tree.query(g[~last], k=1, distance_upper_bound=d_max[-2])
    d[last], _ = tree.query(g[last], k=1)
    ok = (d >= d_min[lev]) & (d < d_max[lev])
    g, lev = g[ok], lev[ok]
    ok = shapely.distance(shapely.points(g), shapely.LinearRing(frame)) >= 0.5 * steps[lev]
    if hull is not None:
        ok &= (lev >= EXTERIOR_LEVEL) | shapely.contains_xy(hull, g[:, 0], g[:, 1])
    g, lev = g[ok], lev[ok]
    kept = [g[lev == 0]]
    for level in range(1, GRADE_LEVELS + 1):
        gl = g[lev == level]
        if len(gl):
            near, _ = cKDTree(np.concatenate(kept)).query(
                gl, k=1, distance_upper_bound=0.25 * steps[level])
            gl = gl[near >= 0.25 * steps[level]]
        kept.append(gl)
    return np.concatenate(kept)


def _triangulate(sl: Slice, frame: NDArray[np.float64], extra: NDArray[np.float64],
                 grid: NDArray[np.float64], spacing: float, k: int = 0,
                 quality: bool = False) -> SlicePoints:
    """Triangle's conforming Delaunay of the contours, the frame, ``extra`` points and
    the ``grid`` points at least ``spacing / 2`` from them (with ``quality``: an empty
    grid, and Triangle's refinement instead)."""
    loops = sl.loops
    n_c = np.array([len(lp) for lp in loops], dtype=np.int64)
    start = np.concatenate(([0], np.cumsum(n_c)[:-1]))
    if len(extra) and len(grid):
        d, _ = cKDTree(extra.reshape(-1, 2)).query(grid, k=1)
        grid = grid[d >= 0.5 * spacing]
    xy = np.concatenate([*loops, frame, extra.reshape(-1, 2), grid])
    seg = []
    marker = []
    for c, (s0, n) in enumerate(zip(start, n_c)):
        i = np.arange(n)
        seg.append(np.column_stack((s0 + i, s0 + (i + 1) % n)))
        marker.append(np.full(n, c + 2))
    f0 = int(n_c.sum())
    i = np.arange(len(frame))
    seg.append(np.column_stack((f0 + i, f0 + (i + 1) % len(frame))))
    marker.append(np.ones(len(frame), dtype=np.int64))
    # One seed per face (inside contour c, outside its children) with its fill (and an
    # area bound in quality mode); the exterior has fill 0.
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
    out = triangle.triangulate(pslg, f"pDq{MIN_ANGLE}aAQ" if quality else "pDAQ")
    v = np.asarray(out["vertices"], dtype=np.float64)
    if not np.array_equal(v[: len(xy)], xy):
        raise RuntimeError("Triangle moved an input vertex")  # pragma: no cover
    if quality:
        # Jitter the free Steiner points (never an input vertex, never a point on a
        # contour): Triangle's refinement of regular contours places interior points
        # radially aligned with the neighbour's contour vertices, which gives near-flat
        # slab tets. Then triangulate again (conforming Delaunay, no refinement) so that
        # every contour sub-edge is a Delaunay edge of the jittered set.
        vm = np.asarray(out["vertex_markers"]).ravel()
        free = np.flatnonzero(vm[len(xy):] == 0) + len(xy)
        if len(free):
            rng = np.random.default_rng([JITTER_SEED, k])
            v = v.copy()
            v[free] += rng.uniform(-JITTER, JITTER, (len(free), 2)) * spacing
            pslg2 = {
                "vertices": v,
                "segments": np.asarray(out["segments"], dtype=np.int64),
                "segment_markers": np.asarray(out["segment_markers"],
                                              dtype=np.int64).reshape(-1, 1),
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


def _contour_tree(sl: Slice, spacing: float) -> cKDTree:
    """KD-tree of the contours of ``sl`` sampled at ``spacing / 4``: its distances are
    exact to within that."""
    dense = []
    for lp in sl.loops:
        nxt = np.roll(lp, -1, axis=0)
        n = np.maximum(1, np.ceil(np.linalg.norm(nxt - lp, axis=1) / (0.25 * spacing))).astype(int)
        i = np.repeat(np.arange(len(lp)), n)
        t = (np.arange(int(n.sum())) - (np.cumsum(n) - n)[i]) / n[i]  # k / m on each edge
        dense.append(lp[i] + t[:, None] * (nxt[i] - lp[i]))
    return cKDTree(np.concatenate(dense))


def _contour_distance(sl: Slice, q: NDArray[np.float64], spacing: float,
                      tree: cKDTree | None = None, bound: float = np.inf
                      ) -> NDArray[np.float64]:
    """Distance from points ``q`` to the contours of ``sl`` (within ``spacing / 4``), inf
    from ``bound`` on (a shorter search); ``tree``: :func:`_contour_tree` of ``sl`` at
    ``spacing``, if already built."""
    tree = _contour_tree(sl, spacing) if tree is None else tree
    d, _ = tree.query(q, k=1, distance_upper_bound=bound)
    return d


def _thinned(q: NDArray[np.float64], spacing: float) -> NDArray[np.float64]:
    """``q`` thinned to its first point per cell of a ``spacing / 2`` grid, and to none
    within ``DUPLICATE * spacing`` of an earlier kept one (near-equal points, e.g. the
    rounded circumcentres of a regular polygon's triangles, can straddle a cell border;
    they would make slivers that no Steiner point breaks). Deterministic, order kept."""
    cell = np.floor(q / (0.5 * spacing)).astype(np.int64)
    _, first = np.unique(cell, axis=0, return_index=True)
    q = q[np.sort(first)]
    if len(q) < 2:
        return q
    pairs = np.sort(cKDTree(q).query_pairs(DUPLICATE * spacing, output_type="ndarray"), axis=1)
    drop = np.zeros(len(q), bool)
    for i, j in pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]:   # few
        drop[j] |= not drop[i]
    return q[~drop]


def _donor_centres(donor: SlicePoints, donor_slice: Slice) -> tuple:
    """The circumcentres of ``donor``'s in-domain triangles that lie in the same nested
    solid of the donor slice as their triangle, with the triangle's fill and
    circumradius: what :func:`_void_points` offers both neighbour slices."""
    from slicefem.meshing._classify import circumcentres

    keep_t = donor.tri_fill > 0
    tri, fill = donor.tri[keep_t], donor.tri_fill[keep_t]
    if len(tri) == 0:
        return np.empty((0, 2)), fill, np.empty(0)
    cc = circumcentres(donor.xy[tri])
    ok = np.isfinite(cc).all(1)
    cc, fill, tri = cc[ok], fill[ok], tri[ok]
    sel = donor_slice.region_at(cc[:, 0], cc[:, 1]) >= fill
    cc, fill, tri = cc[sel], fill[sel], tri[sel]
    return cc, fill, np.linalg.norm(cc - donor.xy[tri[:, 0]], axis=1)


def _void_points(donor: tuple, target: Slice, spacing: float,
                 tree: cKDTree | None = None) -> NDArray[np.float64]:
    """Circumcentres ``c`` of ``donor``'s in-domain triangles where ``target`` lacks a
    nested solid the donor has there (target region id at ``c`` < the triangle's, since
    ``U_j = {id >= j}``; void = 0), at least ``spacing / 2`` from the target's contours
    (half the triangle's circumradius for a triangle whose circumradius is under
    ``spacing / 2``: pixel contours under thick slices have one-pixel gaps, and a small
    triangle above such a gap whose nearest target vertex lies in another component
    would otherwise leave a hole in a cap), thinned to one per cell of a ``spacing / 2``
    grid (deterministic).

    Inserted into the target slice they become the apex of the donor triangle's slab
    tet: a region (or an inner label) with no partner then ends at mid-slab instead of
    leaving a terrace or a zero-volume sheet. ``donor``: :func:`_donor_centres` of the
    donor slice; ``tree``: :func:`_contour_tree` of ``target`` at ``spacing``, if
    already built."""
    cc, fill, rad = donor
    if len(cc) == 0:
        return cc
    sel = target.region_at(cc[:, 0], cc[:, 1]) < fill
    cc, rad = cc[sel], rad[sel]
    if len(cc) == 0:
        return cc
    clear = VOID_CLEARANCE * np.where(rad < VOID_CLEARANCE * spacing, rad, spacing)
    cc = cc[_contour_distance(target, cc, spacing, tree, clear.max()) >= clear]
    return _thinned(cc, spacing)


def _medial_points(donor_slice: Slice, target: Slice, spacing: float, k: int = 0,
                   tree: cKDTree | None = None) -> NDArray[np.float64]:
    """Boissonnat–Geiger neighbour Voronoi vertices (spec Step 1b-1) for ``target``.

    The donor's contours alone are triangulated (constrained Delaunay of the contour
    vertices over their convex hull, Triangle ``-pc``); the circumcentre ``c`` of a donor
    triangle of fill ``f`` (0 = gap, or a lower nested solid) that lies in the donor's
    same fill class but inside a higher one of ``target`` (``U_j = {id >= j}``) is a
    medial-axis point of a donor gap or concavity above a solid of the target. Kept at
    least ``VOID_CLEARANCE * spacing`` from the target's contours, one per cell of a
    ``spacing / 2`` grid (deterministic). ``tree``: :func:`_contour_tree` of ``target``
    at ``spacing``, if already built."""
    from slicefem.meshing._classify import circumcentres

    loops = donor_slice.loops
    n_c = np.array([len(lp) for lp in loops], dtype=np.int64)
    start = np.r_[0, np.cumsum(n_c)[:-1]]
    seg = np.concatenate([np.c_[s0 + np.arange(n), s0 + (np.arange(n) + 1) % n]
                          for s0, n in zip(start, n_c)])
    out = triangle.triangulate({"vertices": np.concatenate(loops), "segments": seg}, "pcQ")
    v = np.asarray(out["vertices"], dtype=np.float64)
    tri = np.asarray(out["triangles"], dtype=np.int64)
    if len(tri) == 0:
        return np.empty((0, 2))
    cen = v[tri].mean(axis=1)
    fill = donor_slice.region_at(cen[:, 0], cen[:, 1])
    cc = circumcentres(v[tri])
    ok = np.isfinite(cc).all(1)
    cc, fill = cc[ok], fill[ok]
    fd = donor_slice.region_at(cc[:, 0], cc[:, 1])
    ft = target.region_at(cc[:, 0], cc[:, 1])
    cc = cc[(fd == fill) & (ft > fill)]
    if len(cc) == 0:
        return cc
    clear = VOID_CLEARANCE * spacing
    cc = _thinned(cc[_contour_distance(target, cc, spacing, tree, clear) >= clear], spacing)
    # Medial axes of symmetric gaps are exact lines of symmetry: jitter like the grid so
    # that the points stay in general position with the contour points of both slices.
    rng = np.random.default_rng([JITTER_SEED, k, 1])
    return cc + rng.uniform(-JITTER, JITTER, cc.shape) * spacing


def slice_point_sets(stack: ContourStack, *, size: float | None = None,
                     void_points: bool = True, medial_points: bool = False,
                     quality: bool = False) -> list[SlicePoints]:
    """Point sets of every slice (spec Step 1a–1c).

    Parameters
    ----------
    stack : ContourStack
    size : float, optional
        Interior spacing; default max(local slab height, median contour edge length).
    void_points : bool, default: True
        Add the neighbours' circumcentres outside this slice's regions (Step 1b-3).
    medial_points : bool, default: False
        Add the neighbours' contours-only Voronoi vertices inside this slice's regions
        (Step 1b-1, Boissonnat–Geiger); only with ``void_points``. Off by default:
        on the hard cases they change volumes by < 1e-4 relative and the shapes both
        ways (y_split min dihedral 0.17° → 0.65°, two_to_two 2.4° → 0.04°), since the
        interior grid already puts vertices near every saddle.
    quality : bool, default: False
        Interior points from Triangle's quality refinement (``-q25 -a``) instead of a
        jittered hexagonal grid. Better-shaped triangles, but the refinement grades
        from the contour spacing to ``size`` and adds several times more points.

    Returns
    -------
    list of SlicePoints
    """
    spacing = _spacing(stack, size)
    bounds = stack.bounds
    frames = [_frame(stack, k, spacing[k], bounds) for k in range(stack.n_slices)]
    # one contour tree and one grid per slice, shared by both passes
    trees = [_contour_tree(sl, spacing[k]) for k, sl in enumerate(stack.slices)]
    grids = [np.empty((0, 2)) if quality else
             _grid_points(sl, frames[k], spacing[k], k, trees[k],
                          _near_hull(stack, k, HULL_MARGIN * spacing[k]))
             for k, sl in enumerate(stack.slices)]
    first = [_triangulate(sl, frames[k], np.empty((0, 2)), grids[k], spacing[k], k, quality)
             for k, sl in enumerate(stack.slices)]
    if not void_points or stack.n_slices < 2:
        return first
    donors = [_donor_centres(first[k], sl) for k, sl in enumerate(stack.slices)]
    out = []
    for k, sl in enumerate(stack.slices):
        nbr = [j for j in (k - 1, k + 1) if 0 <= j < stack.n_slices]
        extra = [_void_points(donors[j], sl, spacing[k], trees[k]) for j in nbr]
        if medial_points:
            extra += [_medial_points(stack.slices[j], sl, spacing[k], k, trees[k]) for j in nbr]
        extra = np.concatenate(extra) if extra else np.empty((0, 2))
        if len(extra):
            # drop points that repeat (both neighbours may propose the same circumcentre)
            extra = _thinned(extra, spacing[k])
            out.append(_triangulate(sl, frames[k], extra, grids[k], spacing[k], k, quality))
        else:
            out.append(first[k])
    return out
