"""Label volumes: format round trips (peer-checked), orientation, marching-squares contours."""

from __future__ import annotations

import json
import math

import nibabel as nib
import numpy as np
import pytest
import shapely

from slicefem import ContourError, InputError, phantoms
from slicefem.io import contours_from_labels, read_contours, read_label_volume
from slicefem.io.volumes import write_label_volume, write_volume
from slicefem.volume import ImageVolume

FORMATS = [".nii", ".nii.gz", ".nrrd", ".mha", ".mhd", ".vti", ".npy"]


@pytest.fixture(scope="module")
def small():
    rng = np.random.default_rng(7)
    vals = rng.integers(0, 4, (5, 6, 7)).astype(np.uint8)
    return ImageVolume(vals, spacing=(0.5, 0.25, 1.5), origin=(1.0, -2.0, 3.0),
                       meta={"labels": ("enamel", "dentin", "pulp")})


@pytest.fixture(scope="module")
def tooth():
    return phantoms.get("tooth")


@pytest.fixture(scope="module")
def tooth_vol(tooth):
    return tooth.label_volume(0.2)


@pytest.mark.parametrize("suffix", FORMATS)
def test_round_trip(tmp_path, small, suffix):
    p = write_label_volume(small, tmp_path / f"v{suffix}")
    back = read_label_volume(p)
    assert np.array_equal(back.values, small.values)
    np.testing.assert_array_equal(back.spacing, small.spacing)
    np.testing.assert_array_equal(back.origin, small.origin)
    assert back.meta["labels"] == {"enamel": 1, "dentin": 2, "pulp": 3}


@pytest.mark.parametrize("dtype", [np.int16, np.uint16, np.int32])
@pytest.mark.parametrize("suffix", [".mha", ".vti", ".nrrd"])
def test_round_trip_dtypes(tmp_path, small, suffix, dtype):
    vol = small.with_values(small.values.astype(dtype) * 300)
    back = read_label_volume(write_label_volume(vol, tmp_path / f"v{suffix}"))
    assert back.values.dtype == dtype and np.array_equal(back.values, vol.values)


@pytest.mark.parametrize("suffix", [".vti", ".mha", ".mhd"])
def test_our_files_read_by_vtk(tmp_path, small, suffix):
    pv = pytest.importorskip("pyvista")
    p = write_label_volume(small, tmp_path / f"v{suffix}")
    grid = pv.read(p)
    arr = np.asarray(grid.point_data[grid.point_data.keys()[0]]).reshape(small.shape, order="F")
    assert np.array_equal(arr, small.values)
    np.testing.assert_allclose(grid.origin, small.origin)
    np.testing.assert_allclose(grid.spacing, small.spacing)


@pytest.mark.parametrize(("binary", "compression"), [(True, None), (False, None),
                                                     (True, "zlib")])
def test_vtk_written_vti_read(tmp_path, small, binary, compression):
    pv = pytest.importorskip("pyvista")
    grid = pv.ImageData(dimensions=small.shape, spacing=small.spacing, origin=small.origin)
    grid.point_data["lab"] = small.values.ravel(order="F")
    p = tmp_path / "pv.vti"
    grid.save(p, binary=binary, compression=compression)
    back = read_label_volume(p)
    assert np.array_equal(back.values, small.values)
    np.testing.assert_allclose(back.origin, small.origin)


def test_nifti_flips_and_permutations_keep_world_positions(tmp_path):
    vals = np.arange(2 * 3 * 4, dtype=np.int16).reshape(2, 3, 4)
    # index axis 0 -> -y, axis 1 -> z, axis 2 -> +x (with spacings 0.5, 2, 0.25)
    aff = np.zeros((4, 4))
    aff[1, 0], aff[2, 1], aff[0, 2], aff[3, 3] = -0.5, 2.0, 0.25, 1.0
    aff[:3, 3] = [10.0, 20.0, 30.0]
    p = tmp_path / "o.nii.gz"
    nib.save(nib.Nifti1Image(vals, aff), str(p))
    vol = read_label_volume(p)
    assert (vol.spacing > 0).all()
    for ijk in np.ndindex(vals.shape):
        world = aff[:3, :3] @ np.array(ijk) + aff[:3, 3]
        mine = np.rint((world - vol.origin) / vol.spacing).astype(int)
        np.testing.assert_allclose(vol.origin + vol.spacing * mine, world, atol=1e-12)
        assert vol.values[tuple(mine)] == vals[ijk]


