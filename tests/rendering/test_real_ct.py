"""Real data: Debian's invesalius-examples skull CT with the bone/teeth presets, a clip plane
and a tooth segmented from it in the same scene."""

from __future__ import annotations

import numpy as np
import pytest

from slicefem.io.ct import INVESALIUS_CRANIUM

pytestmark = [
    pytest.mark.needs_invesalius,
    pytest.mark.slow,
    pytest.mark.skipif(not INVESALIUS_CRANIUM.exists(),
                       reason="Debian package invesalius-examples is not installed "
                       f"({INVESALIUS_CRANIUM} missing); scripts/setup.sh installs it"),
]


@pytest.fixture(scope="module")
def skull():
    from slicefem.io.ct import read_ct
    from slicefem.volume import ImageVolume
    v = read_ct(INVESALIUS_CRANIUM)
    # half resolution in x, y keeps the test quick (128 x 128 x 108)
    return v, ImageVolume(v.values[::2, ::2, :], v.spacing * [2, 2, 1], v.origin, "HU",
                          v.meta)


def test_bone_and_teeth_presets_and_clip(skull):
    from slicefem.rendering import ClipPlane, render_scene
    _, small = skull
    kw = dict(volumes=small, size=(96, 96), azimuth=-90, elevation=0)
    bone = render_scene(tf="bone", **kw)
    teeth = render_scene(tf="teeth", **kw)
    centre = 0.5 * (small.bounds[:3] + small.bounds[3:])
    clipped = render_scene(tf="bone", clip=ClipPlane(tuple(centre), (0, 1, 0)), **kw)
    assert bone.info["mappers"][0]["mapper"] == "fixed_point"
    a_bone, a_teeth = bone.rgba[..., 3], teeth.rgba[..., 3]
    # teeth (> ~1400 HU) are a small part of the bone seen from the front
    assert (a_bone > 0.5).sum() > 3 * (a_teeth > 0.5).sum() > 0
    # teeth lie in the lowest part of this scan (it starts at the upper jaw): the teeth
    # preset's opacity sits lower in the picture than the bone preset's
    rows = np.arange(96)[:, None]
    assert (a_teeth * rows).sum() / a_teeth.sum() > (a_bone * rows).sum() / a_bone.sum() + 3
    assert np.abs(clipped.rgb - bone.rgb).mean() > 0.01      # the cut shows the inside


def test_tooth_reconstructed_from_the_ct_in_the_same_scene(skull, tmp_path):
    from slicefem.rendering import ClipPlane, render_scene
    from slicefem.rendering.realdata import segment_tooth
    full, small = skull
    tooth = segment_tooth(full)
    g = tooth.geometry
    voxel = float(np.prod(full.spacing))
    vol_mm3 = tooth.label.values.sum() * voxel
    if tooth.method == "reconstruction":
        assert g.volume == pytest.approx(vol_mm3, rel=0.25)
    else:
        assert g.volume > 0.5 * vol_mm3
    b = np.r_[g.points.min(0), g.points.max(0)]
    assert (b[3:] - b[:3]).max() < 25.0                     # one tooth, not the jaw
    crop = full.meta  # noqa: F841  (the crop keeps world coordinates)
    centre = 0.5 * (b[:3] + b[3:])
    img = render_scene(g, volumes=small, tf="teeth", mode="dvr", size=(96, 96),
                       clip=ClipPlane(tuple(centre), (0, 1, 0)), clip_mesh=False,
                       azimuth=-90, elevation=10, out=tmp_path / "tooth_in_skull.png")
    assert (tmp_path / "tooth_in_skull.png").stat().st_size > 1000
    assert img.info["mappers"][0]["mapper"] == "fixed_point"
    assert np.isfinite(img.depth).sum() > 5                 # the tooth is drawn (opaque)
