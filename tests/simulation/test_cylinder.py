"""Lamé thick cylinder (materials.md §2.4) and the dentin/PDL/bone ring (§2.6)."""

from __future__ import annotations

import numpy as np
import pytest

from slicefem.mesh import boundary_faces
from slicefem.simulation import Load, Support, annulus_mesh, preset, solve_elasticity, von_mises

from .helpers import faces_where, lame_plane_strain, layered_ring

A_IN, B_OUT, P_IN, H = 0.6, 3.0, 10.0, 0.3


def quarter_supports(mesh, height):
    return [
        Support(faces=faces_where(mesh, lambda p: p[:, 0] < 1e-9), components="x", name="x=0"),
        Support(faces=faces_where(mesh, lambda p: p[:, 1] < 1e-9), components="y", name="y=0"),
        Support(faces=faces_where(mesh, lambda p: (p[:, 2] < 1e-9) | (p[:, 2] > height - 1e-9)),
                components="z", name="ends"),
    ]


def on_radius(mesh, r):
    return faces_where(mesh, lambda p: np.abs(np.hypot(p[:, 0], p[:, 1]) - r) < 1e-9)


def radial_u(res, idx):
    p = res.mesh.points[idx]
    return np.einsum("ij,ij->i", res.displacement[idx, :2], p[:, :2]) / np.hypot(p[:, 0], p[:, 1])


def face_vertex_von_mises(res, faces):
    """σ_vm at the vertices of boundary faces, from the owning tet's (linear) stress field."""
    _, owner_all = boundary_faces(res.mesh.tets)
    allf = boundary_faces(res.mesh.tets)[0]
    key = {tuple(sorted(f)): o for f, o in zip(allf.tolist(), owner_all.tolist())}
    own = np.array([key[tuple(sorted(f))] for f in faces.tolist()])
    T = res.mesh.tets[own]
    bary = (T[:, None, :] == faces[:, :, None]).astype(float)  # (k, 3, 4)
    S = res.stress_at(np.eye(4))[own]
    return von_mises(np.einsum("kjl,klab->kjab", bary, S))


@pytest.fixture(scope="module")
def lame_p2():
    mesh = annulus_mesh([A_IN, B_OUT], 10, 48, 1, H, labels=["dentin"], radial_ratio=6.0)
    inner = on_radius(mesh, A_IN)
    res = solve_elasticity(mesh, {"dentin": "dentin"}, quarter_supports(mesh, H),
                           [Load("pressure", P_IN, faces=inner)], element="P2")
    return mesh, inner, res


def test_lame_values_of_materials_md():
    d = preset("dentin")
    ur, vm = lame_plane_strain(A_IN, B_OUT, P_IN, d.E, d.nu)
    assert ur(A_IN) == pytest.approx(4.4688e-4, rel=1e-4)
    assert vm(A_IN) == pytest.approx(18.043, rel=1e-4)
    assert ur(B_OUT) == pytest.approx(1.2149e-4, rel=1e-4)


def test_lame_cylinder_p2_within_half_percent(lame_p2):
    mesh, inner, res = lame_p2
    d = preset("dentin")
    ur, vm = lame_plane_strain(A_IN, B_OUT, P_IN, d.E, d.nu)
    idx = np.unique(inner)
    assert res.info.n_dofs < 30_000  # a moderate mesh
    assert radial_u(res, idx).mean() == pytest.approx(ur(A_IN), rel=5e-3)
    assert np.abs(radial_u(res, idx) / ur(A_IN) - 1).max() < 5e-3
    assert face_vertex_von_mises(res, inner).mean() == pytest.approx(vm(A_IN), rel=5e-3)
    outer = np.unique(on_radius(mesh, B_OUT))
    assert radial_u(res, outer).mean() == pytest.approx(ur(B_OUT), rel=5e-3)


def test_lame_reactions_balance(lame_p2):
    _, _, res = lame_p2
    total = sum(res.support_reactions.values()) + res.applied_load
    assert np.abs(total).max() < 1e-8 * np.abs(res.applied_load).max()
    # the x=0 support carries the x-resultant of the pressure on the quarter: p * a * H
    assert res.applied_load[0] == pytest.approx(P_IN * A_IN * H, rel=1e-3)


def test_p1_locks_where_p2_does_not():
    """ν = 0.49 (materials.md §2.9): P1 loses a large part of the wall displacement."""
    from slicefem.simulation import Material

    a, b, p = 1.0, 2.0, 1e-3
    mesh = annulus_mesh([a, b], 8, 16, 1, 0.25)
    mat = Material(1.0, 0.49)
    ur, _ = lame_plane_strain(a, b, p, mat.E, mat.nu)
    got = {}
    for el in ("P1", "P2"):
        res = solve_elasticity(mesh, mat, quarter_supports(mesh, 0.25),
                               [Load("pressure", p, faces=on_radius(mesh, a))], element=el)
        got[el] = radial_u(res, np.unique(on_radius(mesh, a))).mean() / ur(a)
    assert got["P1"] < 0.95  # 0.93 on this Kuhn-split mesh (0.78 on the one of materials.md)
    assert got["P2"] > 0.99


@pytest.mark.parametrize("nu_pdl", [0.45, 0.49])
def test_layered_dentin_pdl_bone_ring(nu_pdl):
    radii = [0.5, 3.0, 3.2, 6.0]
    E = [18600.0, 68.9, 13700.0]
    nu = [0.31, nu_pdl, 0.30]
    mesh = annulus_mesh(radii, [6, 2, 4], 24, 1, 0.2, labels=["dentin", "pdl", "bone"],
                        radial_ratio=3.0)
    mats = {"dentin": (E[0], nu[0]), "pdl": (E[1], nu[1]), "bone": (E[2], nu[2])}
    sup = quarter_supports(mesh, 0.2)
    sup.append(Support(faces=on_radius(mesh, radii[-1]), name="socket"))  # u_r = 0 outside
    res = solve_elasticity(mesh, mats, sup, [Load("pressure", 10.0, faces=on_radius(mesh, 0.5))],
                           element="P2")
    A, B, lam, mu = layered_ring(radii, E, nu, 10.0)
    # PDL mid-thickness radial stress: element values of PDL tets around r = 3.1
    c = res.mesh.points[res.mesh.tets].mean(axis=1)
    r = np.hypot(c[:, 0], c[:, 1])
    pdl = res.mesh.region == 2
    n = np.c_[c[:, 0], c[:, 1]] / r[:, None]
    srr = np.einsum("ti,tij,tj->t", n, res.stress[:, :2, :2], n)
    exact = 2 * (lam[1] + mu[1]) * A[1] - 2 * mu[1] * B[1] / r**2
    np.testing.assert_allclose(srr[pdl], exact[pdl], rtol=0.02)
    # canal wall displacement
    idx = np.unique(on_radius(mesh, 0.5))
    assert radial_u(res, idx).mean() == pytest.approx(A[0] * 0.5 + B[0] / 0.5, rel=5e-3)
