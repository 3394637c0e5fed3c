"""Tests of :func:`slicefem.meshing.reconstruct.reconstruct` on the synthetic suite.

Each case asserts directly (independently of ``verify``): positive volumes, every face in
at most two tets, a closed 2-manifold boundary (every surface edge in exactly two faces,
one umbrella per vertex), no tet straddling a slice plane, the section area of every
label at every slice equal to the input area (relative 1e-12), the volume within the
prismatoid band, the expected Euler characteristic and component count, determinism.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from slicefem.contours import ContourStack
from slicefem.mesh import TET_FACES
from slicefem.meshing.reconstruct import reconstruct
from slicefem.meshing.resample import resampled


def circle(r=1.0, n=32, cx=0.0, cy=0.0, phase=0.0):
    t = phase + np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.c_[cx + r * np.cos(t), cy + r * np.sin(t)]


def square(half=1.0, angle=0.0, n_side=8):
    s = np.linspace(-half, half, n_side, endpoint=False)
    pts = np.r_[np.c_[s, -half + 0 * s], np.c_[half + 0 * s, s], np.c_[-s, half + 0 * s],
                np.c_[-half + 0 * s, -s]]
    c, sn = np.cos(angle), np.sin(angle)
    return pts @ np.array([[c, sn], [-sn, c]])


# ----------------------------------------------------------------------------- checks
def surface_of(mesh):
    faces = mesh.tets[:, TET_FACES].reshape(-1, 3)
    key = np.sort(faces, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    assert cnt.max() <= 2, "a face is shared by more than two tets"
    return faces[cnt[inv] == 1]


def manifold_report(mesh):
    """(n_bad_edges, n_bad_vertices, euler characteristic, n_surface_components)."""
    f = surface_of(mesh)
    e = np.sort(np.r_[f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1)
    ue, einv, ecnt = np.unique(e, axis=0, return_inverse=True, return_counts=True)
    bad_edges = int((ecnt != 2).sum())
    # directed edges must pair up (consistent orientation)
    d = np.r_[f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]
    dk = d[:, 0] * (d.max() + 1) + d[:, 1]
    rk = d[:, 1] * (d.max() + 1) + d[:, 0]
    orient_ok = np.isin(dk, rk).all() and len(np.unique(dk)) == len(dk)
    # umbrellas: faces around each vertex connected through shared surface edges
    nf = len(f)
    verts = np.unique(f)
    # for each (vertex, face) incidence, link faces sharing an edge containing the vertex
    einv = einv.reshape(-1)
    face_of_edge = np.tile(np.arange(nf), 3)
    # pair faces across each edge
    o = np.argsort(einv, kind="stable")
    es, fs = einv[o], face_of_edge[o]
    same = es[1:] == es[:-1]
    fa, fb = fs[:-1][same], fs[1:][same]
    edge_ids = es[:-1][same]
    ev = ue[edge_ids]
    # a node per (vertex, face) incidence; link (v, fa)-(v, fb) for both endpoints of the edge
    inc_v = f.ravel()
    inc_f = np.repeat(np.arange(nf), 3)
    inc_key = inc_v * nf + inc_f
    oo = np.argsort(inc_key)
    sk = inc_key[oo]

    def node(v, fc):
        return oo[np.searchsorted(sk, v * nf + fc)]

    r, c = [], []
    for j in (0, 1):
        r.append(node(ev[:, j], fa))
        c.append(node(ev[:, j], fb))
    r, c = np.concatenate(r), np.concatenate(c)
    n_nodes = len(inc_v)
    g = coo_matrix((np.ones(len(r)), (r, c)), shape=(n_nodes, n_nodes))
    _, lab = connected_components(g, directed=False)
    umbrellas = np.unique(np.c_[inc_v, lab], axis=0)
    per_vertex = np.bincount(umbrellas[:, 0])
    bad_vertices = int((per_vertex[verts] != 1).sum())
    V, E, F = len(verts), len(ue), nf
    g2 = coo_matrix((np.ones(len(fa)), (fa, fb)), shape=(nf, nf))
    n_comp, _ = connected_components(g2, directed=False)
    return bad_edges, bad_vertices, V - E + F, n_comp, bool(orient_ok)


def section_areas(mesh, stack):
    """Area per (slice, region) of the in-plane faces of the mesh's tets."""
    sl = mesh.point_data["slice"]
    f = mesh.tets[:, TET_FACES].reshape(-1, 3)
    reg = np.repeat(mesh.region, 4)
    s = sl[f]
    inplane = (s[:, 0] >= 0) & (s[:, 0] == s[:, 1]) & (s[:, 1] == s[:, 2])
    f, reg, k = f[inplane], reg[inplane], s[inplane, 0]
    key = np.c_[np.sort(f, axis=1), reg]
    _, first = np.unique(key, axis=0, return_index=True)
    f, reg, k = f[first], reg[first], k[first]
    p = mesh.points[f]
    d1, d2 = p[:, 1, :2] - p[:, 0, :2], p[:, 2, :2] - p[:, 0, :2]
    a = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    out = np.zeros((stack.n_slices, stack.n_regions))
    np.add.at(out, (k, reg - 1), a)
    return out


