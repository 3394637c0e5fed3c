"""improve(): better shapes with the boundary, interfaces and slice sections kept."""

from __future__ import annotations

import numpy as np
import pytest

from slicefem.contours import ContourStack
from slicefem.mesh import TetMesh, check_mesh
import importlib

imp = importlib.import_module("slicefem.meshing.improve")  # the package exports the function under this name
from slicefem.meshing.improve import (constraint_faces, geometric_bound, improve, kept_geometry,
                                      smooth_interior)
from slicefem.meshing.quality import tet_quality
from slicefem.meshing.sizing import Refinement, SizeField, parse_size
from slicefem.meshing.verify import verify


def _circle(r, n, phase=0.0):
    t = phase + np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.c_[r * np.cos(t), r * np.sin(t)]


def extruded(z=(0.0, 0.1, 0.2), scale=(1.0, 0.97, 0.9), n_outer=96, n_inner=48, r_inner=0.4):
    """A slice-exact two-region mesh (annulus 'dentin' around a disc 'pulp'): the same
    triangulated section at every slice, scaled, joined by prisms split into 3 tets."""
    import triangle

    o, i = _circle(1.0, n_outer), _circle(r_inner, n_inner, 0.1)
    seg = np.r_[np.c_[np.arange(n_outer), (np.arange(n_outer) + 1) % n_outer],
                n_outer + np.c_[np.arange(n_inner), (np.arange(n_inner) + 1) % n_inner]]
    t = triangle.triangulate({"vertices": np.r_[o, i], "segments": seg,
                              "regions": [[0.7, 0, 1, 0], [0, 0, 2, 0]]}, "pqAQ")
    v2, tri = t["vertices"], np.sort(t["triangles"], axis=1)
    reg = t["triangle_attributes"][:, 0].astype(np.int32)
    nv, zs, sc = len(v2), np.asarray(z, float), np.asarray(scale, float)
    pts = np.concatenate([np.c_[v2 * sc[k], np.full(nv, zs[k])] for k in range(len(zs))])
    tets, treg = [], []
    for k in range(len(zs) - 1):
        (v0, v1, v2_), (w0, w1, w2) = (tri + k * nv).T, (tri + (k + 1) * nv).T
        tets += [np.c_[v0, v1, v2_, w2], np.c_[v0, v1, w1, w2], np.c_[v0, w0, w1, w2]]
        treg += [reg] * 3
    T = np.concatenate(tets)
    p = pts[T]
    neg = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) < 0
    T[neg] = T[neg][:, [0, 2, 1, 3]]
    mesh = TetMesh(pts, T, np.concatenate(treg), {1: "dentin", 2: "pulp"})
    stack = ContourStack.from_arrays(zs, [[o * s, i * s] for s in sc], [["dentin", "pulp"]] * len(zs),
                                     label_order=["dentin", "pulp"])
    return mesh, stack


@pytest.fixture(scope="module")
def gentle():
    mesh, stack = extruded()
    out, rep = improve(mesh, stack)
    return mesh, stack, out, rep


def _stats(m):
    q = tet_quality(m)["min_dihedral"]
    return q.min(), np.percentile(q, 1)


def test_hand_mesh_is_slice_exact_and_poor():
    mesh, stack = extruded()
    check_mesh(mesh)
    assert verify(mesh, stack).passed
    mn, p1 = _stats(mesh)
    assert p1 < 25  # what there is to improve


def test_targets_reached_with_geometry_kept(gentle):
    mesh, stack, out, rep = gentle
    check_mesh(out)
    mn, p1 = _stats(out)
    assert mn >= 10 and p1 >= 25, (mn, p1)
    assert mn >= _stats(mesh)[0]  # never worse
    assert rep.targets["reached"]
    # Slice sections exact, manifold, no straddling: the reconstruction's own check.
    v = verify(out, stack)
    assert v.passed, v.summary()
    g = kept_geometry(mesh, out, stack.z)
    assert g["kept"] and g["old_points_kept"] == g["old_points"]
    assert g["max_added_distance"] <= 1e-12 and g["max_plane_distance"] <= 1e-12
    np.testing.assert_allclose(list(out.region_volumes().values()),
                               list(mesh.region_volumes().values()), rtol=1e-12)
    assert rep.verification["passed"]


def test_boundary_point_set_only_grows_and_added_points_lie_on_old_faces(gentle):
    mesh, stack, out, _ = gentle
    old_s, new_s = mesh.surface(), out.surface()
    old_pts = {tuple(x) for x in mesh.points[np.unique(old_s.faces)]}
    new_pts = {tuple(x) for x in out.points[np.unique(new_s.faces)]}
    assert old_pts <= new_pts
    # Every added boundary point is on a cap (z = 0 or z = 0.2) inside the old cap polygon,
    # or on the outer wall between the slices (the refined needle pairs), on an old face.
    added = np.array(sorted(new_pts - old_pts))
    assert len(added)
    cap = np.isin(added[:, 2], [0.0, 0.2])
    r = np.linalg.norm(added[cap, :2], axis=1)
    scale = np.where(added[cap, 2] == 0.0, 1.0, 0.9)
    assert (r < scale * np.cos(np.pi / 96) + 1e-12).all()  # inside the inscribed circle
    wall = added[~cap]
    assert len(wall) and (imp._dist_to_faces(wall, mesh.points, old_s.faces) <= 1e-12).all()
    # Same surface as a point set: equal area and enclosed volume.
    assert new_s.area == pytest.approx(old_s.area, rel=1e-12)
    assert new_s.volume == pytest.approx(old_s.volume, rel=1e-12)


