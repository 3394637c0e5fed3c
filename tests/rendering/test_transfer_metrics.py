"""Transfer functions as data, opacity correction, and the image metrics."""

from __future__ import annotations

import numpy as np
import pytest

from slicefem._errors import InputError
from slicefem.rendering.metrics import compare_images, mae, max_abs_diff, psnr, ssim
from slicefem.rendering.transfer import (
    PRESETS,
    TransferFunction,
    TransferFunction2D,
    corrected_opacity,
    load_transfer_function,
    preset,
    save_transfer_function,
)


def test_opacity_correction_composes():
    # Two steps of d/2 must absorb exactly like one step of d.
    a = np.linspace(0, 0.99, 50)
    half = corrected_opacity(a, 0.5, 1.0)
    two_halves = 1 - (1 - half) ** 2
    np.testing.assert_allclose(two_halves, a, atol=1e-12)
    np.testing.assert_allclose(corrected_opacity(a, 2.0, 2.0), a, atol=1e-15)


@pytest.mark.parametrize("name", PRESETS)
def test_presets_shift_and_json_round_trip(tmp_path, name):
    tf = preset(name)
    s = preset(name, shift=150.0)
    v = np.linspace(-1000, 3000, 101)
    np.testing.assert_allclose(s.alpha(v + 150.0), tf.alpha(v), atol=1e-12)
    np.testing.assert_allclose(s.rgb(v + 150.0), tf.rgb(v), atol=1e-12)
    p = save_transfer_function(s, tmp_path / f"{name}.json")
    back = load_transfer_function(p)
    assert np.array_equal(back.color, s.color) and np.array_equal(back.opacity, s.opacity)
    assert back.unit_distance == s.unit_distance and back.name == s.name
    if s.gradient_opacity is not None:
        assert np.array_equal(back.gradient_opacity, s.gradient_opacity)
    assert back.shading == s.shading


def test_2d_round_trip_and_flat_table_equals_1d(tmp_path):
    tf = TransferFunction([[0, 0, 0, 1], [10, 1, 0.5, 0]], [[0, 0], [10, 0.7]],
                          gradient_opacity=None, unit_distance=2.5)
    t2 = TransferFunction2D.from_1d(tf, (0.0, 5.0), n_value=1001, n_second=3)
    v = np.linspace(-2, 12, 97)
    g = np.linspace(0, 7, 97)
    np.testing.assert_allclose(t2.lookup(v, g), tf.rgba(v), atol=1e-12)
    back = load_transfer_function(save_transfer_function(t2, tmp_path / "t2.json"))
    assert isinstance(back, TransferFunction2D)
    np.testing.assert_allclose(back.rgba, t2.rgba, atol=1e-6)
    assert back.unit_distance == 2.5 and back.value_range == t2.value_range


def test_2d_regions_select_value_and_gradient():
    base = TransferFunction([[0, 1, 1, 1], [1, 1, 1, 1]], [[0, 0], [1, 0]])
    t2 = TransferFunction2D.from_regions(base, [{"value": [0.4, 0.6], "second": [2, 4],
                                                 "opacity": 0.8, "color": [1, 0, 0]}],
                                         second_range=(0, 10), n_value=101, n_second=101)
    assert t2.lookup(0.5, 3.0)[3] == pytest.approx(0.8)
    assert t2.lookup(0.5, 8.0)[3] == pytest.approx(0.0)
    assert t2.lookup(0.9, 3.0)[3] == pytest.approx(0.0)
    np.testing.assert_allclose(t2.lookup(0.5, 3.0)[:3], [1, 0, 0])


def test_bad_transfer_functions_raise(tmp_path):
    with pytest.raises(InputError, match="non-decreasing"):
        TransferFunction([[1, 0, 0, 0], [0, 1, 1, 1]], [[0, 0], [1, 1]])
    with pytest.raises(InputError, match=r"\[0, 1\]"):
        TransferFunction([[0, 0, 0, 0], [1, 2, 1, 1]], [[0, 0], [1, 1]])
    with pytest.raises(InputError, match="unit_distance"):
        TransferFunction([[0, 0, 0, 0]], [[0, 0]], unit_distance=0)
    with pytest.raises(InputError, match="unknown preset"):
        preset("skin")
    (tmp_path / "x.json").write_text('{"kind": "3d"}')
    with pytest.raises(InputError, match="unknown transfer function kind"):
        load_transfer_function(tmp_path / "x.json")


def test_metrics_analytic_values():
    a = np.zeros((8, 8, 3))
    b = a.copy()
    b[0, 0, 0] = 0.5
    assert max_abs_diff(a, b) == 0.5
    assert mae(a, b) == pytest.approx(0.5 / a.size)
    assert psnr(a, b) == pytest.approx(10 * np.log10(1 / (0.25 / a.size)))
    assert psnr(a, a) == float("inf")
    u8 = (np.arange(64, dtype=np.uint8).reshape(8, 8))
    assert max_abs_diff(u8, u8.astype(float) / 255) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="same shape"):
        psnr(a, a[:4])


def test_ssim_agrees_with_scikit_image(rng):
    skm = pytest.importorskip("skimage.metrics")
    x = rng.random((48, 48))
    y = np.clip(x + 0.1 * rng.standard_normal(x.shape), 0, 1)
    ours = ssim(x, y)
    ref = skm.structural_similarity(x, y, data_range=1.0, gaussian_weights=True, sigma=1.5,
                                    use_sample_covariance=False)
    assert ours == pytest.approx(ref, abs=0.02)
    assert ssim(x, x) == pytest.approx(1.0)
    assert compare_images(x, y)["ssim"] == pytest.approx(ours)