def check(stack, *, euler=None, components=None, reference=None, **kw):
    r = reconstruct(stack, verify=False, **kw)
    stack = reference or stack
    m = r.mesh
    assert m.n_tets > 0
    assert (m.volumes > 0).all()
    # no tet straddles a slice plane
    z = stack.z
    tz = m.points[m.tets][..., 2]
    lo, hi = tz.min(1), tz.max(1)
    assert not ((lo[:, None] < z[None]) & (hi[:, None] > z[None])).any()
    be, bv, chi, nc, orient = manifold_report(m)
    assert be == 0, f"{be} non-manifold surface edges"
    assert bv == 0, f"{bv} non-manifold surface vertices"
    assert orient
    got = section_areas(m, stack)
    want = stack.areas()
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * want.max())
    # prismatoid band
    tot = want.sum(1)
    band = float((np.diff(z) * 0.5 * (tot[1:] + tot[:-1])).sum())
    assert 0.7 * band <= m.volume <= 1.3 * band
    if euler is not None:
        assert chi == euler
    if components is not None:
        assert nc == components
    return r


# ----------------------------------------------------------------------------- cases
def test_cylinder():
    c = circle(1.0, 24)
    check(ContourStack.from_arrays([0, 0.4, 0.8, 1.2], [[c]] * 4), euler=2, components=1)


def test_cone():
    z = np.linspace(0, 1, 5)
    st = ContourStack.from_arrays(z, [[circle(1.0 - 0.8 * t, 32)] for t in z])
    check(st, euler=2, components=1)


def test_offset_circles():
    st = ContourStack.from_arrays([0, 0.5, 1.0], [[circle(1, 32)], [circle(1, 32, 0.6)],
                                                   [circle(1, 32, 1.2)]])
    check(st, euler=2, components=1)


def test_square_vs_circle():
    st = ContourStack.from_arrays([0, 0.5, 1.0], [[square(1, 0.3)], [circle(1, 40)],
                                                   [square(0.9, -0.2)]])
    check(st, euler=2, components=1)


def test_y_split():
    st = ContourStack.from_arrays(
        [0, 0.5, 1.0, 1.5],
        [[circle(1.2, 40)], [circle(1.2, 40)], [circle(0.6, 24, -0.8), circle(0.6, 24, 0.8)],
         [circle(0.6, 24, -0.9), circle(0.6, 24, 0.9)]])
    check(st, euler=2, components=1)


def test_merge():
    st = ContourStack.from_arrays(
        [0, 0.5, 1.0],
        [[circle(0.6, 24, -0.8), circle(0.6, 24, 0.8)], [circle(1.2, 40)], [circle(1.2, 40)]])
    check(st, euler=2, components=1)


def test_annulus():
    ring = [circle(1.0, 32), circle(0.5, 20)[::-1]]
    st = ContourStack.from_arrays([0, 0.5, 1.0, 1.5], [ring] * 4)
    check(st, euler=0, components=1)


