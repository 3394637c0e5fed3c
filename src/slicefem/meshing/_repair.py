"""Ring repairs around cross edges (spec §4.5, R2/R3), on free pieces only.

Around a cross edge ``(a, b)`` of a slab, the parent tets containing it form a cycle.
The lower pieces of these parents all contain the half edge ``(a, a')`` and the upper
pieces ``(a', b)``; the half edge is manifold only if the kept pieces of the ring form a
single run (or none, or all). A ring with several runs is repaired by filling the
smallest gap made only of *free* pieces (carrier a contour simplex: toggling them never
changes a slice section), else by dropping the smallest run made only of free pieces.

Rings are found vectorised (successor of each parent around each of its cross edges,
from the exact orientation of the parent); only broken rings are walked in Python.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numba
import numpy as np
from numpy.typing import NDArray

from slicefem.meshing._classify import CONTOUR
from slicefem.meshing._graph import _components_nb

__all__ = ["Rings", "repair_rings"]

# Cross edges (slots) per kind, and the two other slots of each.
CROSS = {
    3: [(0, 3, 1, 2), (1, 3, 0, 2), (2, 3, 0, 1)],
    2: [(0, 2, 1, 3), (0, 3, 1, 2), (1, 2, 0, 3), (1, 3, 0, 2)],
    1: [(0, 1, 2, 3), (0, 2, 1, 3), (0, 3, 1, 2)],
}
# In-plane edges of slice k (lower side) and of slice k+1 (upper side).
LOWER_EDGES = {3: [(0, 1, 2, 3), (0, 2, 1, 3), (1, 2, 0, 3)], 2: [(0, 1, 2, 3)]}
UPPER_EDGES = {1: [(1, 2, 0, 3), (1, 3, 0, 2), (2, 3, 0, 1)], 2: [(2, 3, 0, 1)]}


def _perm_parity(p: NDArray[np.int64]) -> NDArray[np.bool_]:
    inv = np.zeros(len(p), np.int64)
    for i in range(4):
        for j in range(i + 1, 4):
            inv += p[:, i] > p[:, j]
    return (inv % 2).astype(bool)


@functools.lru_cache(maxsize=8)
def _table_rows(table: tuple) -> NDArray[np.int64]:
    """Rows ``(kind, sa, sb, sc, sd, parity of the slot permutation)`` of an edge table
    (``((kind, (slots, ...)), ...)``), computed once per table."""
    rows = [(typ, *slots, _perm_parity(np.array([slots]))[0]) for typ, ss in table
            for slots in ss]
    return np.array(rows, np.int64).reshape(-1, 6)


class Rings:
    """Cyclic rings of parents around every cross edge of one slab.

    Parameters
    ----------
    kind : (m,) int
    v : (m, 4) int
        Sorted parent vertices (slab-local ids), slice-k first.
    odd : (m,) bool
        True where ``v`` is an odd permutation of the positive parent.
    """

    def __init__(self, kind: NDArray[np.int64], v: NDArray[np.int64], odd: NDArray[np.bool_],
                 table: dict | None = None):
        rows = _table_rows(tuple((typ, tuple(ss)) for typ, ss in
                                 (CROSS if table is None else table).items()))
        n = int(v.max()) + 1 if v.size else 1
        if n**3 >= 2**63:
            raise ValueError(f"{n} vertices are too many for int64 ring keys")
        # successor: the incidence whose "from" face (e, c) is my "to" face (e, d); keys
        # (e, c) sorted once give the edges in key order too
        self.parent, edge, from_key, to_key = _incidences_nb(
            np.ascontiguousarray(kind, np.int64), np.ascontiguousarray(v, np.int64),
            np.ascontiguousarray(odd, np.bool_), rows, n)
        (self.edge, self.edge_keys, self.succ, self.closed,
         self.has_pred) = _ring_links_nb(edge, from_key, to_key, np.argsort(from_key))
        self.n = n
        self._by_edge = None  # incidences grouped by edge (for :meth:`cycle`), on demand

    def runs(self, kept: NDArray[np.bool_]) -> NDArray[np.int64]:
        """Number of runs of kept parents around each edge (a ring or an open fan)."""
        return _run_ends(self.parent, self.succ, self.edge, len(self.edge_keys),
                         np.ascontiguousarray(kept, np.bool_))

    def level_runs(self, level: NDArray[np.int64], R: int, regions: bool = False
                   ) -> NDArray[np.int64]:
        """:meth:`runs` of every nested solid ``{level > j}``, ``j < R`` (row ``j``), or
        with ``regions`` of every region ``{level == r}``, ``1 <= r <= R`` (row ``r - 1``),
        in one pass: ``(R, e)``."""
        return _level_run_ends(self.parent, self.succ, self.edge, len(self.edge_keys),
                               np.ascontiguousarray(level, np.int64), int(R), bool(regions))

    def first_incidence(self) -> NDArray[np.int64]:
        """The smallest incidence of each edge."""
        order, first = self._grouped()
        return order[first[:-1]]

    def _grouped(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Incidences in edge order (increasing within an edge) and each edge's start."""
        if self._by_edge is None:
            self._by_edge = _by_key_nb(self.edge, len(self.edge_keys))
        return self._by_edge

    def cycle(self, e: int) -> tuple[list[int], bool]:
        """Parents around edge ``e`` in order, and whether they close a ring."""
        order, first = self._grouped()
        inc = order[first[e]:first[e + 1]]
        heads = inc[~self.has_pred[inc]]
        start = int(heads[0]) if len(heads) else int(inc[0])
        out, i = [], start
        while True:
            out.append(int(self.parent[i]))
            i = int(self.succ[i])
            if i < 0 or i == start or len(out) > 10_000:
                break
        return out, bool(self.closed[e])


@numba.njit(cache=True, nogil=True)
def _by_key_nb(key, n_keys):  # noqa: ANN001, ANN202
    """Counting sort: the indices in key order (increasing within a key) and the start
    of each key's run (``n_keys + 1``)."""
    start = np.zeros(n_keys + 1, np.int64)
    for i in range(len(key)):
        start[key[i] + 1] += 1
    for k in range(n_keys):
        start[k + 1] += start[k]
    fill = start[:-1].copy()
    order = np.empty(len(key), np.int64)
    for i in range(len(key)):
        order[fill[key[i]]] = i
        fill[key[i]] += 1
    return order, start


@numba.njit(cache=True)
def _run_ends(parent, succ, edge, n_edges, kept):  # noqa: ANN001, ANN202
    """Per edge, the kept incidences whose successor is missing or not kept."""
    out = np.zeros(n_edges, np.int64)
    for i in range(len(parent)):
        if kept[parent[i]] and not (succ[i] >= 0 and kept[parent[succ[i]]]):
            out[edge[i]] += 1
    return out


@numba.njit(cache=True)
def _level_run_ends(parent, succ, edge, n_edges, level, R, regions):  # noqa: ANN001, ANN202
    """:func:`_run_ends` of every level at once (see :meth:`Rings.level_runs`)."""
    out = np.zeros((R, n_edges), np.int64)
    for i in range(len(parent)):
        x = level[parent[i]]
        y = level[parent[succ[i]]] if succ[i] >= 0 else -1
        if regions:
            if 1 <= x <= R and y != x:
                out[x - 1, edge[i]] += 1
        else:
            # kept in {level > j} and its successor not: max(y, 0) <= j < x
            for j in range(max(y, 0), min(x, R)):
                out[j, edge[i]] += 1
    return out