def test_interface_kept(gentle):
    mesh, stack, out, _ = gentle
    from slicefem.meshing.patches import boundary_patches

    a, b = boundary_patches(mesh)["dentin/pulp"], boundary_patches(out)["dentin/pulp"]

    def area(m, f):
        p = m.points[f]
        return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()

    assert area(out, b) == pytest.approx(area(mesh, a), rel=1e-12)
    assert {tuple(x) for x in mesh.points[np.unique(a)]} <= {tuple(x) for x in out.points[np.unique(b)]}


@pytest.mark.slow
def test_thin_slabs_slivers_removed():
    mesh, stack = extruded(z=(0.0, 0.05, 0.1), scale=(1.0, 0.99, 0.97), n_outer=48, n_inner=24)
    mn0, _ = _stats(mesh)
    out, rep = improve(mesh, stack)
    mn, p1 = _stats(out)
    assert mn > mn0 and mn >= 10, (mn0, mn, p1)
    assert verify(out, stack).passed


def test_wedge_bound_is_the_taper_angle():
    # Radius 1 → 0.8 over dz = 0.1: the surface meets the slice plane at atan(0.1 / 0.2).
    mesh, stack = extruded(z=(0.0, 0.1), scale=(1.0, 0.8), n_outer=48, n_inner=24)
    b = geometric_bound(mesh, stack.z)
    # The polygon's edge midpoints move by 0.2 cos(pi/48) per 0.1 of height.
    assert b["min_wedge"] == pytest.approx(np.degrees(np.arctan2(0.1, 0.2 * np.cos(np.pi / 48))),
                                           rel=1e-6)
    # improve() cannot beat it and says so.
    out, rep = improve(mesh, stack)
    assert _stats(out)[0] <= b["min_wedge"] + 1e-9
    assert rep.bound["min_wedge"] == pytest.approx(b["min_wedge"], rel=1e-6)


@pytest.mark.parametrize("h", [0.3, 0.01, 0.001])
def test_facet_bound_keeps_the_apex_within_reach(h):
    """An equilateral facet (side 1) whose apex can rise at most ``h``: the best apex is
    over the centroid at ``h``, its smallest dihedral angle the base's, atan(h / inradius);
    with no limit the regular tet's. (Without the limit, thin slabs got a bound of 5.6 deg
    where no tet in the slab reaches 1.)"""
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]]], float)
    _, free = imp._facet_bound(tri)
    _, dih = imp._facet_bound(tri, np.array([h]))
    want = np.degrees(np.arctan(h / (1 / (2 * np.sqrt(3)))))
    assert dih[0] == pytest.approx(want, rel=1e-6)
    assert free[0] == pytest.approx(np.degrees(np.arccos(1 / 3)), abs=0.5)


def test_bound_on_a_thin_slab_is_what_the_slab_allows():
    """Slices 0.002 apart under in-plane edges of about 0.07: every slice facet's apex stays
    in the slab (its reach is the slab's thickness), so no tet there can beat
    atan(0.002 / the largest inradius of a slice facet); the bound says no more."""
    mesh, stack = extruded(z=(0.0, 0.002), scale=(1.0, 1.0), n_outer=96, n_inner=48)
    f, t0, _ = constraint_faces(mesh, stack.z)
    tri = mesh.points[f]
    flat = np.ptp(tri[:, :, 2], axis=1) == 0
    reach = imp._cell_reach(mesh, stack.z, tri, t0)
    assert np.allclose(reach[flat], 0.002, rtol=1e-9, atol=0)
    a, b, c = (np.linalg.norm(tri[flat, i] - tri[flat, j], axis=1) for i, j in ((1, 2), (2, 0), (0, 1)))
    s = (a + b + c) / 2
    r_in = np.sqrt((s - a) * (s - b) * (s - c) / s)
    b = geometric_bound(mesh, stack.z)
    assert b["min_dihedral"] <= np.degrees(np.arctan(0.002 / r_in.max())) + 1e-9
    # ...and improve()'s result within its own facets' bound (the plane refinement adds
    # points on the slice facets: smaller triangles there allow more than the raw ones)
    out, _ = improve(mesh, stack)
    assert tet_quality(out)["min_dihedral"].min() <= geometric_bound(out, stack.z)["min_dihedral"] + 1e-9



@pytest.mark.parametrize("unit", [1.0, 1e-3])
def test_thin_slab_planes_are_refined_up_to_the_cap(unit):
    """A 0.002 slab under a diameter of 2 asks for ~6e5 plane triangles of its thickness;
    the refinement stops at about _PLANE_TRIANGLES per plane vertex, in any unit."""
    mesh, stack = extruded(z=(0.0, 0.002), scale=(1.0, 1.0))
    mesh = TetMesh(mesh.points * unit, mesh.tets, mesh.region, mesh.region_names)
    P, F, *_ = imp._refined_facets(mesh, np.array([0.0, 0.002 * unit]), None, 1.3)
    in_plane = (P[F][:, :, 2] == 0.0).all(axis=1)
    raw = (mesh.points[mesh.tets][:, :, 2] == 0.0).sum(axis=1) == 3
    nv = int((mesh.points[:, 2] == 0.0).sum())
    cap = imp._PLANE_TRIANGLES * nv
    assert cap / 4 <= in_plane.sum() <= 4 * cap
    assert in_plane.sum() > 4 * raw.sum()


def test_bound_sees_a_thin_slab_from_either_side_of_its_facets():
    """A 0.002 slab between two thick ones: its slice facets are interior, and the tets
    listed first (the owner side of each facet) are all in the thick slabs; the bound
    still sees the thin side (one side only: 48.2 deg)."""
    mesh, stack = extruded(z=(0.0, 0.2, 0.202, 0.4), scale=(1.0,) * 4, n_outer=96, n_inner=48)
    zc = mesh.points[mesh.tets][:, :, 2].mean(axis=1)
    order = np.argsort((zc > 0.2) & (zc < 0.202), kind="stable")
    last = TetMesh(mesh.points, mesh.tets[order], mesh.region[order], mesh.region_names)
    thin = extruded(z=(0.0, 0.002), scale=(1.0, 1.0), n_outer=96, n_inner=48)[0]
    want = geometric_bound(thin, [0.0, 0.002])["min_dihedral"]
    assert want < 2
    assert geometric_bound(last, stack.z)["min_dihedral"] == pytest.approx(want, rel=1e-9)

