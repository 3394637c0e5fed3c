"""Fixtures for the rendering tests: small synthetic volumes and a VTK error catcher."""

from __future__ import annotations

import pytest
from rendering_helpers import blob, smooth_tf

from slicefem.rendering.transfer import TransferFunction
from slicefem.volume import ImageVolume


@pytest.fixture(autouse=True)
def catch_vtk_errors(request):
    """Fail a test when VTK writes an error to its output window (like pyvista's
    ``catch_vtk_errors``). Tests that never load VTK are left alone."""
    try:
        from slicefem.rendering._vtk import capture_vtk_messages
    except ImportError:  # pragma: no cover
        yield
        return
    with capture_vtk_messages() as msgs:
        yield
    text = "\n".join(msgs)
    errors = [ln for ln in text.splitlines() if "ERROR" in ln.upper() and "error" in ln.lower()]
    if errors:
        pytest.fail("VTK reported errors:\n" + text[:2000])


@pytest.fixture
def blob_volume() -> ImageVolume:
    return blob()


@pytest.fixture
def tf() -> TransferFunction:
    return smooth_tf()
