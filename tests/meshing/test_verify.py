"""verify() on hand-made meshes: exact prism stacks pass, each broken mesh fails the right
property at the right place, and a TetGen mesh (tets straddling the slices) is measured."""

from __future__ import annotations

import json

import numpy as np
import pytest
import triangle

from slicefem._errors import VerificationError
from slicefem.contours import ContourStack
from slicefem.mesh import TetMesh
from slicefem.meshing.verify import mesh_fingerprint, slice_sections, verify


def circle(r=1.0, n=48, cx=0.0, cy=0.0, phase=0.0):
    t = phase + np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.c_[cx + r * np.cos(t), cy + r * np.sin(t)]


def _loops_pslg(loops):
    v = np.concatenate(loops)
    segs, off = [], 0
    for lp in loops:
        k = len(lp)
        segs.append(off + np.c_[np.arange(k), (np.arange(k) + 1) % k])
        off += k
    return v, np.concatenate(segs)


def triangulate(loops, holes=(), regions=None, opts="pq30a0.02"):
    """Triangle on the loops; returns (vertices, triangles, attribute per triangle)."""
    v, s = _loops_pslg(loops)
    d = {"vertices": v, "segments": s}
    if len(holes):
        d["holes"] = np.asarray(holes, float)
    if regions is not None:
        d["regions"] = np.asarray(regions, float)
        opts += "A"
    t = triangle.triangulate(d, opts)
    attr = (t["triangle_attributes"].ravel().astype(int) if "triangle_attributes" in t
            else np.ones(len(t["triangles"]), int))
    return t["vertices"], t["triangles"], attr


def prisms(tri_sets, nv):
    """Tets of prisms between layers: tri_sets[k] = (tri (q, 3), region (q,)) of slab k.

    Vertex ``i`` of layer ``k`` is point ``k * nv + i``; each prism is cut into 3 tets with
    diagonals from the smaller vertex id, so neighbouring prisms agree.
    """
    tets, reg = [], []
    for k, (tri, r) in enumerate(tri_sets):
        s = np.sort(tri, axis=1)
        a, b, c = (s[:, j] + k * nv for j in range(3))
        A, B, C = a + nv, b + nv, c + nv
        tets += [np.c_[a, b, c, A], np.c_[b, c, A, B], np.c_[c, A, B, C]]
        reg += [r, r, r]
    return np.concatenate(tets), np.concatenate(reg)


def oriented(points, tets):
    p = points[tets]
    vol = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))
    tets = tets.copy()
    tets[vol < 0] = tets[vol < 0][:, [1, 0, 2, 3]]
    return tets


def extrusion(v, tri_sets, zs, region_names=None):
    """TetMesh of prisms over the 2D vertices ``v`` between consecutive heights ``zs``."""
    nv = len(v)
    pts = np.concatenate([np.c_[v, np.full(nv, z)] for z in zs])
    tets, reg = prisms(tri_sets, nv)
    used = np.unique(tets)
    remap = np.full(len(pts), -1)
    remap[used] = np.arange(len(used))
    return TetMesh(pts[used], remap[oriented(pts, tets)], reg, region_names or {})


@pytest.fixture(scope="module")
def cylinder():
    c = circle()
    v, t, _ = triangulate([c])
    zs = np.linspace(0.0, 1.0, 5)
    mesh = extrusion(v, [(t, np.ones(len(t), int))] * (len(zs) - 1), zs)
    stack = ContourStack.from_arrays(zs, [[c]] * len(zs))
    return mesh, stack


def test_prism_cylinder_passes_everything(cylinder):
    mesh, stack = cylinder
    rep = verify(mesh, stack, expected_components=1, expected_genus=0)
    assert rep.passed, rep.summary()
    assert list(rep.properties) == [f"P{i}" for i in range(1, 13)]
    # exact sections: areas equal to the input polygon areas to rounding
    p3 = rep["P3"].figures
    assert p3["max_area_rel_error"] < 1e-13
    assert p3["max_symdiff_rel"] < 1e-13
    assert len(p3["per_slice"]) == stack.n_slices
    # P7 compares the two volume formulas; P10 the trapezoid rule (exact for a prism)
    assert rep["P7"].figures["volume_tets"] == pytest.approx(mesh.volume, rel=1e-12)
    assert rep["P10"].figures["relative_difference"] == pytest.approx(0.0, abs=1e-12)
    # the report is JSON-able and summarises on one screen
    json.dumps(rep.to_dict())
    text = rep.summary()
    assert "PASSED" in text and len(text.splitlines()) < 25
    rep.raise_if_failed()


