"""CT/CBCT volumes without VTK: DICOM series (pydicom), NIfTI (nibabel), NRRD (pynrrd) and
InVesalius ``.inv3`` projects.

All readers return an :class:`~slicefem.volume.ImageVolume` with ``values[i, j, k]`` at
``origin + spacing * (i, j, k)`` (x fastest in VTK order), in Hounsfield units where the file
says how (DICOM rescale slope/intercept, NIfTI scl_slope/scl_inter).

``.inv3`` is a tar.gz holding ``main.plist`` (shape (nz, ny, nx), dtype, spacing) and the raw
``matrix.dat``; InVesalius stores rows top-down, so y is flipped to make the volume line up
with the project's surfaces (e.g. Debian's ``invesalius-examples`` ``Cranium.inv3``,
256×256×108 at 0.957×0.957×1.5 mm; GPL-2 data, never bundled).
"""

from __future__ import annotations

import os
import plistlib
import tarfile
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from slicefem._errors import InputError, MissingDependencyError
from slicefem.volume import ImageVolume

__all__ = ["CT_SUFFIXES", "INVESALIUS_CRANIUM", "read_ct", "read_dicom_series", "read_inv3",
           "read_nifti", "read_nrrd", "threshold_volume"]

INVESALIUS_CRANIUM = Path("/usr/share/doc/invesalius-examples/examples/Cranium.inv3")
CT_SUFFIXES = (".inv3", ".nii", ".nii.gz", ".nrrd", ".nhdr", ".dcm")


def _suffix(path: Path) -> str:
    name = path.name.lower()
    for s in (".nii.gz", ".inv3", ".nii", ".nrrd", ".nhdr", ".dcm"):
        if name.endswith(s):
            return s
    return path.suffix.lower()


