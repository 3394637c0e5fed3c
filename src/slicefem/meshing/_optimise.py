"""Flips aimed at the worst dihedral angles, combined with the vertex smoothing.

Topological moves in the spirit of Klingner & Shewchuk ("Aggressive tetrahedral mesh
improvement", 2007), on the tets whose smallest dihedral angle is below a threshold:

- **edge removal**: the ring of ``m`` tets around an interior edge ``ab`` is replaced by
  the ``2 (m - 2)`` tets joining ``a`` and ``b`` to a triangulation of the ring's
  polygon, the best one found by a dynamic programme over the polygon (3-2 flips are the
  case ``m = 3``, 4-4 flips ``m = 4``);
- **2-3 face flips**: two tets sharing a face become three around the edge joining their
  apexes;
- **edge splits** (:func:`split_edges`): a new vertex on an edge that lies on no kept
  face, the tets around the edge halved, and the vertex then placed where the worst
  angle of its star is largest. The vertex is strictly inside one cell (every edge in a
  slice plane or on a boundary or interface is an edge of a kept face), so it is free.

A move is applied only when the worst angle among the tets it touches gets strictly
better, and every new tet is positive with ``6 V > 1e-10 L^3`` (``L`` its longest edge).
The geometry is never touched: a move never removes a *kept* face (boundary, interface,
slice-plane face; :func:`slicefem.meshing.improve.constraint_faces`). The tets a move
replaces are joined through faces that are not kept, so they lie in one cell of one
region, and its new faces lie inside them: the kept faces are the same set after.

:func:`optimise` alternates these flips with the dihedral-driven smoothing
(:func:`slicefem.meshing.improve.smooth_interior`, :func:`~slicefem.meshing.improve.optimise_worst`)
until a round gains nothing.

The hot loops are numba kernels (``cache=True``) on a tet adjacency (neighbour across the
face opposite each vertex) updated in place, with a free list for the slots of removed tets.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from slicefem.mesh import TET_FACES, TetMesh
from slicefem.meshing import _search
from slicefem.meshing.improve import _PLACE_STEPS, optimise_worst, smooth_interior
from slicefem.meshing.quality import min_dihedral_arrays, tet_quality_arrays
from slicefem.meshing.verify import TET_EDGES

__all__ = ["flip", "optimise", "refine", "split_edges"]

_MAX_RING = 12  # the largest edge ring tried (DP tables are sized for it)


def _face_keys(tri: NDArray[np.int64], n_points: int) -> NDArray:
    """One comparable key per face (vertex triples, in any order)."""
    s = np.sort(tri, axis=1)
    if n_points < 1 << 21:
        return (s[:, 0] << 42) | (s[:, 1] << 21) | s[:, 2]
    s = np.ascontiguousarray(s)
    return s.view(np.dtype((np.void, 24))).ravel()


def _adjacency(tets: NDArray[np.int64], n_points: int, kept: NDArray[np.int64]
               ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Neighbour across the face opposite each vertex (``-1``: none) and whether that face
    is kept (every face without a neighbour counts as kept)."""
    keys = _face_keys(tets[:, TET_FACES].reshape(-1, 3), n_points)
    order = np.argsort(keys, kind="stable")
    ks = keys[order]
    pair = np.flatnonzero(ks[1:] == ks[:-1])
    nb = np.full(len(keys), -1, np.int64)
    i, j = order[pair], order[pair + 1]
    nb[i], nb[j] = j // 4, i // 4
    keep = np.isin(keys, _face_keys(kept, n_points)) | (nb < 0)
    return nb.reshape(-1, 4), keep.reshape(-1, 4)


# ---------------------------------------------------------------------------- kernels
def _orient6(P, a, b, c, d):  # noqa: ANN001, ANN202
    """``6 V`` of the tet ``abcd`` (positive: ``det([b - a, c - a, d - a]) > 0``)."""
    ux, uy, uz = P[b, 0] - P[a, 0], P[b, 1] - P[a, 1], P[b, 2] - P[a, 2]
    vx, vy, vz = P[c, 0] - P[a, 0], P[c, 1] - P[a, 1], P[c, 2] - P[a, 2]
    wx, wy, wz = P[d, 0] - P[a, 0], P[d, 1] - P[a, 1], P[d, 2] - P[a, 2]
    return ux * (vy * wz - vz * wy) - uy * (vx * wz - vz * wx) + uz * (vx * wy - vy * wx)


