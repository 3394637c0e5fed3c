"""The exported .inp solved by CalculiX gives our displacements (same mesh, same problem)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from slicefem.simulation import Load, Material, Support, box_mesh, solve_elasticity
from slicefem.simulation.calculix import run_calculix, write_inp

from .helpers import faces_where

pytestmark = [pytest.mark.needs_ccx,
              pytest.mark.skipif(shutil.which("ccx") is None, reason="CalculiX ccx not installed")]


@pytest.mark.parametrize(("element", "k"), [("P1", 2), ("P2", 2)])
def test_cantilever_tip_matches_calculix(element, k, tmp_path):
    """materials.md §1.3 beam 10 × 1 × 1, clamped, tip shear P = 1, E = 1000, ν = 0.3."""
    mesh = box_mesh((10 * k, k, k), size=(10.0, 1.0, 1.0))
    tip = faces_where(mesh, lambda p: p[:, 0] > 10 - 1e-9)
    res = solve_elasticity(mesh, Material(1000.0, 0.3),
                           [Support(faces=faces_where(mesh, lambda p: p[:, 0] < 1e-9))],
                           [Load("force", [0, 0, -1.0], faces=tip)], element=element,
                           solver="cholmod")
    ours = -res.displacement[np.unique(tip), 2].mean()
    if element == "P1":
        assert ours == pytest.approx(2.03052, rel=1e-5)  # the five codes of §1.3
    else:
        assert ours == pytest.approx(3.98644, rel=1e-5)
    u_ccx = run_calculix(res, tmp_path)
    theirs = -u_ccx[np.unique(tip), 2].mean()
    assert theirs == pytest.approx(ours, rel=1e-5)
    peak = np.abs(res.node_displacement).max()
    assert np.abs(u_ccx - res.node_displacement).max() <= 1e-5 * peak
    text = write_inp(res, tmp_path / "beam.inp").read_text()
    assert ("C3D10" if element == "P2" else "C3D4") in text
