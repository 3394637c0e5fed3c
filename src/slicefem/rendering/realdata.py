"""Real CT in a scene: a thresholded tooth segmented from a CT, reconstructed (or, when the
reconstruction does not pass its verification, a marching-cubes surface), shown with the CT
rendered by the bone/teeth presets and clipped.

Used by the real-data tests and the documentation pictures (Debian's
``invesalius-examples`` ``Cranium.inv3``, GPL-2 data: read at run time, never bundled).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slicefem.io.ct import threshold_volume
from slicefem.mesh import TetMesh, TriSurface
from slicefem.volume import ImageVolume

__all__ = ["CRANIUM_TOOTH_ROI", "SegmentedTooth", "marching_cubes_surface", "segment_tooth"]

# A molar crown of Cranium.inv3 (voxel index box, after the y flip): found by thresholding
# at 1700 HU, the second-largest component.
CRANIUM_TOOTH_ROI = (slice(148, 168), slice(66, 86), slice(0, 14))


@dataclass(frozen=True)
class SegmentedTooth:
    """The tooth geometry and how it was obtained."""

    geometry: TetMesh | TriSurface
    method: str            # "reconstruction" or "marching cubes"
    note: str
    label: ImageVolume


def marching_cubes_surface(label: ImageVolume, level: float = 0.5) -> TriSurface:
    """Outward-oriented marching-cubes surface of a label volume (padded, so closed)."""
    from skimage.measure import marching_cubes
    vals = np.pad(np.asarray(label.values, float), 1)
    verts, faces, _, _ = marching_cubes(vals, level, spacing=tuple(label.spacing))
    verts = verts - label.spacing + label.origin
    faces = faces.astype(np.int64)
    p = verts[faces]
    signed = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0
    if signed < 0:
        faces = faces[:, [0, 2, 1]]
    return TriSurface(verts, faces)


def segment_tooth(ct: ImageVolume, roi=CRANIUM_TOOTH_ROI, threshold: float = 1500.0
                  ) -> SegmentedTooth:
    """Threshold ``ct`` inside the voxel box ``roi`` (largest component), take contours
    per slice (``slicefem.io.contours_from_labels``) and reconstruct a tet mesh
    (``slicefem.meshing.reconstruct``, verified). Falls back to a marching-cubes surface of
    the threshold when those modules are missing or the verification fails; ``method`` and
    ``note`` say which happened."""
    sl = tuple(roi)
    start = np.array([s.start or 0 for s in sl])
    crop = ImageVolume(np.asarray(ct.values)[sl], ct.spacing, ct.origin + ct.spacing * start,
                       ct.name)
    label = threshold_volume(crop, threshold)
    try:
        from slicefem.io.volumes import contours_from_labels
        from slicefem.meshing.reconstruct import reconstruct
    except ImportError as err:
        return SegmentedTooth(marching_cubes_surface(label), "marching cubes",
                              f"reconstruction unavailable ({err})", label)
    try:
        stack = contours_from_labels(label, labels={"tooth": 1})
        rec = reconstruct(stack)
        return SegmentedTooth(rec.mesh, "reconstruction",
                              f"{len(stack.slices)} slices, verified", label)
    except Exception as err:  # a failed verification or reconstruction: say so, draw MC
        return SegmentedTooth(marching_cubes_surface(label), "marching cubes",
                              f"reconstruction failed: {type(err).__name__}: "
                              f"{str(err)[:160]}", label)
