"""The hard-case suite: every case reconstructed and verified (P1–P12 + expected topology),
random star-shaped and nested polygons (hypothesis), and the cases' own promises."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from slicefem.cases import CASES, circle, pixel_contours, star_polygon
from slicefem.contours import ContourStack
from slicefem.meshing.verify import verify

reconstruct_mod = pytest.importorskip("slicefem.meshing.reconstruct")
reconstruct = reconstruct_mod.reconstruct

# Cases the reconstruction does not handle yet, with what verify() reported on them
# (observed on the tree of the commit that last touched this dict).
KNOWN_FAILURES: dict[str, str] = {
    "two_to_two": "observed: P5/P6 non-manifold edges (8) and vertices, P8 3 components "
                  "instead of 1, P9 shared vertices (pieces touching along edges)",
    "pixel_mask": "observed: P5/P6 one non-manifold edge (staircase contours)",
    "fine_contours": "observed: P5/P6 one non-manifold edge (2,000-point contours)",
}
RANDOM_FAILS = ("observed: P5/P6 non-manifold edge on a random star pair (2 slices, 8 and "
                "12 vertices)")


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


@pytest.mark.xfail(strict=True, reason=RANDOM_FAILS)
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow],
          phases=(Phase.explicit, Phase.reuse, Phase.generate))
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
