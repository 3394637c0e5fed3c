"""The numpy emission-absorption reference: analytic values and metamorphic relations."""

from __future__ import annotations

import numpy as np
import pytest

from slicefem.rendering.camera import axis_camera, orbit_camera
from slicefem.rendering.metrics import max_abs_diff, psnr
from slicefem.rendering.reference import ClipPlane, reference_render
from slicefem.rendering.transfer import TransferFunction, TransferFunction2D
from slicefem.volume import ImageVolume

from rendering_helpers import blob, smooth_tf


def test_homogeneous_slab_matches_beer_lambert():
    # Constant value, constant opacity a per unit distance u: a ray through thickness L
    # has opacity 1 - (1 - a)^(L/u) whatever the step (with opacity correction).
    n = 21
    vol = ImageVolume(np.ones((n, n, n)), spacing=(1.0, 1.0, 1.0))
    tf = TransferFunction([[0, 1, 1, 1], [1, 1, 1, 1]], [[0, 0.3], [1, 0.3]], unit_distance=2.0)
    cam = axis_camera(vol.bounds, 2, size=(16, 16), margin=0.5)
    for step in (1.0, 0.5, 0.25):
        img = reference_render(vol, tf, cam, sample_distance=step)
        # samples on planes k*step through the centre, inside [0, 20]: 20/step + 1 samples
        n_samples = int(round(20 / step)) + 1
        expect = 1 - (1 - 0.3) ** (n_samples * step / 2.0)
        np.testing.assert_allclose(img.rgba[..., 3], expect, rtol=1e-12)
        np.testing.assert_allclose(img.rgba[..., 0], expect, rtol=1e-12)


def test_front_to_back_equals_back_to_front(blob_volume, tf):
    cam = orbit_camera(blob_volume.bounds, 35, 25, size=(48, 48))
    a = reference_render(blob_volume, tf, cam, sample_distance=0.7)
    b = reference_render(blob_volume, tf, cam, sample_distance=0.7, order="back_to_front")
    assert max_abs_diff(a.rgba, b.rgba) < 1e-12
    fin = np.isfinite(a.depth)
    assert np.array_equal(fin, np.isfinite(b.depth))
    np.testing.assert_allclose(a.depth[fin], b.depth[fin])


def test_mip_equals_max_projection():
    vol = blob(33)
    rng = np.random.default_rng(1)
    vals = vol.values * (0.8 + 0.2 * rng.random(vol.shape))
    vol = vol.with_values(vals)
    tf = TransferFunction([[0, 0, 0, 0], [1, 1, 1, 1]], [[0, 1], [1, 1]])
    # one pixel per voxel column, planes through the voxel planes (odd n, step = spacing)
    cam = axis_camera(vol.bounds, 2, size=(33, 33), margin=33 / 32)
    img = reference_render(vol, tf, cam, sample_distance=1.0, mode="mip")
    expect = vals.max(axis=2).T[::-1]          # rows top-down = +y first
    np.testing.assert_allclose(img.info["extreme_value"], expect, atol=1e-12)
    np.testing.assert_allclose(img.rgba[..., 0], expect, atol=1e-12)   # grey TF, opacity 1
    mn = reference_render(vol, tf, cam, sample_distance=1.0, mode="minip")
    np.testing.assert_allclose(mn.info["extreme_value"], vals.min(axis=2).T[::-1], atol=1e-12)


def test_halving_the_sample_distance_barely_changes_the_image(blob_volume, tf):
    cam = orbit_camera(blob_volume.bounds, 20, 10, size=(48, 48))
    imgs = [reference_render(blob_volume, tf.scaled_opacity(3.0), cam, sample_distance=d)
            for d in (1.0, 0.5, 0.25)]
    e1 = max_abs_diff(imgs[0].rgb, imgs[2].rgb)
    e2 = max_abs_diff(imgs[1].rgb, imgs[2].rgb)
    assert psnr(imgs[1].rgb, imgs[2].rgb) > 45
    assert e2 < e1            # converges as the step shrinks
    # without the opacity correction the image would change a lot:
    raw = reference_render(blob_volume, tf.scaled_opacity(3.0).with_unit_distance(0.5), cam,
                           sample_distance=0.5)
    assert max_abs_diff(raw.rgb, imgs[1].rgb) > 10 * e2


