"""Tet quality measures: analytic values, invariances, agreement with VTK's Verdict."""

from __future__ import annotations

import json

import numpy as np
import pytest

from slicefem.mesh import TetMesh
from slicefem.meshing.quality import (MEASURES, quality_summary, tet_quality,
                                      tet_quality_arrays, write_quality_histogram)

REGULAR = np.array([[1, 1, 1], [-1, 1, -1], [1, -1, -1], [-1, -1, 1]], float)
CORNER = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)


def one(p):
    return {k: float(v[0]) for k, v in tet_quality_arrays(p, np.array([[0, 1, 2, 3]])).items()}


def test_regular_tet_is_one_everywhere():
    q = one(REGULAR)
    assert q["radius_ratio"] == pytest.approx(1.0, abs=1e-12)
    assert q["min_dihedral"] == pytest.approx(np.degrees(np.arccos(1 / 3)), abs=1e-9)  # 70.5288
    assert q["max_dihedral"] == pytest.approx(70.528779, abs=1e-5)
    for k in ("edge_ratio", "scaled_jacobian", "aspect"):
        assert q[k] == pytest.approx(1.0, abs=1e-12), k
    assert q["volume"] == pytest.approx(8 / 3)


def test_corner_tet_analytic():
    q = one(CORNER)
    assert q["min_dihedral"] == pytest.approx(np.degrees(np.arccos(1 / np.sqrt(3))))
    assert q["max_dihedral"] == pytest.approx(90.0)
    assert q["radius_ratio"] == pytest.approx(2 / (np.sqrt(3) + 1))
    assert q["edge_ratio"] == pytest.approx(np.sqrt(2))
    assert q["scaled_jacobian"] == pytest.approx(np.sqrt(2) / 2)


@pytest.mark.parametrize("h", [1e-1, 1e-3, 1e-6])
def test_sliver_goes_to_zero(h):
    sliver = np.array([[1, 0, h], [-1, 0, h], [0, 1, -h], [0, -1, -h]], float)
    q = one(sliver)
    # Two opposite edges, 2h apart: the dihedral at each is 180 - O(h), the others O(h).
    assert q["min_dihedral"] < 3 * np.degrees(2 * h) and q["max_dihedral"] > 180 - 3 * np.degrees(2 * h)
    assert q["radius_ratio"] < 5 * h
    assert abs(q["scaled_jacobian"]) < 5 * h
    assert q["edge_ratio"] < 1.5  # good edges, bad shape: why edge ratio alone misleads


def test_needle_and_cap():
    needle = np.array([[0, 0, 0], [1e-3, 0, 0], [0, 1e-3, 0], [0, 0, 1]], float)
    assert one(needle)["edge_ratio"] > 500
    assert one(needle)["radius_ratio"] < 0.01
    cap = np.array([[1, 0, 0], [-0.5, 0.8, 0], [-0.5, -0.8, 0], [0, 0, 1e-3]], float)
    assert one(cap)["max_dihedral"] > 179


def test_invariant_to_rigid_motion_scale_and_vertex_order(rng):
    p = rng.normal(size=(4, 3))
    if np.linalg.det(p[1:] - p[0]) < 0:
        p = p[[0, 2, 1, 3]]
    rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(rot) < 0:
        rot[:, 0] *= -1
    q0 = one(p)
    q1 = one(3.7 * p @ rot.T + [5, -2, 1])
    q2 = one(p[[1, 0, 3, 2]])  # an even permutation keeps the orientation
    for k in MEASURES:
        scale = 3.7 ** 3 if k == "volume" else 1.0
        assert q1[k] == pytest.approx(scale * q0[k], rel=1e-9), k
        assert q2[k] == pytest.approx(q0[k], rel=1e-9), k


def test_inverted_tet_negative_volume_and_jacobian():
    q = one(CORNER[[0, 2, 1, 3]])
    assert q["volume"] < 0 and q["scaled_jacobian"] < 0
    assert q["min_dihedral"] == pytest.approx(one(CORNER)["min_dihedral"])


