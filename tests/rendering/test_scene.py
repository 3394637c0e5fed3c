"""Scenes: mesh + field + volume, depth-correct, outputs, and golden images."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from rendering_helpers import blob, box_mesh, quad_surface, smooth_tf

from slicefem.rendering.camera import axis_camera, orbit_camera
from slicefem.rendering.dvr import VolumeLayer
from slicefem.rendering.dvrt import dvrt_render
from slicefem.rendering.metrics import max_abs_diff, psnr
from slicefem.rendering.reference import ClipPlane
from slicefem.rendering.scene import MeshLayer, Scene, save_png
from slicefem.volume import ImageVolume

CACHE = Path(__file__).parent / "image_cache"


@pytest.fixture(scope="module")
def vol():
    return blob(41)


def _tf_strong():
    return smooth_tf(scale=4.0)


@pytest.mark.parametrize("mapper", ["fixed_point", "gpu"])
def test_opaque_geometry_in_front_hides_the_volume(vol, mapper):
    cam = axis_camera(vol.bounds, 2, size=(64, 64))
    layer = VolumeLayer(vol, _tf_strong(), sample_distance=0.5)
    quad = MeshLayer(quad_surface(z=19.0, half=8.0), color=(0.2, 0.4, 0.9))  # blob: |z| < 18
    alone = Scene((), (quad,), camera=cam).render()
    both = Scene((layer,), (quad,), camera=cam, mapper=mapper).render()
    vol_only = Scene((layer,), (), camera=cam, mapper=mapper).render()
    covered = alone.rgba[..., 3] > 0.99
    assert covered.sum() > 200
    assert max_abs_diff(both.rgb[covered], alone.rgb[covered]) <= 2 / 255
    assert vol_only.rgb[covered].max() > 0.2       # the volume is there behind the quad
    # geometry depth comes back in world units (the quad is 19 in front of the centre)
    np.testing.assert_allclose(both.depth[covered], -19.0, atol=0.05)
    # quad behind the volume: the volume now shows on top of it
    back = MeshLayer(quad_surface(z=-30.0, half=8.0), color=(0.2, 0.4, 0.9))
    behind = Scene((layer,), (back,), camera=cam, mapper=mapper).render()
    assert max_abs_diff(behind.rgb[covered], alone.rgb[covered]) > 0.1


def test_translucent_mesh_switches_to_gpu_with_depth_peeling(vol):
    layer = VolumeLayer(vol, _tf_strong())
    sc = Scene((layer,), (MeshLayer(box_mesh((-5, -5, -5), (5, 5, 5)), "x", opacity=0.4),),
               size=(48, 48))
    img = sc.render()
    assert img.info["mappers"][0]["mapper"] == "gpu"
    assert "depth peeling" in img.info["mappers"][0]["reason"]
    assert sc._renderer.GetUseDepthPeelingForVolumes() == 1
    assert sc._window.GetMultiSamples() == 0
    opaque = Scene((layer,), (MeshLayer(box_mesh((-5, -5, -5), (5, 5, 5)), "x"),),
                   size=(48, 48)).render()
    assert opaque.info["mappers"][0]["mapper"] == "fixed_point"
    assert psnr(img.rgb, opaque.rgb) < 40        # translucency changes the picture


def test_field_colours_clipping_and_scalar_bar():
    mesh = box_mesh(n=6)
    cam = axis_camera(mesh.bounds, 2, size=(96, 96), margin=1.6)
    clip = ClipPlane((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    img = Scene((), (MeshLayer(mesh, "x", clip_planes=(clip,), scalar_bar=False),),
                camera=cam).render()
    x = cam.pixel_points()[..., 0]
    drawn = img.rgba[..., 3] > 0.5
    assert not drawn[x < -0.05].any()             # clipped half is gone
    assert drawn[(x > 0.05) & (x < 0.95) & (np.abs(cam.pixel_points()[..., 1]) < 0.9)].all()
    # viridis: low values purple-blue, high values yellow (more red+green than blue)
    lo = img.rgb[drawn & (x < 0.3)].mean(0)
    hi = img.rgb[drawn & (x > 0.7)].mean(0)
    assert (hi[0] + hi[1]) / (hi[2] + 1e-6) > 2 * (lo[0] + lo[1]) / (lo[2] + 1e-6)
    with_bar = Scene((), (MeshLayer(mesh, "x", clip_planes=(clip,)),), camera=cam).render()
    strip = (slice(None), slice(int(0.86 * 96), None))
    assert with_bar.rgb[strip].sum() > img.rgb[strip].sum() + 1.0
    with pytest.raises(ValueError, match="not on the mesh"):
        Scene((), (MeshLayer(mesh, "stress"),), camera=cam).render()


def test_cell_field_and_several_volumes():
    mesh = box_mesh(n=4)
    img = Scene((), (MeshLayer(mesh, "cell_id"),), size=(48, 48)).render()
    assert img.rgba[..., 3].max() > 0.9
    a = blob(21)
    b = ImageVolume(a.values, a.spacing, a.origin + np.array([25.0, 0, 0]), "second")
    sc = Scene((VolumeLayer(a, _tf_strong()), VolumeLayer(b, _tf_strong())), size=(64, 64),
               camera=axis_camera(np.r_[a.bounds[:3], b.bounds[3:]], 2, size=(64, 64)))
    two = sc.render()
    assert [m["mapper"] for m in two.info["mappers"]] == ["fixed_point", "fixed_point"]
    x = sc.camera.pixel_points()[..., 0]
    assert two.rgb[x < 5].max() > 0.1 and two.rgb[x > 20].max() > 0.1
    over = Scene((VolumeLayer(a, _tf_strong()), VolumeLayer(a, _tf_strong())), size=(32, 32))
    assert [m["mapper"] for m in over.render().info["mappers"]] == ["gpu", "gpu"]


def test_outputs_png_turntable_gltf_vrml_html(tmp_path, vol):
    mesh = box_mesh((-6, -6, -6), (6, 6, 0), n=4)
    sc = Scene((VolumeLayer(vol, _tf_strong()),), (MeshLayer(mesh, "von_mises"),),
               size=(48, 64))
    img = sc.save_png(tmp_path / "s.png")
    from PIL import Image
    with Image.open(tmp_path / "s.png") as im:
        assert im.size == (64, 48)
        assert max_abs_diff(np.asarray(im), img.to_uint8()) == 0.0
    frames = sc.turntable(4)
    assert len(frames) == 4
    assert max_abs_diff(frames[0].rgb, img.rgb) <= 1 / 255
    assert psnr(frames[0].rgb, frames[1].rgb) < 40
    paths = sc.save_turntable(tmp_path / "tt", 3)
    assert [p.name for p in paths] == ["frame_000.png", "frame_001.png", "frame_002.png"]
    g = json.loads(sc.export_gltf(tmp_path / "s.gltf").read_text())
    assert g["asset"]["version"].startswith("2") and len(g["meshes"]) >= 1
    assert (tmp_path / "s.wrl").exists() is False
    wrl = sc.export_vrml(tmp_path / "s.wrl").read_text(errors="replace")
    assert wrl.startswith("#VRML V2.0") and "IndexedFaceSet" in wrl
    html = sc.export_html(tmp_path / "s.html", n_frames=5).read_text()
    assert html.count("data:image/png;base64,") == 5 and "<script>" in html
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())   # no temp files left


# ----------------------------------------------------------------------------- golden images
def _golden(name: str, img, *, min_psnr: float, max_diff: float) -> None:
    path = CACHE / f"{name}.png"
    if os.environ.get("SLICEFEM_UPDATE_GOLDEN") or not path.exists():
        if not os.environ.get("SLICEFEM_UPDATE_GOLDEN"):
            pytest.fail(f"golden image {path} missing; run with SLICEFEM_UPDATE_GOLDEN=1")
        save_png(img, path)
    from PIL import Image
    with Image.open(path) as im:
        want = np.asarray(im.convert("RGB"))
    got = img.to_uint8()
    assert got.shape == want.shape
    assert psnr(got, want) >= min_psnr, (name, psnr(got, want))
    assert max_abs_diff(got, want) <= max_diff, (name, max_abs_diff(got, want) * 255)


def test_golden_dvrt_shaded(vol):
    cam = orbit_camera(vol.bounds, 35, 25, size=(96, 96))
    img = dvrt_render(vol, smooth_tf(scale=3.0), cam, sample_distance=0.5, shade=True)
    _golden("dvrt_blob_shaded", img, min_psnr=45, max_diff=3 / 255)


def test_golden_scene_mesh_field_volume(vol):
    mesh = box_mesh((-6, -6, -6), (6, 6, 0), n=5)
    sc = Scene((VolumeLayer(vol, _tf_strong(), shade=True,
                            clip_planes=(ClipPlane((0, 0, 0), (0, -1, 0)),)),),
               (MeshLayer(mesh, "von_mises", clip_planes=(ClipPlane((0, 0, 0), (1, 0, 0)),)),),
               camera=orbit_camera(vol.bounds, 30, 20, size=(128, 128)))
    _golden("scene_mesh_field_volume", sc.render(), min_psnr=30, max_diff=64 / 255)


def test_golden_gpu_mip(vol):
    from slicefem.rendering.dvr import vtk_render_volume
    from slicefem.rendering.transfer import TransferFunction
    grey = TransferFunction([[0, 0, 0, 0], [1, 1, 1, 1]], [[0, 1], [1, 1]])
    img = vtk_render_volume(vol, grey, orbit_camera(vol.bounds, 10, 60, size=(96, 96)),
                            mapper="gpu", mode="mip", sample_distance=0.5)
    _golden("gpu_mip_blob", img, min_psnr=35, max_diff=24 / 255)


def test_overlapping_volumes_are_one_multi_volume():
    from slicefem.rendering.transfer import TransferFunction
    a = blob(33)
    b = ImageVolume(a.values, a.spacing, a.origin + np.array([10.0, 0, 0]), "b")
    tf = smooth_tf(scale=3.0)
    clear = TransferFunction(tf.color, [[0, 0], [1, 0]])
    cam = axis_camera(np.r_[a.bounds[:3], b.bounds[3:]], 2, size=(48, 64))
    alone = Scene((VolumeLayer(a, tf, sample_distance=0.5),), camera=cam, mapper="gpu").render()
    with_clear = Scene((VolumeLayer(a, tf, sample_distance=0.5),
                        VolumeLayer(b, clear, sample_distance=0.5)), camera=cam).render()
    both = Scene((VolumeLayer(a, tf, sample_distance=0.5),
                  VolumeLayer(b, tf, sample_distance=0.5)), camera=cam).render()
    assert all("vtkMultiVolume" in m["reason"] for m in both.info["mappers"])
    assert max_abs_diff(alone.rgb, with_clear.rgb) <= 1 / 255     # a clear volume adds nothing
    x = cam.pixel_points()[..., 0]
    assert alone.rgb[x > 18].max() < 1 / 255 < 0.1 < both.rgb[x > 18].max()
    assert both.rgba[..., 3].sum() > alone.rgba[..., 3].sum()
