"""DVRT (seed 000 §3): agreement with the reference, the texture polygons, the unit-vector
table, and the two invalidation events counted."""

from __future__ import annotations

import numpy as np
import pytest
from rendering_helpers import blob, smooth_tf

from slicefem.rendering.camera import axis_camera, orbit_camera
from slicefem.rendering.dvrt import (
    DVRTRenderer,
    Material,
    dvrt_render,
    texture_polygon,
    unit_vector_table,
)
from slicefem.rendering.metrics import max_abs_diff, psnr
from slicefem.rendering.reference import ClipPlane, reference_render
from slicefem.rendering.transfer import TransferFunction2D


@pytest.fixture(scope="module")
def vol():
    return blob(41)


@pytest.mark.parametrize(("az", "el"), [(0.0, 90.0), (35.0, 25.0), (-120.0, -40.0)])
def test_dvrt_agrees_with_reference(vol, az, el):
    tf = smooth_tf()
    cam = orbit_camera(vol.bounds, az, el, size=(64, 64))
    img = dvrt_render(vol, tf, cam, sample_distance=0.5)
    post = reference_render(vol, tf, cam, sample_distance=0.5)
    pre = reference_render(vol, tf, cam, sample_distance=0.5, classify="pre")
    assert psnr(post.rgb, img.rgb) >= 40.0           # the ground truth (post-classified)
    assert max_abs_diff(pre.rgba, img.rgba) < 1e-5   # the same model, pre-classified
    fin = np.isfinite(pre.depth)
    assert np.array_equal(fin, np.isfinite(img.depth))
    np.testing.assert_allclose(img.depth[fin], pre.depth[fin], atol=1e-9)


def test_dvrt_axis_view_with_anisotropic_spacing():
    v = blob(33)
    v = v.with_values(v.values)
    from slicefem.volume import ImageVolume
    v = ImageVolume(v.values, spacing=(0.5, 0.7, 1.1), origin=(3.0, -2.0, 1.0))
    tf = smooth_tf(unit=0.8)
    cam = axis_camera(v.bounds, 1, sign=+1, size=(60, 60))
    img = dvrt_render(v, tf, cam, sample_distance=0.3)
    ref = reference_render(v, tf, cam, sample_distance=0.3)
    assert psnr(ref.rgb, img.rgb) >= 40.0


def test_dvrt_clipping_and_stop_depth(vol):
    tf = smooth_tf(scale=3.0)
    cam = orbit_camera(vol.bounds, 30, 20, size=(48, 48))
    plane = ClipPlane((0.0, 0.0, 1.0), (0.3, 0.0, 1.0))
    a = dvrt_render(vol, tf, cam, sample_distance=0.5, clip_planes=(plane,))
    b = reference_render(vol, tf, cam, sample_distance=0.5, clip_planes=(plane,),
                         classify="pre")
    assert max_abs_diff(a.rgba, b.rgba) < 1e-5
    # opaque geometry at the focal plane: only samples in front of it remain
    r = DVRTRenderer(vol, tf)
    full = r.render(cam, sample_distance=0.5)
    front = r.render(cam, sample_distance=0.5, stop_depth=np.zeros(cam.size))
    assert np.all(front.rgba[..., 3] <= full.rgba[..., 3] + 1e-12)
    assert front.rgba[..., 3].sum() < 0.8 * full.rgba[..., 3].sum()
    assert np.all(front.depth[np.isfinite(front.depth)] < 0.0)


