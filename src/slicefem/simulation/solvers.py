"""Linear solvers for the constrained stiffness system.

Dirichlet conditions are applied by symmetric elimination *in place* (rows and columns of
fixed DOFs zeroed, unit diagonal, right-hand side lifted), so the matrix keeps its
node-interleaved 3x3 block structure for AMG. Methods:

``"cholmod"``
    Sparse Cholesky (scikit-sparse CHOLMOD, when installed).
``"amg"``
    CG preconditioned by pyamg smoothed aggregation on the 3x3 BSR matrix with the six
    rigid-body modes as near-null space.
``"p2mg"``
    (P2 only) CG with a two-level P2→P1 preconditioner: symmetric block Gauss–Seidel on
    P2, AMG V-cycle on the P1 stiffness of the same mesh.
``"direct"``
    scipy SuperLU; refused above 50 000 DOFs (it took 325 s and 5.6 GB at 105 k here).
``"auto"``
    CHOLMOD (when installed and its fill fits in memory) up to 100 000 DOFs, or at any
    size for stiffness contrasts ≥ 1e3; else p2mg for P2 and AMG for P1; SuperLU only
    for small systems without CHOLMOD. (CG iteration counts grow with element aspect ratio and stiffness contrast — 86 on a one-layer
    graded cylinder, 147 for P1 on the enamel/dentin/pulp molar — so the robust direct
    solver is preferred while its fill is cheap.)
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from slicefem._errors import InputError, MissingDependencyError, SlicefemError

__all__ = ["METHODS", "SolveInfo", "SolverError", "apply_dirichlet", "choose_method",
           "has_cholmod", "rigid_modes", "solve_system"]

log = logging.getLogger(__name__)

METHODS = ("auto", "cholmod", "amg", "p2mg", "direct")
DIRECT_MAX_DOFS = 50_000
CHOLMOD_AUTO_MAX_DOFS = 100_000
CONTRAST_DIRECT = 1e3


class SolverError(SlicefemError, RuntimeError):
    """An iterative solver did not converge or a factorisation failed."""


@dataclass(frozen=True, slots=True)
class SolveInfo:
    """What the solver did.

    Attributes
    ----------
    method : str
    iterations : int
        CG iterations (0 for direct methods).
    residual : float
        ``‖K u - f‖ / ‖f‖`` over the free DOFs.
    setup_s, solve_s : float
        Wall seconds for factorisation / AMG setup and for the solve.
    n_dofs, n_free : int
    """

    method: str
    iterations: int
    residual: float
    setup_s: float
    solve_s: float
    n_dofs: int
    n_free: int


def has_cholmod() -> bool:
    """Whether scikit-sparse's CHOLMOD is importable."""
    try:
        import sksparse.cholmod  # noqa: F401
    except ImportError:
        return False
    return True


def _available_memory() -> float:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))


def choose_method(n_dofs: int, order: int, contrast: float = 1.0) -> str:
    """The automatic choice (see the module docstring).

    ``contrast`` is the ratio of the largest to the smallest shear modulus: above
    :data:`CONTRAST_DIRECT` CHOLMOD is used at any size whose fill fits in memory (CG
    took 513 iterations with p2mg on the enamel/dentin/pulp molar, contrast 4e4).
    """
    # measured fill: nnz(L) ≈ 9e7 * (n / 1.05e5)^1.4 (materials.md §4.1); ~3x that in bytes
    fill_bytes = 8 * 9e7 * (n_dofs / 1.05e5) ** 1.4 * 3.0
    if (has_cholmod() and (n_dofs <= CHOLMOD_AUTO_MAX_DOFS or contrast >= CONTRAST_DIRECT)
            and fill_bytes < 0.6 * _available_memory()):
        return "cholmod"
    if n_dofs <= 3000 and not has_cholmod():
        return "direct"
    return "p2mg" if order == 2 else "amg"


def rigid_modes(nodes: NDArray[np.float64]) -> NDArray[np.float64]:
    """The six rigid-body modes on node-interleaved DOFs, ``(3 n_nodes, 6)``.

    Columns: translations x, y, z; rotations about x, y, z (about the centroid).
    """
    x, y, z = (nodes - nodes.mean(axis=0)).T
    B = np.zeros((3 * len(nodes), 6))
    for c in range(3):
        B[c::3, c] = 1.0
    B[1::3, 3], B[2::3, 3] = -z, y   # rotation about x
    B[0::3, 4], B[2::3, 4] = z, -x   # rotation about y
    B[0::3, 5], B[1::3, 5] = -y, x   # rotation about z
    return B