def _normal(P, p, q, r, o):  # noqa: ANN001, ANN202
    """Unit normal of the face ``pqr`` pointing away from the vertex ``o``."""
    ux, uy, uz = P[q, 0] - P[p, 0], P[q, 1] - P[p, 1], P[q, 2] - P[p, 2]
    wx, wy, wz = P[r, 0] - P[p, 0], P[r, 1] - P[p, 1], P[r, 2] - P[p, 2]
    nx, ny, nz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
    ln = np.sqrt(nx * nx + ny * ny + nz * nz)
    if nx * (P[o, 0] - P[p, 0]) + ny * (P[o, 1] - P[p, 1]) + nz * (P[o, 2] - P[p, 2]) > 0:
        ln = -ln
    return nx / ln, ny / ln, nz / ln


def _quality(P, a, b, c, d):  # noqa: ANN001, ANN202
    """Smallest dihedral angle (degrees) of ``abcd``; ``-1`` unless clearly positive
    (``6 V > 1e-10 L^3``, ``L`` the longest edge)."""
    l2 = 0.0
    for u, v in ((a, b), (a, c), (a, d), (b, c), (b, d), (c, d)):
        l2 = max(l2, (P[u, 0] - P[v, 0]) ** 2 + (P[u, 1] - P[v, 1]) ** 2 + (P[u, 2] - P[v, 2]) ** 2)
    if not _orient6(P, a, b, c, d) > 1e-10 * l2 ** 1.5:
        return -1.0
    na, nb, nc, nd = (_normal(P, b, c, d, a), _normal(P, a, c, d, b), _normal(P, a, b, d, c),
                      _normal(P, a, b, c, d))
    cmax = -1.0
    for f, g in ((na, nb), (na, nc), (na, nd), (nb, nc), (nb, nd), (nc, nd)):
        cmax = max(cmax, -(f[0] * g[0] + f[1] * g[1] + f[2] * g[2]))
    return np.degrees(np.arccos(min(1.0, cmax)))


def _slot(T, i, v):  # noqa: ANN001, ANN202
    """Index of vertex ``v`` in tet ``i`` (``-1``: not there)."""
    for j in range(4):
        if T[i, j] == v:
            return j
    return -1


def _ring(T, N, K, t, a, b, ring, rtets):  # noqa: ANN001, ANN202
    """The tets around edge ``ab`` of tet ``t`` and their other vertices, in order; ``0``
    unless the ring closes within :data:`_MAX_RING` through faces that are not kept."""
    c = d = -1
    for j in range(4):
        w = T[t, j]
        if w != a and w != b:
            if c < 0:
                c = w
            else:
                d = w
    if K[t, _slot(T, t, d)]:  # the face abc closes the ring
        return 0
    ring[0], ring[1], rtets[0] = c, d, t
    m = 2
    cur, prev, last = t, c, d
    while True:
        j = _slot(T, cur, prev)
        if K[cur, j]:
            return 0
        nb = N[cur, j]
        if nb < 0:
            return 0
        e = -1
        for jj in range(4):
            w = T[nb, jj]
            if w != a and w != b and w != last:
                e = w
        if e == c:
            rtets[m - 1] = nb
            return m
        if m >= _MAX_RING:
            return 0
        rtets[m - 1] = nb
        ring[m] = e
        m += 1
        cur, prev, last = nb, last, e


def _edge_removal(P, a, b, ring, m, Qt, S):  # noqa: ANN001, ANN202
    """Best worst angle of the tets joining ``a`` and ``b`` to a triangulation of the ring
    polygon (dynamic programme; ``S[i, j]`` the apex over the chord ``ij``)."""
    for i in range(m - 1):
        Qt[i, i + 1] = 1e9
    for span in range(2, m):
        for i in range(m - span):
            j = i + span
            best, arg = -2.0, -1
            for k in range(i + 1, j):
                q = min(Qt[i, k], Qt[k, j])
                if q > best:
                    q = min(q, _quality(P, a, ring[i], ring[k], ring[j]),
                            _quality(P, b, ring[k], ring[i], ring[j]))
                if q > best:
                    best, arg = q, k
            Qt[i, j], S[i, j] = best, arg
    return Qt[0, m - 1]


