"""Post-processing: strain, stress, von Mises, principal stresses, L2 projection to nodes."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike, NDArray

from slicefem.simulation.assembly import assemble_mass_p1
from slicefem.simulation.quadrature import tet_rule
from slicefem.simulation.space import TetSpace, p1_gradients, shape_gradients

__all__ = ["error_norms", "nodal_projection", "principal_stresses", "strain_at",
           "stress_from_strain", "vertex_average", "von_mises"]


def strain_at(space: TetSpace, u: NDArray[np.float64], bary: ArrayLike | None = None
              ) -> NDArray[np.float64]:
    """Small strain ``sym(∇u)`` at barycentric points of every element.

    Parameters
    ----------
    space : TetSpace
    u : (n_nodes, 3) float
    bary : (q, 4) float, optional
        Default: the centroid (the element mean, since the P2 strain is linear).

    Returns
    -------
    (n_tets, q, 3, 3) float
    """
    bary = np.full((1, 4), 0.25) if bary is None else np.asarray(bary, float).reshape(-1, 4)
    grads, _ = p1_gradients(space.mesh.points, space.mesh.tets)
    G = shape_gradients(space.order, grads, bary)  # (q, n, nb, 3)
    ue = u[space.elements]  # (n, nb, 3)
    H = np.einsum("qnak,nai->nqik", G, ue)  # H[i, k] = d u_i / d x_k
    return 0.5 * (H + H.swapaxes(-1, -2))


def stress_from_strain(eps: NDArray[np.float64], lam: ArrayLike, mu: ArrayLike
                       ) -> NDArray[np.float64]:
    """``σ = λ tr(ε) I + 2 μ ε``; ``lam``/``mu`` broadcast against the leading axes."""
    lam = np.asarray(lam, float)
    mu = np.asarray(mu, float)
    extra = eps.ndim - 2 - lam.ndim
    lam = lam.reshape(lam.shape + (1,) * extra + (1, 1))
    mu = mu.reshape(mu.shape + (1,) * extra + (1, 1))
    tr = np.trace(eps, axis1=-2, axis2=-1)[..., None, None]
    return lam * tr * np.eye(3) + 2.0 * mu * eps


def von_mises(stress: NDArray[np.float64]) -> NDArray[np.float64]:
    """``sqrt(3/2 s:s)`` of ``(..., 3, 3)`` stress tensors."""
    s = stress - np.trace(stress, axis1=-2, axis2=-1)[..., None, None] * np.eye(3) / 3.0
    return np.sqrt(1.5 * np.einsum("...ij,...ij->...", s, s))


def principal_stresses(stress: NDArray[np.float64]) -> NDArray[np.float64]:
    """Principal stresses, descending, ``(..., 3)``."""
    return np.linalg.eigvalsh(stress)[..., ::-1]


def nodal_projection(space: TetSpace, values_q: NDArray[np.float64], bary: NDArray[np.float64],
                     weights: NDArray[np.float64], *, lumped: bool = False
                     ) -> NDArray[np.float64]:
    """L2 projection of per-quadrature-point element values onto continuous P1 on the vertices.

    Parameters
    ----------
    values_q : (n_tets, q, ...) float
    bary, weights : (q, 4), (q,) float
        The rule the values are given on (exact for the data × P1 products for P2 strains
        with the degree-2 rule).
    lumped : bool, default: False
        Row-sum (volume-weighted averaging) instead of the consistent mass matrix.

    Returns
    -------
    (n_points, ...) float
    """
    mesh = space.mesh
    vol = mesh.volumes
    tail = values_q.shape[2:]
    v = values_q.reshape(len(vol), len(weights), -1)
    rhs_e = np.einsum("n,q,qa,nqc->nac", vol, weights, bary, v)  # (n, 4, c)
    rhs = np.zeros((mesh.n_points, v.shape[2]))
    for c in range(v.shape[2]):
        rhs[:, c] = np.bincount(mesh.tets.ravel(), weights=rhs_e[:, :, c].ravel(),
                                minlength=mesh.n_points)
    M = assemble_mass_p1(space)
    d = np.asarray(M.sum(axis=1)).ravel()
    if lumped:
        out = rhs / d[:, None]
    else:
        Minv = sp.diags(1.0 / d)
        out = np.empty_like(rhs)
        for c in range(rhs.shape[1]):
            x0 = rhs[:, c] / d
            x, _ = spla.cg(M, rhs[:, c], x0=x0, rtol=1e-12, atol=0.0, maxiter=500, M=Minv)
            out[:, c] = x
    return out.reshape((mesh.n_points,) + tail)


def stress_rule(order: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The points stresses are sampled at for projection: 1 (P1) or 4 (P2) points."""
    return tet_rule(2 if order == 2 else 1)