def test_2d_value_x_field_tf_in_dvrt(vol):
    tf = smooth_tf()
    x = np.meshgrid(*[vol.axis_coordinates(a) for a in range(3)], indexing="ij")[0]
    t2 = TransferFunction2D.from_1d(tf, (-20.0, 20.0), n_value=512, n_second=41, second="x")
    rgba = t2.rgba.copy()
    rgba[:, :20, 3] = 0.0
    t2 = TransferFunction2D(rgba, t2.value_range, t2.second_range, "x", tf.unit_distance)
    cam = axis_camera(vol.bounds, 2, size=(48, 48))
    img = dvrt_render(vol, t2, cam, sample_distance=0.5, second=vol.with_values(x))
    ref = reference_render(vol, t2, cam, sample_distance=0.5, second=vol.with_values(x),
                           classify="pre")
    assert max_abs_diff(ref.rgba, img.rgba) < 1e-5
    assert img.rgb[cam.pixel_points()[..., 0] < -1.5].max() < 1e-6


def test_texture_polygon_is_the_plane_section_of_the_box():
    b = [0, 0, 0, 2, 2, 2]
    # perpendicular to the main diagonal through the centre: a regular hexagon
    hexa = texture_polygon(b, [1, 1, 1], [1, 1, 1])
    assert len(hexa) == 6
    np.testing.assert_allclose(np.linalg.norm(hexa - 1.0, axis=1), np.sqrt(2.0))
    sq = texture_polygon(b, [0.3, 0.3, 0.5], [0, 0, 1])
    assert len(sq) == 4
    np.testing.assert_allclose(sq[:, 2], 0.5)
    area = 0.5 * abs(np.cross(sq[1] - sq[0], sq[2] - sq[0])[2]
                     + np.cross(sq[2] - sq[0], sq[3] - sq[0])[2])
    assert area == pytest.approx(4.0)
    assert len(texture_polygon(b, [5, 5, 5], [1, 1, 1])) == 0
    tri = texture_polygon(b, [0.1, 0, 0], [1, 1, 1])
    assert len(tri) == 3


