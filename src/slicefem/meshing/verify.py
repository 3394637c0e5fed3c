"""Verification of a tetrahedral mesh against its contour stack: properties P1–P12.

:func:`verify` works for *any* tet mesh, also one made by another tool whose tets straddle
the slice planes: the section of the mesh at every slice height is computed in general
(faces lying in the plane, plus the triangle/quad sections of tets crossing it), per
region, and compared with the input regions of that slice.

=====  ============================  ======================================================
key    name                          passes when
=====  ============================  ======================================================
P1     valid tets                    every tet has positive volume (exact sign where the
                                     float sign is uncertain); no duplicate tets
P2     conformity                    every face in 1 or 2 tets, face neighbours on opposite
                                     sides; no two points at the same coordinates
P3     exact sections                per slice and label: ``|A_mesh - A_in| <= rtol A_in``
                                     and ``area(mesh Δ input) <= rtol A_in``
P4     boundary on contours          the section boundary lies within ``atol`` of the input
                                     contours (Hausdorff, both ways); no terraces (boundary
                                     faces in a slice plane that are not caps)
P5     edge-manifold                 every surface edge in exactly 2 surface faces; the tets
                                     around every edge form one fan or one ring (also per
                                     region when there are several)
P6     vertex-manifold               one umbrella of surface faces per surface vertex; the
                                     tets around every vertex face-connected
P7     closed and outward            each directed surface edge once; surface volume by the
                                     divergence theorem equals the sum of tet volumes
P8     topology                      number of solid components and genus (Euler
                                     characteristic of the surface) as expected, if given
P9     separation                    solid components (face-connected) share no vertex
P10    volume sanity                 total volume within ``volume_band`` of
                                     ``Σ h_k (|R_k| + |R_k+1|) / 2``
P11    no straddling                 every tet lies within one slab between slice planes
P12    materials                     sections of different regions do not overlap; no face
                                     claimed by two regions in a slice plane
=====  ============================  ======================================================

Plus :attr:`VerificationReport.fingerprint`, the SHA-256 of the mesh with points sorted,
for determinism checks (same input → same fingerprint).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numba
import numpy as np
import shapely
from numpy.typing import NDArray

from slicefem._errors import InvalidMeshError, VerificationError
from slicefem.contours import ContourStack
from slicefem.mesh import TET_FACES, TetMesh
from slicefem.meshing._graph import components, roots

__all__ = [
    "PropertyResult",
    "VerificationReport",
    "mesh_fingerprint",
    "slice_sections",
    "verify",
]

# Local edges of a tet and, for each, the two local faces (opposite vertices) that contain it.
TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]], dtype=np.int64)
_EDGE_FACES = np.array([[2, 3], [1, 3], [1, 2], [0, 3], [0, 2], [0, 1]], dtype=np.int64)
# Local edges of each local face (face f = the three vertices other than f).
_FACE_EDGES = np.array([[3, 4, 5], [1, 2, 5], [0, 2, 4], [0, 1, 3]], dtype=np.int64)
_MAX_WHERE = 10
#: Integer rows are packed into one int64 code while ``n ** k`` stays below this.
_CODE_LIMIT = 2.0**62


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True, slots=True)
class PropertyResult:
    """The outcome of one verified property.

    Attributes
    ----------
    name : str
        Human-readable name, e.g. ``"P1 valid tets"``.
    passed : bool
    figures : dict
        Measured values (JSON-able).
    message : str
        One line: what failed, or a short summary.
    where : list of [x, y, z]
        Coordinates of the first offenders (at most 10).
    """

    name: str
    passed: bool
    figures: dict[str, Any] = field(default_factory=dict)
    message: str = ""
    where: list[list[float]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict."""
        return {"name": self.name, "passed": bool(self.passed), "figures": _jsonable(self.figures),
                "message": self.message, "where": _jsonable(self.where)}


@dataclass(frozen=True, slots=True)
class VerificationReport:
    """All properties of one mesh against one stack.

    Attributes
    ----------
    properties : dict of str to PropertyResult
        Ordered ``"P1"`` … ``"P12"``.
    fingerprint : str
        SHA-256 of the canonically sorted mesh (see :func:`mesh_fingerprint`).
    counts : dict
        Sizes (points, tets, faces, surface faces, regions, slices).
    time_s : float
        Seconds spent in :func:`verify`.
    """

    properties: dict[str, PropertyResult]
    fingerprint: str
    counts: dict[str, Any] = field(default_factory=dict)
    time_s: float = 0.0

    @property
    def passed(self) -> bool:
        """True when every property passed."""
        return all(p.passed for p in self.properties.values())

    @property
    def failed(self) -> list[str]:
        """Keys of the failing properties, in order."""
        return [k for k, p in self.properties.items() if not p.passed]

    def __getitem__(self, key: str) -> PropertyResult:
        return self.properties[key]

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (``json.dumps`` works on it)."""
        return {"passed": self.passed, "failed": self.failed, "fingerprint": self.fingerprint,
                "counts": _jsonable(self.counts), "time_s": float(self.time_s),
                "properties": {k: p.to_dict() for k, p in self.properties.items()}}

    def to_json(self, **kwargs: Any) -> str:
        """The report as a JSON string."""
        return json.dumps(self.to_dict(), **kwargs)

    def summary(self) -> str:
        """A one-screen table: one line per property with its key figures."""
        c = self.counts
        lines = [f"verification: {'PASSED' if self.passed else 'FAILED'}  "
                 f"({c.get('n_points', 0)} points, {c.get('n_tets', 0)} tets, "
                 f"{c.get('n_surface_faces', 0)} surface faces, {c.get('n_slices', 0)} slices, "
                 f"{self.time_s:.2f} s)"]
        for p in self.properties.values():
            lines.append(f"  {p.name:<28} {'ok  ' if p.passed else 'FAIL'}  {p.message}")
            if not p.passed and p.where:
                w = p.where[0]
                lines.append(f"  {'':<28}       at ({', '.join(f'{x:.6g}' for x in w)})"
                             + (f" and {len(p.where) - 1} more" if len(p.where) > 1 else ""))
        lines.append(f"  fingerprint {self.fingerprint[:16]}")
        return "\n".join(lines)

    def raise_if_failed(self) -> None:
        """Raise :class:`VerificationError` naming the first failing property.

        Raises
        ------
        VerificationError
            With ``report=self``; the message gives the property, what failed and where.
        """
        for key in self.failed:
            p = self.properties[key]
            at = ""
            if p.where:
                at = " at (" + ", ".join(f"{x:.6g}" for x in p.where[0]) + ")"
            others = [k for k in self.failed if k != key]
            more = f"; also failing: {', '.join(others)}" if others else ""
            raise VerificationError(f"{p.name} failed: {p.message}{at}{more}", report=self)

    def __repr__(self) -> str:
        state = "passed" if self.passed else "FAILED " + ",".join(self.failed)
        return (f"<VerificationReport: {state}"
                f", {self.counts.get('n_tets', 0)} tets>")


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.bool_ | bool):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        v = float(x)
        return v if math.isfinite(v) else None
    return x


def _where(p: NDArray[np.float64], limit: int = _MAX_WHERE) -> list[list[float]]:
    p = np.asarray(p, float).reshape(-1, 3)[:limit]
    return [[float(v) for v in row] for row in p]


# ----------------------------------------------------------------------------- compiled kernels
# One pass each over the tets (numba), instead of chains of whole-array numpy expressions
# that each gather and copy (m, 4) or (4m, 3) temporaries.
_C_MIX0 = np.uint64(0x9E3779B97F4A7C15)
_C_MIX1 = np.uint64(0xBF58476D1CE4E5B9)


@numba.njit(cache=True, nogil=True)
def _face_key_nb(tets, faces, t, f, n):  # noqa: ANN001, ANN202
    """Face slot ``4 t + f``: its smallest vertex ``a``, the code ``b n + c`` of the other
    two (sorted), and the parity of the permutation that sorts it."""
    a = tets[t, faces[f, 0]]
    b = tets[t, faces[f, 1]]
    c = tets[t, faces[f, 2]]
    p = 0
    if a > b:
        a, b = b, a
        p ^= 1
    if b > c:
        b, c = c, b
        p ^= 1
    if a > b:
        a, b = b, a
        p ^= 1
    return a, b * n + c, p


@numba.njit(cache=True, nogil=True)
def _pack_shift(largest, n_keys):  # noqa: ANN001, ANN202
    """Bits for a rank below ``n_keys`` packed under a key below ``largest`` in one int64
    (-1 when they do not fit)."""
    sh = 1
    while (np.int64(1) << sh) < n_keys:
        sh += 1
    return sh if float(largest) * float(np.int64(1) << sh) < 2.0**62 else -1


@numba.njit(cache=True, nogil=True)
def _stable_order_nb(code, k, perm, work, sh):  # noqa: ANN001, ANN202
    """``perm[:k]``: the stable argsort of ``code[:k]`` (insertion sort for short runs, else
    an in-place sort of the keys packed as ``code << sh | rank`` in ``work``, or a merge
    sort when ``sh < 0``)."""
    if k <= 16:
        for i in range(k):
            c = code[i]
            j = i - 1
            while j >= 0 and code[perm[j]] > c:
                perm[j + 1] = perm[j]
                j -= 1
            perm[j + 1] = i
    elif sh >= 0:
        mask = (np.int64(1) << sh) - 1
        for i in range(k):
            work[i] = (code[i] << sh) | i
        work[:k].sort()
        for i in range(k):
            perm[i] = work[i] & mask
    else:
        perm[:k] = np.argsort(code[:k], kind="mergesort")


#: Face slots bucketed in one pass at most: a larger mesh is bucketed by ranges of the
#: faces' smallest vertex, one pass over the tets per range (bounds the 12 bytes a slot).
FACE_CHUNK = 1 << 25


@numba.njit(cache=True, nogil=True)
def _face_table_nb(tets, faces, n, like, chunk):  # noqa: ANN001, ANN202
    """The faces of the mesh: the face slots ``4 t + f`` bucketed by their smallest vertex
    (a counting sort from the smallest vertex in ``tets``; mesh order keeps it local; at
    most ``chunk`` slots at a time, by ranges of that vertex), each bucket sorted stably by
    the code of the other two, then the runs of equal faces. Returns the slot pairs of the
    faces in 2 tets (``sa``, ``sb``) with whether they lie on the same side (same
    permutation parity), the slots of the faces in 1 tet, the slots of the faces in 3 or
    more tets (``oslots``, group ``g`` at ``ostart[g]:ostart[g] + ocount[g]``, sorted
    order) with their parities, and the number of faces. Slots have ``like``'s dtype."""
    m = tets.shape[0]
    v0 = tets.min() if m else 0
    n_lead = (tets.max() + 1 - v0) if m else 0
    start = np.zeros(n_lead + 1, np.int64)
    for t in range(m):
        for f in range(4):
            start[_face_key_nb(tets, faces, t, f, n)[0] - v0 + 1] += 1
    big = 0
    for b in range(n_lead):
        big = max(big, start[b + 1])
        start[b + 1] += start[b]
    cap = max(chunk, big)
    order = np.empty(min(4 * m, cap), like.dtype)
    sc = np.empty(min(4 * m, cap), np.int64)          # code * 2 + parity
    tc = np.empty(big, np.int64)
    perm = np.empty(big, np.int64)
    work = np.empty(big, np.int64)
    sh = _pack_shift(float(n) * float(n), big)
    # upper bounds: each pair takes 2 slots (untouched memory costs nothing)
    sa = np.empty(2 * m, like.dtype)
    sb = np.empty(2 * m, like.dtype)
    same = np.empty(2 * m, np.bool_)
    one = np.empty(4 * m, like.dtype)
    oslots = np.empty(16, like.dtype)
    opar = np.empty(16, np.int8)
    ocount = np.empty(16, np.int64)
    n2, n1, n3, n3s = 0, 0, 0, 0
    b0 = 0
    while b0 < n_lead:
        b1 = b0 + 1                                   # the range [b0, b1) of buckets
        while b1 < n_lead and start[b1 + 1] - start[b0] <= cap:
            b1 += 1
        base = start[b0]
        pos = start[b0:b1].copy()
        for t in range(m):
            for f in range(4):
                a, c, p = _face_key_nb(tets, faces, t, f, n)
                a -= v0
                if b0 <= a < b1:
                    q = pos[a - b0] - base
                    order[q] = 4 * t + f
                    sc[q] = 2 * c + p
                    pos[a - b0] += 1
        for b in range(b0, b1):
            s, e = start[b] - base, start[b + 1] - base
            k = e - s
            if k > 1:
                for i in range(k):
                    tc[i] = sc[s + i] >> 1
                _stable_order_nb(tc, k, perm, work, sh)
                for i in range(k):
                    work[i] = order[s + perm[i]]
                for i in range(k):
                    order[s + i] = work[i]
                for i in range(k):
                    work[i] = sc[s + perm[i]]
                for i in range(k):
                    sc[s + i] = work[i]
            i = s
            while i < e:
                j = i + 1
                while j < e and sc[j] >> 1 == sc[i] >> 1:
                    j += 1
                if j - i == 1:
                    one[n1] = order[i]
                    n1 += 1
                elif j - i == 2:
                    sa[n2], sb[n2] = order[i], order[i + 1]
                    same[n2] = (sc[i] & 1) == (sc[i + 1] & 1)
                    n2 += 1
                else:
                    if n3 == len(ocount):
                        ocount = np.concatenate((ocount, np.empty(n3, np.int64)))
                    while n3s + j - i > len(oslots):
                        oslots = np.concatenate((oslots, np.empty(len(oslots), like.dtype)))
                        opar = np.concatenate((opar, np.empty(len(opar), np.int8)))
                    for q in range(i, j):
                        oslots[n3s] = order[q]
                        opar[n3s] = sc[q] & 1
                        n3s += 1
                    ocount[n3] = j - i
                    n3 += 1
                i = j
        b0 = b1
    ocount = ocount[:n3].copy()
    ostart = np.cumsum(ocount) - ocount
    return (sa[:n2].copy(), sb[:n2].copy(), same[:n2].copy(), one[:n1].copy(),
            oslots[:n3s].copy(), opar[:n3s].copy(), ostart, ocount, n1 + n2 + n3)


