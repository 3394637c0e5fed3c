"""The two slabs at a slice see the same slice triangulation, degenerate slices included.

The faces of a slab's 3D Delaunay triangulation on the plane of slice k are the 2D
Delaunay triangulation of slice k's points: a sphere through three of them is empty
exactly where the circle it cuts from the plane is (power of a point of the plane to the
sphere = power to the circle). Where the slice's points are cocircular, CGAL's symbolic
perturbation decides; it acts as infinitesimal weights ranked by the lexicographic order
of the points, and the same restriction argument holds for the weighted (regular)
triangulation, whose weights on the plane depend on the slice's points only. So the slab
below and the slab above a slice always agree on it, whatever the points on the other
side. ``reconstruct`` relies on it: a disagreement is a bug (an error naming the slice),
not an input to work around (it once withdrew the sliver Steiner points there; the only
disagreement ever seen was a mix-up of point ids, since fixed).
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from slicefem._errors import MeshingError
from slicefem.cases import CASES, circle
from slicefem.meshing._slab import delaunay_3
from slicefem.meshing.reconstruct import reconstruct


def _plane_faces(a: np.ndarray, other: np.ndarray, dz: float) -> set[tuple[int, ...]]:
    """Triangles of the slab Delaunay of ``a`` (z = 0) and ``other`` (z = dz) on z = 0."""
    pts = np.r_[np.c_[a, np.zeros(len(a))], np.c_[other, np.full(len(other), dz)]]
    t = delaunay_3(pts)
    t = np.sort(t, axis=1)
    on = t[(t < len(a)).sum(1) == 3][:, :3]
    return set(map(tuple, on.tolist()))


def _square_lattice(n: int, h: float = 0.25) -> np.ndarray:
    g = (np.arange(n) - (n - 1) / 2) * h
    return np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)


def _degenerate_slices():
    rng = np.random.default_rng(3)
    # a square lattice (every cell cocircular), a regular 24-gon with its centre, small
    # squares inside a circle: each with apexes placed left/right/above/below of them
    yield _square_lattice(5)
    yield np.r_[circle(1.0, 24), [[0.0, 0.0]]]
    sq = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], float)
    yield np.r_[circle(1.0, 20), 0.03 * sq + [0.1, 0.05], 0.05 * sq + [-0.4, 0.2]]
    yield np.r_[_square_lattice(4, 0.3), rng.uniform(-0.4, 0.4, (3, 2))]


def _neighbours(a: np.ndarray):
    rng = np.random.default_rng(7)
    lo, hi = a.min(0), a.max(0)
    yield rng.uniform(lo, hi, (12, 2))
    yield a + [0.01, 0.0]          # the same points shifted (lexicographic order changes)
    yield a - [0.01, 0.0]
    yield a[::-1] + [0.0, 0.01]
    yield a                          # identical slices (the cylinder degeneracy)
    yield _square_lattice(6, 0.21)
    for d in ([1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [-1, -1]):
        yield np.r_[circle(1.2, 16), a.mean(0) + 0.015 * np.array(d, float)[None]]


@pytest.mark.parametrize("case", range(4))
def test_slabs_agree_on_a_degenerate_slice(case):
    a = list(_degenerate_slices())[case]
    faces = [_plane_faces(a, b, dz) for b in _neighbours(a) for dz in (-0.3, 0.3)]
    assert len(faces[0]) >= len(a) - 2           # a triangulation of the slice, not a part
    for f in faces[1:]:
        assert f == faces[0]


def test_a_slab_that_disagrees_is_an_error_naming_the_slice(monkeypatch):
    # relabel two slice-1 points in the lower slab's tets: its faces on slice 1 are no
    # longer the upper slab's
    rc = sys.modules["slicefem.meshing.reconstruct"]
    real = rc._slab_delaunay

    def swapped(S, z, k):  # noqa: ANN001, ANN202
        if k != 0:
            return real(S, z, k)
        nA = len(S[0].xy)
        t = rc.delaunay_3(rc._slab_points(S, z, 0))
        i, j = nA, nA + 5
        return rc._split_tets(np.where(t == i, j, np.where(t == j, i, t)), nA)

    monkeypatch.setattr(rc, "_slab_delaunay", swapped)
    st = CASES["cone"].stack()
    st = type(st).from_arrays(st.z[:3], [[lp for lp in s.loops] for s in st.slices[:3]])
    with pytest.raises(MeshingError, match=r"slice 1 \(z=.*disagree"):
        reconstruct(st, verify=False)


def test_cocircular_stacks_with_sliver_steiner_points_verify(monkeypatch):
    # lattice_shift: rectangles one above the other, so sliver Steiner points go into
    # slices whose points are cocircular everywhere; the rebuilt slabs still agree
    rc = sys.modules["slicefem.meshing.reconstruct"]
    real, seen = rc._break_slivers, []

    def spy(*args):
        out = real(*args)
        seen.append(set(out))
        return out

    monkeypatch.setattr(rc, "_break_slivers", spy)
    case = CASES["lattice_shift"]
    st = case.stack()
    r = reconstruct(st, verify=False)
    assert any(seen), "the case no longer gets sliver Steiner points"
    from slicefem.meshing.verify import verify

    rep = verify(r.mesh, st, expected_components=case.expected_components,
                 expected_genus=case.expected_genus)
    assert rep.passed, rep.summary()


@pytest.mark.parametrize("n", [6, 330, 3000])
def test_the_pipe_and_the_file_dump_give_the_same_cells(n, monkeypatch):
    """The dump goes through a pipe when it fits (``PIPE_BYTES``), else a file: the same
    bytes, so the same cells in the same order, and the bound holds. 3,000 points need
    a pipe of 2.3 MB, over Linux's default limit of 1 MiB: the pipe is refused (None)
    and the dump falls back on a file."""
    from slicefem.meshing import _slab

    rng = np.random.default_rng(n)
    pts = np.c_[rng.uniform(-50, 50, (n, 2)), np.repeat([0.0, 1.5], [n // 2, n - n // 2])]
    dt = _slab.triangulate(pts)
    bound = _slab._dump_bound(n, dt.number_of_cells())
    piped = _slab._dump_pipe(dt, bound)
    monkeypatch.setattr(_slab, "PIPE_BYTES", 0)
    filed = _slab._dump(dt, n)
    assert len(filed) <= bound
    if n < 3000:
        assert piped == filed
    via_file = _slab.finite_cells(dt, pts)
    monkeypatch.setattr(_slab, "PIPE_BYTES", 1 << 30)
    assert np.array_equal(via_file, _slab.finite_cells(dt, pts))