def test_fingerprint_ignores_numbering_but_not_geometry(cylinder, rng):
    mesh, stack = cylinder
    perm = rng.permutation(mesh.n_points)
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    tperm = rng.permutation(mesh.n_tets)
    shuffled = TetMesh(mesh.points[perm], inv[mesh.tets][tperm], mesh.region[tperm])
    assert mesh_fingerprint(shuffled) == mesh_fingerprint(mesh)
    assert verify(shuffled, stack).fingerprint == verify(mesh, stack).fingerprint
    moved = mesh.points.copy()
    moved[0, 0] += 1e-12
    assert mesh_fingerprint(TetMesh(moved, mesh.tets, mesh.region)) != mesh_fingerprint(mesh)


def test_far_from_origin_still_exact(cylinder):
    mesh, stack = cylinder
    off = np.array([1e6, -1e6, 0.0])
    far = TetMesh(mesh.points + off, mesh.tets, mesh.region)
    c = circle()
    fstack = ContourStack.from_arrays(stack.z, [[c + off[:2]]] * stack.n_slices)
    rep = verify(far, fstack, expected_components=1, expected_genus=0)
    assert rep.passed, rep.summary()


def test_inverted_tet_fails_p1_with_its_location(cylinder):
    mesh, stack = cylinder
    tets = mesh.tets.copy()
    tets[7] = tets[7][[1, 0, 2, 3]]
    rep = verify(TetMesh(mesh.points, tets, mesh.region), stack)
    assert not rep["P1"].passed
    assert rep["P1"].figures["n_non_positive"] == 1
    centroid = mesh.points[mesh.tets[7]].mean(axis=0)
    np.testing.assert_allclose(rep["P1"].where[0], centroid, atol=1e-12)
    # an inverted tet lies on the same side as its face neighbours
    assert not rep["P2"].passed and rep["P2"].figures["n_same_side_neighbours"] >= 1
    with pytest.raises(VerificationError, match=r"P1 valid tets failed.*at \(") as err:
        rep.raise_if_failed()
    assert err.value.report is rep


def test_flat_tet_sign_is_exact():
    # Four coplanar points far from the origin: the float determinant is noise; exact says 0.
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1]], float) * 0.1 + 1e6
    p[3] = p[1] + p[2] - p[0]  # exactly representable parallelogram corner
    mesh = TetMesh(p, [[0, 1, 2, 3], [0, 1, 2, 4]])
    stack = ContourStack.from_arrays([1e6, 1e6 + 0.1], [[p[[0, 1, 3, 2], :2]]] * 2)
    rep = verify(mesh, stack)
    assert rep["P1"].figures["n_non_positive"] == 1


def _cube_tets(origin):
    """The 6 Kuhn tets of a unit cube at ``origin`` (8 points, conforming split)."""
    corners = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], float)
    paths = [(1, 2, 4), (1, 4, 2), (2, 1, 4), (2, 4, 1), (4, 1, 2), (4, 2, 1)]
    tets = [[0, a, a + b, 7] for a, b, _ in paths]
    return corners + origin, np.array(tets)


def test_cubes_sharing_an_edge_fail_p5_p6_p9():
    pa, ta = _cube_tets(np.zeros(3))
    pb, tb = _cube_tets(np.array([1.0, 0.0, 1.0]))
    pts = np.concatenate([pa, pb])
    tets = np.concatenate([ta, tb + 8])
    # weld the shared edge x=1, z=1 (points (1,0,1) and (1,1,1))
    _, idx, inv = np.unique(pts, axis=0, return_index=True, return_inverse=True)
    pts_u = pts[np.sort(idx)]
    remap = np.searchsorted(np.sort(idx), idx[inv.ravel()])
    tets = oriented(pts_u, remap[tets])
    mesh = TetMesh(pts_u, tets)
    sq = np.array([[0, 0], [2, 0], [2, 1], [0, 1]], float)
    stack = ContourStack.from_arrays([0.0, 1.0, 2.0], [[sq]] * 3)
    rep = verify(mesh, stack, expected_components=2)
    assert rep["P1"].passed and rep["P2"].passed
    # the volume identity holds, but the directed edges at the shared edge repeat
    assert rep["P7"].figures["relative_difference"] < 1e-12
    assert rep["P7"].figures["n_repeated_directed_edges"] == 2
    assert not rep["P5"].passed and rep["P5"].figures["n_non_manifold_edges"] == 1
    np.testing.assert_allclose(rep["P5"].where[0], [1.0, 0.5, 1.0], atol=1e-12)
    assert not rep["P6"].passed and rep["P6"].figures["n_non_manifold_vertices"] == 2
    assert not rep["P9"].passed and rep["P9"].figures["n_shared_vertices"] == 2
    assert rep["P8"].passed and rep["P8"].figures["n_components"] == 2
    assert rep["P11"].passed  # each cube lies in one slab


