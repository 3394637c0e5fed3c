"""The slice-plane refinement of ``improve`` does not depend on the unit of length."""

from __future__ import annotations

import importlib

import numpy as np
import pytest

imp = importlib.import_module("slicefem.meshing.improve")  # the package exports the function

_T = np.linspace(0.0, 2.0 * np.pi, 400, endpoint=False)
DISC = np.c_[np.cos(_T), np.sin(_T)]  # its edges stay whole (-YY): 0.0157 long
EDGES = np.c_[np.arange(400), (np.arange(400) + 1) % 400]


def _refined(scale: float, area: float) -> tuple[np.ndarray, np.ndarray]:  # in unit lengths
    v, t, _ = imp._refine_plane(DISC * scale, None, EDGES,
                                lambda c: np.full(len(c), area * scale**2), 28.0)
    return v / scale, t


@pytest.mark.parametrize("scale", [1e-3, 1e-6, 1e3])
def test_the_refinement_is_the_same_in_any_unit(scale):
    # Triangle's switch parser stops at an exponent: "a1e-09" had been a maximum area of 1
    v1, t1 = _refined(1.0, 3e-3)
    vs, ts = _refined(scale, 3e-3)
    assert len(t1) > 1000
    # the same up to Triangle's rounding at other magnitudes (~1 %)
    assert abs(len(ts) - len(t1)) <= 0.03 * len(t1)
    np.testing.assert_allclose(vs[:400], v1[:400], atol=1e-12)  # the input vertices kept


def test_switch_numbers_have_no_exponent():
    for x in (2.9272e-06, 1e-20, 28.0, 1.5e7):
        s = imp._switch_number(x)
        assert set(s) <= set("0123456789.") and float(s) == pytest.approx(x, rel=1e-12)