def test_cap_planes_inside_a_slab_are_kept_and_refined_like_slices():
    """A label that ends between two slices is closed by a flat cap inside the slab; its
    plane is one of the kept planes, and re-triangulating it (not only the slices) is
    what lifts the worst angle there above the target (7.96 deg with the slices only)."""
    from slicefem.meshing.reconstruct import reconstruct

    z = [0.0, 0.5, 1.0, 1.5]
    o, i = _circle(1.0, 40), _circle(0.5, 30)
    stack = ContourStack.from_arrays(z, [[o, i], [o, i], [o], [o]],
                                     [["outer", "inner"], ["outer", "inner"], ["outer"], ["outer"]])
    mesh = reconstruct(stack).mesh
    uf = imp._unique_faces(mesh.tets)
    fz = mesh.points[uf.faces][:, :, 2]
    flat = (fz == fz[:, :1]).all(axis=1)
    iface = (uf.t1 >= 0) & (mesh.region[uf.t0] != mesh.region[np.maximum(uf.t1, 0)])
    caps = set(np.unique(fz[flat & iface, 0])) - set(z)
    assert len(caps) == 1 and 0.5 < caps.pop() < 1.0  # the inner disc ends inside a slab
    planes = imp.slice_planes(mesh, stack)
    assert set(z) < set(planes) and len(planes) == len(z) + 1
    out, rep = improve(mesh, stack)
    assert rep.verification["passed"] and rep.geometry["kept"]
    assert kept_geometry(mesh, out, planes)["kept"]
    assert rep.after["min_dihedral"]["min"] >= 12.0, rep.summary()


def test_refuses_a_result_that_moves_the_boundary(monkeypatch):
    mesh, stack = extruded()

    def bad_mesher(*args):
        pts, tets, region = real(*args)
        pts = pts.copy()
        i = int(np.argmax(np.linalg.norm(pts[:, :2], axis=1)))  # an outer boundary point
        pts[i, :2] *= 1.01
        return pts, tets, region

    real = imp._mesh_cells
    monkeypatch.setattr(imp, "_mesh_cells", bad_mesher)
    out, rep = improve(mesh, stack, mesher="gmsh", max_steps=0)
    assert out is mesh
    assert not any(s["accepted"] for s in rep.steps)
    for st in rep.steps:
        assert "geometry not kept" in st["reason"] or "verify failed" in st["reason"], st


def test_cells_meshed_one_at_a_time_conform_and_each_mesher_keeps_the_facets():
    mesh, stack = extruded()
    planes = np.asarray(stack.z, float)
    P, F, pairs, ncell, cell = imp._refined_facets(mesh, planes, None, 1.3)
    seeds, seed_region = imp._cell_seeds(mesh, cell, ncell)
    vol = np.bincount(cell, weights=np.abs(mesh.volumes), minlength=ncell)
    assert ncell == 4  # two slabs x two regions
    for mesher in ("gmsh", "tetgen"):
        notes = []
        m = imp._compact(*imp._mesh_cells(P, F, pairs, ncell, seeds, seed_region, vol, None, None,
                                          mesher, 1.3, 12.0, notes), mesh.region_names)
        assert notes == []
        check_mesh(m)
        # Conforming: no face in more than two tets, and the boundary is the old one.
        _, cnt = np.unique(np.sort(m.tets[:, imp.TET_FACES].reshape(-1, 3), axis=1), axis=0,
                           return_counts=True)
        assert cnt.max() == 2
        assert m.surface().area == pytest.approx(mesh.surface().area, rel=1e-12)
        vm, v0 = m.region_volumes(), mesh.region_volumes()
        assert set(vm) == set(v0) and len(v0) == 2
        np.testing.assert_allclose([vm[k] for k in v0], list(v0.values()), rtol=1e-12)
        assert kept_geometry(mesh, m, planes)["kept"]
    # A cell mesh that lost a facet, or with the wrong volume, is refused.
    c = 0
    fc = np.flatnonzero((pairs == c).any(axis=1))
    used = np.unique(F[fc])
    loc = np.full(len(P), -1)
    loc[used] = np.arange(len(used))
    p, t, _ = imp._mesh_tetgen(P[used], loc[F[fc]], None, seeds[[c]], seed_region[[c]], None, 1.3, 12.0)
    imp._check_cell(p, t, loc[F[fc]], vol[c])
    with pytest.raises(imp.MeshingError, match="facets changed"):
        imp._check_cell(p, t[1:], loc[F[fc]], vol[c])
    with pytest.raises(imp.MeshingError, match="volume changed"):
        imp._check_cell(p, t, loc[F[fc]], vol[c] * 1.001)


def test_cells_meshed_in_two_gmsh_processes_give_the_same_mesh_as_in_one(monkeypatch):
    mesh, stack = extruded()
    P, F, pairs, ncell, cell = imp._refined_facets(mesh, np.asarray(stack.z, float), None, 1.3)
    seeds, seed_region = imp._cell_seeds(mesh, cell, ncell)
    vol = np.bincount(cell, weights=np.abs(mesh.volumes), minlength=ncell)
    args = (P, F, pairs, ncell, seeds, seed_region, vol, None, None, "gmsh", 1.3, 12.0)
    n1, n2 = [], []
    one = imp._mesh_cells(*args, n1, workers=1)
    two = imp._mesh_cells(*args, n2, workers=2)
    assert n1 == n2 == []
    for a, b in zip(one, two, strict=True):
        np.testing.assert_array_equal(a, b)
    # A Gmsh process that dies on one cell costs that cell only: it falls back to the next
    # mesher (HXT, in a fresh process) while the other process goes on.
    real = imp._GmshWorker.submit
    calls = []

    def dying(self, a):
        calls.append(a[-1])
        real(self, a)
        if len(calls) == 2:
            self.proc.kill()

    monkeypatch.setattr(imp._GmshWorker, "submit", dying)
    notes = []
    out = imp._compact(*imp._mesh_cells(*args, notes, workers=2), mesh.region_names)
    assert len(notes) == 1 and "died" in notes[0] and calls.count(10) == 1, (notes, calls)
    assert kept_geometry(mesh, out, stack.z)["kept"]