@numba.njit(cache=True, nogil=True)
def _incidences_nb(kind, v, odd, rows, n):  # noqa: ANN001, ANN202
    """Incidences (parent, edge ``a n + b``, from key ``(a n + b) n + c``, to key) of
    :class:`Rings`, per row ``(kind, sa, sb, sc, sd, parity of the slot permutation)``
    of the table, in row order and parent order within a row."""
    m = len(kind)
    M = 0
    for r in range(len(rows)):
        for i in range(m):
            M += kind[i] == rows[r, 0]
    parent = np.empty(M, np.int64)
    edge = np.empty(M, np.int64)
    from_key = np.empty(M, np.int64)
    to_key = np.empty(M, np.int64)
    k = 0
    for r in range(len(rows)):
        typ, sa, sb, sc, sd, par = rows[r]
        for i in range(m):
            if kind[i] != typ:
                continue
            c, d = v[i, sc], v[i, sd]
            if (par != 0) != odd[i]:  # (a, b, c, d) is negative
                c, d = d, c
            e = v[i, sa] * n + v[i, sb]
            parent[k] = i
            edge[k] = e
            from_key[k] = e * n + c
            to_key[k] = e * n + d
            k += 1
    return parent, edge, from_key, to_key


@numba.njit(cache=True, nogil=True)
def _ring_links_nb(edge, from_key, to_key, o):  # noqa: ANN001, ANN202
    """Edges in key order (``o`` sorts ``from_key``), each incidence's edge index, its
    successor (the incidence whose from key is its to key: a scan of its edge's run
    of the order; -1 on an open fan), which edges close a ring and which incidences
    have a predecessor."""
    M = len(o)
    edge_of = np.empty(M, np.int64)
    first = np.empty(M + 1, np.int64)   # start of each edge's run in the order
    n_edges = 0
    for t in range(M):
        if t == 0 or edge[o[t]] != edge[o[t - 1]]:
            first[n_edges] = t
            n_edges += 1
        edge_of[o[t]] = n_edges - 1
    first[n_edges] = M
    fs = np.empty(M, np.int64)
    for t in range(M):
        fs[t] = from_key[o[t]]
    edge_keys = np.empty(n_edges, np.int64)
    for e in range(n_edges):
        edge_keys[e] = edge[o[first[e]]]
    succ = np.full(M, -1, np.int64)
    closed = np.ones(n_edges, np.bool_)
    has_pred = np.zeros(M, np.bool_)
    for i in range(M):
        e = edge_of[i]
        target = to_key[i]
        for t in range(first[e], first[e + 1]):
            if fs[t] == target:
                succ[i] = o[t]
                has_pred[o[t]] = True
                break
        else:
            closed[e] = False
    return edge_of, edge_keys, succ, closed, has_pred

def _fix(cycle: list[int], closed: bool, kept: NDArray[np.bool_], free: NDArray[np.bool_],
         addable: NDArray[np.bool_]) -> tuple[list[int], list[int]]:
    """Pieces to add and to drop so that the ring (or open fan) has a single run."""
    k = np.array([kept[p] for p in cycle])
    n = len(k)
    if k.all() or not k.any():
        return [], []
    if closed:
        # rotate so that the cycle starts at the beginning of a kept run
        start = int(np.flatnonzero(k & ~np.roll(k, 1))[0])
        order = [cycle[(start + i) % n] for i in range(n)]
        kk = np.roll(k, -start)
    else:
        order, kk = list(cycle), k
    # split into alternating runs: kept, gap, kept, gap, ...
    runs = []
    i = 0
    while i < n:
        j = i
        while j < n and kk[j] == kk[i]:
            j += 1
        runs.append((bool(kk[i]), order[i:j]))
        i = j
    if not closed:  # gaps at the ends of an open fan need no filling
        while runs and not runs[0][0]:
            runs.pop(0)
        while runs and not runs[-1][0]:
            runs.pop()
    gaps = [r for flag, r in runs if not flag]
    kept_runs = [r for flag, r in runs if flag]
    fillable = [g for g in gaps if all(free[p] and addable[p] for p in g)]
    droppable = [r for r in kept_runs if all(free[p] for p in r)]
    need = len(kept_runs) - 1
    add: list[int] = []
    drop: list[int] = []
    # cheapest: fill the smallest fillable gaps, or drop the smallest droppable runs
    cand = sorted([(len(g), 0, g) for g in fillable] + [(len(r), 1, r) for r in droppable],
                  key=lambda t: (t[0], -t[1], t[2][0]))
    for size, what, g in cand[:need]:
        (add if what == 0 else drop).extend(g)
    return add, drop


def repair_rings(rings: Rings, level: NDArray[np.int64], own: NDArray[np.int8],
                 blocked: NDArray[np.bool_], anchor: NDArray[np.bool_] | None = None,
                 max_rounds: int = 6,
                 partner: tuple[NDArray[np.int64], NDArray[np.int8]] | None = None
                 ) -> dict[str, int]:
    """Repair the rings of one layer in place.

    Parameters
    ----------
    rings : Rings
    level : (m,) int
        Number of nested solids keeping each parent's piece of this layer (modified).
    own : (R, m) int8
        Class of the piece's carrier per level.
    blocked : (R, m) bool
        Pieces that must never be added (inter-component, slivers).
    anchor : (R, e) bool, optional
        Edges to look at per level (those at a contour vertex); default all.

    partner : (level, own) of the parents' other pieces, optional (modified)
        Where a dropped piece would leave its parent's other piece kept alone on a
        contour carrier (a single kept piece needs an internal carrier, §4.2), that
        free piece is dropped too. Otherwise the mid-plane repair puts the dropped piece
        back (the cut vertex below the lone piece is pinched) and the two repairs undo
        each other round after round.

    Returns
    -------
    dict
        ``{"broken": rings found broken, "fixed": rings repaired, "left": still broken}``
    """
    R = own.shape[0]
    stats = {"broken": 0, "fixed": 0, "left": 0}
    for rnd in range(max_rounds):
        changed = False
        left = 0
        runs = rings.level_runs(level, R)   # every level, while no repair changes one
        for j in range(R):
            kept = level > j
            r = rings.runs(kept) if changed else runs[j]
            if anchor is not None:
                r = np.where(anchor[j], r, 0)
            bad = np.flatnonzero(r > 1)
            if rnd == 0:
                stats["broken"] += len(bad)
            free = own[j] == CONTOUR
            addable = ~blocked[j]
            for e in bad:
                cyc, closed = rings.cycle(int(e))
                if not kept[cyc].any():
                    continue
                add, drop = _fix(cyc, closed, level > j, free, addable)
                if not add and not drop:
                    left += 1
                    continue
                if add:
                    level[add] = np.maximum(level[add], j + 1)
                if drop:
                    level[drop] = np.minimum(level[drop], j)
                    if partner is not None:
                        d = np.asarray(drop)
                        d = d[(partner[0][d] > j) & (partner[1][j, d] == CONTOUR)]
                        partner[0][d] = j
                changed = True
                stats["fixed"] += 1
        stats["left"] = left
        if not changed:
            break
    return stats


class Faces:
    """The faces of a set of tets ``(m, 4)``, face ``f`` of a tet omitting slot ``f``:
    their keys and, per face slot ``4 t + f``, the slot of the other tet holding the
    same face (-1 on the boundary of the set). One sort of the keys per slab, shared by
    the vertex stars and the mid faces.

    Attributes
    ----------
    key : (m, 4) int
        ``(a n + b) n + c`` of the sorted face vertices (``3 n**3 < 2**63``).
    order : (4 m,) int
        Face slots in key order.
    other : (4 m,) int
        Slot of the same face in its other tet, or -1.
    """

    def __init__(self, v: NDArray[np.int64]):
        n = int(v.max()) + 1 if v.size else 1
        if 3 * n**3 >= 2**63:
            raise ValueError(f"{n} vertices are too many for int64 face keys")
        self.key = _face_keys_nb(np.ascontiguousarray(v, np.int64), n)
        self.order = np.argsort(self.key.ravel())
        self.other = _face_others_nb(self.key.ravel(), self.order)


