"""Shared helpers of the simulation tests: face selections and analytic fields."""

from __future__ import annotations

import numpy as np

from slicefem.mesh import boundary_faces


def faces_where(mesh, pred):
    """Boundary faces whose three vertices satisfy ``pred(points) -> bool``."""
    faces = boundary_faces(mesh.tets)[0]
    ok = pred(mesh.points)
    return faces[ok[faces].all(axis=1)]


def all_boundary(mesh):
    return boundary_faces(mesh.tets)[0]


def lame_plane_strain(a, b, p, E, nu):
    """Closed form of materials.md §2.4: (u_r(r), sigma_vm(r))."""
    A = p * a * a / (b * b - a * a)
    B = p * a * a * b * b / (b * b - a * a)

    def ur(r):
        return (1 + nu) / E * ((1 - 2 * nu) * A * r + B / r)

    def vm(r):
        srr, stt, szz = A - B / r**2, A + B / r**2, 2 * nu * A + 0 * r
        return np.sqrt(0.5 * ((srr - stt) ** 2 + (stt - szz) ** 2 + (szz - srr) ** 2))

    return ur, vm


def layered_ring(radii, E, nu, p, outer="fixed"):
    """Exact plane-strain solution of concentric rings (materials.md §2.6).

    Returns ``(A, B)`` arrays with ``u_r = A_k r + B_k / r`` in ring k.
    """
    n = len(E)
    lam = [e * v / ((1 + v) * (1 - 2 * v)) for e, v in zip(E, nu)]
    mu = [e / (2 * (1 + v)) for e, v in zip(E, nu)]
    M = np.zeros((2 * n, 2 * n))
    rhs = np.zeros(2 * n)

    def srr(k, r):  # coefficients of (A_k, B_k) in sigma_rr
        return 2 * (lam[k] + mu[k]), -2 * mu[k] / r**2

    row = 0
    M[row, 0:2] = srr(0, radii[0])
    rhs[row] = -p
    row += 1
    for k in range(n - 1):
        r = radii[k + 1]
        M[row, 2 * k: 2 * k + 2] = [r, 1 / r]
        M[row, 2 * k + 2: 2 * k + 4] = [-r, -1 / r]
        row += 1
        M[row, 2 * k: 2 * k + 2] = srr(k, r)
        M[row, 2 * k + 2: 2 * k + 4] = [-c for c in srr(k + 1, r)]
        row += 1
    r = radii[-1]
    M[row, 2 * n - 2:] = [r, 1 / r] if outer == "fixed" else srr(n - 1, r)
    sol = np.linalg.solve(M, rhs)
    return sol[0::2], sol[1::2], np.array(lam), np.array(mu)