def _first_cell_job():
    """The extruded mesh, its refined facets and the Gmsh request for its cell 0."""
    mesh, stack = extruded()
    P, F, pairs, ncell, cell = imp._refined_facets(mesh, np.asarray(stack.z, float), None, 1.3)
    fc = np.flatnonzero((pairs == 0).any(axis=1))
    used = np.unique(F[fc])
    loc = np.full(len(P), -1)
    loc[used] = np.arange(len(used))
    args = (P[used], loc[F[fc]], np.sort(np.where(pairs[fc] == 0, 0, -1), axis=1), 1,
            np.array([1]), None, 1)
    return mesh, stack, (P, F, pairs, ncell, cell), args


def test_gmsh_worker_that_dies_is_a_meshing_error_not_a_crash():
    *_, args = _first_cell_job()
    w = imp._GmshWorker()
    try:
        w.submit(args)
        outs = w.result()
        assert len(outs) == 2 and len(outs[0][1]) > 0
        w.proc.kill()
        w.proc.wait()
        with pytest.raises(imp.MeshingError, match="died"):
            w.submit(args)
            w.result()
        assert not w.alive
    finally:
        w.close()


def test_cell_budget_is_counted_in_the_childs_cpu_time(monkeypatch):
    mesh, stack, (P, F, pairs, ncell, cell), args = _first_cell_job()
    w = imp._GmshWorker()
    try:
        w.submit(args)
        w.result()
        busy = w.cpu_seconds()
        assert busy > 0  # importing slicefem and meshing the cell
        import time

        time.sleep(0.5)  # waiting on its pipe: wall clock passes, CPU time does not
        assert w.cpu_seconds() - busy < 0.2
    finally:
        w.close()
    # A child past its CPU budget loses the cell to the next mesher (HXT, then TetGen), on a
    # quiet machine and a loaded one alike. Here no request reaches a child and its clock
    # jumps past any budget: every cell ends with TetGen, the facets kept.
    seeds, seed_region = imp._cell_seeds(mesh, cell, ncell)
    vol = np.bincount(cell, weights=np.abs(mesh.volumes), minlength=ncell)
    monkeypatch.setattr(imp._GmshWorker, "submit", lambda self, a: None)
    clock = iter(np.arange(0.0, 1e9, 1e4))
    monkeypatch.setattr(imp._GmshWorker, "cpu_seconds", lambda self: float(next(clock)))
    notes = []
    out = imp._compact(*imp._mesh_cells(P, F, pairs, ncell, seeds, seed_region, vol, None, None,
                                        "gmsh", 1.3, 12.0, notes), mesh.region_names)
    assert len(notes) == ncell and all(n.count("CPU s") == 2 for n in notes), notes
    assert kept_geometry(mesh, out, stack.z)["kept"]


def test_distance_to_faces_is_exact_beside_long_needles():
    # A needle 1 long and 1e-3 wide, and 50 small triangles 0.01 above its far end: the
    # small ones' centroids are the nearest to a point on that end, the needle's is not.
    rng = np.random.default_rng(3)
    pts = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1e-3, 0.0]]
    faces = [[0, 1, 2]]
    for i in range(50):
        c = np.array([0.95 + 0.001 * i, 0.0005, 0.01])
        faces.append([len(pts), len(pts) + 1, len(pts) + 2])
        pts += [c, c + [1e-3, 0, 0], c + [0, 1e-3, 0]]
    pts = np.asarray(pts)
    faces = np.asarray(faces)
    on_needle = np.c_[rng.uniform(0.9, 0.999, 20), np.zeros(20), np.zeros(20)]
    on_needle[:, 1] = rng.uniform(0, 1, 20) * 1e-3 * on_needle[:, 0]  # inside the triangle
    q = np.r_[on_needle, rng.uniform(-0.5, 1.5, (200, 3))]
    got = imp._dist_to_faces(q, pts, faces)
    brute = np.sqrt(np.min([imp._tri_point_dist2(q, np.repeat(pts[f][None], len(q), axis=0))
                            for f in faces], axis=0))
    np.testing.assert_allclose(got, brute, rtol=0, atol=1e-15)
    assert got[:20].max() <= 1e-9  # on the needle (rounding of its thin shape)


def test_kept_geometry_detects_a_moved_interface_point():
    mesh, stack = extruded()
    f, t0, t1 = constraint_faces(mesh, stack.z)
    iface = f[(t1 >= 0) & (mesh.region[t0] != mesh.region[np.maximum(t1, 0)])]
    p = mesh.points.copy()
    p[iface[0, 0], :2] *= 1.001
    moved = TetMesh(p, mesh.tets, mesh.region, mesh.region_names)
    assert kept_geometry(mesh, mesh, stack.z)["kept"]
    assert not kept_geometry(mesh, moved, stack.z)["kept"]


