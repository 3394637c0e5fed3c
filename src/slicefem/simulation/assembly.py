"""Vectorised assembly of the elastic stiffness, body forces and the P1 mass matrix.

No Python loop over elements: the element matrices of a chunk of tets are built with one
batched ``matmul`` on ``(n_tets, q, 3 nb)`` gradient arrays (``nb`` = 4 or 10 nodes) and
summed into CSR through COO (duplicates summed). Chunks bound the peak memory.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from slicefem.simulation.quadrature import tet_rule
from slicefem.simulation.space import TetSpace, p1_gradients, shape_gradients, shape_values

__all__ = ["assemble_body_force", "assemble_mass_p1", "assemble_stiffness", "element_dofs",
           "quadrature_points"]

# element-matrix entries per chunk (each float64 + 2 int indices ≈ 16-24 bytes, plus the
# einsum temporaries: ~100 bytes per entry at the peak, so ~2.4 GB per chunk)
_CHUNK_ENTRIES = 24_000_000


def element_dofs(elements: NDArray[np.int64]) -> NDArray[np.int64]:
    """``(n_tets, 3 nb)`` node-interleaved DOFs of each element."""
    return (3 * elements[:, :, None] + np.arange(3)).reshape(len(elements), -1)


def _chunks(n: int, per: int) -> list[slice]:
    step = max(1, _CHUNK_ENTRIES // per)
    return [slice(s, min(n, s + step)) for s in range(0, n, step)]


def _index_dtype(n_dofs: int) -> type:
    return np.int32 if n_dofs < 2**31 - 1 else np.int64


def assemble_stiffness(space: TetSpace, lam: ArrayLike, mu: ArrayLike) -> sp.csr_matrix:
    """The stiffness matrix of isotropic linear elasticity.

    ``K[(a,i),(b,j)] = ∫ λ ∂_i N_a ∂_j N_b + μ ∂_j N_a ∂_i N_b + μ δ_ij ∇N_a·∇N_b``,
    integrated exactly (P1: 1 point; P2: the degree-2 4-point rule).

    Parameters
    ----------
    space : TetSpace
    lam, mu : float or (n_tets,) float
        Lamé parameters per element (MPa).

    Returns
    -------
    (n_dofs, n_dofs) scipy.sparse.csr_matrix
        Symmetric.
    """
    m = len(space.elements)
    lam = np.broadcast_to(np.asarray(lam, float), (m,))
    mu = np.broadcast_to(np.asarray(mu, float), (m,))
    bary, w = tet_rule(2 * (space.order - 1))
    nb = space.nodes_per_element
    nd = 3 * nb
    idt = _index_dtype(space.n_dofs)
    parts = []
    mesh = space.mesh
    vdiag = np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0])
    for s in _chunks(m, nd * nd * 3):
        grads, vol = p1_gradients(mesh.points, mesh.tets[s])
        G = shape_gradients(space.order, grads, bary)  # (q, n, nb, 3)
        n, q = len(vol), len(w)
        # Voigt strain-displacement matrix, engineering shears (yz, xz, xy): (n, q, 6, nb, 3)
        B = np.zeros((n, q, 6, nb, 3))
        Gt = G.transpose(1, 0, 2, 3)
        for i in range(3):
            B[:, :, i, :, i] = Gt[..., i]
        B[:, :, 3, :, 1], B[:, :, 3, :, 2] = Gt[..., 2], Gt[..., 1]
        B[:, :, 4, :, 0], B[:, :, 4, :, 2] = Gt[..., 2], Gt[..., 0]
        B[:, :, 5, :, 0], B[:, :, 5, :, 1] = Gt[..., 1], Gt[..., 0]
        B = B.reshape(n, q, 6, nd)
        div = B[:, :, 0] + B[:, :, 1] + B[:, :, 2]  # (n, q, nd)
        wv = (vol[:, None] * w[None, :])[:, :, None, None]
        DB = mu[s, None, None, None] * vdiag[None, None, :, None] * B
        DB[:, :, :3] += (lam[s, None, None] * div)[:, :, None, :]
        DB *= wv
        Ke = np.matmul(B.reshape(n, q * 6, nd).transpose(0, 2, 1), DB.reshape(n, q * 6, nd))
        del B, DB, div
        dofs = element_dofs(space.elements[s]).astype(idt)
        rows = np.repeat(dofs, nd, axis=1).ravel()
        cols = np.tile(dofs, (1, nd)).ravel()
        parts.append(sp.coo_matrix((Ke.ravel(), (rows, cols)), shape=(space.n_dofs,) * 2).tocsr())
        del Ke, rows, cols
    if not parts:
        return sp.csr_matrix((space.n_dofs, space.n_dofs))
    while len(parts) > 1:  # pairwise (tree) sum: O(nnz log chunks), not O(nnz chunks)
        parts = [parts[i] + parts[i + 1] if i + 1 < len(parts) else parts[i]
                 for i in range(0, len(parts), 2)]
    K = parts[0]
    K.sum_duplicates()
    return K


def quadrature_points(space: TetSpace, degree: int
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Physical quadrature points, weights×volume and shape values.

    Returns
    -------
    x : (n_tets, q, 3) float
    wv : (n_tets, q) float
    N : (q, nb) float
    """
    bary, w = tet_rule(degree)
    mesh = space.mesh
    vol = mesh.volumes
    x = np.einsum("ql,nlk->nqk", bary, mesh.points[mesh.tets])
    return x, vol[:, None] * w[None, :], shape_values(space.order, bary)


def assemble_body_force(space: TetSpace,
                        f: ArrayLike | Callable[[NDArray[np.float64]], ArrayLike],
                        mask: ArrayLike | None = None, degree: int = 5) -> NDArray[np.float64]:
    """Load vector of a body force density ``f`` (N/mm³).

    Parameters
    ----------
    space : TetSpace
    f : (3,) float, or callable ``(k, 3) points -> (k, 3)``
    mask : (n_tets,) bool, optional
        Elements it acts on (default all).
    degree : int, default: 5
        Quadrature degree.

    Returns
    -------
    (n_dofs,) float
    """
    x, wv, N = quadrature_points(space, degree)
    if mask is not None:
        mask = np.asarray(mask, bool)
        x, wv, el = x[mask], wv[mask], space.elements[mask]
    else:
        el = space.elements
    if callable(f):
        fx = np.asarray(f(x.reshape(-1, 3)), float).reshape(x.shape)
    else:
        fx = np.broadcast_to(np.asarray(f, float), x.shape)
    fe = np.einsum("nq,qa,nqk->nak", wv, N, fx)  # (n, nb, 3)
    out = np.bincount(element_dofs(el).ravel(), weights=fe.ravel(), minlength=space.n_dofs)
    return out


def assemble_mass_p1(space: TetSpace) -> sp.csr_matrix:
    """The scalar P1 mass matrix on the mesh vertices, ``(n_points, n_points)``."""
    mesh = space.mesh
    vol = mesh.volumes
    local = (np.ones((4, 4)) + np.eye(4)) / 20.0
    data = vol[:, None, None] * local
    rows = np.repeat(mesh.tets, 4, axis=1).ravel()
    cols = np.tile(mesh.tets, (1, 4)).ravel()
    return sp.coo_matrix((data.ravel(), (rows, cols)), shape=(mesh.n_points,) * 2).tocsr()
