"""Flips and smoothing on the worst dihedral angles (meshing/_optimise.py)."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from slicefem import phantoms
from slicefem.cases import CASES
from slicefem.mesh import TetMesh, check_mesh
from slicefem.meshing._optimise import _unneedle, flip, optimise, refine, split_edges
from slicefem.meshing.improve import constraint_faces, improve, kept_geometry, slice_planes
from slicefem.meshing.quality import min_dihedral_arrays, tet_quality_arrays
from slicefem.meshing.reconstruct import reconstruct
from slicefem.meshing.verify import verify

imp = importlib.import_module("slicefem.meshing.improve")


def _face_set(mesh, planes):
    return {tuple(f) for f in np.sort(constraint_faces(mesh, planes)[0], axis=1).tolist()}


def _oriented(points, tets):
    tets = np.asarray(tets, np.int64)
    p = points[tets]
    neg = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) < 0
    tets[neg] = tets[neg][:, [0, 2, 1, 3]]
    return tets


def _bipyramid(h, m=3, sx=1.0):
    """A ring of ``m`` points on an ellipse (semi-axes ``sx``, 1) and two apexes at
    ``z = ±h``, meshed as the ``m`` tets around the apex edge."""
    t = 2 * np.pi * np.arange(m) / m
    pts = np.r_[np.c_[sx * np.cos(t), np.sin(t), np.zeros(m)], [[0, 0, h], [0, 0, -h]]]
    tets = [[m, m + 1, i, (i + 1) % m] for i in range(m)]
    return TetMesh(pts, _oriented(pts, tets), np.ones(m, np.int32), {1: "a"})


def _boundary(mesh):
    """The faces without a neighbour."""
    f = np.sort(mesh.tets[:, imp.TET_FACES].reshape(-1, 3), axis=1)
    u, c = np.unique(f, axis=0, return_counts=True)
    return u[c == 1]


@pytest.mark.parametrize(("m", "h", "sx"), [(3, 1.5, 1.0), (4, 2.5, 2.0), (6, 1.5, 3.0)])
def test_edge_removal_replaces_the_ring_around_a_long_edge(m, h, sx):
    # The edge between the apexes is long: the ring's tets are needles; joining the
    # apexes to a triangulation of the ring polygon (m - 2 triangles) is better (3-2,
    # 4-4 and a 6-8 move).
    mesh = _bipyramid(h, m, sx)
    before = min_dihedral_arrays(mesh.points, mesh.tets)[0].min()
    out, moves = flip(mesh, _boundary(mesh))
    after = min_dihedral_arrays(out.points, out.tets)[0]
    assert moves >= 1 and out.n_tets == 2 * (m - 2)
    assert after.min() > before + 5
    assert not any({m, m + 1} <= set(t) for t in out.tets.tolist())  # the apex edge is gone
    assert {tuple(f) for f in _boundary(out).tolist()} == {tuple(f) for f in _boundary(mesh).tolist()}
    assert (out.volumes > 0).all()
    assert out.volumes.sum() == pytest.approx(mesh.volumes.sum(), rel=1e-12)
    check_mesh(out)


def test_face_flip_two_to_three():
    # Two flat tets on a big triangle (apexes close to it): the three tets around the
    # apex edge are better; the reverse (3-2 from the tall ring) is what the test above does.
    mesh = _bipyramid(0.15)
    two = TetMesh(mesh.points, _oriented(mesh.points, [[0, 1, 2, 3], [0, 1, 2, 4]]),
                  np.ones(2, np.int32), {1: "a"})
    d2 = min_dihedral_arrays(two.points, two.tets)[0].min()
    d3 = min_dihedral_arrays(mesh.points, mesh.tets)[0].min()
    assert d3 > d2  # the configuration this flip should reach
    out, moves = flip(two, _boundary(two))
    assert moves == 1 and out.n_tets == 3
    assert min_dihedral_arrays(out.points, out.tets)[0].min() == pytest.approx(d3)
    # Kept: with the middle face kept, nothing may change.
    kept = np.r_[_boundary(two), [[0, 1, 2]]]
    same, moves = flip(two, kept)
    assert moves == 0 and np.array_equal(same.tets, two.tets)


def test_nothing_that_would_not_improve_is_done():
    mesh = _bipyramid(1.5, 3)
    out, _ = flip(mesh, _boundary(mesh))
    again, moves = flip(out, _boundary(out))  # two good tets: the 2-3 back is worse
    assert moves == 0 and np.array_equal(again.tets, out.tets)


def _hand_mesh():
    """The slice-exact two-region hand mesh of test_improve: prisms split into 3 tets."""
    from test_improve import extruded

    return extruded()


@pytest.fixture(scope="module")
def hand():
    mesh, stack = _hand_mesh()
    planes = slice_planes(mesh, stack)
    return mesh, stack, planes


def test_flips_on_a_two_region_mesh_keep_the_geometry(hand):
    mesh, stack, planes = hand
    kept = constraint_faces(mesh, planes)[0]
    out, moves = flip(mesh, kept)
    d0 = min_dihedral_arrays(mesh.points, mesh.tets)[0]
    d1 = min_dihedral_arrays(out.points, out.tets)[0]
    assert moves > 0
    assert d1.min() > d0.min() and np.percentile(d1, 1) > np.percentile(d0, 1)
    assert _face_set(out, planes) == _face_set(mesh, planes)
    assert (out.volumes > 0).all()
    v0, v1 = mesh.region_volumes(), out.region_volumes()
    assert set(v0) == set(v1)
    for k in v0:
        assert v1[k] == pytest.approx(v0[k], rel=1e-12)
    assert np.array_equal(out.points, mesh.points)
    check_mesh(out)
    assert kept_geometry(mesh, out, planes)["kept"]
    assert verify(out, stack).passed


def test_optimise_rounds_move_only_free_points_and_never_lower_the_worst_angle(hand):
    mesh, stack, planes = hand
    fixed, planar = imp._movable(mesh, mesh, planes)
    kept = constraint_faces(mesh, planes)[0]
    out = optimise(mesh, kept, fixed, planar=planar)
    d0 = min_dihedral_arrays(mesh.points, mesh.tets)[0]
    d1 = min_dihedral_arrays(out.points, out.tets)[0]
    assert d1.min() > d0.min()
    flipped, _ = flip(mesh, kept)
    assert d1.min() >= min_dihedral_arrays(flipped.points, flipped.tets)[0].min() - 1e-9
    # The tail step after the rounds: the worst angle not lower than the rounds' alone,
    # the 1st percentile higher here.
    rounds_only = _stats(optimise(mesh, kept, fixed, planar=planar, tail=0.0))
    assert d1.min() >= rounds_only[0] - 1e-9 and np.percentile(d1, 1) > rounds_only[1]
    assert np.array_equal(out.points[fixed], mesh.points[fixed])
    assert np.array_equal(out.points[planar, 2], mesh.points[planar, 2])
    assert _face_set(out, planes) == _face_set(mesh, planes)
    assert (out.volumes > 0).all()
    assert kept_geometry(mesh, out, planes)["kept"]
    assert verify(out, stack).passed


def _stats(m):
    d = min_dihedral_arrays(m.points, m.tets)[0]
    return float(d.min()), float(np.percentile(d, 1))


def _small_cylinder():
    return phantoms.get("cylinder").stack(slice_spacing=1.25, points_per_contour=24)


@pytest.mark.parametrize("build", [lambda: CASES["y_split"].build(), lambda: CASES["annulus"].build(),
                                   _small_cylinder], ids=["y_split", "annulus", "cylinder"])
def test_improve_with_flips_passes_verify(build):
    stack = build()
    mesh = reconstruct(stack).mesh
    out, rep = improve(mesh, stack)
    # Flips and smoothing from the best candidate beat every other one here (on either
    # surface improve meshes: "gmsh" or "gmsh/patches"), with or without the edge splits.
    accepted = [s["name"] for s in rep.steps if s["accepted"]]
    assert len(accepted) == 1 and accepted[0] in (
        "gmsh+flip", "gmsh/patches+flip", "gmsh+flip+split", "gmsh/patches+flip+split"), accepted
    others = [s for s in rep.steps if s.get("min_dihedral") is not None and not s["accepted"]]
    assert _stats(out)[0] >= max(s["min_dihedral"] for s in others) - 1e-9
    assert rep.verification["passed"] and rep.geometry["kept"]
    assert verify(out, stack).passed
    assert (out.volumes > 0).all()


def _stars(m, vs):
    """Worst dihedral angle and shortfall below 30 deg (sum of squares) of each vertex's star."""
    d = min_dihedral_arrays(m.points, m.tets)[0]
    worst = np.full(m.n_points, np.inf)
    pen = np.zeros(m.n_points)
    np.minimum.at(worst, m.tets.ravel(), np.repeat(d, 4))
    np.add.at(pen, m.tets.ravel(), np.repeat(np.maximum(30.0 - d, 0.0) ** 2, 4))
    return worst[vs], pen[vs]


