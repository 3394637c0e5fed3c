"""Thin mesh containers: :class:`TetMesh` and :class:`TriSurface`, with their invariants.

Invariants (checked by :func:`check_mesh`, not on construction): every tet positively
oriented, every index ``< n_points``, no unused point.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slicefem._errors import InvalidMeshError
from slicefem._validation import check_shape

__all__ = [
    "TetMesh",
    "TriSurface",
    "boundary_faces",
    "check_mesh",
    "tet_volumes",
]

# Faces of a tet (v0, v1, v2, v3), each oriented outward for a positive tet.
TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]], dtype=np.int64)


def _frozen(a: np.ndarray, dtype: Any) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=dtype)
    a.flags.writeable = False
    return a


def _frozen_dict(d: Mapping[str, ArrayLike] | None, n: int, what: str) -> dict[str, np.ndarray]:
    out = {}
    for k, v in (d or {}).items():
        arr = np.asarray(v)
        if arr.shape[:1] != (n,):
            raise ValueError(f"{what}['{k}'] must have first axis {n}; got {arr.shape}")
        out[str(k)] = _frozen(arr, arr.dtype)
    return out


def _unique_ids(a: NDArray[np.int32], block: int = 1 << 20) -> NDArray[np.int32]:
    """``np.unique`` of a long id array, block by block (no sorted copy of all of it)."""
    return np.unique(np.concatenate([a[:0]] + [np.unique(a[i:i + block])
                                               for i in range(0, len(a), block)]))


def tet_volumes(points: NDArray[np.float64], tets: NDArray[np.int64]) -> NDArray[np.float64]:
    """Signed volumes of tetrahedra.

    Parameters
    ----------
    points : (n, 3) float
    tets : (m, 4) int

    Returns
    -------
    (m,) float
        ``det([p1 - p0, p2 - p0, p3 - p0]) / 6``; positive for positively oriented tets.

    Examples
    --------
    >>> import numpy as np
    >>> p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> tet_volumes(p, np.array([[0, 1, 2, 3]]))
    array([0.16666667])
    """
    p = points[tets]
    a, b, c = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]
    return np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0


def boundary_faces(tets: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Faces that belong to exactly one tet, oriented outward.

    Returns
    -------
    faces : (k, 3) int
        Boundary faces, counter-clockwise seen from outside (for positive tets).
    owner : (k,) int
        The tet each face belongs to.
    """
    faces = tets[:, TET_FACES].reshape(-1, 3)
    key = np.sort(faces, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    once = counts[inv.reshape(-1)] == 1
    return np.ascontiguousarray(faces[once]), np.flatnonzero(once) // 4


@dataclass(frozen=True, slots=True)
class TriSurface:
    """A triangle surface.

    Attributes
    ----------
    points : (n_points, 3) float
    faces : (n_faces, 3) int
        Counter-clockwise seen from outside.
    face_data : dict of str to (n_faces, ...) arrays
    """

    points: NDArray[np.float64]
    faces: NDArray[np.int64]
    face_data: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        pts = _frozen(self.points, np.float64)
        fcs = _frozen(self.faces, np.int64)
        check_shape(pts, (None, 3), name="points")
        check_shape(fcs, (None, 3), name="faces")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "faces", fcs)
        object.__setattr__(self, "face_data", _frozen_dict(self.face_data, len(fcs), "face_data"))

    @property
    def n_points(self) -> int:
        """Number of points."""
        return len(self.points)

    @property
    def n_faces(self) -> int:
        """Number of faces."""
        return len(self.faces)

    @property
    def area(self) -> float:
        """Total area."""
        p = self.points[self.faces]
        return float(0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum())

    @property
    def volume(self) -> float:
        """Enclosed signed volume by the divergence theorem (closed, outward surfaces)."""
        p = self.points[self.faces]
        return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)

    def __repr__(self) -> str:
        return f"<TriSurface: {self.n_points} points, {self.n_faces} faces>"