def test_tets_touching_at_a_vertex_fail_p6_and_p9():
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1],
                  [-1, 0, 0], [0, -1, 0], [0, 0, -1]], float)
    tets = oriented(p, np.array([[0, 1, 2, 3], [0, 4, 5, 6]]))
    tri = np.array([[0, 0], [1, 0], [0, 1]], float)
    stack = ContourStack.from_arrays([-1.0, 0.0, 1.0], [[-tri], [tri * 0.5], [tri]])
    rep = verify(TetMesh(p, tets), stack)
    assert rep["P5"].passed
    assert not rep["P6"].passed
    np.testing.assert_allclose(rep["P6"].where[0], [0, 0, 0])
    assert not rep["P9"].passed


def test_section_missing_area_fails_p3_and_p4_at_that_slice(cylinder):
    mesh, stack = cylinder
    zs = stack.z
    loops = [[circle()] for _ in zs]
    loops[2] = [circle(1.05)]   # the input is larger at z[2] than the mesh
    big = ContourStack.from_arrays(zs, loops)
    rep = verify(mesh, big)
    assert not rep["P3"].passed
    bad = [d for d in rep["P3"].figures["per_slice"] if d["area_rel_error"] > 1e-9]
    assert [d["slice"] for d in bad] == [2]
    expected = 1 - (1 / 1.05) ** 2
    assert bad[0]["area_rel_error"] == pytest.approx(expected, rel=1e-9)
    assert rep["P3"].where[0][2] == zs[2]
    assert not rep["P4"].passed
    assert rep["P4"].figures["max_hausdorff"] == pytest.approx(0.05, rel=1e-6)
    assert rep["P1"].passed and rep["P5"].passed and rep["P11"].passed


def test_removed_tets_open_a_hole_in_a_section(cylinder):
    mesh, stack = cylinder
    # drop the tets of both slabs touching one interior vertex of the middle slice
    zmid = stack.z[2]
    on = np.flatnonzero(np.isclose(mesh.points[:, 2], zmid))
    xy = mesh.points[on, :2]
    v = on[np.argmin(np.hypot(*xy.T))]
    keep = ~(mesh.tets == v).any(axis=1)
    rep = verify(mesh.selected(keep), stack)
    assert not rep["P3"].passed
    assert not rep["P8"].passed or rep["P8"].figures["total_genus"] == 0
    worst = max(rep["P3"].figures["per_slice"], key=lambda d: d["area_rel_error"])
    assert worst["slice"] == 2


def test_annulus_genus_one():
    outer, inner = circle(1.0), circle(0.5, 32)[::-1]
    v, t, _ = triangulate([outer, inner], holes=[[0.0, 0.0]])
    zs = np.linspace(0, 1, 4)
    mesh = extrusion(v, [(t, np.ones(len(t), int))] * 3, zs)
    stack = ContourStack.from_arrays(zs, [[outer, inner]] * 4)
    assert verify(mesh, stack, expected_components=1, expected_genus=1).passed
    rep = verify(mesh, stack, expected_genus=0)
    assert not rep["P8"].passed and rep["P8"].figures["genus_per_component"] == [1]


def _two_materials():
    outer, inner = circle(1.0, 48), circle(0.5, 32)
    v, t, attr = triangulate([outer, inner], regions=[[0.0, 0.0, 1, 0], [0.75, 0.0, 2, 0]])
    zs = np.linspace(0, 1, 4)
    mesh = extrusion(v, [(t, attr)] * 3, zs, {1: "core", 2: "shell"})
    stack = ContourStack.from_arrays(zs, [[outer, inner]] * 4, [["shell", "core"]] * 4,
                                     label_order=["core", "shell"])
    return mesh, stack


def test_two_materials_share_their_interface():
    mesh, stack = _two_materials()
    rep = verify(mesh, stack, expected_components=1, expected_genus=0)
    assert rep.passed, rep.summary()
    per = rep["P3"].figures["per_slice"]
    assert {d["region"] for d in per} == {1, 2}
    assert rep["P5"].figures["per_region_non_manifold_edges"] == 0
    vols = rep["P10"].figures["per_label"]
    assert vols["core"]["mesh"] == pytest.approx(vols["core"]["trapezoid"], rel=1e-12)


