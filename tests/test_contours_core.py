"""Core ContourStack semantics: cleaning, orientation, nesting, label layering."""

from __future__ import annotations

import numpy as np
import pytest

from slicefem import ContourError, ContourStack
from slicefem.contours import signed_area


def circle(r: float = 1.0, n: int = 32, cx: float = 0.0, cy: float = 0.0, phase: float = 0.0):
    """A CCW circle polyline, (n, 2)."""
    t = phase + np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.c_[cx + r * np.cos(t), cy + r * np.sin(t)]


def test_orientation_and_fill_of_a_hollow_tube():
    outer, inner = circle(2.0), circle(1.0)[::-1]  # inner given CW: orientation is free
    st = ContourStack.from_arrays([0.0, 1.0], [[outer, inner], [inner[::-1], outer]])
    for s in st.slices:
        for lp, fill in zip(s.loops, s.fill):
            assert (signed_area(lp) > 0) == (fill > 0)
        assert sorted(s.fill.tolist()) == [0, 1]
    area = np.pi * (4 - 1) * np.sin(2 * np.pi / 32) * 32 / (2 * np.pi)  # inscribed polygons
    np.testing.assert_allclose(st.areas()[:, 0], area, rtol=1e-12)
    assert st.region_at(0.0, [0.0, 1.5, 3.0], [0.0, 0.0, 0.0]).tolist() == [0, 1, 0]


def test_nested_labels_layer_inner_wins():
    z = [0.0]
    loops = [[circle(3.0), circle(2.0), circle(1.0)]]
    labels = [["enamel", "dentin", "pulp"]]
    st = ContourStack.from_arrays(z, loops, labels)
    assert st.labels == ("enamel", "dentin", "pulp")
    assert st.region_at(0.0, [0.0, 1.5, 2.5, 3.5], [0, 0, 0, 0]).tolist() == [3, 2, 1, 0]
    s = st.slices[0]
    assert s.parent.tolist() == [-1, 0, 1] and s.depth.tolist() == [0, 1, 2]


def test_same_label_hole_voids_every_label_outside_it():
    st = ContourStack.from_arrays([0.0], [[circle(3.0), circle(2.0), circle(1.0)]],
                                  [["enamel", "dentin", "dentin"]])
    assert st.region_at(0.0, [0.0, 1.5, 2.5], [0, 0, 0]).tolist() == [0, 2, 1]


def test_cleaning_repeated_points():
    sq = np.array([[0, 0], [1, 0], [1, 0], [1, 1], [0, 1], [0, 0]], float)
    st = ContourStack.from_arrays([0.0], [[sq]])
    assert len(st.slices[0].loops[0]) == 4


@pytest.mark.parametrize(
    ("loops", "match"),
    [
        ([np.array([[0, 0], [1, 1], [1, 0], [0, 1]], float)], "self-intersecting"),
        ([np.array([[0, 0], [1, 0], [np.nan, 1]], float)], "not finite"),
        ([np.array([[0, 0], [1, 0], [0, 0]], float)], "at least 3 distinct"),
        ([circle(1.0), circle(1.0, cx=1.5)], "crosses or touches"),
        ([np.array([[0, 0], [1, 0], [1, 1]], float), np.array([[1, 1], [2, 1], [2, 2]], float)],
         "crosses or touches"),
    ],
)
def test_bad_contours_are_located(loops, match):
    with pytest.raises(ContourError, match=match) as info:
        ContourStack.from_arrays([0.0, 2.5], [[circle(5.0)], loops], source="in.json")
    msg = str(info.value)
    assert msg.startswith("in.json: slice 1, z=2.5: contour ")


def test_same_height_twice_is_an_error():
    with pytest.raises(ContourError, match="both at z=1"):
        ContourStack.from_arrays([1.0, 1.0], [[circle()], [circle()]])


# ---------------------------------------------------------------------------- added tests
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as hst  # noqa: E402
from hypothesis.extra.numpy import arrays  # noqa: E402

from slicefem.contours import _clean_loops, clean_loop, signed_areas  # noqa: E402


@settings(max_examples=200, deadline=None)
@given(hst.lists(arrays(np.float64, hst.tuples(hst.integers(0, 9), hst.just(2)),
                        elements=hst.sampled_from([0.0, 1.0, 2.0, -0.0, 1.5])),
                 min_size=1, max_size=4))
def test_vectorised_cleaning_matches_clean_loop(loops):
    fast = _clean_loops(loops)
    ref = []
    for lp in loops:
        try:
            ref.append(clean_loop(lp))
        except ValueError:
            assert fast is None
            return
    assert fast is not None and all(np.array_equal(a, b) for a, b in zip(fast, ref))


def test_signed_areas_match_signed_area(rng):
    loops = [rng.normal(size=(k, 2)) + 1e6 for k in (3, 5, 40)]
    np.testing.assert_allclose(signed_areas(loops), [signed_area(lp) for lp in loops],
                               rtol=1e-9)


def test_copies_and_region_polygons():
    st = ContourStack.from_arrays(
        [0.0, 1.0, 2.0],
        [[circle(3.0), circle(2.0), circle(1.0)]] * 2 + [[circle(3.0)]],
        [["enamel", "dentin", "pulp"]] * 2 + [["enamel"]])
    polys = st.slices[0].region_polygons()
    np.testing.assert_allclose([polys[i].area for i in (1, 2, 3)], st.areas()[0], rtol=1e-12)
    sub = st.with_labels(["dentin", "pulp"])
    assert sub.labels == ("dentin", "pulp") and sub.n_slices == 2
    assert st.cropped(0.5, 2.0).z.tolist() == [1.0, 2.0]
    merged = st.relabelled({"pulp": "dentin"})
    assert merged.labels == ("enamel", "dentin")
    # the merged label nests in itself: the former pulp disc is now a dentin hole
    assert merged.region_at(0.0, [0.0, 1.5, 2.5], [0, 0, 0]).tolist() == [0, 2, 1]


def test_points_with_too_few_distinct_values_are_named():
    with pytest.raises(ContourError, match=r"got 2: \(0, 0\), \(1, 0\)"):
        ContourStack.from_arrays([0.0], [[np.array([[0, 0], [1, 0], [0, 0], [1, 0]], float)]])
