"""RTSTRUCT: pydicom's bundled structure set, ROI selection, even-odd holes, non-planar errors."""

from __future__ import annotations

import copy

import numpy as np
import pydicom
import pytest
from pydicom.data import get_testdata_file
from pydicom.dataset import Dataset
from pydicom.sequence import Sequence

from slicefem import ContourError, InputError
from slicefem.contours import signed_area
from slicefem.io import read_contours, read_rtstruct

BUNDLED = get_testdata_file("rtstruct.dcm")


@pytest.fixture(scope="module")
def ds():
    return pydicom.dcmread(BUNDLED, force=True)


def _raw_contours(ds, roi_number):
    rc = next(r for r in ds.ROIContourSequence if int(r.ReferencedROINumber) == roi_number)
    return [np.asarray(c.ContourData, float).reshape(-1, 3) for c in rc.ContourSequence
            if c.ContourGeometricType == "CLOSED_PLANAR"]


def test_bundled_file(ds):
    st = read_rtstruct(BUNDLED)
    assert st.labels == ("patient",)  # the two POINT ROIs (isocentres) are not contours
    raw = _raw_contours(ds, 1)
    assert st.z.tolist() == sorted(float(c[0, 2]) for c in raw)
    # areas from the file's own coordinates (shoelace, independent of cleaning/orientation)
    expect = sorted(abs(signed_area(c[:, :2])) for c in raw)
    np.testing.assert_allclose(sorted(st.areas()[:, 0]), expect, rtol=1e-12)
    assert expect[0] == pytest.approx(400 * 300)
    assert st.units == "mm" and st.source == str(BUNDLED)
    # dispatch by extension gives the same
    again = read_contours(BUNDLED)
    assert again.n_points == st.n_points and again.labels == st.labels


def test_roi_selection_by_name():
    assert read_rtstruct(BUNDLED, rois=["patient"]).labels == ("patient",)
    with pytest.raises(InputError, match=r"ROI 'Isocenter 1' has no closed planar contours; "
                                         r"the structure set has 'patient', 'Isocenter 1'"):
        read_rtstruct(BUNDLED, rois=["Isocenter 1"])
    with pytest.raises(InputError, match="'liver'"):
        read_contours(BUNDLED, labels="liver")


def _contour(points_xy, z):
    c = Dataset()
    c.ContourGeometricType = "CLOSED_PLANAR"
    pts = np.c_[np.asarray(points_xy, float), np.full(len(points_xy), z)]
    c.NumberOfContourPoints = len(pts)
    c.ContourData = [float(v) for v in pts.ravel()]
    return c


def _square(h, cx=0.0, cy=0.0):
    return [[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]]


def _with_contours(ds, tmp_path, per_roi, name="s.dcm"):
    """A copy of the bundled file whose ROIs 1 and 2 get the given closed contours."""
    out = copy.deepcopy(ds)
    for rc in out.ROIContourSequence:
        num = int(rc.ReferencedROINumber)
        if num in per_roi:
            rc.ContourSequence = Sequence(per_roi[num])
    out.StructureSetROISequence[1].ROIName = "inner"
    path = tmp_path / name
    out.save_as(path)
    return path


def test_holes_by_even_odd_and_roi_nesting(ds, tmp_path):
    # ROI 1: an outer square with a hole holding an island; ROI 2 ("inner") inside the island
    path = _with_contours(ds, tmp_path, {
        1: [_contour(_square(h), -200.0) for h in (10, 6, 4)],
        2: [_contour(_square(1), -200.0)],
    })
    st = read_rtstruct(path)
    assert st.labels == ("patient", "inner")
    x = np.array([8.0, 5.0, 3.0, 0.0, 20.0])
    assert st.region_at(-200.0, x, 0 * x).tolist() == [1, 0, 1, 2, 0]
    np.testing.assert_allclose(st.areas()[0], [400 - 144 + 64 - 4, 4])
    only = read_rtstruct(path, rois=["inner"])
    assert only.labels == ("inner",) and only.n_contours == 1


def test_non_planar_contour_is_located(ds, tmp_path):
    bent = _contour(_square(10), -200.0)
    data = list(bent.ContourData)
    data[2 * 3 + 2] = -199.0  # point 2 one millimetre off the plane
    bent.ContourData = data
    path = _with_contours(ds, tmp_path, {1: [_contour(_square(5), -190.0), bent]})
    with pytest.raises(ContourError, match=r"contour is not planar in z: point 2 at "
                                           r"\(10, 10, -199\).*ROI 'patient', contour 1"):
        read_rtstruct(path)


def test_invalid_contour_names_roi_and_file_contour(ds, tmp_path):
    bow = _contour([[0, 0], [10, 10], [10, 0], [0, 10]], -200.0)
    path = _with_contours(ds, tmp_path, {1: [_contour(_square(3, 50), -200.0), bow]})
    with pytest.raises(ContourError) as info:
        read_rtstruct(path)
    msg = str(info.value)
    assert "slice 0, z=-200: contour 1 ('patient'): contour is self-intersecting" in msg
    assert msg.endswith("(RTSTRUCT ROI 'patient', contour 1)")


def test_not_an_rtstruct(tmp_path):
    ct = get_testdata_file("CT_small.dcm")
    with pytest.raises(InputError, match="not a DICOM RTSTRUCT"):
        read_rtstruct(ct)
    junk = tmp_path / "junk.dcm"
    junk.write_bytes(b"\x00" * 10)
    with pytest.raises(InputError):
        read_rtstruct(junk)
