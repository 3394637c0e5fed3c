"""Spec §4.6, ``reconstruct(..., smooth=True)``: cut vertices moved along their cross edges.

Checks that the smoothed mesh still verifies (P1-P12, topology), that no vertex on a slice
moved and the mesh is otherwise the same (tets, regions), that the moved vertices stay
strictly between their slices within λ ∈ [0.2, 0.8], that the volume of the y_branch
phantom comes closer to the analytic solid between its first and last slice, and that a
move that would invert a tet is refused (exact orientation).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.integrate import quad

from slicefem import phantoms
from slicefem.cases import CASES
from slicefem.meshing._smooth import LAMBDA_RANGE, move_cut_vertices
from slicefem.meshing.reconstruct import reconstruct
from slicefem.meshing.verify import verify


def _pair(stack, **expect):
    plain = reconstruct(stack, verify=False)
    smooth = reconstruct(stack, verify=False, smooth=True)
    rep = verify(smooth.mesh, stack, **expect)
    assert rep.passed, rep.summary()
    a, b = plain.mesh, smooth.mesh
    np.testing.assert_array_equal(a.tets, b.tets)
    np.testing.assert_array_equal(a.region, b.region)
    on = a.point_data["slice"] >= 0
    np.testing.assert_array_equal(a.points[on], b.points[on])      # slices untouched
    moved = np.flatnonzero((a.points != b.points).any(1))
    assert len(moved) == smooth.report["smoothing"]["moved"] > 0
    # moved vertices: cut vertices, strictly between their slices, within the λ range
    assert not on[moved].any()
    z = stack.z
    k = np.searchsorted(z, a.points[moved, 2]) - 1
    lam = (b.points[moved, 2] - z[k]) / (z[k + 1] - z[k])
    assert lam.min() >= LAMBDA_RANGE[0] - 1e-12 and lam.max() <= LAMBDA_RANGE[1] + 1e-12
    return plain, smooth


@pytest.mark.parametrize("name", ["y_split", "cavity", "merge"])
def test_smoothed_cases_verify_with_the_slices_kept(name):
    case = CASES[name]
    _pair(case.stack(), expected_components=case.expected_components,
          expected_genus=case.expected_genus)


def test_smoothing_brings_the_y_branch_closer_to_its_analytic_volume():
    ph = phantoms.get("y_branch")
    st = ph.stack()
    plain, smooth = _pair(st, expected_components=1, expected_genus=0)
    # the continuous solid between the first and the last slice (the caps are flat)
    exact = sum(quad(lambda t: float(ph.slice_areas(t).sum()), a, b, limit=200)[0]
                for a, b in zip(st.z[:-1], st.z[1:]))
    e0, e1 = abs(plain.mesh.volume - exact), abs(smooth.mesh.volume - exact)
    assert e1 < e0, (plain.mesh.volume, smooth.mesh.volume, exact)


def test_smoothed_multi_label_stack_verifies():
    from slicefem.cases import nested_random_stack

    st = nested_random_stack(3, "rotated", 2, slices=(3, 5), points=(20, 30))
    _pair(st, expected_components=1, expected_genus=0)


def test_a_move_that_inverts_a_tet_is_refused():
    # two tets on the face (0, 1, 2); vertex 3 above it, vertex 4 below
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, 1], [0.2, 0.2, -1]], float)
    t = np.array([[0, 1, 2, 3], [0, 2, 1, 4]])
    pa = np.array([[0.2, 0.2, 1.0], [0.2, 0.2, -1.0]])
    # vertex 3 along a segment through the face (to below it): refused; vertex 4 moves
    # a little lower: kept
    pb = np.array([[0.2, 0.2, -3.0], [0.2, 0.2, -2.0]])
    q = p.copy()
    reg = np.ones(2, np.int64)
    out = move_cut_vertices(q, t, reg, np.array([3, 4]), pa, pb, np.array([0.75, 0.5]))
    assert out == {"candidates": 2, "moved": 1, "rejected": 1}
    np.testing.assert_array_equal(q[3], p[3])
    np.testing.assert_allclose(q[4], [0.2, 0.2, -1.5])
    # onto the face exactly (zero volume): refused as well
    q = p.copy()
    out = move_cut_vertices(q, t, reg, np.array([3]), pa[:1], np.array([[0.2, 0.2, -1.0]]),
                            np.array([0.5]))
    assert out["moved"] == 0 and q[3, 2] == 1.0


def test_cli_smooth_flag(tmp_path):
    from slicefem.cli import main

    st = CASES["y_split"].stack()
    doc = {"slices": [{"z": float(s.z), "contours": [{"label": "solid", "points": lp.tolist()}
                                                      for lp in s.loops]} for s in st.slices]}
    src = tmp_path / "y.json"
    src.write_text(json.dumps(doc))
    out, rep = tmp_path / "y.vtu", tmp_path / "r.json"
    assert main(["reconstruct", str(src), "-o", str(out), "--smooth", "--report", str(rep),
                 "--no-progress"]) == 0
    r = json.loads(rep.read_text())
    assert r["verification"]["passed"] and r["smoothing"]["moved"] > 0


@pytest.mark.slow
def test_smoothing_brings_the_tooth_pulp_closer_to_its_analytic_volume():
    # the pulp canals end between two slices: their flat mid-slab ends move towards the
    # interpolated surface (the enamel shell does not improve, see the module notes)
    ph = phantoms.get("tooth")
    st = ph.stack()
    plain, smooth = _pair(st, expected_components=1)
    j = st.labels.index("pulp")
    exact = sum(quad(lambda t: float(ph.slice_areas(t)[j]), a, b, limit=100)[0]
                for a, b in zip(st.z[:-1], st.z[1:]))
    vol = [m.mesh.volumes[m.mesh.region == j + 1].sum() for m in (plain, smooth)]
    assert abs(vol[1] - exact) < 0.5 * abs(vol[0] - exact), (vol, exact)
