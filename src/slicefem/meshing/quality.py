"""Per-tet shape measures, their distributions and a histogram plot.

Every measure is vectorised over tets. Normalised measures equal 1 on the regular
tetrahedron:

==============  =====================================================  ========  =========
measure         definition                                             regular   bad
==============  =====================================================  ========  =========
volume          signed volume                                          —         ≤ 0
min_dihedral    smallest interior dihedral angle, degrees              70.53     → 0
max_dihedral    largest interior dihedral angle, degrees               70.53     → 180
radius_ratio    ``3 r_in / R_circ``                                    1         → 0
edge_ratio      longest / shortest edge                                1         → ∞
scaled_jacobian ``√2 · 6V / max_corner(|e1||e2||e3|)``                 1         ≤ 0
aspect          ``h_max / (2√6 r_in)`` (Frey–Borouchaki)               1         → ∞
==============  =====================================================  ========  =========
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from slicefem._atomic import atomic_path
from slicefem.mesh import TetMesh

__all__ = ["MEASURES", "min_dihedral_arrays", "quality_summary", "tet_quality",
           "tet_quality_arrays", "write_quality_histogram"]

MEASURES = ("volume", "min_dihedral", "max_dihedral", "radius_ratio", "edge_ratio",
            "scaled_jacobian", "aspect")

# Edges (i, j) of a tet and the two faces (opposite vertices k, l) that share each edge.
_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
_OPP = np.array([[2, 3], [1, 3], [1, 2], [0, 3], [0, 2], [0, 1]])


def _tet_min_dihedral(p, nrm):  # noqa: ANN001, ANN202
    """Smallest dihedral angle (degrees; ``0`` if degenerate) and signed volume of the tet
    whose corners are the rows of ``p`` (4, 3); ``nrm`` (4, 3) is scratch. The one
    formula of :func:`min_dihedral_arrays` and of the placement searches
    (:mod:`slicefem.meshing._search`), so both give the same bits."""
    a0, a1, a2 = p[1, 0] - p[0, 0], p[1, 1] - p[0, 1], p[1, 2] - p[0, 2]
    b0, b1, b2 = p[2, 0] - p[0, 0], p[2, 1] - p[0, 1], p[2, 2] - p[0, 2]
    c0, c1, c2 = p[3, 0] - p[0, 0], p[3, 1] - p[0, 1], p[3, 2] - p[0, 2]
    det = a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0)
    vol = det / 6.0
    if not abs(det) > 0:
        return 0.0, vol
    # Outward unit normal of the face opposite each vertex.
    for j in range(4):
        i0 = (j + 1) % 4
        i1 = (j + 2) % 4
        i2 = (j + 3) % 4
        u0, u1, u2 = p[i1, 0] - p[i0, 0], p[i1, 1] - p[i0, 1], p[i1, 2] - p[i0, 2]
        v0, v1, v2 = p[i2, 0] - p[i0, 0], p[i2, 1] - p[i0, 1], p[i2, 2] - p[i0, 2]
        nx = u1 * v2 - u2 * v1
        ny = u2 * v0 - u0 * v2
        nz = u0 * v1 - u1 * v0
        w0, w1, w2 = p[j, 0] - p[i0, 0], p[j, 1] - p[i0, 1], p[j, 2] - p[i0, 2]
        if (nx * w0 + ny * w1 + nz * w2) > 0:  # point away from vertex j
            nx, ny, nz = -nx, -ny, -nz
        ln = np.sqrt(nx * nx + ny * ny + nz * nz)
        if not ln > 0:
            return 0.0, vol
        nrm[j, 0] = nx / ln
        nrm[j, 1] = ny / ln
        nrm[j, 2] = nz / ln
    best = 1.0
    for j in range(4):
        for k in range(j + 1, 4):
            cs = -(nrm[j, 0] * nrm[k, 0] + nrm[j, 1] * nrm[k, 1] + nrm[j, 2] * nrm[k, 2])
            # The smallest angle has the largest cosine.
            if j == 0 and k == 1:
                best = cs
            elif cs > best:
                best = cs
    best = min(1.0, max(-1.0, best))
    return np.degrees(np.arccos(best)), vol


def _min_dihedral_py(points, tets, out_min, out_vol):  # noqa: ANN001, ANN202
    """Kernel of :func:`min_dihedral_arrays` (compiled by numba on first use)."""
    p = np.empty((4, 3))
    nrm = np.empty((4, 3))
    for t in range(tets.shape[0]):
        for j in range(4):
            for d in range(3):
                p[j, d] = points[tets[t, j], d]
        out_min[t], out_vol[t] = _tet_min_dihedral(p, nrm)


_MIN_DIH_KERNEL: list = []


def _jit_kernels() -> None:
    """Compile :func:`_tet_min_dihedral` and :func:`_min_dihedral_py` (in place of the
    Python functions, so kernels elsewhere can call them)."""
    if not _MIN_DIH_KERNEL:
        try:
            import numba

            jit = numba.njit(cache=True, nogil=True)
            g = globals()
            for name in ("_tet_min_dihedral", "_min_dihedral_py"):
                g[name] = jit(g[name])
        except ImportError:  # pragma: no cover - numba is a dependency
            pass
        _MIN_DIH_KERNEL.append(globals()["_min_dihedral_py"])


def min_dihedral_arrays(points: NDArray[np.float64], tets: NDArray[np.int64]
                        ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Smallest dihedral angle (degrees) and signed volume of each tet, fast (numba).

    The same values as ``tet_quality_arrays(...)["min_dihedral"]`` and ``["volume"]``
    (degenerate tets: angle 0); for the inner loops of the smoothing.
    """
    _jit_kernels()
    pts = np.ascontiguousarray(points, np.float64)
    tt = np.ascontiguousarray(tets, np.int64)
    out_min, out_vol = np.empty(len(tt)), np.empty(len(tt))
    _MIN_DIH_KERNEL[0](pts, tt, out_min, out_vol)
    return out_min, out_vol


