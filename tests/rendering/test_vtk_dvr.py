"""VTK's ray casters against the numpy reference, and the automatic mapper choice."""

from __future__ import annotations

import numpy as np
import pytest
from rendering_helpers import blob, smooth_tf

from slicefem.rendering.camera import axis_camera
from slicefem.rendering.dvr import VolumeLayer, choose_mapper, vtk_render_volume
from slicefem.rendering.metrics import compare_images, max_abs_diff, psnr
from slicefem.rendering.reference import ClipPlane, reference_render
from slicefem.rendering.transfer import TransferFunction, TransferFunction2D


@pytest.fixture(scope="module")
def case():
    vol = blob(41)
    tf = smooth_tf()
    cam = axis_camera(vol.bounds, 2, size=(80, 80))
    ref = reference_render(vol, tf, cam, sample_distance=0.5)
    return vol, tf, cam, ref


def test_reference_matches_vtk_gpu_mapper(case):
    vol, tf, cam, ref = case
    out = vtk_render_volume(vol, tf, cam, mapper="gpu", sample_distance=0.5)
    assert out.info["mapper"] == "gpu"
    m = compare_images(ref.rgb, out.rgb)
    assert m["max_abs_255"] <= 3.0, m
    assert m["psnr"] >= 45.0, m
    assert ref.rgb.max() > 0.3          # the picture is not blank


def test_reference_matches_vtk_gpu_mapper_along_x_with_spacing_and_unit_distance():
    vol = blob(33, spacing=0.5)
    tf = smooth_tf(unit=0.5)
    cam = axis_camera(vol.bounds, 0, sign=+1, size=(64, 64))
    ref = reference_render(vol, tf, cam, sample_distance=0.2)
    out = vtk_render_volume(vol, tf, cam, mapper="gpu", sample_distance=0.2)
    m = compare_images(ref.rgb, out.rgb)
    assert m["max_abs_255"] <= 3.0 and m["psnr"] >= 45.0, m


def test_fixed_point_mapper_is_the_default_and_close(case):
    vol, tf, cam, ref = case
    out = vtk_render_volume(vol, tf, cam, sample_distance=0.5)
    assert out.info["mapper"] == "fixed_point"
    assert "fastest" in out.info["mapper_reason"]
    # 15-bit fixed point arithmetic and its own sampling: looser, still close
    assert psnr(ref.rgb, out.rgb) >= 40.0


def test_mapper_choice_follows_features(case):
    vol, tf, *_ = case
    assert choose_mapper(VolumeLayer(vol, tf))[0] == "fixed_point"
    t2 = TransferFunction2D.from_1d(tf, (0, 1))
    name, why = choose_mapper(VolumeLayer(vol, t2))
    assert name == "gpu" and "2D transfer function" in why
    assert choose_mapper(VolumeLayer(vol, tf, mode="isosurface", isovalues=(0.5,)))[0] == "gpu"
    assert choose_mapper(VolumeLayer(vol, tf, jitter=True))[0] == "gpu"
    assert choose_mapper(VolumeLayer(vol, tf), others=(VolumeLayer(vol, tf),))[0] == "gpu"
    assert choose_mapper(VolumeLayer(vol, tf), translucent_geometry=True)[0] == "gpu"
    with pytest.raises(ValueError, match="fixed-point mapper cannot"):
        choose_mapper(VolumeLayer(vol, t2), requested="fixed_point")