def test_hole_appears_and_disappears():
    ring = [circle(1.0, 32), circle(0.5, 20)]
    full = [circle(1.0, 32)]
    # the hole closes at mid-slab on both ends: an inner cavity (two spheres)
    st = ContourStack.from_arrays([0, 0.5, 1.0, 1.5, 2.0], [full, ring, ring, full, full])
    check(st, euler=4, components=2)


def test_blind_hole():
    ring = [circle(1.0, 32), circle(0.5, 20)]
    full = [circle(1.0, 32)]
    st = ContourStack.from_arrays([0, 0.5, 1.0, 1.5], [full, full, ring, ring])
    check(st, euler=2, components=1)


def test_two_towers():
    a, b = circle(0.5, 20, -1.0), circle(0.5, 20, 1.0)
    st = ContourStack.from_arrays([0, 0.5, 1.0], [[a, b]] * 3)
    check(st, euler=4, components=2)


def test_nested_labels():
    outer, mid, inner = circle(1.0, 32), circle(0.7, 28), circle(0.3, 16)
    st = ContourStack.from_arrays([0, 0.5, 1.0, 1.5], [[outer, mid, inner]] * 4,
                                  [["enamel", "dentin", "pulp"]] * 4)
    r = check(st, euler=2, components=1)
    assert set(np.unique(r.mesh.region)) == {1, 2, 3}


def test_determinism():
    st = ContourStack.from_arrays([0, 0.5, 1.0], [[circle(1, 24)], [circle(0.8, 20, 0.2)],
                                                   [circle(0.5, 16)]])
    a = reconstruct(st, verify=False).mesh
    b = reconstruct(st, verify=False).mesh
    assert np.array_equal(a.points, b.points)
    assert np.array_equal(a.tets, b.tets)
    assert np.array_equal(a.region, b.region)


def test_single_slice_contour_gets_thickness():
    # a contour present in one slice only becomes a slab of material (never a sheet)
    big = circle(1.0, 32)
    st = ContourStack.from_arrays([0, 0.5, 1.0], [[big], [big, circle(0.2, 12, 2.0)], [big]])
    r = check(st)
    m = r.mesh
    c = m.points[m.tets].mean(1)
    island = np.hypot(c[:, 0] - 2.0, c[:, 1]) < 0.5
    assert island.any()
    zs = m.points[m.tets[island]][..., 2]
    assert zs.min() < 0.5 < zs.max()  # material on both sides of the slice
    # the island's void points in the neighbour slices are the circumcentres of a regular
    # 12-gon's triangles: equal up to rounding, once astride a grid cell border (two
    # points 1e-16 apart made slivers whose angle sums failed P5)
    from slicefem.meshing.verify import verify

    rep = verify(m, st, expected_components=2, expected_genus=(0, 0))
    assert rep.passed, rep.summary()


def test_void_points_thinned_across_cell_borders():
    from slicefem.meshing._slice import _thinned

    q = np.array([[2.0, 1.4e-17], [1.9999999999999998, 9.7e-17], [2.0, 0.3], [1.99, 0.3]])
    got = _thinned(q, 0.5)            # cells of 0.25: x = 2.0 is a cell border
    # the near-equal pair is one point; points 0.01 apart in two cells both stay
    assert got.tolist() == [[2.0, 1.4e-17], [2.0, 0.3], [1.99, 0.3]]


def test_report_and_verification():
    st = ContourStack.from_arrays([0, 0.5, 1.0], [[circle(1, 24)], [circle(0.8, 20, 0.2)],
                                                   [circle(0.5, 16)]])
    r = reconstruct(st)
    assert r.verification is not None and r.verification.passed
    rep = r.report
    assert rep["tets"] == r.mesh.n_tets and rep["points"] == r.mesh.n_points
    assert set(rep["times"]) >= {"slices", "delaunay", "classify", "subdivide", "verify"}
    assert len(rep["per_slab"]) == 2
    assert rep["volumes"]["solid"] == pytest.approx(r.mesh.volume, rel=1e-12)
    assert set(np.unique(r.mesh.cell_data["slab"])) == {0, 1}
    assert set(np.unique(r.mesh.cell_data["layer"])) == {0, 1}


