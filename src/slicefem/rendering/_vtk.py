"""The one place slicefem imports VTK (like pyvista's ``core/_vtk_core.py``).

Everything offscreen: on machines without X, VTK's default window factory warns about the X
server and falls back to EGL; we ask for an EGL window directly when there is no display.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import numpy as np

# isort: off
import vtkmodules.vtkInteractionStyle  # noqa: F401  (registers factories)
import vtkmodules.vtkRenderingFreeType  # noqa: F401
import vtkmodules.vtkRenderingOpenGL2  # noqa: F401
import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: F401
from vtkmodules.util import numpy_support
from vtkmodules.vtkCommonColor import vtkNamedColors  # noqa: F401
from vtkmodules.vtkCommonCore import (
    vtkFloatArray,
    vtkIdTypeArray,
    vtkLookupTable,
    vtkOutputWindow,
    vtkPoints,
    vtkStringOutputWindow,
)
from vtkmodules.vtkCommonDataModel import (
    VTK_TETRA,
    vtkCellArray,
    vtkImageData,
    vtkPiecewiseFunction,
    vtkPlane,
    vtkPlaneCollection,
    vtkPolyData,
    vtkUnstructuredGrid,
)
from vtkmodules.vtkFiltersCore import vtkPolyDataNormals  # noqa: F401
from vtkmodules.vtkFiltersGeneral import vtkClipDataSet, vtkTableBasedClipDataSet  # noqa: F401
from vtkmodules.vtkFiltersGeometry import vtkDataSetSurfaceFilter
from vtkmodules.vtkIOExport import vtkGLTFExporter, vtkVRMLExporter, vtkX3DExporter  # noqa: F401
from vtkmodules.vtkIOImage import vtkPNGWriter  # noqa: F401
from vtkmodules.vtkRenderingAnnotation import vtkScalarBarActor
from vtkmodules.vtkRenderingCore import (
    vtkActor,
    vtkColorTransferFunction,
    vtkDataSetMapper,
    vtkPolyDataMapper,
    vtkRenderer,
    vtkRenderWindow,
    vtkVolume,
    vtkVolumeProperty,
    vtkWindowToImageFilter,
)
from vtkmodules.vtkRenderingVolume import (
    vtkFixedPointVolumeRayCastMapper,
    vtkGPUVolumeRayCastMapper,
    vtkMultiVolume,
)
# isort: on

try:  # VTK built with EGL (the PyPI wheels are)
    from vtkmodules.vtkRenderingOpenGL2 import vtkEGLRenderWindow
except ImportError:  # pragma: no cover
    vtkEGLRenderWindow = None

__all__ = [
    "VTK_TETRA", "capture_vtk_messages", "image_data_from_array", "new_render_window",
    "numpy_support", "read_window", "vtkActor", "vtkCellArray", "vtkColorTransferFunction",
    "vtkDataSetMapper", "vtkDataSetSurfaceFilter", "vtkFixedPointVolumeRayCastMapper",
    "vtkFloatArray", "vtkGLTFExporter", "vtkGPUVolumeRayCastMapper", "vtkIdTypeArray",
    "vtkImageData", "vtkLookupTable", "vtkMultiVolume", "vtkPiecewiseFunction", "vtkPlane",
    "vtkPlaneCollection", "vtkPoints", "vtkPolyData", "vtkPolyDataMapper", "vtkRenderer",
    "vtkScalarBarActor", "vtkTableBasedClipDataSet", "vtkUnstructuredGrid", "vtkVRMLExporter",
    "vtkVolume", "vtkVolumeProperty", "vtkWindowToImageFilter", "vtkX3DExporter",
    "vtk_version",
]


def vtk_version() -> str:
    from vtkmodules.vtkCommonCore import vtkVersion
    return vtkVersion.GetVTKVersion()


def new_render_window(size: tuple[int, int], *, alpha: bool = True, multisamples: int = 0):
    """An offscreen render window of ``size = (height, width)``."""
    if vtkEGLRenderWindow is not None and not os.environ.get("DISPLAY"):
        rw = vtkEGLRenderWindow()
    else:  # pragma: no cover - machines with a display
        rw = vtkRenderWindow()
    rw.SetOffScreenRendering(1)
    rw.SetMultiSamples(multisamples)
    if alpha:
        rw.SetAlphaBitPlanes(1)
    rw.SetSize(int(size[1]), int(size[0]))
    return rw


def read_window(rw, *, depth: bool = False):
    """RGBA float image (h, w, 4) in [0, 1] with row 0 at the top, and optionally the
    z-buffer (h, w) in [0, 1]."""
    w2i = vtkWindowToImageFilter()
    w2i.SetInput(rw)
    w2i.SetInputBufferTypeToRGBA()
    w2i.ReadFrontBufferOff()
    w2i.Update()
    img = w2i.GetOutput()
    nx, ny, _ = img.GetDimensions()
    arr = numpy_support.vtk_to_numpy(img.GetPointData().GetScalars()).reshape(ny, nx, -1)
    rgba = arr[::-1].astype(np.float64) / 255.0
    if not depth:
        return rgba, None
    w2z = vtkWindowToImageFilter()
    w2z.SetInput(rw)
    w2z.SetInputBufferTypeToZBuffer()
    w2z.ReadFrontBufferOff()
    w2z.Update()
    z = numpy_support.vtk_to_numpy(w2z.GetOutput().GetPointData().GetScalars())
    return rgba, z.reshape(ny, nx)[::-1].astype(np.float64)


def image_data_from_array(values: np.ndarray, spacing, origin, name: str = "values"):
    """vtkImageData with point scalars ``values`` (nx, ny, nz[, c]) (x fastest in VTK)."""
    vals = np.asarray(values)
    nc = 1 if vals.ndim == 3 else vals.shape[3]
    img = vtkImageData()
    img.SetDimensions(*(int(s) for s in vals.shape[:3]))
    img.SetSpacing(*(float(s) for s in spacing))
    img.SetOrigin(*(float(s) for s in origin))
    if nc == 1:
        flat = vals.ravel(order="F")
    else:
        flat = vals.transpose(2, 1, 0, 3).reshape(-1, nc)
    if flat.dtype not in (np.uint8, np.int16, np.uint16, np.float32):
        flat = flat.astype(np.float32)
    arr = numpy_support.numpy_to_vtk(np.ascontiguousarray(flat), deep=True)
    arr.SetName(name)
    img.GetPointData().SetScalars(arr)
    return img


@contextlib.contextmanager
def capture_vtk_messages() -> Iterator[list[str]]:
    """Collect what VTK writes to its output window (errors and warnings) while the block
    runs; yields a list filled on exit with the message text (empty when quiet)."""
    previous = vtkOutputWindow.GetInstance()
    sow = vtkStringOutputWindow()
    vtkOutputWindow.SetInstance(sow)
    out: list[str] = []
    try:
        yield out
    finally:
        vtkOutputWindow.SetInstance(previous)
        text = sow.GetOutput()
        if text:
            out.append(text)