def test_vtk_clipping_matches_reference_clipping(case):
    vol, tf, cam, _ = case
    plane = ClipPlane((2.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    ref = reference_render(vol, tf, cam, sample_distance=0.5, clip_planes=(plane,))
    out = vtk_render_volume(vol, tf, cam, mapper="gpu", sample_distance=0.5,
                            clip_planes=(plane,))
    assert psnr(ref.rgb, out.rgb) >= 40.0
    cols = (cam.pixel_points()[..., 0] < 1.0)
    assert out.rgb[cols].max() < 2 / 255       # the removed side is empty
    assert out.rgb[~cols].max() > 0.2


def test_vtk_cropping_equals_six_clip_planes(case):
    vol, tf, cam, _ = case
    box = (-8.0, 6.0, -5.0, 9.0, -20.0, 20.0)
    planes = tuple(ClipPlane(tuple(np.eye(3)[a] * box[2 * a + s]),
                             tuple(np.eye(3)[a] * (1 if s == 0 else -1)))
                   for a in range(3) for s in (0, 1))
    ref = reference_render(vol, tf, cam, sample_distance=0.5, clip_planes=planes)
    for mapper in ("gpu", "fixed_point"):
        out = vtk_render_volume(vol, tf, cam, mapper=mapper, sample_distance=0.5, crop=box)
        assert psnr(ref.rgb, out.rgb) >= 35.0, mapper


def test_vtk_mip_matches_reference_mip(case):
    vol, tf, cam, _ = case
    grey = TransferFunction([[0, 0, 0, 0], [1, 1, 1, 1]], [[0, 1], [1, 1]])
    ref = reference_render(vol, grey, cam, sample_distance=0.5, mode="mip")
    for mapper in ("gpu", "fixed_point"):
        out = vtk_render_volume(vol, grey, cam, mapper=mapper, sample_distance=0.5, mode="mip")
        assert max_abs_diff(ref.rgb, out.rgb) <= 4 / 255, mapper


def test_vtk_2d_tf_with_flat_gradient_axis_equals_1d(case):
    vol, tf, cam, ref = case
    flat = TransferFunction2D.from_1d(tf, (0.0, 1.0), n_value=1024, n_second=4)
    out = vtk_render_volume(vol, flat, cam, sample_distance=0.5)
    assert out.info["mapper"] == "gpu"
    one = vtk_render_volume(vol, tf, cam, mapper="gpu", sample_distance=0.5)
    assert psnr(one.rgb, out.rgb) >= 40.0
    assert psnr(ref.rgb, out.rgb) >= 40.0


def test_value_times_field_2d_tf_is_preclassified(case):
    vol, tf, cam, _ = case
    # second field: x coordinate; make everything with x < 0 transparent
    x = np.meshgrid(*[vol.axis_coordinates(a) for a in range(3)], indexing="ij")[0]
    t2 = TransferFunction2D.from_1d(tf, (-20.0, 20.0), n_value=512, n_second=41,
                                    second="x")
    rgba = t2.rgba.copy()
    rgba[:, :20, 3] = 0.0
    t2 = TransferFunction2D(rgba, t2.value_range, t2.second_range, "x", tf.unit_distance)
    layer = VolumeLayer(vol, t2, second=vol.with_values(x, "x"), sample_distance=0.5)
    out = vtk_render_volume(layer, camera=cam)
    ref = reference_render(vol, t2, cam, sample_distance=0.5, second=vol.with_values(x))
    assert out.info["mapper"] == "fixed_point"
    assert psnr(ref.rgb, out.rgb) >= 30.0
    left = cam.pixel_points()[..., 0] < -1.5
    assert out.rgb[left].max() < 3 / 255


def test_isosurface_silhouette_is_where_rays_reach_the_isovalue(case):
    vol, tf, cam, _ = case
    opaque = TransferFunction(tf.color, [[0, 1], [1, 1]])
    out = vtk_render_volume(vol, opaque, cam, mode="isosurface", isovalues=(0.5,), shade=True,
                            sample_distance=0.5)
    assert out.info["mapper"] == "gpu"
    mip = reference_render(vol, opaque, cam, sample_distance=0.5, mode="mip")
    reach = mip.info["extreme_value"] > 0.52
    miss = ~(mip.info["extreme_value"] > 0.48)
    hit = out.rgba[..., 3] > 0.5
    assert reach.sum() > 100
    assert hit[reach].mean() > 0.97 and (~hit[miss]).mean() > 0.97


def test_vtk_2d_tf_over_gradient_magnitude_matches_reference(case):
    # opacity only in a band of gradient magnitudes: the boundary shell of the blob
    vol, _, cam, _ = case
    base = TransferFunction([[0, 1, 0.5, 0.2], [1, 0.2, 0.6, 1]], [[0, 0.05], [1, 0.05]])
    t2 = TransferFunction2D.from_regions(
        base, [{"value": [0.02, 1.0], "second": [0.045, 0.08], "opacity": 0.1}],
        second_range=(0.0, 0.1), n_value=256, n_second=101)
    ref = reference_render(vol, t2, cam, sample_distance=0.5)
    out = vtk_render_volume(vol, t2, cam, sample_distance=0.5)
    assert out.info["mapper"] == "gpu"
    assert psnr(ref.rgb, out.rgb) >= 40.0
    # and it differs from the 1D function of the same values (the band matters)
    one = reference_render(vol, base.scaled_opacity(2.0), cam, sample_distance=0.5)
    assert psnr(one.rgb, out.rgb) < 30.0


def test_gpu_rgba_and_depth_image_agree_with_reference(case):
    vol, tf, cam, ref = case
    out = vtk_render_volume(vol, tf, cam, sample_distance=0.5, want_depth=True)
    assert out.info["mapper"] == "gpu" and "depth" in out.info["mapper_reason"]
    m = compare_images(ref.rgb, out.rgb)
    assert m["max_abs_255"] <= 3.0 and m["psnr"] >= 45.0, m
    both = np.isfinite(ref.depth) & np.isfinite(out.depth)
    assert both.sum() > 0.95 * np.isfinite(ref.depth).sum()
    # first non-zero sample: within about two sample distances (different ray starts)
    assert np.abs(ref.depth[both] - out.depth[both]).max() <= 1.0


def test_jitter_perturbs_but_stays_close(case):
    vol, tf, cam, ref = case
    strong = tf.scaled_opacity(4.0)
    ref = reference_render(vol, strong, cam, sample_distance=1.5)
    plain = vtk_render_volume(vol, strong, cam, mapper="gpu", sample_distance=1.5)
    jit = vtk_render_volume(vol, strong, cam, sample_distance=1.5, jitter=True)
    assert jit.info["mapper"] == "gpu" and "jittering" in jit.info["mapper_reason"]
    assert max_abs_diff(plain.rgb, jit.rgb) > 1 / 255       # jitter did something
    assert psnr(ref.rgb, jit.rgb) > 30.0