@pytest.mark.parametrize(("levels", "n"), [(0, 12), (1, 42), (3, 642)])
def test_unit_vector_table(levels, n):
    t = unit_vector_table(levels)
    assert t.shape == (n, 3)
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1.0)
    assert len(np.unique(np.round(t, 9), axis=0)) == n
    # quantisation error shrinks with refinement: every direction has a close table vector
    rng = np.random.default_rng(0)
    d = rng.standard_normal((2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    worst = np.degrees(np.arccos(np.max(d @ t.T, axis=1).min()))
    assert worst < {0: 38, 1: 22, 3: 6}[levels]


def test_invalidation_events_are_counted(vol):
    tf = smooth_tf()
    r = DVRTRenderer(vol, tf, shade=True)
    cam = orbit_camera(vol.bounds, 30, 20, size=(24, 24))
    r.render(cam, sample_distance=1.0)
    c0 = dict(r.counters)
    assert c0["gradients"] == c0["classifications"] == c0["reflection_tables"] == 1
    # same view again: nothing rebuilt
    r.render(cam, sample_distance=1.0)
    assert r.counters["classifications"] == 1 and r.counters["reflection_tables"] == 1
    assert r.counters["textures"] == 1 and r.counters["renders"] == 2
    # new view: reflection table (and texture) only
    r.render(cam.rotated(20.0), sample_distance=1.0)
    assert r.counters["reflection_tables"] == 2 and r.counters["classifications"] == 1
    assert r.counters["textures"] == 2
    # new light: reflection table only
    r.set_light([0.0, 1.0, 0.0])
    r.render(cam.rotated(20.0), sample_distance=1.0)
    assert r.counters["reflection_tables"] == 3 and r.counters["classifications"] == 1
    # new transfer function: classification only (the table stays)
    r.set_transfer_function(tf.shifted(0.1))
    r.render(cam.rotated(20.0), sample_distance=1.0)
    assert r.counters["classifications"] == 2 and r.counters["reflection_tables"] == 3
    assert r.counters["gradients"] == 1
    # a new sample distance needs neither
    r.render(cam.rotated(20.0), sample_distance=0.5)
    assert r.counters["textures"] == 4


def test_view_change_without_shading_rebuilds_nothing(vol):
    r = DVRTRenderer(vol, smooth_tf(), shade=False)
    cam = orbit_camera(vol.bounds, 30, 20, size=(16, 16))
    for k in range(3):
        r.render(cam.rotated(30.0 * k), sample_distance=1.0)
    assert r.counters["reflection_tables"] == 0
    assert r.counters["classifications"] == 1 and r.counters["textures"] == 1


def test_shading_ambient_and_reflecting_voxels():
    # a hard-edged cube: the interior voxels are ambient (TF colour x ambient), the faces
    # reflecting, lit most when they face the light
    from slicefem.volume import ImageVolume
    v = ImageVolume(np.pad(np.ones((11, 11, 11)), 5), spacing=(1.0, 1.0, 1.0))
    from slicefem.rendering.transfer import TransferFunction
    tf = TransferFunction([[0, 1, 1, 1], [1, 1, 1, 1]], [[0, 0], [1, 0.5]])
    mat = Material((0.5, 1.0), ambient=0.2, diffuse=0.8, specular=0.0, gradient_threshold=0.1)
    r = DVRTRenderer(v, tf, materials=[mat], shade=True, light_direction=[0, 0, -1])
    r.set_view([0, 0, -1])
    tex = r.texture
    core = tex[10, 10, 10]
    assert core[3] == pytest.approx(0.5)
    assert core[0] == pytest.approx(0.2 * 0.5)              # ambient x premultiplied
    top = tex[10, 10, 15]                                     # face whose normal is +-z
    side = tex[15, 10, 10]                                    # face whose normal is +-x
    assert top[0] / top[3] == pytest.approx(1.0, abs=1e-6)    # 0.2 + 0.8 * |n.l| = 1
    assert side[0] / side[3] == pytest.approx(0.2, abs=1e-6)  # n perpendicular to light
    assert r.counters["reflection_tables"] == 1


def test_supersampled_texture_approaches_post_classification():
    # a sharp-edged volume: pre-classification blurs the transfer function's edges; a
    # finer texture brings DVRT closer to the post-classified reference
    from slicefem.volume import ImageVolume
    n = 25
    x = np.arange(n) - 12.0
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    v = ImageVolume(np.clip(1 - np.sqrt(X ** 2 + Y ** 2 + Z ** 2) / 9.0, 0, 1) ** 0.5,
                    spacing=(1.0, 1.0, 1.0), origin=(-12.0, -12.0, -12.0))
    from slicefem.rendering.transfer import TransferFunction
    tf = TransferFunction([[0, 1, 1, 1], [1, 1, 1, 1]], [[0, 0], [0.55, 0], [0.6, 0.4], [1, 0.4]])
    cam = orbit_camera(v.bounds, 20, 30, size=(48, 48))
    ref = reference_render(v, tf, cam, sample_distance=0.25)
    p1 = psnr(ref.rgb, DVRTRenderer(v, tf).render(cam, sample_distance=0.25).rgb)
    p2 = psnr(ref.rgb, DVRTRenderer(v, tf, supersample=2).render(cam, sample_distance=0.25).rgb)
    assert p2 > p1 + 3.0
    with pytest.raises(ValueError, match="supersample"):
        DVRTRenderer(v, tf, supersample=0)


def test_padding_with_transparent_voxels_changes_nothing(vol):
    # the texture polygons are cut from the box of visible texels: air around the object
    # must not change the picture (same centre, so the same sampling planes)
    from slicefem.volume import ImageVolume
    pad = 6
    big = ImageVolume(np.pad(vol.values, pad), vol.spacing, vol.origin - pad * vol.spacing)
    tf = smooth_tf()
    cam = orbit_camera(vol.bounds, 25, 35, size=(40, 40))
    a = dvrt_render(vol, tf, cam, sample_distance=0.5)
    b = dvrt_render(big, tf, cam, sample_distance=0.5)
    assert max_abs_diff(a.rgba, b.rgba) < 1e-6
