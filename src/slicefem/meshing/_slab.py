"""The slab Delaunay triangulation (spec Step 2): CGAL with exact predicates and
symbolic perturbation, tets read back into numpy.

Reading cells from the SWIG bindings one by one costs ~7 µs per cell, so the
triangulation is dumped with ``write_to_file`` (text, ~1 µs per cell) to a temporary
file (in ``/dev/shm`` when it has room: :func:`._parallel.scratch_dir`) and parsed with
numpy. The dump is written with 17 significant digits, so its vertex coordinates are the
input doubles exactly and map the dump's vertex order back to input indices (no pass over
``finite_vertices()``).
"""

from __future__ import annotations

import os
import tempfile

import numpy as np
from numpy.typing import NDArray

from slicefem.meshing._parallel import scratch_dir

__all__ = ["delaunay_3", "finite_cells", "triangulate"]

#: Significant digits of the dump: enough for every double to round-trip exactly.
DUMP_DIGITS = 17


def delaunay_3(points: NDArray[np.float64]) -> NDArray[np.int64]:
    """Finite cells of the 3D Delaunay triangulation of ``points``.

    Parameters
    ----------
    points : (n, 3) float
        Distinct points, not all coplanar.

    Returns
    -------
    (m, 4) int64
        Indices into ``points``, each tet positively oriented
        (``det[p1 - p0, p2 - p0, p3 - p0] > 0`` by CGAL's exact orientation).
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    dt = triangulate(pts)
    if dt.number_of_vertices() != len(pts):
        raise ValueError("points must be distinct")
    if dt.dimension() < 3:
        raise ValueError("points are coplanar")
    return finite_cells(dt, pts)


def triangulate(points: NDArray[np.float64]):  # noqa: ANN201
    """CGAL ``Delaunay_triangulation_3`` of ``(n, 3)`` points (exact predicates)."""
    import CGAL.CGAL_Kernel  # noqa: F401 - registers Point_3, so its raw objects own their points
    from CGAL import _CGAL_Kernel
    from CGAL.CGAL_Triangulation_3 import Delaunay_triangulation_3

    dt = Delaunay_triangulation_3()
    # the points as SWIG's raw Point_3 objects (insert takes them as it takes Point_3s):
    # 1/8 of the cost of the Python wrapper class, ~2 us a point; map over the coordinate
    # columns: half the cost of unpacking a tuple per point
    dt.insert(list(map(_CGAL_Kernel.new_Point_3,
                       *np.asarray(points, dtype=np.float64).T.tolist())))
    return dt


def finite_cells(dt, pts: NDArray[np.float64]) -> NDArray[np.int64]:  # noqa: ANN001
    """The finite cells of ``dt`` (built from ``pts``) as ``(m, 4)`` indices into ``pts``,
    read through CGAL's text dump."""
    fd, name = tempfile.mkstemp(suffix=".cgal", dir=scratch_dir())
    os.close(fd)
    try:
        # 17 significant digits: every double prints and parses back exactly
        dt.write_to_file(name, DUMP_DIGITS)
        with open(name, "rb") as fh:
            raw = fh.read()
    finally:
        os.unlink(name)
    n = len(pts)
    # header: dimension, n; then n lines of 3 coordinates; then m; then m cells
    lines = raw.split(b"\n", n + 3)
    order = np.fromstring(b" ".join(lines[2:n + 2]), dtype=np.float64, sep=" ").reshape(-1, 3)
    m = int(lines[n + 2])
    rest = lines[n + 3]
    # cells: m lines of 4 vertex indices (0 = infinite vertex), then neighbours (unread)
    cells = np.fromstring(rest, dtype=np.int64, count=4 * m, sep=" ").reshape(m, 4)
    del raw, lines, rest
    finite = (cells > 0).all(axis=1)
    cells = cells[finite] - 1
    # permutation dump order -> input index
    try:
        perm = _match(order, pts)
    except RuntimeError:  # pragma: no cover - a dump that did not round-trip
        exact = np.array([(p.x(), p.y(), p.z()) for p in (v.point() for v in dt.finite_vertices())])
        perm = _match(exact, pts)
    # CGAL cells are positively oriented (exact predicate): keep its order, never
    # re-orient from rounded coordinates
    return perm[cells]


def _match(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.int64]:
    """``perm`` with ``a[i] == b[perm[i]]`` (exact coordinates)."""
    ia = np.lexsort(a.T[::-1])
    ib = np.lexsort(b.T[::-1])
    if not np.array_equal(a[ia], b[ib]):
        raise RuntimeError("CGAL vertices do not match the input points")  # pragma: no cover
    perm = np.empty(len(a), dtype=np.int64)
    perm[ia] = ib
    return perm
