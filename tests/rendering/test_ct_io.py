"""CT/CBCT loaders (no VTK): NIfTI, NRRD, DICOM series, InVesalius .inv3 (synthetic and,
when installed, Debian's Cranium.inv3)."""

from __future__ import annotations

import io
import plistlib
import tarfile

import numpy as np
import pytest

from slicefem._errors import InputError
from slicefem.io.ct import INVESALIUS_CRANIUM, read_ct, threshold_volume


@pytest.fixture
def ct(rng):
    return rng.integers(-1000, 2000, size=(6, 5, 4)).astype(np.int16)


def test_nifti_round_trip(tmp_path, ct):
    nib = pytest.importorskip("nibabel")
    aff = np.diag([0.5, 0.6, 1.5, 1.0])
    aff[:3, 3] = [10.0, -4.0, 2.0]
    nib.save(nib.Nifti1Image(ct, aff), tmp_path / "ct.nii.gz")
    v = read_ct(tmp_path / "ct.nii.gz")
    np.testing.assert_array_equal(v.values, ct)
    np.testing.assert_allclose(v.spacing, [0.5, 0.6, 1.5])
    np.testing.assert_allclose(v.origin, [10.0, -4.0, 2.0])


def test_nrrd_round_trip_with_flipped_axis(tmp_path, ct):
    nrrd = pytest.importorskip("nrrd")
    hdr = {"space": "left-posterior-superior",
           "space directions": np.diag([0.5, -0.6, 1.5]), "space origin": np.array([1.0, 2.0, 3.0])}
    nrrd.write(str(tmp_path / "ct.nrrd"), ct, hdr)
    v = read_ct(tmp_path / "ct.nrrd")
    np.testing.assert_array_equal(v.values, ct[:, ::-1, :])
    np.testing.assert_allclose(v.spacing, [0.5, 0.6, 1.5])
    # the flipped axis now increases from the far end: origin y = 2 - 0.6 * 4
    np.testing.assert_allclose(v.origin, [1.0, 2.0 - 0.6 * 4, 3.0])


def _write_dicom_series(folder, ct, spacing=(0.7, 0.8), dz=1.25, z0=-5.0):
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid
    series = generate_uid()
    order = [2, 0, 3, 1]                       # written out of order on purpose
    for k in order:
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = CTImageStorage
        meta.MediaStorageSOPInstanceUID = generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = Dataset()
        ds.file_meta = meta
        ds.SOPClassUID = CTImageStorage
        ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
        ds.SeriesInstanceUID = series
        ds.Modality = "CT"
        ds.Rows, ds.Columns = ct.shape[1], ct.shape[0]
        ds.PixelSpacing = [spacing[1], spacing[0]]          # row spacing (y), column (x)
        ds.ImagePositionPatient = [0.0, 0.0, z0 + dz * k]
        ds.ImageOrientationPatient = [1, 0, 0, 0, 1, 0]
        ds.BitsAllocated, ds.BitsStored, ds.HighBit = 16, 16, 15
        ds.PixelRepresentation = 0
        ds.SamplesPerPixel = 1
        ds.PhotometricInterpretation = "MONOCHROME2"
        ds.RescaleSlope, ds.RescaleIntercept = 1.0, -1024.0
        ds.PixelData = (ct[:, :, k].T.astype(np.int32) + 1024).astype(np.uint16).tobytes()
        ds.save_as(str(folder / f"im{k}.dcm"), enforce_file_format=True)


def test_dicom_series_sorted_and_rescaled(tmp_path, ct):
    pytest.importorskip("pydicom")
    _write_dicom_series(tmp_path, ct)
    (tmp_path / "notes.txt").write_text("not dicom")
    v = read_ct(tmp_path)
    np.testing.assert_array_equal(v.values, ct)
    np.testing.assert_allclose(v.spacing, [0.7, 0.8, 1.25])
    np.testing.assert_allclose(v.origin, [0.0, 0.0, -5.0])
    assert v.meta["n_slices"] == 4


def _inv3(path, matrix_zyx, spacing=(0.9, 0.9, 1.5)):
    main = {"matrix": {"dtype": "int16", "filename": "matrix.dat",
                       "shape": list(matrix_zyx.shape)},
            "spacing": list(spacing), "modality": "CT", "name": "synthetic"}
    with tarfile.open(path, "w:gz") as tar:
        for name, data in (("main.plist", plistlib.dumps(main)),
                           ("matrix.dat", matrix_zyx.astype("<i2").tobytes())):
            info = tarfile.TarInfo(f"tmpdir/{name}")
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))


def test_inv3_synthetic_layout_and_y_flip(tmp_path, ct):
    zyx = np.ascontiguousarray(ct.transpose(2, 1, 0))
    _inv3(tmp_path / "p.inv3", zyx)
    v = read_ct(tmp_path / "p.inv3")
    assert v.shape == ct.shape
    np.testing.assert_array_equal(v.values, ct[:, ::-1, :])
    np.testing.assert_allclose(v.spacing, [0.9, 0.9, 1.5])
    assert v.meta["y_flipped"] is True


def test_bad_inputs(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_ct(tmp_path / "missing.nii")
    (tmp_path / "a.xyz").write_text("x")
    with pytest.raises(InputError, match="unknown CT volume type"):
        read_ct(tmp_path / "a.xyz")
    (tmp_path / "b.inv3").write_bytes(b"not a tar")
    with pytest.raises(InputError, match="InVesalius"):
        read_ct(tmp_path / "b.inv3")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no DICOM"):
        read_ct(tmp_path / "empty")


def test_threshold_keeps_the_largest_component():
    from slicefem.volume import ImageVolume
    a = np.zeros((20, 20, 20))
    a[2:5, 2:5, 2:5] = 2000
    a[10:18, 10:18, 10:18] = 2000
    lab = threshold_volume(ImageVolume(a), 1000)
    assert lab.values.sum() == 8 ** 3
    seeded = threshold_volume(ImageVolume(a), 1000, seed=(3, 3, 3))
    assert seeded.values.sum() == 27


@pytest.mark.needs_invesalius
@pytest.mark.skipif(not INVESALIUS_CRANIUM.exists(),
                    reason="Debian package invesalius-examples is not installed "
                    f"({INVESALIUS_CRANIUM} missing)")
def test_cranium_inv3_reads_as_documented():
    v = read_ct(INVESALIUS_CRANIUM)
    assert v.shape == (256, 256, 108)
    np.testing.assert_allclose(v.spacing, [0.957031, 0.957031, 1.5], atol=1e-5)
    assert v.values.dtype == np.int16
    assert -1100 <= v.values.min() <= -1000 and v.values.max() > 2500   # air .. teeth
    # bone occupies a plausible share of the head
    assert 0.01 < (v.values > 300).mean() < 0.2
