"""improve()'s facet side: what a tet on a kept facet triangle can reach (the bound)."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

from slicefem.meshing.quality import tet_quality_arrays

imp = importlib.import_module("slicefem.meshing.improve")  # the package exports the function under this name

REGULAR_DIHEDRAL = float(np.degrees(np.arccos(1 / 3)))  # 70.53: no tet has a larger min angle


def _min_dihedral(tet):
    p = np.asarray(tet, float)
    q = tet_quality_arrays(p, np.arange(4)[None])
    return float(q["min_dihedral"][0]), float(q["radius_ratio"][0])


def _many(tri, apexes):
    """Min dihedral angles and radius ratios of the tets on ``tri`` with each apex."""
    apexes = np.asarray(apexes, float)
    p = np.concatenate([np.repeat(np.asarray(tri, float)[None], len(apexes), axis=0),
                        apexes[:, None]], axis=1).reshape(-1, 3)
    q = tet_quality_arrays(p, np.arange(len(p)).reshape(-1, 4))
    return q["min_dihedral"], q["radius_ratio"]


def test_equilateral_facet_allows_the_regular_tet():
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]]], float)
    rr, dih = imp._facet_bound(tri)
    assert dih[0] == pytest.approx(REGULAR_DIHEDRAL, abs=0.5)
    assert rr[0] == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize("s", [0.1, 0.01, 0.001])
def test_needle_facet_allows_large_dihedral_angles_but_a_poor_radius_ratio(s):
    """A needle (short edge s, far vertex at 1): the tet of the short edge, an apex over
    it and the far vertex has a well-shaped cross-section (min dihedral near 60 deg
    whatever s), so the needle does not bound the dihedral angle; its radius ratio does
    fall with s (about s for every apex)."""
    a, b, c = [0, 0, 0], [s, 0, 0], [s / 2, 1.0, 0]
    explicit, _ = _min_dihedral([a, b, c, [s / 2, 0, s * np.sqrt(3) / 2]])
    assert explicit > 45
    rr, dih = imp._facet_bound(np.array([[a, b, c]], float))
    assert explicit - 0.5 <= dih[0] <= REGULAR_DIHEDRAL + 1e-9
    # The radius ratio stays poor: no apex, however placed, gives more than a few times s.
    rng = np.random.default_rng(0)
    best = _many([a, b, c], rng.uniform([-1, -1, 0.001], [1, 2, 1], (500, 3)))[1].max()
    assert rr[0] < 10 * s and best <= rr[0] * 1.5 + 1e-12


def test_bound_is_a_search_never_worse_than_random_apexes_by_much():
    """On random triangles, no random apex beats the bound by much (the search is close
    to the best) and the bound is reached: it is a dihedral angle of a real tet."""
    rng = np.random.default_rng(1)
    tri = rng.uniform(-1, 1, (40, 3, 3))
    rr, dih = imp._facet_bound(tri)
    for t, d0 in zip(tri, dih, strict=True):
        n = np.cross(t[1] - t[0], t[2] - t[0])
        n /= np.linalg.norm(n)
        apex = t.mean(axis=0) + rng.uniform(-1.5, 1.5, (400, 3))
        apex -= np.maximum(0, (apex - t[0]) @ n)[:, None] * n  # on the bound's side
        best = _many([t[0], t[2], t[1]], apex)[0].max()
        assert best <= d0 + 3.0
        assert 0 < d0 <= REGULAR_DIHEDRAL + 1e-9
