"""The slab Delaunay triangulation (spec Step 2): CGAL with exact predicates and
symbolic perturbation, tets read back into numpy.

Reading cells from the SWIG bindings one by one costs ~7 µs per cell, so the
triangulation is dumped with ``write_to_file`` (text, ~1 µs per cell) and parsed with
numpy: through a pipe when the dump fits in one (:data:`PIPE_BYTES`), else through a
temporary file (in ``/dev/shm`` when it has room: :func:`._parallel.scratch_dir`). The dump is written with 17 significant digits, so its vertex coordinates are the
input doubles exactly and map the dump's vertex order back to input indices (no pass over
``finite_vertices()``).
"""

from __future__ import annotations

import os
import tempfile

import numba
import numpy as np
from numpy.typing import NDArray

from slicefem.meshing._parallel import scratch_dir

__all__ = ["delaunay_3", "finite_cells", "triangulate"]

#: Significant digits of the dump: enough for every double to round-trip exactly.
DUMP_DIGITS = 17
#: Dumps of at most this many bytes (:func:`_dump_bound`) go through a pipe. CGAL ends
#: every vertex line and every cell's (empty) data line with ``std::endl``, a ``write``
#: call each (2,030 for a 330-point slab of 1,690 cells), and on this machine a pipe
#: write costs 0.9 µs against 1.2 µs for a file in ``/dev/shm``: that slab's dump took
#: 1.66-1.81 ms against 2.46-3.60 ms (66 points: 0.35-0.47 against 0.47-0.67 ms; 780:
#: 3.97-5.37 against 5.65-7.67 ms). The pipe is given twice the bound (a write that does
#: not fit in a pipe page's free tail starts a new page), at most 1 MiB, Linux's
#: default ``pipe-max-size`` for unprivileged processes (bound 400 kB: 865 kB).
PIPE_BYTES = 400_000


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
    n = len(pts)
    raw = _dump(dt, n)
    # header: dimension, n; then n lines of 3 coordinates; then m; then m cells of 4
    # vertex indices (0 = infinite vertex), then their neighbours (unread)
    a, b, cells = _cells_nb(np.frombuffer(raw, np.uint8), n)
    order = np.fromstring(raw[a:b], dtype=np.float64, sep=" ").reshape(-1, 3)
    del raw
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


def _dump_bound(n: int, m: int) -> int:
    """Most bytes of the dump of ``n`` vertices and ``m`` cells (the infinite ones
    included): the header, ``n`` lines of three coordinates (at most 24 characters each
    at 17 digits: sign, digits, point, ``e-308``), then ``m``, ``m`` lines of four vertex
    ids, ``m`` lines of four neighbour ids and ``m`` empty lines."""
    dn, dm = len(str(n)), len(str(m))
    return 2 + (dn + 1) + 75 * n + (dm + 1) + m * (4 * dn + 4) + m * (4 * dm + 4) + m


def _dump(dt, n: int) -> bytes:  # noqa: ANN001
    """CGAL's text dump of ``dt`` (``n`` finite vertices), 17 significant digits (every
    double prints and parses back exactly): through a pipe when it fits
    (:data:`PIPE_BYTES`), else through a temporary file."""
    bound = _dump_bound(n, dt.number_of_cells())
    raw = _dump_pipe(dt, bound) if bound <= PIPE_BYTES else None
    if raw is not None:
        return raw
    fd, name = tempfile.mkstemp(suffix=".cgal", dir=scratch_dir())
    os.close(fd)
    try:
        dt.write_to_file(name, DUMP_DIGITS)
        with open(name, "rb") as fh:
            return fh.read()
    finally:
        os.unlink(name)


def _dump_pipe(dt, bound: int) -> bytes | None:  # noqa: ANN001
    """The dump written into a pipe that holds twice ``bound`` bytes, so that CGAL never
    waits for a reader (it holds the GIL: nothing here could read while it writes), and
    read back; None where the pipe cannot be made that large or CGAL could not open it
    (no ``/proc``): the caller then uses a file."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        return None
    want = 2 * bound + 65536
    r, w = os.pipe()
    try:
        try:
            size = fcntl.fcntl(w, fcntl.F_SETPIPE_SZ, want)
        except (OSError, AttributeError):  # over pipe-max-size or the user's pipe pages;
            return None                    # not Linux
        if size < want:  # pragma: no cover - the kernel rounds up, never down
            return None
        os.set_blocking(r, False)
        dt.write_to_file(f"/proc/self/fd/{w}", DUMP_DIGITS)
        chunks = []
        while True:
            try:
                chunk = os.read(r, size)
            except BlockingIOError:
                break
            chunks.append(chunk)
        return b"".join(chunks) or None
    finally:
        os.close(r)
        os.close(w)


@numba.njit(cache=True)
def _cells_nb(buf, n):  # noqa: ANN001, ANN202
    """Where the dump ``buf`` (bytes) has its vertex lines, ``buf[a:b]``, and its cells
    ``(m, 4)``: decimal integers read here in one pass (numpy's text parser took 0.17 ms
    for a 330-point slab's 6,800, a third of the dump's parsing)."""
    i = 0
    for _ in range(2):  # dimension, n
        while buf[i] != 10:
            i += 1
        i += 1
    a = i
    for _ in range(n):
        while buf[i] != 10:
            i += 1
        i += 1
    b = i - 1
    m = 0
    while buf[i] != 10:
        m = 10 * m + (buf[i] - 48)
        i += 1
    cells = np.empty((m, 4), np.int64)
    for c in range(m):
        for j in range(4):
            while buf[i] < 48 or buf[i] > 57:  # newline or space
                i += 1
            v = 0
            while i < len(buf) and 48 <= buf[i] <= 57:
                v = 10 * v + (buf[i] - 48)
                i += 1
            cells[c, j] = v
    return a, b, cells


def _match(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.int64]:
    """``perm`` with ``a[i] == b[perm[i]]`` (exact coordinates)."""
    ia = np.lexsort(a.T[::-1])
    ib = np.lexsort(b.T[::-1])
    if not np.array_equal(a[ia], b[ib]):
        raise RuntimeError("CGAL vertices do not match the input points")  # pragma: no cover
    perm = np.empty(len(a), dtype=np.int64)
    perm[ia] = ib
    return perm