def test_clipping_equals_zero_opacity_beyond_the_plane(blob_volume, tf):
    cam = orbit_camera(blob_volume.bounds, 30, 20, size=(48, 48))
    plane = ClipPlane((1.5, 0.0, 0.0), (1.0, 0.2, 0.0))
    clipped = reference_render(blob_volume, tf, cam, sample_distance=0.5, clip_planes=(plane,))
    # the same in the data: a second "field" that zeroes opacity beyond the plane
    g = np.stack(np.meshgrid(*[blob_volume.axis_coordinates(a) for a in range(3)],
                             indexing="ij"), axis=-1)
    keep = plane.keep(g.reshape(-1, 3)).reshape(blob_volume.shape).astype(float)
    t2 = TransferFunction2D.from_1d(tf, (0.0, 1.0), n_value=2001, n_second=2,
                                    second="keep")
    rgba = t2.rgba.copy()
    rgba[:, 0, 3] = 0.0                     # second = 0 (clipped) -> transparent
    t2 = TransferFunction2D(rgba, t2.value_range, (0.0, 1.0), "keep", tf.unit_distance)
    masked = reference_render(blob_volume, t2, cam, sample_distance=0.5,
                              second=blob_volume.with_values(keep))
    # equal away from the plane (trilinear blending of the mask spreads over one voxel)
    pts = cam.pixel_points()
    assert psnr(clipped.rgb, masked.rgb) > 30
    unclipped = reference_render(blob_volume, tf, cam, sample_distance=0.5)
    assert psnr(clipped.rgb, unclipped.rgb) < psnr(clipped.rgb, masked.rgb) - 10
    assert pts.shape == (48, 48, 3)


def test_2d_tf_with_flat_gradient_axis_equals_1d(blob_volume, tf):
    cam = orbit_camera(blob_volume.bounds, 10, 40, size=(40, 40))
    one = reference_render(blob_volume, tf, cam, sample_distance=0.5)
    flat = TransferFunction2D.from_1d(tf, (0.0, 0.2), n_value=4001, n_second=5)
    two = reference_render(blob_volume, flat, cam, sample_distance=0.5)
    assert max_abs_diff(one.rgba, two.rgba) < 1e-6


def test_gradient_opacity_hides_flat_regions():
    vol = ImageVolume(np.pad(np.ones((9, 9, 9)), 6), spacing=(1.0, 1.0, 1.0))
    base = TransferFunction([[0, 1, 1, 1], [1, 1, 1, 1]], [[0, 0], [1, 0.5]])
    edge = TransferFunction(base.color, base.opacity, gradient_opacity=[[0, 0], [0.2, 1]])
    cam = axis_camera(vol.bounds, 2, size=(21, 21), margin=21 / 20)
    a = reference_render(vol, base, cam, sample_distance=1.0).rgba[..., 3]
    b = reference_render(vol, edge, cam, sample_distance=1.0).rgba[..., 3]
    c = 10                                  # centre pixel: the ray crosses the flat core
    assert b[c, c] < a[c, c]
    assert b[c, c] > 0                      # ... but its two boundary layers still show


def test_bad_arguments():
    vol = blob(9)
    cam = axis_camera(vol.bounds, size=(8, 8))
    with pytest.raises(ValueError, match="mode"):
        reference_render(vol, smooth_tf(), cam, mode="average")
    with pytest.raises(ValueError, match="sample_distance"):
        reference_render(vol, smooth_tf(), cam, sample_distance=0)
