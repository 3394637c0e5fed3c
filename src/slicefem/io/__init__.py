"""Readers and writers. Functions are imported from their modules on first use.

=====================  ==========================================  =====================
function               what                                        module
=====================  ==========================================  =====================
read_contours          any contour input by extension              ``io.contours``
write_contours         contour stack JSON (design §4.1)            ``io.contours``
read_rtstruct          DICOM RTSTRUCT → ContourStack               ``io.rtstruct``
read_label_volume      label volume → (labels, spacing, origin)    ``io.volumes``
contours_from_labels   label volume → ContourStack (marching sq.)  ``io.volumes``
read_mesh, write_mesh  TetMesh via meshio (patches, groups)        ``io.mesh``
=====================  ==========================================  =====================
"""

from __future__ import annotations

from slicefem._lazy import lazy_getattr

_LAZY = {
    "read_contours": "contours",
    "write_contours": "contours",
    "read_rtstruct": "rtstruct",
    "read_label_volume": "volumes",
    "write_label_volume": "volumes",
    "contours_from_labels": "volumes",
    "read_mesh": "mesh",
    "write_mesh": "mesh",
}

__all__ = sorted(_LAZY)


__getattr__ = lazy_getattr("slicefem.io", _LAZY)
