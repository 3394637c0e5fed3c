"""VTK/pyvista are imported only in ``slicefem/rendering/`` (through ``_vtk.py``), and the
numpy renderers work without loading VTK at all."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[2] / "src" / "slicefem"
VTK_IMPORT = re.compile(r"^\s*(import|from)\s+(vtk|vtkmodules|pyvista)\b", re.M)


def test_vtk_is_imported_only_in_the_rendering_shim():
    offenders = []
    for f in SRC.rglob("*.py"):
        if VTK_IMPORT.search(f.read_text()):
            rel = f.relative_to(SRC).as_posix()
            if rel != "rendering/_vtk.py":
                offenders.append(rel)
    assert offenders == []


def test_numpy_renderers_do_not_load_vtk():
    code = (
        "import sys, numpy as np\n"
        "import slicefem.rendering as r\n"
        "from slicefem.volume import ImageVolume\n"
        "v = ImageVolume(np.random.default_rng(0).random((9, 9, 9)))\n"
        "tf = r.preset('bone').__class__([[0, 0, 0, 0], [1, 1, 1, 1]], [[0, 0], [1, 0.5]])\n"
        "cam = r.axis_camera(v.bounds, size=(8, 8))\n"
        "r.reference_render(v, tf, cam); r.dvrt_render(v, tf, cam)\n"
        "r.compare_images(np.zeros((2, 2)), np.zeros((2, 2)))\n"
        "assert not any(m.startswith(('vtkmodules', 'pyvista')) for m in sys.modules), 'VTK'\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
