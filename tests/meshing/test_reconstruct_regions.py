"""Per-region manifoldness of multi-label reconstructions.

Region ``j`` is ``U_j - U_{j+1}`` of the nested solids; the union being a closed
2-manifold does not make each region one. Every test here checks, independently of
``verify``, that the sub-mesh of every region has a closed, edge- and vertex-manifold
boundary (every surface edge in exactly two faces, one umbrella per vertex), and then
that :func:`slicefem.meshing.verify.verify` passes every property (P1-P12), which
includes its own region-surface checks.
"""

from __future__ import annotations

import numpy as np
import pytest

from slicefem.cases import CASES, two_label_stack
from slicefem.contours import ContourStack
from slicefem.mesh import TET_FACES
from slicefem.meshing.reconstruct import reconstruct
from slicefem.meshing.verify import verify


def _region_defects(mesh):
    """(region, bad surface edges, bad surface vertices) for every region with defects."""
    out = []
    for r in np.unique(mesh.region):
        t = mesh.tets[mesh.region == r]
        f = t[:, TET_FACES].reshape(-1, 3)
        key = np.sort(f, axis=1)
        _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        f = f[cnt[inv.reshape(-1)] == 1]
        e = np.sort(np.r_[f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1)
        ue, einv, ecnt = np.unique(e, axis=0, return_inverse=True, return_counts=True)
        bad_e = int((ecnt != 2).sum())
        # umbrellas: the faces at a vertex, linked across the (manifold) edges at it
        einv = einv.reshape(-1)
        fid = np.tile(np.arange(len(f)), 3)
        o = np.argsort(einv, kind="stable")
        same = (einv[o][1:] == einv[o][:-1]) & (ecnt[einv[o][1:]] == 2)
        fa, fb, ed = fid[o][:-1][same], fid[o][1:][same], ue[einv[o][1:][same]]
        n_v = int(f.max()) + 1 if len(f) else 0
        umb = 0
        bad_v = 0
        if len(f):
            from scipy.sparse import coo_matrix
            from scipy.sparse.csgraph import connected_components

            inc = f.ravel() * len(f) + np.repeat(np.arange(len(f)), 3)
            oi = np.argsort(inc)
            node = lambda v, fc: oi[np.searchsorted(inc[oi], v * len(f) + fc)]  # noqa: E731
            rr = np.r_[node(ed[:, 0], fa), node(ed[:, 1], fa)]
            cc = np.r_[node(ed[:, 0], fb), node(ed[:, 1], fb)]
            g = coo_matrix((np.ones(len(rr)), (rr, cc)), shape=(len(inc), len(inc)))
            _, lab = connected_components(g, directed=False)
            pairs = np.unique(np.c_[f.ravel(), lab], axis=0)
            umb = np.bincount(pairs[:, 0], minlength=n_v)
            bad_v = int((umb[np.unique(f)] != 1).sum())
        if bad_e or bad_v:
            out.append((int(r), bad_e, bad_v))
    return out


def _check(stack, **expect):
    mesh = reconstruct(stack, verify=False).mesh
    assert _region_defects(mesh) == []
    rep = verify(mesh, stack, **expect)
    assert rep.passed, rep.summary()
    present = np.flatnonzero(stack.areas().sum(0) > 0) + 1
    assert set(np.unique(mesh.region)) == set(present.tolist())
    return mesh


def test_region_check_detects_a_pinched_region():
    # two tets of region 1 sharing one edge only, region 2 filling the gap on one side:
    # the union is a valid solid patch, region 1 alone is pinched at the shared edge
    from slicefem.mesh import TetMesh

    p = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], float)
    t = np.array([[0, 1, 2, 3], [0, 1, 4, 5]])
    m = TetMesh(p, t, np.array([1, 1], np.int32), {1: "a"})
    assert [d[0] for d in _region_defects(m)] == [1]


@pytest.mark.slow
def test_tooth_coarse_regions_are_manifold():
    # 12 points per contour: the enamel's inner and outer surfaces touch between slices
    _check(CASES["tooth_coarse"].stack(), expected_components=1)


@pytest.mark.slow
def test_tooth_24_points_regions_are_manifold():
    from slicefem import phantoms

    st_ = phantoms.get("tooth").stack(points_per_contour=24, slice_spacing=1.0)
    _check(st_, expected_components=1)


@pytest.mark.parametrize("seed_", range(16))
def test_random_two_label_stacks_have_manifold_regions(seed_):
    _check(two_label_stack(seed_), expected_components=1, expected_genus=0)


@pytest.mark.parametrize("seed_", [50, 130])
def test_two_label_stacks_whose_region_repairs_undid_each_other(seed_):
    # the inner label alone in the top slice: at a contour vertex the region-vertex repair
    # lifted a free piece into the inner level, and the ring repair of another ring
    # through it put it back (breaking the first ring) round after round; a ring move
    # now counts the other rings through the pieces it moves
    _check(two_label_stack(seed_), expected_components=1, expected_genus=0)


def test_nested_star_example_has_genus_one():
    # the hard-case suite's nested star stack (a star-shaped hole through three slices):
    # a fan repair that filled a gap instead of dropping a dangling free piece opened a
    # second tunnel (genus 2)
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "_hard_cases", Path(__file__).with_name("test_hard_cases.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    stack = ContourStack.from_arrays(mod.PINCH_Z,
                                     [[np.array(lp) for lp in sl] for sl in mod.PINCH_LOOPS])
    _check(stack, expected_components=1, expected_genus=1)