def test_overlapping_materials_fail_p12():
    mesh, stack = _two_materials()
    core = mesh.region == 1
    # the core tets once more, claimed by the shell as well
    tets = np.concatenate([mesh.tets, mesh.tets[core]])
    reg = np.r_[mesh.region, np.full(core.sum(), 2)]
    rep = verify(TetMesh(mesh.points, tets, reg, mesh.region_names), stack)
    assert not rep["P12"].passed and rep["P12"].figures["n_overlaps"] >= 1
    assert not rep["P2"].passed and not rep["P1"].passed   # faces in 4 tets, duplicate tets


def test_swapped_materials_fail_p3():
    mesh, stack = _two_materials()
    rep = verify(TetMesh(mesh.points, mesh.tets, 3 - mesh.region, {1: "a", 2: "b"}), stack)
    assert not rep["P3"].passed
    assert rep["P12"].passed


def test_terrace_is_reported_and_a_branch_end_cap_is_not():
    big, small = circle(1.0, 48), circle(0.5, 32)
    v, t, attr = triangulate([big, small], regions=[[0.0, 0.0, 1, 0], [0.75, 0.0, 2, 0]])
    zs = np.array([0.0, 1.0, 2.0])
    inner = attr == 1
    # slab 0: whole disc; slab 1: only the small disc -> the annulus at z=1 is a terrace
    mesh = extrusion(v, [(t, np.ones(len(t), int)), (t[inner], np.ones(inner.sum(), int))], zs)
    stack = ContourStack.from_arrays(zs, [[big], [big], [small]])
    rep = verify(mesh, stack)
    assert rep["P3"].passed
    assert not rep["P4"].passed
    f = rep["P4"].figures
    assert f["terrace_area"] == pytest.approx(ContourStack.from_arrays(
        [0, 1], [[big, small]] * 2).areas()[0, 0], rel=1e-12)
    assert 0.5 < np.hypot(*rep["P4"].where[0][:2]) < 1.0 and rep["P4"].where[0][2] == 1.0
    assert verify(mesh, stack, allow_terraces=True)["P4"].passed


def test_branch_end_cap_and_two_towers():
    a, b = circle(0.4, 24, cx=-1.0), circle(0.4, 24, cx=1.0)
    v, t, attr = triangulate([a, b], regions=[[-1.0, 0, 1, 0], [1.0, 0, 2, 0]])
    zs = np.array([0.0, 1.0, 2.0])
    one = np.ones(len(t), int)
    # tower a spans both slabs, tower b only the first: its top at z=1 is a cap
    mesh = extrusion(v, [(t, one), (t[attr == 1], one[attr == 1])], zs)
    stack = ContourStack.from_arrays(zs, [[a, b], [a, b], [a]])
    rep = verify(mesh, stack, expected_components=2, expected_genus=[0, 0])
    assert rep.passed, rep.summary()
    assert rep["P4"].figures["n_terrace_faces"] == 0


def test_tetgen_cylinder_straddles_and_is_measured():
    tetgen = pytest.importorskip("tetgen")
    n, H = 32, 1.0
    ring = circle(1.0, n)
    pts = np.r_[np.c_[ring, np.zeros(n)], np.c_[ring, np.full(n, H)], [[0, 0, 0], [0, 0, H]]]
    i = np.arange(n)
    j = (i + 1) % n
    faces = np.r_[np.c_[i, j, n + j], np.c_[i, n + j, n + i],            # sides
                  np.c_[j, i, np.full(n, 2 * n)], np.c_[n + i, n + j, np.full(n, 2 * n + 1)]]
    tg = tetgen.TetGen(pts, faces.astype(np.int32))
    nodes, elems = tg.tetrahedralize(quality=True, minratio=1.5, maxvolume=0.002)[:2]
    mesh = TetMesh(nodes, oriented(nodes, elems.astype(np.int64)))
    zs = np.linspace(0, H, 6)
    fine = circle(1.0, 128)                       # the "true" contours are finer
    stack = ContourStack.from_arrays(zs, [[fine]] * len(zs))
    rep = verify(mesh, stack, expected_components=1, expected_genus=0)
    for k in ("P1", "P2", "P5", "P6", "P7", "P8", "P9", "P10", "P12"):
        assert rep[k].passed, (k, rep.summary())
    assert not rep["P11"].passed and rep["P11"].figures["n_straddling"] > 0
    # sections of the 32-gon against the 128-gon: close, not exact
    area32 = 0.5 * n * np.sin(2 * np.pi / n)
    area128 = 0.5 * 128 * np.sin(2 * np.pi / 128)
    err = rep["P3"].figures["max_area_rel_error"]
    assert err == pytest.approx(1 - area32 / area128, rel=1e-6)
    assert not rep["P3"].passed
    assert verify(mesh, stack, rtol=2e-2)["P3"].passed
    # the section polygons of the straddling tets really are the 32-gon at every height
    secs = slice_sections(mesh, stack)
    for k in range(1, len(zs) - 1):
        assert secs[k][1].area == pytest.approx(area32, rel=1e-12)
    sag = 1 - np.cos(np.pi / n)
    assert rep["P4"].figures["max_hausdorff"] == pytest.approx(sag, rel=0.05)
    assert verify(mesh, stack, atol=1.1 * sag, rtol=2e-2, allow_terraces=True)["P4"].passed
    # a coarse contour tolerance does not change which points lie on the planes
    assert verify(mesh, stack, atol=0.5)["P11"].figures == rep["P11"].figures