def test_oblique_and_float_volumes_are_refused(tmp_path):
    c, s = math.cos(0.3), math.sin(0.3)
    aff = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    p = tmp_path / "obl.nii"
    nib.save(nib.Nifti1Image(np.zeros((3, 3, 3), np.uint8), aff), str(p))
    with pytest.raises(InputError, match="oblique"):
        read_label_volume(p)
    q = tmp_path / "f.npy"
    np.save(q, np.full((3, 3, 3), 0.5))
    with pytest.raises(InputError, match="non-integer"):
        read_label_volume(q)


def test_npy_sidecar_and_arguments(tmp_path):
    vals = np.zeros((4, 4, 2), np.uint8)
    vals[1:3, 1:3] = 1
    p = tmp_path / "m.npy"
    np.save(p, vals)
    assert read_label_volume(p).spacing.tolist() == [1.0, 1.0, 1.0]
    p.with_suffix(".json").write_text(json.dumps({"spacing": [0.1, 0.2, 0.3],
                                                  "origin": [1, 2, 3]}))
    vol = read_label_volume(p)
    assert vol.spacing.tolist() == [0.1, 0.2, 0.3] and vol.origin.tolist() == [1, 2, 3]
    assert read_label_volume(p, spacing=2.0).spacing.tolist() == [2.0, 2.0, 2.0]
    st = read_contours(p)
    # 2 x 2 pixels traced through edge midpoints: an octagon of 4 - 4 / 8 = 3.5 pixels
    np.testing.assert_allclose(st.areas()[:, 0], 3.5 * 0.1 * 0.2, rtol=1e-12)


def test_ct_volume_is_written_as_float(tmp_path):
    ct = phantoms.get("sphere", radius=2.0).ct_volume(0.5)
    p = write_volume(ct, tmp_path / "ct.nrrd")
    import nrrd

    data, _ = nrrd.read(str(p))
    assert data.dtype == np.float32 and np.array_equal(data, ct.values)
    with pytest.raises(InputError, match="integers"):
        write_label_volume(ct, tmp_path / "ct2.nrrd")
    assert not (tmp_path / "ct2.nrrd").exists()


# ---------------------------------------------------------------------------- contours
# Marching squares moves a boundary by at most half a pixel diagonal (< h) along its normal,
# so an area changes by less than (its boundary length) x h: the tolerance used below.
def test_tooth_label_volume_areas_match_the_analytic_sections(tooth, tooth_vol):
    h = float(tooth_vol.spacing.max())
    st = contours_from_labels(tooth_vol)
    assert st.labels == tooth.labels
    exact = np.array([tooth.slice_areas(z) for z in st.z])
    got = st.areas()
    for s, a, e in zip(st.slices, got, exact):
        # boundary of each region: the true section's contours of that label and of the
        # next label inside (features thinner than a pixel may be missed entirely)
        true = tooth.section(s.z, 256)
        length = dict.fromkeys(st.labels, 0.0)
        for lab, lp in true:
            per = shapely.length(shapely.LinearRing(lp))
            length[lab] += per
            i = st.labels.index(lab)
            if i > 0:
                length[st.labels[i - 1]] += per
        for i, lab in enumerate(st.labels):
            assert abs(a[i] - e[i]) <= length[lab] * h + 1e-9, (s.z, lab, a[i], e[i])
    # and they are far better than the bound on average (errors cancel)
    assert np.abs(got - exact).sum() < 0.2 * h * sum(
        shapely.length(shapely.LinearRing(lp)) for s in st.slices for lp in s.loops)


def test_pulp_as_a_hole(tooth, tooth_vol):
    st = contours_from_labels(tooth_vol, labels={"enamel": 1, "dentin": 2})
    assert st.labels == ("enamel", "dentin")
    z = st.z[np.argmin(np.abs(st.z - 6.0))]
    s = st.slices[st.slice_index(z)]
    # the two canals are holes of the dentin (same-label contours inside dentin)
    holes = [c for c in range(s.n_loops) if s.fill[c] == 0]
    assert len(holes) == 2 and all(s.labels[c] == "dentin" for c in holes)
    c = shapely.Polygon(s.loops[holes[0]]).representative_point()
    assert s.region_at(c.x, c.y) == 0 and tooth.region_at(c.x, c.y, z) == 3
    exact = np.array([tooth.slice_areas(zz) for zz in st.z])[:, :2]
    own = contours_from_labels(tooth_vol).areas()[:, :2]
    np.testing.assert_allclose(st.areas(), own, atol=1e-9)  # same dentin either way
    assert np.abs(st.areas() - exact).max() < 2.0