def apply_dirichlet(K: sp.csr_matrix, f: NDArray[np.float64], fixed: NDArray[np.bool_],
                    values: NDArray[np.float64]) -> tuple[sp.csr_matrix, NDArray[np.float64]]:
    """Symmetric elimination of fixed DOFs, keeping the matrix size.

    Returns
    -------
    K_mod : csr_matrix
        Rows and columns of fixed DOFs zeroed, 1 on their diagonal.
    rhs : (n_dofs,) float
        ``f - K[:, fixed] @ values`` on free DOFs and ``values`` on fixed ones.
    """
    K = K.tocsr()
    ug = np.where(fixed, values, 0.0)
    rhs = f - K @ ug
    rhs[fixed] = values[fixed]
    rows = np.repeat(np.arange(K.shape[0]), np.diff(K.indptr))
    keep = ~(fixed[rows] | fixed[K.indices])
    Km = sp.csr_matrix((K.data * keep, K.indices.copy(), K.indptr.copy()), shape=K.shape)
    Km = Km + sp.diags(fixed.astype(float), format="csr")
    Km.eliminate_zeros()
    return Km, rhs


def _cg(A: sp.spmatrix, b: NDArray[np.float64], M: Callable | spla.LinearOperator, tol: float,
        maxiter: int) -> tuple[NDArray[np.float64], int]:
    it = [0]

    def cb(_x: NDArray[np.float64]) -> None:
        it[0] += 1

    x, status = spla.cg(A, b, rtol=tol, atol=0.0, maxiter=maxiter, M=M, callback=cb)
    if status != 0:
        res = np.linalg.norm(b - A @ x) / max(np.linalg.norm(b), 1e-300)
        raise SolverError(f"CG did not converge to {tol:g} in {maxiter} iterations "
                          f"(relative residual {res:.2e}); try solver='cholmod'")
    return x, it[0]


def _amg_hierarchy(A: sp.csr_matrix, B: NDArray[np.float64]):  # noqa: ANN202
    try:
        import pyamg
    except ImportError as err:  # pragma: no cover - pyamg is a dependency
        raise MissingDependencyError("pyamg is needed for solver='amg': pip install pyamg") from err
    # max_coarse counts block rows (6x6 below the finest level)
    return pyamg.smoothed_aggregation_solver(A.tobsr(blocksize=(3, 3)), B=B, max_coarse=100,
                                             coarse_solver="splu")


def _p2_prolongation(edges: NDArray[np.int64], n_points: int) -> sp.csr_matrix:
    """P1 → P2 interpolation on node-interleaved DOFs, ``(3 n_nodes2, 3 n_points)``."""
    ne = len(edges)
    r_v = np.arange(n_points)
    rows = np.r_[r_v, n_points + np.repeat(np.arange(ne), 2)]
    cols = np.r_[r_v, edges.ravel()]
    vals = np.r_[np.ones(n_points), np.full(2 * ne, 0.5)]
    P = sp.csr_matrix((vals, (rows, cols)), shape=(n_points + ne, n_points))
    return sp.kron(P, sp.identity(3), format="csr")


