"""Contour resampling under a tolerance (reconstruction spec, Step 0): :func:`resampled`.

The best element shapes come when the contour vertices are spaced about as far apart
as the slices (``s ≈ h``). Contours sampled much finer than that force needle
triangles on the boundary that no later step can remove without moving the geometry.
When the user allows the contours to move by a distance ``t``, :func:`resampled`
replaces each contour by one whose vertices lie on the input polyline, spaced by arc
length as close to ``s`` as the tolerance allows:

1. **Corners stay.** A vertex whose turning angle, measured between the points at arc
   distance ``r = min(2t, s/2)`` on either side, is at least ``corner_angle``, is the
   largest within ``r``, and is concentrated at the vertex (at least half of it is
   left at distance ``r / 4``, where a smooth bend keeps a quarter) is kept as a fixed
   point; so is one vertex of a loop without corners (the one that turns most).
2. **Spacing.** Each run between fixed points is cut into ``round(length / s)`` equal
   arcs (at least three per loop). A run that would get as many vertices as the input
   has there keeps the input's: resampling never adds points to a contour already
   sampled as coarsely as ``s`` (slices much closer than the contour spacing would
   otherwise multiply the points).
3. **Tolerance.** A new edge replaces a piece of the input; their Hausdorff distance is
   the largest distance of the piece's vertices to the edge (the piece joins the
   edge's ends, so every point of the edge is that close to it too). An edge farther
   than ``t`` is cut into ``ceil(sqrt(d / t))`` equal arcs (the sagitta grows with
   the square of the chord) until every edge is within ``t``.
4. **Validity.** Per slice, an edge that crosses a non-adjacent edge of its own loop,
   or comes closer to another contour than half the input gap between the two, is
   halved (three rounds), then replaced by the input piece, which is valid. Nesting,
   labels and orientation are those of the input.

The achieved deviation is then *measured*: the symmetric Hausdorff distance between
each input contour and its replacement (both polylines sampled every ``t / 4``, plus
their vertices), per label and overall. Everything is deterministic.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
import shapely
from numpy.typing import NDArray

from slicefem._errors import InputError, MeshingError
from slicefem.contours import ContourStack

__all__ = ["resampled"]

#: Rounds of "halve the edges that break validity" before the input piece is restored.
VALIDITY_ROUNDS = 3


# ---------------------------------------------------------------------------- one loop
class _Loop:
    """A closed input polyline, parametrised by arc length from a fixed vertex.

    ``p`` is the input loop rotated so that its first fixed vertex is ``p[0]``;
    ``u[i]`` the arc position of ``p[i]``; ``knots`` the arc positions of the new
    vertices (sorted, ``knots[0] == 0``).
    """

    def __init__(self, loop: NDArray[np.float64], t: float, s: float, corner_angle: float):
        seg = np.linalg.norm(np.roll(loop, -1, axis=0) - loop, axis=1)
        u = np.r_[0.0, np.cumsum(seg)]
        length = float(u[-1])
        fixed, self.n_corners = _corners(loop, u, min(2 * t, s / 2, length / 8), corner_angle)
        start = int(fixed[0])
        self.shift = len(loop) - start if start else 0  # input vertex 0 is p[shift]
        self.p = np.ascontiguousarray(np.roll(loop, -start, axis=0))
        self.length = length
        self.seg = np.roll(seg, -start)
        self.u = np.r_[0.0, np.cumsum(self.seg)]
        self.fixed = np.sort((fixed - start) % len(loop))  # vertex indices, fixed[0] == 0
        self.spacing = np.full(len(loop), float(s))  # wanted edge length along each input edge
        self.place()

    def place(self) -> None:
        """New vertices: the fixed ones, and between them equal steps of the wanted
        spacing (arc length over the local spacing), at least three per loop. A run
        that would get at least as many vertices as the input has there keeps the input
        vertices: resampling only ever coarsens."""
        cum = np.r_[0.0, np.cumsum(self.seg / self.spacing)]
        ends = np.r_[self.fixed, len(self.p)]
        a, b = cum[ends[:-1]], cum[ends[1:]]
        n = np.maximum(1, np.rint(b - a)).astype(np.int64)
        if n.sum() < 3:
            n = np.maximum(1, np.ceil(3 * (b - a) / cum[-1])).astype(np.int64)
        n_in = np.diff(ends)
        targets = [self.u[i:j] if k >= m else np.interp(x + (y - x) * np.arange(k) / k, cum, self.u)
                   for x, y, k, m, i, j in zip(a, b, n, n_in, ends[:-1], ends[1:])]
        self.knots = np.unique(np.concatenate(targets))

    # -------------------------------------------------------------- geometry
    def at(self, arc: NDArray[np.float64]) -> NDArray[np.float64]:
        """Points of the input polyline at arc positions ``arc`` (exact at vertices)."""
        closed = np.r_[self.p, self.p[:1]]
        return np.c_[np.interp(arc, self.u, closed[:, 0]), np.interp(arc, self.u, closed[:, 1])]

    def points(self) -> NDArray[np.float64]:
        """The new loop, ``(m, 2)``, from the fixed vertex."""
        return self.at(self.knots)

    def output(self) -> NDArray[np.float64]:
        """The new loop starting where the input did (an untouched loop is the input)."""
        first = np.searchsorted(self.knots, self.u[self.shift])
        return np.ascontiguousarray(np.roll(self.points(), -int(first), axis=0))

    def is_input(self) -> bool:
        """Whether the new loop is the input loop."""
        return len(self.knots) == len(self.p) and bool(np.all(self.knots == self.u[:-1]))

    def edge_deviation(self) -> NDArray[np.float64]:
        """Hausdorff distance of each new edge to the input piece it replaces."""
        q = self.points()
        m = len(q)
        j = np.searchsorted(self.knots, self.u[:-1], side="right") - 1
        a, b = q[j], q[(j + 1) % m]
        d = _point_segment_distance(self.p, a, b)
        dev = np.zeros(m)
        np.maximum.at(dev, j, d)
        return dev

    # -------------------------------------------------------------- refinement
    def split(self, edges: NDArray[np.int64], parts: NDArray[np.int64]) -> None:
        """Cut each edge ``edges[i]`` into ``parts[i]`` equal arcs."""
        ends = np.r_[self.knots, self.length]
        new = [ends[e] + (ends[e + 1] - ends[e]) * np.arange(1, k) / k
               for e, k in zip(edges, parts)]
        self.knots = np.unique(np.concatenate([self.knots, *new]))

    def restore(self, edges: NDArray[np.int64]) -> None:
        """Replace each edge in ``edges`` by the input piece it stands for."""
        ends = np.r_[self.knots, self.length]
        inner = [self.u[(self.u > ends[e]) & (self.u < ends[e + 1])] for e in edges]
        self.knots = np.unique(np.concatenate([self.knots, *inner]))

    def within(self, t: float) -> None:
        """Refine until every new edge is within ``t`` of its input piece: where an edge
        of length ``c`` deviates by ``d > t``, the wanted spacing becomes at most
        ``0.95 c sqrt(t / d)`` and the vertices are placed again; edges still too far
        after that are cut into equal arcs."""
        for _ in range(16):
            dev = self.edge_deviation()
            bad = np.flatnonzero(dev > t)
            if not len(bad):
                return
            ends = np.r_[self.knots, self.length]
            want = 0.95 * (ends[bad + 1] - ends[bad]) * np.sqrt(t / dev[bad])
            lo = np.searchsorted(self.u, ends[bad], side="right") - 1
            hi = np.searchsorted(self.u, ends[bad + 1], side="left")
            for i, j, w in zip(lo, hi, want):
                np.minimum(self.spacing[i:j], w, out=self.spacing[i:j])
            self.place()
        for _ in range(64):
            dev = self.edge_deviation()
            bad = np.flatnonzero(dev > t)
            if not len(bad):
                return
            self.split(bad, np.maximum(2, np.ceil(np.sqrt(dev[bad] / t))).astype(np.int64))
        self.restore(np.flatnonzero(self.edge_deviation() > t))


def _point_segment_distance(p: NDArray, a: NDArray, b: NDArray) -> NDArray[np.float64]:
    ab = b - a
    den = np.einsum("ij,ij->i", ab, ab)
    w = np.einsum("ij,ij->i", p - a, ab) / np.where(den > 0, den, 1.0)
    w = np.clip(w, 0.0, 1.0)
    return np.linalg.norm(p - (a + w[:, None] * ab), axis=1)


def _turning(loop: NDArray, u: NDArray, r: float) -> NDArray[np.float64]:
    """Turning angle (degrees) at each vertex between the points at arc distance ``r``."""
    length = u[-1]
    closed = np.r_[loop, loop[:1]]
    ui = u[:-1]

    def at(arc):
        arc = arc % length
        return np.c_[np.interp(arc, u, closed[:, 0]), np.interp(arc, u, closed[:, 1])]

    d0 = loop - at(ui - r)
    d1 = at(ui + r) - loop
    cross = d0[:, 0] * d1[:, 1] - d0[:, 1] * d1[:, 0]
    dot = np.einsum("ij,ij->i", d0, d1)
    return np.degrees(np.abs(np.arctan2(cross, dot)))


def _corners(loop: NDArray, u: NDArray, r: float,
             corner_angle: float) -> tuple[NDArray[np.int64], int]:
    """Indices of the fixed vertices (sorted) and how many are corners: the corners, or
    the most turning vertex if there is none."""
    theta = _turning(loop, u, r)
    # a corner turns within much less than r; a smooth bend of that angle turns 4x less
    # over r / 4 (ratio 1/4), a corner about as much (ratio 1)
    cand = np.flatnonzero((theta >= corner_angle) & (_turning(loop, u, r / 4) >= 0.5 * theta))
    if not len(cand):
        return np.array([int(np.argmax(theta))]), 0
    length = u[-1]
    ui = u[:-1]
    keep = []
    for i in cand:  # non-maximum suppression within arc distance r (ties: lower index)
        gap = np.abs(ui[cand] - ui[i])
        near = cand[np.minimum(gap, length - gap) <= r]
        best = near[np.argmax(theta[near])]
        if best == i:
            keep.append(i)
    return np.array(sorted(keep), dtype=np.int64), len(keep)


# ---------------------------------------------------------------------------- validity
def _segments(q: NDArray[np.float64]) -> NDArray[np.object_]:
    return shapely.linestrings(np.stack([q, np.roll(q, -1, axis=0)], axis=1))


def _invalid_edges(loops: list[_Loop], gaps: dict[tuple[int, int], float]) -> list[NDArray[np.int64]]:
    """Per loop, the new edges that break validity (see the module docstring, step 4)."""
    pts = [lp.points() for lp in loops]
    segs = [_segments(q) for q in pts]
    owner = np.concatenate([np.full(len(q), i) for i, q in enumerate(pts)])
    local = np.concatenate([np.arange(len(q)) for q in pts])
    size = np.array([len(q) for q in pts])
    bad = [np.zeros(len(q), bool) for q in pts]
    allsegs = np.concatenate(segs)
    tree = shapely.STRtree(allsegs)
    # a loop crossing itself: non-adjacent edges that meet, adjacent edges that overlap
    rings = shapely.linearrings(np.concatenate(pts), indices=owner)
    for i in np.flatnonzero(~shapely.is_simple(rings)):
        off = int(size[:i].sum())
        a, b = tree.query(segs[i], predicate="intersects")
        b = b - off
        mine = (b >= 0) & (b < size[i]) & (a != b)
        a, b = a[mine], b[mine]
        adjacent = ((b - a) % size[i] == 1) | ((a - b) % size[i] == 1)
        overlap = shapely.length(shapely.intersection(segs[i][a], segs[i][b])) > 0
        hit = ~adjacent | overlap
        bad[i][a[hit]] = True
        bad[i][b[hit]] = True
    # two loops closer than half their input gap (or touching)
    for (i, j), g in gaps.items():
        a, b = tree.query(segs[i], predicate="dwithin", distance=0.5 * g)
        hit = owner[b] == j
        bad[i][a[hit]] = True
        bad[j][local[b[hit]]] = True
    return [np.flatnonzero(x) for x in bad]


def _input_gaps(loops: tuple[NDArray, ...], reach: float) -> dict[tuple[int, int], float]:
    """Distance between each pair of input loops of a slice that are within ``reach``."""
    rings = shapely.linearrings(np.concatenate(loops), indices=np.repeat(
        np.arange(len(loops)), [len(lp) for lp in loops]))
    a, b = shapely.STRtree(rings).query(rings, predicate="dwithin", distance=reach)
    pair = a < b
    a, b = a[pair], b[pair]
    d = shapely.distance(rings[a], rings[b])
    return {(int(i), int(j)): float(x) for i, j, x in zip(a, b, d)}


# ---------------------------------------------------------------------------- deviation
def _sampled(q: NDArray[np.float64], step: float) -> NDArray[np.float64]:
    """The closed polyline ``q`` sampled at its vertices and at most ``step`` apart."""
    nxt = np.roll(q, -1, axis=0)
    k = np.maximum(1, np.ceil(np.linalg.norm(nxt - q, axis=1) / step)).astype(np.int64)
    w = np.concatenate([np.arange(n) / n for n in k])
    i = np.repeat(np.arange(len(q)), k)
    return q[i] + w[:, None] * (nxt[i] - q[i])


@numba.njit(cache=True, nogil=True)
def _directed(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:  # pragma: no cover
    """Largest distance of the points ``a`` to the closed polyline ``b`` (early break:
    a point stops as soon as it is closer than the running maximum, and starts at the
    edge nearest to the previous point)."""
    m = b.shape[0]
    worst = 0.0
    last = 0
    for i in range(a.shape[0]):
        px, py = a[i, 0], a[i, 1]
        best, arg = np.inf, last
        for kk in range(m):
            k = (last + kk) % m
            k1 = (k + 1) % m
            ax, ay = b[k, 0], b[k, 1]
            ex, ey = b[k1, 0] - ax, b[k1, 1] - ay
            den = ex * ex + ey * ey
            w = ((px - ax) * ex + (py - ay) * ey) / den if den > 0 else 0.0
            w = min(1.0, max(0.0, w))
            dx, dy = px - ax - w * ex, py - ay - w * ey
            d = dx * dx + dy * dy
            if d < best:
                best, arg = d, k
                if best <= worst:
                    break
        last = arg
        worst = max(worst, best)
    return np.sqrt(worst)


def hausdorff(old: NDArray[np.float64], new: NDArray[np.float64], step: float) -> float:
    """Symmetric Hausdorff distance of two closed polylines, both sampled every ``step``.

    Measured from samples (and every vertex), so it can fall short of the exact value
    by at most ``step / 2``.
    """
    return float(max(_directed(_sampled(old, step), new), _directed(_sampled(new, step), old)))


# ---------------------------------------------------------------------------- main
def _check_positive(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a positive number; got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"{name} must be a positive finite distance; got {value!r}")
    return v


def _slice_spacing(z: NDArray[np.float64]) -> NDArray[np.float64]:
    """The local slab height at each slice: the smaller of its two slabs."""
    h = np.diff(z)
    return np.minimum(np.r_[h[:1], h], np.r_[h, h[-1:]])


def resampled(
    stack: ContourStack,
    tolerance: float,
    *,
    spacing: float | None = None,
    corner_angle: float = 30.0,
) -> tuple[ContourStack, dict[str, Any]]:
    """Contours resampled towards a vertex spacing, each within ``tolerance`` of the input.

    Parameters
    ----------
    stack : ContourStack
    tolerance : float
        The largest distance a contour may move (world units, > 0).
    spacing : float, optional
        Wanted distance between contour vertices; default the local slab height at each
        slice (the smaller of the two slabs it bounds), where the reconstruction gives
        its best element shapes.
    corner_angle : float, default: 30
        Vertices turning by at least this many degrees (at the scale of the tolerance)
        are kept.

    Returns
    -------
    stack : ContourStack
        Same slices, labels, nesting and orientation; new vertices on the input contours.
    report : dict
        ``tolerance``, ``spacing`` (the number, or ``"local slab height"``),
        ``deviation`` (the measured symmetric Hausdorff distance, largest over all
        contours), ``deviation_per_label``, ``input_points``, ``resampled_points``,
        ``corners`` (vertices kept as corners) and ``validity_refined`` (edges refined
        or restored so that the contours stay valid).

    Raises
    ------
    InputError
        If ``tolerance``, ``spacing`` or ``corner_angle`` is not a valid number, or a
        single-slice stack has no ``spacing``.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    >>> c = np.c_[np.cos(t), np.sin(t)]
    >>> stack = ContourStack.from_arrays([0.0, 0.2], [[c], [c]])
    >>> new, rep = resampled(stack, 0.01)
    >>> len(new.slices[0].loops[0]), rep["deviation"] <= 0.01
    (31, True)
    """
    t = _check_positive(tolerance, "tolerance")
    if not (isinstance(corner_angle, (int, float)) and 0 < corner_angle < 180):
        raise InputError(f"corner_angle must be in (0, 180) degrees; got {corner_angle!r}")
    if spacing is not None:
        spacings = np.full(stack.n_slices, _check_positive(spacing, "spacing"))
    elif stack.n_slices < 2:
        raise InputError("resampling a single slice needs a spacing (there is no slab height)")
    else:
        spacings = _slice_spacing(stack.z)
    per_label = dict.fromkeys(stack.labels, 0.0)
    contours, corners, refined = [], 0, 0
    for k, sl in enumerate(stack.slices):
        s = float(spacings[k])
        loops = [_Loop(lp, t, s, corner_angle) for lp in sl.loops]
        for lp in loops:
            lp.within(t)
        corners += sum(lp.n_corners for lp in loops)
        gaps = _input_gaps(sl.loops, 4 * t) if len(loops) > 1 else {}
        for rnd in range(VALIDITY_ROUNDS + 2):
            bad = _invalid_edges(loops, gaps)
            if not any(len(b) for b in bad):
                break
            refined += sum(len(b) for b in bad)
            for lp, b in zip(loops, bad):
                if not len(b):
                    continue
                if rnd < VALIDITY_ROUNDS:
                    lp.split(b, np.full(len(b), 2))
                elif rnd == VALIDITY_ROUNDS:
                    lp.restore(b)
                else:  # cannot happen with a valid input; keep the input loop whole
                    lp.knots = lp.u[:-1].copy()
        out = []
        for lp, old, lab in zip(loops, sl.loops, sl.labels):
            q = lp.output()
            out.append(q)
            if not lp.is_input():
                step = max(min(t / 4, lp.length / 64), lp.length / 100_000)
                per_label[lab] = max(per_label[lab], hausdorff(old, q, step))
        contours.append(out)
    try:
        new = ContourStack.from_arrays(
            stack.z, contours, [list(s.labels) for s in stack.slices], units=stack.units,
            label_order=stack.labels, source=stack.source)
    except ValueError as err:  # validity is kept above; this would be a bug
        raise MeshingError(f"resampled contours are not valid: {err}") from err
    for k, (a, b) in enumerate(zip(stack.slices, new.slices)):
        if not (np.array_equal(a.fill, b.fill) and np.array_equal(a.depth, b.depth)
                and np.array_equal(a.parent, b.parent)):
            raise MeshingError(f"resampling changed the nesting at slice {k} (z={a.z:g})")
    report = {
        "tolerance": t,
        "spacing": float(spacing) if spacing is not None else "local slab height",
        "deviation": max(per_label.values()) if per_label else 0.0,
        "deviation_per_label": per_label,
        "input_points": stack.n_points,
        "resampled_points": new.n_points,
        "corners": corners,
        "validity_refined": refined,
    }
    return new, report