def _face_flip(P, T, t, j, nb, new):  # noqa: ANN001, ANN202
    """The three tets of the 2-3 flip of the face of ``t`` opposite its vertex ``j``
    (shared with ``nb``) into ``new[:3]``: around the edge joining the two apexes."""
    d = T[t, j]
    f0, f1, f2 = T[t, (j + 1) % 4], T[t, (j + 2) % 4], T[t, (j + 3) % 4]
    if _orient6(P, f0, f1, f2, d) < 0:
        f1, f2 = f2, f1
    e = -1
    for jj in range(4):
        w = T[nb, jj]
        if w != f0 and w != f1 and w != f2:
            e = w
    new[0, 0], new[0, 1], new[0, 2], new[0, 3] = e, f1, f2, d
    new[1, 0], new[1, 1], new[1, 2], new[1, 3] = f0, e, f2, d
    new[2, 0], new[2, 1], new[2, 2], new[2, 3] = f0, f1, e, d


def _replace(P, T, N, K, R, Q, alive, stamp, free, state, old, n_old, new, n_new, region,  # noqa: ANN001, ANN202, PLR0913
             of_v, of_nb, of_k, now):
    """Replace the tets ``old[:n_old]`` (joined through faces that are not kept) by the
    tets ``new[:n_new]`` that fill the same space; neighbours and kept flags follow; the
    new tets and their neighbours are stamped ``now``."""
    n_of = 0
    for o in old[:n_old]:
        for j in range(4):
            nb = N[o, j]
            inside = False
            for o2 in old[:n_old]:
                if nb == o2:
                    inside = True
            if inside:
                continue
            x, y, z = T[o, (j + 1) % 4], T[o, (j + 2) % 4], T[o, (j + 3) % 4]
            of_v[n_of, 0], of_v[n_of, 1], of_v[n_of, 2] = min(x, y, z), max(x, y, z), x + y + z
            of_nb[n_of], of_k[n_of] = nb, K[o, j]
            n_of += 1
    for o in old[:n_old]:
        alive[o] = False
        free[state[1]] = o
        state[1] += 1
    slots = np.empty(n_new, np.int64)
    for s in range(n_new):
        if state[1] > 0:
            state[1] -= 1
            i = free[state[1]]
        else:
            i = state[0]
            state[0] += 1
        slots[s] = i
        for j in range(4):
            T[i, j] = new[s, j]
        R[i] = region
        alive[i] = True
        stamp[i] = now
        Q[i] = _quality(P, new[s, 0], new[s, 1], new[s, 2], new[s, 3])
    for s in range(n_new):
        i = slots[s]
        for j in range(4):
            x, y, z = T[i, (j + 1) % 4], T[i, (j + 2) % 4], T[i, (j + 3) % 4]
            lo, hi, sm = min(x, y, z), max(x, y, z), x + y + z
            found = False
            for f in range(n_of):
                if of_v[f, 0] == lo and of_v[f, 1] == hi and of_v[f, 2] == sm:
                    nb = of_nb[f]
                    N[i, j], K[i, j] = nb, of_k[f]
                    if nb >= 0:
                        stamp[nb] = now
                        for jj in range(4):
                            w = T[nb, jj]
                            if w != x and w != y and w != z:
                                N[nb, jj] = i
                    found = True
                    break
            if not found:
                for s2 in range(n_new):
                    i2 = slots[s2]
                    if s2 != s and _slot(T, i2, x) >= 0 and _slot(T, i2, y) >= 0 and _slot(T, i2, z) >= 0:
                        N[i, j], K[i, j] = i2, False
                        found = True
                        break
            if not found:
                return False
    return True


