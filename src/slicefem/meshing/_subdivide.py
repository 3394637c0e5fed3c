"""Subdivision of slab tetrahedra at mid-slab (spec §4.1), vectorised.

Every cross edge of a kept tet is split at λ = 1/2. A tet then falls into a lower piece
(touching slice k) and an upper piece (touching slice k+1); prisms are cut into three
tets with the diagonal of every quadrilateral drawn from its smallest global vertex id,
so that neighbours split shared quads identically (Dompierre et al. 1999).

n layers (:func:`pieces_layers`): the cross edges are cut at λ = 1/n; every tet of the
part above has its vertices on the plane λ = 1/n and on slice k+1, so it is a slab of
n - 1 layers again, cut the same way (at λ = 2/n, ...), giving one piece per layer and
parent.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["cut_vertices", "split_prisms", "pieces", "pieces_layers", "orient_positive"]


def split_prisms(pr: NDArray[np.int64]) -> NDArray[np.int64]:
    """Cut prisms into three tets each, with min-id quad diagonals.

    Parameters
    ----------
    pr : (p, 6) int
        Global ids ``[A0, A1, A2, B0, B1, B2]`` with lateral edges ``Ai–Bi``.

    Returns
    -------
    (p, 3, 4) int
        For each prism its three tets as column positions ``0..5`` into ``pr``
        (orientation not fixed).
    """
    pr = np.asarray(pr, dtype=np.int64)
    if len(pr) == 0:
        return np.empty((0, 3, 4), np.int64)
    pos = np.broadcast_to(np.arange(6), pr.shape)
    j = np.argmin(pr, axis=1)
    top = j >= 3
    r = j % 3
    # mirror (swap A and B) when the smallest vertex is on B, then rotate it to A0
    swapped = np.where(top[:, None], np.c_[pos[:, 3:], pos[:, :3]], pos)
    idx = (np.arange(3)[None, :] + r[:, None]) % 3
    A = np.take_along_axis(swapped[:, :3], idx, axis=1)
    B = np.take_along_axis(swapped[:, 3:], idx, axis=1)
    a0, a1, a2 = A.T
    b0, b1, b2 = B.T
    ids = np.take_along_axis(pr, np.c_[a1, a2, b1, b2], axis=1)
    k = np.argmin(ids, axis=1)
    diag_a1b2 = ((k == 0) | (k == 3))[:, None]
    t0 = np.c_[a0, b0, b1, b2]
    t1 = np.where(diag_a1b2, np.c_[a0, a1, a2, b2], np.c_[a0, a1, a2, b1])
    t2 = np.where(diag_a1b2, np.c_[a0, a1, b2, b1], np.c_[a0, a2, b2, b1])
    return np.stack([t0, t1, t2], axis=1)


def orient_positive(points: NDArray[np.float64], tets: NDArray[np.int64]) -> NDArray[np.int64]:
    """Swap two vertices of every negatively oriented tet."""
    p = points[tets]
    a, b, c = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]
    neg = np.einsum("ij,ij->i", a, np.cross(b, c)) < 0
    out = tets.copy()
    out[neg] = out[neg][:, [1, 0, 2, 3]]
    return out


# Barycentric coordinates (w.r.t. the parent's sorted vertices) of the 8 slots: the 4
# parent vertices, then the cut vertices in the order of ``cut``.
def _bary(pairs):  # noqa: ANN001, ANN202
    b = np.zeros((8, 4))
    b[np.arange(4), np.arange(4)] = 1.0
    for j, (x, y) in enumerate(pairs):
        b[4 + j, x] = b[4 + j, y] = 0.5
    return b


_BARY = {3: _bary([(0, 3), (1, 3), (2, 3)]), 2: _bary([(0, 2), (0, 3), (1, 2), (1, 3)]),
         1: _bary([(0, 1), (0, 2), (0, 3)])}
# Prism / tet templates as slots: (kind, layer) -> (slots of a prism (6) or a tet (4))
_TEMPLATE = {
    (3, 0): (True, [0, 1, 2, 4, 5, 6]),
    (3, 1): (False, [4, 5, 6, 3]),
    (1, 0): (False, [0, 4, 5, 6]),
    (1, 1): (True, [4, 5, 6, 1, 2, 3]),
    (2, 0): (True, [0, 4, 5, 1, 6, 7]),   # (r, rp, rq) - (s, sp, sq)
    (2, 1): (True, [2, 4, 6, 3, 5, 7]),   # (p, rp, sp) - (q, rq, sq)
}


def _det_signs() -> NDArray[np.int8]:
    """Sign of the barycentric determinant of every slot tuple ``(s0, s1, s2, s3)``
    (code ``((s0 * 8 + s1) * 8 + s2) * 8 + s3``), per kind: ``(4, 4096)``."""
    codes = np.arange(8**4)
    slots = np.c_[codes // 512, codes // 64 % 8, codes // 8 % 8, codes % 8]
    out = np.zeros((4, 8**4), np.int8)
    for typ, b in _BARY.items():
        out[typ] = np.sign(np.linalg.det(b[slots])).astype(np.int8)
    return out


_DET_SIGN = _det_signs()
# templates in output order: kind, layer, is prism, 6 slots (a tet uses the first 4)
_TEMPLATES = np.array([[typ, layer, int(is_prism), *(slots + [0, 0])[:6]]
                       for (typ, layer), (is_prism, slots) in _TEMPLATE.items()], np.int64)


def pieces(kind: NDArray[np.int64], v: NDArray[np.int64], cut: NDArray[np.int64],
           lower: NDArray[np.bool_], upper: NDArray[np.bool_],
           parity: NDArray[np.bool_]):  # noqa: ANN201
    """Sub-tets of the kept lower and upper pieces, positively oriented.

    Parameters
    ----------
    kind : (m,) int
        Number of slice-k vertices (3: T31, 2: T22, 1: T13).
    v : (m, 4) int
        Global vertex ids, slice-k ones first (T31: a b c | d; T22: r s | p q;
        T13: a | b c d).
    cut : (m, 4) int
        Cut vertex of each cross edge: T31 (ad, bd, cd, -); T22 (rp, rq, sp, sq);
        T13 (ab, ac, ad, -).
    lower, upper : (m,) bool
        Which pieces are kept.
    parity : (m,) bool
        True where ``v`` is an odd permutation of a positively oriented tet.

    Returns
    -------
    tets : (k, 4) int
        Grouped by (kind, layer) in the order of ``_TEMPLATE``, then by parent.
    parent : (k,) int
        Index of the parent tet.
    layer : (k,) int8
        0 lower, 1 upper.

    Notes
    -----
    Orientation is decided combinatorially (sign of the barycentric determinant times
    the parent's orientation), never from rounded coordinates. Prisms are cut as
    :func:`split_prisms` does (numba, one pass).
    """
    X = np.ascontiguousarray(np.column_stack((v, cut)), np.int64)
    return _pieces_nb(np.ascontiguousarray(kind, np.int64), X,
                      np.ascontiguousarray(lower, np.bool_), np.ascontiguousarray(upper, np.bool_),
                      np.ascontiguousarray(parity, np.bool_), _TEMPLATES, _DET_SIGN)


@numba.njit(cache=True)
def _pieces_nb(kind, X, lower, upper, parity, templates, det_sign):  # noqa: ANN001, ANN202, C901
    m = len(kind)
    total = 0
    for t in range(len(templates)):
        typ, layer, prism = templates[t, 0], templates[t, 1], templates[t, 2]
        for i in range(m):
            if kind[i] == typ and (upper[i] if layer else lower[i]):
                total += 3 if prism else 1
    tets = np.empty((total, 4), np.int64)
    parent = np.empty(total, np.int64)
    lay = np.empty(total, np.int8)
    st = np.empty((3, 4), np.int64)
    A = np.empty(3, np.int64)
    B = np.empty(3, np.int64)
    k = 0
    for t in range(len(templates)):
        typ, layer, prism = templates[t, 0], templates[t, 1], templates[t, 2]
        sl = templates[t, 3:9]
        for i in range(m):
            if kind[i] != typ or not (upper[i] if layer else lower[i]):
                continue
            if prism:
                # split_prisms: smallest id to A0 (mirror when it is on B), quad
                # diagonals from the smallest id
                j = 0
                for q in range(1, 6):
                    if X[i, sl[q]] < X[i, sl[j]]:
                        j = q
                r = j % 3
                for q in range(3):
                    a_, b_ = (q + r) % 3, 3 + (q + r) % 3
                    if j >= 3:
                        a_, b_ = b_, a_
                    A[q], B[q] = a_, b_
                a0, a1, a2, b0, b1, b2 = A[0], A[1], A[2], B[0], B[1], B[2]
                best, kk = X[i, sl[a1]], 0
                for q, pos in enumerate((a2, b1, b2)):
                    if X[i, sl[pos]] < best:
                        best, kk = X[i, sl[pos]], q + 1
                diag = kk == 0 or kk == 3
                st[0, 0], st[0, 1], st[0, 2], st[0, 3] = a0, b0, b1, b2
                if diag:
                    st[1, 0], st[1, 1], st[1, 2], st[1, 3] = a0, a1, a2, b2
                    st[2, 0], st[2, 1], st[2, 2], st[2, 3] = a0, a1, b2, b1
                else:
                    st[1, 0], st[1, 1], st[1, 2], st[1, 3] = a0, a1, a2, b1
                    st[2, 0], st[2, 1], st[2, 2], st[2, 3] = a0, a2, b2, b1
                n_out = 3
            else:
                for q in range(4):
                    st[0, q] = q
                n_out = 1
            for o in range(n_out):
                s0, s1, s2, s3 = sl[st[o, 0]], sl[st[o, 1]], sl[st[o, 2]], sl[st[o, 3]]
                code = ((s0 * 8 + s1) * 8 + s2) * 8 + s3
                if (det_sign[typ, code] < 0) != parity[i]:
                    s0, s1 = s1, s0
                tets[k, 0], tets[k, 1] = X[i, s0], X[i, s1]
                tets[k, 2], tets[k, 3] = X[i, s2], X[i, s3]
                parent[k] = i
                lay[k] = layer
                k += 1
    return tets, parent, lay


def cut_vertices(kind: NDArray[np.int64], v: NDArray[np.int64], keep: NDArray[np.bool_] | None,
                 low: tuple[int, int], first: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Cut vertices of the cross edges of the kept tets: one per distinct edge (lower
    vertex, upper vertex), numbered from ``first`` in the order of the edges (by lower
    id, then upper id). Numba: the edges are bucketed by their lower vertex, no sort of
    all of them.

    Parameters
    ----------
    kind, v : (m,) int, (m, 4) int
        As for :func:`pieces` (any ids; the ``kind`` lower vertices of a row first).
    keep : (m,) bool or None
        The tets to cut (None: all).
    low : (lo, hi)
        Every lower vertex id lies in ``[lo, hi)``.
    first : int
        Id of the first cut vertex.

    Returns
    -------
    cut : (m, 4) int
        Cut vertex of each cross edge, in the order :func:`pieces` takes them (T31 ad,
        bd, cd; T22 rp, rq, sp, sq; T13 ab, ac, ad), -1 padded; -1 on rows not kept.
    edges : (c, 2) int
        The edge of each cut vertex ``first + i``.
    """
    kind = np.ascontiguousarray(kind, np.int64)
    keep = np.ones(len(kind), np.bool_) if keep is None else np.ascontiguousarray(keep, np.bool_)
    return _cut_vertices_nb(kind, np.ascontiguousarray(v, np.int64), keep, int(low[0]),
                            int(low[1]), int(first))


@numba.njit(cache=True, nogil=True)
def _cross_edge(kind, v, t, c):  # noqa: ANN001, ANN202
    """Cross edge ``c`` of tet ``t`` (lower, upper), in the order of :func:`cut_vertices`."""
    if kind == 3:
        return v[t, c], v[t, 3]
    if kind == 2:
        return v[t, c // 2], v[t, 2 + c % 2]
    return v[t, 0], v[t, 1 + c]


@numba.njit(cache=True, nogil=True)
def _cut_vertices_nb(kind, v, keep, lo, hi, first):  # noqa: ANN001, ANN202
    m = len(kind)
    nb = hi - lo
    start = np.zeros(nb + 1, np.int64)
    n_cross = np.zeros(m, np.int64)
    for t in range(m):
        if keep[t] and 1 <= kind[t] <= 3:
            n_cross[t] = 4 if kind[t] == 2 else 3
            for c in range(n_cross[t]):
                a, _ = _cross_edge(kind[t], v, t, c)
                start[a - lo + 1] += 1
    for i in range(nb):
        start[i + 1] += start[i]
    fill = start[:-1].copy()
    up = np.empty(start[nb], np.int64)
    slot = np.empty(start[nb], np.int64)   # 4 t + c
    for t in range(m):
        for c in range(n_cross[t]):
            a, b = _cross_edge(kind[t], v, t, c)
            i = fill[a - lo]
            fill[a - lo] += 1
            up[i], slot[i] = b, 4 * t + c
    # each bucket by upper id (ties are one edge: their order does not matter)
    for a in range(nb):
        s, e = start[a], start[a + 1]
        if e - s > 16:
            o = np.argsort(up[s:e])
            up[s:e], slot[s:e] = up[s:e][o], slot[s:e][o]
            continue
        for i in range(s + 1, e):
            x, y = up[i], slot[i]
            j = i
            while j > s and up[j - 1] > x:
                up[j], slot[j] = up[j - 1], slot[j - 1]
                j -= 1
            up[j], slot[j] = x, y
    cut = np.full((m, 4), -1, np.int64)
    edges = np.empty((start[nb], 2), np.int64)
    u = -1
    for a in range(nb):
        for i in range(start[a], start[a + 1]):
            if i == start[a] or up[i] != up[i - 1]:
                u += 1
                edges[u, 0], edges[u, 1] = a + lo, up[i]
            cut[slot[i] // 4, slot[i] % 4] = first + u
    return cut, edges[:u + 1].copy()


def pieces_layers(kind: NDArray[np.int64], v: NDArray[np.int64], cut: NDArray[np.int64],
                  keep: list[NDArray[np.bool_]], parity: NDArray[np.bool_], first_cut: int,
                  first_new: int):  # noqa: ANN201
    """Sub-tets of the kept pieces of a slab cut into ``n = len(keep)`` layers.

    The cross edges are cut at λ = 1/n; every tet of the part above has its vertices on
    that plane and on slice k+1, so it is a slab of ``n - 1`` layers again (cut at its
    own 1/(n-1), i.e. at λ = 2/n, and so on, with the same templates).

    Parameters
    ----------
    kind, v, parity
        As for :func:`pieces`.
    cut : (m, 4) int
        Cut vertex of each cross edge at λ = 1/n (ids ``>= first_cut``; every other
        vertex id is smaller).
    keep : list of (m,) bool
        Which pieces are kept, layer by layer from slice k up (``n >= 2``).
    first_cut : int
        Smallest id of a λ = 1/n vertex.
    first_new : int
        Id of the first vertex to create (λ = 2/n, then 3/n, ...).

    Returns
    -------
    tets : (k, 4) int
        Positively oriented.
    parent : (k,) int
    layer : (k,) int8
        Index into ``keep`` of each sub-tet's layer.
    new_edges : list of (n_i, 2) int
        Per plane λ = (i + 2)/n: its vertices, ids ``first_new`` on in order, each at
        ``1/(n - i - 1)`` of its edge ``new_edges[i][j]`` (a vertex of the plane below, a
        slice-(k+1) vertex).
    """
    n = len(keep)
    above = np.logical_or.reduce(keep[1:])
    t1, p1, l1 = pieces(kind, v, cut, keep[0], above, parity)
    if n == 2:
        return t1, p1, l1.astype(np.int8), []
    low = l1 == 0
    T, par = t1[~low], p1[~low]
    isA = T >= first_cut
    key = (~isA) * (np.int64(1) << 40) + T
    o = np.argsort(key, axis=1)
    v2 = np.take_along_axis(T, o, axis=1)
    kind2 = isA.sum(1)
    inv = np.zeros(len(o), np.int64)
    for a in range(4):
        for b in range(a + 1, 4):
            inv += o[:, a] > o[:, b]
    odd2 = (inv % 2).astype(bool)
    cut2, e2 = cut_vertices(kind2, v2, None, (first_cut, first_new), first_new)
    t2, p2, l2, new2 = pieces_layers(kind2, v2, cut2, [k[par] for k in keep[1:]], odd2,
                                     first_new, first_new + len(e2))
    new_edges = [e2, *new2]
    tets = np.concatenate([t1[low], t2])
    parent = np.concatenate([p1[low], par[p2]])
    layer = np.concatenate([np.zeros(int(low.sum()), np.int8), (l2 + 1).astype(np.int8)])
    return tets, parent, layer, new_edges