def test_verification_failure_raises(monkeypatch):
    from slicefem._errors import VerificationError
    import importlib

    vmod = importlib.import_module("slicefem.meshing.verify")

    st = ContourStack.from_arrays([0, 1.0], [[circle(1, 16)], [circle(1, 16)]])
    wrong = ContourStack.from_arrays([0, 1.0], [[circle(2, 16)], [circle(2, 16)]])
    real = vmod.verify
    monkeypatch.setattr(vmod, "verify", lambda mesh, stack: real(mesh, wrong))
    with pytest.raises(VerificationError, match="exact sections|P3"):
        reconstruct(st)


def test_tolerance_resamples_within_bound():
    z = np.linspace(0, 1, 4)
    st = ContourStack.from_arrays(z, [[circle(1.0, 400)] for _ in z])
    ref, res = resampled(st, 0.01)
    r = check(st, tolerance=0.01, reference=ref)  # exact w.r.t. the resampled contours
    tol = r.report["tolerance"]
    assert tol["deviation"] == res["deviation"]
    assert 0 < tol["deviation"] <= 0.01
    assert tol["resampled_points"] < st.n_points / 3


def test_rejects_a_single_slice():
    from slicefem._errors import InputError

    with pytest.raises(InputError):
        reconstruct(ContourStack.from_arrays([0.0], [[circle()]]), verify=False)


@pytest.mark.slow
def test_tooth_phantom_three_labels():
    phantoms = pytest.importorskip("slicefem.phantoms")
    st = phantoms.get("tooth").stack()
    r = reconstruct(st)  # verify=True: P1-P12 must pass
    assert r.verification.passed
    m = r.mesh
    assert set(np.unique(m.region)) == {1, 2, 3}
    got = section_areas(m, st)
    np.testing.assert_allclose(got, st.areas(), rtol=1e-12, atol=1e-12 * st.areas().max())
    # each label's volume within the trapezoid band of its own areas
    a = st.areas()
    h = np.diff(st.z)
    for i, lab in enumerate(st.labels):
        band = float((h * 0.5 * (a[1:, i] + a[:-1, i])).sum())
        assert 0.8 * band <= r.report["volumes"][lab] <= 1.2 * band


def test_workers_do_not_change_the_result():
    st = ContourStack.from_arrays([0, 0.5, 1.0, 1.5], [[circle(1, 24)], [circle(0.8, 20, 0.2)],
                                                        [circle(0.5, 16)], [circle(0.4, 16)]])
    a = reconstruct(st, verify=False).mesh
    b = reconstruct(st, verify=False, workers=2).mesh
    assert np.array_equal(a.tets, b.tets) and np.array_equal(a.points, b.points)


def test_graded_interior_points_follow_the_contours_not_the_area():
    """Interior Steiner points are graded: their number grows like the contour points
    (a fine band along the contours, coarser grids inside), not like the area over the
    spacing squared; they keep half a spacing from the contours and from each other
    (up to the jitter and the sampled contour distance), and the mesh stays
    slice-exact."""
    from scipy.spatial import cKDTree

    from slicefem.meshing._slice import _frame, _grid_points

    s = 0.02
    c = circle(1.0, 314)                       # contour edge ~ s
    st = ContourStack.from_arrays([0.0, s, 2 * s], [[c], [circle(1.0, 314, phase=0.01)], [c]])
    for k, sl in enumerate(st.slices):
        g = _grid_points(sl, _frame(st, k, s), s, k)
        r = np.hypot(g[:, 0], g[:, 1])
        inside = r < 1.0
        n_area = np.pi / (np.sqrt(3) / 2 * s**2)   # a uniform hex grid at spacing s
        assert inside.sum() < 0.3 * n_area, (k, inside.sum(), n_area)
        # the band along the contour (0.5 s to 2 s inside it) keeps the full spacing s
        d_c = np.abs(r - 1.0)
        band = 2 * np.pi * 1.5 * s / (np.sqrt(3) / 2 * s**2)
        assert 0.8 * band < np.sum(inside & (d_c < 2 * s)) < 1.2 * band
        assert d_c.min() > 0.45 * s
        pair, _ = cKDTree(g).query(g, k=2)
        assert pair[:, 1].min() > 0.45 * s
    check(st, euler=2, components=1)