@pytest.mark.parametrize("target", [0.0, 30.0])
def test_smoothing_moves_only_free_points_and_keeps_volumes_positive(target):
    mesh, stack = extruded()
    out, _ = improve(mesh, stack, max_steps=0)
    fixed, planar = imp._movable(mesh, out, stack.z)
    sm = smooth_interior(out, fixed, sweeps=3, planar=planar, target=target)
    np.testing.assert_array_equal(sm.points[fixed], out.points[fixed])
    np.testing.assert_array_equal(sm.points[planar, 2], out.points[planar, 2])
    assert (sm.volumes > 0).all()
    assert sm.volumes.sum() == pytest.approx(out.volumes.sum(), rel=1e-12)
    q0, q1 = tet_quality(out)["min_dihedral"], tet_quality(sm)["min_dihedral"]
    if target == 0:
        assert q1.min() >= q0.min() - 1e-9
    else:  # the shortfall below the target shrinks
        assert (np.maximum(target - q1, 0) ** 2).sum() < (np.maximum(target - q0, 0) ** 2).sum()


def test_optimise_worst_places_free_vertices_and_raises_the_worst_angle():
    mesh, stack = extruded()
    out, _ = improve(mesh, stack, max_steps=0)
    fixed, planar = imp._movable(mesh, out, stack.z)
    # Spoil the mesh: move each free interior vertex a little towards a neighbour.
    free = np.flatnonzero(~fixed & ~planar)
    assert len(free) > 0
    bad = out.points.copy()
    for v in free:
        t = out.tets[np.flatnonzero((out.tets == v).any(axis=1))[0]]
        w = t[t != v][0]
        for f in (0.5, 0.25, 0.1, 0.0):
            trial = bad.copy()
            trial[v] += f * (bad[w] - bad[v])
            if (TetMesh(trial, out.tets).volumes > 0).all():
                bad = trial
                break
    spoilt = TetMesh(bad, out.tets, out.region, out.region_names)
    q0 = tet_quality(spoilt)["min_dihedral"]
    opt = imp.optimise_worst(spoilt, fixed, planar=planar, rounds=3)
    np.testing.assert_array_equal(opt.points[fixed], spoilt.points[fixed])
    np.testing.assert_array_equal(opt.points[planar, 2], spoilt.points[planar, 2])
    assert (opt.volumes > 0).all()
    assert opt.volumes.sum() == pytest.approx(spoilt.volumes.sum(), rel=1e-12)
    q1 = tet_quality(opt)["min_dihedral"]
    assert q1.min() > q0.min() + 1.0
    assert kept_geometry(mesh, opt, stack.z)["kept"] and verify(opt, stack).passed


@pytest.mark.slow
def test_size_field_refines_where_asked():
    mesh, stack = extruded()
    # Finer than the pulp wall's contour spacing (48 points on r = 0.4: 0.052), which the
    # walls get without a size field (their coplanar needle pairs refined to it).
    fine = SizeField(0.5, (Refinement("region", 0.045, (), 2),))
    a, _ = improve(mesh, stack)
    b, rep = improve(mesh, stack, size=fine)
    assert a is not mesh and b is not mesh
    assert verify(b, stack).passed

    def n_in(m, r):
        return int((m.region == r).sum())

    assert n_in(b, 2) > 1.8 * n_in(a, 2)
    # Edge lengths in the pulp follow the size (within a mesher's slack).
    e = b.points[b.tets[b.region == 2]][:, [0, 0, 0, 1, 1, 2]] - b.points[b.tets[b.region == 2]][:, [1, 2, 3, 2, 3, 3]]
    assert np.median(np.linalg.norm(e, axis=2)) < 0.06


def test_size_field_evaluation_and_parsing():
    f = parse_size("1;point:0,0,0:0.1:0.5:2;plane:0,0,2,1:0.2", {"enamel": 1})
    h = f(np.array([[0, 0, 0], [0.5, 0, 0], [1, 0, 0], [9, 9, 0.5], [9, 9, 3]], float))
    np.testing.assert_allclose(h, [0.1, 0.1, 0.45, 0.2, 1.0])  # plane 2z = 1
    g = parse_size("region:enamel:0.3", {"enamel": 1})
    np.testing.assert_allclose(g(np.zeros((2, 3)), [1, 2]), [0.3, np.inf])
    from slicefem._errors import InputError

    with pytest.raises(InputError, match="unknown region"):
        parse_size("region:bone:0.3", {"enamel": 1})
    with pytest.raises(InputError, match="cannot read"):
        parse_size("point:1,2:x")


def test_tolerance_needs_stack():
    mesh, _ = extruded()
    from slicefem._errors import InputError

    with pytest.raises(InputError, match="tolerance needs"):
        improve(mesh, tolerance=0.01)
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(InputError, match="growth must be"):
            improve(mesh, growth=bad)


def test_growth_zero_means_no_edge_splits():
    mesh, stack = extruded()
    runs = {g: improve(mesh, stack, growth=g)[1] for g in (0.5, 0.0)}
    split = {g: [s["name"] for s in r.steps if s["name"].endswith("+split")] for g, r in runs.items()}
    assert len(split[0.5]) == 1 and split[0.0] == [], split
    assert all(r.verification["passed"] for r in runs.values())


# ---------------------------------------------------------------------------- CLI
def test_cli_improve_round_trip(tmp_path, capsys):
    from slicefem.cli import main
    from slicefem.io import write_contours
    from slicefem.io.mesh import read_mesh, write_mesh

    mesh, stack = extruded()
    write_mesh(mesh, tmp_path / "raw.vtu")
    write_contours(stack, tmp_path / "c.json")
    rc = main(["improve", str(tmp_path / "raw.vtu"), "-o", str(tmp_path / "fe.msh"),
               "--contours", str(tmp_path / "c.json"), "--report", str(tmp_path / "r.json"),
               "--histogram", str(tmp_path / "q.png")])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "min dihedral" in out and "verification: PASSED" in out
    back, patches = read_mesh(tmp_path / "fe.msh", patches=True)
    assert {"dentin", "pulp", "dentin/pulp", "bottom", "top"} <= set(patches)
    assert verify(back, stack).passed
    import json

    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["after"]["min_dihedral"]["min"] >= 10
    assert (tmp_path / "q.png").read_bytes()[:4] == b"\x89PNG"