def _flip_kernel(P, T, N, K, R, Q, alive, stamp, free, state, below, max_passes):  # noqa: ANN001, ANN202
    """Edge removals and 2-3 flips on the tets below ``below`` degrees, best move per tet,
    until a pass applies none; after the first pass only the tets a move made or touched
    (``stamp``) are looked at. ``state``: slots used, free slots, moves, status (1: out of
    room, 2: inconsistent adjacency), passes done."""
    ring = np.empty(_MAX_RING + 1, np.int64)
    rtets = np.empty(_MAX_RING + 1, np.int64)
    best_ring = np.empty(_MAX_RING + 1, np.int64)
    best_rt = np.empty(_MAX_RING + 1, np.int64)
    Qt = np.empty((_MAX_RING + 1, _MAX_RING + 1))
    S = np.zeros((_MAX_RING + 1, _MAX_RING + 1), np.int64)
    new = np.empty((2 * _MAX_RING, 4), np.int64)
    old = np.empty(_MAX_RING + 1, np.int64)
    of_v = np.empty((4 * _MAX_RING + 4, 3), np.int64)
    of_nb = np.empty(4 * _MAX_RING + 4, np.int64)
    of_k = np.empty(4 * _MAX_RING + 4, np.bool_)
    stack = np.empty(2 * _MAX_RING, np.int64)
    cap = T.shape[0]
    while state[4] < max_passes:
        now = state[4]
        moved = 0
        t = 0
        while t < state[0]:
            if not alive[t] or Q[t] >= below or stamp[t] < now - 1:
                t += 1
                continue
            if state[0] + 2 * _MAX_RING > cap:
                state[3] = 1
                return
            # The best move around this tet: edge removal on its 6 edges, 2-3 on its 4 faces.
            best_q, kind, ea, eb, bm, fj = -1.0, 0, -1, -1, 0, -1
            for i in range(4):
                for j in range(i + 1, 4):
                    a, b = T[t, i], T[t, j]
                    m = _ring(T, N, K, t, a, b, ring, rtets)
                    if m < 3:
                        continue
                    if _orient6(P, a, b, ring[0], ring[1]) < 0:
                        a, b = b, a
                    worst = 1e9
                    for r in range(m):
                        worst = min(worst, Q[rtets[r]])
                    q = _edge_removal(P, a, b, ring, m, Qt, S)
                    if q > worst + 1e-9 and q > best_q:
                        best_q, kind, ea, eb, bm = q, 1, a, b, m
                        best_ring[:m] = ring[:m]
                        best_rt[:m] = rtets[:m]
            for j in range(4):
                nb = N[t, j]
                if K[t, j] or nb < 0 or not alive[nb]:
                    continue
                _face_flip(P, T, t, j, nb, new)
                q = 1e9
                for r in range(3):
                    q = min(q, _quality(P, new[r, 0], new[r, 1], new[r, 2], new[r, 3]))
                worst = min(Q[t], Q[nb])
                if q > worst + 1e-9 and q > best_q:
                    best_q, kind, fj = q, 2, j
            if kind == 0:
                t += 1
                continue
            if kind == 1:
                m = bm
                _edge_removal(P, ea, eb, best_ring, m, Qt, S)
                n_new = 0
                top = 0
                stack[0], stack[1] = 0, m - 1
                top = 2
                while top > 0:
                    j2, i2 = stack[top - 1], stack[top - 2]
                    top -= 2
                    k = S[i2, j2]
                    new[n_new, 0], new[n_new, 1], new[n_new, 2], new[n_new, 3] = \
                        ea, best_ring[i2], best_ring[k], best_ring[j2]
                    new[n_new + 1, 0], new[n_new + 1, 1], new[n_new + 1, 2], new[n_new + 1, 3] = \
                        eb, best_ring[k], best_ring[i2], best_ring[j2]
                    n_new += 2
                    if k - i2 > 1:
                        stack[top], stack[top + 1] = i2, k
                        top += 2
                    if j2 - k > 1:
                        stack[top], stack[top + 1] = k, j2
                        top += 2
                old[:m] = best_rt[:m]
                n_old = m
            else:
                nb = N[t, fj]
                _face_flip(P, T, t, fj, nb, new)
                n_new = 3
                old[0], old[1] = t, nb
                n_old = 2
            if not _replace(P, T, N, K, R, Q, alive, stamp, free, state, old, n_old, new, n_new, R[t],
                            of_v, of_nb, of_k, now):
                state[3] = 2
                return
            moved += 1
            state[2] += 1
            # ``t`` is dead now (or reused by a new tet): look at this slot again.
        state[4] += 1
        if moved == 0:
            break