def test_contour_edges_split_in_a_middle_slice():
    """``mirror_slivers`` (a crop of the 100k-point tooth): the Steiner points against its
    kept sliver T22s make contour edges of the middle slice go missing, so they are split
    and both slabs at that slice rebuilt. The slabs' ids of a slice count its points
    before the split until they are rebuilt: the check of the next slice must not mix
    them (it used to see two disagreeing triangulations and withdraw the Steiner points,
    leaving flat tets and non-manifold edges)."""
    from slicefem.cases import CASES
    from slicefem.meshing._slice import slice_point_sets
    from slicefem.meshing.verify import verify

    st = CASES["mirror_slivers"].stack()
    dbg = {}
    r = check(st, euler=2, components=1, _debug=dbg)
    rep = verify(r.mesh, st, expected_components=1, expected_genus=0)
    assert rep.passed, rep.summary()
    assert "sliver_steiner_points" not in r.report
    assert r.report["conform_rounds"] >= 1
    before = slice_point_sets(st)[1]
    assert len(dbg["S"][1].edges) > len(before.edges)      # split in the middle slice
    assert len(dbg["S"][1].xy) > len(before.xy)


def test_cut_vertices_number_the_distinct_cross_edges_of_the_kept_tets_in_order():
    """Each kept tet's cross edges are exactly its (lower vertex, upper vertex) pairs, 3,
    4 or 3 of them for 3, 2 or 1 lower vertices, then -1 padding, in the order of
    :func:`pieces`' templates; every distinct edge gets one id, ``first`` on in the
    order of the edges (lower id, then upper id), and rows not kept get none. Lower ids
    offset (the n-layer case) and a lower vertex with many cross edges (a sorted bucket,
    not an insertion sort) included."""
    from slicefem.meshing._subdivide import cut_vertices

    rng = np.random.default_rng(3)
    lo, nA, nB = 1000, 50, 60
    kind = rng.integers(1, 4, 400)
    v = np.array([np.r_[np.sort(rng.choice(nA, c, replace=False)) + lo,
                        np.sort(rng.choice(nB, 4 - c, replace=False))] for c in kind])
    kind[:40] = 1                   # vertex 7 below: many cross edges
    v[:40] = np.c_[np.full(40, lo + 7), np.sort(rng.choice(nB, (40, 3)), axis=1)]
    keep = rng.random(400) < 0.7
    cut, edges = cut_vertices(kind, v, keep, (lo, lo + nA), 5000)
    assert cut.shape == (400, 4)
    want = sorted({(int(a), int(b)) for t in np.flatnonzero(keep)
                   for a in v[t, :kind[t]] for b in v[t, kind[t]:]})
    assert [tuple(e) for e in edges.tolist()] == want
    slots = {3: [(0, 3), (1, 3), (2, 3)], 2: [(0, 2), (0, 3), (1, 2), (1, 3)],
             1: [(0, 1), (0, 2), (0, 3)]}
    for t in range(400):
        if not keep[t]:
            assert np.all(cut[t] == -1)
            continue
        e = [(int(v[t, a]), int(v[t, b])) for a, b in slots[int(kind[t])]]
        assert cut[t, :len(e)].tolist() == [5000 + want.index(x) for x in e]
        assert np.all(cut[t, len(e):] == -1)


def test_contour_distance_equals_distance_to_all_edges():
    """The sliver Steiner points keep clear of the contours by the distance to the nearest
    contour edge (an R-tree): bit for bit what GEOS gives against all the edges at once,
    for points near edges, on edges, at vertices and far away, and NaN without edges."""
    import importlib

    import shapely

    from slicefem.meshing._slice import SlicePoints

    rc = importlib.import_module("slicefem.meshing.reconstruct")
    rng = np.random.default_rng(3)
    loops = [circle(0.75, 4000), circle(0.2, 37, 0.1, -0.05, 0.3), square(2.0, 0.4, 50)]
    xy = np.concatenate(loops)
    start = np.cumsum([0] + [len(lp) for lp in loops])
    edges = np.concatenate([np.c_[np.arange(a, b), np.r_[np.arange(a + 1, b), a]]
                            for a, b in zip(start[:-1], start[1:])])
    sp = SlicePoints(xy, edges, np.zeros(len(edges), np.int64), np.zeros((0, 3), np.int64),
                     np.zeros(0, np.int64))
    near = xy[rng.integers(0, len(xy), 3000)] * (1 + rng.normal(0, 1e-3, (3000, 1)))
    on = 0.5 * (xy[edges[:500, 0]] + xy[edges[:500, 1]])
    q = np.r_[near, on, xy[:200], rng.uniform(-3, 3, (2000, 2))]
    want = shapely.distance(shapely.points(q), shapely.MultiLineString(list(xy[edges])))
    got = rc._contour_distance(sp, q)
    assert np.array_equal(got, want)
    assert (got[3000:3500] < 1e-15).all() and (got[3500:3700] == 0).all()
    none = SlicePoints(xy, edges[:0], np.zeros(0, np.int64), sp.tri, sp.tri_fill)
    assert np.isnan(rc._contour_distance(none, q[:5])).all()


