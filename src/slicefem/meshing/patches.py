"""Named boundary patches of a tet mesh: outer surface per label, interfaces, caps.

A scene refers to these names (``"enamel"``, ``"dentin/pulp"``, ``"bottom"``) to apply
loads and supports; the mesh writers export them as physical groups / surface sets.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from slicefem.mesh import TET_FACES, TetMesh

__all__ = ["boundary_patches", "face_owners", "patch_points"]


def _all_faces(tets: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Every tet face (outward), its unique-face index and the count of its unique face."""
    faces = tets[:, TET_FACES].reshape(-1, 3)
    key = np.sort(faces, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    return faces, inv, counts


def face_owners(tets: NDArray[np.int64], faces: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The tet whose outward face each given face is, and that face's local number.

    Parameters
    ----------
    tets : (m, 4) int
    faces : (k, 3) int
        Faces of the mesh, oriented outward from the tet sought (as returned by
        :func:`boundary_patches`).

    Returns
    -------
    owner : (k,) int
        Tet index (``-1`` where no tet has that face with that orientation).
    local : (k,) int
        Local face number ``0..3`` in :data:`slicefem.mesh.TET_FACES` order (face ``j``
        is opposite vertex ``j``), ``-1`` where not found.
    """
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    all_f = tets[:, TET_FACES].reshape(-1, 3)

    def canon(f: NDArray[np.int64]) -> NDArray[np.int64]:
        # Rotate each oriented triangle so that its smallest index comes first.
        r = np.argmin(f, axis=1)
        idx = (r[:, None] + np.arange(3)[None, :]) % 3
        return np.take_along_axis(f, idx, axis=1)

    ca, cq = canon(all_f), canon(faces)
    n = int(max(all_f.max(initial=0), faces.max(initial=0))) + 1
    ka = (ca[:, 0] * n + ca[:, 1]) * n + ca[:, 2]
    kq = (cq[:, 0] * n + cq[:, 1]) * n + cq[:, 2]
    order = np.argsort(ka, kind="stable")
    pos = np.searchsorted(ka[order], kq)
    pos = np.minimum(pos, len(order) - 1)
    hit = ka[order][pos] == kq if len(order) else np.zeros(len(kq), bool)
    flat = np.where(hit, order[pos], -1)
    return np.where(hit, flat // 4, -1), np.where(hit, flat % 4, -1)


def boundary_patches(mesh: TetMesh, *, plane_tol: float | None = None) -> dict[str, NDArray[np.int64]]:
    """Named boundary patches: outer surface per label, interfaces, bottom and top caps.

    Parameters
    ----------
    mesh : TetMesh
        Positively oriented tets.
    plane_tol : float, optional
        Distance to ``z = zmin`` / ``z = zmax`` within which a face lies in the cap
        plane; default ``1e-9`` times the mesh extent.

    Returns
    -------
    dict of str to (k, 3) int
        - ``"<label>"``: faces of that label's tets on the outer boundary, oriented
          outward;
        - ``"<a>/<b>"``: faces between a tet of label ``a`` and one of label ``b``, ``a``
          the smaller region id, oriented from ``a`` to ``b`` (outward of ``a``);
        - ``"bottom"`` / ``"top"``: outer faces with all three vertices in the plane
          ``z = zmin`` / ``z = zmax`` (these faces are also in their label's patch).

        Empty patches are left out. Keys are in region-id order, interfaces after the
        labels, then ``bottom``, ``top``.

    Examples
    --------
    >>> import numpy as np
    >>> from slicefem.mesh import TetMesh
    >>> p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], float)
    >>> m = TetMesh(p, [[0, 1, 2, 3], [1, 2, 3, 4][::-1]], region=[1, 2],
    ...             region_names={1: "a", 2: "b"})
    >>> {k: len(v) for k, v in boundary_patches(m).items()}
    {'a': 3, 'b': 3, 'a/b': 1, 'bottom': 1}
    """
    tets = mesh.tets
    names = mesh.region_names
    if mesh.n_tets == 0:
        return {}
    faces, inv, counts = _all_faces(tets)
    tet_of = np.arange(len(faces)) // 4
    reg = mesh.region[tet_of]
    out: dict[str, NDArray[np.int64]] = {}

    outer = counts[inv] == 1
    for r in np.unique(mesh.region):
        sel = outer & (reg == r)
        if sel.any():
            out[names[int(r)]] = np.ascontiguousarray(faces[sel])

    # Interior faces: pair the two occurrences of each shared face.
    shared = np.flatnonzero(counts[inv] == 2)
    order = shared[np.argsort(inv[shared], kind="stable")]
    first, second = order[0::2], order[1::2]
    ra, rb = reg[first], reg[second]
    diff = ra != rb
    first, second, ra, rb = first[diff], second[diff], ra[diff], rb[diff]
    # Orient from the smaller region id: take the occurrence that belongs to it.
    a_occ = np.where(ra < rb, first, second)
    lo, hi = np.minimum(ra, rb), np.maximum(ra, rb)
    if len(lo):
        pairs = np.unique(np.c_[lo, hi], axis=0)
        for a, b in pairs:
            sel = (lo == a) & (hi == b)
            out[f"{names[int(a)]}/{names[int(b)]}"] = np.ascontiguousarray(faces[a_occ[sel]])

    z = mesh.points[:, 2]
    zmin, zmax = float(z.min()), float(z.max())
    if plane_tol is None:
        plane_tol = 1e-9 * max(float(np.ptp(mesh.points, axis=0).max()), 1e-300)
    of = faces[outer]
    fz = z[of]
    for name, z0 in (("bottom", zmin), ("top", zmax)):
        sel = (np.abs(fz - z0) <= plane_tol).all(axis=1)
        if sel.any():
            out[name] = np.ascontiguousarray(of[sel])
    return out


def patch_points(faces: NDArray[np.int64]) -> NDArray[np.int64]:
    """The sorted unique point indices of a patch, ``(p,) int``."""
    return np.unique(np.asarray(faces, np.int64).ravel())
