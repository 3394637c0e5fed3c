"""DICOM RTSTRUCT structure sets → :class:`~slicefem.contours.ContourStack` (pydicom).

One label per ROI (its ``ROIName``); only ``CLOSED_PLANAR`` contours are read (``POINT``
and ``OPEN_*`` contours of unselected ROIs are skipped). Contours of one ROI that nest are
holes and islands by the even-odd rule; ROIs nest as labels (inner wins), as in design §4.1.
Contours must lie in axial planes (constant patient z); contours of all ROIs at the same
height (to ``z_tolerance``) form one slice.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from slicefem._errors import ContourError, InputError
from slicefem.contours import ContourStack

__all__ = ["read_rtstruct", "rtstruct_rois"]


def _dataset(path: Path):  # noqa: ANN202
    import pydicom
    from pydicom.errors import InvalidDicomError

    try:
        ds = pydicom.dcmread(str(path), force=True)
    except (InvalidDicomError, OSError, ValueError, EOFError) as err:
        raise InputError(f"{path}: not a readable DICOM file ({err})") from None
    if ds.get("Modality") != "RTSTRUCT" or "ROIContourSequence" not in ds:
        raise InputError(f"{path}: not a DICOM RTSTRUCT (Modality "
                         f"{ds.get('Modality')!r}, no ROIContourSequence)")
    return ds


def rtstruct_rois(path: str | os.PathLike[str]) -> dict[int, str]:
    """ROI number → name of the structure set in ``path``."""
    ds = _dataset(Path(path))
    return {int(r.ROINumber): str(r.ROIName) for r in ds.get("StructureSetROISequence", [])}


def read_rtstruct(path: str | os.PathLike[str], rois: Sequence[str] | None = None, *,
                  z_tolerance: float = 1e-3) -> ContourStack:
    """Read the closed planar contours of an RTSTRUCT file.

    Parameters
    ----------
    path : path-like
    rois : sequence of str, optional
        ROI names to read, in region-id order; default every ROI with closed planar
        contours, in file order.
    z_tolerance : float, default: 1e-3
        Largest z spread (mm) of the points of one contour, and the distance under which
        two contour heights are one slice.

    Returns
    -------
    ContourStack
        Labels are ROI names; ``units`` is ``"mm"`` (DICOM patient coordinates).

    Raises
    ------
    InputError
        For a file that is not an RTSTRUCT or an unknown ROI name.
    ContourError
        For a non-planar or non-axial contour, or any invalid contour, naming the ROI and
        its contour number in the file as well as the slice.

    Examples
    --------
    >>> from pydicom.data import get_testdata_file
    >>> st = read_rtstruct(get_testdata_file("rtstruct.dcm"))
    >>> st.labels, st.n_slices
    (('patient',), 3)
    """
    p = Path(path)
    src = str(p)
    ds = _dataset(p)
    names = {int(r.ROINumber): str(r.ROIName) for r in ds.get("StructureSetROISequence", [])}
    found: dict[str, list[tuple[int, np.ndarray]]] = {}
    for rc in ds.ROIContourSequence:
        num = int(rc.ReferencedROINumber)
        name = names.get(num, f"ROI {num}")
        for ci, c in enumerate(rc.get("ContourSequence", [])):
            if str(c.get("ContourGeometricType", "")) != "CLOSED_PLANAR":
                continue
            data = np.asarray(c.ContourData, dtype=np.float64)
            if data.size % 3:
                raise ContourError(f"ContourData has {data.size} values, not x,y,z triplets "
                                   f"(ROI {num} '{name}', contour {ci})", file=src,
                                   label=name)
            found.setdefault(name, []).append((ci, data.reshape(-1, 3)))
    if rois is None:
        rois = list(found)
        if not rois:
            raise ContourError("no CLOSED_PLANAR contour in the structure set", file=src)
    else:
        rois = [str(r) for r in rois]
        unknown = [r for r in rois if r not in found]
        if unknown:
            have = ", ".join(repr(n) for n in names.values())
            raise InputError(f"{src}: ROI {', '.join(map(repr, unknown))} has no closed "
                             f"planar contours; the structure set has {have}")
    items = []  # (z, roi, file contour index, (k, 2) points)
    for roi in rois:
        for ci, pts in found[roi]:
            zmin, zmax = float(pts[:, 2].min()), float(pts[:, 2].max())
            if zmax - zmin > z_tolerance:
                k = int(np.argmax(np.abs(pts[:, 2] - pts[0, 2])))
                raise ContourError(
                    f"contour is not planar in z: point {k} at ({pts[k, 0]:g}, "
                    f"{pts[k, 1]:g}, {pts[k, 2]:g}) but point 0 at z={pts[0, 2]:g} "
                    f"(z spread {zmax - zmin:g} > {z_tolerance:g}; "
                    f"RTSTRUCT ROI '{roi}', contour {ci})",
                    file=src, z=float(pts[0, 2]), label=roi)
            items.append((0.5 * (zmin + zmax), roi, ci, pts[:, :2]))
    items.sort(key=lambda t: t[0])
    zs: list[float] = []
    loops: list[list[np.ndarray]] = []
    labels: list[list[str]] = []
    origin: list[list[tuple[str, int]]] = []
    for z, roi, ci, pts in items:
        if not zs or z - zs[-1] > z_tolerance:
            zs.append(z)
            loops.append([])
            labels.append([])
            origin.append([])
        loops[-1].append(pts)
        labels[-1].append(roi)
        origin[-1].append((roi, ci))
    try:
        return ContourStack.from_arrays(zs, loops, labels, units="mm", label_order=rois,
                                        source=src)
    except ContourError as err:
        if err.slice_index is not None and err.contour_index is not None:
            roi, ci = origin[err.slice_index][err.contour_index]
            msg = f"{err.message} (RTSTRUCT ROI '{roi}', contour {ci})"
            raise ContourError(msg, file=err.file, slice_index=err.slice_index, z=err.z,
                               contour_index=err.contour_index, label=err.label) from None
        raise