_KERNELS: dict = {}


def _kernel():
    if not _KERNELS:
        import numba

        jit = numba.njit(cache=True, nogil=True)
        g = globals()
        for name in ("_orient6", "_normal", "_quality", "_slot", "_ring", "_edge_removal", "_face_flip", "_replace",
                     "_flip_kernel"):
            g[name] = jit(g[name])
        _KERNELS["flip"] = g["_flip_kernel"]
    return _KERNELS["flip"]


# ---------------------------------------------------------------------------- API
def flip(mesh: TetMesh, kept: NDArray[np.int64], *, below: float = 40.0, passes: int = 8
         ) -> tuple[TetMesh, int]:
    """Edge removals and 2-3 flips that raise the worst dihedral angle locally.

    Parameters
    ----------
    mesh : TetMesh
        Positive tets.
    kept : (f, 3) int
        Faces no move may remove (e.g. :func:`slicefem.meshing.improve.constraint_faces`);
        faces without a neighbour are always kept.
    below : float, default: 40
        Only tets whose smallest dihedral angle (degrees) is below this start a move.
    passes : int, default: 8
        Sweeps over the poor tets (stops early when one applies no move).

    Returns
    -------
    (TetMesh, int)
        The mesh (same points, regions as before; no cell data) and the number of moves.
    """
    kernel = _kernel()
    P = np.ascontiguousarray(mesh.points, np.float64)
    nb, keep = _adjacency(mesh.tets, mesh.n_points, np.asarray(kept, np.int64).reshape(-1, 3))
    n = mesh.n_tets
    T, N, K, R = mesh.tets.copy(), nb, keep, np.asarray(mesh.region).copy()
    Q = min_dihedral_arrays(P, T)[0]
    alive = np.ones(n, bool)
    stamp = np.full(n, -1, np.int64)
    free = np.empty(0, np.int64)
    state = np.array([n, 0, 0, 0, 0], np.int64)
    while True:
        cap = max(int(1.25 * state[0]) + 4 * _MAX_RING + 64, len(T))
        grow = cap - len(T)
        T = np.r_[T, np.zeros((grow, 4), np.int64)]
        N = np.r_[N, np.full((grow, 4), -1, np.int64)]
        K = np.r_[K, np.zeros((grow, 4), bool)]
        R = np.r_[R, np.zeros(grow, R.dtype)]
        Q = np.r_[Q, np.full(grow, np.inf)]
        alive = np.r_[alive, np.zeros(grow, bool)]
        stamp = np.r_[stamp, np.zeros(grow, np.int64)]
        free = np.r_[free, np.zeros(grow + _MAX_RING, np.int64)]
        state[3] = 0
        kernel(P, T, N, K, R, Q, alive, stamp, free, state, float(below), int(passes))
        if state[3] == 2:  # pragma: no cover - a bug, never a result
            raise RuntimeError("flip: the tet adjacency became inconsistent")
        if state[3] == 0:
            break
    live = alive[:state[0]]
    out = TetMesh(mesh.points, T[:state[0]][live], R[:state[0]][live], mesh.region_names,
                  mesh.point_data)
    return out, int(state[2])


#: Edge keys ``min * _KEY + max``: one base for every point count (splits add points).
_KEY = np.int64(1) << 31