def test_cli_improve_bad_input(tmp_path, capsys):
    from slicefem.cli import main
    from slicefem.io.mesh import write_mesh

    mesh, _ = extruded()
    write_mesh(mesh, tmp_path / "raw.vtu")
    assert main(["improve", str(tmp_path / "raw.vtu"), "-o", str(tmp_path / "o.vtu"),
                 "--tolerance", "0.1"]) == 2
    assert "--tolerance needs --contours" in capsys.readouterr().err
    assert main(["improve", str(tmp_path / "missing.vtu"), "-o", str(tmp_path / "o.vtu")]) == 2
    assert not (tmp_path / "o.vtu").exists()
    assert main(["improve", str(tmp_path / "raw.vtu"), "-o", str(tmp_path / "o.vtu"),
                 "--growth", "-0.5"]) == 2
    assert "growth must be a finite fraction >= 0" in capsys.readouterr().err
    assert not (tmp_path / "o.vtu").exists()


# ---------------------------------------------------------------------------- selection
def test_select_labels_merge_z_range_and_box():
    from slicefem.meshing.select import parse_box, select

    _, stack = extruded(z=(0.0, 0.1, 0.2, 0.3), scale=(1, 1, 1, 1))
    a_all = stack.areas()
    assert select(stack, labels=["pulp"]).labels == ("pulp",)
    np.testing.assert_allclose(select(stack, labels=["pulp"]).areas()[:, 0], a_all[:, 1])
    merged = select(stack, merge={"dentin": "tooth", "pulp": "tooth"})
    assert merged.labels == ("tooth",)
    np.testing.assert_allclose(merged.areas()[:, 0], a_all.sum(axis=1), rtol=1e-12)
    assert list(select(stack, z_range=(0.05, 0.25)).z) == [0.1, 0.2]
    # A box through both materials: x >= 0 keeps half of each (the polygons are symmetric
    # under y -> -y, not x -> -x, so compare with shapely directly).
    import shapely

    boxed = select(stack, box=parse_box("0,-2,0.05,2,2,0.35"), gap=1e-6)
    assert list(boxed.z) == [0.1, 0.2, 0.3]
    s = stack.slices[1]
    half = shapely.box(0, -2, 2, 2)
    want = [shapely.intersection(s.region_polygons()[r], half).area for r in (1, 2)]
    np.testing.assert_allclose(boxed.areas()[0], want, rtol=1e-4)  # the gap costs ~1e-6 * side
    from slicefem._errors import InputError

    with pytest.raises(InputError):
        select(stack, box=(5, 5, 0, 6, 6, 1))
    with pytest.raises(InputError):
        parse_box("1,2,3")


def test_select_z_range_drops_labels_left_without_contours():
    from slicefem import SlicefemWarning
    from slicefem._errors import InputError
    from slicefem.contours import ContourStack
    from slicefem.meshing.select import select

    sq = np.array([[0, 0], [4, 0], [4, 4], [0, 4]], float)
    inner = np.array([[1, 1], [3, 1], [3, 3], [1, 3]], float)
    # "pulp" only in the first two slices: a z range above them leaves it empty.
    stack = ContourStack.from_arrays([0.0, 1.0, 2.0, 3.0], [[sq, inner], [sq, inner], [sq], [sq]],
                                     [["dentin", "pulp"], ["dentin", "pulp"], ["dentin"], ["dentin"]])
    assert stack.labels == ("dentin", "pulp")
    with pytest.warns(SlicefemWarning, match=r"'pulp'.*z range"):
        top = select(stack, z_range=(1.5, 3.0))
    assert top.labels == ("dentin",)
    np.testing.assert_allclose(top.areas(), [[16.0], [16.0]])
    # A range that keeps both labels keeps the map as it was, without a warning.
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        both = select(stack, z_range=(0.5, 3.0))
    assert both.labels == ("dentin", "pulp")
    np.testing.assert_allclose(both.areas()[0], [12.0, 4.0])
    with pytest.raises(InputError, match="no slice"):
        select(stack, z_range=(5.0, 6.0))


def test_selected_box_reconstructs_closed_with_caps():
    pytest.importorskip("CGAL")
    from slicefem.meshing.reconstruct import reconstruct
    from slicefem.meshing.select import select

    _, stack = extruded(z=(0.0, 0.1, 0.2, 0.3), scale=(1, 1, 1, 1), n_outer=32, n_inner=16)
    boxed = select(stack, box=(0.123, -2, 0.05, 2, 2, 0.35))
    try:
        res = reconstruct(boxed)
    except Exception as err:  # the reconstruction is another part; report, do not hide
        pytest.xfail(f"reconstruct failed on a boxed stack: {err}")
    assert verify(res.mesh, boxed).passed


def test_select_voids_make_a_hollow_cavity():
    from slicefem.meshing.select import select

    _, stack = extruded(z=(0.0, 0.1, 0.2), scale=(1, 1, 1))
    hollow = select(stack, voids=["pulp"])
    assert hollow.labels == ("dentin",)
    np.testing.assert_allclose(hollow.areas()[:, 0], stack.areas()[:, 0], rtol=1e-12)
    s = hollow.slices[0]
    assert (s.region_at(np.array([0.0]), np.array([0.0])) == 0).all()  # the pulp is empty
    # Dropping the label instead fills it with dentin.
    filled = select(stack, labels=["dentin"])
    assert filled.areas()[0, 0] == pytest.approx(stack.areas()[0].sum(), rel=1e-12)


# ---------------------------------------------------------------------------- selection from the CLI
def _sel_stack(tmp_path):
    from slicefem.io import write_contours

    _, stack = extruded(z=(0.0, 0.1, 0.2, 0.3), scale=(1, 1, 1, 1), n_outer=32, n_inner=16)
    write_contours(stack, tmp_path / "c.json")
    return stack


