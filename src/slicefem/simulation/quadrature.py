"""Quadrature rules on the reference tetrahedron and triangle, in barycentric coordinates.

Each rule is ``(bary (q, 4|3) float, weights (q,) float)`` with weights summing to 1 (multiply
by the element volume / area).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["tet_rule", "tri_rule"]


def _perm_tet(a: float, b: float | None = None) -> NDArray[np.float64]:
    if b is None:  # (a, a, a, 1 - 3a) and permutations: 4 points
        c = 1.0 - 3.0 * a
        return np.array([[c, a, a, a], [a, c, a, a], [a, a, c, a], [a, a, a, c]])
    # (a, a, b, b) and permutations: 6 points
    return np.array([[a, a, b, b], [a, b, a, b], [a, b, b, a],
                     [b, a, a, b], [b, a, b, a], [b, b, a, a]])


def tet_rule(degree: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A positive-weight rule exact for polynomials up to ``degree`` (1, 2, 3 or 5).

    Degree 2 and 3 use the 4-point rule of Keast (degree 3 via the 14-point rule is
    avoided: the 5-point one has a negative weight); degree 4-5 the 14-point rule of
    Walkington / Keast.

    Examples
    --------
    >>> bary, w = tet_rule(2)
    >>> bary.shape, float(w.sum())
    ((4, 4), 1.0)
    """
    if degree <= 1:
        return np.full((1, 4), 0.25), np.ones(1)
    if degree == 2:
        a = 0.1381966011250105
        return _perm_tet(a), np.full(4, 0.25)
    if degree <= 5:
        p = np.vstack([_perm_tet(0.0927352503108912), _perm_tet(0.3108859192633006),
                       _perm_tet(0.0455037041256496, 0.5 - 0.0455037041256496)])
        w = np.r_[np.full(4, 0.01224884051939366), np.full(4, 0.01878132095300264),
                  np.full(6, 0.007091003462846911)] * 6.0
        return p, w / w.sum()
    raise ValueError(f"degree must be <= 5; got {degree}")


def tri_rule(degree: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A positive-weight triangle rule exact up to ``degree`` (1, 2 or 4; Dunavant).

    Examples
    --------
    >>> bary, w = tri_rule(2)
    >>> bary.shape
    (3, 3)
    """
    if degree <= 1:
        return np.full((1, 3), 1.0 / 3.0), np.ones(1)
    if degree == 2:  # edge midpoints
        return np.array([[0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.5, 0.0, 0.5]]), np.full(3, 1 / 3)
    if degree <= 4:
        a, b = 0.445948490915965, 0.091576213509771
        p = np.array([[a, a, 1 - 2 * a], [a, 1 - 2 * a, a], [1 - 2 * a, a, a],
                      [b, b, 1 - 2 * b], [b, 1 - 2 * b, b], [1 - 2 * b, b, b]])
        w = np.r_[np.full(3, 0.223381589678011), np.full(3, 0.109951743655322)]
        return p, w / w.sum()
    raise ValueError(f"degree must be <= 4; got {degree}")