def split_edges(mesh: TetMesh, kept: NDArray[np.int64], *, below: float = 30.0, rounds: int = 4,
                margin: float = 1e-6, max_new: int | None = None, rr_floor: float = 0.1,
                n_dirs: int = 48, seed: int = 0) -> tuple[TetMesh, int]:
    """Edge splits that raise the worst dihedral angle locally.

    Each round takes the edges of the tets below ``below`` degrees that lie on no kept
    face, worst ring first (the ring: the tets around the edge), as a set whose rings
    share no tet. Each edge gets a vertex at its midpoint, every ring tet is halved, and
    the vertex is placed by the direct search of
    :func:`~slicefem.meshing.improve.optimise_worst` (its star: the halves). A split is
    kept only where its star's worst angle ends above the ring's worst before; an edge
    whose split was refused is not tried again in this call.

    The new vertices lie strictly inside one cell: an edge in a slice plane, on the
    boundary or on an interface is an edge of a kept face (no tet straddles a plane),
    and the ring's tets are joined through faces that contain the edge, so they are of
    one region. The kept faces are the same set after.

    Parameters
    ----------
    mesh : TetMesh
        Positive tets.
    kept : (f, 3) int
        Faces whose edges are not split (:func:`slicefem.meshing.improve.constraint_faces`).
    below : float, default: 30
        Only the edges of tets below this (degrees) are tried.
    rounds : int, default: 4
        Rounds at most (stops early when one keeps no split).
    margin : float, default: 1e-6
        A split is kept when its star's worst angle ends more than this (degrees) above
        the ring's worst before.
    max_new : int, optional
        At most this many tets added in all (a split adds as many as its ring has), the
        worst rings first; no limit by default.
    rr_floor : float, default: 0.1
        The dihedral angles alone would take needles (good angles, a poor radius ratio):
        a split is also refused where its star's worst radius ratio ends below both this
        and the ring's worst before.

    Returns
    -------
    (TetMesh, int)
        The mesh (old points first, then the new ones, free to move; regions carried; no
        cell data) and the number of points added.
    """
    pts, tets = mesh.points, mesh.tets
    reg = np.asarray(mesh.region)
    kept = np.asarray(kept, np.int64).reshape(-1, 3)
    ekey = lambda a, b: np.minimum(a, b) * _KEY + np.maximum(a, b)  # noqa: E731
    kept_e = np.unique(ekey(kept[:, [0, 1, 2]], kept[:, [1, 2, 0]]))
    dirs = _search.directions(n_dirs, seed)
    refused = np.zeros(0, np.int64)
    n0 = len(pts)
    for _ in range(rounds):
        d = min_dihedral_arrays(pts, tets)[0]
        bad = d < below
        if not bad.any():
            break
        keys = ekey(tets[:, TET_EDGES[:, 0]], tets[:, TET_EDGES[:, 1]])  # (t, 6)
        cand = np.unique(keys[bad])
        cand = cand[~np.isin(cand, kept_e) & ~np.isin(cand, refused)]
        if len(cand) == 0:
            break
        flat = keys.ravel()
        hit = np.flatnonzero(np.isin(flat, cand))
        hit = hit[np.argsort(flat[hit], kind="stable")]
        ring_t = hit // 6  # the rings, candidate by candidate (cand is sorted)
        starts = np.searchsorted(flat[hit], np.r_[cand, np.iinfo(np.int64).max])
        worst = np.minimum.reduceat(d[ring_t], starts[:-1])
        order = np.argsort(worst, kind="stable")
        sel = _search.independent_set(order, starts, ring_t, len(tets))  # worst first
        cnt = starts[sel + 1] - starts[sel]
        if max_new is not None:
            room = np.cumsum(cnt) <= max_new - (len(tets) - len(mesh.tets))
            sel, cnt = sel[room], cnt[room]
            if len(sel) == 0:
                break
        owner = np.repeat(np.arange(len(sel)), cnt)
        rt = ring_t[np.repeat(starts[sel], cnt) + np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)]
        a, b = cand[sel] // _KEY, cand[sel] % _KEY
        n = len(pts)
        mid = n + owner
        t = tets[rt]
        halves = np.concatenate([np.where(t == a[owner, None], mid[:, None], t),
                                 np.where(t == b[owner, None], mid[:, None], t)])
        h_owner = np.r_[owner, owner]
        P = np.r_[pts, 0.5 * (pts[a] + pts[b])]
        order_h = np.argsort(h_owner, kind="stable")
        off = np.r_[0, np.cumsum(2 * cnt)]
        q = np.full(len(sel), np.inf)
        np.minimum.at(q, h_owner, min_dihedral_arrays(P, halves)[0])
        el = np.linalg.norm(P[halves[:, 0]] - P[halves[:, 1]], axis=1)
        hv = np.bincount(h_owner, weights=el, minlength=len(sel)) / (2 * cnt)
        vs = n + np.arange(len(sel))
        P[vs] = _search.place(P, np.r_[tets, halves], len(tets) + order_h, off, vs, hv, dirs,
                              _PLACE_STEPS, np.zeros(len(sel), bool), q, np.zeros(len(sel)), 0.0)
        after = tet_quality_arrays(P, halves)
        q_after = np.full(len(sel), np.inf)
        np.minimum.at(q_after, h_owner, after["min_dihedral"])
        rr = np.full(len(sel), np.inf)
        np.minimum.at(rr, owner, tet_quality_arrays(pts, t)["radius_ratio"])
        rr_after = np.full(len(sel), np.inf)
        np.minimum.at(rr_after, h_owner, after["radius_ratio"])
        ok = (q_after > worst[sel] + margin) & (rr_after >= np.minimum(rr, rr_floor))
        refused = np.r_[refused, cand[sel[~ok]]]
        if not ok.any():
            break
        renum = np.full(len(sel), -1)
        renum[ok] = n + np.arange(int(ok.sum()))
        drop = np.zeros(len(tets), bool)
        drop[rt[ok[owner]]] = True
        keep_h = ok[h_owner]
        new_t = halves[keep_h]
        new_t = np.where(new_t >= n, renum[np.maximum(new_t - n, 0)], new_t)
        tets = np.r_[tets[~drop], new_t]
        reg = np.r_[reg[~drop], reg[np.r_[rt, rt]][keep_h]]
        pts = np.r_[pts, P[vs[ok]]]
    out = TetMesh(pts, tets, reg, mesh.region_names)
    return out, len(pts) - n0