def test_cli_voids_and_z_range_give_the_selected_hollow_part(tmp_path):
    pytest.importorskip("CGAL")
    from slicefem.cli import main
    from slicefem.io.mesh import read_mesh

    stack = _sel_stack(tmp_path)
    rc = main(["reconstruct", str(tmp_path / "c.json"), "-o", str(tmp_path / "m.vtu"),
               "--voids", "pulp", "--z-range", "0.05,0.35", "--no-progress"])
    assert rc == 0
    mesh = read_mesh(tmp_path / "m.vtu")
    from slicefem.meshing.select import select

    want = select(stack, voids=["pulp"], z_range=(0.05, 0.35))
    assert set(mesh.region_names.values()) == {"dentin"}
    assert mesh.points[:, 2].min() == pytest.approx(0.1) and mesh.points[:, 2].max() == pytest.approx(0.3)
    assert verify(mesh, want).passed
    # Hollow: the volume is the annulus' (polygon areas times the height), not the disc's.
    a = want.areas()[:, 0]
    assert mesh.volumes.sum() == pytest.approx(a.mean() * 0.2, rel=1e-9)
    assert a[0] < stack.areas()[0].sum() * 0.9


def test_cli_merge_and_box(tmp_path):
    pytest.importorskip("CGAL")
    from slicefem.cli import main
    from slicefem.io.mesh import read_mesh

    stack = _sel_stack(tmp_path)
    rc = main(["reconstruct", str(tmp_path / "c.json"), "-o", str(tmp_path / "m.vtu"),
               "--merge", "dentin=tooth,pulp=tooth", "--box=0.123,-2,0.05,2,2,0.35", "--no-progress"])
    assert rc == 0
    mesh = read_mesh(tmp_path / "m.vtu")
    from slicefem.meshing.select import select

    want = select(stack, merge={"dentin": "tooth", "pulp": "tooth"}, box=(0.123, -2, 0.05, 2, 2, 0.35))
    assert set(mesh.region_names.values()) == {"tooth"}
    assert mesh.points[:, 0].min() == pytest.approx(0.123, abs=1e-3)  # closed by a cap at the box side
    assert verify(mesh, want).passed


def test_cli_bad_selection_flags_exit_2_without_output(tmp_path, capsys):
    pytest.importorskip("CGAL")
    from slicefem.cli import main

    _sel_stack(tmp_path)
    for flags in (["--z-range", "0.3,0.1"], ["--merge", "dentin"], ["--voids", "enamel"],
                  ["--box=1,2,3"]):
        out = tmp_path / "m.vtu"
        assert main(["reconstruct", str(tmp_path / "c.json"), "-o", str(out), *flags]) == 2, flags
        assert not out.exists()
        assert capsys.readouterr().err


def test_select_parsers():
    from slicefem.meshing.select import parse_merge, parse_z_range

    assert parse_z_range("1,2.5") == (1.0, 2.5)
    assert parse_merge("a=c, b=c") == {"a": "c", "b": "c"}
    from slicefem._errors import InputError

    for bad in ("1", "a,b", "2,1"):
        with pytest.raises(InputError):
            parse_z_range(bad)
    with pytest.raises(InputError):
        parse_merge("a=")


# ---------------------------------------------------------------------------- a hard case
def test_annulus_case_reaches_min_dihedral_and_radius_ratio_with_geometry_kept():
    """The genus-1 tube of the hard-case suite (64-point contours 0.3 apart: sampling within
    5x of the slice spacing) from the reconstruction: min dihedral >= 10 deg and no tet with
    radius ratio < 0.1 after improve, the sections exact, the boundary the same point set
    plus points on its old faces, every region volume unchanged."""
    pytest.importorskip("CGAL")
    pytest.importorskip("gmsh")
    from slicefem.cases import CASES
    from slicefem.meshing.reconstruct import reconstruct

    stack = CASES["annulus"].build()
    raw = reconstruct(stack).mesh
    out, rep = improve(raw, stack)
    q = tet_quality(out)
    assert q["min_dihedral"].min() >= 10.0
    assert q["radius_ratio"].min() >= 0.1
    assert tet_quality(raw)["min_dihedral"].min() < 10.0  # the raw mesh did not
    v = verify(out, stack)
    assert v.passed, v.failed
    assert v["P3"].figures["max_area_rel_error"] < 1e-12
    g = kept_geometry(raw, out, stack.z)
    assert g["kept"] and g["old_points_kept"] == g["old_points"]
    assert g["max_added_distance"] <= 1e-9
    vo, vn = raw.region_volumes(), out.region_volumes()
    assert set(vo) == set(vn)
    for k in vo:
        assert vn[k] == pytest.approx(vo[k], rel=1e-12)


def test_benchmark_void_check_samples_well_inside_the_pulp():
    """bench_fe_ready's void check: its points lie in the pulp with a margin, at the slice
    planes and between them; a reconstruction with the pulp as a void has none of those at
    the slice planes inside it (the sections there are exact), one with the pulp filled
    has all of them."""
    pytest.importorskip("CGAL")
    pytest.importorskip("igl")
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    bench = importlib.import_module("bench_fe_ready")
    from slicefem import phantoms
    from slicefem.meshing.reconstruct import reconstruct
    from slicefem.meshing.select import select

    tooth = phantoms.get("tooth")
    full = tooth.stack(slice_spacing=1.0, points_per_contour=48)
    hollow = select(full, voids=["pulp"])
    pulp = tooth.labels.index("pulp") + 1
    q = bench.void_points(tooth, pulp, hollow, n=3000)
    assert len(q) > 500
    assert (tooth.region_at(q[:, 0], q[:, 1], q[:, 2]) == pulp).all()
    at = np.isin(q[:, 2], hollow.z)
    assert at.any() and (~at).any()
    m_hollow = reconstruct(hollow).mesh
    m_full = reconstruct(full).mesh
    planes, between = bench.void_fraction(m_hollow.surface(), tooth, pulp, hollow, n=3000)
    assert planes == 0.0 and between < 0.1
    assert bench.void_fraction(m_full.surface(), tooth, pulp, hollow, n=3000) == (1.0, 1.0)


