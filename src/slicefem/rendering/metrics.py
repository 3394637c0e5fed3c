"""Image comparison by metrics (never by bytes): max abs diff, MAE, PSNR, SSIM.

Images are float arrays in [0, 1] or uint8 arrays (divided by 255), shape (h, w) or
(h, w, c); both images must have the same shape.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

__all__ = ["compare_images", "mae", "max_abs_diff", "psnr", "ssim"]


def _as_float(a: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(a)
    if arr.dtype == np.uint8:
        return arr.astype(np.float64) / 255.0
    return arr.astype(np.float64)


def _pair(a: ArrayLike, b: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    x, y = _as_float(a), _as_float(b)
    if x.shape != y.shape:
        raise ValueError(f"images must have the same shape; got {x.shape} and {y.shape}")
    return x, y


def max_abs_diff(a: ArrayLike, b: ArrayLike) -> float:
    """Largest per-channel absolute difference (in [0, 1] units)."""
    x, y = _pair(a, b)
    return float(np.max(np.abs(x - y))) if x.size else 0.0


def mae(a: ArrayLike, b: ArrayLike) -> float:
    """Mean absolute difference."""
    x, y = _pair(a, b)
    return float(np.mean(np.abs(x - y)))


def psnr(a: ArrayLike, b: ArrayLike, data_range: float = 1.0) -> float:
    """Peak signal-to-noise ratio in dB (``inf`` for identical images).

    Examples
    --------
    >>> round(psnr([0.0, 0.0], [0.0, 0.1]), 2)
    23.01
    """
    x, y = _pair(a, b)
    mse = float(np.mean((x - y) ** 2))
    if mse == 0.0:
        return float("inf")
    return float(10.0 * np.log10(data_range ** 2 / mse))


def ssim(a: ArrayLike, b: ArrayLike, data_range: float = 1.0, sigma: float = 1.5) -> float:
    """Mean structural similarity (Wang et al. 2004, Gaussian window ``sigma``), averaged
    over channels."""
    x, y = _pair(a, b)
    if x.ndim == 2:
        x, y = x[..., None], y[..., None]
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    vals = []
    for ch in range(x.shape[-1]):
        p, q = x[..., ch], y[..., ch]
        f = lambda z: ndimage.gaussian_filter(z, sigma, truncate=3.5)  # noqa: E731
        mx, my = f(p), f(q)
        sxx = f(p * p) - mx * mx
        syy = f(q * q) - my * my
        sxy = f(p * q) - mx * my
        s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
        vals.append(float(np.mean(s)))
    return float(np.mean(vals))


def compare_images(a: ArrayLike, b: ArrayLike) -> dict[str, float]:
    """All four metrics, with ``max_abs`` also in 1/255 units (``max_abs_255``)."""
    m = max_abs_diff(a, b)
    return {"max_abs": m, "max_abs_255": m * 255.0, "mae": mae(a, b), "psnr": psnr(a, b),
            "ssim": ssim(a, b)}
