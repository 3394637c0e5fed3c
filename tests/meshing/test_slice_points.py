"""Slice point sets (spec Step 1): the Boissonnat–Geiger neighbour Voronoi vertices."""

from __future__ import annotations

import numpy as np
import pytest

from slicefem.cases import CASES
from slicefem.meshing import _slice


def _points(name: str, **kw):
    stack = CASES[name].stack()
    return stack, _slice.slice_point_sets(stack, **kw)


def test_medial_points_sit_under_the_saddle_of_a_bifurcation():
    """y_split: one circle at z = 0.4, two circles (centres x = ±0.6) at z = 0.8. The gap
    between the two circles has its medial axis on x = 0; its points go into the single
    circle below, inside it and clear of its contour, and nowhere else."""
    stack, _ = _points("y_split")
    sp = _slice._spacing(stack, None)
    below, above = stack.slices[1], stack.slices[2]
    m = _slice._medial_points(above, below, sp[1], 1)
    assert len(m) >= 3
    assert np.all(np.abs(m[:, 0]) <= 0.1 * sp[1])                 # on the symmetry line (jittered)
    assert np.all(below.region_at(m[:, 0], m[:, 1]) == 1)         # inside the region below
    assert np.all(above.region_at(m[:, 0], m[:, 1]) == 0)         # in the gap above
    # the slices with one circle only donate nothing to the two-circle slice
    assert len(_slice._medial_points(below, above, sp[2], 2)) == 0
    # a straight cylinder has no gaps or concavities: no medial points
    cyl = CASES["cylinder"].stack()
    assert len(_slice._medial_points(cyl.slices[0], cyl.slices[1], 1.0, 1)) == 0


@pytest.mark.parametrize("name", ["y_split", "two_to_two", "cavity"])
def test_medial_points_enter_the_slice_point_set(name):
    """With ``medial_points=True`` the proposed points are in the final point set of
    their slice and the contour vertices still come first and unmoved."""
    stack, off = _points(name)
    _, on = _points(name, medial_points=True)
    sp = _slice._spacing(stack, None)
    added = 0
    for k, sl in enumerate(stack.slices):
        n_c = sum(len(lp) for lp in sl.loops)
        assert np.array_equal(on[k].xy[:n_c], np.concatenate(sl.loops))
        prop = [_slice._medial_points(stack.slices[j], sl, sp[k], k)
                for j in (k - 1, k + 1) if 0 <= j < stack.n_slices]
        prop = np.concatenate(prop) if prop else np.empty((0, 2))
        if len(prop) == 0:
            continue
        d = np.linalg.norm(on[k].xy[:, None, :] - prop[None, :, :], axis=2)
        exact = (d == 0).any(axis=0)
        assert exact.mean() > 0.5, f"slice {k}: most proposed points must be kept"
        added += int(exact.sum())
    assert added > 0
    assert sum(len(s.xy) for s in on) != sum(len(s.xy) for s in off)


@pytest.mark.parametrize("name", ["y_split", "cone", "single_slice", "cavity"])
def test_void_points_lie_where_the_target_lacks_the_donors_solid(name):
    """Void points offered by slice j to slice k lie where slice k's region id is below
    slice j's (the donor's nested solid is absent there), off slice k's contours."""
    stack = CASES[name].stack()
    sp = _slice._spacing(stack, None)
    first = []
    for k, sl in enumerate(stack.slices):
        frame = _slice._frame(stack, k, sp[k])
        grid = _slice._grid_points(sl, frame, sp[k], k)
        first.append(_slice._triangulate(sl, frame, np.empty((0, 2)), grid, sp[k], k))
    n_points = 0
    for k, target in enumerate(stack.slices):
        for j in (k - 1, k + 1):
            if not 0 <= j < stack.n_slices:
                continue
            donor = _slice._donor_centres(first[j], stack.slices[j])
            p = _slice._void_points(donor, target, sp[k])
            n_points += len(p)
            if len(p) == 0:
                continue
            assert np.all(target.region_at(p[:, 0], p[:, 1])
                          < stack.slices[j].region_at(p[:, 0], p[:, 1]))
            assert np.all(_slice._contour_distance(target, p, sp[k]) > 0)
    assert n_points > 0
