"""Exactness: constant-strain patch tests (random distortion, MacNeal–Harder) and pure bending."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import Delaunay

from slicefem.mesh import TetMesh
from slicefem.simulation import Material, Support, box_mesh, distorted, solve_elasticity
from slicefem.simulation.post import stress_from_strain, strain_at
from slicefem.simulation.quadrature import tet_rule

from .helpers import all_boundary

MH_INTERIOR = np.array([
    [0.249, 0.342, 0.192], [0.826, 0.288, 0.288], [0.850, 0.649, 0.263], [0.273, 0.750, 0.230],
    [0.320, 0.186, 0.643], [0.677, 0.305, 0.683], [0.788, 0.693, 0.644], [0.165, 0.745, 0.702],
])


def macneal_harder_mesh() -> TetMesh:
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    pts = np.vstack([corners, MH_INTERIOR])
    tets = Delaunay(pts).simplices.astype(np.int64)
    p = pts[tets]
    vol = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))
    tets = tets[np.abs(vol) > 1e-12]
    vol = vol[np.abs(vol) > 1e-12]
    tets[vol < 0] = tets[vol < 0][:, [0, 2, 1, 3]]
    return TetMesh(pts, tets)


def linear_field(A, c):
    return lambda x: x @ np.asarray(A).T + np.asarray(c)


def qp_stress(res):
    bary, _ = tet_rule(5)
    return stress_from_strain(strain_at(res.space, res.node_displacement, bary), res.lam, res.mu)


@pytest.mark.parametrize("element", ["P1", "P2"])
def test_macneal_harder_patch(element):
    mesh = macneal_harder_mesh()
    assert abs(mesh.volume - 1.0) < 1e-12
    A = 1e-3 * np.array([[2, 1, 1], [1, 2, 1], [1, 1, 2]]) / 2.0
    u = linear_field(A, [0, 0, 0])
    res = solve_elasticity(mesh, Material(1e6, 0.25),
                           [Support(faces=all_boundary(mesh), displacement=u)], [],
                           element=element, solver="cholmod")
    s = qp_stress(res)
    np.testing.assert_allclose(s[..., [0, 1, 2], [0, 1, 2]], 2000.0, rtol=1e-10)
    np.testing.assert_allclose(s[..., [0, 1, 0], [1, 2, 2]], 400.0, rtol=1e-10)
    # interior nodes (not prescribed) reproduce the linear field
    np.testing.assert_allclose(res.node_displacement, u(res.space.nodes), atol=1e-10 * 2e-3)


@pytest.mark.parametrize("element", ["P1", "P2"])
def test_distorted_patch(element, rng):
    mesh = distorted(box_mesh(4), 0.08, rng)
    assert (mesh.volumes > 0).all()
    A = rng.normal(size=(3, 3))
    c = rng.normal(size=3)
    u = linear_field(A, c)
    mat = Material(200.0, 0.3)
    res = solve_elasticity(mesh, mat, [Support(faces=all_boundary(mesh), displacement=u)], [],
                           element=element, solver="cholmod")
    scale = np.abs(u(mesh.points)).max()
    np.testing.assert_allclose(res.node_displacement, u(res.space.nodes), atol=1e-10 * scale)
    eps = 0.5 * (A + A.T)
    lam, mu = mat.lame
    sig = lam * np.trace(eps) * np.eye(3) + 2 * mu * eps
    s = qp_stress(res)
    assert np.abs(s - sig).max() <= 1e-10 * np.abs(sig).max()
    w_exact = 0.5 * np.sum(sig * eps) * mesh.volume
    assert abs(res.strain_energy - w_exact) <= 1e-10 * res.strain_energy


def test_pure_bending_exact_for_p2(rng):
    E, nu, kappa = 1000.0, 0.3, 0.01
    mesh = distorted(box_mesh((5, 2, 2), size=(5.0, 1.0, 1.0), origin=(0, -0.5, -0.5)), 0.05, rng)

    def u(x):
        X, Y, Z = x.T
        return np.c_[-kappa * X * Z, nu * kappa * Y * Z, 0.5 * kappa * (X**2 + nu * (Z**2 - Y**2))]

    out = {}
    for element in ("P1", "P2"):
        res = solve_elasticity(mesh, Material(E, nu),
                               [Support(faces=all_boundary(mesh), displacement=u)], [],
                               element=element, solver="cholmod")
        err = np.abs(res.node_displacement - u(res.space.nodes)).max()
        err /= np.abs(u(mesh.points)).max()
        s = qp_stress(res)
        out[element] = err
        if element == "P2":
            bary, _ = tet_rule(5)
            z = np.einsum("ql,nl->nq", bary, mesh.points[mesh.tets][:, :, 2])
            np.testing.assert_allclose(s[..., 0, 0], -E * kappa * z, atol=1e-9 * E * kappa)
            off = s.copy()
            off[..., 0, 0] = 0
            assert np.abs(off).max() < 1e-9 * E * kappa
    assert out["P2"] < 1e-10
    assert out["P1"] > 1e-4  # P1 cannot represent it: the test can fail
