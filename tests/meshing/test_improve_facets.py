"""improve()'s facet side: what a tet on a kept facet triangle can reach (the bound)."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from slicefem.meshing.quality import tet_quality_arrays

imp = importlib.import_module("slicefem.meshing.improve")  # the package exports the function under this name

REGULAR_DIHEDRAL = float(np.degrees(np.arccos(1 / 3)))  # 70.53: no tet has a larger min angle


def _min_dihedral(tet):
    p = np.asarray(tet, float)
    q = tet_quality_arrays(p, np.arange(4)[None])
    return float(q["min_dihedral"][0]), float(q["radius_ratio"][0])


def _many(tri, apexes):
    """Min dihedral angles and radius ratios of the tets on ``tri`` with each apex."""
    apexes = np.asarray(apexes, float)
    p = np.concatenate([np.repeat(np.asarray(tri, float)[None], len(apexes), axis=0),
                        apexes[:, None]], axis=1).reshape(-1, 3)
    q = tet_quality_arrays(p, np.arange(len(p)).reshape(-1, 4))
    return q["min_dihedral"], q["radius_ratio"]


def test_equilateral_facet_allows_the_regular_tet():
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]]], float)
    rr, dih = imp._facet_bound(tri)
    assert dih[0] == pytest.approx(REGULAR_DIHEDRAL, abs=0.5)
    assert rr[0] == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize("s", [0.1, 0.01, 0.001])
def test_needle_facet_allows_large_dihedral_angles_but_a_poor_radius_ratio(s):
    """A needle (short edge s, far vertex at 1): the tet of the short edge, an apex over
    it and the far vertex has a well-shaped cross-section (min dihedral near 60 deg
    whatever s), so the needle does not bound the dihedral angle; its radius ratio does
    fall with s (about s for every apex)."""
    a, b, c = [0, 0, 0], [s, 0, 0], [s / 2, 1.0, 0]
    explicit, _ = _min_dihedral([a, b, c, [s / 2, 0, s * np.sqrt(3) / 2]])
    assert explicit > 45
    rr, dih = imp._facet_bound(np.array([[a, b, c]], float))
    assert explicit - 0.5 <= dih[0] <= REGULAR_DIHEDRAL + 1e-9
    # The radius ratio stays poor: no apex, however placed, gives more than a few times s.
    rng = np.random.default_rng(0)
    best = _many([a, b, c], rng.uniform([-1, -1, 0.001], [1, 2, 1], (500, 3)))[1].max()
    assert rr[0] < 10 * s and best <= rr[0] * 1.5 + 1e-12


def test_bound_is_a_search_never_worse_than_random_apexes_by_much():
    """On random triangles, no random apex beats the bound by much (the search is close
    to the best) and the bound is reached: it is a dihedral angle of a real tet."""
    rng = np.random.default_rng(1)
    tri = rng.uniform(-1, 1, (40, 3, 3))
    rr, dih = imp._facet_bound(tri)
    for t, d0 in zip(tri, dih, strict=True):
        n = np.cross(t[1] - t[0], t[2] - t[0])
        n /= np.linalg.norm(n)
        apex = t.mean(axis=0) + rng.uniform(-1.5, 1.5, (400, 3))
        apex -= np.maximum(0, (apex - t[0]) @ n)[:, None] * n  # on the bound's side
        best = _many([t[0], t[2], t[1]], apex)[0].max()
        assert best <= d0 + 3.0
        assert 0 < d0 <= REGULAR_DIHEDRAL + 1e-9


def _max_angles(v, t):
    p = v[t]
    out = []
    for j in range(3):
        a, b = p[:, (j + 1) % 3] - p[:, j], p[:, (j + 2) % 3] - p[:, j]
        c = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
        out.append(np.degrees(np.arccos(np.clip(c, -1, 1))))
    return np.max(out, axis=0)


def test_a_vertex_near_a_segment_gets_points_on_the_segment():
    """Triangle keeps the segments whole (-YY), so a vertex 0.01 from the bottom side of a
    unit square makes a flat triangle (178 deg); the points added on that side, at
    0.01, 0.02, 0.04, ... from the vertex's foot, let it close the gap (the flattest
    triangle left: 151 deg, at a point Triangle put near another side, where no side is
    the long edge), and the square stays the same polygon."""
    xy = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.37, 0.01]], float)
    seg = np.array([[0, 1], [1, 2], [2, 3], [3, 0]])
    amax = lambda c: np.full(len(c), 0.05)  # noqa: E731
    v, t, _ = imp._refine_plane(xy, None, seg, amax, 28.0)
    assert _max_angles(v, t).max() > 170
    add, row = imp._segment_points(v, t, seg)
    # Every point lies inside its segment (others may get some: Triangle's own points
    # near a side it may not split make flat triangles too).
    a, b = v[seg[row, 0]], v[seg[row, 1]]
    s_ = np.einsum("ij,ij->i", add - a, b - a) / np.einsum("ij,ij->i", b - a, b - a)
    assert np.abs(imp._cross2(b - a, add - a)).max() < 1e-12 and ((s_ > 0) & (s_ < 1)).all()
    bottom = add[row == 0]
    assert len(bottom) >= 4
    assert np.min(np.abs(bottom[:, 0] - 0.37)) == pytest.approx(0.01, rel=1e-9)
    seg2, orig = imp._split_segments(seg, np.arange(4), row, len(xy), add, v)
    assert len(seg2) == 4 + len(add) and (np.bincount(orig, minlength=4) == 1 + np.bincount(row, minlength=4)).all()
    # In rounds (Triangle's new points may sit near another side).
    v2, t2, seg2, orig, n_add = imp._refine_plane_split(xy, seg, lambda x, y: np.zeros(len(x), int),
                                                        amax, 28.0)
    assert n_add >= len(add) and np.array_equal(v2[:len(xy)], xy)
    assert _max_angles(v2, t2).max() < 155  # 177.5 before (flat at a Triangle point near a side: left)
    area = 0.5 * np.abs(imp._cross2(v2[t2[:, 1]] - v2[t2[:, 0]], v2[t2[:, 2]] - v2[t2[:, 0]])).sum()
    assert area == pytest.approx(1.0, rel=1e-12)


def test_fan_split_keeps_the_face_and_its_orientation():
    P = np.array([[0, 0, 0], [1, 0, 0], [0.5, 0.2, 1], [0.25, 0, 0], [0.6, 0, 0]], float)
    faces = np.array([[0, 1, 2], [2, 1, 0]])  # the same face seen from both sides
    pairs = np.array([[-1, 3], [3, 4]])
    n = len(P)
    ek = lambda e: np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])  # noqa: E731
    f2, p2 = imp._fan_split(P, faces, pairs, {0 * n + 1: {3: P[3, :2], 4: P[4, :2]}}, ek)
    assert len(f2) == 6
    for face, pr in zip(faces, pairs, strict=True):
        mine = f2[(p2 == pr).all(axis=1)]
        assert len(mine) == 3 and set(mine.ravel()) == {0, 1, 2, 3, 4}
        n0 = np.cross(P[face[1]] - P[face[0]], P[face[2]] - P[face[0]])
        nn = np.cross(P[mine[:, 1]] - P[mine[:, 0]], P[mine[:, 2]] - P[mine[:, 0]])
        assert (nn @ n0 > 0).all()
        assert np.linalg.norm(nn, axis=1).sum() == pytest.approx(np.linalg.norm(n0), rel=1e-12)


@pytest.fixture(scope="module")
def pulp_roof():
    """Two slices of the hollow tooth around the pulp chamber's roof: the flat cap inside
    the slab has a vertex close to a contour edge (a 174 deg triangle before splitting)."""
    from slicefem import phantoms
    from slicefem.meshing.reconstruct import reconstruct
    from slicefem.meshing.select import select

    with pytest.warns(Warning):  # the labels with no contour left in the range
        stack = select(phantoms.get("tooth").stack(), voids=["pulp"], z_range=(18.3, 19.1))
    return stack, reconstruct(stack).mesh


@pytest.mark.slow
def test_points_on_segments_lift_the_bound_and_keep_the_geometry(pulp_roof, monkeypatch):
    stack, mesh = pulp_roof
    planes = imp.slice_planes(mesh, stack)

    def bound_and_walls():
        P, F, pairs, _, _ = imp._refined_facets(mesh, planes, None, 1.3)
        z = P[F][:, :, 2]
        wall = ~(z == z[:, :1]).all(axis=1)
        return imp._facet_bound(P[F])[1].min(), int((np.unique(F[wall]) >= mesh.n_points).sum())

    with monkeypatch.context() as mp:
        mp.setattr(imp, "_SPLIT_BELOW", 0.0)
        b0, w0 = bound_and_walls()
    b1, w1 = bound_and_walls()
    assert w0 == 0 and w1 > 0  # the boundary triangles beside the split edges got the points
    assert b0 < 15 and b1 > imp._SPLIT_BELOW, (b0, b1)
    out, rep = imp.improve(mesh, stack)
    assert rep.geometry["kept"] and rep.geometry["added_points"] >= w1
    assert rep.verification["passed"]
    assert rep.after["min_dihedral"]["min"] >= rep.before["min_dihedral"]["min"]


def _containing(old_tri, q):
    """Per point of ``q``: the old triangle nearest to it and the distance."""
    from scipy.spatial import cKDTree

    _, idx = cKDTree(old_tri.mean(axis=1)).query(q, k=min(24, len(old_tri)))
    d = np.stack([imp._tri_point_dist2(q, old_tri[idx[:, j]]) for j in range(idx.shape[1])], axis=1)
    j = d.argmin(axis=1)
    return idx[np.arange(len(q)), j], np.sqrt(d[np.arange(len(q)), j])


def _angles(tri):
    out = []
    for j in range(3):
        u, w = tri[:, (j + 1) % 3] - tri[:, j], tri[:, (j + 2) % 3] - tri[:, j]
        out.append(np.degrees(np.arctan2(np.linalg.norm(np.cross(u, w), axis=1), (u * w).sum(axis=1))))
    return np.array(out).T


@pytest.fixture(scope="module")
def cylinder():
    pytest.importorskip("CGAL")
    from slicefem.cases import CASES
    from slicefem.meshing.reconstruct import reconstruct

    stack = CASES["cylinder"].build()  # 64-point circles 0.3 apart: walls of 0.098 x 0.3 needles
    return stack, reconstruct(stack).mesh


def test_side_patches_are_refined_on_the_old_faces_and_conform(cylinder, monkeypatch):
    """The coplanar needle pairs between like contours (rectangles) get points on their
    slanted edges and inside: every new side triangle lies in an old side facet, with its
    orientation and cells; per cell pair the area is the old one; every cell's facets
    still close up (each edge of them used exactly twice: no T-junction where two patches
    or a patch and a slice plane meet); the needles (min angle 18 deg) are gone."""
    stack, mesh = cylinder
    planes = imp.slice_planes(mesh, stack)
    tol = imp._tol(mesh)
    with monkeypatch.context() as mp:
        mp.setattr(imp, "_PATCH_MIN_CORNER", 361.0)  # no patch refinable: the facets as they come
        P0, F0, pr0, ncell, _ = imp._refined_facets(mesh, planes, None, 1.3)
    P, F, pr, ncell1, _ = imp._refined_facets(mesh, planes, None, 1.3)
    assert ncell1 == ncell and np.array_equal(P[:len(P0)], P0)
    side0 = imp._plane_index(P0, F0, planes, tol) < 0
    side = imp._plane_index(P, F, planes, tol) < 0
    assert np.array_equal(np.sort(F[~side], axis=1), np.sort(F0[~side0], axis=1))  # planes unchanged
    old = P0[F0[side0]]
    new = P[F[side]]
    assert len(new) > 1.5 * len(old)
    # Every new vertex and centroid on an old side facet; the centroid's facet has the
    # same cells and orientation.
    _, dv = _containing(old, new.reshape(-1, 3))
    which, dc = _containing(old, new.mean(axis=1))
    assert dv.max() <= tol and dc.max() <= tol
    assert np.array_equal(pr[side], pr0[side0][which])
    n_old = np.cross(old[:, 1] - old[:, 0], old[:, 2] - old[:, 0])[which]
    n_new = np.cross(new[:, 1] - new[:, 0], new[:, 2] - new[:, 0])
    assert (np.einsum("ij,ij->i", n_old, n_new) > 0).all()
    area = lambda t: 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)  # noqa: E731
    for p in np.unique(pr0[side0], axis=0):
        a0 = area(old[(pr0[side0] == p).all(axis=1)]).sum()
        assert area(new[(pr[side] == p).all(axis=1)]).sum() == pytest.approx(a0, rel=1e-12)
    # Conforming: each cell's facets form a closed surface.
    n = len(P)
    for c in range(ncell):
        fc = F[(pr == c).any(axis=1)]
        if len(fc) == 0:
            continue
        e = np.sort(np.r_[fc[:, [0, 1]], fc[:, [1, 2]], fc[:, [2, 0]]], axis=1)
        assert (np.unique(e[:, 0] * n + e[:, 1], return_counts=True)[1] == 2).all(), c
    # The needles are gone: the worst side triangle angle was about 18 deg.
    assert _angles(old).min() < 20 and _angles(new).min() > 30


def test_side_patches_beside_a_needle_are_left_whole():
    """A rectangle of two coplanar triangles gets points on a slanted edge only where the
    patch across it is refinable too: beside a lone needle facet, nothing is split (one
    split side against a whole one leaves flat triangles)."""
    # A wall between z = 0 and z = 1: rectangle (0..0.25) x z, then a needle triangle.
    P = np.array([[0, 0, 0], [0.25, 0, 0], [0.25, 0, 1], [0, 0, 1], [0.27, 0.05, 0.5]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 2]])
    pairs = np.array([[-1, 0]] * 3)
    planes = np.array([0.0, 1.0])
    n = len(P)
    ek = lambda e: np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])  # noqa: E731
    e = np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1)
    keys = ek(e.reshape(-1, 2)).reshape(-1, 3)
    vk = imp._plane_index(P, np.arange(n)[:, None].repeat(3, axis=1), planes, 1e-12)
    inplane = (vk[e[..., 0]] >= 0) & (vk[e[..., 0]] == vk[e[..., 1]])
    label, merged, refinable = imp._side_patches(P, faces, pairs, keys, inplane)
    assert label[0] == label[1] != label[2] and merged.sum() == 2  # the diagonal, from both sides
    assert refinable[label[0]] and not refinable[label[2]]  # the needle's corner is sharp
    P2, F2, p2 = imp._refine_side_facets(P, faces, pairs, {}, ek, planes, 1e-12, 28.0)
    assert len(P2) == len(P) and np.array_equal(F2, faces)
    # Not spread (the surface improve tries as well): the rectangle is refined, its edge
    # with the needle stays whole and the needle as it was.
    P4, F4, _ = imp._refine_side_facets(P, faces, pairs, {}, ek, planes, 1e-12, 28.0, spread=False)
    added = P4[len(P):]
    assert len(added) and np.abs(added[:, 1]).max() == 0.0  # in the rectangle's plane
    on_x0 = np.abs(added[:, 0]) < 1e-12
    assert on_x0.sum() == 3 and (added[~on_x0, 0] > 1e-12).all() and (added[:, 0] < 0.25 - 1e-12).all()
    assert any((f == [1, 4, 2]).all() for f in F4)
    # Without the needle, the rectangle's slanted edges (length 1, contour spacing 0.25)
    # get 3 points each and the rectangle is re-triangulated.
    P3, F3, _ = imp._refine_side_facets(P, faces[:2], pairs[:2], {}, ek, planes, 1e-12, 28.0)
    on_edges = np.abs(P3[len(P):, 0] - 0.0) < 1e-12
    on_edges |= np.abs(P3[len(P):, 0] - 0.25) < 1e-12
    assert on_edges.sum() == 6 and len(F3) > 8
    assert _angles(P3[F3]).min() > 28
