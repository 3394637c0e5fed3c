"""Shared fixtures."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


def circle(r: float = 1.0, n: int = 32, cx: float = 0.0, cy: float = 0.0, phase: float = 0.0):
    """A CCW circle polyline, (n, 2)."""
    t = phase + np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.c_[cx + r * np.cos(t), cy + r * np.sin(t)]


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
