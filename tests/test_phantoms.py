"""Phantoms: analytic truth (areas, volumes, classification) agrees with the stacks they make."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from slicefem import ContourStack, phantoms
from slicefem.phantoms import _integrated_volumes
from slicefem.volume import ImageVolume

ALL = phantoms.NAMES
SPECS = [(n, {}) for n in ALL] + [("tooth", {"support": True})]
SPEC_IDS = [*ALL, "tooth_support"]


@pytest.fixture(scope="module")
def tooth():
    return phantoms.get("tooth")


@pytest.mark.parametrize(("name", "kw"), SPECS, ids=SPEC_IDS)
def test_stack_is_valid_and_areas_converge_at_second_order(name, kw):
    p = phantoms.get(name, **kw)
    coarse, fine = p.stack(points_per_contour=64), p.stack(points_per_contour=256)
    assert isinstance(coarse, ContourStack) and coarse.labels == p.labels
    exact = np.array([p.slice_areas(z) for z in coarse.z])
    e64 = np.abs(coarse.areas() - exact).max()
    e256 = np.abs(fine.areas() - exact).max()
    assert e64 > 0
    # inscribed polygons: the area error falls like k^-2, so a factor 4 in k gives ~16
    assert 10.0 < e64 / e256 < 24.0


CLOSED_FORM = [n for n in ALL if phantoms.get(n)._geo.volume_closed_form is not None]


@pytest.mark.parametrize("name", CLOSED_FORM)
def test_integrated_volume_matches_closed_form(name):
    p = phantoms.get(name)
    closed = p._geo.volume_closed_form
    integrated = _integrated_volumes(name, tuple(sorted(p.params.items())))
    np.testing.assert_allclose(integrated, list(closed.values()), rtol=1e-10)


@pytest.mark.parametrize(("name", "kw"), SPECS, ids=SPEC_IDS)
def test_region_at_agrees_with_the_contours_away_from_the_boundary(name, kw, rng):
    p = phantoms.get(name, **kw)
    k = 256
    st = p.stack(points_per_contour=k)
    b = p.bounds
    for s in st.slices[:: max(1, st.n_slices // 6)]:
        x = rng.uniform(b[0] - 0.5, b[3] + 0.5, 4000)
        y = rng.uniform(b[1] - 0.5, b[4] + 0.5, 4000)
        truth = p.region_at(x, y, np.full_like(x, s.z))
        got = s.region_at(x, y)
        bad = truth != got
        if bad.any():  # only between a chord and its arc: within the sagitta of a contour
            rings = shapely.linearrings(np.concatenate(s.loops), indices=np.repeat(
                np.arange(s.n_loops), [len(lp) for lp in s.loops]))
            d = shapely.distance(shapely.points(x[bad], y[bad])[:, None], rings[None, :])
            perim = max(shapely.length(rings))
            assert d.min(axis=1).max() < (perim / k) ** 2  # sagitta ~ chord^2 / (8 R)


def test_tooth_topology(tooth):
    st = tooth.stack()
    assert tooth.labels == ("enamel", "dentin", "pulp")
    n = {lab: np.array([s.labels.count(lab) for s in st.slices]) for lab in tooth.labels}
    z = st.z
    geo = tooth._geo
    # two roots below the furcation, one body above; two canals, then one chamber
    assert set(n["dentin"][(z > 1.0) & (z < geo.Z_F)]) == {2}
    assert set(n["dentin"][(z > geo.Z_F) & (z < 18.0)]) == {1}
    assert set(n["pulp"][(z > 2.0) & (z < 9.0)]) == {2}
    assert set(n["pulp"][(z > 10.5) & (z < 13.5)]) == {1}
    # canals closed before the apices; enamel over the crown only
    assert z[n["pulp"] > 0].min() > z[n["dentin"] > 0].min()
    assert z[n["enamel"] > 0].min() > geo.Z_CEJ
    # nesting: pulp inside dentin, dentin inside enamel where there is enamel
    for s in st.slices:
        for c, lab in enumerate(s.labels):
            par = int(s.parent[c])
            if lab == "pulp":
                assert s.labels[par] == "dentin"
            if lab == "dentin":
                assert (par < 0) == ("enamel" not in s.labels)
            assert int(s.fill[c]) == tooth.labels.index(lab) + 1


def test_tooth_support_adds_pdl_and_bone_around_the_roots(tooth):
    sup = phantoms.get("tooth", support=True)
    assert sup.labels == ("enamel", "dentin", "pulp", "pdl", "bone")  # ids 1-3 unchanged
    for lab in tooth.labels:  # the tooth itself is the same solid
        assert sup.volumes[lab] == pytest.approx(tooth.volumes[lab], rel=1e-9)
    st = sup.stack()
    geo = sup._geo
    for s in st.slices:
        for c, lab in enumerate(s.labels):
            par = s.labels[s.parent[c]] if s.parent[c] >= 0 else None
            if lab == "dentin" and s.z < geo.Z_CREST:
                assert par == "pdl"  # every root section sits in its PDL sleeve
            if lab == "pdl":
                assert par == "bone"
    # the PDL sleeve at mid-root height, along y through the root axis: from the root
    # surface AY_F g(z / Z_F) to (AY_F + 0.2) g((z + 0.2) / (Z_F + 0.2)), about 0.2 mm
    y = np.linspace(0, 6, 60001)
    r = sup.region_at(np.full_like(y, geo._c(5.0)), y, np.full_like(y, 5.0))
    pdl = y[r == 4]
    inner = geo.AY_F * geo._g(5.0 / geo.Z_F)
    outer = (geo.AY_F + 0.2) * geo._g(5.2 / (geo.Z_F + 0.2))
    assert pdl.min() == pytest.approx(inner, abs=1e-4) and pdl.max() == pytest.approx(
        outer, abs=1e-4)
    assert 0.15 < outer - inner < 0.25
    ct = sup.ct_volume(0.5)
    assert ct.meta["hu"]["bone"] == 1000.0


def test_tooth_size_and_point_budget(tooth):
    b = tooth.bounds
    assert 9.5 < b[3] - b[0] < 11.5 and 19.0 < b[5] - b[2] < 21.0
    st = tooth.stack()
    assert 25 <= st.n_slices <= 35 and 5_000 <= st.n_points <= 10_000
    assert tooth.stack(points_per_contour=480).n_points >= 38_000


def test_voxel_count_matches_volumes(tooth):
    h = 0.25
    vol = tooth.label_volume(h)
    assert isinstance(vol, ImageVolume) and vol.meta["labels"] == tooth.labels
    counts = np.bincount(vol.values.ravel(), minlength=4)[1:] * h**3
    exact = np.array(list(tooth.volumes.values()))
    # every misclassified voxel centre lies within half a voxel diagonal of a surface; the
    # signed errors largely cancel, so 1 % is loose for ~1000 mm^3 of ~5 mm radius
    np.testing.assert_allclose(counts, exact, rtol=0.02)
    np.testing.assert_allclose(vol.values[..., 0], 0)  # void margin


def test_cylinder_voxel_volume_within_surface_shell_bound():
    p = phantoms.get("cylinder", radius=3.0, height=6.0)
    h = 0.2
    vol = p.label_volume(h)
    v = np.count_nonzero(vol.values) * h**3
    shell = p.surface_area * h * math.sqrt(3) / 2
    assert abs(v - p.volumes["solid"]) < shell


def test_size_scales_everything():
    a, b = phantoms.get("tooth"), phantoms.get("tooth", size=2.0)
    for lab in a.labels:
        assert b.volumes[lab] == pytest.approx(8 * a.volumes[lab], rel=1e-12)
    np.testing.assert_allclose(b.stack().bounds, 2 * a.stack().bounds, rtol=1e-12)
    assert b.slice_areas(20.0) == pytest.approx(4 * a.slice_areas(10.0), rel=1e-12)
    assert b.region_at(0.0, 0.0, 26.0) == a.region_at(0.0, 0.0, 13.0) == 3  # pulp chamber


def test_ct_volume_levels(tooth):
    ct = tooth.ct_volume(0.4, noise=20.0, seed=1)
    assert ct.values.dtype == np.float32
    # classify CT voxels with the analytic truth on the same grid
    ax = [ct.axis_coordinates(i) for i in range(3)]
    x, y, z = np.meshgrid(*ax, indexing="ij")
    truth = tooth.region_at(x, y, z)
    from scipy.ndimage import binary_erosion

    # away from interfaces (the blur mixes neighbours) each label has its HU level
    med = [float(np.median(ct.values[binary_erosion(truth == i, iterations=2)]))
           for i in (1, 2, 3)]
    assert med[0] == pytest.approx(2500, abs=150) and med[1] == pytest.approx(1500, abs=100)
    assert med[2] == pytest.approx(30, abs=60)
    assert float(np.median(ct.values[0])) == pytest.approx(-1000, abs=20)  # air at the edge
    again = tooth.ct_volume(0.4, noise=20.0, seed=1)
    np.testing.assert_array_equal(ct.values, again.values)


def test_named_shapes_change_topology_as_described():
    y = phantoms.get("y_branch")
    counts = [s.n_loops for s in y.stack(0.5).slices]
    assert counts[0] == 1 and counts[-1] == 2
    ts = phantoms.get("torus_standing").stack(0.5)
    counts = [s.n_loops for s in ts.slices]
    assert counts[0] == 1 and counts[len(counts) // 2] == 2 and counts[-1] == 1
    for name in ("hollow_cylinder", "torus_lying"):
        s = phantoms.get(name).stack().slices[3]
        assert sorted(s.fill.tolist()) == [0, 1]


def test_slices_avoid_topological_events():
    # slices at 0.25 + 0.5 k would land on the trunk top (4.25) and on the split (8.25)
    p = phantoms.get("y_branch", trunk=4.25, radius=2.0, slope=0.5)
    z = p.slice_heights(0.5)
    assert len(z) == 24
    for event in (4.25, 8.25):
        assert np.abs(z - event).min() > 1e-6
    st = p.stack(0.5)
    assert st.n_slices == 24


def test_unknown_name_and_bad_parameters():
    with pytest.raises(ValueError, match="unknown phantom"):
        phantoms.get("molar")
    with pytest.raises(ValueError, match="inner_radius"):
        phantoms.get("hollow_cylinder", radius=1.0, inner_radius=2.0)
    with pytest.raises(ValueError, match="phantom 'sphere'"):
        phantoms.get("sphere", height=3.0)
