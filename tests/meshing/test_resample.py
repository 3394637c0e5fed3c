"""Contour resampling under a tolerance (:mod:`slicefem.meshing.resample`)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from slicefem._errors import InputError
from slicefem.contours import ContourStack
from slicefem.meshing.reconstruct import reconstruct
from slicefem.meshing.resample import hausdorff, resampled
from slicefem.meshing.verify import verify


def circle(r: float = 1.0, n: int = 2000, cx: float = 0.0, cy: float = 0.0) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.c_[cx + r * np.cos(t), cy + r * np.sin(t)]


def square(a: float = 1.0, n_side: int = 100) -> np.ndarray:
    s = np.linspace(-a, a, n_side, endpoint=False)
    one = np.full(n_side, a)
    return np.concatenate([np.c_[s, -one], np.c_[one, s], np.c_[-s, one], np.c_[-one, -s]])


def on_polyline(q: np.ndarray, loop: np.ndarray) -> float:
    """Largest distance of the points q to the closed polyline ``loop``."""
    return float(shapely.distance(shapely.points(q), shapely.LinearRing(loop)).max())


# ---------------------------------------------------------------------------- analytic
@pytest.mark.parametrize(("radius", "h"), [(1.0, 0.2), (5.0, 0.5), (2.0, 0.05)])
def test_circle_at_the_slice_spacing_has_the_chord_sagitta(radius, h):
    c = circle(radius)
    stack = ContourStack.from_arrays([0.0, h, 2 * h], [[c]] * 3)
    sagitta = h * h / (8 * radius)
    new, rep = resampled(stack, 2 * sagitta)  # the tolerance allows spacing h
    for s in new.slices:
        q = s.loops[0]
        n = len(q)
        assert n == round(2 * np.pi * radius / h)  # the arc length over the spacing
        edges = np.linalg.norm(np.roll(q, -1, axis=0) - q, axis=1)
        np.testing.assert_allclose(edges, 2 * radius * np.sin(np.pi / n), rtol=1e-4)  # chords
        assert on_polyline(q, c) < 1e-12  # vertices on the input polyline
    # the measured deviation is the sagitta of the chord, about s^2 / (8 R)
    n = round(2 * np.pi * radius / h)
    assert rep["deviation"] == pytest.approx(radius * (1 - np.cos(np.pi / n)), rel=0.02)
    assert rep["deviation"] == pytest.approx(sagitta, rel=0.05)
    assert rep["resampled_points"] == 3 * n and rep["input_points"] == 3 * 2000


@pytest.mark.parametrize("tol", [1e-2, 1e-3, 1e-4])
def test_tight_tolerance_refines_towards_the_optimal_spacing(tol):
    radius, h = 1.0, 0.3  # sagitta at spacing h: 0.011
    c = circle(radius)
    stack = ContourStack.from_arrays([0.0, h], [[c], [c]])
    new, rep = resampled(stack, tol)
    q = new.slices[0].loops[0]
    assert rep["deviation"] <= tol
    # exact: the true Hausdorff distance of the new and the input polygon stays within tol
    assert hausdorff(c, q, tol / 20) <= tol * (1 + 1e-9)
    # the fewest vertices a tolerance allows on a circle: chords of sagitta tol
    best = np.pi / np.arccos(1 - tol / radius)
    assert best * (1 - 1e-9) <= len(q) <= max(1.15 * best, round(2 * np.pi * radius / h))


def test_deviation_never_exceeds_the_tolerance_on_random_stars():
    rng = np.random.default_rng(7)
    for trial in range(12):
        n = int(rng.integers(50, 600))
        t = np.sort(rng.uniform(0, 2 * np.pi, n))
        r = 1 + 0.3 * np.sin(rng.integers(2, 7) * t + rng.uniform(0, 6)) + 0.05 * rng.standard_normal(n)
        loop = np.c_[r * np.cos(t), r * np.sin(t)]
        z = [0.0, rng.uniform(0.05, 0.5)]
        try:
            stack = ContourStack.from_arrays(z, [[loop], [loop * 0.9]])
        except ValueError:
            continue
        tol = float(rng.uniform(1e-3, 0.05))
        new, rep = resampled(stack, tol)
        assert rep["deviation"] <= tol
        for a, b in zip(stack.slices, new.slices):
            assert hausdorff(a.loops[0], b.loops[0], tol / 50) <= tol * (1 + 1e-9), trial
            assert on_polyline(b.loops[0], a.loops[0]) < 1e-12


def test_square_keeps_its_corners():
    sq = square(1.0, 100)  # edges 0.01
    stack = ContourStack.from_arrays([0.0, 0.5], [[sq], [sq]])
    new, rep = resampled(stack, 0.01)
    q = new.slices[0].loops[0]
    for corner in ([1, 1], [-1, 1], [-1, -1], [1, -1]):
        assert np.min(np.linalg.norm(q - corner, axis=1)) == 0.0
    assert rep["corners"] == 8
    # each side cut into equal pieces of about the slice spacing, no deviation at all
    assert len(q) == 16 and rep["deviation"] < 1e-12
    np.testing.assert_allclose(shapely.Polygon(q).area, 4.0, rtol=1e-12)


def test_a_tight_smooth_bend_is_not_a_corner():
    # Over the corner scale r = 2t = 0.1 a circle of radius 0.15 turns by 38 degrees, but
    # evenly: no vertex is a corner (a square's corner turns 90 degrees at one point).
    c = circle(0.15, 2000)
    stack = ContourStack.from_arrays([0.0, 1.0], [[c], [c]])
    _, rep = resampled(stack, 0.05)
    assert rep["corners"] == 0


def test_contours_coarser_than_the_spacing_are_left_as_they_are():
    coarse = circle(1.0, 24)  # edges 0.26 > the spacing 0.01
    fine = circle(1.0, 2000)
    stack = ContourStack.from_arrays([0.0, 0.01, 0.02], [[coarse], [fine], [coarse]])
    new, rep = resampled(stack, 1e-3)
    np.testing.assert_array_equal(new.slices[0].loops[0], stack.slices[0].loops[0])
    assert len(new.slices[1].loops[0]) == round(2 * np.pi / 0.01)  # coarsened to 628
    assert rep["resampled_points"] == 24 + 628 + 24


def test_spacing_argument_and_local_slab_height():
    c = circle(1.0)
    z = [0.0, 0.1, 0.3, 0.7]  # slab heights 0.1, 0.2, 0.4
    stack = ContourStack.from_arrays(z, [[c]] * 4)
    new, rep = resampled(stack, 0.05)
    n = [len(s.loops[0]) for s in new.slices]
    want = [round(2 * np.pi / s) for s in (0.1, 0.1, 0.2, 0.4)]  # smaller of the two slabs
    assert n == want and rep["spacing"] == "local slab height"
    fixed, rep2 = resampled(stack, 0.05, spacing=0.25)
    assert [len(s.loops[0]) for s in fixed.slices] == [round(2 * np.pi / 0.25)] * 4
    assert rep2["spacing"] == 0.25


# ---------------------------------------------------------------------------- validity
def test_nesting_labels_and_tooth_kept():
    phantoms = pytest.importorskip("slicefem.phantoms")
    stack = phantoms.get("tooth").stack()
    h = float(np.median(np.diff(stack.z)))
    for frac in (0.01, 0.1, 0.3):
        new, rep = resampled(stack, frac * h)
        assert new.labels == stack.labels and new.n_slices == stack.n_slices
        for a, b in zip(stack.slices, new.slices):
            assert a.labels == b.labels and a.z == b.z
            np.testing.assert_array_equal(a.parent, b.parent)
            np.testing.assert_array_equal(a.depth, b.depth)
            np.testing.assert_array_equal(a.fill, b.fill)
            for p, q in zip(a.loops, b.loops):
                assert shapely.LinearRing(p).is_ccw == shapely.LinearRing(q).is_ccw
        assert 0 < rep["deviation"] <= frac * h
        assert set(rep["deviation_per_label"]) == set(stack.labels)
        assert max(rep["deviation_per_label"].values()) == rep["deviation"]
        assert rep["resampled_points"] < stack.n_points


def test_near_touching_contours_are_refined_instead_of_crossing():
    # A hole (a band along half the circle) 0.01 inside the outer contour: chords of the
    # outer circle at the slice spacing (0.3) cut 0.011 inwards, across the hole, unless
    # they are refined there.
    outer = circle(1.0, 1000)
    a = np.linspace(0, np.pi, 300)
    hole = np.r_[np.c_[0.99 * np.cos(a), 0.99 * np.sin(a)], np.c_[0.8 * np.cos(a), 0.8 * np.sin(a)][::-1]]
    z = [0.0, 0.3]
    stack = ContourStack.from_arrays(z, [[outer, hole], [outer, hole]])
    new, rep = resampled(stack, 0.05)
    assert rep["validity_refined"] > 0
    for a, b in zip(stack.slices, new.slices):
        ro, rh = (shapely.LinearRing(q) for q in b.loops)
        gap0 = shapely.distance(*(shapely.LinearRing(q) for q in a.loops))
        assert shapely.distance(ro, rh) >= 0.5 * gap0
        np.testing.assert_array_equal(a.fill, b.fill)
    assert rep["deviation"] <= 0.05


def test_deterministic():
    phantoms = pytest.importorskip("slicefem.phantoms")
    stack = phantoms.get("tooth").stack()
    a, ra = resampled(stack, 0.02)
    b, rb = resampled(stack, 0.02)
    assert ra == rb
    for sa, sb in zip(a.slices, b.slices):
        for p, q in zip(sa.loops, sb.loops):
            np.testing.assert_array_equal(p, q)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), "x", None])
def test_bad_tolerance_is_a_clear_input_error(bad):
    stack = ContourStack.from_arrays([0.0, 1.0], [[circle()], [circle()]])
    with pytest.raises(InputError, match="tolerance must be a positive"):
        resampled(stack, bad)
    if bad is not None:
        with pytest.raises(InputError, match="tolerance must be a positive"):
            reconstruct(stack, tolerance=bad, verify=False)


def test_bad_spacing_and_single_slice():
    stack = ContourStack.from_arrays([0.0, 1.0], [[circle()], [circle()]])
    with pytest.raises(InputError, match="spacing must be a positive"):
        resampled(stack, 0.01, spacing=-2)
    with pytest.raises(InputError, match="corner_angle"):
        resampled(stack, 0.01, corner_angle=0)
    with pytest.raises(InputError, match="single slice needs a spacing"):
        resampled(ContourStack.from_arrays([0.0], [[circle()]]), 0.01)


# ---------------------------------------------------------------------------- pipeline
def test_reconstruction_of_resampled_contours_passes_verify():
    z = np.linspace(0, 1, 5)
    stack = ContourStack.from_arrays(z, [[circle(1.0, 400), circle(0.4, 300, cx=0.2)]
                                         for _ in z], [["solid", "solid"]] * len(z))
    r = reconstruct(stack, tolerance=0.01)  # verifies, against the resampled contours
    tol = r.report["tolerance"]
    assert r.verification is not None and r.verification.passed
    assert 0 < tol["deviation"] <= 0.01 and tol["resampled_points"] < stack.n_points / 4
    ref, _ = resampled(stack, 0.01)
    assert tol["resampled_points"] == ref.n_points
    assert verify(r.mesh, ref).passed
    assert not verify(r.mesh, stack).passed  # the input itself is no longer exact


@pytest.mark.slow
def test_tooth_resampled_reconstructs_and_verifies():
    phantoms = pytest.importorskip("slicefem.phantoms")
    stack = phantoms.get("tooth").stack()
    h = float(np.median(np.diff(stack.z)))
    r = reconstruct(stack, tolerance=0.03 * h)
    assert r.verification.passed
    assert r.report["tolerance"]["deviation"] <= 0.03 * h


def test_improve_with_a_tolerance_reports_the_deviation_and_verifies_the_resampled():
    from slicefem.meshing.improve import improve

    z = [0.0, 0.25, 0.5]
    fine = [[circle(1.0, 600), circle(0.4, 300, cx=0.1)] for _ in z]
    stack = ContourStack.from_arrays(z, fine, [["dentin", "pulp"]] * 3,
                                     label_order=["dentin", "pulp"])
    raw = reconstruct(stack).mesh
    out, rep = improve(raw, stack, tolerance=0.01, max_steps=1)
    res = rep.resampling
    assert rep.deviation == res["deviation"] and 0 < rep.deviation <= 0.01
    assert set(res["deviation_per_label"]) == {"dentin", "pulp"}
    assert res["resampled_points"] < stack.n_points / 5
    ref, _ = resampled(stack, 0.01)
    assert rep.verification["passed"] and verify(out, ref).passed
    assert "deviation from the input" in rep.summary()
    assert rep.to_dict()["resampling"] == res


def test_cli_reconstruct_tolerance(tmp_path, capsys):
    import json

    from slicefem.cli import main
    from slicefem.io import write_contours

    z = [0.0, 0.3, 0.6]
    stack = ContourStack.from_arrays(z, [[circle(1.0, 500)] for _ in z])
    write_contours(stack, tmp_path / "c.json")
    out, rep = tmp_path / "m.vtu", tmp_path / "r.json"
    assert main(["reconstruct", str(tmp_path / "c.json"), "-o", str(out), "--tolerance", "0.02",
                 "--report", str(rep), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "deviation from the input" in text and "verification: PASSED" in text
    doc = json.loads(rep.read_text())["tolerance"]
    assert 0 < doc["deviation"] <= 0.02 and doc["deviation_per_label"]["solid"] == doc["deviation"]
    for bad in ("-1", "0", "nan"):
        assert main(["reconstruct", str(tmp_path / "c.json"), "-o", str(tmp_path / "b.vtu"),
                     "--tolerance", bad, "--no-progress"]) == 2
        assert "--tolerance must be a positive" in capsys.readouterr().err
    assert not (tmp_path / "b.vtu").exists()


def test_cli_improve_bad_tolerance(tmp_path, capsys):
    from slicefem.cli import main
    from slicefem.io import write_contours
    from slicefem.io.mesh import write_mesh

    z = [0.0, 0.3]
    stack = ContourStack.from_arrays(z, [[circle(1.0, 64)] for _ in z])
    write_contours(stack, tmp_path / "c.json")
    write_mesh(reconstruct(stack).mesh, tmp_path / "raw.vtu")
    assert main(["improve", str(tmp_path / "raw.vtu"), "-o", str(tmp_path / "o.vtu"),
                 "--contours", str(tmp_path / "c.json"), "--tolerance", "-0.1"]) == 2
    assert "--tolerance must be a positive" in capsys.readouterr().err
    assert not (tmp_path / "o.vtu").exists()