def tet_quality_arrays(points: NDArray[np.float64], tets: NDArray[np.int64]
                       ) -> dict[str, NDArray[np.float64]]:
    """Shape measures of tets given as arrays; see :func:`tet_quality`.

    Parameters
    ----------
    points : (n, 3) float
    tets : (m, 4) int

    Returns
    -------
    dict of str to (m,) float
        Keys :data:`MEASURES`. Degenerate tets get volume 0, angles 0/180, ratio 0,
        edge ratio and aspect ``inf``.
    """
    p = np.asarray(points, float)[np.asarray(tets, np.int64)]  # (m, 4, 3)
    m = len(p)
    if m == 0:
        return {k: np.zeros(0) for k in MEASURES}
    a, b, c = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]
    det = np.einsum("ij,ij->i", a, np.cross(b, c))
    vol = det / 6.0
    # Face normals (not normalised), face j opposite vertex j, all outward for det > 0.
    n = np.stack([
        np.cross(p[:, 2] - p[:, 1], p[:, 3] - p[:, 1]),
        np.cross(p[:, 3] - p[:, 0], p[:, 2] - p[:, 0]),
        np.cross(p[:, 1] - p[:, 0], p[:, 3] - p[:, 0]),
        np.cross(p[:, 2] - p[:, 0], p[:, 1] - p[:, 0]),
    ], axis=1)
    sgn = np.where(det < 0, -1.0, 1.0)[:, None, None]
    n = n * sgn
    area2 = np.linalg.norm(n, axis=2)  # twice the face areas, (m, 4)
    with np.errstate(divide="ignore", invalid="ignore"):
        un = n / area2[..., None]
        cosang = -np.einsum("mek,mek->me", un[:, _OPP[:, 0]], un[:, _OPP[:, 1]])
        dih = np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))
    flat = ~(np.abs(det) > 0) | ~np.isfinite(dih).all(axis=1)
    dih[flat] = np.where(np.arange(6) == 0, 180.0, 0.0)[None, :]

    e = p[:, _EDGES[:, 1]] - p[:, _EDGES[:, 0]]
    elen = np.linalg.norm(e, axis=2)  # (m, 6)
    lmin, lmax = elen.min(axis=1), elen.max(axis=1)
    absv = np.abs(vol)
    with np.errstate(divide="ignore", invalid="ignore"):
        r_in = 3.0 * absv / (0.5 * area2.sum(axis=1))
        # Circumradius: |a²(b×c) + b²(c×a) + c²(a×b)| / (12 V)
        num = (np.einsum("ij,ij->i", a, a)[:, None] * np.cross(b, c)
               + np.einsum("ij,ij->i", b, b)[:, None] * np.cross(c, a)
               + np.einsum("ij,ij->i", c, c)[:, None] * np.cross(a, b))
        r_circ = np.linalg.norm(num, axis=1) / (12.0 * absv)
        rr = np.where(absv > 0, 3.0 * r_in / r_circ, 0.0)
        er = lmax / lmin
        aspect = np.where(absv > 0, lmax / (2.0 * np.sqrt(6.0) * r_in), np.inf)
        # Corner edge-length products: corner v uses the three edges at v.
        corner_edges = np.array([[0, 1, 2], [0, 3, 4], [1, 3, 5], [2, 4, 5]])
        prod = elen[:, corner_edges].prod(axis=2).max(axis=1)
        sj = np.where(prod > 0, np.sqrt(2.0) * det / prod, 0.0)
    return {
        "volume": vol,
        "min_dihedral": dih.min(axis=1),
        "max_dihedral": dih.max(axis=1),
        "radius_ratio": np.nan_to_num(rr, nan=0.0),
        "edge_ratio": np.where(lmin > 0, er, np.inf),
        "scaled_jacobian": np.nan_to_num(sj, nan=0.0),
        "aspect": np.nan_to_num(aspect, nan=np.inf),
    }


