"""The input model: a stack of planar, labelled, nested contours.

Label semantics (design §4.1). Within one label the contours define a set by the
even-odd rule. Labels layer by nesting: a point belongs to the label of the innermost
contour that contains it, if that label's even-odd count says "inside"; otherwise it is
void. Equivalently, every contour ``C`` bounds a *face* (inside ``C``, outside its direct
children) whose fill is ``label(C)`` when the number of same-label contours containing
``C`` is even, and void (0) when it is odd (``C`` is then a hole).

Orientation is normalised: a contour whose face is filled runs counter-clockwise seen
from +z, a hole runs clockwise, so material lies to the left of every filled contour.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from slicefem._errors import ContourError

__all__ = ["DEFAULT_LABEL", "ContourStack", "Slice", "clean_loop", "signed_area", "signed_areas"]

DEFAULT_LABEL = "solid"


def signed_area(loop: NDArray[np.float64]) -> float:
    """Signed area of a closed polyline (positive when counter-clockwise).

    Parameters
    ----------
    loop : (k, 2) float
        Vertices, without a repeated last point.

    Examples
    --------
    >>> import numpy as np
    >>> signed_area(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]))
    1.0
    """
    x, y = loop[:, 0] - loop[0, 0], loop[:, 1] - loop[0, 1]
    # Shoelace relative to the first vertex: better conditioned far from the origin.
    return float(0.5 * (np.dot(x[:-1], y[1:]) - np.dot(x[1:], y[:-1])))


def signed_areas(loops: Sequence[NDArray[np.float64]]) -> NDArray[np.float64]:
    """Signed areas of many closed polylines at once, ``(n_loops,)`` (vectorised).

    Examples
    --------
    >>> import numpy as np
    >>> sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    >>> signed_areas([sq, 2 * sq[::-1]]).tolist()
    [1.0, -4.0]
    """
    if not len(loops):
        return np.zeros(0)
    counts = np.array([len(lp) for lp in loops])
    pts = np.concatenate(loops)
    start = np.r_[0, np.cumsum(counts)[:-1]]
    owner = np.repeat(np.arange(len(loops)), counts)
    rel = pts - pts[start][owner]  # relative to each loop's first vertex
    nxt = np.arange(len(pts)) + 1
    nxt[start + counts - 1] = start  # wrap (the wrap term is 0 relative to vertex 0)
    cross = rel[:, 0] * rel[nxt, 1] - rel[nxt, 0] * rel[:, 1]
    return 0.5 * np.add.reduceat(cross, start)


def clean_loop(points: ArrayLike) -> NDArray[np.float64]:
    """Drop a repeated last point and consecutive duplicates of a closed polyline.

    Raises
    ------
    ValueError
        If the result has fewer than 3 distinct points, or a coordinate is NaN or inf.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"contour points must have shape (k, 2); got {tuple(p.shape)}")
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"point {i} is not finite: ({p[i, 0]}, {p[i, 1]})")
    if len(p):
        keep = np.ones(len(p), dtype=bool)
        keep[1:] = np.any(p[1:] != p[:-1], axis=1)
        p = p[keep]
        while len(p) > 1 and np.all(p[-1] == p[0]):
            p = p[:-1]
    n_distinct = _distinct_up_to_3(p)
    if n_distinct < 3:
        pts = ", ".join(f"({a:.9g}, {b:.9g})" for a, b in np.unique(p, axis=0)) if len(p) else ""
        raise ValueError(f"a contour needs at least 3 distinct points; got {n_distinct}"
                         + (f": {pts}" if pts else ""))
    return np.ascontiguousarray(p)


