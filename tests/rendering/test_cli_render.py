"""``slicefem render`` in-process."""

from __future__ import annotations

import numpy as np
import pytest
from rendering_helpers import blob, box_mesh

from slicefem.cli import main


@pytest.fixture
def files(tmp_path):
    nib = pytest.importorskip("nibabel")
    from slicefem.io import write_mesh
    v = blob(25)
    hu = (v.values * 2500 - 1000).astype(np.int16)
    aff = np.diag([1.0, 1.0, 1.0, 1.0])
    aff[:3, 3] = v.origin
    nib.save(nib.Nifti1Image(hu, aff), tmp_path / "ct.nii.gz")
    mesh = box_mesh((-4, -4, -4), (4, 4, 0), n=4)
    write_mesh(mesh, tmp_path / "m.vtu")
    return tmp_path


def test_render_mesh_volume_clip_and_exports(files, capsys):
    out = files / "o.png"
    rc = main(["render", str(files / "m.vtu"), "--volume", str(files / "ct.nii.gz"),
               "--field", "von_mises", "--preset", "bone", "--clip", "0,0,0,0,1,0",
               "--size", "64x48", "--html", str(files / "o.html"), "--gltf",
               str(files / "o.gltf"), "--vrml", str(files / "o.wrl"), "--turntable", "2",
               "-o", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "fixed_point" in text and "wrote" in text and "clip" in text
    from PIL import Image
    with Image.open(out) as im:
        assert im.size == (64, 48)
        assert np.asarray(im).max() > 50
    for name in ("o.html", "o.gltf", "o.wrl", "o_000.png", "o_001.png"):
        assert (files / name).stat().st_size > 100, name


@pytest.mark.parametrize("mode", ["dvrt", "mip", "surface"])
def test_render_modes(files, mode):
    args = ["render", str(files / "m.vtu"), "--size", "40x40", "-o", str(files / f"{mode}.png")]
    if mode != "surface":
        args += ["--volume", str(files / "ct.nii.gz")]
    assert main(args + ["--mode", mode]) == 0
    assert (files / f"{mode}.png").exists()


def test_render_bad_input(files, capsys):
    assert main(["render", "-o", str(files / "x.png")]) == 2
    assert "give a mesh" in capsys.readouterr().err
    assert main(["render", str(files / "m.vtu"), "--field", "nope", "-o",
                 str(files / "x.png")]) == 2
    assert main(["render", "--volume", str(files / "ct.nii.gz"), "--clip", "1,2,3",
                 "-o", str(files / "x.png")]) == 2
    assert main(["render", "--volume", str(files / "ct.nii.gz"), "--preset", "skin",
                 "-o", str(files / "x.png")]) == 2
    assert main(["render", "--volume", str(files / "missing.nii"), "-o",
                 str(files / "x.png")]) == 2
    assert not (files / "x.png").exists()