def vertex_average(space: TetSpace, values_v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Average over the tets around each vertex of element values at that vertex.

    Parameters
    ----------
    values_v : (n_tets, 4, ...) float
        Value of each element's field at its four vertices (e.g. the P2 stress, linear in
        the element, evaluated with ``bary = eye(4)``).

    Returns
    -------
    (n_points, ...) float
    """
    mesh = space.mesh
    tail = values_v.shape[2:]
    v = values_v.reshape(mesh.n_tets * 4, -1)
    idx = mesh.tets.ravel()
    cnt = np.bincount(idx, minlength=mesh.n_points).astype(float)
    out = np.stack([np.bincount(idx, weights=v[:, c], minlength=mesh.n_points)
                    for c in range(v.shape[1])], axis=1) / np.maximum(cnt, 1.0)[:, None]
    return out.reshape((mesh.n_points,) + tail)


def error_norms(space: TetSpace, u: NDArray[np.float64], exact, grad_exact, lam: ArrayLike,
                mu: ArrayLike, degree: int = 5) -> dict[str, float]:
    """L2 and energy norms of ``u_exact - u_h`` (absolute and relative).

    Parameters
    ----------
    u : (n_nodes, 3) float
    exact : callable ``(k, 3) -> (k, 3)``
    grad_exact : callable ``(k, 3) -> (k, 3, 3)``, ``[i, j] = ∂u_i/∂x_j``
    lam, mu : float or (n_tets,) float

    Returns
    -------
    dict with ``l2``, ``energy``, ``l2_rel``, ``energy_rel``.
    """
    from slicefem.simulation.space import shape_values

    mesh = space.mesh
    bary, w = tet_rule(degree)
    grads, vol = p1_gradients(mesh.points, mesh.tets)
    x = np.einsum("ql,nlk->nqk", bary, mesh.points[mesh.tets]).reshape(-1, 3)
    N = shape_values(space.order, bary)
    ue = u[space.elements]
    uh = np.einsum("qa,nai->nqi", N, ue)
    G = shape_gradients(space.order, grads, bary)
    Hh = np.einsum("qnak,nai->nqik", G, ue)
    n, q = len(vol), len(w)
    ux = np.asarray(exact(x)).reshape(n, q, 3)
    Hx = np.asarray(grad_exact(x)).reshape(n, q, 3, 3)
    wv = vol[:, None] * w[None, :]
    lam = np.broadcast_to(np.asarray(lam, float), (n,))[:, None]
    mu = np.broadcast_to(np.asarray(mu, float), (n,))[:, None]

    def energy(H: NDArray[np.float64]) -> float:
        e = 0.5 * (H + H.swapaxes(-1, -2))
        tr = np.trace(e, axis1=-2, axis2=-1)
        dens = lam * tr**2 + 2.0 * mu * np.einsum("nqij,nqij->nq", e, e)
        return float(np.sqrt(np.sum(wv * dens)))

    l2 = float(np.sqrt(np.sum(wv * np.sum((ux - uh) ** 2, axis=-1))))
    l2x = float(np.sqrt(np.sum(wv * np.sum(ux**2, axis=-1))))
    en, enx = energy(Hx - Hh), energy(Hx)
    return {"l2": l2, "energy": en, "l2_rel": l2 / l2x, "energy_rel": en / enx}