def optimise(mesh: TetMesh, kept: NDArray[np.int64], fixed: NDArray[np.bool_], *,
             planar: NDArray[np.bool_] | None = None, rounds: int = 4, below: float = 40.0,
             sweeps: int = 2, tail: float = 30.0) -> TetMesh:
    """Flips and smoothing in rounds, until a round raises neither the worst dihedral
    angle nor its 1st percentile; then the tail below ``tail`` degrees.

    Each round: :func:`flip`, then :func:`slicefem.meshing.improve.smooth_interior`
    (target 30°) and :func:`~slicefem.meshing.improve.optimise_worst`. Neither step
    lowers the worst angle; points move only where ``fixed`` is false (``planar``: in
    their ``z`` plane).

    The tail: the movable vertices of every tet below ``tail`` placed by
    :func:`~slicefem.meshing.improve.optimise_worst` with the star's shortfall below
    ``tail`` as second criterion (``2 rounds`` rounds), then, while the 1st percentile
    rises and the worst angle does not fall, :func:`flip` and that placing again (at most
    ``rounds - 1`` times). Measured on the eight small cases cone, lattice_shift,
    two_to_two, square_circle, offset_circles, y_split, merge, far_coordinates (the
    mesher's output of :func:`slicefem.meshing.improve.improve`, jitter seeds 20261212
    and 7): the 1st percentile up by 0.06 to 1.27 deg, no worst angle lower. ``tail=0``:
    no tail step.

    Parameters
    ----------
    mesh : TetMesh
    kept : (f, 3) int
        Faces no flip may remove.
    fixed, planar : (n_points,) bool
        As in :func:`~slicefem.meshing.improve.smooth_interior`.
    rounds, below, sweeps : int, float, int
        Rounds at most; the flip threshold (degrees); smoothing sweeps per round.
    tail : float, default: 30
        The dihedral angle (degrees) below which the tail step lifts tets.

    Returns
    -------
    TetMesh
    """
    def stats(m: TetMesh) -> tuple[float, float]:
        d = min_dihedral_arrays(m.points, m.tets)[0]
        return float(d.min()), float(np.percentile(d, 1))

    cur, best = mesh, stats(mesh)
    for _ in range(rounds):
        m, moves = flip(cur, kept, below=below)
        m = smooth_interior(m, fixed, sweeps=sweeps, planar=planar, target=30.0)
        m = optimise_worst(m, fixed, planar=planar, rounds=sweeps)
        s = stats(m)
        if not (s[0] > best[0] + 1e-9 or (s[0] >= best[0] - 1e-9 and s[1] > best[1] + 1e-9)):
            if s[0] >= best[0] - 1e-9 and moves:
                cur = m
            break
        cur, best = m, s
    if tail <= 0:
        return cur
    cur = optimise_worst(cur, fixed, planar=planar, rounds=2 * rounds, below=tail, target=tail)
    best = stats(cur)
    for _ in range(rounds - 1):
        m, moves = flip(cur, kept, below=below)
        if not moves:
            break
        m = optimise_worst(m, fixed, planar=planar, rounds=rounds, below=tail, target=tail)
        s = stats(m)
        if not (s[0] >= best[0] - 1e-9 and s[1] > best[1] + 1e-9):
            break
        cur, best = m, s
    return cur


