"""Optional geometric improvement of a reconstruction (spec §4.6), vectorised.

The cut vertices of a two-layer slab sit at mid-slab on their cross edge ``(a, b)``, so
floors and ceilings that end between two slices (crotches, the ends of holes, the parts of
a cut tet kept on one side) come out flat at mid-slab. Here each cut vertex on a surface whose
cross edge crosses the surface of one nested solid ``U_j`` (one end strictly inside, the
other strictly outside) moves along the edge to the zero of the linear interpolation of
the signed 2D distances to that surface, ``λ = φ_k(a) / (φ_k(a) - φ_{k+1}(b))``, clamped
to ``[0.2, 0.8]`` (shape-based interpolation between the two sections). Only such
vertices move, each strictly between the slices, so the slice sections and the topology
stay as they are; a move is kept only if every tet at the vertex keeps a positive
orientation (exact sign where the float sign is uncertain).

Measured against the phantoms' exact solids between their first and last slice: the
volume errors of y_branch (-0.32 % -> -0.30 %), sphere, cone, torus_standing and the
tooth's pulp (-1.28 % -> +0.04 %) shrink; the tooth's thin enamel shell gets worse
(-0.62 % -> -2.7 %: shape-based interpolation thins slanted thin layers), hence opt-in.
"""

from __future__ import annotations

import numpy as np
import shapely
from numpy.typing import NDArray

from slicefem.contours import Slice
from slicefem.mesh import TET_FACES
from slicefem.meshing._classify import CONTOUR, EXTERNAL, INTERNAL

__all__ = ["LAMBDA_RANGE", "move_cut_vertices", "target_lambda"]

#: Range of the moved cut vertices' λ along their cross edge.
LAMBDA_RANGE = (0.2, 0.8)


def _signed(cls: NDArray[np.int8]) -> NDArray[np.int64]:
    """+1 inside, 0 on the contour, -1 outside (per level and vertex)."""
    return np.where(cls == INTERNAL, 1, np.where(cls == EXTERNAL, -1, 0))


def _level_boundary(sl: Slice, j: int) -> shapely.MultiLineString | None:
    """The loops of one slice that bound nested solid ``U_j`` (regions ``>= j``)."""
    fill = np.asarray(sl.fill)
    parent = np.asarray(sl.parent)
    inside = fill
    outside = np.where(parent >= 0, fill[np.maximum(parent, 0)], 0)
    sel = (np.minimum(inside, outside) < j) & (j <= np.maximum(inside, outside))
    loops = [np.r_[lp, lp[:1]] for lp, s in zip(sl.loops, sel) if s]
    return shapely.MultiLineString(loops) if loops else None


def target_lambda(slice_a: Slice, slice_b: Slice, xa: NDArray[np.float64],
                  xb: NDArray[np.float64], cls_a: NDArray[np.int8],
                  cls_b: NDArray[np.int8]) -> NDArray[np.float64]:
    """Where the cut vertex of each cross edge ``(a, b)`` should go, as λ from ``a``.

    Parameters
    ----------
    slice_a, slice_b : Slice
        The slices of ``a`` (slice k) and ``b`` (slice k+1).
    xa, xb : (n, 2) float
        The edges' end points.
    cls_a, cls_b : (R, n) int8
        Their classes per nested solid (internal / contour / external).

    Returns
    -------
    (n,) float
        The zero of the linearly interpolated signed distance to the one surface the edge
        crosses (one end strictly inside, the other strictly outside), clamped to
        :data:`LAMBDA_RANGE`; NaN where it crosses several (one vertex cannot follow
        two) or none. An end on the contour counts as none: the zero is that end, and
        clamped to 0.2 or 0.8 it is no estimate (measured: the sphere and torus phantoms
        came out further from their volumes with those moves, closer without).
    """
    sa, sb = _signed(cls_a), _signed(cls_b)
    cross = sa * sb < 0
    one = cross.sum(0) == 1
    lam = np.full(len(xa), np.nan)
    for j in range(cls_a.shape[0]):
        i = np.flatnonzero(one & cross[j])
        if not len(i):
            continue
        da = db = np.zeros(len(i))
        ba, bb = _level_boundary(slice_a, j + 1), _level_boundary(slice_b, j + 1)
        if ba is not None:
            da = sa[j, i] * shapely.distance(shapely.points(xa[i]), ba)
        if bb is not None:
            db = sb[j, i] * shapely.distance(shapely.points(xb[i]), bb)
        den = da - db
        ok = den != 0
        lam[i[ok]] = np.clip(da[ok] / den[ok], *LAMBDA_RANGE)
    return lam


