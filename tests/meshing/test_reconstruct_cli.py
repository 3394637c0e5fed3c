"""The ``slicefem reconstruct`` command, run in-process."""

from __future__ import annotations

import json

import numpy as np
import pytest

from slicefem.cli import main
from slicefem.contours import ContourStack


def circle(r=1.0, n=24, cx=0.0):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.c_[cx + r * np.cos(t), r * np.sin(t)]


@pytest.fixture
def stack_json(tmp_path):
    doc = {"units": "mm", "slices": [
        {"z": z, "contours": [{"label": "outer", "points": circle(1.0).tolist()},
                              {"label": "inner", "points": circle(0.5, 16).tolist()}]}
        for z in (0.0, 0.5, 1.0)]}
    p = tmp_path / "stack.json"
    p.write_text(json.dumps(doc))
    return p


def test_writes_mesh_and_report(stack_json, tmp_path, capsys):
    out, rep = tmp_path / "m.vtu", tmp_path / "r.json"
    assert main(["reconstruct", str(stack_json), "-o", str(out), "--report", str(rep),
                 "--no-progress"]) == 0
    assert out.exists()
    doc = json.loads(rep.read_text())
    assert doc["labels"] == {"outer": 1, "inner": 2}
    assert doc["verification"]["passed"] is True
    assert doc["tets"] > 0 and "times" in doc
    import meshio

    m = meshio.read(out)
    region = np.concatenate([d for d in m.cell_data["region"]])
    assert set(np.unique(region)) == {1, 2}
    assert "verification: PASSED" in capsys.readouterr().out


def test_labels_and_tolerance(stack_json, tmp_path):
    out = tmp_path / "m.msh"
    assert main(["reconstruct", str(stack_json), "-o", str(out), "--labels", "inner",
                 "--tolerance", "0.01", "--no-verify", "--no-progress"]) == 0
    assert out.exists()


def test_bad_input_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"slices": [{"z": 0, "contours": [{"points": [[0, 0], [1, 1]]}]}]}))
    assert main(["reconstruct", str(bad), "-o", str(tmp_path / "m.vtu")]) == 2
    assert main(["reconstruct", str(tmp_path / "missing.json"), "-o",
                 str(tmp_path / "m.vtu")]) == 2
    assert not (tmp_path / "m.vtu").exists()


def test_verification_failure_exit_1(stack_json, tmp_path, monkeypatch):
    import importlib

    vmod = importlib.import_module("slicefem.meshing.verify")

    wrong = ContourStack.from_arrays([0, 1.0], [[circle(3.0)], [circle(3.0)]])
    real = vmod.verify
    monkeypatch.setattr(vmod, "verify", lambda mesh, stack: real(mesh, wrong))
    out = tmp_path / "m.vtu"
    assert main(["reconstruct", str(stack_json), "-o", str(out), "--no-progress"]) == 1
    assert not out.exists()
