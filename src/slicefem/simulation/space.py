"""Lagrange P1 (4-node) and P2 (10-node) displacement spaces on a :class:`TetMesh`.

Node numbering: the mesh vertices first (``0 .. n_points-1``), then for P2 one node per
edge at the edge midpoint (straight edges). The local order of a 10-node tet is the
VTK / CalculiX C3D10 one: vertices 0-3, then edges (0,1), (1,2), (0,2), (0,3), (1,3), (2,3).
DOF ``3 * node + component`` (node-interleaved, so a 3x3 BSR view is free).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from slicefem._errors import InputError, InvalidMeshError
from slicefem.mesh import TetMesh

__all__ = ["TET_EDGES", "TetSpace", "face_nodes", "p1_gradients", "shape_gradients",
           "shape_values", "tet_space"]

#: Local edges of a tet in 10-node order (nodes 4..9).
TET_EDGES = np.array([[0, 1], [1, 2], [0, 2], [0, 3], [1, 3], [2, 3]], dtype=np.int64)
# Local edges of a triangle face (nodes 3..5 of a 6-node triangle).
TRI_EDGES = np.array([[0, 1], [1, 2], [0, 2]], dtype=np.int64)


@dataclass(frozen=True, slots=True)
class TetSpace:
    """A P1 or P2 displacement space.

    Attributes
    ----------
    mesh : TetMesh
    order : int
        1 or 2.
    nodes : (n_nodes, 3) float
        Node coordinates: the mesh points, then (P2) the edge midpoints.
    elements : (n_tets, 4 | 10) int
        Nodes of each element in local order.
    edges : (n_edges, 2) int
        Vertex pairs of the edge nodes (empty for P1); edge node ``n_points + e``.
    """

    mesh: TetMesh
    order: int
    nodes: NDArray[np.float64]
    elements: NDArray[np.int64]
    edges: NDArray[np.int64]

    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return len(self.nodes)

    @property
    def n_dofs(self) -> int:
        """Number of degrees of freedom, ``3 * n_nodes``."""
        return 3 * len(self.nodes)

    @property
    def nodes_per_element(self) -> int:
        """4 (P1) or 10 (P2)."""
        return self.elements.shape[1]

    def edge_lookup(self, pairs: NDArray[np.int64]) -> NDArray[np.int64]:
        """Edge-node ids of vertex pairs ``(k, 2)`` (each must be a mesh edge)."""
        n = self.mesh.n_points
        key = np.sort(pairs, axis=1)
        k = key[:, 0] * n + key[:, 1]
        ek = self.edges[:, 0] * n + self.edges[:, 1]  # edges are sorted rows, keys increasing
        pos = np.searchsorted(ek, k)
        pos = np.minimum(pos, max(len(ek) - 1, 0))
        if len(k) and not np.array_equal(ek[pos], k):
            raise InputError("face or edge not in the mesh")
        return n + pos

    def __repr__(self) -> str:
        return (f"<TetSpace P{self.order}: {self.n_nodes} nodes, {self.n_dofs} dofs, "
                f"{len(self.elements)} tets>")


def tet_space(mesh: TetMesh, order: int | str = 2) -> TetSpace:
    """The P1 or P2 space of ``mesh``.

    Parameters
    ----------
    mesh : TetMesh
    order : {1, 2, "P1", "P2"}, default: 2

    Returns
    -------
    TetSpace

    Examples
    --------
    >>> import numpy as np
    >>> from slicefem.mesh import TetMesh
    >>> m = TetMesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.]]), [[0, 1, 2, 3]])
    >>> tet_space(m, "P2").n_nodes
    10
    """
    o = {"1": 1, "2": 2, "P1": 1, "P2": 2}.get(str(order).upper())
    if o is None:
        raise InputError(f"element must be 'P1' or 'P2'; got {order!r}")
    tets = mesh.tets
    if o == 1:
        return TetSpace(mesh, 1, mesh.points, tets, np.zeros((0, 2), np.int64))
    n = mesh.n_points
    pairs = np.sort(tets[:, TET_EDGES].reshape(-1, 2), axis=1)
    key = pairs[:, 0] * n + pairs[:, 1]
    uniq, inv = np.unique(key, return_inverse=True)
    edges = np.c_[uniq // n, uniq % n].astype(np.int64)
    elements = np.hstack([tets, n + inv.reshape(-1, 6)])
    nodes = np.vstack([mesh.points, 0.5 * (mesh.points[edges[:, 0]] + mesh.points[edges[:, 1]])])
    return TetSpace(mesh, 2, nodes, np.ascontiguousarray(elements), edges)


def p1_gradients(points: NDArray[np.float64], tets: NDArray[np.int64]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Gradients of the barycentric coordinates and the volumes.

    Returns
    -------
    grads : (n_tets, 4, 3) float
        ``grads[t, a]`` = gradient of barycentric coordinate ``a`` in tet ``t``.
    volumes : (n_tets,) float

    Raises
    ------
    InvalidMeshError
        If a tet is degenerate or inverted.
    """
    p = points[tets]
    J = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=2)  # columns
    det = np.linalg.det(J)
    if (det <= 0).any():
        i = int(np.argmin(det))
        raise InvalidMeshError(f"{int((det <= 0).sum())} tets have non-positive volume; tet {i} "
                               f"has {det[i] / 6:.3g}")
    Jinv = np.linalg.inv(J)  # rows: gradients of L1..L3
    g = np.empty((len(tets), 4, 3))
    g[:, 1:] = Jinv
    g[:, 0] = -Jinv.sum(axis=1)
    return g, det / 6.0


