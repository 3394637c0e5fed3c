"""Convergence rates on a manufactured solution (materials.md §2.7), fitted by polyfit."""

from __future__ import annotations

import numpy as np
import pytest

from slicefem.simulation import Load, Material, Support, box_mesh, solve_elasticity
from slicefem.simulation.post import error_norms

from .helpers import all_boundary

PI = np.pi
C = np.array([1.0, 2.0, -1.0])
MAT = Material(1.0, 0.3)


def _trig(x):
    S, Cs = np.sin(PI * x), np.cos(PI * x)
    return S, Cs


def exact(x):
    S, _ = _trig(x)
    s = S.prod(axis=1)
    return s[:, None] * C


def grad_exact(x):
    S, Cs = _trig(x)
    g = PI * np.c_[Cs[:, 0] * S[:, 1] * S[:, 2], S[:, 0] * Cs[:, 1] * S[:, 2],
                   S[:, 0] * S[:, 1] * Cs[:, 2]]
    return C[None, :, None] * g[:, None, :]


def body_force(x):
    """f = -div σ(u*) = -(μ Δu + (λ + μ) ∇ div u) for u* = c s."""
    lam, mu = MAT.lame
    S, Cs = _trig(x)
    s = S.prod(axis=1)
    H = np.empty((len(x), 3, 3))
    for i in range(3):
        for j in range(3):
            if i == j:
                H[:, i, j] = -PI**2 * s
            else:
                k = 3 - i - j
                H[:, i, j] = PI**2 * Cs[:, i] * Cs[:, j] * S[:, k]
    lap = -3 * PI**2 * s[:, None] * C
    return -(mu * lap + (lam + mu) * H @ C)


def study(element, ns):
    hs, l2, en = [], [], []
    for n in ns:
        mesh = box_mesh(n)
        res = solve_elasticity(mesh, MAT, [Support(faces=all_boundary(mesh))],
                               [Load("body", body_force)], element=element, solver="cholmod")
        e = error_norms(res.space, res.node_displacement, exact, grad_exact, res.lam, res.mu)
        hs.append(1.0 / n)
        l2.append(e["l2"])
        en.append(e["energy"])
    rate = lambda err: np.polyfit(np.log(hs), np.log(err), 1)[0]  # noqa: E731
    return rate(l2), rate(en), l2, en


@pytest.mark.slow
@pytest.mark.parametrize(("element", "ns", "want_l2", "want_energy"), [
    ("P1", (6, 12, 24), 2.0, 1.0),
    ("P2", (3, 6, 12), 3.0, 2.0),
])
def test_manufactured_rates(element, ns, want_l2, want_energy):
    r_l2, r_en, l2, en = study(element, ns)
    assert abs(r_l2 - want_l2) <= 0.2
    assert abs(r_en - want_energy) <= 0.2
    assert l2[-1] < l2[0] and en[-1] < en[0]
