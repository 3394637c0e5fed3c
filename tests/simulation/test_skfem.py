"""Agreement with scikit-fem (test dependency) on the same mesh and problem."""

from __future__ import annotations

import numpy as np
import pytest

from slicefem.mesh import TetMesh
from slicefem.simulation import (
    Load,
    Material,
    Support,
    assemble_stiffness,
    box_mesh,
    distorted,
    solve_elasticity,
    tet_space,
)

from .helpers import faces_where

skfem = pytest.importorskip("skfem")
from skfem import (  # noqa: E402
    Basis,
    ElementTetP1,
    ElementTetP2,
    ElementVector,
    FacetBasis,
    LinearForm,
    MeshTet,
    asm,
    condense,
    solve,
)
from skfem.models.elasticity import lame_parameters, linear_elasticity  # noqa: E402

L = 3.0


@pytest.fixture(scope="module")
def mesh() -> TetMesh:
    m = distorted(box_mesh((6, 2, 2), size=(L, 1.0, 1.0)), 0.04, 3)
    c = m.points[m.tets].mean(axis=1)
    region = np.where(c[:, 0] < 1.0, 1, 2).astype(np.int32)
    return TetMesh(m.points, m.tets, region, {1: "enamel", 2: "dentin"})


@pytest.mark.parametrize("element", ["P1", "P2"])
def test_same_solution_as_scikit_fem(mesh, element):
    mats = {"enamel": Material(84100.0, 0.33), "dentin": Material(18600.0, 0.31)}
    traction = np.array([0.0, 0.5, -2.0])
    ours = solve_elasticity(
        mesh, mats, [Support(faces=faces_where(mesh, lambda p: p[:, 0] < 1e-9))],
        [Load("traction", traction, faces=faces_where(mesh, lambda p: p[:, 0] > L - 1e-9))],
        element=element, solver="cholmod")

    m = MeshTet(mesh.points.T.copy(), mesh.tets.T.copy())
    e = ElementVector(ElementTetP1() if element == "P1" else ElementTetP2())
    ib = Basis(m, e, intorder=2)
    lam0 = np.array([lame_parameters(84100.0, 0.33)[0], lame_parameters(18600.0, 0.31)[0]])
    mu0 = np.array([lame_parameters(84100.0, 0.33)[1], lame_parameters(18600.0, 0.31)[1]])
    rid = mesh.region - 1
    from skfem import ElementTetP0

    b0 = ib.with_element(ElementTetP0())
    lam_q = b0.interpolate(lam0[rid])
    mu_q = b0.interpolate(mu0[rid])

    from skfem import BilinearForm
    from skfem.helpers import ddot, sym_grad, trace

    @BilinearForm
    def elast(u, v, w):
        eps_u, eps_v = sym_grad(u), sym_grad(v)
        return w["lam"] * trace(eps_u) * trace(eps_v) + 2.0 * w["mu"] * ddot(eps_u, eps_v)

    K = asm(elast, ib, lam=lam_q, mu=mu_q)
    fb = FacetBasis(m, e, facets=m.facets_satisfying(lambda x: x[0] > L - 1e-9), intorder=4)

    @LinearForm
    def load(v, w):
        return traction[0] * v[0] + traction[1] * v[1] + traction[2] * v[2]

    f = asm(load, fb)
    D = ib.get_dofs(lambda x: x[0] < 1e-9).all()
    u = solve(*condense(K, f, D=D))
    u_vert = u[ib.nodal_dofs].T  # (n_points, 3)
    scale = np.abs(u_vert).max()
    np.testing.assert_allclose(ours.displacement, u_vert, rtol=0, atol=1e-8 * scale)
    # same strain energy, and our matrix equals scikit-fem's standard model on one material
    assert ours.strain_energy == pytest.approx(0.5 * u @ (K @ u), rel=1e-8)


def test_stiffness_equals_scikit_fem_matrix():
    mesh = distorted(box_mesh(2), 0.05, 1)
    m = MeshTet(mesh.points.T.copy(), mesh.tets.T.copy())
    lam, mu = lame_parameters(1000.0, 0.3)
    for element, E in (("P1", ElementTetP1()), ("P2", ElementTetP2())):
        ib = Basis(m, ElementVector(E), intorder=2)
        Ks = asm(linear_elasticity(lam, mu), ib)
        space = tet_space(mesh, element)
        Ko = assemble_stiffness(space, lam, mu)
        # map scikit-fem DOFs onto ours through the node coordinates
        xs = ib.doflocs.T  # (n_dofs, 3), each dof's location
        comp = np.empty(ib.N, int)
        for c in range(3):
            comp[ib.nodal_dofs[c]] = c
            if element == "P2":
                comp[ib.edge_dofs[c]] = c
        key = {tuple(np.round(p, 12)): i for i, p in enumerate(space.nodes)}
        node = np.array([key[tuple(np.round(p, 12))] for p in xs])
        perm = 3 * node + comp
        Kp = Ko[perm][:, perm]
        assert abs(Kp - Ks).max() <= 1e-10 * abs(Ks).max()
