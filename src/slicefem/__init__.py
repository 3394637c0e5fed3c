"""slicefem: finite-element preprocessing from planar contours.

Contour stacks → Delaunay-based volumetric reconstruction (Nonato et al.) → FE-ready
tetrahedral meshes → linear elasticity → VTK rendering.

The heavy subpackages (:mod:`slicefem.meshing`, :mod:`slicefem.simulation`,
:mod:`slicefem.rendering`, :mod:`slicefem.io`) are imported on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

from slicefem._errors import (
    ContourError,
    InputError,
    InvalidMeshError,
    MeshingError,
    MissingDependencyError,
    SlicefemError,
    SlicefemWarning,
    VerificationError,
)
from slicefem.contours import ContourStack, Slice
from slicefem.mesh import TetMesh, TriSurface, check_mesh

__version__ = "0.1.0"

__all__ = [
    "ContourError",
    "ContourStack",
    "InputError",
    "InvalidMeshError",
    "MeshingError",
    "MissingDependencyError",
    "Slice",
    "SlicefemError",
    "SlicefemWarning",
    "TetMesh",
    "TriSurface",
    "VerificationError",
    "check_mesh",
]

_SUBPACKAGES = ("io", "meshing", "simulation", "rendering", "phantoms")


def __getattr__(name: str) -> Any:
    if name in _SUBPACKAGES:
        return importlib.import_module(f"slicefem.{name}")
    raise AttributeError(f"module 'slicefem' has no attribute {name!r}")