def solve_system(K: sp.csr_matrix, f: NDArray[np.float64], fixed: NDArray[np.bool_],
                 values: NDArray[np.float64], nodes: NDArray[np.float64], *,
                 method: str = "auto", tol: float = 1e-8, maxiter: int = 2000,
                 p2_edges: NDArray[np.int64] | None = None, contrast: float = 1.0,
                 ) -> tuple[NDArray[np.float64], SolveInfo]:
    """Solve ``K u = f`` with ``u[fixed] = values[fixed]``.

    Parameters
    ----------
    K : (n, n) csr_matrix
    f, values : (n,) float
    fixed : (n,) bool
    nodes : (n / 3, 3) float
        Node coordinates (rigid-body modes for AMG).
    method : str, default: "auto"
        One of :data:`METHODS`.
    tol : float, default: 1e-8
        Relative residual for CG.
    p2_edges : (n_edges, 2) int, optional
        For P2 spaces: the vertex pairs of the edge nodes (enables ``"p2mg"``); the
        vertices must be the first ``n_nodes - n_edges`` nodes.
    contrast : float, default: 1.0
        Largest / smallest shear modulus, for the automatic choice.

    Returns
    -------
    u : (n,) float
    info : SolveInfo

    Raises
    ------
    InputError
        Unknown method, or ``"direct"`` on a large system.
    SolverError
        Non-convergence or a failed factorisation.
    """
    if method not in METHODS:
        raise InputError(f"solver must be one of {', '.join(METHODS)}; got {method!r}")
    n = K.shape[0]
    fixed = np.asarray(fixed, bool)
    order = 2 if p2_edges is not None else 1
    if method == "auto":
        method = choose_method(n, order, contrast)
    if method == "p2mg" and p2_edges is None:
        method = "amg"
    t0 = time.perf_counter()
    A, b = apply_dirichlet(K, f, fixed, values)
    iters = 0
    if method == "cholmod":
        try:
            from sksparse.cholmod import CholmodError, cholesky
        except ImportError as err:
            raise MissingDependencyError("solver='cholmod' needs scikit-sparse: "
                                         "pip install 'slicefem[cholmod]'") from err
        try:
            factor = cholesky(A.tocsc())
        except CholmodError as err:
            raise SolverError(f"CHOLMOD failed on {n} DOFs: {err}") from err
        t1 = time.perf_counter()
        u = factor(b)
    elif method == "direct":
        if n > DIRECT_MAX_DOFS:
            raise InputError(f"solver='direct' (SuperLU) is refused above {DIRECT_MAX_DOFS} DOFs "
                             f"(got {n}); use 'amg' or 'cholmod'")
        lu = spla.splu(A.tocsc())
        t1 = time.perf_counter()
        u = lu.solve(b)
    elif method == "amg":
        B = rigid_modes(nodes)
        B[fixed] = 0.0
        ml = _amg_hierarchy(A, B)
        t1 = time.perf_counter()
        u, iters = _cg(A, b, ml.aspreconditioner(cycle="V"), tol, maxiter)
    else:  # p2mg
        M = _p2mg_preconditioner(A, fixed, nodes, p2_edges)  # type: ignore[arg-type]
        t1 = time.perf_counter()
        u, iters = _cg(A, b, M, tol, maxiter)
    t2 = time.perf_counter()
    free = ~fixed
    r = (f - K @ u)[free]
    ref = np.linalg.norm(np.where(free, b, 0.0))
    res = float(np.linalg.norm(r) / ref) if ref > 0 else float(np.linalg.norm(r))
    info = SolveInfo(method, int(iters), res, t1 - t0, t2 - t1, n, int(free.sum()))
    log.info("solved %d dofs with %s: %d it, residual %.2e, %.2f + %.2f s", n, method, iters,
             res, t1 - t0, t2 - t1)
    return u, info


def _p2mg_preconditioner(A: sp.csr_matrix, fixed: NDArray[np.bool_], nodes: NDArray[np.float64],
                         edges: NDArray[np.int64]) -> spla.LinearOperator:
    """Two-level P2→P1 preconditioner, symmetric: forward block Gauss–Seidel, Galerkin
    coarse correction on the P1 (vertex) space, backward block Gauss–Seidel.

    The coarse operator is ``Pᵀ A P`` with ``P`` the P1→P2 interpolation restricted to the
    free fine DOFs (the P1 stiffness of the mesh where nothing is fixed). It is factorised
    by CHOLMOD up to 150 000 coarse DOFs, else approximated by one SA-AMG V-cycle.
    """
    from pyamg.relaxation.relaxation import gauss_seidel

    n_points = len(nodes) - len(edges)
    P = sp.diags((~fixed).astype(float)) @ _p2_prolongation(edges, n_points)
    PT = P.T.tocsr()
    Kc = (PT @ A @ P).tocsr()
    # coarse DOFs that no free fine DOF sees (fixed vertex surrounded by fixed nodes)
    dead = Kc.diagonal() == 0
    if dead.any():
        Kc = Kc + sp.diags(dead.astype(float), format="csr")
    if has_cholmod() and Kc.shape[0] <= 150_000:
        from sksparse.cholmod import cholesky

        # Kc is only semi-definite when some combination of coarse functions vanishes on
        # every free fine DOF (e.g. one element layer with both ends fixed); its null space
        # is that of P, so a tiny shift changes nothing that P lets through.
        beta = 1e-10 * float(np.abs(Kc.diagonal()).max())
        coarse = cholesky(Kc.tocsc(), beta=beta)
    else:
        B = rigid_modes(nodes[:n_points])
        B[dead] = 0.0
        coarse = _amg_hierarchy(Kc, B).aspreconditioner(cycle="V")
    Ab = A.tobsr(blocksize=(3, 3))
    n = A.shape[0]

    def apply(r: NDArray[np.float64]) -> NDArray[np.float64]:
        r = np.asarray(r, dtype=float).ravel()
        x = np.zeros(n)
        gauss_seidel(Ab, x, r, iterations=1, sweep="forward")
        x += P @ coarse(PT @ (r - Ab @ x))
        gauss_seidel(Ab, x, r, iterations=1, sweep="backward")
        return x

    return spla.LinearOperator((n, n), matvec=apply, dtype=float)
