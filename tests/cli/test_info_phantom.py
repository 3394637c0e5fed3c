"""``slicefem info`` and ``slicefem phantom`` in-process: outputs, exit codes, untouched files."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from slicefem import phantoms
from slicefem.cli import main
from slicefem.io import read_contours, read_label_volume

sys.path.insert(0, str(Path(__file__).parents[1] / "io"))
from bad_inputs import CASES  # noqa: E402


def test_phantom_json_then_info(tmp_path, capsys):
    out = tmp_path / "tooth.json"
    assert main(["phantom", "tooth", "-o", str(out)]) == 0
    stack = read_contours(out)
    ref = phantoms.get("tooth").stack()
    assert stack.n_points == ref.n_points and stack.labels == ref.labels
    capsys.readouterr()
    assert main(["info", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["slices"] == ref.n_slices and summary["points"] == ref.n_points
    assert summary["z_range"] == [float(ref.z[0]), float(ref.z[-1])]
    assert summary["spacing"]["median"] == pytest.approx(20.0 / 30)
    lab = summary["labels"]
    assert lab["pulp"]["inside"] == {"dentin": lab["pulp"]["contours"]}
    assert lab["dentin"]["max_components"] == 2  # two roots
    assert summary["max_nesting_depth"] == 2 and summary["problems"] == []
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "valid contour stack" in text and "pulp" in text and "problems  none" in text


def test_phantom_options(tmp_path):
    out = tmp_path / "c.json"
    assert main(["phantom", "cylinder", "-o", str(out), "--spacing", "0.5", "--points", "20",
                 "--size", "2"]) == 0
    st = read_contours(out)
    np.testing.assert_allclose(np.diff(st.z), 0.5)
    assert {len(lp) for s in st.slices for lp in s.loops} == {20}
    assert st.bounds[3] == pytest.approx(10.0)  # radius 5 x size 2


@pytest.mark.parametrize("suffix", [".nii.gz", ".nrrd", ".mha", ".vti", ".npy"])
def test_phantom_label_volume_then_info(tmp_path, capsys, suffix):
    out = tmp_path / f"v{suffix}"
    assert main(["phantom", "sphere", "-o", str(out), "--spacing", "0.5"]) == 0
    vol = read_label_volume(out)
    assert vol.meta["labels"] == {"solid": 1} and vol.spacing.tolist() == [0.5] * 3
    capsys.readouterr()
    assert main(["info", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert list(s["labels"]) == ["solid"] and s["spacing"]["median"] == pytest.approx(0.5)


def test_phantom_support(tmp_path, capsys):
    out = tmp_path / "s.json"
    assert main(["phantom", "tooth", "--support", "-o", str(out)]) == 0
    assert read_contours(out).labels == ("enamel", "dentin", "pulp", "pdl", "bone")
    assert main(["phantom", "sphere", "--support", "-o", str(tmp_path / "x.json")]) == 2
    assert not (tmp_path / "x.json").exists()


def test_phantom_ct_volume(tmp_path):
    out = tmp_path / "ct.nrrd"
    assert main(["phantom", "tooth", "-o", str(out), "--volume", "ct", "--spacing", "0.5"]) == 0
    import nrrd

    data, _ = nrrd.read(str(out))
    assert data.dtype == np.float32 and data.min() < -900 and data.max() > 2000


def test_info_on_volume_with_nested_labels(tmp_path, capsys):
    out = tmp_path / "t.nii.gz"
    assert main(["phantom", "tooth", "-o", str(out), "--spacing", "0.4"]) == 0
    capsys.readouterr()
    assert main(["info", str(out), "--labels", "enamel=1,dentin=2", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert list(s["labels"]) == ["enamel", "dentin"] and s["labels"]["dentin"]["holes"] > 0


def _reconstruct_available() -> bool:
    return importlib.util.find_spec("slicefem.cli.reconstruct") is not None


@pytest.mark.parametrize(("case", "text", "match", "located"), CASES, ids=[c[0] for c in CASES])
def test_bad_inputs_exit_2_with_located_message(tmp_path, capsys, case, text, match, located):
    bad = tmp_path / f"{case}.json"
    bad.write_text(text)
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"slicefem info: error: {bad}: ")
    assert __import__("re").search(match, err)
    if located:
        assert "slice " in err and "contour " in err
    if _reconstruct_available():  # a command that writes: bad input leaves no output
        out = tmp_path / "mesh.vtu"
        assert main(["reconstruct", str(bad), "-o", str(out)]) == 2
        assert not out.exists()
        out.write_text("keep me")
        assert main(["reconstruct", str(bad), "-o", str(out)]) == 2
        assert out.read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) in ([bad.name],
                                                          sorted([bad.name, "mesh.vtu"]))


@pytest.mark.parametrize("args", [
    ["--points", "2"],
    ["--spacing", "100"],
    ["--spacing", "-1"],
    ["--size", "0"],
    ["--volume", "ct"],  # only for volume outputs
])
def test_phantom_errors_leave_existing_output_untouched(tmp_path, capsys, args):
    out = tmp_path / "out.json"
    out.write_text("precious")
    assert main(["phantom", "tooth", "-o", str(out), *args]) == 2
    assert "error:" in capsys.readouterr().err
    assert out.read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]  # no temp file left


def test_phantom_unknown_suffix_and_name(tmp_path, capsys):
    assert main(["phantom", "tooth", "-o", str(tmp_path / "x.txt")]) == 2
    assert not (tmp_path / "x.txt").exists()
    with pytest.raises(SystemExit) as info:
        main(["phantom", "molar", "-o", str(tmp_path / "x.json")])
    assert info.value.code == 2


def test_help_has_examples(capsys):
    for cmd in ("info", "phantom"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        assert "examples:" in capsys.readouterr().out


def test_info_on_rtstruct(capsys):
    from pydicom.data import get_testdata_file

    path = get_testdata_file("rtstruct.dcm")
    assert main(["info", path, "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert list(s["labels"]) == ["patient"] and s["slices"] == 3
    assert s["z_range"] == [-200.0, -180.0]
    assert main(["info", path, "--labels", "liver"]) == 2
    assert "ROI 'liver'" in capsys.readouterr().err


def test_closed_stdout_pipe_gives_no_traceback(tmp_path):
    """``slicefem info stack.json | head -0``: the reader is gone before anything is
    written; the command ends quietly instead of printing a BrokenPipeError traceback."""
    import subprocess

    path = tmp_path / "c.json"
    assert main(["phantom", "cylinder", "-o", str(path)]) == 0
    proc = subprocess.Popen([sys.executable, "-m", "slicefem", "info", str(path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # nothing will ever read
    _, err = proc.communicate(timeout=120)
    assert b"Traceback" not in err and b"Exception ignored" not in err, err.decode()
    assert proc.returncode == 1