@numba.njit(cache=True, nogil=True)
def _face_keys_nb(v, n):  # noqa: ANN001, ANN202
    out = np.empty((len(v), 4), np.int64)
    s = np.empty(3, np.int64)
    for t in range(len(v)):
        for f in range(4):
            k = 0
            for c in range(4):
                if c != f:
                    x = v[t, c]
                    j = k
                    while j > 0 and s[j - 1] > x:
                        s[j] = s[j - 1]
                        j -= 1
                    s[j] = x
                    k += 1
            out[t, f] = (s[0] * n + s[1]) * n + s[2]
    return out


@numba.njit(cache=True, nogil=True)
def _face_others_nb(key, order):  # noqa: ANN001, ANN202
    other = np.full(len(key), -1, np.int64)
    for t in range(len(order) - 1):
        x, y = order[t], order[t + 1]
        if key[x] == key[y]:
            other[x] = y
            other[y] = x
    return other


class VertexStars:
    """Incidences (parent, slot) of one layer's slice vertices, and the links between
    incidences of the same vertex whose parents share a face containing it.

    Built once per slab and layer; components of any subset are then one union-find
    pass (:meth:`split_vertices`).
    """

    def __init__(self, kind: NDArray[np.int64], v: NDArray[np.int64], upper: bool,
                 contour_any: NDArray[np.bool_], faces: Faces | None = None):
        n = int(v.max()) + 1 if v.size else 1
        faces = Faces(v) if faces is None else faces
        # an incidence meets the three faces of its parent that contain its vertex; two
        # incidences are linked when their parents share such a face (the vertex is in
        # both, on the same slice, so in the same layer)
        self.p, self.s, self.vert, self.a, self.b = _stars_nb(
            np.ascontiguousarray(kind, np.int64), np.ascontiguousarray(v, np.int64),
            bool(upper), np.ascontiguousarray(contour_any, np.bool_), faces.other)
        self.n = n

    def split_vertices(self, sel: NDArray[np.bool_]
                       ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
        """Vertices whose selected incidences form more than one component.

        Returns ``(comp, idx, bad)``: the component of every incidence (meaningful where
        ``sel``) within the subset, labelled in the order of each component's smallest
        member (:func:`slicefem.meshing._graph.components` of the links with both ends
        selected), the selected incidences, and the vertices met by two or more
        components.
        """
        like = np.empty(0, np.int32 if len(self.p) < 2**31 else np.int64)
        return _split_vertices_nb(self.a, self.b, np.ascontiguousarray(sel, np.bool_),
                                  self.vert, self.n, like)


@numba.njit(cache=True, nogil=True)
def _split_vertices_nb(a, b, sel, vert, n, like):  # noqa: ANN001, ANN202
    """:meth:`VertexStars.split_vertices` in one pass."""
    comp = _components_nb(len(sel), a, b, 0, like, sel)
    # links join incidences of one vertex only: count the components' smallest members
    # (the first node of each label) per vertex
    count = np.zeros(n, np.int64)
    seen = -1
    k = 0
    for x in range(len(sel)):
        first = comp[x] > seen
        if first:
            seen = comp[x]
        if sel[x]:
            k += 1
            if first:
                count[vert[x]] += 1
    idx = np.empty(k, np.int64)
    k = 0
    for x in range(len(sel)):
        if sel[x]:
            idx[k] = x
            k += 1
    return comp, idx, np.flatnonzero(count > 1)


@numba.njit(cache=True, nogil=True)
def _stars_nb(kind, v, upper, contour_any, other):  # noqa: ANN001, ANN202
    """Incidences ``(p, s, vert)`` of :class:`VertexStars` (parent-major) and their links
    ``a < b`` (parents across a face holding the vertex)."""
    m = len(kind)
    node = np.full((m, 4), -1, np.int64)
    N = 0
    for t in range(m):
        for c in range(4):
            if ((c >= kind[t]) == upper) and contour_any[v[t, c]]:
                node[t, c] = N
                N += 1
    p = np.empty(N, np.int64)
    s = np.empty(N, np.int64)
    vert = np.empty(N, np.int64)
    for t in range(m):
        for c in range(4):
            x = node[t, c]
            if x >= 0:
                p[x], s[x], vert[x] = t, c, v[t, c]
    a = np.empty(3 * N, np.int64)
    b = np.empty(3 * N, np.int64)
    L = 0
    for x in range(N):
        t, c = p[x], s[x]
        for f in range(4):
            g = other[4 * t + f] if f != c else -1
            if g < 0:
                continue
            u = g // 4
            for c2 in range(4):
                if v[u, c2] == vert[x]:
                    y = node[u, c2]
                    if y > x:
                        a[L], b[L] = x, y
                        L += 1
    return p, s, vert, a[:L].copy(), b[:L].copy()


def repair_vertices(stars: VertexStars, level: NDArray[np.int64], own: NDArray[np.int8],
                    blocked: NDArray[np.bool_], contour: NDArray[np.bool_]) -> dict[str, int]:
    """R3: at each contour vertex, the kept pieces of one layer must be face-connected
    and so must the dropped ones (the link is then a disc).

    Kept components made only of free pieces, apart from the one holding the vertex's
    fixed pieces, are dropped; dropped components made only of free, addable pieces
    (pockets), apart from the one holding fixed drops, are filled. In place on ``level``.

    Parameters
    ----------
    stars : VertexStars
        The layer's vertex incidences.
    level : (m,) int
        Number of nested solids keeping each piece of this layer (modified).
    own : (R, m) int8
        Class of each piece's carrier per level.
    blocked : (R, m) bool
        Pieces that must never be added.
    contour : (R, n) bool
        Contour vertices per level: only they are examined.
    """
    from slicefem.meshing._classify import EXTERNAL, INTERNAL

    stats = {"pinched": 0, "fixed": 0, "left": 0}
    R = own.shape[0]
    p_all, vert_all, n = stars.p, stars.vert, stars.n
    for j in range(R):
        at = np.ascontiguousarray(contour[j])
        for want in (True, False):
            sel = _side_nb(level, p_all, vert_all, at, j, want, n)
            if not sel.any():
                continue
            comp, idx, bad = stars.split_vertices(sel)
            stats["pinched"] += len(bad)
            anchor_cls = INTERNAL if want else EXTERNAL
            for x in bad:
                sx = idx[vert_all[idx] == x]
                comps = np.unique(comp[sx])
                anchored = [c for c in comps if (own[j, p_all[sx[comp[sx] == c]]] == anchor_cls).any()]
                if len(anchored) > 1:
                    stats["left"] += 1
                    continue
                if anchored:
                    keep_c = anchored[0]
                else:
                    sizes = [int((comp[sx] == c).sum()) for c in comps]
                    keep_c = comps[int(np.argmax(sizes))]
                other = p_all[sx[comp[sx] != keep_c]]
                if (own[j, other] != CONTOUR).any() or (not want and blocked[j, other].any()):
                    stats["left"] += 1
                    continue
                if want:
                    level[other] = np.minimum(level[other], j)
                else:
                    level[other] = np.maximum(level[other], j + 1)
                stats["fixed"] += 1
    return stats


@numba.njit(cache=True, nogil=True)
def _side_nb(level, p, vert, at, j, want, n):  # noqa: ANN001, ANN202
    """Incidences at a vertex of ``at`` holding a kept piece (level > ``j``) whose own
    piece is kept (``want``) or dropped."""
    has_kept = np.zeros(n, np.bool_)
    for x in range(len(p)):
        if level[p[x]] > j:
            has_kept[vert[x]] = True
    out = np.empty(len(p), np.bool_)
    for x in range(len(p)):
        out[x] = at[vert[x]] and has_kept[vert[x]] and ((level[p[x]] > j) == want)
    return out


def repair_midpoints(rings: Rings, lo: NDArray[np.int64], up: NDArray[np.int64],
                     own_lo: NDArray[np.int8], own_up: NDArray[np.int8],
                     blocked: NDArray[np.bool_], anchor: NDArray[np.bool_]) -> dict[str, int]:
    """R4 at the cut vertex of every cross edge: its link is made of the lower and the
    upper pieces of the ring's parents (ring neighbours share faces, and the two pieces
    of a parent share the mid-plane face). Kept pieces and dropped pieces must each be
    connected there (one umbrella). A pinch is repaired by adding free, addable pieces
    that join kept components (greedy) or by dropping kept components made only of free
    pieces; a dropped pocket made only of free pieces is filled. In place.

    Parameters
    ----------
    rings : Rings
        Rings around the cross edges (closed ones only are examined).
    lo, up : (m,) int
        Levels of the lower and upper pieces (modified).
    own_lo, own_up : (R, m) int8
        Carrier classes of the lower and upper pieces.
    blocked : (R, m) bool
    anchor : (R, e) bool
        Cross edges to examine per level (an endpoint on a contour).
    """
    from slicefem.meshing._classify import EXTERNAL, INTERNAL

    stats = {"pinched": 0, "fixed": 0, "left": 0}
    for j in range(own_lo.shape[0]):
        # only whole closed rings of cross edges anchored at this level
        edge_ok = anchor[j] & rings.closed
        if not edge_ok.any():
            continue
        for want in (True, False):
            if want or len(bad):  # (again after repairs of the kept side)
                counts = _mid_link_components(rings.parent, rings.edge, rings.succ, edge_ok,
                                              lo, up, j)
            bad = np.flatnonzero(counts[0 if want else 1] > 1)
            if want:
                stats["pinched"] += len(bad)
            for e in bad:
                cyc, _ = rings.cycle(int(e))
                if _fix_mid(cyc, lo, up, own_lo[j], own_up[j], blocked[j], j, want,
                            INTERNAL if want else EXTERNAL):
                    stats["fixed"] += 1
                else:
                    stats["left"] += 1
    return stats


@numba.njit(cache=True)
def _find(parent, x):  # noqa: ANN001, ANN202
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@numba.njit(cache=True, nogil=True)
def _mid_link_components(inc_parent, inc_edge, succ, edge_ok, lo, up, j):  # noqa: ANN001, ANN202
    """Components of the link of each cross edge's cut vertex (see
    :func:`repair_midpoints`), per edge (0 where not examined), of its kept pieces (row
    0) and of its dropped pieces (row 1) at level ``j``: nodes are the lower and upper
    pieces of the incidences of the examined edges; ring neighbours of one layer and the
    two pieces of one parent are linked when both are kept or both dropped."""
    M = len(inc_parent)
    loc = np.full(M, -1, np.int64)
    K = 0
    for i in range(M):
        if edge_ok[inc_edge[i]]:
            loc[i] = K
            K += 1
    inc = np.empty(K, np.int64)
    kept = np.empty(2 * K, np.bool_)   # lower pieces 0..K-1, upper pieces K..2K-1
    for i in range(M):
        x = loc[i]
        if x >= 0:
            inc[x] = i
            p = inc_parent[i]
            kept[x] = lo[p] > j
            kept[K + x] = up[p] > j
    uf = np.arange(2 * K)
    for x in range(K):
        sx = succ[inc[x]]
        y = loc[sx] if sx >= 0 else -1
        for a, b in ((x, K + x), (x, y), (K + x, K + y)):
            if (b == K + x or y >= 0) and kept[a] == kept[b]:
                ra, rb = _find(uf, a), _find(uf, b)
                if ra != rb:
                    uf[max(ra, rb)] = min(ra, rb)
    cnt = np.zeros((2, len(edge_ok)), np.int64)
    for a in range(2 * K):
        if _find(uf, a) == a:
            cnt[0 if kept[a] else 1, inc_edge[inc[a % K]]] += 1
    return cnt


def _neighbours(x: int, n: int) -> tuple[int, int, int]:
    i, layer = x % n, x // n
    return layer * n + (i + 1) % n, layer * n + (i - 1) % n, (1 - layer) * n + i


def _join_path(m, lab, own, blk, n):  # noqa: ANN001, ANN202
    """Shortest run of free, addable nodes outside ``m`` joining two components of ``m``."""
    from collections import deque

    ok = (~m) & (own == CONTOUR) & (~blk)
    start_c = lab[np.flatnonzero(m)[0]]
    prev = {}
    dq = deque()
    for x in np.flatnonzero(m & (lab == start_c)):
        for y in _neighbours(int(x), n):
            if ok[y] and y not in prev:
                prev[y] = -1
                dq.append(y)
    while dq:
        x = dq.popleft()
        if any(m[y] and lab[y] != start_c for y in _neighbours(x, n)):
            path = [x]
            while prev[path[-1]] >= 0:
                path.append(prev[path[-1]])
            return path
        for y in _neighbours(x, n):
            if ok[y] and y not in prev:
                prev[y] = x
                dq.append(y)
    return None


def _fix_mid(cyc, lo, up, own_lo, own_up, blocked, j, want, anchor_cls):  # noqa: ANN001, ANN202
    """Repair one cut-vertex link (see :func:`repair_midpoints`). Returns success."""
    n = len(cyc)
    # nodes 0..n-1 lower pieces, n..2n-1 upper pieces, in ring order
    par = np.array(cyc * 2)
    own = np.r_[own_lo[cyc], own_up[cyc]]
    blk = np.r_[blocked[cyc], blocked[cyc]]

    def state():  # noqa: ANN202
        return np.r_[lo[cyc] > j, up[cyc] > j] == want

    def comps(mask):  # noqa: ANN001, ANN202
        lab = -np.ones(2 * n, int)
        c = 0
        for s0 in range(2 * n):
            if not mask[s0] or lab[s0] >= 0:
                continue
            stack = [s0]
            lab[s0] = c
            while stack:
                x = stack.pop()
                i, layer = x % n, x // n
                for y in (layer * n + (i + 1) % n, layer * n + (i - 1) % n, (1 - layer) * n + i):
                    if mask[y] and lab[y] < 0:
                        lab[y] = c
                        stack.append(y)
            c += 1
        return lab, c

    def setnode(x, value):  # noqa: ANN001, ANN202
        arr = lo if x < n else up
        p = par[x]
        if value:
            arr[p] = max(arr[p], j + 1)
        else:
            arr[p] = min(arr[p], j)

    for _ in range(2 * n):
        m = state()
        lab, c = comps(m)
        if c <= 1:
            return True
        # drop the set's components that hold no anchor (fixed) piece, if all free
        anchored = {lab[x] for x in range(2 * n) if m[x] and own[x] == anchor_cls}
        loose = [x for x in range(2 * n) if m[x] and lab[x] not in anchored]
        if len(anchored) == 1 and loose and all(own[x] == CONTOUR for x in loose) and \
                (want or not blk[loose].any()):
            for x in loose:
                setnode(x, not want)
            continue
        # else join two components by the shortest path of free nodes outside the set
        path = _join_path(m, lab, own, blk if want else np.zeros_like(blk), n)
        if path is None:
            return False
        for x in path:
            setnode(x, want)
    return comps(state())[1] <= 1


# ------------------------------------------------------------------ region rings (materials)
def _ring_excess(L: NDArray[np.int64], closed: bool, R: int) -> int:
    """Excess runs around one ring with piece levels ``L`` (in ring order): of every
    nested solid ``{L > t}`` and of every region ``{L == r}``; 0 when the edge is
    manifold on the union and on every region surface."""
    out = 0
    for sets in ((L > t for t in range(R)), (L == r for r in range(1, R + 1))):
        for k in sets:
            if closed:
                runs = int((k & ~np.roll(k, -1)).sum())
            else:
                runs = int((k[:-1] & ~k[1:]).sum()) + int(k[-1])
            out += max(runs - 1, 0)
    return out


def _can_set(p: int, old: int, new: int, own: NDArray[np.int8],
             blocked: NDArray[np.bool_]) -> bool:
    """Whether a piece may move from ``old`` to ``new`` nested solids: every level it
    enters or leaves must have a contour carrier (free), and none it enters be blocked."""
    lo_, hi_ = min(old, new), max(old, new)
    if (own[lo_:hi_, p] != CONTOUR).any():
        return False
    return not (new > old and blocked[old:new, p].any())


def _fix_region_ring(cyc: list[int], closed: bool, level: NDArray[np.int64],
                     own: NDArray[np.int8], blocked: NDArray[np.bool_],
                     keep_union: bool = False,
                     others: Callable[[NDArray[np.int64]], int] | None = None) -> bool:
    """Greedy repair of one ring: merge a block of equal-level pieces into the level of
    a ring neighbour (free pieces only) while it lowers the excess; with ``keep_union``
    no piece enters or leaves the union. ``others(pieces)`` gives the excess of the
    other rings through ``pieces`` at the current ``level``: a move then counts the
    rings it breaks or mends there too (a move that fixes this ring by breaking the
    next one is no gain: two repairs would undo each other). Returns success."""
    R = own.shape[0]
    c = np.asarray(cyc)
    L = level[c].copy()
    n = len(c)
    for _ in range(2 * n):
        bad = _ring_excess(L, closed, R)
        if bad == 0:
            level[c] = L
            return True
        # blocks of constant level
        change = np.flatnonzero(L != np.roll(L, 1)) if closed else np.r_[0, np.flatnonzero(
            L[1:] != L[:-1]) + 1]
        if len(change) == 0:
            break
        best = None
        for bi, s in enumerate(change):
            e = change[(bi + 1) % len(change)] if (closed or bi + 1 < len(change)) else n
            idx = (np.arange(s, e if e > s else e + n) % n)
            nbrs = set()
            if closed or s > 0:
                nbrs.add(int(L[(s - 1) % n]))
            if closed or e < n:
                nbrs.add(int(L[e % n]))
            old = int(L[idx[0]])
            for new in sorted(nbrs):
                if new == old or (keep_union and 0 in (old, new)) or not all(
                        _can_set(int(c[i]), old, new, own, blocked) for i in idx):
                    continue
                trial = L.copy()
                trial[idx] = new
                total = _ring_excess(trial, closed, R)
                if others is not None:
                    saved = level[c].copy()
                    level[c] = L
                    before = others(c[idx])
                    level[c] = trial
                    total += others(c[idx]) - before
                    level[c] = saved
                score = (total, len(idx), abs(new - old))
                if score[0] < bad and (best is None or score < best[0]):
                    best = (score, idx, new)
        if best is None:
            break
        L[best[1]] = best[2]
    return False


def repair_region_rings(rings: Rings, level: NDArray[np.int64], own: NDArray[np.int8],
                        blocked: NDArray[np.bool_],
                        anchor: NDArray[np.bool_] | None = None) -> dict[str, int]:
    """Make every region's pieces ``{level == r}`` one run around each closed ring (the
    region surfaces are then edge-manifold there, not only the union): where ``∂U_j``
    and ``∂U_{j+1}`` touch between slices, a block of free pieces is moved into the
    level of its ring neighbour. In place on ``level``.

    Parameters
    ----------
    rings : Rings
    level : (m,) int
        Nested solids keeping each piece of this layer (modified).
    own : (R, m) int8
        Carrier classes per level.
    blocked : (R, m) bool
        Pieces that must never enter a level.
    anchor : (e,) bool, optional
        Rings to examine; default all.

    Returns
    -------
    dict
        ``{"broken": rings found, "fixed": repaired, "left": still broken}``
    """
    R = own.shape[0]
    stats = {"broken": 0, "fixed": 0, "left": 0}
    if R < 2:
        return stats
    bad = (rings.level_runs(level, R, regions=True) > 1).any(0) & rings.closed
    if anchor is not None:
        bad &= anchor
    if not bad.any():
        return stats
    # the closed rings through each parent, for the excess a move leaves at them
    inc = np.flatnonzero(rings.closed[rings.edge])
    o = np.argsort(rings.parent[inc], kind="stable")
    by_p, by_e = rings.parent[inc][o], rings.edge[inc][o]
    cycles: dict[int, list[int]] = {}

    def others_of(e0: int) -> Callable[[NDArray[np.int64]], int]:
        def others(ps: NDArray[np.int64]) -> int:
            lo_, hi_ = np.searchsorted(by_p, [ps.min(), ps.max() + 1])
            sel = by_e[lo_:hi_][np.isin(by_p[lo_:hi_], ps)]
            total = 0
            for e2 in np.unique(sel):
                if e2 == e0:
                    continue
                if e2 not in cycles:
                    cycles[int(e2)] = rings.cycle(int(e2))[0]
                total += _ring_excess(level[cycles[int(e2)]], True, R)
            return total
        return others

    for e in np.flatnonzero(bad):
        stats["broken"] += 1
        cyc, closed = rings.cycle(int(e))
        oth = others_of(int(e))
        if _fix_region_ring(cyc, closed, level, own, blocked, keep_union=True, others=oth) or \
                _fix_region_ring(cyc, closed, level, own, blocked, others=oth):
            stats["fixed"] += 1
        else:
            stats["left"] += 1
    return stats


class MidFaces:
    """Pairs of parents ``(t, u)`` sharing a mixed face (vertices on both slices).

    The mid-plane edge inside such a face is surrounded by four pieces in this cyclic
    order: lower of ``t``, upper of ``t``, upper of ``u``, lower of ``u``. As indices
    into the stacked piece arrays ``[lower (m); upper (m)]`` that is ``quad`` below.
    """

    def __init__(self, kind: NDArray[np.int64], v: NDArray[np.int64],
                 faces: Faces | None = None):
        faces = Faces(v) if faces is None else faces
        self.quad = _mid_quads_nb(np.ascontiguousarray(kind, np.int64), faces.key.ravel(),
                                  faces.order, faces.other)


@numba.njit(cache=True, nogil=True)
def _mid_quads_nb(kind, key, order, other):  # noqa: ANN001, ANN202
    """Rows ``(t, m + t, m + u, u)``, ``t < u``, of the mixed faces shared by two tets,
    in key order. Face ``f`` omits slot ``f``; it is mixed unless it omits the only
    vertex of a side."""
    m = len(kind)
    out = np.empty((len(order) // 2, 4), np.int64)
    n = 0
    for i in range(len(order) - 1):
        x, y = order[i], order[i + 1]
        if other[x] != y:  # each shared face once, at its first slot in key order
            continue
        t, f = x // 4, x % 4
        if (kind[t] == 3 and f == 3) or (kind[t] == 1 and f == 0):
            continue
        tt, uu = min(x, y) // 4, max(x, y) // 4
        out[n, 0], out[n, 1], out[n, 2], out[n, 3] = tt, m + tt, m + uu, uu
        n += 1
    return out[:n].copy()


def repair_mid_faces(faces: MidFaces, level: NDArray[np.int64], own: NDArray[np.int8],
                     blocked: NDArray[np.bool_]) -> dict[str, int]:
    """Region manifoldness at mid-plane edges: around each (4-piece cycle of
    :class:`MidFaces`) every region and every nested solid must form one run (no
    diagonal contact across the mid-plane). Only moves between materials are made (the
    union, repaired before, is left as it is: a piece moved out of it here would open
    other rings). In place on the stacked ``level`` (2m,) with stacked
    ``own``/``blocked`` (R, 2m)."""
    R = own.shape[0]
    stats = {"broken": 0, "fixed": 0, "left": 0}
    q = faces.quad
    if len(q) == 0:
        return stats
    for i in np.flatnonzero(_quad_split_nb(q, np.ascontiguousarray(level, np.int64), R)):
        stats["broken"] += 1
        if _fix_region_ring(list(q[i]), True, level, own, blocked, keep_union=True):
            stats["fixed"] += 1
        else:
            stats["left"] += 1
    return stats


@numba.njit(cache=True, nogil=True)
def _quad_split_nb(q, level, R):  # noqa: ANN001, ANN202
    """Quads whose four pieces hold some level ``0..R`` in two runs or more."""
    out = np.zeros(len(q), np.bool_)
    for i in range(len(q)):
        for r in range(R + 1):
            runs = 0
            for c in range(4):
                runs += (level[q[i, c]] == r) and (level[q[i, (c + 1) % 4]] != r)
            if runs > 1:
                out[i] = True
                break
    return out


def repair_region_vertices(stars: VertexStars, level: NDArray[np.int64], own: NDArray[np.int8],
                           blocked: NDArray[np.bool_]) -> dict[str, int]:
    """Per side of a slice, the pieces of every region at a contour vertex must be
    face-connected (one umbrella of that region's surface there). Pieces of the smaller
    components whose region is absent at their carrier (level strictly between the
    levels the carrier is internal to and those it bounds) move to the inner level (the
    union is unchanged); where one of them may not, the vertex is left. In place on
    ``level``."""
    from slicefem.meshing._classify import INTERNAL

    stats = {"pinched": 0, "fixed": 0, "left": 0}
    R = own.shape[0]
    if R < 2 or len(stars.p) == 0:
        return stats
    p_all, vert_all = stars.p, stars.vert
    lo_f = (own == INTERNAL).sum(0)
    hi_f = lo_f + (own == CONTOUR).sum(0)
    for r in range(1, R + 1):
        sel = level[p_all] == r
        if not sel.any():
            continue
        comp, idx, bad = stars.split_vertices(sel)
        stats["pinched"] += len(bad)
        for x in bad:
            sx = idx[vert_all[idx] == x]
            comps, sizes = np.unique(comp[sx], return_counts=True)
            keep_c = comps[int(np.argmax(sizes))]
            other = np.unique(p_all[sx[comp[sx] != keep_c]])
            ok = (lo_f[other] < r) & (r < hi_f[other])
            if not ok.all() or not all(_can_set(int(p), r, int(hi_f[p]), own, blocked)
                                       for p in other):
                stats["left"] += 1
                continue
            level[other] = hi_f[other]
            stats["fixed"] += 1
    return stats


# ------------------------------------------------------------------ three layers (§4.3, R4)
@numba.njit(cache=True)
def _runs_cyclic_nb(mask, n, out):  # noqa: ANN001, ANN202
    """:func:`_runs_cyclic` into ``out[:n]``; returns the number of runs."""
    any_, all_ = False, True
    for i in range(n):
        any_ |= mask[i]
        all_ &= mask[i]
    if not any_:
        out[:n] = -1
        return 0
    if all_:
        out[:n] = 0
        return 1
    start = 0
    for i in range(n):
        if mask[i] and not mask[(i - 1) % n]:
            start = i
            break
    rid = -1
    for k in range(n):
        i = (start + k) % n
        if mask[i]:
            if not mask[(i - 1) % n]:
                rid += 1
            out[i] = rid
        else:
            out[i] = -1
    return rid + 1


@numba.njit(cache=True)
def _link_components_nb(sb, st, n, rb, rt, uf):  # noqa: ANN001, ANN202
    """:func:`_link_components` on the first ``n`` entries (work arrays given)."""
    nb = _runs_cyclic_nb(sb, n, rb)
    nt = _runs_cyclic_nb(st, n, rt)
    for x in range(nb + nt):
        uf[x] = x
    for i in range(n):
        if rb[i] >= 0 and rt[i] >= 0:
            a = rb[i]
            while uf[a] != a:
                a = uf[a]
            b = nb + rt[i]
            while uf[b] != b:
                b = uf[b]
            if a != b:
                uf[a] = b
    c = 0
    for x in range(nb + nt):
        if uf[x] == x:
            c += 1
    return c


@numba.njit(cache=True)
def _link_excess_nb(bot, top, n, R, sb, st, rb, rt, uf):  # noqa: ANN001, ANN202
    """Excess components, over every nested solid ``{x > t}`` and every region
    ``{x == r}`` (r < R) and their complements, of the link of an interior cut vertex
    whose ring (``n`` parents, in ring order) has piece levels ``bot`` below the vertex
    and ``top`` above it: 0 when the vertex is manifold on the union and on every region
    surface. A piece is joined to its ring neighbours on its side and to the piece of
    the same parent on the other side. ``sb, st, rb, rt, uf``: work arrays (``n``,
    ``n``, ``n``, ``n``, ``2 n``)."""
    ex = 0
    for kind in range(2 * R - 1):
        for neg in (False, True):
            any_ = False
            for j in range(n):
                x, y = bot[j], top[j]
                if kind < R:
                    fb, ft = x > kind, y > kind
                else:
                    fb, ft = x == kind - R + 1, y == kind - R + 1
                sb[j] = fb != neg
                st[j] = ft != neg
                any_ |= sb[j] or st[j]
            if any_:
                ex += _link_components_nb(sb, st, n, rb, rt, uf) - 1
    return ex


@numba.njit(cache=True)
def _cyc_excess_nb(vals, n, R):  # noqa: ANN001, ANN202
    """Excess runs of a closed ring of ``n`` piece levels ``vals``, over every nested
    solid ``{x > t}`` and every region ``{x == r}`` (r <= R); 0 when manifold."""
    out = 0
    for t in range(2 * R):
        runs = 0
        for i in range(n):
            a, b = vals[i], vals[(i + 1) % n]
            if t < R:
                ka, kb = a > t, b > t
            else:
                ka, kb = a == t - R + 1, b == t - R + 1
            if ka and not kb:
                runs += 1
        if runs > 1:
            out += runs - 1
    return out


@numba.njit(cache=True)
def _cycles_nb(first_inc, parent, succ, closed):  # noqa: ANN001, ANN202
    """Parents around each closed ring in order, walked from ``first_inc`` along ``succ``
    as :meth:`Rings.cycle` walks it (CSR: the start of each edge's run, ``n_edges + 1``,
    and the parents; open fans get none)."""
    n_edges = len(closed)
    ptr = np.zeros(n_edges + 1, np.int64)
    flat = np.empty(len(parent), np.int64)
    k = 0
    for e in range(n_edges):
        ptr[e + 1] = k
        if not closed[e]:
            continue
        start = first_inc[e]
        i = start
        n = 0
        while True:
            flat[k] = parent[i]
            k += 1
            n += 1
            i = succ[i]
            if i < 0 or i == start or n > 10_000:
                break
        ptr[e + 1] = k
    return ptr, flat[:k]


@numba.njit(cache=True)
def _two_layer_link_excess(cand, ptr, flat, lo, up, R):  # noqa: ANN001, ANN202
    """:func:`_link_excess_nb` of the two-layer link around each closed ring ``cand``
    (its parents ``flat[ptr[e]:ptr[e + 1]]``; lower levels ``lo``, upper ``up``)."""
    out = np.zeros(len(cand), np.int64)
    cap = 1
    for e in cand:
        cap = max(cap, ptr[e + 1] - ptr[e])
    bot, top = np.empty(cap, np.int64), np.empty(cap, np.int64)
    sb, st = np.empty(cap, np.bool_), np.empty(cap, np.bool_)
    rb, rt = np.empty(cap, np.int64), np.empty(cap, np.int64)
    uf = np.empty(2 * cap, np.int64)
    for ci in range(len(cand)):
        e = cand[ci]
        n = ptr[e + 1] - ptr[e]
        for j in range(n):
            p = flat[ptr[e] + j]
            bot[j], top[j] = lo[p], up[p]
        out[ci] = _link_excess_nb(bot, top, n, R, sb, st, rb, rt, uf)
    return out


@numba.njit(cache=True)
def _work(cap):  # noqa: ANN001, ANN202
    """Work arrays of :func:`_ring_cost_work` for rings of up to ``cap`` parents."""
    return (np.empty(cap, np.int64), np.empty(cap, np.int64), np.empty(cap, np.int64),
            np.empty(cap, np.bool_), np.empty(cap, np.bool_), np.empty(cap, np.int64),
            np.empty(cap, np.int64), np.empty(2 * cap, np.int64))


@numba.njit(cache=True)
def _ring_cost_work(e, ptr, flat, lo, mid, up, R, w):  # noqa: ANN001, ANN202
    """The cost of ring ``e`` in :func:`middle_layer`: the excess runs of its middle
    pieces and the excess components of its links at 1/3 (lower, middle pieces) and at
    2/3 (middle, upper); ``w``: :func:`_work`."""
    L, M, U, sb, st, rb, rt, uf = w
    n = ptr[e + 1] - ptr[e]
    for j in range(n):
        x = flat[ptr[e] + j]
        L[j], M[j], U[j] = lo[x], mid[x], up[x]
    return (_cyc_excess_nb(M, n, R) + _link_excess_nb(L, M, n, R, sb, st, rb, rt, uf)
            + _link_excess_nb(M, U, n, R, sb, st, rb, rt, uf))


@numba.njit(cache=True)
def _ring_cost_nb(e, ptr, flat, lo, mid, up, R):  # noqa: ANN001, ANN202
    """:func:`_ring_cost_work` of one ring."""
    return _ring_cost_work(e, ptr, flat, lo, mid, up, R, _work(max(ptr[e + 1] - ptr[e], 4)))


@numba.njit(cache=True)
def _middle_cost_nb(ps, pe_ptr, pe_e, pq_ptr, pq_q, ptr, flat, q, lo, mid, up, R,  # noqa: ANN001, ANN202
                    seen_e, seen_q, tag):
    """The cost :func:`middle_layer` minimises around the parents ``ps``: the
    :func:`_ring_cost_work` of the closed rings at them (``pe_e[pe_ptr[p]:pe_ptr[p +
    1]]``) and, over the mixed-face quads at them (``pq_q[...]``), the excess runs of
    their four pieces at both planes. Each ring and quad counts once (``seen_*`` marked
    with ``tag``, a fresh value per call)."""
    cap = 4
    for p in ps:
        for t in range(pe_ptr[p], pe_ptr[p + 1]):
            e = pe_e[t]
            cap = max(cap, ptr[e + 1] - ptr[e])
    w = _work(cap)
    L, U = w[0], w[2]
    total = 0
    for p in ps:
        for t in range(pe_ptr[p], pe_ptr[p + 1]):
            e = pe_e[t]
            if seen_e[e] != tag:
                seen_e[e] = tag
                total += _ring_cost_work(e, ptr, flat, lo, mid, up, R, w)
        for t in range(pq_ptr[p], pq_ptr[p + 1]):
            i = pq_q[t]
            if seen_q[i] != tag:
                seen_q[i] = tag
                a, b = q[i, 0], q[i, 3]
                L[0], L[1], L[2], L[3] = lo[a], mid[a], mid[b], lo[b]
                U[0], U[1], U[2], U[3] = mid[a], up[a], up[b], mid[b]
                total += _cyc_excess_nb(L, 4, R) + _cyc_excess_nb(U, 4, R)
    return total


@numba.njit(cache=True, nogil=True)
def _level_span_nb(e_of, p_of, lo, up, E, R):  # noqa: ANN001, ANN202
    """Edges whose parents' lower and upper pieces span three levels or more."""
    vmin = np.full(E, R + 1, np.int64)
    vmax = np.zeros(E, np.int64)
    for i in range(len(e_of)):
        x, y = lo[p_of[i]], up[p_of[i]]
        e = e_of[i]
        vmin[e] = min(vmin[e], x, y)
        vmax[e] = max(vmax[e], x, y)
    return vmax - vmin >= 2


def middle_layer(rings: Rings, faces: MidFaces, lo: NDArray[np.int64], up: NDArray[np.int64],
                 R: int, max_moves: int = 2000) -> NDArray[np.int64] | None:
    """Levels of the middle pieces when a slab needs three layers (spec §4.3/R4), else None.

    With two layers, the cut vertex of a cross edge ``(a, b)`` sees the lower pieces around
    ``a`` and the upper pieces around ``b``. Where these hold three or more levels (``a``
    on the pulp contour of slice k, ``b`` on the outer contour of slice k+1: pulp below,
    void above, dentin around both), the middle region's surface is pinched at that vertex
    whatever the free pieces do: its link is an annulus between the pulp cap and the void
    cap. Cutting the slab at 1/3 and 2/3 instead puts a middle piece of every parent in
    between; giving the middle pieces of such a ring one level separates the two caps.

    The middle pieces start as copies of the lower ones (the mesh is then the two-layer
    one with its cut at 2/3, so every other ring stays as repaired). Every closed ring
    whose two-layer link is non-manifold is then fixed by moves of middle pieces, each
    within ``[min(lo, up), max(lo, up)]`` (monotone between its lower and upper piece, so
    never in a blocked level): the whole ring to one level, or one piece to another level,
    chosen greedily by the excess they leave at the rings and mid faces they touch (ring
    runs of the middle pieces, the links at 1/3 and at 2/3, the four pieces around each
    mixed-face edge at both planes). Where no such move lowers the excess (a ring whose
    fix breaks a neighbouring ring that shares a parent), a move that clears the ring is
    combined with the best move at each ring it breaks (one step of lookahead), and taken
    if the whole change lowers the excess.

    A middle layer cannot always exist: a parent whose fixed lower and upper pieces lie
    in two rings that need its middle piece at two different levels (pulp below and
    enamel above in one ring, dentin below and void above in the other) is left broken;
    :func:`middle_layers` then inserts more layers where the pinch is left.

    Parameters
    ----------
    rings : Rings
        Rings around the cross edges of the parents considered.
    faces : MidFaces
        Pairs of those parents sharing a mixed face.
    lo, up : (m,) int
        Levels of the lower and upper pieces (after the repairs).
    R : int
        Number of nested solids.

    Returns
    -------
    (m,) int or None
        Levels of the middle pieces, or None when two layers are manifold everywhere.
    """
    if len(rings.parent) == 0:
        return None
    e_of, p_of = rings.edge, rings.parent
    E = len(rings.edge_keys)
    span = _level_span_nb(e_of, p_of, np.ascontiguousarray(lo, np.int64),
                          np.ascontiguousarray(up, np.int64), E, R)
    cand = np.flatnonzero(rings.closed & span)
    if len(cand) == 0:
        return None
    # the parents around every closed ring, in the order of :meth:`Rings.cycle`
    ptr, flat = _cycles_nb(rings.first_incidence(), p_of.astype(np.int64),
                           rings.succ.astype(np.int64), rings.closed)

    def cyc(e: int) -> list[int]:
        return flat[ptr[e]:ptr[e + 1]].tolist()

    lo, up = np.ascontiguousarray(lo, np.int64), np.ascontiguousarray(up, np.int64)
    excess = _two_layer_link_excess(cand.astype(np.int64), ptr, flat, lo, up, int(R))
    bad = [int(e) for e in cand[excess > 0]]
    if not bad:
        return None
    mid = lo.copy()
    dmin, dmax = np.minimum(lo, up), np.maximum(lo, up)
    # the closed rings and the mixed-face quads at each parent (CSR over the parents)
    closed_inc = rings.closed[e_of]
    o = np.argsort(p_of[closed_inc], kind="stable")
    pe_p, pe_e = p_of[closed_inc][o], e_of[closed_inc][o].astype(np.int64)
    q = np.ascontiguousarray(faces.quad, np.int64)
    pq_p = np.r_[q[:, 0], q[:, 3]]
    pq_q = np.r_[np.arange(len(q)), np.arange(len(q))]
    oq = np.argsort(pq_p, kind="stable")
    pq_p, pq_q = pq_p[oq], pq_q[oq].astype(np.int64)
    pe_ptr = np.searchsorted(pe_p, np.arange(len(lo) + 1))
    pq_ptr = np.searchsorted(pq_p, np.arange(len(lo) + 1))
    seen_e, seen_q = np.zeros(E, np.int64), np.zeros(len(q), np.int64)
    tag = [0]

    def edges_of(ps: list[int]) -> set[int]:
        """The closed rings at the parents ``ps``."""
        out: set[int] = set()
        for p in ps:
            out.update(pe_e[pe_ptr[p]:pe_ptr[p + 1]].tolist())
        return out

    def edge_cost(e: int) -> int:
        return int(_ring_cost_nb(e, ptr, flat, lo, mid, up, int(R)))

    def cost(ps: list[int]) -> int:
        tag[0] += 1
        return int(_middle_cost_nb(np.asarray(ps, np.int64), pe_ptr, pe_e, pq_ptr, pq_q, ptr,
                                   flat, q, lo, mid, up, int(R), seen_e, seen_q, tag[0]))

    # clusters of three-level rings sharing parents (all the rings around one vertex, say)
    # first take one level together: ring by ring, each ring's constant breaks the next
    cand_set = {int(e) for e in cand}
    seen: set[int] = set()
    for e0 in bad:
        if e0 in seen:
            continue
        cluster, stack_ = [], [e0]
        seen.add(e0)
        while stack_:
            e = stack_.pop()
            cluster.append(e)
            for e2 in edges_of(cyc(e)):
                if e2 in cand_set and e2 not in seen:
                    seen.add(e2)
                    stack_.append(e2)
        ps = sorted({p for e in cluster for p in cyc(e)})
        old = mid[ps].copy()
        best = (cost(ps), None)
        for lev in range(R + 1):
            mid[ps] = np.clip(lev, dmin[ps], dmax[ps])
            total = cost(ps)
            if total < best[0]:
                best = (total, lev)
        mid[ps] = old if best[1] is None else np.clip(best[1], dmin[ps], dmax[ps])

    def trials_for(c: list[int], frozen: set[int]) -> list[dict[int, int]]:
        """The whole ring to one level, or one piece to another level (``frozen``
        pieces kept as they are)."""
        free_c = [p for p in c if p not in frozen]
        out = [{p: int(min(max(lev, dmin[p]), dmax[p])) for p in free_c} for lev in range(R + 1)]
        out += [{p: lev} for p in free_c for lev in range(int(dmin[p]), int(dmax[p]) + 1)
                if lev != mid[p]]
        return [tr for tr in out if any(mid[p] != lev for p, lev in tr.items())]

    def best_move(c: list[int], frozen: set[int]) -> tuple[int, dict[int, int] | None]:
        """The trial that leaves the smallest cost around ``c`` (None: none lowers it)."""
        best = (cost(c), None)
        for tr in trials_for(c, frozen):
            old = {p: int(mid[p]) for p in tr}
            for p, lev in tr.items():
                mid[p] = lev
            total = cost(c)
            if total < best[0]:
                best = (total, tr)
            for p, lev in old.items():
                mid[p] = lev
        return best

    def lookahead(e: int) -> dict[int, int] | None:
        """A move that clears ring ``e`` at the price of rings it breaks, each then given
        its best move with the first move's pieces kept: the combined change with the
        smallest cost, if it lowers the cost of everything it touches."""
        c = cyc(e)
        best: tuple[int, dict[int, int] | None] = (0, None)
        for tr in trials_for(c, set()):
            old = {p: int(mid[p]) for p in tr}
            for p, lev in tr.items():
                mid[p] = lev
            if edge_cost(e) == 0:
                frozen = set(tr)
                for e2 in sorted(edges_of(list(tr)) - {e}):
                    if edge_cost(e2) == 0:
                        continue
                    _, tr2 = best_move(cyc(e2), frozen)
                    for p, lev in (tr2 or {}).items():
                        old.setdefault(p, int(mid[p]))
                        mid[p] = lev
                    frozen |= set(tr2 or {})
                scope = list(old)
                change = {p: int(mid[p]) for p in scope}
                after = cost(scope)
                for p, lev in old.items():
                    mid[p] = lev
                gain = after - cost(scope)
                if gain < best[0]:
                    best = (gain, change)
            for p, lev in old.items():
                mid[p] = lev
        return best[1]

    todo = [e for e in bad if edge_cost(e) > 0]
    moves = 0
    while todo and moves < max_moves:
        e = todo.pop(0)
        if edge_cost(e) == 0:
            continue
        _, move = best_move(cyc(e), set())
        if move is None:
            move = lookahead(e)
        moves += 1
        if move is None:
            continue
        for p, lev in move.items():
            mid[p] = lev
        for e2 in edges_of(list(move)):
            if e2 not in todo and edge_cost(e2) > 0:
                todo.append(e2)
        if edge_cost(e) > 0 and e not in todo:
            todo.append(e)
    return mid


def middle_layers(rings: Rings, faces: MidFaces, lo: NDArray[np.int64], up: NDArray[np.int64],
                  R: int, max_layers: int = 5) -> list[NDArray[np.int64]]:
    """Levels of the middle pieces, layer by layer from below, of the fewest layers (at
    most ``max_layers`` in all, lower and upper included) the slab needs; ``[]`` when two
    layers are manifold everywhere.

    One middle layer (:func:`middle_layer`) cannot always exist: a parent whose lower and
    upper pieces lie in two rings that need its middle piece at two different levels. The
    pinch is then left at the plane between two adjacent layers (1/3 or 2/3), and those
    two layers are what the middle-layer problem sees again: a layer inserted between
    them, chosen the same way, bridges it there (the other planes stay as they were).
    Pairs of adjacent layers are examined from below; each insertion re-examines the
    pair under the new layer first.
    """
    layers = [lo.astype(np.int64), up.astype(np.int64)]
    i = 0
    while i < len(layers) - 1 and len(layers) < max_layers:
        mid = middle_layer(rings, faces, layers[i], layers[i + 1], R)
        if mid is None:
            i += 1
        else:
            layers.insert(i + 1, mid)
    return layers[1:-1]
