"""Small synthetic volumes and transfer functions shared by the rendering tests."""

from __future__ import annotations

import numpy as np

from slicefem.rendering.transfer import TransferFunction
from slicefem.volume import ImageVolume


def blob(n: int = 41, spacing: float = 1.0) -> ImageVolume:
    """A smooth anisotropic blob in [0, 1], zero near the border (so ray entry phase does
    not matter), centred in an n^3 grid."""
    c = (n - 1) / 2.0
    x = np.arange(n) - c
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    r = np.sqrt(X ** 2 + (1.2 * Y) ** 2 + (0.9 * Z) ** 2 + 0.3 * X * Y)
    v = np.clip(1.0 - r / (0.38 * n), 0.0, 1.0)
    return ImageVolume(v, spacing=(spacing,) * 3, origin=(-c * spacing,) * 3, name="blob")


def smooth_tf(unit: float = 1.0, scale: float = 1.0) -> TransferFunction:
    return TransferFunction(
        [[0, 0, 0, 0], [0.5, 1.0, 0.3, 0.1], [1, 0.2, 0.6, 1.0]],
        [[0, 0], [0.1, 0.0], [1, 0.08 * scale]], unit_distance=unit, name="smooth")


def box_mesh(lo=(-1.0, -1.0, -1.0), hi=(1.0, 1.0, 1.0), n: int = 4):
    """A TetMesh of a box (Delaunay of a grid, positively oriented) with point data
    ``x`` (the x coordinate) and ``von_mises`` (distance from the centre) and cell data
    ``cell_id``."""
    from scipy.spatial import Delaunay

    from slicefem.mesh import TetMesh

    axes = [np.linspace(lo[a], hi[a], n) for a in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    tets = Delaunay(pts).simplices.astype(np.int64)
    p = pts[tets]
    vol = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0])
    tets = tets[np.abs(vol) > 1e-12]
    vol = vol[np.abs(vol) > 1e-12]
    tets[vol < 0] = tets[vol < 0][:, [0, 2, 1, 3]]
    c = 0.5 * (np.asarray(lo) + np.asarray(hi))
    return TetMesh(pts, tets, point_data={"x": pts[:, 0],
                                          "von_mises": np.linalg.norm(pts - c, axis=1)},
                   cell_data={"cell_id": np.arange(len(tets), dtype=float)})


def quad_surface(z: float, half: float = 30.0):
    """An axis-aligned square at height z, facing +z, as a TriSurface."""
    from slicefem.mesh import TriSurface
    pts = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return TriSurface(pts, np.array([[0, 1, 2], [0, 2, 3]]))