def _unneedle(m: TetMesh, ref: TetMesh, floor: float, tries: int = 6) -> TetMesh | None:
    """``m`` with the moved vertices of its tets of radius ratio below ``floor`` put
    back where they are in ``ref`` (same points, other tets: flips in between), again
    while that leaves such tets, ``tries`` times at most. None where some remain with no
    moved vertex, or a tet is not positive."""
    if m.n_points != ref.n_points:
        return None
    P = m.points.copy()
    for _ in range(tries):
        bad = tet_quality_arrays(P, m.tets)["radius_ratio"] < floor
        if not bad.any():
            out = TetMesh(P, m.tets, m.region, m.region_names)
            return out if (out.volumes > 0).all() else None
        vs = np.unique(m.tets[bad])
        vs = vs[(P[vs] != ref.points[vs]).any(axis=1)]
        if len(vs) == 0:
            return None
        P[vs] = ref.points[vs]
    return None


def refine(mesh: TetMesh, kept: NDArray[np.int64], fixed: NDArray[np.bool_], *,
           planar: NDArray[np.bool_] | None = None, below: float = 25.0, cycles: int = 2,
           rounds: int = 4, growth: float | None = None, rr_floor: float = 0.1) -> TetMesh:
    """Cycles of :func:`split_edges` (edges of the tets below ``below`` degrees) and
    :func:`optimise` on the result, while a cycle raises the worst dihedral angle or,
    with the worst not lower, its 1st percentile. The new points are free (``fixed``,
    ``planar`` false); the kept faces are untouched (:func:`split_edges`). ``growth``
    caps the tets the splits add over all cycles at that fraction of ``mesh``'s count
    (the worst rings split first; the flips after change the count a little either way).

    The flips and smoothing seek dihedral angles only and can leave needles: where they
    take the worst radius ratio below both ``rr_floor`` and ``mesh``'s worst, the vertices
    of the needles that moved go back to where the splits put them (:func:`_unneedle`),
    and the cycle keeps that or, where it is not better or the needles came from flips,
    the splits alone (they guard the radius ratio themselves, :func:`split_edges`).

    Returns the best mesh of the cycles (``mesh`` itself when none gained).
    """
    def stats(m: TetMesh) -> tuple[float, float, float]:
        q = tet_quality_arrays(m.points, m.tets)
        d = q["min_dihedral"]
        return float(d.min()), float(np.percentile(d, 1)), float(q["radius_ratio"].min())

    def better(s: tuple[float, float, float], b: tuple[float, float, float]) -> bool:
        return s[2] >= floor and (s[0] > b[0] + 1e-9 or (s[0] >= b[0] - 1e-9 and s[1] > b[1] + 1e-9))

    planar = np.zeros(mesh.n_points, bool) if planar is None else planar
    cur, best = mesh, stats(mesh)
    floor = min(best[2], rr_floor)
    budget = None if growth is None else int(growth * mesh.n_tets)
    for _ in range(cycles):
        if budget is not None and budget <= 0:
            break
        split, added = split_edges(cur, kept, below=below, max_new=budget, rr_floor=rr_floor)
        if budget is not None:
            budget -= split.n_tets - cur.n_tets
        if not added:
            break
        fixed = np.r_[fixed, np.zeros(added, bool)]
        planar = np.r_[planar, np.zeros(added, bool)]
        m = optimise(split, kept, fixed, planar=planar, rounds=rounds)
        s = stats(m)
        if s[2] < floor:
            back = _unneedle(m, split, floor)
            m, s = split, stats(split)
            if back is not None and better(sb := stats(back), s):
                m, s = back, sb
        if not better(s, best):
            break
        cur, best = m, s
    return cur