@numba.njit(cache=True, nogil=True)
def _groups_nb(sc, order):  # noqa: ANN001, ANN202
    """Groups of equal values of the sorted ``sc = code[order]``: (values, inverse, counts,
    starts)."""
    k = len(sc)
    ng = 0
    for i in range(k):
        if i == 0 or sc[i] != sc[i - 1]:
            ng += 1
    vals = np.empty(ng, sc.dtype)
    starts = np.empty(ng, np.int64)
    counts = np.zeros(ng, np.int64)
    inv = np.empty(k, np.int64)
    g = -1
    for i in range(k):
        if i == 0 or sc[i] != sc[i - 1]:
            g += 1
            vals[g] = sc[i]
            starts[g] = i
        counts[g] += 1
        inv[order[i]] = g
    return vals, inv, counts, starts


@numba.njit(cache=True, nogil=True)
def _plane_face_slots_nb(tets, faces, ps):  # noqa: ANN001, ANN202
    """Face slots whose three vertices lie on the same slice plane (``ps >= 0``)."""
    m = tets.shape[0]
    out = np.empty(4 * m, np.int64)
    k = 0
    for t in range(m):
        for f in range(4):
            s = ps[tets[t, faces[f, 0]]]
            if s >= 0 and ps[tets[t, faces[f, 1]]] == s and ps[tets[t, faces[f, 2]]] == s:
                out[k] = 4 * t + f
                k += 1
    return out[:k].copy()


@numba.njit(cache=True, nogil=True)
def _slice_range_nb(z, tets, zs, atol, t):  # noqa: ANN001, ANN202
    """The slice indices ``[lo, hi)`` whose plane passes strictly through tet ``t``
    (``searchsorted`` of its z range shrunk by ``atol``)."""
    a = z[tets[t, 0]]
    b = a
    for j in range(1, 4):
        v = z[tets[t, j]]
        a = min(a, v)
        b = max(b, v)
    lo = np.searchsorted(zs, a + atol, side="right")
    return lo, max(np.searchsorted(zs, b - atol, side="left"), lo)


@numba.njit(cache=True, nogil=True)
def _straddled_nb(z, tets, zs, atol):  # noqa: ANN001, ANN202
    """The (tet, slice) pairs where the slice plane passes strictly through the tet, by
    tet then slice."""
    k = 0
    for t in range(tets.shape[0]):
        lo, hi = _slice_range_nb(z, tets, zs, atol, t)
        k += hi - lo
    tid = np.empty(k, np.int64)
    sid = np.empty(k, np.int64)
    k = 0
    for t in range(tets.shape[0]):
        lo, hi = _slice_range_nb(z, tets, zs, atol, t)
        for s in range(lo, hi):
            tid[k] = t
            sid[k] = s
            k += 1
    return tid, sid


@numba.njit(cache=True, nogil=True)
def _used_nb(tets, n):  # noqa: ANN001, ANN202
    """Whether each of the ``n`` points is a vertex of some tet."""
    used = np.zeros(n, np.bool_)
    for t in range(tets.shape[0]):
        for j in range(4):
            used[tets[t, j]] = True
    return used


@numba.njit(cache=True, nogil=True)
def _multi_label_nb(tets, label, n):  # noqa: ANN001, ANN202
    """Whether the tets at each vertex carry more than one ``label`` (one per tet)."""
    first = np.full(n, -1, np.int64)
    multi = np.zeros(n, np.bool_)
    for t in range(tets.shape[0]):
        lab = label[t]
        for j in range(4):
            v = tets[t, j]
            if first[v] < 0:
                first[v] = lab
            elif first[v] != lab:
                multi[v] = True
    return multi


@numba.njit(cache=True, nogil=True)
def _tet_hashes_nb(rank, tets, region):  # noqa: ANN001, ANN202
    """One order-free 64-bit mixing hash per tet (sorted vertex ranks, then region)."""
    m = tets.shape[0]
    out = np.empty(m, np.uint64)
    r = np.empty(4, np.int64)
    for t in range(m):
        for j in range(4):
            r[j] = rank[tets[t, j]]
        for i, j in ((0, 1), (2, 3), (0, 2), (1, 3), (1, 2)):
            if r[i] > r[j]:
                r[i], r[j] = r[j], r[i]
        h = np.uint64(region[t]) * _C_MIX0
        for j in range(4):
            h = (h ^ np.uint64(r[j])) * _C_MIX1
            h ^= h >> np.uint64(31)
        out[t] = h
    return out


#: Histogram buckets of order statistics: the top ``63 - _HIST_SHIFT`` bits of the IEEE
#: pattern of a non-negative float (ordered like the values).
_HIST_SHIFT = 43


@numba.njit(cache=True, nogil=True)
def _hist_buckets_nb(hist, k0, k1):  # noqa: ANN001, ANN202
    """The buckets ``b0 <= b1`` of ``hist`` holding the ``k0``-th and ``k1``-th smallest
    values, the number of values below ``b0`` and the number in ``b0 ... b1``."""
    acc = 0
    base = 0
    b0 = -1
    b1 = -1
    for b in range(len(hist)):
        if b0 < 0 and acc + hist[b] > k0:
            b0 = b
            base = acc
        if acc + hist[b] > k1:
            b1 = b
            break
        acc += hist[b]
    return b0, b1, base, acc + hist[b1] - base


@numba.njit(cache=True, nogil=True)
def _order_stats_nb(x, k0, k1):  # noqa: ANN001, ANN202
    """The ``k0``-th and ``k1``-th smallest (0-based, ``k0 <= k1``) of non-negative finite
    floats: a histogram of the top bits of their IEEE patterns (ordered like the values),
    then a sort of the few values in the buckets between."""
    bits = x.view(np.int64)
    hist = np.zeros((np.int64(1) << (63 - _HIST_SHIFT)) + 1, np.int64)
    for v in bits:
        hist[v >> _HIST_SHIFT] += 1
    b0, b1, base, n_sel = _hist_buckets_nb(hist, k0, k1)
    sel = np.empty(n_sel, np.float64)
    j = 0
    for i in range(len(x)):
        b = bits[i] >> _HIST_SHIFT
        if b0 <= b <= b1:
            sel[j] = x[i]
            j += 1
    sel.sort()
    return sel[k0 - base], sel[k1 - base]


@numba.njit(cache=True, nogil=True)
def _point_segment_distance(px, py, ax, ay, bx, by):  # noqa: ANN001, ANN202
    """Distance of a point to a segment (the formula of GEOS's ``pointToSegment``)."""
    if ax == bx and ay == by:
        return math.sqrt((px - ax) ** 2 + (py - ay) ** 2)
    dx, dy = bx - ax, by - ay
    len2 = dx * dx + dy * dy
    r = ((px - ax) * dx + (py - ay) * dy) / len2
    if r <= 0.0:
        return math.sqrt((px - ax) ** 2 + (py - ay) ** 2)
    if r >= 1.0:
        return math.sqrt((px - bx) ** 2 + (py - by) ** 2)
    s = ((ay - py) * dx - (ax - px) * dy) / len2
    return abs(s) * math.sqrt(len2)


@numba.njit(cache=True, nogil=True)
def _nearest_segment_distance_nb(q, seg):  # noqa: ANN001, ANN202
    """Distance of each point ``q (k, 2)`` to the nearest segment ``seg (s, 2, 2)``, exact:
    the segments are binned in a uniform grid by their bounding boxes, and the rings of
    cells around each point are searched until the best distance is below the distance to
    every cell not yet searched."""
    ns = seg.shape[0]
    nq = q.shape[0]
    out = np.full(nq, np.inf)
    if ns == 0:
        return out
    x0 = min(seg[:, 0, 0].min(), seg[:, 1, 0].min())
    x1 = max(seg[:, 0, 0].max(), seg[:, 1, 0].max())
    y0 = min(seg[:, 0, 1].min(), seg[:, 1, 1].min())
    y1 = max(seg[:, 0, 1].max(), seg[:, 1, 1].max())
    ext = max(x1 - x0, y1 - y0)
    if not (ext > 0.0) or not math.isfinite(ext):
        ext = 1.0
    h = ext / max(1.0, math.sqrt(ns))
    while True:  # coarsen until the segments' boxes cover few cells
        nx = int((x1 - x0) / h) + 1
        ny = int((y1 - y0) / h) + 1
        tot = 0
        for i in range(ns):
            ia = int((min(seg[i, 0, 0], seg[i, 1, 0]) - x0) / h)
            ib = int((max(seg[i, 0, 0], seg[i, 1, 0]) - x0) / h)
            ja = int((min(seg[i, 0, 1], seg[i, 1, 1]) - y0) / h)
            jb = int((max(seg[i, 0, 1], seg[i, 1, 1]) - y0) / h)
            tot += (min(ib, nx - 1) - ia + 1) * (min(jb, ny - 1) - ja + 1)
        if tot <= 8 * ns + 64 and nx * ny <= 4 * ns + 64:
            break
        h *= 2.0
    start = np.zeros(nx * ny + 1, np.int64)
    for p in range(2):
        if p == 1:
            for c in range(nx * ny):
                start[c + 1] += start[c]
            fill = start[:-1].copy()
            items = np.empty(start[-1], np.int64)
        for i in range(ns):
            ia = int((min(seg[i, 0, 0], seg[i, 1, 0]) - x0) / h)
            ib = min(int((max(seg[i, 0, 0], seg[i, 1, 0]) - x0) / h), nx - 1)
            ja = int((min(seg[i, 0, 1], seg[i, 1, 1]) - y0) / h)
            jb = min(int((max(seg[i, 0, 1], seg[i, 1, 1]) - y0) / h), ny - 1)
            for ci in range(ia, ib + 1):
                for cj in range(ja, jb + 1):
                    c = ci * ny + cj
                    if p == 0:
                        start[c + 1] += 1
                    else:
                        items[fill[c]] = i
                        fill[c] += 1
    for k in range(nq):
        px, py = q[k, 0], q[k, 1]
        fx, fy = (px - x0) / h, (py - y0) / h
        cx = 0 if not fx > 0.0 else min(int(fx), nx - 1)
        cy = 0 if not fy > 0.0 else min(int(fy), ny - 1)
        best = np.inf
        r = 0
        while True:
            for ci in range(max(cx - r, 0), min(cx + r, nx - 1) + 1):
                edge_i = ci == cx - r or ci == cx + r
                cj = max(cy - r, 0)
                while cj <= min(cy + r, ny - 1):
                    if edge_i or cj == cy - r or cj == cy + r:
                        c = ci * ny + cj
                        for t in range(start[c], start[c + 1]):
                            i = items[t]
                            d = _point_segment_distance(px, py, seg[i, 0, 0], seg[i, 0, 1],
                                                        seg[i, 1, 0], seg[i, 1, 1])
                            if d < best:
                                best = d
                        cj += 1
                    else:
                        cj = cy + r  # skip the ring's inside
            # every segment not searched yet lies in a cell outside the searched block
            lb = np.inf
            if cx - r > 0:
                lb = min(lb, max(0.0, px - (x0 + (cx - r) * h)))
            if cx + r < nx - 1:
                lb = min(lb, max(0.0, x0 + (cx + r + 1) * h - px))
            if cy - r > 0:
                lb = min(lb, max(0.0, py - (y0 + (cy - r) * h)))
            if cy + r < ny - 1:
                lb = min(lb, max(0.0, y0 + (cy + r + 1) * h - py))
            if best <= lb or lb == np.inf:
                break
            r += 1
        out[k] = best
    return out