def read_ct(path: str | os.PathLike[str]) -> ImageVolume:
    """Read a CT/CBCT volume by extension (a directory is a DICOM series).

    Raises
    ------
    FileNotFoundError
    InputError
        Unknown extension or unreadable content.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file or directory")
    if p.is_dir():
        return read_dicom_series(p)
    s = _suffix(p)
    if s == ".inv3":
        return read_inv3(p)
    if s in (".nii", ".nii.gz"):
        return read_nifti(p)
    if s in (".nrrd", ".nhdr"):
        return read_nrrd(p)
    if s == ".dcm":
        return read_dicom_series(p.parent)
    raise InputError(f"{p}: unknown CT volume type {s!r}; expected a DICOM directory or one "
                     f"of {', '.join(CT_SUFFIXES)}")


def read_inv3(path: str | os.PathLike[str]) -> ImageVolume:
    """Read the image of an InVesalius 3 project (``.inv3``), y flipped (see module doc)."""
    p = Path(path)
    try:
        with tarfile.open(p, "r:*") as tar:
            members = {Path(m.name).name: m for m in tar.getmembers() if m.isfile()}
            if "main.plist" not in members:
                raise InputError(f"{p}: not an InVesalius project (no main.plist)")
            main = plistlib.loads(tar.extractfile(members["main.plist"]).read())
            mat = main["matrix"]
            raw = tar.extractfile(members[mat["filename"]]).read()
    except (tarfile.TarError, KeyError, plistlib.InvalidFileException) as err:
        raise InputError(f"{p}: cannot read InVesalius project: {err}") from err
    shape = tuple(int(s) for s in mat["shape"])            # (nz, ny, nx)
    dtype = np.dtype(mat.get("dtype", "int16")).newbyteorder("<")
    n = int(np.prod(shape)) * dtype.itemsize
    if len(raw) < n:
        raise InputError(f"{p}: matrix.dat holds {len(raw)} bytes, expected {n} for {shape}")
    arr = np.frombuffer(raw[len(raw) - n:], dtype=dtype).reshape(shape)
    values = np.ascontiguousarray(arr.transpose(2, 1, 0)[:, ::-1, :]).astype(np.int16)
    sp = np.asarray(main.get("spacing", (1.0, 1.0, 1.0)), dtype=float)
    return ImageVolume(values, sp, np.zeros(3), "HU",
                       {"source": str(p), "format": "inv3", "modality": main.get("modality"),
                        "description": main.get("name"), "y_flipped": True,
                        "window": (main.get("window_level"), main.get("window_width"))})


def read_nifti(path: str | os.PathLike[str]) -> ImageVolume:
    """Read a NIfTI volume (reoriented to the closest canonical RAS axes)."""
    try:
        import nibabel as nib
    except ImportError as err:  # pragma: no cover
        raise MissingDependencyError("reading NIfTI needs nibabel (pip install nibabel)") from err
    p = Path(path)
    try:
        img = nib.as_closest_canonical(nib.load(str(p)))
    except Exception as err:  # nibabel raises many kinds
        raise InputError(f"{p}: cannot read NIfTI: {err}") from err
    data = np.asarray(img.dataobj)
    slope, inter = img.header.get_slope_inter()
    if slope is not None and (slope != 1 or (inter or 0) != 0):
        data = data * slope + (inter or 0)
    if data.ndim == 4 and data.shape[3] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise InputError(f"{p}: expected a 3D image; got shape {data.shape}")
    zooms = np.asarray(img.header.get_zooms()[:3], dtype=float)
    return ImageVolume(data, zooms, np.asarray(img.affine[:3, 3], float), "HU",
                       {"source": str(p), "format": "nifti"})


def read_nrrd(path: str | os.PathLike[str]) -> ImageVolume:
    """Read an NRRD volume (axis-aligned 'space directions' or 'spacings')."""
    import nrrd
    p = Path(path)
    try:
        data, hdr = nrrd.read(str(p))
    except Exception as err:
        raise InputError(f"{p}: cannot read NRRD: {err}") from err
    if data.ndim != 3:
        raise InputError(f"{p}: expected a 3D image; got shape {data.shape}")
    if "space directions" in hdr and hdr["space directions"] is not None:
        dirs = np.asarray(hdr["space directions"], dtype=float)
        sp = np.linalg.norm(dirs, axis=1)
        off = dirs - np.diag(np.diag(dirs))
        if np.abs(off).max() > 1e-6 * sp.max():
            raise InputError(f"{p}: only axis-aligned NRRD volumes are supported")
        sign = np.sign(np.diag(dirs))
        for ax in range(3):
            if sign[ax] < 0:
                data = np.flip(data, ax)
        origin = np.asarray(hdr.get("space origin", np.zeros(3)), float)
        origin = origin + np.where(sign < 0, np.diag(dirs) * (np.array(data.shape) - 1), 0)
    else:
        sp = np.asarray(hdr.get("spacings", (1.0, 1.0, 1.0)), dtype=float)
        origin = np.zeros(3)
    return ImageVolume(data, sp, origin, "HU", {"source": str(p), "format": "nrrd"})


def read_dicom_series(directory: str | os.PathLike[str]) -> ImageVolume:
    """Read the CT/CBCT image series of a directory (the largest series if several), slices
    sorted along their normal, rescaled to HU."""
    import pydicom
    d = Path(directory)
    series: dict[str, list] = {}
    for f in sorted(d.iterdir()):
        if not f.is_file():
            continue
        try:
            ds = pydicom.dcmread(str(f), stop_before_pixels=False)
        except Exception:  # not DICOM
            continue
        if "PixelData" not in ds or "ImagePositionPatient" not in ds:
            continue
        series.setdefault(str(getattr(ds, "SeriesInstanceUID", "")), []).append(ds)
    if not series:
        raise InputError(f"{d}: no DICOM image slices with positions found")
    slices = max(series.values(), key=len)
    ori = np.asarray(getattr(slices[0], "ImageOrientationPatient", [1, 0, 0, 0, 1, 0]), float)
    row, col = ori[:3], ori[3:]
    if not (np.allclose(np.abs(row), [1, 0, 0], atol=1e-4)
            and np.allclose(np.abs(col), [0, 1, 0], atol=1e-4)):
        raise InputError(f"{d}: only axial, axis-aligned DICOM series are supported "
                         f"(ImageOrientationPatient {ori.tolist()})")
    normal = np.cross(row, col)
    pos = np.array([np.asarray(s.ImagePositionPatient, float) for s in slices])
    order = np.argsort(pos @ normal)
    slices = [slices[i] for i in order]
    pos = pos[order]
    arrs = []
    for s in slices:
        a = s.pixel_array.astype(np.float64)
        a = a * float(getattr(s, "RescaleSlope", 1.0)) + float(getattr(s, "RescaleIntercept", 0.0))
        arrs.append(a.T)                           # (rows, cols) -> (x = col, y = row)
    values = np.stack(arrs, axis=-1)
    ps = np.asarray(slices[0].PixelSpacing, float)  # (row spacing, column spacing)
    dz = float(np.median(np.diff(pos @ normal))) if len(slices) > 1 else float(
        getattr(slices[0], "SliceThickness", 1.0))
    if dz <= 0:
        raise InputError(f"{d}: slices share a position")
    if np.allclose(values, np.round(values)) and values.min() >= -32768 and values.max() < 32768:
        values = values.astype(np.int16)
    return ImageVolume(values, np.array([ps[1], ps[0], dz]), pos[0].copy(), "HU",
                       {"source": str(d), "format": "dicom", "n_slices": len(slices),
                        "modality": str(getattr(slices[0], "Modality", ""))})


def threshold_volume(volume: ImageVolume, lo: float, hi: float = np.inf, *,
                     largest_component: bool = True, seed: tuple[int, int, int] | None = None,
                     name: str = "label") -> ImageVolume:
    """Label volume (uint8, 1 = inside) of ``lo <= value <= hi``; optionally only the
    connected component containing ``seed`` (voxel index) or the largest one."""
    v = np.asarray(volume.values)
    mask = (v >= lo) & (v <= hi)
    if largest_component or seed is not None:
        lab, n = ndimage.label(mask)
        if n > 0:
            if seed is not None:
                keep = lab[seed]
                mask = lab == keep if keep else np.zeros_like(mask)
            else:
                sizes = np.bincount(lab.ravel())[1:]
                mask = lab == (int(np.argmax(sizes)) + 1)
    out: NDArray = mask.astype(np.uint8)
    return ImageVolume(out, volume.spacing, volume.origin, name,
                       {"threshold": (lo, hi), "source": volume.meta.get("source")})
