"""Compiled inner loops of the vertex placement of :mod:`slicefem.meshing.improve`.

:func:`~slicefem.meshing.improve.optimise_worst` moves the vertices of an independent set
(no two share a tet) each to the best of many trial positions. Its first form moved every
vertex of the set to its next trial position at once and measured all their stars with
:func:`~slicefem.meshing.quality.min_dihedral_arrays`: every trial evaluated every star tet
in full. Here each vertex is searched on its own (its star holds no other vertex of the set,
so the result is the same) and a trial stops at the first star tet that already decides
it is no better. The angles are the bits of
:func:`~slicefem.meshing.quality.min_dihedral_arrays` (one formula,
:func:`slicefem.meshing.quality._tet_min_dihedral`), so the meshes are identical to the
array form's. The vertices of a set are searched in parallel (numba ``prange``; each one
writes only its own row, so the result does not depend on the threads).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from slicefem.meshing import quality

__all__ = ["directions", "greedy_colouring", "independent_set", "place", "try_positions"]

_KERNELS: dict = {}


def _tet_at(P, T, t, v, mv, p, nrm):  # noqa: ANN001, ANN202
    """Smallest dihedral angle of tet ``t`` with its vertex ``v`` at ``mv``; ``-1`` unless
    positive."""
    for a in range(4):
        u = T[t, a]
        if u == v:
            p[a, 0], p[a, 1], p[a, 2] = mv[0], mv[1], mv[2]
        else:
            p[a, 0], p[a, 1], p[a, 2] = P[u, 0], P[u, 1], P[u, 2]
    d, vol = quality._tet_min_dihedral(p, nrm)
    return d if vol > 0 else -1.0


def _star_trial(P, T, tt, lo, hi, first, v, mv, bq, bp, target, p, nrm):  # noqa: ANN001, ANN202
    """The star of ``v`` (tets ``tt[lo:hi]``) with ``v`` at ``mv``: ``(better, worst,
    shortfall, where the worst is)``. Better: the worst angle rises by more than ``1e-9``
    and the shortfall below ``target`` (sum of squared degrees) does not grow, or
    (``target > 0``) the worst angle is not lower and the shortfall shrinks by a relative
    ``1e-6``. A tet that is not positive counts ``-1``. The tet ``tt[first]`` (the worst
    at the best position so far) is tried first, then all in order (the shortfall summed
    in that order); stops at the first tet that rules the trial out."""
    d = _tet_at(P, T, tt[first], v, mv, p, nrm)
    if (d < bq - 1e-9) if target > 0 else not d > bq + 1e-9:
        return False, d, 0.0, first
    w = np.inf
    at = first
    pn = 0.0
    for j in range(lo, hi):
        d = _tet_at(P, T, tt[j], v, mv, p, nrm)
        if d < w:
            w, at = d, j
        if target > 0:
            if d < bq - 1e-9:
                return False, w, pn, at
            s = max(target - d, 0.0)
            pn += s * s
            if pn > bp:  # neither criterion can hold: the sum only grows
                return False, w, pn, at
        elif not d > bq + 1e-9:
            return False, w, pn, at
    if target > 0:
        ok = ((w > bq + 1e-9) and (pn <= bp)) or ((w >= bq - 1e-9) and (pn < bp * (1 - 1e-6)))
        return ok, w, pn, at
    return w > bq + 1e-9, w, pn, at


def _worst_tet(P, T, tt, lo, hi, v, p, nrm):  # noqa: ANN001, ANN202
    """Where in ``tt[lo:hi]`` the star of ``v``, as it is, has its worst tet."""
    w = np.inf
    at = lo
    for j in range(lo, hi):
        d = _tet_at(P, T, tt[j], v, P[v], p, nrm)
        if d < w:
            w, at = d, j
    return at


def _place_kernel(P, T, tt, off, vs, hv, dirs, steps, planar, best, best_q, best_p, target):  # noqa: ANN001, ANN202
    """Direct search of each vertex ``vs[i]`` (star ``tt[off[i]:off[i + 1]]``): at each
    step, every direction from the best position at the step's start, in order; ``best``,
    ``best_q``, ``best_p`` updated in place."""
    for i in prange(len(vs)):  # noqa: F821 - numba's, bound when compiled
        p = np.empty((4, 3))
        nrm = np.empty((4, 3))
        mv = np.empty(3)
        base = np.empty(3)
        v = vs[i]
        first = _worst_tet(P, T, tt, off[i], off[i + 1], v, p, nrm)
        for s in range(len(steps)):
            for d in range(3):
                base[d] = best[i, d]
            sh = steps[s] * hv[i]
            for k in range(dirs.shape[0]):
                for d in range(3):
                    mv[d] = base[d] + sh * dirs[k, d]
                if planar[i]:
                    mv[2] = P[v, 2]
                ok, w, pn, at = _star_trial(P, T, tt, off[i], off[i + 1], first, v, mv, best_q[i],
                                            best_p[i], target, p, nrm)
                if ok:
                    for d in range(3):
                        best[i, d] = mv[d]
                    best_q[i] = w
                    first = at
                    if target > 0:
                        best_p[i] = pn


def _try_kernel(P, T, tt, off, vs, trials, best, best_q, best_p, target):  # noqa: ANN001, ANN202
    """Each vertex ``vs[i]`` tried at ``trials[:, i]``, in order; ``best``, ``best_q``,
    ``best_p`` updated in place."""
    for i in prange(len(vs)):  # noqa: F821
        p = np.empty((4, 3))
        nrm = np.empty((4, 3))
        mv = np.empty(3)
        first = _worst_tet(P, T, tt, off[i], off[i + 1], vs[i], p, nrm)
        for k in range(trials.shape[0]):
            for d in range(3):
                mv[d] = trials[k, i, d]
            ok, w, pn, at = _star_trial(P, T, tt, off[i], off[i + 1], first, vs[i], mv, best_q[i],
                                        best_p[i], target, p, nrm)
            if ok:
                for d in range(3):
                    best[i, d] = mv[d]
                best_q[i] = w
                best_p[i] = pn
                first = at


def _independent_kernel(order, starts, vt_s, taken, out):  # noqa: ANN001, ANN202
    """Greedy: each vertex of ``order`` whose tets are all free takes them; returns how
    many were taken (written to ``out``)."""
    m = 0
    for v in order:
        free = True
        for j in range(starts[v], starts[v + 1]):
            if taken[vt_s[j]]:
                free = False
                break
        if free:
            for j in range(starts[v], starts[v + 1]):
                taken[vt_s[j]] = True
            out[m] = v
            m += 1
    return m


def _colouring_kernel(order, indptr, indices, colour):  # noqa: ANN001, ANN202
    """Each vertex of ``order``, in turn, takes the smallest colour none of its neighbours
    (``indices[indptr[v]:indptr[v + 1]]``) has."""
    used = np.zeros(indptr.shape[0] + 1, np.bool_)
    for v in order:
        for j in range(indptr[v], indptr[v + 1]):
            c = colour[indices[j]]
            if c >= 0:
                used[c] = True
        c = 0
        while used[c]:
            c += 1
        colour[v] = c
        for j in range(indptr[v], indptr[v + 1]):
            c2 = colour[indices[j]]
            if c2 >= 0:
                used[c2] = False


def _kernel(name: str):  # noqa: ANN202
    if not _KERNELS:
        import numba

        quality._jit_kernels()
        jit = numba.njit(cache=True, nogil=True)
        g = globals()
        g["prange"] = numba.prange
        for k in ("_tet_at", "_star_trial", "_worst_tet", "_independent_kernel", "_colouring_kernel"):
            g[k] = jit(g[k])
        for k in ("_place_kernel", "_try_kernel"):  # vertices of the set in parallel
            g[k] = numba.njit(cache=True, nogil=True, parallel=True)(g[k])
        _KERNELS.update(place=g["_place_kernel"], try_positions=g["_try_kernel"],
                        independent=g["_independent_kernel"], colouring=g["_colouring_kernel"])
    return _KERNELS[name]


def greedy_colouring(order: NDArray[np.int64], indptr: NDArray[np.int64], indices: NDArray[np.int64],
                     n: int) -> NDArray[np.int64]:
    """Colours of ``n`` vertices (``-1``: not in ``order``), each vertex of ``order`` in
    turn the smallest colour its neighbours in the graph (CSR ``indptr``, ``indices``) do
    not have: vertices of one colour share no edge."""
    colour = np.full(n, -1, np.int64)
    _kernel("colouring")(np.ascontiguousarray(order, np.int64), np.ascontiguousarray(indptr, np.int64),
                         np.ascontiguousarray(indices, np.int64), colour)
    return colour


def independent_set(order: NDArray[np.int64], starts: NDArray[np.int64], vt_s: NDArray[np.int64],
                    n_tets: int) -> NDArray[np.int64]:
    """The vertices of ``order`` taken greedily, in order, so that no two share a tet
    (``vt_s[starts[v]:starts[v + 1]]``: the tets of ``v``)."""
    out = np.empty(len(order), np.int64)
    m = _kernel("independent")(np.ascontiguousarray(order, np.int64), starts, vt_s,
                               np.zeros(n_tets, np.bool_), out)
    return out[:m]


def directions(n_dirs: int, seed: int) -> NDArray[np.float64]:
    """The search directions of :func:`place`: ``n_dirs`` random unit vectors (from
    ``seed``), then the six axis directions."""
    d = np.random.default_rng(seed).normal(size=(n_dirs, 3))
    return np.r_[d / np.linalg.norm(d, axis=1)[:, None], np.eye(3), -np.eye(3)]


def place(points: NDArray[np.float64], tets: NDArray[np.int64], tt: NDArray[np.int64],
          off: NDArray[np.int64], vs: NDArray[np.int64], hv: NDArray[np.float64],
          dirs: NDArray[np.float64], steps: NDArray[np.float64], planar: NDArray[np.bool_],
          best_q: NDArray[np.float64], best_p: NDArray[np.float64], target: float
          ) -> NDArray[np.float64]:
    """Best position of each vertex ``vs[i]`` of an independent set: from where it is, at
    each step ``s`` (of ``steps``) the moves ``s * hv[i] * dirs[k]`` from the best position
    so far, in order, ``z`` kept where ``planar[i]``; kept when :func:`_star_trial` says
    better. ``best_q`` (worst angle of each star now) and ``best_p`` (its shortfall) are
    updated in place; returns the positions (``(len(vs), 3)``)."""
    P = np.ascontiguousarray(points, np.float64)
    best = P[vs].copy()
    _kernel("place")(P, np.ascontiguousarray(tets, np.int64), tt, off, vs,
                     np.ascontiguousarray(hv, np.float64), np.ascontiguousarray(dirs, np.float64),
                     np.ascontiguousarray(steps, np.float64), np.ascontiguousarray(planar, np.bool_),
                     best, best_q, best_p, float(target))
    return best


def try_positions(points: NDArray[np.float64], tets: NDArray[np.int64], tt: NDArray[np.int64],
                  off: NDArray[np.int64], vs: NDArray[np.int64], trials: NDArray[np.float64],
                  best_q: NDArray[np.float64], best_p: NDArray[np.float64], target: float
                  ) -> NDArray[np.float64]:
    """Best position of each vertex ``vs[i]`` of an independent set among where it is and
    ``trials[k, i]`` (tried in order of ``k``, each against the best so far, by
    :func:`_star_trial`); ``best_q``, ``best_p`` updated in place as in :func:`place`."""
    P = np.ascontiguousarray(points, np.float64)
    best = P[vs].copy()
    _kernel("try_positions")(P, np.ascontiguousarray(tets, np.int64), np.ascontiguousarray(tt, np.int64),
                             np.ascontiguousarray(off, np.int64), np.ascontiguousarray(vs, np.int64),
                             np.ascontiguousarray(trials, np.float64), best, best_q, best_p,
                             float(target))
    return best