@numba.njit(cache=True, nogil=True)
def _differ_nb(sa, sb, label, shift):  # noqa: ANN001, ANN202
    """``label[sa >> shift] != label[sb >> shift]`` in one pass."""
    out = np.empty(len(sa), np.bool_)
    for i in range(len(sa)):
        out[i] = label[sa[i] >> shift] != label[sb[i] >> shift]
    return out


@numba.njit(cache=True, nogil=True)
def _edge_table_nb(tets, edges, cand, n, like):  # noqa: ANN001, ANN202
    """The distinct tet edges with both ends in ``cand``, in the order of their codes
    ``a n + b`` (``a < b``): ``start (n + 1)``, where the edges of smallest vertex ``a``
    begin; ``other``, their vertex ``b``; and ``eid``, the edge of each tet-edge slot
    ``6 t + e`` with both ends in ``cand``, in slot order (a counting sort on ``a``, then
    each run sorted)."""
    m = tets.shape[0]
    start = np.zeros(n + 1, np.int64)
    for t in range(m):
        for e in range(6):
            a, b = tets[t, edges[e, 0]], tets[t, edges[e, 1]]
            if cand[a] and cand[b]:
                start[min(a, b) + 1] += 1
    for v in range(n):
        start[v + 1] += start[v]
    k = start[n]
    pos = start[:-1].copy()
    bb = np.empty(k, like.dtype)      # vertex b of each slot, by a
    ii = np.empty(k, like.dtype)      # its rank among the slots
    j = 0
    for t in range(m):
        for e in range(6):
            a, b = tets[t, edges[e, 0]], tets[t, edges[e, 1]]
            if cand[a] and cand[b]:
                q = pos[min(a, b)]
                bb[q] = max(a, b)
                ii[q] = j
                pos[min(a, b)] = q + 1
                j += 1
    eid = np.empty(k, like.dtype)
    other = np.empty(k, like.dtype)
    big = 0
    for v in range(n):
        big = max(big, start[v + 1] - start[v])
    tb = np.empty(big, np.int64)
    ti = np.empty(big, like.dtype)
    perm = np.empty(big, np.int64)
    work = np.empty(big, np.int64)
    sh = _pack_shift(n, big)
    ne = 0
    for v in range(n):
        s, e = start[v], start[v + 1]
        for i in range(s, e):
            tb[i - s], ti[i - s] = bb[i], ii[i]
        _stable_order_nb(tb, e - s, perm, work, sh)
        for i in range(e - s):
            bb[s + i], ii[s + i] = tb[perm[i]], ti[perm[i]]
        start[v] = ne                 # start[v + 1] is read before it is overwritten
        for i in range(s, e):
            if i == s or bb[i] != bb[i - 1]:
                other[ne] = bb[i]
                ne += 1
            eid[ii[i]] = ne - 1
    start[n] = ne
    return start, other[:ne].copy(), eid


@numba.njit(cache=True, nogil=True)
def _face_edge_keys_nb(faces, fkey, rmul, start, other):  # noqa: ANN001, ANN202
    """Key ``edge * rmul + fkey[f]`` of each face edge ``(c, c + 1)`` of ``faces (F, 3)``,
    ``(3 F,)``; the edges from the table of :func:`_edge_table_nb` (-1 when absent)."""
    out = np.empty(3 * faces.shape[0], np.int64)
    for f in range(faces.shape[0]):
        for c in range(3):
            u, v = faces[f, c], faces[f, (c + 1) % 3]
            a, b = min(u, v), max(u, v)
            lo, hi = start[a], start[a + 1]
            while lo < hi:
                mid = (lo + hi) // 2
                if other[mid] < b:
                    lo = mid + 1
                else:
                    hi = mid
            out[3 * f + c] = (lo * rmul + fkey[f] if lo < start[a + 1] and other[lo] == b
                              else -1)
    return out


@numba.njit(cache=True, nogil=True)
def _umbrella_links_nb(faces, sk, nk):  # noqa: ANN001, ANN202
    """The face count of each edge key ``sk`` (``(nk,)``) and the links between the corner
    nodes ``3 f + c`` of the two faces at every key in exactly 2 faces: the corners at the
    same vertex are linked (face edge slot ``c`` joins corners ``c`` and ``c + 1``)."""
    count = np.zeros(nk, np.int64)
    for s in sk:
        count[s] += 1
    first = np.full(nk, -1, np.int64)
    la = np.empty(len(sk), np.int64)
    lb = np.empty(len(sk), np.int64)
    q = 0
    for s2 in range(len(sk)):
        key = sk[s2]
        if count[key] != 2:
            continue
        s1 = first[key]
        if s1 < 0:
            first[key] = s2
            continue
        f1, c1, f2, c2 = s1 // 3, s1 % 3, s2 // 3, s2 % 3
        d1, d2 = (c1 + 1) % 3, (c2 + 1) % 3
        same = faces[f2, c2] == faces[f1, c1]
        la[q], lb[q] = 3 * f1 + c1, 3 * f2 + (c2 if same else d2)
        la[q + 1], lb[q + 1] = 3 * f1 + d1, 3 * f2 + (d2 if same else c2)
        q += 2
    return count, la[:q], lb[:q]


@numba.njit(cache=True, nogil=True)
def _bad_keys_nb(cnt, nsurf, tot, full, one, tol, limit):  # noqa: ANN001, ANN202
    """Keys present (``cnt > 0``) that are neither interior (``nsurf == 0`` and angle sum
    ``tot`` within ``tol`` of ``full``) nor on the surface once (``nsurf == one`` and
    ``tot < full - tol``): their number, the first ``limit`` of them, and the number of
    present keys with ``nsurf`` neither 0 nor ``one`` (with ``one == 1``: above 1)."""
    n_bad, n_odd, nf = 0, 0, 0
    first = np.empty(limit, np.int64)
    lim = full - tol
    for k in range(len(cnt)):
        if cnt[k] == 0:
            continue
        c = nsurf[k]
        if not ((c == 0 and abs(tot[k] - full) <= tol) or (c == one and tot[k] < lim)):
            if nf < limit:
                first[nf] = k
                nf += 1
            n_bad += 1
        if c != 0 and (c > 1 if one == 1 else c != one):
            n_odd += 1
    return n_bad, first[:nf], n_odd


def _slot_dtype(n_slots: int) -> type:
    """int32 for slot ids (``4 t + f``) while they fit: half the memory of the face arrays
    of a large mesh."""
    return np.int32 if n_slots < 2**31 else np.int64


