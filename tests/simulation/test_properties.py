"""Consistency: K symmetric with six rigid modes, reactions, rigid-motion errors, solvers,
quadrature exactness, consistent P2 loads, materials."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla

from slicefem._errors import InputError
from slicefem.simulation import (
    Load,
    Material,
    RigidMotionError,
    Support,
    assemble_stiffness,
    box_mesh,
    distorted,
    lame_from_young_poisson,
    preset,
    rigid_modes,
    solve_elasticity,
    tet_space,
    young_poisson_from_bulk_shear,
    young_poisson_from_lame,
)
from slicefem.simulation.boundary import surface_load
from slicefem.simulation.materials import (
    PRESETS,
    bulk_from_young_poisson,
    shear_from_young_poisson,
)
from slicefem.simulation.quadrature import tet_rule, tri_rule

from .helpers import faces_where


@pytest.fixture(scope="module")
def two_material_mesh():
    m = distorted(box_mesh((3, 2, 2), size=(3.0, 1.0, 1.0)), 0.05, 7)
    c = m.points[m.tets].mean(axis=1)
    region = np.where(c[:, 0] < 1.5, 1, 2).astype(np.int32)
    from slicefem.mesh import TetMesh

    return TetMesh(m.points, m.tets, region, {1: "dentin", 2: "pdl"})


@pytest.mark.parametrize("element", ["P1", "P2"])
def test_free_body_has_exactly_six_zero_modes(two_material_mesh, element):
    space = tet_space(two_material_mesh, element)
    lam = np.where(two_material_mesh.region == 1, *[np.array(lame_from_young_poisson(E, v))[0]
                                                    for E, v in ((18600, .31), (68.9, .45))])
    mu = np.where(two_material_mesh.region == 1, *[np.array(lame_from_young_poisson(E, v))[1]
                                                   for E, v in ((18600, .31), (68.9, .45))])
    K = assemble_stiffness(space, lam, mu)
    assert abs(K - K.T).max() <= 1e-12 * abs(K).max()
    ev = sla.eigh(K.toarray(), eigvals_only=True)
    small = ev < 1e-9 * ev.max()
    assert small.sum() == 6
    assert ev[6] > 1e-6 * ev.max()
    # the six rigid-body modes are in the kernel
    B = rigid_modes(space.nodes)
    assert np.abs(K @ B).max() < 1e-9 * abs(K).max() * np.abs(B).max()


def test_reactions_balance_loads_and_moments():
    mesh = box_mesh((4, 2, 2), size=(4.0, 1.0, 1.0))
    fixed = faces_where(mesh, lambda p: p[:, 0] < 1e-9)
    tip = faces_where(mesh, lambda p: p[:, 0] > 4 - 1e-9)
    top = faces_where(mesh, lambda p: p[:, 2] > 1 - 1e-9)
    loads = [Load("force", [0.0, 0.3, -1.0], faces=tip), Load("pressure", 0.2, faces=top),
             Load("body", [0.0, 0.0, -0.05])]
    for el in ("P1", "P2"):
        res = solve_elasticity(mesh, Material(1000.0, 0.3), [Support(faces=fixed)], loads,
                               element=el)
        np.testing.assert_allclose(res.applied_load, [0, 0.3, -1.0 - 0.2 * 4 - 0.05 * 4],
                                   atol=1e-12)
        R = res.support_reactions["support 1"]
        np.testing.assert_allclose(R + res.applied_load, 0, atol=1e-9)
        # moments about the origin balance too (K u − f has zero resultant and moment)
        x = res.space.nodes
        f_all = -res.reactions  # at supports
        total_m = np.cross(x, res.reactions).sum(0)
        from slicefem.simulation.boundary import load_vector

        f = load_vector(res.space, loads).reshape(-1, 3)
        np.testing.assert_allclose(total_m + np.cross(x, f).sum(0), 0, atol=1e-8)
        assert np.isfinite(f_all).all()


def test_unrestrained_model_raises_naming_the_free_modes():
    mesh = box_mesh(2)
    bottom = faces_where(mesh, lambda p: p[:, 2] < 1e-9)
    with pytest.raises(RigidMotionError, match="translation along x") as err:
        solve_elasticity(mesh, Material(1.0, 0.3), [Support(faces=bottom, components="z")], [])
    msg = str(err.value)
    assert "translation along y" in msg and "rotation about z" in msg
    assert "3 free mode" in msg
    with pytest.raises(RigidMotionError, match="rotation about x"):  # supports on a line
        line = np.flatnonzero((mesh.points[:, 1] == 0) & (mesh.points[:, 2] == 0))
        solve_elasticity(mesh, Material(1.0, 0.3), [Support(points=line)], [], element="P1")
    with pytest.raises(InputError, match="no supports"):
        solve_elasticity(mesh, Material(1.0, 0.3), [], [])


def test_disconnected_body_is_named():
    from slicefem.mesh import TetMesh

    a = box_mesh(1)
    b = a.translated([3.0, 0, 0])
    m = TetMesh(np.vstack([a.points, b.points]), np.vstack([a.tets, b.tets + a.n_points]))
    fixed = faces_where(m, lambda p: p[:, 0] < 1e-9)
    with pytest.raises(RigidMotionError, match="body 2 of 2"):
        solve_elasticity(m, Material(1.0, 0.3), [Support(faces=fixed)], [])


@pytest.mark.parametrize("element", ["P1", "P2"])
def test_solvers_agree(element):
    mesh = box_mesh((6, 3, 3), size=(2.0, 1.0, 1.0))
    fixed = faces_where(mesh, lambda p: p[:, 0] < 1e-9)
    tip = faces_where(mesh, lambda p: p[:, 0] > 2 - 1e-9)
    sups = [Support(faces=fixed, components=["x", "z"]),
            Support(points=np.flatnonzero(mesh.points[:, 0] < 1e-9), components="y")]
    loads = [Load("force", [0, 0, -1.0], faces=tip)]
    methods = ["cholmod", "amg", "direct"] + (["p2mg"] if element == "P2" else [])
    us = {}
    for mth in methods:
        res = solve_elasticity(mesh, Material(1000.0, 0.3), sups, loads, element=element,
                               solver=mth, tol=1e-10)
        assert res.info.method == mth
        assert res.info.residual < 1e-9
        us[mth] = res.node_displacement
    for mth in methods[1:]:
        np.testing.assert_allclose(us[mth], us["cholmod"], atol=1e-8 * np.abs(us["cholmod"]).max())


def test_direct_solver_refused_on_large_systems():
    from slicefem.simulation.solvers import DIRECT_MAX_DOFS, solve_system

    n = DIRECT_MAX_DOFS + 3
    import scipy.sparse as sp

    with pytest.raises(InputError, match="refused"):
        solve_system(sp.identity(n, format="csr"), np.zeros(n), np.zeros(n, bool), np.zeros(n),
                     np.zeros((n // 3, 3)), method="direct")


@pytest.mark.parametrize("degree", [1, 2, 3, 4, 5])
def test_tet_rules_exact(degree):
    bary, w = tet_rule(degree)
    x = bary[:, 1:]  # reference tet coordinates
    for a in range(degree + 1):
        for b in range(degree + 1 - a):
            for c in range(degree + 1 - a - b):
                exact = math.factorial(a) * math.factorial(b) * math.factorial(c) / \
                    math.factorial(a + b + c + 3) * 6  # normalised by the volume 1/6
                got = np.sum(w * x[:, 0] ** a * x[:, 1] ** b * x[:, 2] ** c)
                assert got == pytest.approx(exact, rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("degree", [1, 2, 4])
def test_tri_rules_exact(degree):
    bary, w = tri_rule(degree)
    x = bary[:, 1:]
    for a in range(degree + 1):
        for b in range(degree + 1 - a):
            exact = math.factorial(a) * math.factorial(b) / math.factorial(a + b + 2) * 2
            assert np.sum(w * x[:, 0] ** a * x[:, 1] ** b) == pytest.approx(exact, rel=1e-11)


def test_p2_consistent_load_vertex_zero_edge_third():
    mesh = box_mesh(1)
    top = faces_where(mesh, lambda p: p[:, 2] > 1 - 1e-9)
    space = tet_space(mesh, "P2")
    f = surface_load(space, top[:1], np.array([0.0, 0.0, 1.0])).reshape(-1, 3)
    p = mesh.points[top[0]]
    area = 0.5 * np.linalg.norm(np.cross(p[1] - p[0], p[2] - p[0]))
    np.testing.assert_allclose(f[top[0], 2], 0.0, atol=1e-15)
    edges = space.edge_lookup(np.array([[top[0][0], top[0][1]], [top[0][1], top[0][2]],
                                        [top[0][0], top[0][2]]]))
    np.testing.assert_allclose(f[edges, 2], area / 3)
    p1 = surface_load(tet_space(mesh, "P1"), top[:1], np.array([0.0, 0.0, 1.0])).reshape(-1, 3)
    np.testing.assert_allclose(p1[top[0], 2], area / 3)


def test_material_conversions_round_trip():
    for m in PRESETS.values():
        assert m.source
        lam, mu = lame_from_young_poisson(m.E, m.nu)
        E, nu = young_poisson_from_lame(lam, mu)
        assert (E, nu) == pytest.approx((m.E, m.nu), rel=1e-12)
        E2, nu2 = young_poisson_from_bulk_shear(bulk_from_young_poisson(m.E, m.nu),
                                                shear_from_young_poisson(m.E, m.nu))
        assert (E2, nu2) == pytest.approx((m.E, m.nu), rel=1e-12)
    assert preset("PDL").E == 68.9 and preset("periodontal ligament").nu == 0.45
    with pytest.raises(InputError, match="known: "):
        preset("unobtainium")
    with pytest.raises(InputError, match="Poisson"):
        Material(1.0, 0.5)


def test_missing_material_is_named(two_material_mesh):
    with pytest.raises(InputError, match="'pdl'"):
        solve_elasticity(two_material_mesh, {"dentin": "dentin"}, [], [])


def test_p2mg_with_semidefinite_coarse_operator():
    """One element layer with both ends fixed in z: some coarse functions vanish on every
    free fine DOF (semi-definite Galerkin operator); p2mg must still agree with CHOLMOD."""
    from slicefem.simulation import annulus_mesh

    mesh = annulus_mesh([1.0, 2.0], 3, 6, 1, 0.3)
    P = mesh.points
    sups = [Support(faces=faces_where(mesh, lambda p: p[:, 0] < 1e-9), components="x"),
            Support(faces=faces_where(mesh, lambda p: p[:, 1] < 1e-9), components="y"),
            Support(faces=faces_where(mesh, lambda p: (p[:, 2] < 1e-9) | (p[:, 2] > 0.3 - 1e-9)),
                    components="z")]
    inner = faces_where(mesh, lambda p: np.abs(np.hypot(p[:, 0], p[:, 1]) - 1) < 1e-9)
    out = [solve_elasticity(mesh, Material(1.0, 0.3), sups, [Load("pressure", 1e-3, faces=inner)],
                            solver=m, tol=1e-10).node_displacement for m in ("cholmod", "p2mg")]
    assert np.abs(P).max() > 0
    np.testing.assert_allclose(out[1], out[0], atol=1e-8 * np.abs(out[0]).max())
