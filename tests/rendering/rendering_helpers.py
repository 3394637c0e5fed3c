"""Small synthetic volumes and transfer functions shared by the rendering tests."""

from __future__ import annotations

import numpy as np

from slicefem.rendering.transfer import TransferFunction
from slicefem.volume import ImageVolume


def blob(n: int = 41, spacing: float = 1.0) -> ImageVolume:
    """A smooth anisotropic blob in [0, 1], zero near the border (so ray entry phase does
    not matter), centred in an n^3 grid."""
    c = (n - 1) / 2.0
    x = np.arange(n) - c
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    r = np.sqrt(X ** 2 + (1.2 * Y) ** 2 + (0.9 * Z) ** 2 + 0.3 * X * Y)
    v = np.clip(1.0 - r / (0.38 * n), 0.0, 1.0)
    return ImageVolume(v, spacing=(spacing,) * 3, origin=(-c * spacing,) * 3, name="blob")


def smooth_tf(unit: float = 1.0, scale: float = 1.0) -> TransferFunction:
    return TransferFunction(
        [[0, 0, 0, 0], [0.5, 1.0, 0.3, 0.1], [1, 0.2, 0.6, 1.0]],
        [[0, 0], [0.1, 0.0], [1, 0.08 * scale]], unit_distance=unit, name="smooth")