def tet_quality(mesh: TetMesh) -> dict[str, NDArray[np.float64]]:
    """Shape measures of every tet of a mesh.

    Parameters
    ----------
    mesh : TetMesh

    Returns
    -------
    dict of str to (n_tets,) float
        ``volume``, ``min_dihedral`` and ``max_dihedral`` (degrees), ``radius_ratio``,
        ``edge_ratio``, ``scaled_jacobian``, ``aspect``; see the module table.

    Examples
    --------
    >>> import numpy as np
    >>> from slicefem.mesh import TetMesh
    >>> p = np.array([[1, 1, 1], [-1, 1, -1], [1, -1, -1], [-1, -1, 1]], float)
    >>> q = tet_quality(TetMesh(p, [[0, 1, 2, 3]]))
    >>> round(float(q["radius_ratio"][0]), 12), round(float(q["min_dihedral"][0]), 2)
    (1.0, 70.53)
    """
    return tet_quality_arrays(mesh.points, mesh.tets)


def quality_summary(mesh_or_quality: TetMesh | dict[str, NDArray[np.float64]]
                    ) -> dict[str, dict[str, float]]:
    """Distribution of each measure: min, 1st percentile, median, 99th percentile, max.

    Parameters
    ----------
    mesh_or_quality : TetMesh or dict
        A mesh, or the output of :func:`tet_quality`.

    Returns
    -------
    dict of str to dict of str to float
        ``{measure: {"min", "p1", "median", "p99", "max"}}`` plus ``"n_tets"`` →
        ``{"count": n}``. JSON-serialisable.
    """
    q = tet_quality(mesh_or_quality) if isinstance(mesh_or_quality, TetMesh) else mesh_or_quality
    out: dict[str, dict[str, float]] = {}
    for k, v in q.items():
        v = np.asarray(v, float)
        if len(v) == 0:
            out[k] = {s: float("nan") for s in ("min", "p1", "median", "p99", "max")}
            continue
        pct = np.percentile(v, [1, 50, 99]) if np.isfinite(v).all() else \
            np.nanpercentile(np.where(np.isfinite(v), v, np.nan), [1, 50, 99])
        out[k] = {"min": float(v.min()), "p1": float(pct[0]), "median": float(pct[1]),
                  "p99": float(pct[2]), "max": float(v.max())}
    n = len(next(iter(q.values()))) if q else 0
    out["n_tets"] = {"count": float(n)}
    return out


def write_quality_histogram(qualities: dict[str, TetMesh | dict[str, NDArray[np.float64]]],
                            path: str | os.PathLike[str], *,
                            measures: tuple[str, ...] = ("min_dihedral", "max_dihedral",
                                                         "radius_ratio", "scaled_jacobian"),
                            title: str | None = None) -> Path:
    """Write a PNG of histograms of quality measures, one panel per measure.

    Parameters
    ----------
    qualities : dict of str to TetMesh or quality dict
        One series per entry (e.g. ``{"raw": mesh, "improved": mesh2}``), overlaid.
    path : str or Path
        The PNG file (written atomically).
    measures : tuple of str
        Which measures to plot.
    title : str, optional

    Returns
    -------
    Path
    """
    from matplotlib.figure import Figure  # Agg canvas, no global pyplot state

    series = {name: tet_quality(q) if isinstance(q, TetMesh) else q for name, q in qualities.items()}
    fig = Figure(figsize=(4.0 * len(measures), 3.4), dpi=100, layout="constrained")
    axes = fig.subplots(1, len(measures), squeeze=False)[0]
    ranges = {"min_dihedral": (0, 90), "max_dihedral": (60, 180), "radius_ratio": (0, 1),
              "scaled_jacobian": (-0.05, 1), "edge_ratio": (1, 10), "aspect": (1, 10)}
    for ax, meas in zip(axes, measures, strict=True):
        lo_hi = ranges.get(meas)
        for name, q in series.items():
            v = np.asarray(q[meas], float)
            v = v[np.isfinite(v)]
            if lo_hi is None and len(v):
                lo_hi = (float(v.min()), float(v.max()) + 1e-12)
            ax.hist(np.clip(v, *lo_hi) if lo_hi else v, bins=60, range=lo_hi, histtype="step",
                    linewidth=1.5, label=f"{name} (min {v.min():.3g})" if len(v) else name)
        ax.set_yscale("log")
        ax.set_xlabel(meas.replace("_", " ") + (" (deg)" if "dihedral" in meas else ""))
        ax.set_ylabel("tets")
        ax.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path