def test_single_region_mesh_is_compared_with_the_union_of_labels():
    mesh, stack = _two_materials()
    one = TetMesh(mesh.points, mesh.tets)
    rep = verify(one, stack)
    assert rep["P3"].passed and rep["P3"].figures["compared"] == "union of labels"


def test_verify_is_reachable_as_function_and_module_attribute():
    import slicefem.meshing as meshing

    f = meshing.verify
    assert callable(f) and callable(f.verify)


def test_empty_mesh_fails_cleanly(cylinder):
    _, stack = cylinder
    rep = verify(TetMesh(np.zeros((0, 3)), np.zeros((0, 4), np.int64)), stack)
    assert not rep.passed and not rep["P1"].passed
    json.dumps(rep.to_dict())


# ----------------------------------------------------------------------------- CLI
@pytest.fixture
def cylinder_files(cylinder, tmp_path):
    from slicefem.io import write_contours, write_mesh

    mesh, stack = cylinder
    mpath, cpath = tmp_path / "cyl.vtu", tmp_path / "cyl.json"
    write_mesh(mesh, mpath)
    write_contours(stack, cpath)
    return mpath, cpath, tmp_path


def test_cli_check_passes_and_prints_the_summary(cylinder_files, capsys):
    from slicefem.cli import main

    mpath, cpath, _ = cylinder_files
    assert main(["check", str(mpath), "--contours", str(cpath), "--expect-components", "1",
                 "--expect-genus", "0"]) == 0
    out = capsys.readouterr().out
    assert "PASSED" in out and "P3 exact sections" in out and "quality" in out