def shape_values(order: int, bary: NDArray[np.float64]) -> NDArray[np.float64]:
    """Shape functions at barycentric points ``(q, 4)`` → ``(q, 4 | 10)``."""
    L = np.asarray(bary, float)
    if order == 1:
        return L.copy()
    v = L * (2.0 * L - 1.0)
    e = 4.0 * L[:, TET_EDGES[:, 0]] * L[:, TET_EDGES[:, 1]]
    return np.hstack([v, e])


def _dN_dL(order: int, bary: NDArray[np.float64]) -> NDArray[np.float64]:
    """Derivatives of the shape functions with respect to the barycentrics, ``(q, nb, 4)``."""
    L = np.asarray(bary, float)
    q = len(L)
    if order == 1:
        return np.broadcast_to(np.eye(4), (q, 4, 4)).copy()
    d = np.zeros((q, 10, 4))
    for a in range(4):
        d[:, a, a] = 4.0 * L[:, a] - 1.0
    for k, (i, j) in enumerate(TET_EDGES):
        d[:, 4 + k, i] = 4.0 * L[:, j]
        d[:, 4 + k, j] = 4.0 * L[:, i]
    return d


def shape_gradients(order: int, grads: NDArray[np.float64], bary: NDArray[np.float64]
                    ) -> NDArray[np.float64]:
    """Physical shape-function gradients at quadrature points.

    Parameters
    ----------
    order : int
    grads : (n_tets, 4, 3) float
        From :func:`p1_gradients`.
    bary : (q, 4) float

    Returns
    -------
    (q, n_tets, 4 | 10, 3) float
    """
    d = _dN_dL(order, bary)  # (q, nb, 4)
    return np.einsum("qal,nlk->qnak", d, grads, optimize=True)


def face_nodes(space: TetSpace, faces: NDArray[np.int64]) -> NDArray[np.int64]:
    """Nodes of boundary faces: ``(k, 3)`` for P1, ``(k, 6)`` for P2 (vertices then edges
    (0,1), (1,2), (0,2))."""
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    if space.order == 1:
        return faces
    e = space.edge_lookup(faces[:, TRI_EDGES].reshape(-1, 2)).reshape(-1, 3)
    return np.hstack([faces, e])