def test_tail_placing_lifts_the_tail_and_never_lowers_a_moved_star(hand):
    # optimise_worst with a target, one round: the moved vertices share no tet, and each
    # one's star keeps its worst angle (or better) with its shortfall below the target
    # not larger, smaller for some; only free points move (plane points in their plane).
    mesh, stack, planes = hand
    fixed, planar = imp._movable(mesh, mesh, planes)
    one = imp.optimise_worst(mesh, fixed, planar=planar, rounds=1, below=30.0, target=30.0)
    moved = np.flatnonzero((one.points != mesh.points).any(axis=1))
    assert len(moved) > 0 and not fixed[moved].any()
    assert (np.isin(mesh.tets, moved).sum(axis=1) <= 1).all()
    w0, p0 = _stars(mesh, moved)
    w1, p1 = _stars(one, moved)
    assert (w1 >= w0 - 1e-9).all() and (p1 <= p0 * (1 + 1e-12)).all() and (p1 < p0).any()
    # Rounds: the worst angle not lower, the total shortfall smaller, the geometry kept.
    out = imp.optimise_worst(mesh, fixed, planar=planar, rounds=4, below=30.0, target=30.0)
    np.testing.assert_array_equal(out.points[fixed], mesh.points[fixed])
    np.testing.assert_array_equal(out.points[planar, 2], mesh.points[planar, 2])
    assert (out.volumes > 0).all()
    assert out.volumes.sum() == pytest.approx(mesh.volumes.sum(), rel=1e-12)
    d0 = min_dihedral_arrays(mesh.points, mesh.tets)[0]
    d1 = min_dihedral_arrays(out.points, out.tets)[0]
    assert d1.min() >= d0.min() - 1e-9
    assert (np.maximum(30 - d1, 0) ** 2).sum() < (np.maximum(30 - d0, 0) ** 2).sum()
    assert kept_geometry(mesh, out, planes)["kept"]
    assert verify(out, stack).passed



