"""Supports and loads on a :class:`TetMesh`, turned into constraints and load vectors.

Selections are given at the mesh level and mapped to the nodes of the P1/P2 space:

* ``faces`` — boundary faces ``(k, 3)`` (vertex ids, outward): their nodes (P2: with the
  mid-edge nodes), or the surface they span for surface loads;
* ``region`` — a ``(n_tets,)`` boolean mask: all nodes of those tets (support) or their
  volume (body force);
* ``points`` — vertex ids; for P2 an edge node is selected when both its ends are.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from slicefem._errors import InputError
from slicefem.simulation.assembly import assemble_body_force
from slicefem.simulation.quadrature import tri_rule
from slicefem.simulation.space import TetSpace, face_nodes

__all__ = ["Load", "RigidMotionError", "Support", "check_restrained", "dirichlet_arrays",
           "load_vector", "surface_load"]

_COMP = {"x": 0, "y": 1, "z": 2}
_MODE_NAMES = ("translation along x", "translation along y", "translation along z",
               "rotation about x", "rotation about y", "rotation about z")


class RigidMotionError(InputError):
    """The supports leave a rigid-body motion free (the stiffness matrix is singular)."""


def _components(fix: Any) -> tuple[int, ...]:
    if fix is None or fix == "all" or fix == ["all"] or fix == ("all",):
        return (0, 1, 2)
    items = [fix] if isinstance(fix, (str, int)) else list(fix)
    out = []
    for c in items:
        if isinstance(c, (int, np.integer)) and 0 <= int(c) < 3:
            out.append(int(c))
        elif str(c).lower() in _COMP:
            out.append(_COMP[str(c).lower()])
        elif str(c).lower() == "all":
            out.extend((0, 1, 2))
        else:
            raise InputError(f"fix components must be among 'x', 'y', 'z' or 'all'; got {c!r}")
    return tuple(sorted(set(out)))


@dataclass(frozen=True)
class Support:
    """Prescribed displacement components on a selection.

    Attributes
    ----------
    faces : (k, 3) int, optional
    region : (n_tets,) bool, optional
    points : (k,) int, optional
    components : sequence of {"x", "y", "z", "all"} or ints, default: "all"
    displacement : float, (3,) float or callable ``(k, 3) -> (k, 3)``, default: 0
        Prescribed value (mm) of each component (only the fixed components are used).
    name : str, default: ""
    """

    faces: ArrayLike | None = None
    region: ArrayLike | None = None
    points: ArrayLike | None = None
    components: Any = "all"
    displacement: Any = 0.0
    name: str = ""


@dataclass(frozen=True)
class Load:
    """A load on a selection.

    Attributes
    ----------
    kind : {"force", "traction", "pressure", "body"}
        ``force``: a total force (N, (3,)) spread over the faces as a uniform traction
        (consistent nodal loads; P2: vertex nodes get nothing, edge nodes 1/3 of a face's
        share); ``traction``: force per area (MPa, (3,) or callable of the points);
        ``pressure``: ``-p n`` (MPa, scalar or callable), positive pushes into the body;
        ``body``: force per volume (N/mm³, (3,) or callable) on ``region`` (default all).
    value : float, (3,) float or callable
    faces : (k, 3) int, optional
    region : (n_tets,) bool, optional
    name : str, default: ""
    """

    kind: str
    value: Any
    faces: ArrayLike | None = None
    region: ArrayLike | None = None
    name: str = ""


def selection_nodes(space: TetSpace, *, faces: ArrayLike | None = None,
                    region: ArrayLike | None = None, points: ArrayLike | None = None
                    ) -> NDArray[np.int64]:
    """Node ids (of ``space``) of a selection; see the module docstring."""
    parts = []
    if faces is not None:
        f = np.asarray(faces, np.int64).reshape(-1, 3)
        parts.append(face_nodes(space, f).ravel())
    if region is not None:
        mask = np.asarray(region, bool)
        parts.append(space.elements[mask].ravel())
    if points is not None:
        p = np.unique(np.asarray(points, np.int64).ravel())
        parts.append(p)
        if space.order == 2 and len(p):
            sel = np.zeros(space.mesh.n_points, bool)
            sel[p] = True
            both = sel[space.edges[:, 0]] & sel[space.edges[:, 1]]
            parts.append(space.mesh.n_points + np.flatnonzero(both))
    if not parts:
        return np.zeros(0, np.int64)
    return np.unique(np.concatenate(parts))


def dirichlet_arrays(space: TetSpace, supports: list[Support]
                     ) -> tuple[NDArray[np.bool_], NDArray[np.float64], list[NDArray[np.int64]]]:
    """Fixed-DOF mask, prescribed values and the fixed DOFs of each support.

    Later supports overwrite the values of earlier ones on shared DOFs.
    """
    fixed = np.zeros(space.n_dofs, bool)
    values = np.zeros(space.n_dofs)
    per = []
    for s in supports:
        nodes = selection_nodes(space, faces=s.faces, region=s.region, points=s.points)
        if len(nodes) == 0:
            raise InputError(f"support {s.name or ''!s} selects no nodes".replace("  ", " "))
        comps = np.asarray(_components(s.components))
        d = s.displacement
        if callable(d):
            val = np.asarray(d(space.nodes[nodes]), float).reshape(len(nodes), 3)
        else:
            val = np.broadcast_to(np.asarray(d, float), (len(nodes), 3))
        dofs = (3 * nodes[:, None] + comps[None, :])
        fixed[dofs.ravel()] = True
        values[dofs.ravel()] = val[:, comps].ravel()
        per.append(dofs.ravel())
    return fixed, values, per


def surface_load(space: TetSpace, faces: ArrayLike,
                 traction: ArrayLike | Callable[[NDArray[np.float64], NDArray[np.float64]],
                                                ArrayLike]) -> NDArray[np.float64]:
    """Consistent nodal loads of a traction on boundary faces.

    Parameters
    ----------
    space : TetSpace
    faces : (k, 3) int
        Outward boundary faces.
    traction : (3,) float, or callable ``(x (m, 3), n (m, 3)) -> (m, 3)``
        Force per area at points ``x`` with outward unit normals ``n``.

    Returns
    -------
    (n_dofs,) float
    """
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    out = np.zeros(space.n_dofs)
    if len(faces) == 0:
        return out
    p = space.mesh.points[faces]
    cr = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    area = 0.5 * np.linalg.norm(cr, axis=1)
    normal = cr / (2.0 * area[:, None])
    bary, w = tri_rule(4 if callable(traction) else 2 * space.order)
    x = np.einsum("ql,nlk->nqk", bary, p)
    if space.order == 1:
        N = bary
    else:
        e = np.array([[0, 1], [1, 2], [0, 2]])
        N = np.hstack([bary * (2 * bary - 1), 4 * bary[:, e[:, 0]] * bary[:, e[:, 1]]])
    if callable(traction):
        nq = np.broadcast_to(normal[:, None, :], x.shape).reshape(-1, 3)
        t = np.asarray(traction(x.reshape(-1, 3), nq), float).reshape(x.shape)
    else:
        t = np.broadcast_to(np.asarray(traction, float), x.shape)
    fe = np.einsum("n,q,qa,nqk->nak", area, w, N, t)
    nodes = face_nodes(space, faces)
    dofs = (3 * nodes[:, :, None] + np.arange(3)).ravel()
    out += np.bincount(dofs, weights=fe.ravel(), minlength=space.n_dofs)
    return out


def _faces_area(points: NDArray[np.float64], faces: NDArray[np.int64]) -> float:
    p = points[faces]
    return float(0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum())


def load_vector(space: TetSpace, loads: list[Load]) -> NDArray[np.float64]:
    """The assembled load vector of ``loads``, ``(n_dofs,)``."""
    f = np.zeros(space.n_dofs)
    for ld in loads:
        kind = ld.kind.lower()
        if kind == "body":
            f += assemble_body_force(space, ld.value, ld.region)
            continue
        if ld.faces is None:
            raise InputError(f"load {ld.name!r} of type {kind!r} needs faces")
        faces = np.asarray(ld.faces, np.int64).reshape(-1, 3)
        if len(faces) == 0:
            raise InputError(f"load {ld.name!r} of type {kind!r} selects no boundary faces")
        v = ld.value
        if kind == "force":
            total = np.asarray(v, float).reshape(3)
            f += surface_load(space, faces, total / _faces_area(space.mesh.points, faces))
        elif kind == "traction":
            if callable(v):
                f += surface_load(space, faces, lambda x, n, v=v: v(x))
            else:
                f += surface_load(space, faces, np.asarray(v, float).reshape(3))
        elif kind == "pressure":
            if callable(v):
                f += surface_load(space, faces,
                                  lambda x, n, v=v: -np.asarray(v(x), float).reshape(-1, 1) * n)
            else:
                f += surface_load(space, faces, lambda x, n, v=float(v): -v * n)
        else:
            raise InputError(f"load type must be force, traction, pressure or body; got {kind!r}")
    return f


def _components_of_mesh(tets: NDArray[np.int64], n_points: int) -> tuple[int, NDArray[np.int64]]:
    from scipy.sparse.csgraph import connected_components

    r = np.repeat(tets[:, 0], 3)
    c = tets[:, 1:].ravel()
    g = sp.coo_matrix((np.ones(len(r)), (r, c)), shape=(n_points, n_points))
    return connected_components(g, directed=False)


def check_restrained(space: TetSpace, fixed: NDArray[np.bool_]) -> None:
    """Raise :class:`RigidMotionError` unless every connected body is held against all six
    rigid-body motions by the fixed DOFs.

    The test is exact for linear elasticity: the constrained stiffness is singular iff a
    rigid motion of some body vanishes on all its fixed DOFs.
    """
    from slicefem.simulation.solvers import rigid_modes

    mesh = space.mesh
    n_comp, label = _components_of_mesh(mesh.tets, mesh.n_points)
    node_label = label if space.order == 1 else np.r_[label, label[space.edges[:, 0]]]
    fx = fixed.reshape(-1, 3)
    for k in range(n_comp):
        sel = np.flatnonzero(node_label == k)
        B = rigid_modes(space.nodes[sel])
        scale = np.abs(B).max(axis=0)
        B = B / np.where(scale > 0, scale, 1.0)
        Bc = B[fx[sel].ravel()]
        ev, vecs = np.linalg.eigh(Bc.T @ Bc)
        free_modes = vecs[:, ev <= 1e-10 * max(float(ev.max()), 1.0)].T
        if len(free_modes):
            names = []
            for v in free_modes:
                j = np.flatnonzero(np.abs(v) > 1e-6)
                names.append(" + ".join(_MODE_NAMES[i] for i in j) if len(j) > 1
                             else _MODE_NAMES[int(j[0])])
            pts = space.nodes[sel]
            body = (f"body {k + 1} of {n_comp} (points {len(sel)}, bounds "
                    f"{np.round(pts.min(0), 4).tolist()}–{np.round(pts.max(0), 4).tolist()})"
                    if n_comp > 1 else "the model")
            raise RigidMotionError(
                f"{body} is not restrained against rigid motion: {len(free_modes)} free "
                f"mode(s): {'; '.join(names)}. Add supports (fix more components or a larger "
                "patch).")