@dataclass(frozen=True, slots=True)
class TetMesh:
    """A tetrahedral mesh with one region id per tet.

    Attributes
    ----------
    points : (n_points, 3) float
    tets : (n_tets, 4) int
        Positively oriented.
    region : (n_tets,) int32
        1-based region id of each tet.
    region_names : dict of int to str
        Region id → label.
    point_data, cell_data : dict of str to arrays
        First axis ``n_points`` / ``n_tets``.

    Examples
    --------
    >>> import numpy as np
    >>> p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> m = TetMesh(p, [[0, 1, 2, 3]])
    >>> m.n_tets, round(m.volume, 6)
    (1, 0.166667)
    """

    points: NDArray[np.float64]
    tets: NDArray[np.int64]
    region: NDArray[np.int32] | None = None
    region_names: dict[int, str] = field(default_factory=dict)
    point_data: dict[str, np.ndarray] = field(default_factory=dict)
    cell_data: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        pts = _frozen(self.points, np.float64)
        tets = _frozen(np.asarray(self.tets).reshape(-1, 4) if np.size(self.tets) == 0
                       else self.tets, np.int64)
        check_shape(pts, (None, 3), name="points")
        check_shape(tets, (None, 4), name="tets")
        region = np.ones(len(tets), np.int32) if self.region is None else self.region
        region = _frozen(region, np.int32)
        check_shape(region, (len(tets),), name="region")
        names = {int(k): str(v) for k, v in self.region_names.items()}
        for r in _unique_ids(region):
            names.setdefault(int(r), f"region{int(r)}")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "tets", tets)
        object.__setattr__(self, "region", region)
        object.__setattr__(self, "region_names", names)
        object.__setattr__(self, "point_data", _frozen_dict(self.point_data, len(pts), "point_data"))
        object.__setattr__(self, "cell_data", _frozen_dict(self.cell_data, len(tets), "cell_data"))

    # ------------------------------------------------------------------ properties
    @property
    def n_points(self) -> int:
        """Number of points."""
        return len(self.points)

    @property
    def n_tets(self) -> int:
        """Number of tetrahedra."""
        return len(self.tets)

    @property
    def volumes(self) -> NDArray[np.float64]:
        """Signed volume of each tet, ``(n_tets,)``."""
        return tet_volumes(self.points, self.tets)

    @property
    def volume(self) -> float:
        """Total volume."""
        return float(self.volumes.sum())

    def region_volumes(self) -> dict[str, float]:
        """Volume per region label."""
        v = self.volumes
        return {self.region_names[int(r)]: float(v[self.region == r].sum())
                for r in np.unique(self.region)}

    @property
    def bounds(self) -> NDArray[np.float64]:
        """``[xmin, ymin, zmin, xmax, ymax, zmax]``."""
        return np.r_[self.points.min(axis=0), self.points.max(axis=0)]

    def surface(self) -> TriSurface:
        """The boundary surface, outward, with face data ``region`` of the owning tet."""
        faces, owner = boundary_faces(self.tets)
        return TriSurface(self.points, faces, {"region": self.region[owner]})

    # ------------------------------------------------------------------ copies
    def with_data(self, *, point_data: Mapping | None = None, cell_data: Mapping | None = None
                  ) -> TetMesh:
        """A copy with extra point/cell data (same keys are replaced)."""
        return dataclasses.replace(
            self,
            point_data={**self.point_data, **(point_data or {})},
            cell_data={**self.cell_data, **(cell_data or {})},
        )

    def scaled(self, factor: float) -> TetMesh:
        """A copy scaled about the origin."""
        return dataclasses.replace(self, points=self.points * float(factor))

    def translated(self, offset: ArrayLike) -> TetMesh:
        """A copy moved by ``offset``."""
        return dataclasses.replace(self, points=self.points + np.asarray(offset, float))

    def selected(self, mask: ArrayLike) -> TetMesh:
        """The sub-mesh of the tets where ``mask`` is true, with unused points removed."""
        mask = np.asarray(mask, dtype=bool)
        tets = self.tets[mask]
        used = np.unique(tets)
        remap = np.full(self.n_points, -1, np.int64)
        remap[used] = np.arange(len(used))
        return TetMesh(
            self.points[used], remap[tets], self.region[mask], self.region_names,
            {k: v[used] for k, v in self.point_data.items()},
            {k: v[mask] for k, v in self.cell_data.items()},
        )

    def __repr__(self) -> str:
        regions = ", ".join(f"{r}:{n}" for r, n in sorted(self.region_names.items()))
        return (f"<TetMesh: {self.n_points} points, {self.n_tets} tets, regions {{{regions}}}, "
                f"volume {self.volume:.6g}>")


def check_mesh(mesh: TetMesh) -> None:
    """Check the invariants of a :class:`TetMesh`.

    Raises
    ------
    InvalidMeshError
        If an index is out of range, a point is unused or non-finite, or a tet has
        non-positive volume. The message names the first offender.
    """
    t = mesh.tets
    if not np.isfinite(mesh.points).all():
        i = int(np.argmax(~np.isfinite(mesh.points).all(axis=1)))
        raise InvalidMeshError(f"point {i} is not finite: {mesh.points[i]}")
    if t.size and (t.min() < 0 or t.max() >= mesh.n_points):
        raise InvalidMeshError(f"tet indices must lie in [0, {mesh.n_points}); got "
                               f"[{t.min()}, {t.max()}]")
    used = np.zeros(mesh.n_points, bool)
    used[t.ravel()] = True
    if not used.all():
        raise InvalidMeshError(f"{int((~used).sum())} points are unused, e.g. point "
                               f"{int(np.argmin(used))}")
    vol = mesh.volumes
    if (vol <= 0).any():
        i = int(np.argmin(vol))
        raise InvalidMeshError(f"{int((vol <= 0).sum())} tets have non-positive volume; tet {i} "
                               f"has {vol[i]:.3g} at {mesh.points[t[i]].mean(axis=0)}")
