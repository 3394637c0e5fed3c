"""Subdivision of slab tetrahedra at mid-slab (spec §4.1), vectorised.

Every cross edge of a kept tet is split at λ = 1/2. A tet then falls into a lower piece
(touching slice k) and an upper piece (touching slice k+1); prisms are cut into three
tets with the diagonal of every quadrilateral drawn from its smallest global vertex id,
so that neighbours split shared quads identically (Dompierre et al. 1999).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["split_prisms", "pieces", "orient_positive"]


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
    parent : (k,) int
        Index of the parent tet.
    layer : (k,) int8
        0 lower, 1 upper.

    Notes
    -----
    Orientation is decided combinatorially (sign of the barycentric determinant times
    the parent's orientation), never from rounded coordinates.
    """
    X = np.c_[v, cut]
    out_t, out_p, out_l = [], [], []
    for (typ, layer), (is_prism, slots) in _TEMPLATE.items():
        keep = lower if layer == 0 else upper
        i = np.flatnonzero((kind == typ) & keep)
        if len(i) == 0:
            continue
        sl = np.broadcast_to(np.array(slots), (len(i), len(slots)))
        if is_prism:
            loc = split_prisms(X[i[:, None], sl])                  # (n, 3, 4) positions
            st = np.take_along_axis(sl, loc.reshape(len(i), -1), axis=1).reshape(-1, 4)
            par = np.repeat(i, 3)
        else:
            st = sl.copy()
            par = i
        # sign of the barycentric determinant, computed once per distinct slot tuple
        code = ((st[:, 0] * 8 + st[:, 1]) * 8 + st[:, 2]) * 8 + st[:, 3]
        uc, inv = np.unique(code, return_inverse=True)
        us = np.c_[uc // 512, uc // 64 % 8, uc // 8 % 8, uc % 8]
        det = np.linalg.det(_BARY[typ][us])[inv.reshape(-1)]
        flip = (det < 0) ^ parity[par]
        st[flip] = st[flip][:, [1, 0, 2, 3]]
        out_t.append(np.take_along_axis(X[par], st, axis=1))
        out_p.append(par)
        out_l.append(np.full(len(par), layer, np.int8))
    if not out_t:
        return np.empty((0, 4), np.int64), np.empty(0, np.int64), np.empty(0, np.int8)
    return np.concatenate(out_t), np.concatenate(out_p), np.concatenate(out_l)