def _distinct_up_to_3(p: NDArray[np.float64]) -> int:
    """min(3, number of distinct rows of ``p``), in O(k)."""
    if len(p) == 0:
        return 0
    off0 = np.any(p != p[0], axis=1)
    if not off0.any():
        return 1
    q = p[int(np.argmax(off0))]
    return 3 if np.any(off0 & np.any(p != q, axis=1)) else 2


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, slots=True)
class Slice:
    """One planar slice: its height and its contours, oriented and nested.

    Attributes
    ----------
    z : float
        Height of the slice plane.
    loops : tuple of (k, 2) float arrays
        The contours, oriented (filled faces CCW, holes CW), no repeated last point.
    labels : tuple of str
        Label of each contour.
    parent : (n_loops,) int
        Index of the innermost contour strictly containing each contour, or -1.
    depth : (n_loops,) int
        Number of contours (any label) strictly containing each contour.
    fill : (n_loops,) int
        Region id (1-based, see :attr:`ContourStack.labels`) of the face bounded by each
        contour, or 0 where that face is a hole.
    """

    z: float
    loops: tuple[NDArray[np.float64], ...]
    labels: tuple[str, ...]
    parent: NDArray[np.int64]
    depth: NDArray[np.int64]
    fill: NDArray[np.int64]

    def __post_init__(self) -> None:
        object.__setattr__(self, "z", float(self.z))
        object.__setattr__(self, "loops",
                           tuple(_frozen(np.asarray(lp, float)) for lp in self.loops))
        for name in ("parent", "depth", "fill"):
            object.__setattr__(self, name, _frozen(np.asarray(getattr(self, name), np.int64)))

    @property
    def n_loops(self) -> int:
        """Number of contours."""
        return len(self.loops)

    @property
    def n_points(self) -> int:
        """Number of contour vertices."""
        return sum(len(lp) for lp in self.loops)

    def outer_fill(self, i: int) -> int:
        """Region id just outside contour ``i`` (the fill of its parent's face, or 0)."""
        p = int(self.parent[i])
        return 0 if p < 0 else int(self.fill[p])

    def face_polygon(self, i: int) -> shapely.Polygon:
        """The face bounded by contour ``i``: inside it, outside its direct children."""
        holes = [self.loops[j] for j in np.flatnonzero(self.parent == i)]
        return shapely.Polygon(self.loops[i], holes)

    def region_polygons(self) -> dict[int, shapely.Geometry]:
        """Map region id → the (multi)polygon it covers in this slice (void omitted)."""
        out: dict[int, list[shapely.Polygon]] = {}
        for i in range(self.n_loops):
            f = int(self.fill[i])
            if f:
                out.setdefault(f, []).append(self.face_polygon(i))
        return {f: shapely.union_all(polys) for f, polys in out.items()}

    def region_areas(self, n_regions: int) -> NDArray[np.float64]:
        """Area of each region id ``1..n_regions`` in this slice, as an ``(n_regions,)`` array."""
        areas = np.zeros(n_regions + 1)
        signed = np.abs(signed_areas(self.loops))
        for i in range(self.n_loops):
            # Face area = own area - direct children's areas (children never overlap).
            areas[self.fill[i]] += signed[i] - signed[self.parent == i].sum()
        return areas[1:]

    def region_at(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.int64]:
        """Region id at each ``(x, y)`` (0 outside every region or on no filled face)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        shape = np.broadcast(x, y).shape
        x, y = np.broadcast_to(x, shape).ravel(), np.broadcast_to(y, shape).ravel()
        out = np.zeros(x.shape, dtype=np.int64)
        best = np.full(x.shape, -1, dtype=np.int64)
        for i, lp in enumerate(self.loops):
            inside = shapely.contains_xy(shapely.Polygon(lp), x, y)
            deeper = inside & (self.depth[i] > best)
            out[deeper] = self.fill[i]
            best[deeper] = self.depth[i]
        return out.reshape(shape)


@dataclass(frozen=True, slots=True)
class ContourStack:
    """A validated stack of slices, sorted by strictly increasing ``z``.

    Build one with :meth:`from_arrays` (or a reader in :mod:`slicefem.io`), which
    validates, orients and nests the contours.

    Attributes
    ----------
    slices : tuple of Slice
    labels : tuple of str
        Region names; region id ``i + 1`` is ``labels[i]``.
    units : str, default: "mm"

    Examples
    --------
    >>> import numpy as np
    >>> t = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    >>> circle = np.c_[np.cos(t), np.sin(t)]
    >>> stack = ContourStack.from_arrays([0.0, 1.0], [[circle], [0.5 * circle]])
    >>> stack.n_slices, stack.labels
    (2, ('solid',))
    """

    slices: tuple[Slice, ...]
    labels: tuple[str, ...] = (DEFAULT_LABEL,)
    units: str = "mm"
    source: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "slices", tuple(self.slices))
        object.__setattr__(self, "labels", tuple(self.labels))
        z = self.z
        if len(z) > 1 and np.any(np.diff(z) <= 0):
            raise ValueError("slice heights must be strictly increasing")

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_arrays(
        cls,
        z: ArrayLike,
        contours: Sequence[Sequence[ArrayLike]],
        labels: Sequence[Sequence[str]] | None = None,
        *,
        units: str = "mm",
        label_order: Sequence[str] | None = None,
        source: str | None = None,
    ) -> ContourStack:
        """Validate, clean, orient and nest contours given slice by slice.

        Parameters
        ----------
        z : (n_slices,) float
            Slice heights, in any order (distinct).
        contours : sequence of sequences of (k, 2) float
            ``contours[s]`` are the loops of slice ``s``.
        labels : sequence of sequences of str, optional
            ``labels[s][c]`` is the label of loop ``c`` of slice ``s``;
            default ``"solid"`` everywhere.
        units : str, default: "mm"
        label_order : sequence of str, optional
            Region id order (``label_order[0]`` gets id 1). Default: order of first
            appearance. Labels absent from it are an error.
        source : str, optional
            File name used in error messages.

        Raises
        ------
        ContourError
            For an empty stack, non-finite coordinates, fewer than 3 distinct points, a
            self-intersecting contour, contours that cross or touch, or repeated heights;
            the message names the file, slice (index and z) and contour (index, label).
        """
        zs = np.asarray(z, dtype=np.float64).reshape(-1)
        if len(zs) == 0:
            raise ContourError("the contour stack is empty (no slices)", file=source)
        if len(contours) != len(zs):
            raise ContourError(
                f"got {len(zs)} slice heights but {len(contours)} contour lists", file=source
            )
        if labels is None:
            labels = [[DEFAULT_LABEL] * len(c) for c in contours]
        if len(labels) != len(zs):
            raise ContourError(
                f"got {len(zs)} slice heights but {len(labels)} label lists", file=source
            )
        for s, zz in enumerate(zs):
            if not np.isfinite(zz):
                raise ContourError(f"slice height is not finite: {zz}", file=source, slice_index=s)
        order = np.argsort(zs, kind="stable")
        dup = np.flatnonzero(np.diff(zs[order]) == 0)
        if len(dup):
            a, b = int(order[dup[0]]), int(order[dup[0] + 1])
            raise ContourError(
                f"slices {a} and {b} are both at z={zs[a]:g}; merge them into one slice",
                file=source,
                slice_index=b,
                z=float(zs[b]),
            )
        if label_order is None:
            seen: dict[str, None] = {}
            for s in order:
                for lab in labels[s]:
                    seen.setdefault(str(lab), None)
            label_order = tuple(seen) or (DEFAULT_LABEL,)
        label_id = {lab: i + 1 for i, lab in enumerate(label_order)}
        slices = []
        for s in order:
            ctx = {"file": source, "slice_index": int(s), "z": float(zs[s])}
            if len(labels[s]) != len(contours[s]):
                raise ContourError(
                    f"got {len(contours[s])} contours but {len(labels[s])} labels", **ctx
                )
            try:
                slices.append(
                    _build_slice(float(zs[s]), contours[s], [str(x) for x in labels[s]], label_id)
                )
            except ContourError as err:
                raise err.located(**ctx) from None
        return cls(tuple(slices), tuple(label_order), units=units, source=source)

    # ------------------------------------------------------------------ properties
    @property
    def z(self) -> NDArray[np.float64]:
        """Slice heights, ``(n_slices,)``."""
        return np.array([s.z for s in self.slices], dtype=np.float64)

    @property
    def n_slices(self) -> int:
        """Number of slices."""
        return len(self.slices)

    @property
    def n_contours(self) -> int:
        """Number of contours over all slices."""
        return sum(s.n_loops for s in self.slices)

    @property
    def n_points(self) -> int:
        """Number of contour vertices over all slices."""
        return sum(s.n_points for s in self.slices)

    @property
    def n_regions(self) -> int:
        """Number of labels (region ids run from 1 to ``n_regions``)."""
        return len(self.labels)

    @property
    def region_names(self) -> dict[int, str]:
        """Map region id → label."""
        return {i + 1: lab for i, lab in enumerate(self.labels)}

    @property
    def bounds(self) -> NDArray[np.float64]:
        """``[xmin, ymin, zmin, xmax, ymax, zmax]``."""
        pts = np.concatenate([lp for s in self.slices for lp in s.loops])
        z = self.z
        return np.array([*pts.min(axis=0), z.min(), *pts.max(axis=0), z.max()])

    # ------------------------------------------------------------------ queries
    def slice_index(self, z: float, *, atol: float = 0.0) -> int:
        """Index of the slice at height ``z`` (``ValueError`` if there is none)."""
        zs = self.z
        i = int(np.argmin(np.abs(zs - z)))
        if abs(zs[i] - z) > atol:
            raise ValueError(f"z={z:g} is not a slice height (nearest is {zs[i]:g})")
        return i

    def region_at(self, z: float, x: ArrayLike, y: ArrayLike) -> NDArray[np.int64]:
        """Region id at points ``(x, y)`` of the slice at height ``z`` (0 = void)."""
        return self.slices[self.slice_index(z)].region_at(x, y)

    def areas(self) -> NDArray[np.float64]:
        """Area of each region per slice, ``(n_slices, n_regions)``."""
        return np.array([s.region_areas(self.n_regions) for s in self.slices]).reshape(
            self.n_slices, self.n_regions
        )

    def points_per_label(self) -> dict[str, int]:
        """Number of contour vertices per label."""
        out = dict.fromkeys(self.labels, 0)
        for s in self.slices:
            for lp, lab in zip(s.loops, s.labels):
                out[lab] += len(lp)
        return out

    # ------------------------------------------------------------------ copies
    def with_labels(self, keep: Iterable[str]) -> ContourStack:
        """A stack with only the contours of the labels in ``keep`` (renumbered in order).

        Slices left without contours are dropped.
        """
        keep = [str(k) for k in keep]
        unknown = sorted(set(keep) - set(self.labels))
        if unknown:
            raise ValueError(f"unknown labels {unknown}; the stack has {list(self.labels)}")
        return self._rebuilt(lambda lab: lab in keep, label_order=tuple(keep))

    def cropped(self, zmin: float = -np.inf, zmax: float = np.inf) -> ContourStack:
        """The slices with ``zmin <= z <= zmax``."""
        sl = tuple(s for s in self.slices if zmin <= s.z <= zmax)
        if not sl:
            raise ValueError(f"no slice lies in [{zmin:g}, {zmax:g}]")
        return dataclasses.replace(self, slices=sl)

    def relabelled(self, mapping: Mapping[str, str]) -> ContourStack:
        """A stack whose labels are renamed by ``mapping`` (merging labels is allowed)."""
        order: dict[str, None] = {}
        for lab in self.labels:
            order.setdefault(mapping.get(lab, lab), None)
        return self._rebuilt(lambda lab: True, rename=mapping, label_order=tuple(order))

    def _rebuilt(self, predicate, *, rename=None, label_order=None) -> ContourStack:  # noqa: ANN001
        rename = rename or {}
        z, loops, labels = [], [], []
        for s in self.slices:
            keep = [i for i, lab in enumerate(s.labels) if predicate(lab)]
            if keep:
                z.append(s.z)
                loops.append([s.loops[i] for i in keep])
                labels.append([rename.get(s.labels[i], s.labels[i]) for i in keep])
        if not z:
            raise ValueError("no contour is left")
        return ContourStack.from_arrays(
            z, loops, labels, units=self.units, label_order=label_order, source=self.source
        )

    def __repr__(self) -> str:
        lines = [f"<ContourStack: {self.n_slices} slices, {self.n_contours} contours, "
                 f"{self.n_points} points, units {self.units}>"]
        if self.n_slices:
            z = self.z
            lines.append(f"  z: {z[0]:g} .. {z[-1]:g}")
        for lab, n in self.points_per_label().items():
            lines.append(f"  {lab}: {n} points")
        return "\n".join(lines)


# ---------------------------------------------------------------------------- building
def _clean_loops(contours: Sequence[ArrayLike]) -> list[NDArray[np.float64]] | None:
    """:func:`clean_loop` on every contour of a slice at once (vectorised).

    Returns ``None`` if any contour would fail, so the caller can locate the error.
    """
    arrs = []
    for pts in contours:
        a = np.asarray(pts, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != 2 or len(a) < 3:
            return None
        arrs.append(a)
    if not arrs:
        return []
    counts = np.array([len(a) for a in arrs])
    pts = np.concatenate(arrs)
    if not np.isfinite(pts).all():
        return None
    n = len(arrs)
    start = np.r_[0, np.cumsum(counts)[:-1]]
    owner = np.repeat(np.arange(n), counts)
    first = pts[start][owner]
    # consecutive duplicates (within a loop)
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.any(pts[1:] != pts[:-1], axis=1)
    keep[start] = True
    # trailing points equal to the first point (a repeated closing point, or several)
    same = np.all(pts == first, axis=1)
    same[start] = False
    differs = (~same).astype(np.int64)
    total = np.add.reduceat(differs, start)
    suffix = total[owner] - (np.cumsum(differs) - np.r_[0, np.cumsum(total)[:-1]][owner])
    keep &= ~(same & (suffix == 0))
    # at least 3 distinct points: one point off the first, and one off both
    off0 = ~np.all(pts == first, axis=1) & keep
    has_off = np.add.reduceat(off0.astype(np.int64), start) > 0
    if not has_off.all():
        return None
    idx = np.where(off0, np.arange(len(pts)), len(pts))
    q = pts[np.minimum.reduceat(idx, start)][owner]
    off1 = off0 & np.any(pts != q, axis=1)
    if not (np.add.reduceat(off1.astype(np.int64), start) > 0).all():
        return None
    kept = np.add.reduceat(keep.astype(np.int64), start)
    cleaned = pts[keep]
    return [np.ascontiguousarray(x) for x in np.split(cleaned, np.cumsum(kept)[:-1])]


def _where_not_simple(loop: NDArray[np.float64]) -> str:
    """`` at (x, y) (GEOS reason), near point i (xi, yi)`` for a non-simple ring."""
    import re

    reason = shapely.is_valid_reason(shapely.Polygon(loop))
    m = re.match(r"^(.*?)\[(\S+) (\S+)\]$", reason or "")
    if not m:
        return f" ({reason})" if reason and reason != "Valid Geometry" else ""
    x, y = float(m.group(2)), float(m.group(3))
    i = int(np.argmin(np.hypot(loop[:, 0] - x, loop[:, 1] - y)))
    what = m.group(1).strip().lower()
    what = "" if what in ("self-intersection", "ring self-intersection") else f" ({what})"
    return (f" at ({x:.9g}, {y:.9g}){what}, near point {i} "
            f"({loop[i, 0]:.9g}, {loop[i, 1]:.9g})")


def _build_slice(
    z: float, contours: Sequence[ArrayLike], labels: list[str], label_id: Mapping[str, int]
) -> Slice:
    for c, lab in enumerate(labels):
        if lab not in label_id:
            raise ContourError(f"label '{lab}' is not among {list(label_id)}",
                               contour_index=c, label=lab)
    loops = _clean_loops(contours)
    if loops is None:  # something is wrong: find and report the first bad contour
        loops = []
        for c, pts in enumerate(contours):
            try:
                loops.append(clean_loop(pts))
            except ValueError as err:
                raise ContourError(str(err), contour_index=c, label=labels[c]) from None
    if not loops:
        raise ContourError("slice has no contour")
    rings = shapely.linearrings(np.concatenate(loops), indices=np.repeat(
        np.arange(len(loops)), [len(lp) for lp in loops]))
    # 1. each contour simple (no self-intersection, no zero-area spike).
    simple = shapely.is_simple(rings)
    for c in np.flatnonzero(~simple):
        raise ContourError(f"contour is self-intersecting{_where_not_simple(loops[c])}",
                           contour_index=int(c), label=labels[c])
    areas = signed_areas(loops)
    for c in np.flatnonzero(areas == 0.0):
        lp = loops[c]
        raise ContourError("contour has zero area (all points collinear, from "
                           f"({lp[0, 0]:.9g}, {lp[0, 1]:.9g}))", contour_index=int(c),
                           label=labels[c])
    # 2. no two contours cross or touch.
    if len(loops) > 1:
        # GEOS ring-ring tests on bounding-box candidates: cost grows with the pairs of
        # mutually nested contours (n^2 / 2 for n concentric rings in one slice)
        tree = shapely.STRtree(rings)
        a, b = tree.query(rings, predicate="intersects")
        pair = a < b
        if pair.any():
            i, j = int(a[pair][0]), int(b[pair][0])
            where = shapely.get_coordinates(shapely.intersection(rings[i], rings[j]))
            at = f" at ({where[0, 0]:.6g}, {where[0, 1]:.6g})" if len(where) else ""
            raise ContourError(
                f"contour crosses or touches contour {j} ('{labels[j]}'){at}",
                contour_index=i, label=labels[i],
            )
    # 3. nesting: containment of one vertex suffices since contours do not touch.
    n = len(loops)
    parent = np.full(n, -1, dtype=np.int64)
    depth = np.zeros(n, dtype=np.int64)
    lab_arr = np.array([label_id[lab] for lab in labels], dtype=np.int64)
    same = np.zeros(n, dtype=np.int64)  # same-label contours containing each contour
    if n > 1:
        polys = shapely.polygons(rings)
        first = shapely.points(np.array([lp[0] for lp in loops]))
        tree = shapely.STRtree(polys)
        pt, container = tree.query(first, predicate="within")  # one row per pair
        if len(pt):
            np.add.at(depth, pt, 1)
            # the parent is the smallest container (containers of one contour are nested)
            order = np.lexsort((np.abs(areas)[container], pt))
            pt_s, cont_s = pt[order], container[order]
            head = np.r_[True, pt_s[1:] != pt_s[:-1]]
            parent[pt_s[head]] = cont_s[head]
            # 4. its containers are its ancestors: count those of its own label
            np.add.at(same, pt, lab_arr[pt] == lab_arr[container])
    # fill: label(C) if the same-label containers of C are even in number, else void.
    fill = np.where(same % 2 == 0, lab_arr, 0)
    oriented = tuple(
        lp if (areas[c] > 0) == (fill[c] > 0) else np.ascontiguousarray(lp[::-1])
        for c, lp in enumerate(loops)
    )
    return Slice(z, oriented, tuple(labels), parent, depth, fill)