def _orient_signs(p: NDArray[np.float64]) -> NDArray[np.int64]:
    """Sign of ``det[p1-p0, p2-p0, p3-p0]`` of ``(m, 4, 3)`` tets: the float sign where
    Shewchuk's error bound (A) makes it certain, else the exact sign."""
    from slicefem.meshing.verify import _exact_orient

    a, b, c = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]
    det = np.einsum("ij,ij->i", a, np.cross(b, c))
    perm = (np.abs(a[:, 0]) * (np.abs(b[:, 1] * c[:, 2]) + np.abs(b[:, 2] * c[:, 1]))
            + np.abs(a[:, 1]) * (np.abs(b[:, 0] * c[:, 2]) + np.abs(b[:, 2] * c[:, 0]))
            + np.abs(a[:, 2]) * (np.abs(b[:, 0] * c[:, 1]) + np.abs(b[:, 1] * c[:, 0])))
    eps = np.finfo(float).eps
    out = np.sign(det).astype(np.int64)
    unsure = ~(np.abs(det) > 8.0 * (7.0 + 56.0 * eps) * eps * perm)
    for i in np.flatnonzero(unsure):
        out[i] = _exact_orient(p[i])
    return out


def _on_surface(tets: NDArray[np.int64], region: NDArray[np.int64],
                pos: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Which of the candidate vertices (``pos >= 0``) lie on the boundary of the mesh or
    on an interface between two regions, from the tets at them only (every face at a
    candidate is a face of tets at it)."""
    f = tets[:, TET_FACES].reshape(-1, 3)
    reg = np.repeat(region, 4)
    at = (pos[f] >= 0).any(1)
    f, reg = np.sort(f[at], axis=1), reg[at]
    o = np.lexsort((f[:, 2], f[:, 1], f[:, 0]))
    f, reg = f[o], reg[o]
    first = np.flatnonzero(np.r_[True, (f[1:] != f[:-1]).any(1)])
    cnt = np.diff(np.r_[first, len(f)])
    surf = (cnt == 1) | (np.minimum.reduceat(reg, first) != np.maximum.reduceat(reg, first))
    out = np.zeros(int(pos.max()) + 1, bool)
    v = f[np.repeat(surf, cnt)].ravel()
    out[pos[v][pos[v] >= 0]] = True
    return out


def move_cut_vertices(points: NDArray[np.float64], tets: NDArray[np.int64],
                      region: NDArray[np.int64], ids: NDArray[np.int64],
                      pa: NDArray[np.float64], pb: NDArray[np.float64],
                      lam: NDArray[np.float64]) -> dict[str, int]:
    """Move vertex ``ids[i]`` to ``pa[i] + lam[i] (pb[i] - pa[i])``, in place on ``points``,
    where it lies on a surface (the boundary, or an interface between two ``region``
    ids: elsewhere a move changes no shape, only the tets) and every tet at it stays
    positively oriented.

    All moves are tried together; the vertices of a tet that comes out non-positive are
    put back, and the tets at the moved ones checked again until none is (it ends: the
    set of moves only shrinks, and the unmoved mesh is valid).

    Returns
    -------
    dict
        ``{"candidates", "moved", "rejected"}``: candidates on a surface, moved, put back.
    """
    out = {"candidates": 0, "moved": 0, "rejected": 0}
    if len(ids) == 0:
        return out
    pos = np.full(len(points), -1, np.int64)
    pos[ids] = np.arange(len(ids))
    inc = np.flatnonzero((pos[tets] >= 0).any(1))
    keep = _on_surface(tets[inc], region[inc], pos)
    ids, pa, pb, lam = ids[keep], pa[keep], pb[keep], lam[keep]
    n = len(ids)
    out["candidates"] = int(n)
    if n == 0:
        return out
    new = pa + lam[:, None] * (pb - pa)
    pos[:] = -1
    pos[ids] = np.arange(n)
    inc = inc[(pos[tets[inc]] >= 0).any(1)]
    T = tets[inc]
    at = pos[T]                                   # (t, 4) index into ids, -1 elsewhere
    accept = np.ones(n, bool)
    check = np.ones(len(T), bool)
    while check.any():
        rows = np.flatnonzero(check)
        p = points[T[rows]].copy()
        moved = (at[rows] >= 0) & accept[np.maximum(at[rows], 0)]
        p[moved] = new[at[rows][moved]]
        bad = rows[_orient_signs(p) <= 0]
        if not len(bad):
            break
        back = np.unique(at[bad][at[bad] >= 0])
        back = back[accept[back]]
        accept[back] = False
        # the tets at a vertex put back: the others among their vertices may stay moved
        check = np.isin(at, back).any(1)
    points[ids[accept]] = new[accept]
    out["moved"] = int(accept.sum())
    out["rejected"] = int(n - accept.sum())
    return out