def test_benchmark_hausdorff_measures_the_distance_to_the_analytic_surface():
    """bench_fe_ready's Hausdorff measure: the cylinder's reconstruction lies within the
    sampling step of the analytic cylinder, and the same mesh shifted sideways by d is at
    distance d (within the step); shifted up by d, the end caps make it d too."""
    pytest.importorskip("CGAL")
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    bench = importlib.import_module("bench_fe_ready")
    from slicefem import phantoms
    from slicefem.meshing.reconstruct import reconstruct

    cyl = phantoms.get("cylinder")
    st = cyl.stack(slice_spacing=1.0, points_per_contour=64)
    mesh = reconstruct(st).mesh
    step = 0.02 * float(np.ptp(st.bounds[[0, 3]]))
    z0, z1 = float(st.z[0]), float(st.z[-1])

    def h(m):
        return bench.surface_hausdorff(m.surface(), cyl, list(st.labels), z0, z1, step)

    assert h(mesh) < step
    d = 5 * step
    assert abs(h(mesh.translated([d, 0, 0])) - d) < step
    assert abs(h(mesh.translated([0, 0, d])) - d) < step


def _needle_tube(k=40, r=0.25):
    """A tube (one cell) between the slices z = 0 and 0.5 with a ring of vertices at 0.25
    rotated half a step: needle walls (edges 0.04 around, 0.25 up), as the tooth's pulp
    canals; its tets from TetGen."""
    th = np.arange(k) * 2 * np.pi / k
    ring = lambda z, ph: np.c_[r * np.cos(th + ph), r * np.sin(th + ph), np.full(k, z)]  # noqa: E731
    P = np.r_[ring(0.0, 0.0), ring(0.25, np.pi / k), ring(0.5, 0.0), [[0, 0, 0], [0, 0, 0.5]]]
    F = []
    for i in range(k):
        j = (i + 1) % k
        F += [[i, j, k + i], [j, k + j, k + i], [k + i, k + j, 2 * k + j], [k + i, 2 * k + j, 2 * k + i],
              [3 * k, j, i], [3 * k + 1, 2 * k + i, 2 * k + j]]
    F = np.array(F)
    p, t, reg = imp._mesh_tetgen(P, F, None, np.array([[0.0, 0.0, 0.25]]), np.array([1]), None, 1.3, 12.0)
    return TetMesh(p, imp._orient(p, t), reg, region_names={1: "solid"}), P, F


def test_cells_are_cut_at_a_ring_of_needles_between_the_slices():
    mesh, P, F = _needle_tube()
    planes = np.array([0.0, 0.5])
    pairs = np.tile([-1, 0], (len(F), 1))
    cell = np.zeros(mesh.n_tets, np.int64)
    seeds, seed_region = np.array([[0.0, 0.0, 0.25]]), np.array([1])
    P2, F2, p2, n2, s2, r2, v2, parent = imp._cut_cells(mesh, cell, P, F, pairs, 1, planes, seeds,
                                                        seed_region, 1.3, 28.0)
    assert n2 == 2 and parent.tolist() == [0, 0] and r2.tolist() == [1, 1]
    assert s2[0, 2] < 0.25 < s2[1, 2] and (np.hypot(s2[:, 0], s2[:, 1]) < 0.25).all()  # a seed in each piece
    np.testing.assert_allclose(v2, [mesh.volumes.sum() / 2] * 2, rtol=1e-9)  # symmetric halves
    cut = F2[len(F):]
    assert (p2[len(F):] == [0, 1]).all() and np.all(P2[cut][:, :, 2] == 0.25)
    # the cut covers the ring's polygon
    tri = P2[cut]
    area = 0.5 * np.abs(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2]).sum()
    ring = P[40:80, :2]
    poly = 0.5 * abs(np.sum(ring[:, 0] * np.roll(ring[:, 1], -1) - np.roll(ring[:, 0], -1) * ring[:, 1]))
    assert area == pytest.approx(poly, rel=1e-12)
    # each facet is in one half, and the pieces mesh (with their volumes)
    z = P[F][:, :, 2]
    assert ((p2[:len(F)].max(axis=1) == 1) == (z.min(axis=1) >= 0.25)).all()
    notes = []
    m = imp._compact(*imp._mesh_cells(P2, F2, p2, n2, s2, r2, v2, None, None, "gmsh", 1.3, 12.0, notes),
                     mesh.region_names)
    assert notes == []
    check_mesh(m)
    assert m.volumes.sum() == pytest.approx(mesh.volumes.sum(), rel=1e-12)
    assert kept_geometry(mesh, m, planes)["kept"]
    # Without needles at the ring (a ring of squares), no cut.
    P3 = P.copy()
    P3[:, 2] *= 0.16  # rings 0.04 apart: the walls' triangles about 0.04 by 0.04
    out = imp._cut_cells(mesh, cell, P3, F, pairs, 1, planes * 0.16, seeds, seed_region, 1.3, 28.0)
    assert out[3] == 1
    # Nor with flat needles (a thin slab, the ring straight above the slice's vertices:
    # their short edges go up, the ring's are long).
    P4 = P.copy()
    P4[40:80] = P[:40] + [0, 0, 0.25]
    P4[:, 2] *= 0.004
    out = imp._cut_cells(mesh, cell, P4, F, pairs, 1, planes * 0.004, seeds, seed_region, 1.3, 28.0)
    assert out[3] == 1
