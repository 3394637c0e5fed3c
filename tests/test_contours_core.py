"""Core ContourStack semantics: cleaning, orientation, nesting, label layering."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import circle

from slicefem import ContourError, ContourStack
from slicefem.contours import signed_area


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
