"""Random stacks of nested labels whose inner contours are copies of the outer ones.

:func:`slicefem.cases.nested_random_stack`: per slice a smooth random star-shaped outer
contour ("dentin") and the same contour scaled by 0.4-0.8 about its centre ("pulp"),
optionally rotated or shifted, or a third nested label. Every reconstruction must pass
:func:`slicefem.meshing.verify.verify` (P1-P12, one component, genus 0).

Where the outer contour of one slice passes over the inner contour of the next, a cross
edge joins a pulp-contour vertex to an outer-contour vertex: with two layers its cut
vertex has pulp below, void above and dentin around both, and the dentin surface is
pinched there (a region-surface vertex with two umbrellas). Those slabs are cut in three
layers (``levels="auto"``); the tests below check both halves of that statement.
"""

from __future__ import annotations

import numpy as np
import pytest

from slicefem.cases import nested_random_stack
from slicefem.meshing.reconstruct import reconstruct
from slicefem.meshing.verify import verify

SMALL = {"slices": (3, 6), "points": (20, 40)}


def _verified(stack, **kw):
    r = reconstruct(stack, verify=False, **kw)
    rep = verify(r.mesh, stack, expected_components=1, expected_genus=0)
    return r, rep


@pytest.mark.parametrize("seed", range(40))
def test_scaled_copies_verify(seed):
    stack = nested_random_stack(seed, "scaled", **SMALL)
    r, rep = _verified(stack)
    assert rep.passed, rep.summary()
    assert set(np.unique(r.mesh.region)) == {1, 2}


@pytest.mark.parametrize("inner", ["rotated", "shifted"])
@pytest.mark.parametrize("seed", range(4))
def test_rotated_and_shifted_copies_verify(inner, seed):
    stack = nested_random_stack(seed, inner, **SMALL)
    _, rep = _verified(stack)
    assert rep.passed, rep.summary()


@pytest.mark.parametrize("seed", range(4))
def test_three_nested_labels_verify(seed):
    stack = nested_random_stack(seed, "scaled", 3, **SMALL)
    r, rep = _verified(stack)
    assert rep.passed, rep.summary()
    assert set(np.unique(r.mesh.region)) == {1, 2, 3}


# (seed, inner, labels) of full-size stacks (3-8 slices, 20-60 points) where two layers
# leave a region-surface pinch at a cut vertex
PINCHED = [(4, "scaled", 2), (4, "shifted", 2), (2, "scaled", 3)]

# Full-size stacks whose three-layer slabs kept a region-surface pinch at the 1/3 or 2/3
# plane (strict xfails until the middle-layer lookahead, and the void points of small
# triangles; without the lookahead seed 6 still fails: a ring's fix breaks a neighbouring
# ring that shares a parent, and only that ring's own best move repairs it)
ONCE_FAILING = [(6, "scaled", 3), (17, "scaled", 3)]


@pytest.mark.parametrize(("seed", "inner", "labels"), PINCHED)
def test_three_layers_where_two_pinch_a_region(seed, inner, labels):
    stack = nested_random_stack(seed, inner, labels)
    _, two = _verified(stack, levels=2)
    assert not two["P6"].passed
    assert two["P6"].figures["per_region_non_manifold_vertices"] > 0
    # every pinched vertex is a cut vertex (strictly between two slices)
    z = np.asarray(two["P6"].where)[:, 2]
    assert not np.isin(np.round(z, 9), np.round(stack.z, 9)).any()
    r, auto = _verified(stack)
    assert auto.passed, auto.summary()
    layers = [p["layers"] for p in r.report["per_slab"]]
    assert 3 in layers and 2 in layers        # only the slabs that need it
    three = np.flatnonzero(np.asarray(layers) == 3)
    lay = r.mesh.cell_data["layer"]
    slab = r.mesh.cell_data["slab"]
    assert set(np.unique(lay[np.isin(slab, three)])) == {0, 1, 2}
    assert set(np.unique(lay[~np.isin(slab, three)])) == {0, 1}
    # middle-layer vertices at 1/3 and 2/3 of those slabs, none at mid-slab
    zk = stack.z[three[0]], stack.z[three[0] + 1]
    t = r.mesh.tets[(slab == three[0]) & (lay == 2)]
    zz = np.unique(np.round((r.mesh.points[t.ravel(), 2] - zk[0]) / (zk[1] - zk[0]), 9))
    np.testing.assert_allclose(zz, [1 / 3, 2 / 3])


@pytest.mark.parametrize(("seed", "inner", "labels"), ONCE_FAILING)
def test_full_size_stacks_that_failed_before(seed, inner, labels):
    stack = nested_random_stack(seed, inner, labels)
    r, rep = _verified(stack)
    assert rep.passed, rep.summary()
    assert set(np.unique(r.mesh.region)) == {1, 2, 3}
    assert 3 in [p["layers"] for p in r.report["per_slab"]]
    # two layers pinch a region surface there: the middle layer is what clears it
    _, two = _verified(stack, levels=2)
    assert two["P6"].figures["per_region_non_manifold_vertices"] > 0


def test_generator_is_deterministic_and_nested():
    import shapely

    a = nested_random_stack(7, "rotated", 3)
    b = nested_random_stack(7, "rotated", 3)
    assert a.labels == ("enamel", "dentin", "pulp")
    for sa, sb in zip(a.slices, b.slices):
        for la, lb in zip(sa.loops, sb.loops):
            np.testing.assert_array_equal(la, lb)
        polys = [shapely.Polygon(lp) for lp in sa.loops]
        assert polys[0].contains(polys[1]) and polys[1].contains(polys[2])
    with pytest.raises(ValueError, match="inner"):
        nested_random_stack(0, "mirrored")


def test_a_slab_that_one_middle_layer_cannot_serve(monkeypatch):
    # seed 133 (scaled, 3 labels), slab 4: with three layers a parent lies in two rings
    # that need its middle piece at two levels, and a region surface stays pinched at the
    # 1/3 and at the 2/3 plane; a layer inserted at each of those planes bridges them
    stack = nested_random_stack(133, "scaled", 3)
    r, rep = _verified(stack)
    assert rep.passed, rep.summary()
    assert set(np.unique(r.mesh.region)) == {1, 2, 3}
    layers = np.array([p["layers"] for p in r.report["per_slab"]])
    assert layers.max() > 3 and (layers == 3).any()   # only where it is needed
    k = int(np.argmax(layers))
    n = int(layers[k])
    slab, lay = r.mesh.cell_data["slab"], r.mesh.cell_data["layer"]
    assert set(np.unique(lay[slab == k])) == set(range(n))
    # the cut planes of that slab at i/n, and every sub-tet within one layer
    zk = stack.z[k], stack.z[k + 1]
    t = r.mesh.tets[slab == k]
    lam = (r.mesh.points[t, 2] - zk[0]) / (zk[1] - zk[0])
    np.testing.assert_allclose(np.unique(np.round(lam, 9)), np.arange(n + 1) / n, atol=1e-9)
    assert np.all(lam.max(1) - lam.min(1) < 1 / n + 1e-9)
    # with at most three layers the pinch stays: the extra layers are what clears it
    rc = __import__("sys").modules["slicefem.meshing.reconstruct"]
    monkeypatch.setattr(rc, "MAX_LAYERS", 3)
    _, three = _verified(stack)
    assert three["P6"].figures["per_region_non_manifold_vertices"] > 0