def test_edge_splits_raise_the_worst_angle_with_new_points_strictly_inside_a_cell(hand):
    # From the flipped and smoothed hand mesh (worst 17.8 deg): vertices on the edges of
    # the tets below 30 deg, placed. The kept faces are the same set, the new points lie
    # between the slice planes and off the boundary, the old ones do not move.
    mesh, stack, planes = hand
    fixed, planar = imp._movable(mesh, mesh, planes)
    base = optimise(mesh, constraint_faces(mesh, planes)[0], fixed, planar=planar)
    kept = constraint_faces(base, planes)[0]
    out, added = split_edges(base, kept, below=30.0)
    assert added > 0 and out.n_points == base.n_points + added
    assert out.n_tets > base.n_tets
    np.testing.assert_array_equal(out.points[:base.n_points], base.points)
    s0, s1 = _stats(base), _stats(out)
    assert s1[0] > s0[0] + 1 and s1[1] > s0[1] + 1, (s0, s1)
    assert _face_set(out, planes) == _face_set(base, planes)
    new = out.points[base.n_points:]
    assert (np.abs(new[:, 2][:, None] - planes[None, :]).min(axis=1) > 1e-6).all()
    assert not np.isin(np.arange(base.n_points, out.n_points), _boundary(out)).any()
    assert (out.volumes > 0).all()
    v0, v1 = base.region_volumes(), out.region_volumes()
    assert set(v0) == set(v1)
    for k in v0:
        assert v1[k] == pytest.approx(v0[k], rel=1e-12)
    check_mesh(out)
    assert kept_geometry(mesh, out, planes)["kept"]
    assert verify(out, stack).passed
    # With every face kept there is no edge to split.
    same, none = split_edges(base, np.sort(base.tets[:, imp.TET_FACES].reshape(-1, 3), axis=1))
    assert none == 0 and np.array_equal(same.tets, base.tets)
    # refine: splits, then flips and smoothing, in cycles: not worse than one split round.
    ref = refine(base, kept, fixed, planar=planar)  # optimise adds no points
    s2 = _stats(ref)
    assert s2[0] >= s1[0] - 1e-9 and s2[1] >= 25.0, s2
    assert _face_set(ref, planes) == _face_set(base, planes)
    assert kept_geometry(mesh, ref, planes)["kept"] and verify(ref, stack).passed
    # A tet budget: the worst rings split first, never more tets added than allowed.
    few, n_few = split_edges(base, kept, below=30.0, max_new=60)
    assert 0 < n_few < added and 0 < few.n_tets - base.n_tets <= 60
    assert _stats(few)[0] >= s0[0]
    capped = refine(base, kept, fixed, planar=planar, growth=0.1)
    assert base.n_tets < capped.n_tets < ref.n_tets and _stats(capped)[0] > s0[0] + 1
    assert capped.n_tets <= 1.15 * base.n_tets  # 10 % from the splits, the rest flips
    # Angles alone would take needles: the worst radius ratio never ends below both the
    # floor (0.1 by default) and where it was. Here it starts at 0.23; angles alone take
    # it to 0.115, so a floor of 0.2 binds (fewer splits are kept).
    rr = lambda m: tet_quality_arrays(m.points, m.tets)["radius_ratio"].min()  # noqa: E731
    assert rr(base) > 0.2
    for m in (out, ref, few, capped):
        assert rr(m) >= min(rr(base), 0.1), (rr(base), rr(m))
    loose = split_edges(base, kept, below=30.0, rr_floor=0.0)[0]
    strict, n_strict = split_edges(base, kept, below=30.0, rr_floor=0.2)
    assert rr(loose) < 0.2 <= rr(strict) and 0 < n_strict < loose.n_points - base.n_points
    strict_ref = refine(base, kept, fixed, planar=planar, rr_floor=0.2)
    assert rr(strict_ref) >= 0.2 and _stats(strict_ref)[1] > s0[1] + 1
    # The flips and smoothing after those splits make needles again; moving their moved
    # vertices back to where the splits put them removes them and keeps the flips.
    # (refine's default: the edges of the tets below 25 deg)
    strict, grown = split_edges(base, kept, below=25.0, rr_floor=0.2)
    opt = optimise(strict, kept, np.r_[fixed, np.zeros(grown, bool)],
                   planar=np.r_[planar, np.zeros(grown, bool)])
    assert rr(opt) < 0.2
    back = _unneedle(opt, strict, 0.2)
    assert back is not None and rr(back) >= 0.2 and (back.volumes > 0).all()
    np.testing.assert_array_equal(back.tets, opt.tets)
    moved = (back.points != opt.points).any(axis=1)
    assert moved.any() and np.array_equal(back.points[moved], strict.points[moved])