def test_cli_check_json(cylinder_files, capsys):
    from slicefem.cli import main

    mpath, cpath, _ = cylinder_files
    assert main(["check", str(mpath), "--contours", str(cpath), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["passed"] is True and rep["failed"] == []
    assert rep["properties"]["P3"]["figures"]["max_area_rel_error"] < 1e-12
    assert "min_dihedral" in rep["quality"]


def test_cli_check_fails_with_exit_1(cylinder_files, capsys):
    from slicefem.cli import main
    from slicefem.io import write_contours

    mpath, cpath, tmp = cylinder_files
    assert main(["check", str(mpath), "--contours", str(cpath), "--expect-genus", "1"]) == 1
    assert "P8 topology" in capsys.readouterr().out
    zs = np.linspace(0.0, 1.0, 5)
    loops = [[circle()] for _ in zs]
    loops[3] = [circle(0.9)]
    wrong = tmp / "wrong.json"
    write_contours(ContourStack.from_arrays(zs, loops), wrong)
    assert main(["check", str(mpath), "--contours", str(wrong)]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "z=0.75" in out


def test_cli_check_without_contours_and_bad_input(cylinder_files, capsys, tmp_path):
    from slicefem.cli import main

    mpath, _, _ = cylinder_files
    assert main(["check", str(mpath)]) == 0
    assert "not checked" in capsys.readouterr().out
    assert main(["check", str(tmp_path / "missing.vtu")]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text('{"slices": [{"z": 0, "contours": [{"points": [[0, 0], [1, 1]]}]}]}')
    assert main(["check", str(mpath), "--contours", str(bad)]) == 2
    assert "error" in capsys.readouterr().err


def _tet_geometry_arrays(pts, tets):
    """Reference for the compiled kernel: orientation det, volume, dihedral and solid angles
    as whole-array numpy expressions (face normals, their angles, Girard's formula)."""
    from slicefem.meshing.verify import _EDGE_FACES, _VERTEX_EDGES

    p = pts[tets]                                             # (m, 4, 3)
    e1, e2, e3 = (p[:, i] - p[:, 0] for i in (1, 2, 3))
    det = np.einsum("ij,ij->i", e1, np.cross(e2, e3))
    # outward normals of the faces opposite vertices 0..3 (1..3 from the edges, 0 closes them)
    n1, n2, n3 = np.cross(e3, e2), np.cross(e1, e3), np.cross(e2, e1)
    nrm = np.stack([-(n1 + n2 + n3), n1, n2, n3], axis=1)     # (m, 4, 3)
    ln = np.linalg.norm(nrm, axis=2, keepdims=True)
    nrm = nrm / np.where(ln == 0, 1.0, ln)
    cos = -(nrm[:, _EDGE_FACES[:, 0]] * nrm[:, _EDGE_FACES[:, 1]]).sum(axis=2)
    dih = np.arccos(np.clip(cos, -1.0, 1.0))
    solid = dih[:, _VERTEX_EDGES].sum(axis=2) - np.pi
    return np.sign(det).astype(np.int64), det / 6.0, dih, solid


def test_compiled_geometry_kernel_matches_the_array_version(cylinder, monkeypatch):
    import sys

    from slicefem.meshing.verify import (
        _EDGE_FACES,
        TET_EDGES,
        _dihedral_stats,
        _dihedrals_nb,
        _edge_table_nb,
        _tet_geometry,
    )

    mesh, _ = cylinder
    tets = mesh.tets.copy()
    tets[3] = tets[3][[1, 0, 2, 3]]                           # one inverted tet
    region = np.where(np.arange(len(tets)) % 3 == 0, 2, 1)    # two regions, interleaved
    sign, vol, dih, solid = _tet_geometry_arrays(mesh.points, tets)
    n = mesh.n_points
    # the edges of every tet, and those with both ends candidates
    code = np.sort(tets[:, TET_EDGES], axis=2) @ np.array([n, 1])          # (m, 6)
    for cand in (np.ones(n, bool), np.arange(n) % 3 != 0):
        start, other, eid = _edge_table_nb(tets, TET_EDGES, cand, n, np.empty(0, np.int32))
        inside = cand[tets[:, TET_EDGES]].all(axis=2)
        ref_codes, ref_eid = np.unique(code[inside], return_inverse=True)
        np.testing.assert_array_equal(eid, ref_eid)                         # slot order
        a = np.repeat(np.arange(n), np.diff(start))
        np.testing.assert_array_equal(a * n + other, ref_codes)            # code order
        got = _tet_geometry(mesh.points, tets, region, (cand, eid, len(other)))
        np.testing.assert_array_equal(got[0], np.flatnonzero(sign <= 0))
        assert list(got[0]) == [3]
        np.testing.assert_allclose(got[1], vol, rtol=1e-12, atol=1e-12)
        # dihedral angles summed per edge, and per edge and region (key edge * 3 + region)
        w = dih[inside]
        rk = (ref_eid * 3 + np.broadcast_to(region[:, None], inside.shape)[inside])
        for (tot, cnt), key, nk in ((got[3][0], ref_eid, len(other)),
                                    (got[3][1], rk, 3 * len(other))):
            np.testing.assert_allclose(tot, np.bincount(key, w, nk), atol=1e-11)
            np.testing.assert_array_equal(cnt, np.bincount(key, minlength=nk))
        # solid angles summed per vertex, and per vertex and region (key vertex * 3 + region)
        for (tot, cnt), key, nk in ((got[4][0], tets, n),
                                    (got[4][1], tets * 3 + region[:, None], 3 * n)):
            np.testing.assert_allclose(tot, np.bincount(key.ravel(), solid.ravel(), nk),
                                       atol=1e-11)
            np.testing.assert_array_equal(cnt, np.bincount(key.ravel(), minlength=nk))
    # the figures from the bracket around the median are those of the array of all the
    # kernel's angles, also when the sampled bracket misses the median or is one value
    every = _dihedrals_nb(mesh.points, tets, _EDGE_FACES)
    np.testing.assert_allclose(every, dih, rtol=1e-12, atol=1e-12)
    ref = _dihedral_stats(every)
    assert got[2] == ref
    vmod = sys.modules["slicefem.meshing.verify"]
    plain = []
    monkeypatch.setattr(vmod, "_dihedrals_nb", lambda *a: plain.append(1) or every)
    for sample, band in ((1, 0.0), (len(tets), 0.0), (7, 0.3), (len(tets), 0.5)):
        monkeypatch.setattr(vmod, "_MEDIAN_SAMPLE", sample)
        monkeypatch.setattr(vmod, "_MEDIAN_BAND", band)
        assert _tet_geometry(mesh.points, tets, region)[2] == ref
    assert 0 < len(plain) < 4          # the bracket missed at least once, not always
    assert len(_tet_geometry(mesh.points, tets, np.ones(len(tets), np.int64))[4]) == 1


def test_duplicate_tet_fails_p1_and_p2_with_faces_in_three_tets(cylinder, monkeypatch):
    mesh, stack = cylinder
    # repeat an interior tet (its 4 faces shared): each of its faces is then in 3 tets
    f = np.sort(mesh.tets[:, [[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]]], axis=2)
    _, inv, cnt = np.unique(f.reshape(-1, 3), axis=0, return_inverse=True, return_counts=True)
    inner = int(np.flatnonzero((cnt[inv.reshape(-1, 4)] == 2).all(axis=1))[0])
    tets = np.r_[mesh.tets, mesh.tets[[inner]]]
    rep = verify(TetMesh(mesh.points, tets, np.r_[mesh.region, mesh.region[inner]]), stack)
    f1, f2 = rep["P1"].figures, rep["P2"].figures
    assert not rep["P1"].passed and f1["n_duplicate_tets"] == 2 and f1["n_non_positive"] == 0
    np.testing.assert_allclose(rep["P1"].where[0], mesh.points[mesh.tets[inner]].mean(axis=0),
                               atol=1e-12)
    assert not rep["P2"].passed and f2["n_faces_in_3_or_more_tets"] == 4
    assert f2["n_surface_faces"] == verify(mesh, stack)["P2"].figures["n_surface_faces"]
    # faces bucketed by ranges of their smallest vertex (as for large meshes): the same report
    import sys

    monkeypatch.setattr(sys.modules["slicefem.meshing.verify"], "FACE_CHUNK", 64)
    got = verify(TetMesh(mesh.points, tets, np.r_[mesh.region, mesh.region[inner]]), stack)
    a, b = rep.to_dict(), got.to_dict()
    for d in (a, b):
        d.pop("time_s"), d["counts"].pop("times")
    assert a == b


def test_row_codes_of_huge_point_counts_give_the_same_report(cylinder, monkeypatch):
    import sys

    vmod = sys.modules["slicefem.meshing.verify"]
    mesh, stack = cylinder
    tets = mesh.tets.copy()
    tets[7] = tets[7][[1, 0, 2, 3]]     # failing properties, so failures are compared too
    bad = TetMesh(mesh.points, tets, mesh.region)
    ref = verify(bad, stack).to_dict()
    # the path for n**3 >= 2**62: triangles coded pairwise (pairs still fit one code here)
    monkeypatch.setattr(vmod, "_CODE_LIMIT", float(mesh.n_points) ** 3)
    got = verify(bad, stack).to_dict()
    ref.pop("time_s"), got.pop("time_s")
    ref["counts"].pop("times"), got["counts"].pop("times")
    assert got == ref
    assert {"P1", "P2"} <= set(got["failed"])
    # int64 face slots (meshes with 4 n_tets >= 2**31) give the same report as int32 ones
    monkeypatch.setattr(vmod, "_slot_dtype", lambda n: np.int64)
    got = verify(bad, stack).to_dict()
    got.pop("time_s"), got["counts"].pop("times")
    assert got == ref


def test_face_keys_need_no_cube_of_the_point_count():
    from slicefem.meshing.verify import TET_FACES, _face_table_nb

    # two tets sharing a face, with vertex ids near 2**31: n**3 overflows int64, n**2 not
    # (and the counting buckets start from the smallest id: no 2**31 of them)
    big = 2**31 - 10
    tets = np.array([[big, big + 1, big + 2, big + 3], [big + 1, big, big + 2, big + 4]])
    sa, sb, same, one, oslots, opar, ostart, ocount, nf = _face_table_nb(
        tets, TET_FACES, big + 5, np.empty(0, np.int32), 1 << 25)
    assert nf == 7 and len(one) == 6 and len(ostart) == len(oslots) == 0
    assert sorted([sa[0] // 4, sb[0] // 4]) == [0, 1] and not same[0]   # opposite sides


def test_face_table_equals_a_sort_of_all_faces(rng):
    from slicefem.meshing.verify import TET_FACES, _face_table_nb

    # random tets over few points: faces in 1, 2 and 3+ tets, both orientations
    tets = np.array([rng.choice(12, 4, replace=False) for _ in range(300)])
    f = tets[:, TET_FACES].reshape(-1, 3)
    key = np.sort(f, axis=1)
    order = np.lexsort(key.T[::-1])                     # stable: slots ascending per face
    _, first, cnt = np.unique(key[order], axis=0, return_index=True, return_counts=True)
    # parity of the permutation sorting each face
    par = ((f[:, 0] > f[:, 1]).astype(int) + (f[:, 0] > f[:, 2]) + (f[:, 1] > f[:, 2])) % 2
    for chunk in (1 << 25, 50, 1):    # by ranges of the smallest vertex: the same faces
        _check_face_table(_face_table_nb(tets, TET_FACES, 12, np.empty(0, np.int64), chunk),
                          order, first, cnt, par)


def _check_face_table(got, order, first, cnt, par):
    sa, sb, same, one, oslots, opar, ostart, ocount, nf = got
    assert nf == len(cnt)
    two, many = first[cnt == 2], first[cnt >= 3]
    np.testing.assert_array_equal(one, order[first[cnt == 1]])
    np.testing.assert_array_equal(sa, order[two])
    np.testing.assert_array_equal(sb, order[two + 1])
    np.testing.assert_array_equal(same, par[order[two]] == par[order[two + 1]])
    np.testing.assert_array_equal(ocount, cnt[cnt >= 3])
    np.testing.assert_array_equal(ostart, np.cumsum(ocount) - ocount)
    ref = np.concatenate([order[s:s + c] for s, c in zip(many, ocount)])
    np.testing.assert_array_equal(oslots, ref)
    np.testing.assert_array_equal(opar, par[ref])
    assert len(one) and len(sa) and len(ostart)


def test_nearest_segment_distances_equal_geos(rng):
    import shapely

    from slicefem.meshing.verify import _dist_points_to_segments

    seg = rng.uniform(-1, 1, (300, 2, 2))
    seg[:20, 1] = seg[:20, 0]                              # degenerate segments
    seg[20:40] *= [[1e-6, 1.0]]                            # needles along y
    seg[40] = [[-50.0, 0.0], [60.0, 0.3]]                  # one long segment
    q = np.r_[rng.uniform(-1.5, 1.5, (500, 2)), rng.uniform(-80, 80, (50, 2)),
              seg[:30, 0], 0.5 * (seg[50:80, 0] + seg[50:80, 1])]
    got = _dist_points_to_segments(q, seg)
    ref = shapely.distance(shapely.points(q)[:, None], shapely.linestrings(seg)[None, :])
    np.testing.assert_allclose(got, ref.min(axis=1), rtol=1e-13, atol=1e-15)
    assert np.isinf(_dist_points_to_segments(q[:3], seg[:0])).all()


def test_union_find_components_equal_scipy(rng):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from slicefem.meshing._graph import components, roots

    n = 2000
    a, b = rng.integers(0, n, 1500), rng.integers(0, n, 1500)
    g = coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
    _, ref = connected_components(g, directed=False)
    lab = components(n, a, b)
    np.testing.assert_array_equal(lab, ref)
    assert len(components(0, a[:0], b[:0])) == 0
    # a node is a root when it is its component's smallest node
    first = np.full(lab.max() + 1, n)
    np.minimum.at(first, lab, np.arange(n))
    np.testing.assert_array_equal(roots(lab), first[lab] == np.arange(n))


@pytest.mark.parametrize("size", [1, 2, 7, 10_000, 10_001])
def test_dihedral_median_equals_numpy(rng, size):
    from slicefem.meshing.verify import _dihedral_stats

    x = rng.uniform(0.0, np.pi, size)
    x[: size // 3] = x[0]                                  # ties
    got = _dihedral_stats(x.reshape(-1, 1))
    deg = np.degrees(x)
    assert got == {"min_dihedral_deg": float(deg.min()),
                   "median_dihedral_deg": float(np.median(deg)),
                   "max_dihedral_deg": float(deg.max())}
    x[-1] = np.nan                                         # the plain path keeps NaN
    assert np.isnan(_dihedral_stats(x)["median_dihedral_deg"])


def test_fingerprint_is_the_documented_hash(cylinder):
    import hashlib

    mesh, _ = cylinder
    pts = mesh.points
    order = np.lexsort(pts.T[::-1])
    rank = np.empty(len(pts), np.int64)
    rank[order] = np.arange(len(pts))
    t = np.sort(rank[mesh.tets], axis=1).astype(np.uint64)
    hsh = mesh.region.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
    with np.errstate(over="ignore"):
        for j in range(4):
            hsh = (hsh ^ t[:, j]) * np.uint64(0xBF58476D1CE4E5B9)
            hsh ^= hsh >> np.uint64(31)
    h = hashlib.sha256(pts[order].tobytes())
    h.update(np.sort(hsh).tobytes())
    assert mesh_fingerprint(mesh) == h.hexdigest()