def _face_rows(tets: NDArray[np.int64], slots: NDArray[np.int64]) -> NDArray[np.int64]:
    """Vertex rows ``(k, 3)`` of face slots ``4 t + f`` (``TET_FACES`` orientation)."""
    slots = np.asarray(slots, np.int64)
    return tets[(slots // 4)[:, None], TET_FACES[slots % 4]]


# ----------------------------------------------------------------------------- keys
def _uniq(code: NDArray[np.int64]) -> tuple[NDArray, NDArray[np.int64], NDArray[np.int64],
                                            NDArray[np.int64], NDArray[np.int64]]:
    """Sort-based unique of a 1D array: ``(values, inverse, counts, order, starts)``.

    ``order`` sorts ``code`` (stable); group ``g`` is ``order[starts[g]:starts[g] + counts[g]]``.
    (NumPy's hash-based ``unique`` is much slower on large integer arrays.)
    """
    order = np.argsort(code)
    s = code[order]
    vals, inv, counts, starts = _groups_nb(s, order)
    return vals, inv, counts, order, starts


def _row_codes(rows: NDArray[np.int64], n: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Unique ids of integer rows (each in ``[0, n)``): returns (inverse, counts)."""
    k = rows.shape[1]
    if rows.shape[0] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if float(max(n, 1)) ** k < _CODE_LIMIT:
        code = rows[:, 0].astype(np.int64)
        for j in range(1, k):
            code = code * n + rows[:, j]
    else:  # too many points for one int64 code: compose pairwise codes
        inv01, _ = _row_codes(rows[:, :2], n)
        inv, cnt = _row_codes(np.c_[inv01, rows[:, 2:3]], max(n, len(rows)))
        return (inv, cnt) if k == 3 else _row_codes(np.c_[inv, rows[:, 3:]], max(n, len(rows)))
    _, inv, cnt, _, _ = _uniq(code)
    return inv, cnt


def _groups_per_key(key: NDArray[np.int64], label: NDArray[np.int64], n_keys: int
                    ) -> NDArray[np.int64]:
    """Number of distinct labels per key, ``(n_keys,)``."""
    if len(key) == 0:
        return np.zeros(n_keys, np.int64)
    nl = int(label.max()) + 1
    vals = _uniq(key.astype(np.int64) * nl + label)[0]
    return np.bincount(vals // nl, minlength=n_keys)


def _sort_rows(a: NDArray[np.int64]) -> NDArray[np.int64]:
    """Each row of a ``(k, 3)`` or ``(k, 4)`` integer array sorted (a min/max network; much
    faster than ``np.sort(axis=1)`` on short rows)."""
    cols = [a[:, j] for j in range(a.shape[1])]
    net = [(0, 1), (1, 2), (0, 1)] if len(cols) == 3 else [(0, 1), (2, 3), (0, 2), (1, 3), (1, 2)]
    for i, j in net:
        lo, hi = np.minimum(cols[i], cols[j]), np.maximum(cols[i], cols[j])
        cols[i], cols[j] = lo, hi
    return np.stack(cols, axis=1)


# ----------------------------------------------------------------------------- exact sign
def _exact_orient(p: NDArray[np.float64]) -> int:
    """Exact sign of ``det([p1-p0, p2-p0, p3-p0])`` for one tet ``(4, 3)`` (floats are exact
    rationals)."""
    q = [[Fraction(float(v)) for v in row] for row in p]
    a = [q[1][i] - q[0][i] for i in range(3)]
    b = [q[2][i] - q[0][i] for i in range(3)]
    c = [q[3][i] - q[0][i] for i in range(3)]
    d = (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
         + a[2] * (b[0] * c[1] - b[1] * c[0]))
    return (d > 0) - (d < 0)


# Local edges meeting at each local vertex (Girard: solid angle = Σ dihedral − π).
_VERTEX_EDGES = np.array([[0, 1, 2], [0, 3, 4], [1, 3, 5], [2, 4, 5]], dtype=np.int64)


@numba.njit(cache=True, nogil=True)
def _tet_frame_nb(pts, tets, t, n):  # noqa: ANN001, ANN202
    """Tet ``t``: its float orientation det and Shewchuk's permanent; ``n`` (4, 3) gets the
    unit outward normals of the faces opposite its vertices."""
    a, b, c, d = tets[t, 0], tets[t, 1], tets[t, 2], tets[t, 3]
    e1x, e1y, e1z = pts[b, 0] - pts[a, 0], pts[b, 1] - pts[a, 1], pts[b, 2] - pts[a, 2]
    e2x, e2y, e2z = pts[c, 0] - pts[a, 0], pts[c, 1] - pts[a, 1], pts[c, 2] - pts[a, 2]
    e3x, e3y, e3z = pts[d, 0] - pts[a, 0], pts[d, 1] - pts[a, 1], pts[d, 2] - pts[a, 2]
    # outward normals of the faces opposite vertices 1, 2, 3 (and 0 = minus their sum)
    n[1, 0] = e3y * e2z - e3z * e2y
    n[1, 1] = e3z * e2x - e3x * e2z
    n[1, 2] = e3x * e2y - e3y * e2x
    n[2, 0] = e1y * e3z - e1z * e3y
    n[2, 1] = e1z * e3x - e1x * e3z
    n[2, 2] = e1x * e3y - e1y * e3x
    n[3, 0] = e2y * e1z - e2z * e1y
    n[3, 1] = e2z * e1x - e2x * e1z
    n[3, 2] = e2x * e1y - e2y * e1x
    for j in range(3):
        n[0, j] = -(n[1, j] + n[2, j] + n[3, j])
    det = -(e1x * n[1, 0] + e1y * n[1, 1] + e1z * n[1, 2])
    perm = (abs(e1x) * (abs(e2y) * abs(e3z) + abs(e2z) * abs(e3y))
            + abs(e1y) * (abs(e2z) * abs(e3x) + abs(e2x) * abs(e3z))
            + abs(e1z) * (abs(e2x) * abs(e3y) + abs(e2y) * abs(e3x)))
    for f in range(4):
        ln = np.sqrt(n[f, 0] ** 2 + n[f, 1] ** 2 + n[f, 2] ** 2)
        if ln > 0:
            n[f, 0] /= ln
            n[f, 1] /= ln
            n[f, 2] /= ln
    return det, perm


@numba.njit(cache=True, nogil=True)
def _cos_dihedral_nb(n, ef, k):  # noqa: ANN001, ANN202
    """Cosine of the dihedral angle at local edge ``k`` from the unit normals ``n``."""
    fa, fb = ef[k, 0], ef[k, 1]
    cs = -(n[fa, 0] * n[fb, 0] + n[fa, 1] * n[fb, 1] + n[fa, 2] * n[fb, 2])
    return min(1.0, max(-1.0, cs))


@numba.njit(cache=True, nogil=True)
def _add_nb(tot, cnt, rtot, rcnt, key, x, rk, r):  # noqa: ANN001, ANN202, PLR0913
    """Add ``x`` to the sum and count of ``key`` and, with regions (``rk`` > 0), of
    ``(key, r)``."""
    tot[key] += x
    cnt[key] += 1
    if rk:
        key = key * rk + r
        rtot[key] += x
        rcnt[key] += 1


@numba.njit(cache=True, nogil=True)
def _geometry_kernel_nb(pts, tets, ef, ve, region, rmul, cbound,  # noqa: ANN001, ANN202
                        edges, cand, eid, n_edges, med_lo, med_hi, cap):  # noqa: ANN001
    """Per tet: float orientation det; the tets whose det is within ``cbound`` times
    Shewchuk's permanent of 0 (sign uncertain); the min and max of all dihedral angles and
    the number that are not numbers; how many angles lie below ``med_lo``, equal
    ``med_lo``, equal ``med_hi``, and (at most ``cap`` of) those strictly between (for the
    median); the sums and counts of the dihedral angles at the tet edges whose ends are
    both ``cand`` per edge ``eid`` (one per such slot ``6 t + e``, in slot order) and, when
    ``rmul > 1``, per key ``edge * rmul + region``; and those of the 4 solid angles per
    vertex and per key ``vertex * rmul + region``. One fused loop, no (m, 6) array."""
    m = tets.shape[0]
    det = np.empty(m)
    unsure = np.empty(16, np.int64)
    n_unsure = 0
    lo, hi, n_odd = np.inf, -np.inf, 0
    n_below, n_eq_lo, n_eq_hi, n_mid = 0, 0, 0, 0
    mid = np.empty(cap)
    nv = len(pts)
    rk = rmul if rmul > 1 else 0
    tot = np.zeros(nv)
    cnt = np.zeros(nv, np.int64)
    rtot = np.zeros(nv * rk)
    rcnt = np.zeros(nv * rk, np.int64)
    etot = np.zeros(n_edges)
    ecnt = np.zeros(n_edges, np.int64)
    retot = np.zeros(n_edges * rk)
    recnt = np.zeros(n_edges * rk, np.int64)
    n = np.empty((4, 3))
    dih = np.empty(6)
    j = 0
    for t in range(m):
        d, perm = _tet_frame_nb(pts, tets, t, n)
        det[t] = d
        if abs(d) <= cbound * perm:
            if n_unsure == len(unsure):
                unsure = np.concatenate((unsure, np.empty(len(unsure), np.int64)))
            unsure[n_unsure] = t
            n_unsure += 1
        for k in range(6):
            x = np.arccos(_cos_dihedral_nb(n, ef, k))
            dih[k] = x
            if x >= 0.0:
                lo = min(lo, x)
                hi = max(hi, x)
                if x < med_lo:
                    n_below += 1
                elif x == med_lo:
                    n_eq_lo += 1
                elif x == med_hi:
                    n_eq_hi += 1
                elif x < med_hi:
                    if n_mid < cap:
                        mid[n_mid] = x
                    n_mid += 1
            else:  # NaN
                n_odd += 1
            if cand[tets[t, edges[k, 0]]] and cand[tets[t, edges[k, 1]]]:
                _add_nb(etot, ecnt, retot, recnt, eid[j], x, rk, region[t])
                j += 1
        for v in range(4):
            sv = dih[ve[v, 0]] + dih[ve[v, 1]] + dih[ve[v, 2]] - np.pi
            _add_nb(tot, cnt, rtot, rcnt, tets[t, v], sv, rk, region[t])
    med = (n_below, n_eq_lo, n_eq_hi, n_mid, mid[:min(n_mid, cap)].copy())
    return (det, unsure[:n_unsure].copy(), lo, hi, n_odd, med, tot, cnt, rtot, rcnt,
            etot, ecnt, retot, recnt)


@numba.njit(cache=True, nogil=True)
def _dihedral_sample_nb(pts, tets, ef, stride):  # noqa: ANN001, ANN202
    """The dihedral angles of every ``stride``-th tet, as :func:`_geometry_kernel_nb`
    computes them."""
    out = np.empty(6 * ((tets.shape[0] + stride - 1) // stride))
    n = np.empty((4, 3))
    j = 0
    for t in range(0, tets.shape[0], stride):
        _tet_frame_nb(pts, tets, t, n)
        for k in range(6):
            out[j] = np.arccos(_cos_dihedral_nb(n, ef, k))
            j += 1
    return out


@numba.njit(cache=True, nogil=True)
def _dihedrals_nb(pts, tets, ef):  # noqa: ANN001, ANN202
    """All dihedral angles ``(m, 6)``, as :func:`_geometry_kernel_nb` computes them."""
    out = np.empty((tets.shape[0], 6))
    n = np.empty((4, 3))
    for t in range(tets.shape[0]):
        _tet_frame_nb(pts, tets, t, n)
        for k in range(6):
            out[t, k] = np.arccos(_cos_dihedral_nb(n, ef, k))
    return out


#: Tets sampled (evenly spaced) to bracket the median dihedral angle before the main pass.
_MEDIAN_SAMPLE = 16384
#: Half-width, in rank fraction, of that bracket.
_MEDIAN_BAND = 0.02


def _tet_geometry(pts: NDArray[np.float64], tets: NDArray[np.int64],  # noqa: ANN201
                  region: NDArray[np.int64] | None = None,
                  table: tuple[NDArray[np.bool_], NDArray[np.integer], int] | None = None,
                  max_exact: int = 20000):
    """Tets of non-positive orientation (exact sign where the float sign is uncertain),
    volume, dihedral angle figures, the dihedral angles (radians) summed per edge of
    ``table`` and the solid angles (steradians) of the tets' corners summed per vertex;
    with ``region`` of several ids, also per edge and region and per vertex and region.

    ``table`` is ``(cand, eid, n_edges)``: the tet edges with both ends ``cand`` are
    summed per edge ``eid`` (one per such tet-edge slot ``6 t + e``, in slot order, see
    :func:`_edge_table`); default no edges.

    Returns
    -------
    bad : (k,) int
        Indices of the tets whose orientation sign is not positive.
    volume : (m,) float
    dihedral : dict
        Min, median and max dihedral angle in degrees (:func:`_dihedral_stats` of all).
    esums, vsums : list of (sum, count) pairs
        Per edge ``(n_edges,)`` / per vertex ``(n,)``; with several regions also per key
        ``edge * (max region + 1) + region`` / ``vertex * (max region + 1) + region``.
    """
    pts = np.ascontiguousarray(pts, np.float64)
    tets = np.ascontiguousarray(tets, np.int64)
    multi = region is not None and len(region) and int((np.bincount(region) > 0).sum()) > 1
    rmul = int(region.max()) + 1 if multi else 1
    if table is None:
        table = (np.zeros(len(pts), bool), np.zeros(0, np.int64), 0)
    cand, eid, n_edges = table
    m, k = len(tets), 6 * len(tets)
    # bracket the median from a sample: the main pass keeps only the angles between
    sample = _dihedral_sample_nb(pts, tets, _EDGE_FACES, max(1, m // _MEDIAN_SAMPLE))
    sample = np.sort(sample[sample >= 0.0])
    med_lo = med_hi = np.inf
    cap = 0
    if len(sample):
        ns = len(sample)
        med_lo = float(sample[max(int((0.5 - _MEDIAN_BAND) * ns), 0)])
        med_hi = float(sample[min(math.ceil((0.5 + _MEDIAN_BAND) * ns), ns - 1)])
        inside = int(np.count_nonzero((sample > med_lo) & (sample < med_hi)))
        cap = 2 * (inside * k) // ns + 1024
    # Shewchuk's orient3d error bound (A), with a safety factor for the differences.
    eps = np.finfo(float).eps
    (det, unsure, lo, hi, n_odd, med, tot, cnt, rtot, rcnt, etot, ecnt, retot,
     recnt) = _geometry_kernel_nb(
        pts, tets, _EDGE_FACES, _VERTEX_EDGES,
        np.ascontiguousarray(region if multi else np.zeros(len(tets), np.int64), np.int64),
        rmul, float(8.0 * (7.0 + 56.0 * eps) * eps), TET_EDGES, cand, eid, int(n_edges),
        med_lo, med_hi, int(cap))
    vsums = [(tot, cnt)] + ([(rtot, rcnt)] if multi else [])
    esums = [(etot, ecnt)] + ([(retot, recnt)] if multi else [])
    bad = ~(det > 0)       # a NaN det counts as non-positive
    for i in unsure[:max_exact]:
        bad[i] = _exact_orient(pts[tets[i]]) <= 0
    det /= 6.0
    return np.flatnonzero(bad), det, _dihedral_figures(pts, tets, lo, hi, n_odd, med,
                                                       med_lo, med_hi), esums, vsums


def _dihedral_figures(pts, tets, lo, hi, n_odd, med, med_lo, med_hi):  # noqa: ANN001, ANN202
    """:func:`_dihedral_stats` of all dihedral angles of the mesh from the counts of
    :func:`_geometry_kernel_nb` around the bracket ``[med_lo, med_hi]`` and the angles
    strictly inside it; all angles ``(m, 6)`` only when the bracket missed the median or
    an angle is NaN."""
    k = 6 * len(tets)
    n_below, n_eq_lo, n_eq_hi, n_mid, mid = med
    if k == 0 or n_odd or n_mid > len(mid):
        return _dihedral_stats(_dihedrals_nb(pts, tets, _EDGE_FACES))
    mid.sort()
    runs = [(n_eq_lo, med_lo), (n_mid, None), (n_eq_hi if med_hi != med_lo else 0, med_hi)]

    def rank(r: int) -> float | None:
        r -= n_below
        if r < 0:
            return None
        for size, value in runs:
            if r < size:
                return float(mid[r]) if value is None else value
            r -= size
        return None

    k0, k1 = (k // 2 - 1 if k % 2 == 0 else k // 2), k // 2
    a, b = rank(k0), rank(k1)
    if a is None or b is None:
        return _dihedral_stats(_dihedrals_nb(pts, tets, _EDGE_FACES))
    return _dihedral_degrees(lo, hi, a, b, k % 2 == 0)


def _dihedral_degrees(lo: float, hi: float, a: float, b: float, even: bool
                      ) -> dict[str, float | None]:
    """The figures of :func:`_dihedral_stats` from the min, the max and the two middle
    values (radians)."""
    med = np.degrees(np.array([a, b]))
    med = float(med.mean()) if even else float(med[1])
    return {"min_dihedral_deg": float(np.degrees(lo)), "median_dihedral_deg": med,
            "max_dihedral_deg": float(np.degrees(hi))}


def _dihedral_stats(dih: NDArray[np.float64]) -> dict[str, float | None]:
    """Min, median and max dihedral angle in degrees (``np.median`` of ``np.degrees``,
    without the (m, 6) degree array or the partition copy: ``np.degrees`` is monotone)."""
    x = np.ascontiguousarray(dih, np.float64).ravel()
    if len(x) == 0:
        return {"min_dihedral_deg": None, "median_dihedral_deg": None, "max_dihedral_deg": None}
    lo, hi = float(x.min()), float(x.max())
    k = len(x) // 2
    if lo >= 0.0 and math.isfinite(hi):
        a, b = _order_stats_nb(x, k - 1 if len(x) % 2 == 0 else k, k)
        return _dihedral_degrees(lo, hi, a, b, len(x) % 2 == 0)
    # NaN or negative angles (degenerate input): the plain way
    return {"min_dihedral_deg": float(np.degrees(lo)),
            "median_dihedral_deg": float(np.median(np.degrees(x))),
            "max_dihedral_deg": float(np.degrees(hi))}


# ----------------------------------------------------------------------------- fingerprint
def mesh_fingerprint(mesh: TetMesh) -> str:
    """SHA-256 of the mesh in canonical order (points sorted, tets as sorted rows, regions).

    Two meshes with the same points, tets and regions, numbered differently, have the same
    fingerprint.
    """
    pts = np.ascontiguousarray(mesh.points, np.float64)
    order = np.lexsort(pts.T[::-1])
    rank = np.empty(len(pts), np.int64)
    rank[order] = np.arange(len(pts))
    # One 64-bit mixing hash per tet (with its region); the sorted hashes are order-free.
    hsh = _tet_hashes_nb(rank, np.ascontiguousarray(mesh.tets, np.int64),
                         np.ascontiguousarray(mesh.region, np.int64))
    h = hashlib.sha256()
    h.update(pts[order].tobytes())
    h.update(np.sort(hsh).tobytes())
    return h.hexdigest()


# ----------------------------------------------------------------------------- sections
def _point_slice(z: NDArray[np.float64], zs: NDArray[np.float64], atol: float) -> NDArray[np.int64]:
    """Index of the slice plane each point lies on (within atol), else -1."""
    if len(zs) == 0:
        return np.full(len(z), -1, np.int64)
    pos = np.clip(np.searchsorted(zs, z), 1, max(len(zs) - 1, 1)) if len(zs) > 1 else \
        np.zeros(len(z), np.int64)
    if len(zs) > 1:
        lo, hi = pos - 1, pos
        near = np.where(np.abs(z - zs[lo]) <= np.abs(z - zs[hi]), lo, hi)
    else:
        near = pos
    return np.where(np.abs(z - zs[near]) <= atol, near, -1).astype(np.int64)


def _straddled(pts: NDArray[np.float64], tets: NDArray[np.int64], zs: NDArray[np.float64],
               atol: float) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The (tet, slice) pairs where the slice plane passes strictly through the tet."""
    return _straddled_nb(np.ascontiguousarray(pts[:, 2], np.float64),
                         np.ascontiguousarray(tets, np.int64),
                         np.ascontiguousarray(zs, np.float64), float(atol))


def _crossing_triangles(pts: NDArray[np.float64], tets: NDArray[np.int64],
                        tet_ids: NDArray[np.int64], slice_ids: NDArray[np.int64],
                        zs: NDArray[np.float64], atol: float
                        ) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
    """Triangulated plane sections of tets crossing slice planes.

    Returns ``(tri (k, 3, 2) xy, tet (k,), slice (k,))``. Each edge crossing is computed
    from its endpoints in global-id order, so neighbouring tets get identical points.
    """
    if len(tet_ids) == 0:
        return np.zeros((0, 3, 2)), np.zeros(0, np.int64), np.zeros(0, np.int64)
    t = tets[tet_ids]                      # (q, 4)
    zk = zs[slice_ids][:, None]
    p = pts[t]                             # (q, 4, 3)
    d = p[:, :, 2] - zk                    # (q, 4)
    on = np.abs(d) <= atol
    below, above = (d < -atol), (d > atol)
    ea, eb = t[:, TET_EDGES[:, 0]], t[:, TET_EDGES[:, 1]]
    swap = ea > eb
    la = np.where(swap, TET_EDGES[:, 1], TET_EDGES[:, 0])
    lb = np.where(swap, TET_EDGES[:, 0], TET_EDGES[:, 1])
    rows = np.arange(len(t))[:, None]
    pa, pb = p[rows, la], p[rows, lb]      # (q, 6, 3), a = smaller global id
    cross = (below[rows, la] & above[rows, lb]) | (above[rows, la] & below[rows, lb])
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (zk - pa[:, :, 2]) / (pb[:, :, 2] - pa[:, :, 2])
        xe = pa[:, :, :2] + s[:, :, None] * (pb[:, :, :2] - pa[:, :, :2])
    valid = np.concatenate([on, cross], axis=1)                # (q, 10)
    cand = np.where(valid[:, :, None], np.concatenate([p[:, :, :2], xe], axis=1), 0.0)
    nval = valid.sum(axis=1)
    ok = (nval == 3) | (nval == 4)
    cand, valid, nval = cand[ok], valid[ok], nval[ok]
    tet_ids, slice_ids = tet_ids[ok], slice_ids[ok]
    w = valid.astype(float)
    centre = (cand * w[:, :, None]).sum(axis=1) / nval[:, None]
    ang = np.arctan2(cand[:, :, 1] - centre[:, None, 1], cand[:, :, 0] - centre[:, None, 0])
    ang = np.where(valid, ang, np.inf)
    order = np.argsort(ang, axis=1)[:, :4]
    poly = np.take_along_axis(cand, order[:, :, None], axis=1)  # (q, 4, 2), 4th junk if nval 3
    tri1 = poly[:, [0, 1, 2]]
    quad = nval == 4
    tri2 = poly[quad][:, [0, 2, 3]]
    tri = np.concatenate([tri1, tri2])
    return (tri, np.r_[tet_ids, tet_ids[quad]], np.r_[slice_ids, slice_ids[quad]])


def _tri_areas(tri: NDArray[np.float64]) -> NDArray[np.float64]:
    a, b = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    return 0.5 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])


def _union(tri: NDArray[np.float64]) -> shapely.Geometry:
    """Union of non-overlapping triangles (coverage union, checked; general union else)."""
    if len(tri) == 0:
        return shapely.Polygon()
    area = np.abs(_tri_areas(tri))
    keep = area > 0
    tri, area = tri[keep], area[keep]
    if len(tri) == 0:
        return shapely.Polygon()
    polys = shapely.polygons(tri)
    try:
        u = shapely.coverage_union_all(polys)
        if shapely.is_valid(u) and abs(u.area - area.sum()) <= 1e-12 * max(area.sum(), 1e-300):
            return u
    except shapely.errors.GEOSException:
        pass
    return shapely.union_all(polys)


def slice_sections(mesh: TetMesh, stack: ContourStack, *, atol: float | None = None,
                   offset: Sequence[float] | None = None) -> list[dict[int, shapely.Geometry]]:
    """The section of the mesh at each slice height, per region.

    Parameters
    ----------
    mesh : TetMesh
    stack : ContourStack
        Only its slice heights are used.
    atol : float, optional
        A point within ``atol`` of a plane lies on it. Default: ``1e-9 ×`` the stack size.
    offset : (2,) float, optional
        Subtracted from x, y before building polygons (default none).

    Returns
    -------
    list of dict of int to shapely geometry
        ``sections[k][region]`` is the union of the region's faces lying in plane ``k``
        and of the plane sections of its tets crossing plane ``k``.
    """
    atol = _default_atol(stack, mesh) if atol is None else float(atol)
    pts = np.array(mesh.points, float)
    if offset is not None:
        pts[:, :2] -= np.asarray(offset, float)
    tri, reg, sl = _section_triangles(pts, mesh.tets, mesh.region, stack.z, atol)[:3]
    out: list[dict[int, shapely.Geometry]] = [{} for _ in range(stack.n_slices)]
    key = sl * (int(mesh.region.max(initial=0)) + 1) + reg
    order = np.argsort(key, kind="stable")
    ks, _, _, _, starts = _uniq(key[order])
    ends = np.r_[starts[1:], len(order)]
    nr = int(mesh.region.max(initial=0)) + 1
    for k, a, b in zip(ks, starts, ends):
        out[int(k // nr)][int(k % nr)] = _union(tri[order[a:b]])
    return out


def _section_triangles(pts, tets, region, zs, atol):  # noqa: ANN001, ANN202
    """All section triangles: (tri xy, region, slice, in-plane face rows, face slots
    claimed by two regions, the tets a slice plane passes through)."""
    tets = np.ascontiguousarray(tets, np.int64)
    ps = _point_slice(pts[:, 2], zs, atol)
    # In-plane faces (all 3 vertices on the same plane), once per (face, region).
    slots = _plane_face_slots_nb(tets, TET_FACES, ps)
    fv = _face_rows(tets, slots)
    fk = _sort_rows(fv)
    reg_s = region[slots // 4].astype(np.int64)
    if len(slots):
        finv0, _ = _row_codes(fk, len(pts))
        _, _, _, o, st = _uniq(finv0 * (int(reg_s.max()) + 1) + reg_s)
        first = o[st]
        slots, reg_s = slots[first], reg_s[first]
        fk = fk[first]
        # Faces claimed by two regions: same face key, different region.
        finv, fcnt = _row_codes(fk, len(pts))
        dup = slots[fcnt[finv] > 1]
    else:
        dup = slots
    fv = _face_rows(tets, slots)
    tri_in = pts[fv][:, :, :2]
    sl_in = ps[fv[:, 0]]
    # Tets crossing planes.
    tid, sid = _straddled(pts, tets, zs, atol)
    tri_x, tet_x, sl_x = _crossing_triangles(pts, tets, tid, sid, zs, atol)
    tri = np.concatenate([tri_in, tri_x]) if len(tri_x) else tri_in
    reg = np.r_[reg_s, region[tet_x].astype(np.int64)]
    sl = np.r_[sl_in, sl_x].astype(np.int64)
    return tri, reg, sl, fv, dup, np.unique(tid)


def _odd_edges(faces: NDArray[np.int64], pts: NDArray[np.float64]) -> NDArray[np.float64]:
    """Segments ``(k, 2, 2)`` of the edges used an odd number of times by ``faces``."""
    n = len(pts)
    vals, _, cnt, _, _ = _uniq(_edge_codes(faces, n).ravel())
    odd = vals[cnt % 2 == 1]
    return np.stack([pts[odd // n, :2], pts[odd % n, :2]], axis=1)


def _default_atol(stack: ContourStack | None, mesh: TetMesh | None = None) -> float:
    if stack is None:
        b = (np.r_[mesh.points.min(axis=0), mesh.points.max(axis=0)]
             if mesh is not None and mesh.n_points else np.zeros(6))
    else:
        b = stack.bounds
    size = float(max(b[3] - b[0], b[4] - b[1], b[5] - b[2], 0.0))
    mag = float(np.abs(b).max())
    if mesh is not None and mesh.n_points:
        mag = max(mag, float(np.abs(mesh.points).max()))
    return max(1e-9 * size, 64 * np.finfo(float).eps * mag)


def _segments(geom: shapely.Geometry) -> NDArray[np.float64]:
    """Boundary segments ``(k, 2, 2)`` of a (multi)polygon."""
    if geom is None or geom.is_empty:
        return np.zeros((0, 2, 2))
    polys = shapely.get_parts(geom)
    polys = polys[shapely.get_type_id(polys) == 3]
    if len(polys) == 0:
        return np.zeros((0, 2, 2))
    rings = [shapely.get_exterior_ring(polys)]
    nint = shapely.get_num_interior_rings(polys)
    for j in range(int(nint.max(initial=0))):
        rings.append(shapely.get_interior_ring(polys[nint > j], j))
    rings = np.concatenate(rings)
    coords, idx = shapely.get_coordinates(rings, return_index=True)
    same = idx[1:] == idx[:-1]
    return np.stack([coords[:-1][same], coords[1:][same]], axis=1)


def _dist_points_to_segments(q: NDArray[np.float64], seg: NDArray[np.float64]
                             ) -> NDArray[np.float64]:
    """Distance of each point to the nearest segment."""
    if len(q) == 0:
        return np.zeros(0)
    if len(seg) == 0:
        return np.full(len(q), np.inf)
    return _nearest_segment_distance_nb(np.ascontiguousarray(q, np.float64),
                                        np.ascontiguousarray(seg, np.float64))


def _hausdorff(seg_a: NDArray[np.float64], seg_b: NDArray[np.float64]) -> tuple[float, NDArray]:
    """Symmetric Hausdorff-type distance of two segment sets (vertices and midpoints of each
    against the segments of the other); also the worst point of ``a``."""
    if len(seg_a) == 0 and len(seg_b) == 0:
        return 0.0, np.zeros(2)
    if len(seg_a) == 0 or len(seg_b) == 0:
        pt = seg_a[0, 0] if len(seg_a) else seg_b[0, 0]
        return math.inf, pt
    qa = np.concatenate([seg_a[:, 0], 0.5 * (seg_a[:, 0] + seg_a[:, 1])])
    qb = np.concatenate([seg_b[:, 0], 0.5 * (seg_b[:, 0] + seg_b[:, 1])])
    da = _dist_points_to_segments(qa, seg_b)
    db = _dist_points_to_segments(qb, seg_a)
    ia, ib = int(np.argmax(da)), int(np.argmax(db))
    if da[ia] >= db[ib]:
        return float(da[ia]), qa[ia]
    return float(db[ib]), qb[ib]


# ----------------------------------------------------------------------------- verify
def verify(
    mesh: TetMesh,
    stack: ContourStack | None,
    *,
    expected_components: int | None = None,
    expected_genus: int | Sequence[int] | None = None,
    atol: float | None = None,
    plane_atol: float | None = None,
    rtol: float = 1e-9,
    volume_band: float = 0.3,
    allow_terraces: bool = False,
) -> VerificationReport:
    """Check properties P1–P12 of a tet mesh against the contour stack it represents.

    Works for any tet mesh, also one whose tets straddle the slice planes (sections are
    computed by intersecting the tets with each plane).

    Parameters
    ----------
    mesh : TetMesh
        Region ids must be the stack's region ids (``stack.labels[i]`` is id ``i + 1``);
        if the mesh has a single region and the stack several, sections are compared with
        the union of all labels.
    stack : ContourStack or None
        The input the mesh represents. ``None`` checks the mesh alone: P3, P4, P10, P11
        and P12 (which need the slices) are left out of the report.
    expected_components : int, optional
        Number of solid (face-connected) components expected (P8).
    expected_genus : int or sequence of int, optional
        Total genus (int) or the sorted genus of each component (P8).
    atol : float, optional
        Distance below which a section boundary is on the input contours (P4).
        Default: ``1e-9 ×`` the stack size (and no less than 64 ulp of the coordinates).
    plane_atol : float, optional
        Distance below which a point lies on a slice plane (P3, P4, P11, P12); same
        default as ``atol``. Raise it for meshes read from files with rounded coordinates.
    rtol : float, default: 1e-9
        Relative tolerance of section areas (P3), material overlaps (P12) and the
        surface-volume identity (P7).
    volume_band : float, default: 0.3
        Allowed relative deviation from the trapezoid volume (P10).
    allow_terraces : bool, default: False
        Do not fail P4 for terraces (they are still reported).

    Returns
    -------
    VerificationReport

    Raises
    ------
    InvalidMeshError
        If a tet index is out of range (nothing can be checked then).

    Examples
    --------
    >>> from slicefem.cases import CASES                               # doctest: +SKIP
    >>> from slicefem.meshing import reconstruct                        # doctest: +SKIP
    >>> stack = CASES["cylinder"].build()                               # doctest: +SKIP
    >>> rep = verify(reconstruct(stack, verify=False).mesh, stack)      # doctest: +SKIP
    >>> rep.passed                                                      # doctest: +SKIP
    True
    """
    t0 = time.perf_counter()
    tets = np.asarray(mesh.tets, np.int64)
    n, m = mesh.n_points, len(tets)
    if m and (tets.min() < 0 or tets.max() >= n):
        raise InvalidMeshError(f"tet indices must lie in [0, {n}); got [{tets.min()}, "
                               f"{tets.max()}]")
    if stack is None:
        atol0 = _default_atol(None, mesh)
        b = np.r_[mesh.points.min(axis=0), mesh.points.max(axis=0)] if n else np.zeros(6)
        region = np.asarray(mesh.region, np.int64)
    else:
        atol0 = _default_atol(stack, mesh)
        b = stack.bounds
        region = _stack_regions(mesh, stack)
    atol = atol0 if atol is None else float(atol)
    patol = atol0 if plane_atol is None else float(plane_atol)
    # Work in coordinates centred on the stack: better conditioned far from the origin.
    centre = np.array([(b[0] + b[3]) / 2, (b[1] + b[4]) / 2, 0.0])
    pts = np.array(mesh.points, float) - centre
    props: dict[str, PropertyResult] = {}
    times: dict[str, float] = {}

    # ---- faces first (their sort is the largest temporary; the per-tet angles come after)
    t1 = time.perf_counter()
    # faces: the slots sorted by (smallest vertex, other two); runs of equal keys
    sa, sb, same_side, bslots, oslots, opar, ostart, ocount, nf = _face_table_nb(
        tets, TET_FACES, max(n, 1), np.empty(0, _slot_dtype(4 * m)), FACE_CHUNK)
    # duplicate tets: face neighbours on the same side with the same vertices (pairs in
    # groups of 3 or more faces too: consecutive slots of each group)
    pa_, pb_ = sa[same_side], sb[same_side]
    if len(ostart):
        ga = np.concatenate([s + np.arange(c - 1) for s, c in zip(ostart[:100000],
                                                                 ocount[:100000])])
        ss = opar[ga] == opar[ga + 1]
        pa_, pb_ = np.r_[pa_, oslots[ga][ss]], np.r_[pb_, oslots[ga + 1][ss]]
    del opar
    pa_, pb_ = pa_ // 4, pb_ // 4
    same_t = (_sort_rows(tets[pa_]) == _sort_rows(tets[pb_])).all(axis=1)
    dup_t = np.unique(np.r_[pa_[same_t], pb_[same_t]])

    bslots = np.sort(bslots)
    bfaces = _face_rows(tets, bslots)
    bowner = bslots // 4
    # duplicate coordinates
    used = np.flatnonzero(_used_nb(tets, n))
    pu = pts[used]
    po = np.lexsort(pu.T[::-1])
    same_pt = (pu[po][1:] == pu[po][:-1]).all(axis=1)
    n_dup_pts = int(same_pt.sum())
    dup_pt_where = _where(pu[po][1:][same_pt] + centre) if n_dup_pts else []
    del used, pu, po, same_pt
    fig = {"n_faces": nf, "n_internal_faces": len(sa), "n_surface_faces": len(bslots),
           "n_faces_in_3_or_more_tets": len(ostart), "n_same_side_neighbours": int(same_side.sum()),
           "n_duplicate_points": n_dup_pts}
    ok = len(ostart) == 0 and not same_side.any() and n_dup_pts == 0
    where = _where(np.r_[pts[_face_rows(tets, oslots[ostart[:_MAX_WHERE]])].mean(axis=1),
                         pts[_face_rows(tets, sa[same_side][:_MAX_WHERE])].mean(axis=1)]
                   + centre) + dup_pt_where
    del oslots
    msg = ("every face in 1 or 2 tets" if ok else
           f"{len(ostart)} faces in ≥3 tets, {int(same_side.sum())} face neighbours on the same "
           f"side, {n_dup_pts} repeated point coordinates")
    p2 = PropertyResult("P2 conformity", ok, fig, msg, where[:_MAX_WHERE])
    t_faces = time.perf_counter() - t1

    # ---- P1: valid tets
    t1 = time.perf_counter()
    # solid angles summed per vertex (and per vertex and region): all P6 needs of them
    multi = int((np.bincount(region) > 0).sum()) > 1
    # the tet edges that can be on a (region) surface: their dihedral angles are all P5
    # needs of them
    edges = _surface_edge_candidates(tets, region, sa, sb, bfaces, n, multi)
    if m:
        bad, vol, dih_fig, esums, vsums = _tet_geometry(
            pts, tets, region, (edges["cand"], edges.pop("eid"), len(edges["other"])))
    else:
        bad, vol, dih_fig = np.zeros(0, np.int64), np.zeros(0), _dihedral_stats(np.zeros(0))
        esums = [(np.zeros(len(edges["other"])), np.zeros(len(edges["other"]), np.int64))]
        vsums = [(np.zeros(n), np.zeros(n, np.int64))]
    fig = {"n_tets": m, "n_non_positive": len(bad), "n_duplicate_tets": len(dup_t),
           "min_volume": float(vol.min()) if m else None, **dih_fig}
    ok = m > 0 and len(bad) == 0 and len(dup_t) == 0
    if m == 0:
        msg = "the mesh has no tets"
    elif ok:
        msg = (f"min volume {fig['min_volume']:.3g}, dihedral min {fig['min_dihedral_deg']:.2f}° "
               f"median {fig['median_dihedral_deg']:.1f}°")
    else:
        msg = f"{len(bad)} tets with non-positive volume, {len(dup_t)} duplicate tets"
    props["P1"] = PropertyResult("P1 valid tets", ok, fig, msg,
                                 _where(pts[tets[np.r_[bad, dup_t]]].mean(axis=1) + centre))
    props["P2"] = p2
    times["P1 geometry"] = time.perf_counter() - t1 + (t1 - t0 - t_faces)   # with the setup
    times["P2 faces"] = t_faces
    t1 = time.perf_counter()

    # ---- P3, P4, P12: sections
    if stack is not None:
        p3, p4, p12, strad = _check_sections(pts, tets, region, stack, centre, bfaces,
                                                bowner, atol, patol, rtol, allow_terraces)
        props["P3"], props["P4"] = p3, p4
    times["P3 P4 P12 sections"] = time.perf_counter() - t1
    t1 = time.perf_counter()

    # ---- edges and manifoldness
    p5, p6, surf = _check_manifold(pts, tets, region, sa, sb, bfaces, bowner, edges, esums,
                                   vsums, centre, multi=multi)
    del edges, esums, vsums
    props["P5"], props["P6"] = p5, p6
    times["P5 P6 manifold"] = time.perf_counter() - t1
    t1 = time.perf_counter()

    # ---- P7: closed and outward
    vol_tets = float(vol.sum())
    bp = pts[bfaces]
    vol_surf = float(np.einsum("ij,ij->i", bp[:, 0], np.cross(bp[:, 1], bp[:, 2])).sum() / 6.0)
    rel = abs(vol_surf - vol_tets) / max(abs(vol_tets), 1e-300)
    directed = bfaces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    dinv, dcnt = _row_codes(directed, n)
    rev_inv, _ = _row_codes(np.r_[directed, directed[:, ::-1]], n)
    # each directed edge once, and its reverse present
    d_multi = int((dcnt > 1).sum())
    nd = len(directed)
    rcnt = np.bincount(rev_inv, minlength=rev_inv.max(initial=-1) + 1)
    unmatched = int((rcnt[rev_inv[:nd]] < 2).sum()) if nd else 0
    ok = rel <= max(rtol, 1e-12) and d_multi == 0 and unmatched == 0 and m > 0
    fig = {"volume_tets": vol_tets, "volume_surface": vol_surf, "relative_difference": rel,
           "n_repeated_directed_edges": d_multi, "n_unmatched_directed_edges": unmatched}
    msg = (f"surface volume = tet volume (rel. diff {rel:.1e})" if ok else
           f"surface volume {vol_surf:.9g} vs tets {vol_tets:.9g} (rel. {rel:.1e}); "
           f"{d_multi} repeated and {unmatched} unmatched directed surface edges")
    w = directed[dcnt[dinv] > 1] if d_multi else np.zeros((0, 2), np.int64)
    props["P7"] = PropertyResult("P7 closed and outward", ok, fig, msg,
                                 _where(pts[w].mean(axis=1) + centre))

    # ---- P8 topology and P9 separation
    props["P8"], props["P9"] = _check_topology(pts, tets, vol, sa, sb, bfaces, bowner, surf,
                                               centre,
                                               expected_components, expected_genus)

    times["P7 P8 P9 surface, topology"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    # ---- P10 volume sanity
    if stack is not None:
        props["P10"] = _check_volume(vol, region, stack, volume_band)

    # ---- P11 no straddling (the slice ranges of the tets from the sections)
    if stack is not None:
        fig = {"n_straddling": len(strad), "fraction": len(strad) / max(m, 1)}
        ok = len(strad) == 0
        msg = ("every tet lies within one slab" if ok else
               f"{len(strad)} tets ({100 * fig['fraction']:.1f}%) straddle a slice plane")
        props["P11"] = PropertyResult("P11 no straddling", ok, fig, msg,
                                      _where(pts[tets[strad]].mean(axis=1) + centre))
        props["P12"] = p12

    fp = mesh_fingerprint(mesh)
    times["P10 P11 fingerprint"] = time.perf_counter() - t1
    counts = {"n_points": n, "n_tets": m, "n_faces": nf,
              "n_surface_faces": len(bslots),
              "n_slices": stack.n_slices if stack is not None else 0,
              "n_regions": int((np.bincount(region) > 0).sum()) if m else 0, "atol": atol,
              "plane_atol": patol,
              "times": times}
    return VerificationReport(props, fp, counts, time.perf_counter() - t0)


def _stack_regions(mesh: TetMesh, stack: ContourStack) -> NDArray[np.int64]:
    """Region ids of the mesh in the stack's numbering (by name when the names match)."""
    region = np.asarray(mesh.region, np.int64)
    names = {int(r): mesh.region_names.get(int(r), "")
             for r in np.flatnonzero(np.bincount(region) > 0)} if len(region) else {}
    if names and all(v in stack.labels for v in names.values()):
        lut = np.zeros(max(names) + 1, np.int64)
        for r, v in names.items():
            lut[r] = stack.labels.index(v) + 1
        return lut[region]
    return region


def _check_sections(pts, tets, region, stack, centre, bfaces, bowner,  # noqa: ANN001
                    atol, patol, rtol,  # noqa: ANN001
                    allow_terraces):  # noqa: ANN001, ANN202
    zs = stack.z
    n_lab = stack.n_regions
    union_mode = int((np.bincount(region) > 0).sum()) == 1 and n_lab > 1
    reg_used = np.ones_like(region) if union_mode else region
    tri, reg, sl, fv_in, dup, strad = _section_triangles(pts, tets, reg_used, zs, patol)
    n_in = len(fv_in)
    nr = int(max(reg.max(initial=0), n_lab)) + 1
    key = sl * nr + reg
    order = np.argsort(key, kind="stable")
    ks, _, _, _, starts = _uniq(key[order])
    ends = np.r_[starts[1:], len(order)]
    groups = {(int(k // nr), int(k % nr)): order[a:b] for k, a, b in zip(ks, starts, ends)}
    off = centre[:2]
    per_slice = []
    worst_rel, worst_sym, worst_h = 0.0, 0.0, 0.0
    where3: list[list[float]] = []
    where4: list[list[float]] = []
    where12: list[list[float]] = []
    overlaps = []
    sections: list[dict[int, shapely.Geometry]] = []
    for k, s in enumerate(stack.slices):
        rp = s.region_polygons()
        if union_mode:
            rp = {1: shapely.union_all(list(rp.values()))} if rp else {}
        rp = {r: shapely.transform(g, lambda c: c - off) for r, g in rp.items()}
        labels_here = sorted(set(rp) | {r for (kk, r) in groups if kk == k})
        sec_k = {}
        all_fast = True
        for r in labels_here:
            idx = groups.get((k, r), np.zeros(0, np.int64))
            R = rp.get(r, shapely.Polygon())
            a_in = float(R.area)
            seg_r = _segments(R)
            S, sym = None, None
            if len(idx) and idx.max() < n_in:
                # Fast path, faces in the plane only: the multiplicity of the triangles is at
                # least the parity of their odd-count edges; if those edges lie on the input
                # contours (Hausdorff <= atol) and the areas agree, the faces tile R exactly,
                # and the symmetric difference lies within h of the contours.
                a_me = float(np.abs(_tri_areas(tri[idx])).sum())
                h, hp = _hausdorff(_odd_edges(fv_in[idx], pts), seg_r)
                rel = abs(a_me - a_in) / (a_in if a_in > 0 else max(a_me, 1e-300))
                if rel <= rtol and h <= atol and a_in > 0:
                    perim = float(np.linalg.norm(seg_r[:, 1] - seg_r[:, 0], axis=1).sum())
                    sym = min(2.0 * h * perim / a_in, rel + 2.0 * h * perim / a_in)
            if sym is None:
                all_fast = False
                S = _union(tri[idx])
                a_me = float(S.area)
                ref = a_in if a_in > 0 else max(a_me, 1e-300)
                rel = abs(a_me - a_in) / ref
                sym = (float(shapely.symmetric_difference(S, R).area) / ref
                       if (a_in or a_me) else 0.0)
                h, hp = _hausdorff(_segments(S), seg_r)
            sec_k[r] = S if S is not None else idx
            per_slice.append({"slice": k, "z": float(s.z), "region": r, "area_input": a_in,
                              "area_mesh": a_me, "area_rel_error": rel, "symdiff_rel": sym,
                              "hausdorff": h})
            worst_rel, worst_sym, worst_h = max(worst_rel, rel), max(worst_sym, sym), max(
                worst_h, h)
            if (rel > rtol or sym > rtol) and len(where3) < _MAX_WHERE:
                d = shapely.symmetric_difference(S, R)
                c = d.representative_point() if not d.is_empty else shapely.Point(0, 0)
                where3.append([c.x + off[0], c.y + off[1], float(s.z)])
            if h > atol and len(where4) < _MAX_WHERE and math.isfinite(h):
                where4.append([hp[0] + off[0], hp[1] + off[1], float(s.z)])
        sections.append(sec_k)
        # P12: pairwise overlap of regions' sections (impossible when every region of the
        # slice tiles its input region exactly, see the fast path)
        if all_fast:
            continue
        sec_k = {r: (_union(tri[v]) if isinstance(v, np.ndarray) else v) for r, v in sec_k.items()}
        rs = sorted(sec_k)
        for i, r1 in enumerate(rs):
            for r2 in rs[i + 1:]:
                inter = shapely.intersection(sec_k[r1], sec_k[r2])
                a = float(inter.area)
                ref = max(min(sec_k[r1].area, sec_k[r2].area), 1e-300)
                if a > rtol * ref:
                    overlaps.append({"slice": k, "regions": [r1, r2], "area": a})
                    if len(where12) < _MAX_WHERE:
                        c = inter.representative_point()
                        where12.append([c.x + off[0], c.y + off[1], float(s.z)])
    ok3 = worst_rel <= rtol and worst_sym <= rtol
    fig3 = {"max_area_rel_error": worst_rel, "max_symdiff_rel": worst_sym,
            "max_hausdorff": worst_h, "compared": "union of labels" if union_mode else "per label",
            "per_slice": per_slice}
    bad3 = [d for d in per_slice if d["area_rel_error"] > rtol or d["symdiff_rel"] > rtol]
    if ok3:
        msg3 = (f"{len(per_slice)} sections, max area error {worst_rel:.1e}, "
                f"sym. diff {worst_sym:.1e}")
    else:
        d = max(bad3, key=lambda d: d["symdiff_rel"] + d["area_rel_error"])
        msg3 = (f"{len(bad3)} of {len(per_slice)} sections differ; worst slice {d['slice']} "
                f"(z={d['z']:g}) region {d['region']}: area {d['area_mesh']:.9g} vs input "
                f"{d['area_input']:.9g}, sym. diff {d['symdiff_rel']:.2e} × area")
    p3 = PropertyResult("P3 exact sections", ok3, fig3, msg3, where3)

    # P4: boundary on contours + terraces
    terr_area, terr_where, n_terr = _terraces(pts, bfaces, bowner, stack, patol, off)
    ok4 = worst_h <= atol and (allow_terraces or n_terr == 0)
    fig4 = {"max_hausdorff": worst_h, "atol": atol, "n_terrace_faces": n_terr,
            "terrace_area": terr_area}
    if ok4:
        msg4 = f"section boundary within {worst_h:.1e} of the contours" + (
            f"; {n_terr} terrace faces (allowed)" if n_terr else "; no terraces")
    else:
        msg4 = (f"section boundary up to {worst_h:.3g} from the contours (atol {atol:.1e}); "
                f"{n_terr} terrace faces, area {terr_area:.3g}")
    p4 = PropertyResult("P4 boundary on contours", ok4, fig4, msg4,
                        (where4 + terr_where)[:_MAX_WHERE])

    ok12 = not overlaps and len(dup) == 0
    fig12 = {"n_overlaps": len(overlaps), "overlaps": overlaps[:50],
             "n_faces_claimed_twice": len(dup)}
    msg12 = ("no overlap between regions" if ok12 else
             f"{len(overlaps)} overlapping region pairs in slices, {len(dup)} in-plane faces "
             "claimed by two regions")
    if len(dup):
        where12 += _where(pts[tets[dup // 4]].mean(axis=1) + centre)
    p12 = PropertyResult("P12 materials", ok12, fig12, msg12, where12[:_MAX_WHERE])
    return p3, p4, p12, strad


def _terraces(pts, bfaces, bowner, stack, atol, off):  # noqa: ANN001, ANN202
    """Surface faces lying in a slice plane that are not caps.

    A face in plane ``k`` exposed on one side is a cap when the whole input piece (connected
    polygon of its label... of the union of labels) it lies in is exposed on that side,
    or when ``k`` is the first (below) / last (above) slice. Otherwise it is a terrace.
    """
    zs = stack.z
    ps = _point_slice(pts[:, 2], zs, atol)
    fs = ps[bfaces]
    inpl = (fs[:, 0] >= 0) & (fs[:, 0] == fs[:, 1]) & (fs[:, 0] == fs[:, 2])
    if not inpl.any():
        return 0.0, [], 0
    fi = np.flatnonzero(inpl)
    k = fs[fi, 0]
    p = pts[bfaces[fi]]
    # outward normal z tells the exposed side (+1: exposed above)
    nz = _tri_areas(p[:, :, :2])
    side = np.sign(nz).astype(np.int64)
    cap_end = ((k == 0) & (side < 0)) | ((k == len(zs) - 1) & (side > 0))
    cand = np.flatnonzero(~cap_end)
    if len(cand) == 0:
        return 0.0, [], 0
    area = np.abs(nz)
    cen = p[:, :, :2].mean(axis=1)
    terr = np.zeros(len(fi), bool)
    for kk in sorted(set(k[cand].tolist())):
        s = stack.slices[int(kk)]
        rp = s.region_polygons()
        if not rp:
            terr[cand[k[cand] == kk]] = True
            continue
        pieces = shapely.get_parts(shapely.union_all(list(rp.values())))
        pieces = shapely.transform(pieces, lambda c: c - off)
        for sd in (-1, 1):
            sel = cand[(k[cand] == kk) & (side[cand] == sd)]
            if len(sel) == 0:
                continue
            inside = np.zeros(len(sel), bool)
            for piece in pieces:
                shapely.prepare(piece)
                inn = shapely.contains_xy(piece, cen[sel, 0], cen[sel, 1])
                inside |= inn
                exposed = float(area[sel[inn]].sum())
                if exposed < (1.0 - 1e-9) * piece.area:
                    terr[sel[inn]] = True
            terr[sel[~inside]] = True  # exposed outside every input region
    ti = fi[terr]
    w = _where(pts[bfaces[ti]].mean(axis=1) + np.r_[off, 0.0])
    return float(area[terr].sum()), w, int(terr.sum())


def _edge_codes(faces: NDArray[np.int64], n: int) -> NDArray[np.int64]:
    """Codes ``min * n + max`` of the edges (c, c+1) of each face row, ``(k, 3)``."""
    a, b = faces, faces[:, [1, 2, 0]]
    return np.minimum(a, b) * n + np.maximum(a, b)


def _surface_edge_candidates(tets, region, sa, sb, bfaces, n, multi):  # noqa: ANN001, ANN202
    """The tet edges that can lie on the surface or, with several regions (``multi``), on
    a region surface: those with both ends on a surface face or an interface face. Returns
    a dict: ``iface`` (which face pairs ``sa``, ``sb`` are interfaces), ``ifa``, ``ifb``
    (their vertex rows from either side), ``cand`` (the vertices) and the edge table of
    :func:`_edge_table_nb`: ``start``, ``other``, ``eid``."""
    iface = _differ_nb(sa, sb, region, 2) if multi else np.zeros(len(sa), bool)
    ifa, ifb = _face_rows(tets, sa[iface]), _face_rows(tets, sb[iface])
    cand = np.zeros(n, bool)
    cand[bfaces.ravel()] = True
    cand[ifa.ravel()] = True
    start, other, eid = _edge_table_nb(tets, TET_EDGES, cand, n,
                                       np.empty(0, _slot_dtype(max(n, 6 * len(tets)))))
    return {"iface": iface, "ifa": ifa, "ifb": ifb, "cand": cand, "start": start,
            "other": other, "eid": eid}


def _check_manifold(pts, tets, region, sa, sb, bfaces, bowner, edges, esums,  # noqa: ANN001, ANN202
                    vsums, centre, *, multi):  # noqa: ANN001
    """P5 and P6 on the whole mesh and, with several regions, per region.

    Edges: the surface faces at an edge are 2 per fan of tets around it, and the dihedral
    angles of its tets sum to 2π for a ring; so an edge is manifold iff it has 0 surface
    faces and angle sum 2π (one ring), or 2 surface faces and angle sum < 2π (one fan).
    Only edges between two surface vertices can be on the surface; other edges are covered
    by the vertex test. Vertices: the solid angles of the tets at an interior vertex sum to
    4π (one closed star); a surface vertex has exactly one umbrella (connected fan of
    surface faces) and solid angle sum < 4π. ``esums``, ``vsums``: the (sum, count) of the
    tets' dihedral angles per edge of ``edges`` and of their solid angles per vertex and,
    with several regions, per key ``edge (vertex) * (max region + 1) + region`` (from
    :func:`_tet_geometry`).
    """
    n = len(pts)
    iface, ifa, ifb = edges["iface"], edges["ifa"], edges["ifb"]
    start, other = edges["start"], edges["other"]
    n_edges = len(other)
    two_pi, four_pi = 2.0 * np.pi, 4.0 * np.pi
    tol = 1e-6

    results = {}
    sk_all = None
    for scope in (["all", "region"] if multi else ["all"]):
        if scope == "all":
            rmul = 1
            sfaces = bfaces
            rs = np.zeros(len(bfaces), np.int64)
        else:
            rmul = int(region.max()) + 1
            # region surface: true surface faces plus both sides of every interface face
            sfaces = np.concatenate([bfaces, ifa, ifb])
            rs = region[np.concatenate([bowner, sa[iface] // 4, sb[iface] // 4])]
        sfaces = np.ascontiguousarray(sfaces, np.int64)
        sk = _face_edge_keys_nb(sfaces, np.ascontiguousarray(rs, np.int64), rmul, start, other)
        if scope == "all":
            sk_all = sk
        esum, ecnt = esums[0 if scope == "all" else 1]
        bcount, la, lb = _umbrella_links_nb(sfaces, sk, n_edges * rmul)
        n_be, be, n_bfc = _bad_keys_nb(ecnt, bcount, esum, two_pi, 2, tol, _MAX_WHERE)
        vsum, vcnt = vsums[0 if scope == "all" else 1]
        # umbrellas: nodes (surface face, corner) 3 f + c linked through the manifold
        # surface edges; each lies at one vertex (and region), so the umbrellas there are
        # the components' smallest nodes there
        lab_u = components(3 * len(sfaces), la, lb)
        svk = sfaces.ravel() * rmul + np.repeat(rs, 3)
        n_umb = np.bincount(svk[roots(lab_u)], minlength=n * rmul)
        n_bv, bv, n_multi = _bad_keys_nb(vcnt, n_umb, vsum, four_pi, 1, tol, _MAX_WHERE)
        e = be // rmul
        a = np.searchsorted(start, e, side="right") - 1
        ew = 0.5 * (pts[a] + pts[other[e]])
        results[scope] = {
            "n_edges": n_be, "n_edges_bad_face_count": n_bfc,
            "n_vertices": n_bv, "n_vertices_multi_umbrella": n_multi,
            "edge_where": ew, "vert_where": pts[bv // rmul]}
    surf = {"bfaces": bfaces, "sedge": sk_all.reshape(-1, 3)}
    a = results["all"]
    r = results.get("region")
    fig5 = {"n_non_manifold_edges": a["n_edges"],
            "n_edges_bad_face_count": a["n_edges_bad_face_count"]}
    fig6 = {"n_non_manifold_vertices": a["n_vertices"],
            "n_vertices_multi_umbrella": a["n_vertices_multi_umbrella"]}
    w5, w6 = list(a["edge_where"]), list(a["vert_where"])
    if r is not None:
        fig5["per_region_non_manifold_edges"] = r["n_edges"]
        fig6["per_region_non_manifold_vertices"] = r["n_vertices"]
        w5 += list(r["edge_where"])
        w6 += list(r["vert_where"])
    n5 = fig5["n_non_manifold_edges"] + fig5.get("per_region_non_manifold_edges", 0)
    n6 = fig6["n_non_manifold_vertices"] + fig6.get("per_region_non_manifold_vertices", 0)
    reg_note5 = (f" ({fig5['per_region_non_manifold_edges']} on region surfaces)"
                 if r is not None else "")
    reg_note6 = (f" ({fig6['per_region_non_manifold_vertices']} on region surfaces)"
                 if r is not None else "")
    p5 = PropertyResult("P5 edge-manifold", n5 == 0, fig5,
                        "every surface edge in 2 faces, one fan per edge" if n5 == 0 else
                        f"{fig5['n_non_manifold_edges']} non-manifold edges{reg_note5}",
                        _where(np.array(w5).reshape(-1, 3) + centre) if w5 else [])
    p6 = PropertyResult("P6 vertex-manifold", n6 == 0, fig6,
                        "one umbrella and one tet star per vertex" if n6 == 0 else
                        f"{fig6['n_non_manifold_vertices']} non-manifold vertices{reg_note6}",
                        _where(np.array(w6).reshape(-1, 3) + centre) if w6 else [])
    return p5, p6, surf


def _check_topology(pts, tets, vol, sa, sb, bfaces, bowner, surf, centre,  # noqa: ANN001, ANN202
                    exp_comp, exp_genus):  # noqa: ANN001
    m = len(tets)
    comp = components(m, sa, sb, shift=2)
    n_comp = int(comp.max(initial=-1)) + 1
    # surface shells: faces connected through shared surface edges
    gs = surf["sedge"]
    F = len(bfaces)
    genus_per_comp = np.zeros(n_comp, np.int64)
    shells_per_comp = np.zeros(n_comp, np.int64)
    chi_ok = True
    if F:
        # faces of one solid component sharing an edge belong to one shell
        ek = gs.ravel() * max(n_comp, 1) + np.repeat(comp[bowner], 3)
        o = np.argsort(ek)
        same = ek[o][1:] == ek[o][:-1]
        shell = components(F, o[:-1][same] // 3, o[1:][same] // 3)
        n_sh = int(shell.max()) + 1
        V = _groups_per_key(shell[np.repeat(np.arange(F), 3)], bfaces.ravel(), n_sh)
        E = _groups_per_key(shell[np.repeat(np.arange(F), 3)], gs.ravel(), n_sh)
        Fc = np.bincount(shell, minlength=n_sh)
        chi = V - E + Fc
        chi_ok = bool((chi % 2 == 0).all())
        g_shell = (2 - chi) // 2
        sh_comp = np.zeros(n_sh, np.int64)
        sh_comp[shell] = comp[bowner]
        np.add.at(genus_per_comp, sh_comp, g_shell)
        np.add.at(shells_per_comp, sh_comp, 1)
    genus = sorted(int(g) for g in genus_per_comp)
    total = int(sum(genus))
    ok = chi_ok and m > 0
    problems = []
    if exp_comp is not None and n_comp != int(exp_comp):
        ok = False
        problems.append(f"{n_comp} components, expected {int(exp_comp)}")
    if exp_genus is not None:
        if isinstance(exp_genus, int | np.integer):
            if total != int(exp_genus):
                ok = False
                problems.append(f"total genus {total}, expected {int(exp_genus)}")
        elif sorted(int(g) for g in exp_genus) != genus:
            ok = False
            problems.append(f"genus per component {genus}, expected {sorted(exp_genus)}")
    if not chi_ok:
        problems.append("odd Euler characteristic (non-manifold surface)")
    vols = np.bincount(comp, weights=np.abs(vol), minlength=n_comp) if m else []
    fig8 = {"n_components": n_comp, "genus_per_component": genus, "total_genus": total,
            "shells_per_component": sorted(int(s) for s in shells_per_comp),
            "component_volumes": sorted((float(v) for v in vols), reverse=True),
            "expected_components": exp_comp, "expected_genus": exp_genus}
    cav = int((shells_per_comp > 1).sum())
    msg8 = (f"{n_comp} component(s), genus {genus}" + (f", {cav} with cavities" if cav else "")
            if not problems else "; ".join(problems))
    where8 = []
    if not ok and n_comp:
        where8 = _where(np.array([pts[tets[comp == c]].reshape(-1, 3).mean(axis=0)
                                  for c in range(min(n_comp, _MAX_WHERE))]) + centre)
    p8 = PropertyResult("P8 topology", ok, fig8, msg8, where8)
    # P9: face-components vs vertex sharing
    shared = np.flatnonzero(_multi_label_nb(tets, comp, len(pts)))
    ok9 = len(shared) == 0
    fig9 = {"n_shared_vertices": len(shared), "n_components": n_comp}
    msg9 = ("components share no vertex" if ok9 else
            f"{len(shared)} vertices shared by different components (touching at a point or edge)")
    p9 = PropertyResult("P9 separation", ok9, fig9, msg9, _where(pts[shared] + centre))
    return p8, p9


def _check_volume(vol, region, stack, band):  # noqa: ANN001, ANN202
    zs = stack.z
    A = stack.areas()                                   # (n_slices, n_labels)
    h = np.diff(zs)
    per = (h[:, None] * 0.5 * (A[:-1] + A[1:])).sum(axis=0) if len(zs) > 1 else np.zeros(
        A.shape[1])
    expected = float(per.sum())
    total = float(vol.sum())
    vols = {}
    for i, lab in enumerate(stack.labels):
        vols[lab] = {"mesh": float(vol[region == i + 1].sum()), "trapezoid": float(per[i])}
    other = region > len(stack.labels)
    if other.any():
        vols["(other ids)"] = {"mesh": float(vol[other].sum()), "trapezoid": 0.0}
    if expected <= 0:
        return PropertyResult("P10 volume sanity", True,
                              {"volume": total, "trapezoid_volume": expected, "per_label": vols},
                              "no trapezoid reference (single slice)", [])
    rel = (total - expected) / expected
    ok = abs(rel) <= band
    fig = {"volume": total, "trapezoid_volume": expected, "relative_difference": rel,
           "band": band, "per_label": vols}
    msg = f"volume {total:.6g} vs trapezoid {expected:.6g} ({100 * rel:+.1f}%)"
    return PropertyResult("P10 volume sanity", ok, fig, msg, [])


# ``from slicefem.meshing import verify`` gives this *function* in a fresh process (the
# package maps the name lazily) but the *module* once the module was imported; callers that
# then write ``verify.verify(...)`` work either way with this alias.
verify.verify = verify  # type: ignore[attr-defined]