def test_sliver_test_takes_rounding_slivers_not_thin_t22s():
    """A T22 is a sliver (peeled, or broken by Steiner points) when its two in-plane
    edges are parallel up to the rounding of their coordinates, not merely when it is
    thin against the slab height: edges 1e-3 of the height at an angle of 1e-3 (fine
    contours) are a well-shaped sign, while exactly parallel edges rounded at 10^6 are not."""
    import importlib

    rc = importlib.import_module("slicefem.meshing.reconstruct")
    d = 2 * np.pi / 4000
    # a chord over two edges of a 4000-gon of radius 0.75 (z = 0) and an edge of the
    # 4000-gon of radius 0.25 (z = 1): half an edge's angle between them
    a = 0.75 * np.c_[np.cos([0.0, 2 * d]), np.sin([0.0, 2 * d])]
    b = 0.25 * np.c_[np.cos([d, 2 * d]), np.sin([d, 2 * d])]
    thin = np.c_[np.r_[a, b], [0.0, 0.0, 1.0, 1.0]]
    v = np.array([[0, 1, 2, 3]])
    vol6 = abs(np.linalg.det(thin[1:] - thin[0]))
    longest = max(np.linalg.norm(thin[i] - thin[j]) for i in range(4) for j in range(i))
    assert vol6 < rc.FLAT * longest**3                # thin by the volume test alone
    assert not rc._flat(thin, v, np.array([2]))[0]
    assert rc._flat(thin, v, np.array([3]))[0]        # other kinds: the volume test
    # parallel edges of a rotated lattice far from the origin, one slab above the other
    base = np.array([1e6 + 0.1, -1e6 + 0.3])
    step = 0.1 * np.array([np.cos(0.7), np.sin(0.7)])
    up = base + np.array([0.05, 0.02])
    par = np.c_[np.r_[[base, base + step, up, up + step]], [0.0, 0.0, 0.3, 0.3]]
    ea, eb = par[1, :2] - par[0, :2], par[3, :2] - par[2, :2]
    cross = abs(ea[0] * eb[1] - ea[1] * eb[0])
    assert cross < 1e-8                                # rounding, not geometry
    assert rc._flat(par, v, np.array([2]))[0]
    assert rc._flat(par - np.r_[base, 0.0], v, np.array([2]))[0]


def test_fine_contours_need_no_sliver_steiner_points():
    """Two 4000-point circles (radii 0.75 and 0.25, one apart): the thin T22s between the
    small circle's edges and the large one's chords are no slivers, so no Steiner points
    or extra rounds (taking them for slivers took two more rounds, gave 27,199 mesh points
    instead of 20,581 and left non-positive tets)."""
    t = np.linspace(0.0, 2.0 * np.pi, 4000, endpoint=False)
    ring = np.c_[np.cos(t), np.sin(t)]
    st = ContourStack.from_arrays([0.0, 1.0], [[0.75 * ring], [0.25 * ring]])
    dbg = {}
    r = check(st, euler=2, components=1, _debug=dbg)
    assert r.report["conform_rounds"] == 0
    from slicefem.meshing._slice import slice_point_sets

    assert [len(s.xy) for s in dbg["S"]] == [len(s.xy) for s in slice_point_sets(st)]
