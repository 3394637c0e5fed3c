"""Structured verification meshes: Kuhn-split boxes, annular sectors (layered rings).

These are for verification, benchmarks and example scenes generated at run time; the
reconstruction (:mod:`slicefem.meshing`) makes the real meshes.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import permutations

import numpy as np
from numpy.typing import NDArray

from slicefem.mesh import TetMesh, tet_volumes

__all__ = ["annulus_mesh", "box_mesh", "distorted", "kuhn_tets"]


def kuhn_tets(shape: tuple[int, int, int]) -> NDArray[np.int64]:
    """Kuhn (Freudenthal) split of an ``nx × ny × nz`` grid of hexes into 6 tets each.

    Grid vertex ``(i, j, k)`` has index ``(i * (ny + 1) + j) * (nz + 1) + k``. The split is
    conforming across hexes. Orientation is not fixed here (see :func:`_oriented`).
    """
    nx, ny, nz = shape
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    base = np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1)  # (h, 3)

    def vid(ijk: NDArray[np.int64]) -> NDArray[np.int64]:
        return (ijk[..., 0] * (ny + 1) + ijk[..., 1]) * (nz + 1) + ijk[..., 2]

    eye = np.eye(3, dtype=np.int64)
    tets = []
    for perm in permutations(range(3)):
        c1 = eye[perm[0]]
        c2 = c1 + eye[perm[1]]
        c3 = c2 + eye[perm[2]]
        tets.append(np.stack([vid(base), vid(base + c1), vid(base + c2), vid(base + c3)], 1))
    return np.concatenate(tets, axis=0)


def _oriented(points: NDArray[np.float64], tets: NDArray[np.int64]) -> NDArray[np.int64]:
    tets = tets.copy()
    neg = tet_volumes(points, tets) < 0
    tets[neg] = tets[neg][:, [0, 2, 1, 3]]
    return tets


def box_mesh(n: int | Sequence[int] = 4, size: Sequence[float] = (1.0, 1.0, 1.0),
             origin: Sequence[float] = (0.0, 0.0, 0.0), label: str = "solid") -> TetMesh:
    """A box ``[origin, origin + size]`` of ``nx × ny × nz`` hexes, 6 tets each.

    Examples
    --------
    >>> m = box_mesh(2)
    >>> m.n_tets, round(m.volume, 12)
    (48, 1.0)
    """
    nx, ny, nz = (n, n, n) if np.isscalar(n) else tuple(int(v) for v in n)  # type: ignore[misc]
    xs = [np.linspace(o, o + s, m + 1) for o, s, m in zip(origin, size, (nx, ny, nz))]
    X, Y, Z = np.meshgrid(*xs, indexing="ij")
    pts = np.c_[X.ravel(), Y.ravel(), Z.ravel()]
    tets = _oriented(pts, kuhn_tets((nx, ny, nz)))
    return TetMesh(pts, tets, np.ones(len(tets), np.int32), {1: label})


def distorted(mesh: TetMesh, amount: float, rng: np.random.Generator | int = 0) -> TetMesh:
    """Move the interior vertices (those not on the bounding box) randomly by up to
    ``amount`` in each coordinate; tets stay positive for moderate amounts."""
    rng = np.random.default_rng(rng)
    lo, hi = mesh.points.min(axis=0), mesh.points.max(axis=0)
    tol = 1e-12 * float(np.max(hi - lo))
    interior = ((mesh.points > lo + tol) & (mesh.points < hi - tol)).all(axis=1)
    pts = mesh.points.copy()
    pts[interior] += rng.uniform(-amount, amount, (int(interior.sum()), 3))
    return TetMesh(pts, mesh.tets, mesh.region, mesh.region_names)


def annulus_mesh(radii: Sequence[float], n_radial: int | Sequence[int], n_theta: int,
                 n_z: int = 1, height: float = 1.0, angle: float = np.pi / 2,
                 labels: Sequence[str] | None = None, radial_ratio: float = 1.0) -> TetMesh:
    """An annular sector ``radii[0] <= r <= radii[-1]``, ``0 <= θ <= angle``,
    ``0 <= z <= height``, structured in (r, θ, z) and Kuhn-split; one region per ring.

    Parameters
    ----------
    radii : sequence of float
        Ring boundaries (at least two, increasing); ring ``k`` lies between ``radii[k]``
        and ``radii[k + 1]`` and becomes region ``k + 1``.
    n_radial : int or sequence of int
        Element layers across each ring.
    n_theta, n_z : int
        Elements around and along.
    labels : sequence of str, optional
        Ring labels (default ``ring1``, ``ring2``, ...).
    radial_ratio : float, default: 1.0
        Geometric grading inside each ring: outermost / innermost layer thickness.

    Examples
    --------
    >>> m = annulus_mesh([1.0, 2.0], 2, 8)
    >>> m.n_tets
    96
    """
    radii = np.asarray(radii, float)
    nr = [int(n_radial)] * (len(radii) - 1) if np.isscalar(n_radial) else list(n_radial)
    rs = [np.array([radii[0]])]
    ring_of_layer = []
    for k in range(len(radii) - 1):
        if radial_ratio == 1.0 or nr[k] == 1:
            t = np.linspace(0.0, 1.0, nr[k] + 1)
        else:
            q = float(radial_ratio) ** (1.0 / (nr[k] - 1))
            t = np.r_[0.0, np.cumsum(q ** np.arange(nr[k]))]
            t /= t[-1]
        rs.append((radii[k] + (radii[k + 1] - radii[k]) * t)[1:])
        ring_of_layer += [k + 1] * nr[k]
    r = np.concatenate(rs)
    th = np.linspace(0.0, angle, n_theta + 1)
    z = np.linspace(0.0, height, n_z + 1)
    R, T, Z = np.meshgrid(r, th, z, indexing="ij")
    pts = np.c_[(R * np.cos(T)).ravel(), (R * np.sin(T)).ravel(), Z.ravel()]
    nrt = len(r) - 1
    tets = kuhn_tets((nrt, n_theta, n_z))
    # region from the radial index of the tet's first vertex (hex base)
    layer = tets.min(axis=1) // ((n_theta + 1) * (n_z + 1))
    region = np.asarray(ring_of_layer, np.int32)[layer]
    tets = _oriented(pts, tets)
    names = {k + 1: (labels[k] if labels else f"ring{k + 1}") for k in range(len(radii) - 1)}
    return TetMesh(pts, tets, region, names)
