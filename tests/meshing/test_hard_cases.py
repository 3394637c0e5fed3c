"""The hard-case suite: every case reconstructed and verified (P1–P12 + expected topology),
random star-shaped and nested polygons (hypothesis), and the cases' own promises."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, Phase, given, seed, settings
from hypothesis import strategies as st

from slicefem.cases import CASES, circle, pixel_contours, star_polygon
from slicefem.contours import ContourStack
from slicefem.meshing.verify import verify

reconstruct_mod = pytest.importorskip("slicefem.meshing.reconstruct")
reconstruct = reconstruct_mod.reconstruct

# Cases the reconstruction does not handle yet, with what verify() reported on them
# (observed on the tree of the commit that last touched this dict).
KNOWN_FAILURES: dict[str, str] = {}
# With @seed(20261212) the property test draws the same examples every run.
RANDOM_FAILS: str | None = None


def _params():
    out = []
    for name, case in CASES.items():
        marks = [pytest.mark.slow] if case.slow else []
        if name in KNOWN_FAILURES:
            marks.append(pytest.mark.xfail(strict=True, reason=KNOWN_FAILURES[name]))
        out.append(pytest.param(name, marks=marks, id=name))
    return out


def _reconstructed(stack):
    return reconstruct(stack, verify=False).mesh


@pytest.mark.parametrize("name", _params())
def test_case_reconstructs_and_verifies(name):
    case = CASES[name]
    stack = case.stack()
    mesh = _reconstructed(stack)
    rep = verify(mesh, stack, expected_components=case.expected_components,
                 expected_genus=case.expected_genus)
    assert rep.passed, f"{name}: {case.notes}\n{rep.summary()}"
    # per-label volumes are within the trapezoid band, each region is present
    assert set(np.unique(mesh.region)) == set(range(1, stack.n_regions + 1))


@pytest.mark.parametrize("name", ["cylinder", "y_split"])
def test_reconstruction_is_deterministic(name):
    stack = CASES[name].stack()
    a = verify(_reconstructed(stack), stack).fingerprint
    b = verify(_reconstructed(stack), stack).fingerprint
    assert a == b


# ----------------------------------------------------------------------------- the cases
@pytest.mark.parametrize("name", list(CASES))
def test_case_builds_a_valid_stack(name):
    case = CASES[name]
    if case.slow and name == "tooth":
        pytest.importorskip("slicefem.phantoms")
    stack = case.stack()
    assert stack.n_slices >= 2
    assert case.expected_components >= 1
    g = case.expected_genus
    assert (sum(g) if isinstance(g, tuple) else g) >= 0
    if isinstance(g, tuple):
        assert len(g) == case.expected_components


def test_case_promises():
    # pixel contours: integer coordinates only
    pix = CASES["pixel_mask"].stack()
    pts = np.concatenate([lp for s in pix.slices for lp in s.loops])
    assert np.array_equal(pts, np.round(pts))
    # 2,000-point contours
    assert {len(lp) for s in CASES["fine_contours"].stack().slices for lp in s.loops} == {2000}
    # slices 0.001 x the diameter apart
    thin = CASES["thin_slices"].stack()
    diameter = thin.bounds[3] - thin.bounds[0]
    np.testing.assert_allclose(np.diff(thin.z), 1e-3 * diameter, rtol=1e-6)
    # coordinates near 1e6
    assert np.abs(CASES["far_coordinates"].stack().bounds).min() > 0.99e6
    # near-touching: gap 1e-4 of a disc's diameter, in every slice
    near = CASES["near_touching"].stack()
    for s in near.slices:
        a, b = (shapely.Polygon(lp) for lp in s.loops)
        assert a.distance(b) == pytest.approx(1e-4 * 2.0, rel=1e-3)
    # the lone contour of single_slice is in one slice only
    assert [s.n_loops for s in CASES["single_slice"].stack().slices] == [1, 1, 2, 1, 1]
    # the tooth has 3 nested labels
    assert CASES["tooth"].stack().labels == ("enamel", "dentin", "pulp")


def test_lattice_mask_slivers_are_broken_by_steiner_points():
    # with the CT's voxel size 0.9570312 one T22 of the lattice_mask slabs is a sliver
    # with an internal edge (kept): two Steiner points against it; others are rectangle
    # slivers between contour edges (their contour edges are split, see lattice_shift);
    # the rebuilds take two rounds (conform_rounds 2); with the voxel size rounded to a
    # binary fraction the same degeneracies are exact, the symbolic perturbation
    # resolves them (no round)
    for pixel, rounds in ((0.9570312, 2), (0.95703125, 0)):
        stack = CASES["lattice_mask"].stack(pixel=pixel)
        r = reconstruct(stack, verify=False)
        rep = verify(r.mesh, stack, expected_components=1, expected_genus=0)
        assert rep.passed, rep.summary()
        assert r.report["conform_rounds"] == rounds
        assert stack.n_points == 350


def test_lattice_shift_rectangle_slivers_get_a_contour_split():
    # Two equal diagonal contour edges one above the other span a rectangle whose
    # diagonals cross at mid-slab. With the CT's voxel size 0.4785156 the rounded
    # lattice makes it a sliver T22 (both in-plane edges contour edges), both diagonals
    # are edges of the neighbouring kept tets and their cut vertices would coincide
    # (P2 repeated points / P5 / P6 on the CT tooth): a contour edge of the sliver is
    # split (one conform round, new contour points); with the binary-fraction voxel size
    # 0.478515625 the rectangle is exact and the symbolic perturbation picks one
    # diagonal (no round, no new point).
    from slicefem.meshing.reconstruct import _crossing_diagonals

    for pixel, rounds in ((0.4785156, 1), (0.478515625, 0)):
        stack = CASES["lattice_shift"].stack(pixel=pixel)
        dbg: dict = {}
        r = reconstruct(stack, verify=False, _debug=dbg)
        rep = verify(r.mesh, stack, expected_components=1, expected_genus=0)
        assert rep.passed, rep.summary()
        assert r.report["conform_rounds"] == rounds
        # no two cut vertices share a point (they would if a rectangle sliver were left)
        cut = r.mesh.point_data["slice"] < 0
        pts = r.mesh.points[cut]
        assert len(np.unique(pts, axis=0)) == len(pts)
        # and no slab keeps a T22 whose disjoint cross edges share a midpoint
        for sd in dbg["slabs"]:
            t22 = sd["kind"] == 2
            assert not _crossing_diagonals(dbg["points"], sd["v"][t22]).any()
    assert stack.n_points == 160


def test_pixel_contours_trace_the_mask_exactly():
    yy, xx = np.mgrid[0:12, 0:12]
    mask = (xx - 6) ** 2 + (yy - 6) ** 2 <= 16
    mask[6, 6] = False                                # a one-pixel hole
    loops = pixel_contours(mask)
    poly = shapely.Polygon(loops[0], loops[1:])
    assert poly.area == pytest.approx(mask.sum())
    assert len(loops) == 2


# ----------------------------------------------------------------------------- hypothesis
@st.composite
def star_stacks(draw):
    """2–3 slices of random star-shaped polygons about the origin, optionally each with a
    star-shaped hole (then in every slice, so the genus is 1)."""
    n_slices = draw(st.integers(2, 3))
    n = draw(st.integers(8, 24))
    hole = draw(st.booleans())
    loops = []
    for _ in range(n_slices):
        r = np.array(draw(st.lists(st.floats(0.6, 1.0), min_size=n, max_size=n)))
        jitter = np.array(draw(st.lists(st.floats(-0.3, 0.3), min_size=n, max_size=n)))
        t = (np.arange(n) + jitter) * 2 * np.pi / n
        ring = [star_polygon(r, t)]
        if hole:
            m = draw(st.integers(5, 10))
            rh = np.array(draw(st.lists(st.floats(0.15, 0.35), min_size=m, max_size=m)))
            ring.append(star_polygon(rh, phase_angles(m, draw(st.floats(0, 1)))))
        loops.append(ring)
    h = draw(st.floats(0.1, 0.6))
    return ContourStack.from_arrays(h * np.arange(n_slices), loops), hole


def phase_angles(m, phase):
    return (np.arange(m) + phase) * 2 * np.pi / m


@pytest.mark.xfail(RANDOM_FAILS is not None, strict=True, reason=str(RANDOM_FAILS))
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow],
          database=None, phases=(Phase.explicit, Phase.generate))
@seed(20261212)
@given(star_stacks())
def test_random_star_and_nested_polygons(case):
    stack, hole = case
    mesh = _reconstructed(stack)
    rep = verify(mesh, stack, expected_components=1, expected_genus=1 if hole else 0)
    assert rep.passed, rep.summary()


def test_star_polygon_is_star_shaped():
    p = star_polygon([1.0, 0.5, 1.0, 0.5], [0.0, 1.0, 2.0, 4.0])
    assert shapely.Polygon(p).is_valid
    np.testing.assert_allclose(np.hypot(*p.T), [1.0, 0.5, 1.0, 0.5])
    assert shapely.Polygon(circle(1.0, 6)).area == pytest.approx(1.5 * np.sqrt(3))


# A nested star stack found by the property test above (kept as a fixed example):
# two slabs, a star-shaped hole in every slice.
PINCH_Z = [0.0, 0.5429512040959363, 1.0859024081918727]
PINCH_LOOPS = [
    [
        [[0.9580187018782533, -0.011407653750699534], [0.5209279446862565,
         0.5547319176935591], [0.18788530092042713, 0.5698237566985431],
         [-0.2146275647459795, 0.6605557226427171], [-0.5128392345274222,
         0.5057227556432429], [-0.7789193413059681, -0.13794745340666],
         [-0.4728730639679046, -0.3693116101256579], [-0.30424883609725195,
         -0.9363816340612439], [0.1806312534345008, -0.5721646181674301],
         [0.831327980364633, -0.5275767789277994]],
        [[0.2090043911546809, -0.26506250112603696], [-0.1264054052604905,
         -0.31693611854322884], [-0.21910236567608124, -0.031792253952407694],
         [-0.0999487099087062, 0.12675645179682157], [0.09937705399439258,
         0.24916796635664218], [0.32325259560175196, 0.04690469031876698]],
    ],
    [
        [[0.7299206226078603, 1.2510577880288113e-90], [0.49432990614756556,
         0.48397908378345833], [0.3031967700237194, 0.9331437076267124],
         [-0.23451657885183205, 0.6623825773787329], [-0.589241124659709,
         0.2844049296368697], [-0.7286842196230229, -0.038662159023727716],
         [-0.7995682162373718, -0.580920313137837], [-0.23311207537643558,
         -0.9724395921668816], [0.2737166996571959, -0.8424133803848958],
         [0.8090089042050036, -0.5877793744399504]],
        [[0.15699361667984385, -0.03583851893533398], [0.09992719694994556,
         -0.13193176064968332], [-0.009694050778707898, -0.19410296742721594],
         [-0.2380693903265351, -0.25655986706722433], [-0.2480608837357162,
         -0.0310772901047612], [-0.2780963631374669, 0.17962739534864197],
         [-0.07958345844649027, 0.25803512937443923], [0.12781401141914375,
         0.3031811710084853], [0.22493953679626627, 0.11530988262249833]],
    ],
    [
        [[0.99999, 2.237715095933841e-270], [0.4873594345966585, 0.349972543936843],
         [0.27029537549569055, 0.8318836273376902], [-0.1870250326235459,
         0.5756038639451521], [-0.6190020141870354, 0.6591701940523849],
         [-0.694392358509756, 8.50385379201354e-17], [-0.7135382353349474,
         -0.5184165583152602], [-0.1332558360457042, -0.8568542829528182],
         [0.29878019337650696, -0.8062529677096449], [0.6868503467191105,
         -0.6847292306543272]],
        [[0.07725424859373681, -0.2377641290737884], [-0.17613970422380434,
         -0.1279729859888793], [-0.27686547205286194, 0.20115453998268398],
         [0.08652475842498529, 0.266295824562643], [0.17985065301015787, 0.0]],
    ],
]
def test_nested_star_example():
    """Once a mid-slab vertex pinch (two umbrellas at (-0.114, -0.113, 0.271)), found by the
    property test; fixed by the region-surface repairs."""
    stack = ContourStack.from_arrays(PINCH_Z, [[np.array(lp) for lp in sl] for sl in PINCH_LOOPS])
    rep = verify(_reconstructed(stack), stack, expected_components=1, expected_genus=1)
    assert rep.passed, rep.summary()
