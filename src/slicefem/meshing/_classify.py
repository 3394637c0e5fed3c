"""Classification of slice simplices and of slab tetrahedra (spec §1.3–§1.8, §3).

Class codes ``EXTERNAL = 0``, ``CONTOUR = 1``, ``INTERNAL = 2`` are given for the
*nested solids* ``U_j = {region id >= j}``, ``j = 1..R`` (row ``j - 1`` of every table):
``U_1`` is the union of all labels, ``U_R`` the last label alone. Reconstructing every
``U_j`` with the same slab triangulation and cut planes gives nested solids; region ``j``
is ``U_j \\ U_{j+1}``, so materials share their interfaces and never overlap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray

from slicefem.contours import Slice
from slicefem.meshing._graph import components

__all__ = ["EXTERNAL", "CONTOUR", "INTERNAL", "SliceClasses", "classify_slice", "edge_keys",
           "nested_solids"]

EXTERNAL, CONTOUR, INTERNAL = 0, 1, 2
_EDGES = np.array([[0, 1], [1, 2], [2, 0]])


def edge_keys(e: NDArray[np.int64], n: int) -> NDArray[np.int64]:
    """Keys of undirected edges ``(k, 2)`` on ``n`` vertices."""
    return np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])


def tri_keys(t: NDArray[np.int64], n: int, presorted: bool = False) -> NDArray[np.int64]:
    """Keys of unordered triangles ``(k, 3)`` on ``n`` vertices (``n**3 < 2**63``);
    ``presorted``: each row of ``t`` is already in increasing order."""
    s = t if presorted else np.sort(t, axis=1)
    return (s[:, 0] * n + s[:, 1]) * n + s[:, 2]


@dataclass(frozen=True, slots=True)
class SliceClasses:
    """Classes of the simplices of one slice triangulation (local vertex indices).

    Attributes
    ----------
    n : int
        Number of vertices.
    tri : (t, 3) int
        Triangles.
    tri_key : (t,) int
        Sorted keys of ``tri`` (``tri`` is stored in key order).
    tri_fill : (t,) int
        Region id of each triangle (0 = void).
    edge_key : (e,) int
        Sorted keys of the edges.
    tri_cls, edge_cls, vert_cls : (R, ·) int8
        Class codes; row ``j - 1`` for the nested solid ``U_j``.
    vert_blob : (R, n) int
        Connected component ("blob") of ``U_j`` at each vertex, -1 outside ``U_j``.
    n_blobs : list of int
        Blobs per level.
    blob_polygons : list of lists of shapely geometry
        The polygon of each blob, per level.
    missing : (k, 2) int
        Contour sub-edges that are not edges of the triangulation (must be empty).
    """

    n: int
    tri: NDArray[np.int64]
    tri_key: NDArray[np.int64]
    tri_fill: NDArray[np.int64]
    edge_key: NDArray[np.int64]
    tri_cls: NDArray[np.int8]
    edge_cls: NDArray[np.int8]
    vert_cls: NDArray[np.int8]
    vert_blob: NDArray[np.int64]
    n_blobs: list
    blob_polygons: list
    missing: NDArray[np.int64]

    def lookup_tri(self, t: NDArray[np.int64], presorted: bool = False) -> NDArray[np.int64]:
        """Index of each triangle ``(k, 3)`` (local ids; ``presorted``: rows in increasing
        order); raises if one is absent."""
        key = tri_keys(t, self.n, presorted)
        i = np.searchsorted(self.tri_key, key)
        i = np.minimum(i, len(self.tri_key) - 1)
        if not np.array_equal(self.tri_key[i], key):
            raise LookupError("a slab face is not a triangle of the slice triangulation")
        return i

    def lookup_edge(self, e: NDArray[np.int64]) -> NDArray[np.int64]:
        """Index of each edge ``(k, 2)`` (local ids); raises if one is absent."""
        key = edge_keys(e, self.n)
        i = np.minimum(np.searchsorted(self.edge_key, key), len(self.edge_key) - 1)
        if not np.array_equal(self.edge_key[i], key):
            raise LookupError("a slab edge is not an edge of the slice triangulation")
        return i


def classify_slice(
    tri: NDArray[np.int64],
    xy: NDArray[np.float64],
    contour_edges: NDArray[np.int64],
    ref_tri: NDArray[np.int64],
    ref_fill: NDArray[np.int64],
    sl: Slice,
    n_regions: int,
    solids: list | None = None,
) -> SliceClasses:
    """Fill, classes and blobs of a slice triangulation (flood fill over non-contour edges).

    Parameters
    ----------
    tri : (t, 3) int
        The slice triangulation (local ids), read from the slab Delaunay.
    xy : (n, 2) float
        Slice points.
    contour_edges : (k, 2) int
        Contour sub-edges.
    ref_tri, ref_fill : (r, 3) int, (r,) int
        A reference triangulation with fills (Triangle's); each face component takes the
        majority fill of its triangles found there, else a point-in-polygon test.
    sl : Slice
    n_regions : int
    solids : list of shapely geometry, optional
        :func:`nested_solids` of ``sl`` (computed here if not given; a slice is classified
        again in each conformity round that changes it).
    """
    n = len(xy)
    tri = np.asarray(tri, dtype=np.int64)
    key = tri_keys(tri, n)
    order = np.argsort(key, kind="stable")
    tri, key = tri[order], key[order]
    T = len(tri)
    e = tri[:, _EDGES].reshape(-1, 2)
    ek = edge_keys(e, n)
    edge_key, inv = np.unique(ek, return_inverse=True)
    E = len(edge_key)
    side_tri = np.repeat(np.arange(T), 3)
    # the (at most two) triangles of each edge
    o = np.argsort(inv, kind="stable")
    inv_s, tri_s = inv[o], side_tri[o]
    first = np.searchsorted(inv_s, np.arange(E), "left")
    count = np.bincount(inv, minlength=E)
    t0 = tri_s[first]
    t1 = np.where(count == 2, tri_s[np.minimum(first + 1, len(tri_s) - 1)], -1)
    ck = np.unique(edge_keys(contour_edges, n)) if len(contour_edges) else np.empty(0, np.int64)
    pos = np.minimum(np.searchsorted(edge_key, ck), max(E - 1, 0))
    present = edge_key[pos] == ck if E else np.zeros(len(ck), bool)
    missing_key = ck[~present]
    missing = np.column_stack((missing_key // n, missing_key % n))
    is_contour = np.zeros(E, bool)
    is_contour[pos[present]] = True
    inner = count == 2
    # -- fills: components of triangles across non-contour edges
    link = inner & ~is_contour
    comp = components(T, t0[link], t1[link])
    n_comp = int(comp.max()) + 1 if T else 0
    fill_comp = np.full(n_comp, -1, dtype=np.int64)
    rk = tri_keys(ref_tri, n)
    ro = np.argsort(rk)
    rk, rf = rk[ro], ref_fill[ro]
    j = np.minimum(np.searchsorted(rk, key), len(rk) - 1)
    hit = rk[j] == key
    if hit.any():
        votes = np.zeros((n_comp, n_regions + 1), dtype=np.int64)
        np.add.at(votes, (comp[hit], np.clip(rf[j[hit]], 0, n_regions)), 1)
        has = votes.sum(1) > 0
        fill_comp[has] = np.argmax(votes[has], axis=1)
    lost = np.flatnonzero(fill_comp < 0)
    if len(lost):
        p = xy[tri]
        d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        area = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
        # largest triangle of each lost component
        idx = np.flatnonzero(np.isin(comp, lost))
        idx = idx[np.lexsort((-area[idx], comp[idx]))]
        _, first = np.unique(comp[idx], return_index=True)
        ts = idx[first]
        cen = p[ts].mean(axis=1)
        fill_comp[lost] = sl.region_at(cen[:, 0], cen[:, 1])
    tri_fill = fill_comp[comp]
    # -- classes of the nested solids U_j = {fill >= j}, j = 1..R (row j - 1)
    R = n_regions
    fa = tri_fill[t0]
    fb = np.where(t1 >= 0, tri_fill[np.maximum(t1, 0)], 0)
    tri_cls = np.zeros((R, T), np.int8)
    edge_cls = np.zeros((R, E), np.int8)
    vert_cls = np.zeros((R, n), np.int8)
    vert_blob = np.full((R, n), -1, dtype=np.int64)
    n_blobs = []
    blob_polygons = []
    # lowest and highest fill around each vertex (void = 0; hull vertices see void)
    hull = ~inner
    he = np.column_stack((edge_key[hull] // n, edge_key[hull] % n)).ravel()
    vmin = np.full(n, np.iinfo(np.int64).max, np.int64)
    vmax = np.full(n, -1, np.int64)
    np.minimum.at(vmin, tri.ravel(), np.repeat(tri_fill, 3))
    np.maximum.at(vmax, tri.ravel(), np.repeat(tri_fill, 3))
    vmin[he] = 0
    solids = nested_solids(sl, R) if solids is None else solids
    for j in range(1, R + 1):
        st = tri_fill >= j
        sa, sb = fa >= j, fb >= j
        tri_cls[j - 1] = INTERNAL * st
        edge_cls[j - 1] = np.where(sa & sb, INTERNAL, np.where(sa ^ sb, CONTOUR, EXTERNAL))
        vert_cls[j - 1] = np.where(vmin >= j, INTERNAL, np.where(vmax >= j, CONTOUR, EXTERNAL))
        # blobs: components of U_j triangles across edges with U_j on both sides
        link = inner & sa & sb
        tcomp = components(T, t0[link], t1[link])
        solid_t = np.flatnonzero(st)
        labels, blob_t = np.unique(tcomp[solid_t], return_inverse=True)
        vert_blob[j - 1, tri[solid_t].ravel()] = np.repeat(blob_t, 3)
        n_blobs.append(len(labels))
        blob_polygons.append(_blob_polygons(solids[j - 1], xy, tri[solid_t], blob_t,
                                            len(labels)))
    return SliceClasses(n, tri, key, tri_fill, edge_key, tri_cls, edge_cls, vert_cls,
                        vert_blob, n_blobs, blob_polygons, missing)


def nested_solids(sl: Slice, n_regions: int) -> list:
    """``U_j = {region id >= j}`` in slice ``sl``, ``j = 1..n_regions``."""
    regions = sl.region_polygons()
    out = []
    for j in range(1, n_regions + 1):
        polys = [g_ for r, g_ in regions.items() if r >= j]
        out.append(shapely.union_all(polys) if polys else shapely.Polygon())
    return out


def circumcentres(p: NDArray[np.float64]) -> NDArray[np.float64]:
    """Circumcentres of triangles ``(k, 3, 2)``."""
    a = p[:, 0]
    ba, ca = p[:, 1] - a, p[:, 2] - a
    d = 2.0 * (ba[:, 0] * ca[:, 1] - ba[:, 1] * ca[:, 0])
    d = np.where(d == 0, np.finfo(float).tiny, d)
    b2, c2 = (ba**2).sum(1), (ca**2).sum(1)
    return a + np.column_stack(((ca[:, 1] * b2 - ba[:, 1] * c2) / d, (ba[:, 0] * c2 - ca[:, 0] * b2) / d))


def _blob_polygons(solid, xy, tri, blob_t, n_blobs):  # noqa: ANN001, ANN202
    """Polygon of each blob: the part of the solid containing its largest triangle."""
    if n_blobs == 0:
        return []
    parts = list(getattr(solid, "geoms", [solid]))
    p = xy[tri]
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    area = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    o = np.lexsort((-area, blob_t))
    first = o[np.searchsorted(blob_t[o], np.arange(n_blobs))]
    cen = p[first].mean(axis=1)
    # every (centre, part) pair in one call (a call per pair was half of this function)
    geoms = np.empty(len(parts), object)
    geoms[:] = parts
    inside = shapely.contains_xy(geoms[None, :], cen[:, :1], cen[:, 1:])
    return [parts[int(np.argmax(row))] if row.any() else shapely.Point(c).buffer(1e-12)
            for c, row in zip(cen, inside)]