def test_nested_spec_with_other_values_gives_the_same_stack(tooth_vol):
    remap = np.array([0, 3, 2, 1], dtype=np.uint8)[tooth_vol.values]
    vol = ImageVolume(remap, spacing=tooth_vol.spacing, origin=tooth_vol.origin)
    a = contours_from_labels(tooth_vol)
    b = contours_from_labels(vol, labels="enamel=3,dentin=2,pulp=1")
    assert a.labels == b.labels and a.n_slices == b.n_slices
    for sa, sb in zip(a.slices, b.slices):
        assert sa.labels == sb.labels
        assert all(np.array_equal(x, y) for x, y in zip(sa.loops, sb.loops))


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_any_axis_with_anisotropic_spacing(axis):
    r = 3.0
    sph = phantoms.get("sphere", radius=r)
    vol = sph.label_volume((0.2, 0.25, 0.3))
    st = contours_from_labels(vol, axis=axis)
    np.testing.assert_allclose(st.z, vol.axis_coordinates(axis)[
        np.isin(vol.axis_coordinates(axis), st.z)])
    h = 0.3
    for s in st.slices:
        exact = math.pi * max(r * r - s.z * s.z, 0.0)
        per = sum(shapely.length(shapely.LinearRing(lp)) for lp in s.loops)
        assert abs(s.region_areas(1)[0] - exact) <= per * h


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_checkerboards_and_noise_validate(seed):
    rng = np.random.default_rng(seed)
    v = np.zeros((14, 14, 4), np.uint8)
    cb = (np.indices((10, 10)).sum(axis=0) % 2).astype(np.uint8)
    v[2:12, 2:12, 0] = cb  # saddle at every interior pixel corner
    v[2:12, 2:12, 1] = cb * 2 + (1 - cb)  # two labels in a checkerboard
    v[2:12, 2:12, 2] = rng.integers(0, 4, (10, 10))
    v[2:12, 2:12, 3] = rng.integers(0, 2, (10, 10)) * 3
    vol = ImageVolume(v)
    st = contours_from_labels(vol)  # validated by ContourStack.from_arrays
    # every pixel centre gets its own label from the contours
    for s, k in zip(st.slices, range(4)):
        ii, jj = np.nonzero(np.ones((14, 14), bool))
        got = s.region_at(ii.astype(float), jj.astype(float))
        want = np.searchsorted([int(x.split("_")[1]) for x in st.labels], v[ii, jj, k]) + 1
        want[v[ii, jj, k] == 0] = 0
        assert np.array_equal(got, want)


def test_no_label_voxels():
    vol = ImageVolume(np.zeros((3, 3, 3), np.uint8))
    with pytest.raises(ContourError, match="no non-zero label"):
        contours_from_labels(vol)
    vol = ImageVolume(np.ones((3, 3, 3), np.uint8))
    with pytest.raises(ContourError, match="no voxel has any of the labels"):
        contours_from_labels(vol, labels={"bone": 5})


def test_simplify_keeps_areas_and_validity(tooth, tooth_vol):
    full = contours_from_labels(tooth_vol)
    h = float(tooth_vol.spacing.max())
    simple = contours_from_labels(tooth_vol, simplify=0.25 * h)
    assert simple.n_points < 0.7 * full.n_points
    # Douglas-Peucker keeps each contour within the tolerance of the original, so a region's
    # area moves by at most tolerance x (its own contours + the contours directly inside)
    per = np.zeros(full.areas().shape)
    for k, s in enumerate(full.slices):
        for c, lp in enumerate(s.loops):
            length = shapely.length(shapely.LinearRing(lp))
            per[k, full.labels.index(s.labels[c])] += length
            if s.parent[c] >= 0:
                per[k, full.labels.index(s.labels[s.parent[c]])] += length
    assert np.all(np.abs(simple.areas() - full.areas()) <= 0.25 * h * per + 1e-9)
