"""The reconstruction (Nonato et al.) and everything that makes a mesh FE-ready.

Functions are imported from their modules on first use:

- :func:`reconstruct` (``meshing.reconstruct``): ContourStack → slice-exact, manifold TetMesh.
- :func:`verify` (``meshing.verify``): the properties P1–P11 of a mesh against its stack.
- :func:`tet_quality` (``meshing.quality``): per-tet quality measures.
- :func:`improve` (``meshing.improve``): better shapes, geometry kept.

The first three share their module's name, so they are imported eagerly: a lazy name would
be shadowed by the submodule as soon as the submodule is imported.
"""

from __future__ import annotations

from slicefem._lazy import lazy_getattr
from slicefem.meshing.improve import improve
from slicefem.meshing.reconstruct import reconstruct
from slicefem.meshing.verify import verify

_LAZY = {
    "tet_quality": "quality",
    "quality_summary": "quality",
    "boundary_patches": "patches",
}

__all__ = sorted([*_LAZY, "improve", "reconstruct", "verify"])


__getattr__ = lazy_getattr("slicefem.meshing", _LAZY)