def test_degenerate_tet_is_worst_not_nan():
    q = one(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float))
    assert q["volume"] == 0 and q["radius_ratio"] == 0 and q["scaled_jacobian"] == 0
    assert q["min_dihedral"] == 0 and q["max_dihedral"] == 180
    assert not any(np.isnan(v) for v in q.values())


def test_agrees_with_vtk_verdict(rng):
    pv = pytest.importorskip("pyvista")
    p = rng.normal(size=(200, 4, 3))
    det = np.linalg.det(p[:, 1:] - p[:, :1])
    p[det < 0] = p[det < 0][:, [0, 2, 1, 3]]
    pts = p.reshape(-1, 3)
    tets = np.arange(len(pts)).reshape(-1, 4)
    q = tet_quality_arrays(pts, tets)
    g = pv.UnstructuredGrid({pv.CellType.TETRA: tets}, pts)

    def verdict(name):
        return np.asarray(g.cell_quality(name).cell_data[name])

    np.testing.assert_allclose(q["scaled_jacobian"], verdict("scaled_jacobian"), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(1 / q["radius_ratio"], verdict("radius_ratio"), rtol=1e-6)
    np.testing.assert_allclose(q["aspect"], verdict("aspect_ratio"), rtol=1e-6)
    np.testing.assert_allclose(q["volume"], verdict("volume"), rtol=1e-9)


def test_summary_and_histogram(tmp_path, rng):
    m = TetMesh(np.r_[REGULAR, CORNER], [[0, 1, 2, 3], [4, 5, 6, 7]])
    s = quality_summary(m)
    json.dumps(s)
    assert s["n_tets"]["count"] == 2
    assert s["radius_ratio"]["max"] == pytest.approx(1.0)
    assert s["radius_ratio"]["min"] == pytest.approx(2 / (np.sqrt(3) + 1))
    assert s["radius_ratio"]["min"] <= s["radius_ratio"]["p1"] <= s["radius_ratio"]["median"]
    out = write_quality_histogram({"a": m, "b": tet_quality(m)}, tmp_path / "h.png", title="t")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["h.png"]


def _dihedrals_by_projection(P):
    """Independent: the angle between the two other vertices seen along each edge."""
    out = []
    for i, j in [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]:
        k, l = [x for x in range(4) if x not in (i, j)]
        e = (P[j] - P[i]) / np.linalg.norm(P[j] - P[i])
        u = P[k] - P[i] - (P[k] - P[i]) @ e * e
        v = P[l] - P[i] - (P[l] - P[i]) @ e * e
        out.append(np.degrees(np.arccos(u @ v / np.linalg.norm(u) / np.linalg.norm(v))))
    return min(out), max(out)


def test_dihedrals_agree_with_projection(rng):
    p = rng.normal(size=(50, 4, 3))
    q = tet_quality_arrays(p.reshape(-1, 3), np.arange(200).reshape(-1, 4))
    ref = np.array([_dihedrals_by_projection(x) for x in p])
    np.testing.assert_allclose(q["min_dihedral"], ref[:, 0], rtol=1e-9)
    np.testing.assert_allclose(q["max_dihedral"], ref[:, 1], rtol=1e-9)


def test_min_dihedral_arrays_agrees_with_tet_quality_arrays():
    from slicefem.meshing.quality import min_dihedral_arrays, tet_quality_arrays

    rng = np.random.default_rng(3)
    pts = rng.random((60, 3))
    tets = np.array([rng.choice(60, 4, replace=False) for _ in range(500)])
    tets[:3, 1] = tets[:3, 0]  # degenerate: a repeated vertex
    pts[tets[3, 3]] = pts[tets[3, :3]].mean(axis=0)  # flat: the 4th vertex in the face
    d, v = min_dihedral_arrays(pts, tets)
    q = tet_quality_arrays(pts, tets)
    np.testing.assert_allclose(v, q["volume"], atol=1e-15)
    np.testing.assert_allclose(d, q["min_dihedral"], atol=1e-6)  # both orientations
    assert (d[:3] == 0).all() and d[3] < 1e-6
    reg = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
    assert min_dihedral_arrays(reg, np.array([[0, 1, 2, 3]]))[0][0] == pytest.approx(70.528779, abs=1e-6)
