"""The reconstruction (Nonato et al.) and everything that makes a mesh FE-ready.

Functions are imported from their modules on first use:

- :func:`reconstruct` (``meshing.reconstruct``): ContourStack → slice-exact, manifold TetMesh.
- :func:`verify` (``meshing.verify``): the properties P1–P11 of a mesh against its stack.
- :func:`tet_quality` (``meshing.quality``): per-tet quality measures.
- :func:`improve` (``meshing.improve``): better shapes, geometry kept.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "reconstruct": "reconstruct",
    "verify": "verify",
    "tet_quality": "quality",
    "quality_summary": "quality",
    "improve": "improve",
    "boundary_patches": "patches",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"slicefem.meshing.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'slicefem.meshing' has no attribute {name!r}")
