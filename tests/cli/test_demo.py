"""The main job end to end (``slicefem demo --quick``): every stage's output and its figures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from slicefem.cli import main
from slicefem.io import read_mesh


@pytest.mark.slow
def test_demo_quick_runs_the_whole_pipeline(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    assert "verification PASSED" in capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    rec = report["reconstruction"]
    assert rec["verification"]["passed"]
    # The raw and the improved mesh have the same volume per label (geometry kept), close to
    # the analytic solid between the first and last slice.
    raw, fe = read_mesh(out / "tooth_raw.vtu"), read_mesh(out / "tooth.vtu")
    for label, v in raw.region_volumes().items():
        assert fe.region_volumes()[label] == pytest.approx(v, rel=1e-9)
        assert v == pytest.approx(report["input"]["analytic_volumes"][label], rel=0.1)
    assert set(fe.region_names.values()) == {"enamel", "dentin", "pulp"}
    # The supports carry the 200 N bite: reactions balance the applied load.
    sim = report["simulation"]
    applied = np.asarray(sim["applied_load_N"])
    np.testing.assert_allclose(applied, [0.0, 0.0, -200.0], atol=1e-8)
    total_reaction = np.sum([np.asarray(r) for r in sim["support_reactions_N"].values()], axis=0)
    np.testing.assert_allclose(total_reaction + applied, 0.0, atol=1e-6 * 200)
    assert 0 < sim["max_displacement_mm"] < 0.1
    for png in ("tooth_stress.png", "tooth_in_ct.png"):
        from PIL import Image

        img = np.asarray(Image.open(out / png).convert("RGB"), dtype=float)
        assert img.std() > 5.0  # a picture, not a blank frame
