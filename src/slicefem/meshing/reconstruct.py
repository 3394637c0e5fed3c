"""Volumetric reconstruction from parallel planar contours (Boissonnat–Geiger / Nonato).

The pipeline (``shared/reconstruction-spec.md``):

1. **Slices** (:mod:`._slice`): a conforming Delaunay point set per slice containing
   every contour edge (Triangle ``-pD``, input points never moved), quality interior
   points, an exterior frame and void points from the neighbour slices.
2. **Slabs** (:mod:`._slab`): the 3D Delaunay triangulation of each pair of adjacent
   slices (CGAL, exact predicates, symbolic perturbation). The faces lying in a slice
   plane are that slice's 2D Delaunay triangulation; the two slabs at a slice must
   agree and contain every contour sub-edge (a missing sub-edge is split and the slabs
   rebuilt).
3. **Classification** (:mod:`._classify`): slice simplices are internal / contour /
   external per material (flood fill across non-contour edges), tets get their two
   carriers, solid blobs of adjacent slices are linked into components by overlap
   (L2) and reverse tetrahedra (L1); tets joining components are removed.
4. **Subdivision** (:mod:`._subdivide`): every kept tet is cut at mid-slab; its lower
   and upper pieces are kept by the carrier table (§4.2), so each slice section is
   exactly the input region; materials by priority fixed > free > lower id.
5. **Verification**: :func:`slicefem.meshing.verify.verify` when available.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
import shapely
from numpy.typing import NDArray

from slicefem._errors import InputError, MeshingError, VerificationError
from slicefem.contours import ContourStack
from slicefem.mesh import TetMesh
from slicefem.meshing._classify import (
    CONTOUR,
    EXTERNAL,
    INTERNAL,
    SliceClasses,
    classify_slice,
    nested_solids,
)
from slicefem.meshing._graph import components
from slicefem.meshing._parallel import (
    Children,
    attempt,
    auto_workers,
    balanced_chunks,
    map_shared,
)
from slicefem.meshing._repair import (
    LOWER_EDGES,
    UPPER_EDGES,
    Faces,
    MidFaces,
    Rings,
    VertexStars,
    middle_layers,
    repair_mid_faces,
    repair_midpoints,
    repair_region_rings,
    repair_region_vertices,
    repair_rings,
    repair_vertices,
)
from slicefem.meshing._slab import delaunay_3
from slicefem.meshing._slice import SlicePoints, slice_point_sets
from slicefem.meshing._smooth import move_cut_vertices, target_lambda
from slicefem.meshing._subdivide import cut_vertices, pieces, pieces_layers
from slicefem.meshing.resample import resampled

__all__ = ["Reconstruction", "reconstruct"]

#: Overlap threshold of link L2 (fraction of the smaller blob's area).
OVERLAP_FRACTION = 0.01
#: Rounds of "split a missing contour sub-edge and rebuild".
MAX_CONFORM_ROUNDS = 8
#: Rounds of "break the sliver T22s that have an internal edge and rebuild".
MAX_SLIVER_ROUNDS = 2
#: Most layers of a slab with ``levels="auto"`` (lower, middle ones, upper).
MAX_LAYERS = 5


@dataclass(frozen=True, slots=True)
class Reconstruction:
    """Result of :func:`reconstruct`.

    Attributes
    ----------
    mesh : TetMesh
        Positive tets; ``region`` = the stack's label ids; cell data ``slab`` and
        ``layer`` (0 lower part of its slab, 1 upper part, 2, 3, ... the middle parts
        of a slab cut in more layers, from below); point data ``slice``
        (slice index, -1 for mid-slab vertices).
    report : dict
        Counts, stage times (s), per-label volumes, tolerance figures.
    verification : object or None
        What :func:`slicefem.meshing.verify.verify` returned, or None.
    """

    mesh: TetMesh
    report: dict[str, Any] = field(default_factory=dict)
    verification: Any = None


# ---------------------------------------------------------------------------- helpers
def _slab_points(S: list[SlicePoints], z: NDArray[np.float64], k: int) -> NDArray[np.float64]:
    a, b = S[k].xy, S[k + 1].xy
    return np.concatenate([np.column_stack((a, np.full(len(a), z[k]))),
                           np.column_stack((b, np.full(len(b), z[k + 1])))])


def _split_tets(tets: NDArray[np.int64], nA: int):  # noqa: ANN202
    """Sort each tet's vertices (slice-k first, then by id); return (kind, sorted, odd):
    the number of slice-k vertices, the sorted tet and whether the sort was an odd
    permutation."""
    return _split_tets_nb(np.ascontiguousarray(tets, np.int64), nA)


@numba.njit(cache=True)
def _split_tets_nb(tets, nA):  # noqa: ANN001, ANN202
    m = len(tets)
    kind = np.empty(m, np.int64)
    v = tets.copy()
    odd = np.zeros(m, np.bool_)
    big = np.int64(1) << 40
    for i in range(m):
        inv = 0
        # insertion sort on (is upper, id), counting swaps
        for a in range(1, 4):
            x = v[i, a]
            kx = x + big * (x >= nA)
            b = a
            while b > 0:
                y = v[i, b - 1]
                if y + big * (y >= nA) <= kx:
                    break
                v[i, b] = y
                b -= 1
                inv += 1
            v[i, b] = x
        c = 0
        for a in range(4):
            c += v[i, a] < nA
        kind[i] = c
        odd[i] = inv % 2 == 1
    return kind, v, odd


def _carrier_classes(kind, v, nA, CA: SliceClasses, CB: SliceClasses):  # noqa: ANN001, ANN202
    """Class tables ``(R+1, m)`` of the lower (slice k) and upper (slice k+1) carriers
    (``v`` as :func:`_split_tets` sorts it: each slice's vertices in increasing order)."""
    R1 = CA.tri_cls.shape[0]
    m = len(kind)
    c1 = np.zeros((R1, m), np.int8)
    c2 = np.zeros((R1, m), np.int8)
    i3, i2, i1 = (np.flatnonzero(kind == t) for t in (3, 2, 1))
    if len(i3):
        c1[:, i3] = CA.tri_cls[:, CA.lookup_tri(v[i3, :3], presorted=True)]
        c2[:, i3] = CB.vert_cls[:, v[i3, 3] - nA]
    if len(i2):
        c1[:, i2] = CA.edge_cls[:, CA.lookup_edge(v[i2, :2])]
        c2[:, i2] = CB.edge_cls[:, CB.lookup_edge(v[i2, 2:] - nA)]
    if len(i1):
        c1[:, i1] = CA.vert_cls[:, v[i1, 0]]
        c2[:, i1] = CB.tri_cls[:, CB.lookup_tri(v[i1, 1:] - nA, presorted=True)]
    return c1, c2


def _components(kind, v, nA, c1, c2, CA: SliceClasses, CB: SliceClasses, j: int):  # noqa: ANN001, ANN202
    """Component id of every slab vertex in ``U_{j+1}`` (-1 outside): union-find of the
    blobs of both slices by overlap (L2) and reverse tetrahedra (L1)."""
    nb_a, nb_b = CA.n_blobs[j], CB.n_blobs[j]
    rows, cols = [], []
    # L2: overlap
    for i, pa in enumerate(CA.blob_polygons[j]):
        for k, pb in enumerate(CB.blob_polygons[j]):
            if not shapely.intersects(pa, pb):
                continue
            ov = shapely.area(shapely.intersection(pa, pb))
            if ov >= OVERLAP_FRACTION * min(pa.area, pb.area):
                rows.append(i)
                cols.append(nb_a + k)
    # L1: reverse tets, both in-plane edges internal
    rev = np.flatnonzero((kind == 2) & (c1[j] == INTERNAL) & (c2[j] == INTERNAL))
    if len(rev):
        ba = CA.vert_blob[j, v[rev, 0]]
        bb = CB.vert_blob[j, v[rev, 2] - nA]
        ok = (ba >= 0) & (bb >= 0)
        rows.extend(ba[ok].tolist())
        cols.extend((nb_a + bb[ok]).tolist())
    n = nb_a + nb_b
    if n == 0:
        return np.full(CA.n + CB.n, -1, np.int64)
    comp = components(n, np.array(rows, np.int64), np.array(cols, np.int64))
    blob = np.concatenate((CA.vert_blob[j],
                           np.where(CB.vert_blob[j] >= 0, CB.vert_blob[j] + nb_a, -1)))
    return np.where(blob >= 0, comp[np.maximum(blob, 0)], -1).astype(np.int64)


@numba.njit(cache=True, nogil=True)
def _inter(comp, v):  # noqa: ANN001, ANN202
    """Tets whose vertices (outside the solid ignored) lie in two components."""
    out = np.zeros(len(v), np.bool_)
    for t in range(len(v)):
        c0 = -1
        for c in range(4):
            x = comp[v[t, c]]
            if x >= 0:
                if c0 < 0:
                    c0 = x
                elif x != c0:
                    out[t] = True
                    break
    return out


def _keep_table(c1, c2):  # noqa: ANN001, ANN202
    """Carrier table §4.2: (keep lower, keep upper)."""
    lower = (c1 == INTERNAL) | ((c1 == CONTOUR) & (c2 != EXTERNAL))
    upper = (c2 == INTERNAL) | ((c2 == CONTOUR) & (c1 != EXTERNAL))
    return lower, upper


# ---------------------------------------------------------------------------- main
def reconstruct(
    stack: ContourStack,
    *,
    tolerance: float | None = None,
    size: float | None = None,
    levels: str | int = "auto",
    progress: bool = False,
    verify: bool = True,
    workers: int = 0,
    smooth: bool = False,
    _debug: dict | None = None,
) -> Reconstruction:
    """Tetrahedral mesh of the solid bounded by a stack of contours, slice-exact.

    Parameters
    ----------
    stack : ContourStack
        At least two slices.
    tolerance : float, optional
        Resample the contours first towards the slice spacing, each within this
        distance of the input (:func:`slicefem.meshing.resample.resampled`); exactness
        and verification then refer to the resampled contours, and the report's
        ``tolerance`` entry gives the measured deviation from the input.
    size : float, optional
        Interior point spacing; default max(local slab height, median contour edge).
    levels : "auto" or 2
        Cut levels per slab: ``2``, two layers (λ = 1/2) everywhere; ``"auto"``, n layers
        (λ = 1/n, ..., (n-1)/n; n up to :data:`MAX_LAYERS`) in the slabs where two would
        leave a cut vertex pinched on a region surface (a cross edge whose lower and
        upper rings hold three levels): three, or more where one middle layer cannot
        serve every such ring (:func:`~slicefem.meshing._repair.middle_layers`).
    progress : bool, default: False
        Show a tqdm bar over slabs (stderr).
    verify : bool, default: True
        Run :func:`slicefem.meshing.verify.verify` (when that module is present) and
        raise :class:`VerificationError` if a property fails.
    workers : int, default: 0
        Processes: 1 runs everything here; ``n`` > 1 shares the slab Delaunay
        triangulations and the slice classifications out among this process and
        ``n - 1`` forked children, and runs the per-slab stage (tet classification,
        repair, pieces) in ``n`` chunks of slabs at the same time (:mod:`._parallel`);
        0 (auto) means 2 on a machine with two cores, one of them idle (load average),
        for stacks whose slice points number in :data:`PARALLEL_POINTS`, else 1. The mesh and the report's
        figures do not depend on it (the per-stage times then add up the processes'
        times); the report's ``workers`` says how many ran. Ignored (1) with ``_debug``.
    smooth : bool, default: False
        Spec §4.6: move the cut vertices of two-layer slabs along their cross edges
        towards the zero of the interpolated signed distances to the surface they cross
        (:mod:`slicefem.meshing._smooth`; λ in [0.2, 0.8], each move kept only if every
        tet at the vertex stays positive), softening the flat floors and ceilings at
        mid-slab. Slice vertices never move: the sections stay exact. The report's
        ``smoothing`` entry counts the moves.

    Returns
    -------
    Reconstruction

    Raises
    ------
    InputError
        Fewer than two slices, or a tolerance that is not a positive finite distance.
    MeshingError
        A slab triangulation that cannot be made to contain the contours.
    VerificationError
        The mesh failed verification (``verify=True``).

    Examples
    --------
    >>> import numpy as np
    >>> from slicefem.contours import ContourStack
    >>> t = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    >>> c = np.c_[np.cos(t), np.sin(t)]
    >>> r = reconstruct(ContourStack.from_arrays([0.0, 0.5, 1.0], [[c], [c], [c]]), verify=False)
    >>> bool(np.all(r.mesh.volumes > 0))
    True
    """
    if levels not in ("auto", 2):
        raise ValueError(f"levels must be 'auto' or 2; got {levels!r}")
    if stack.n_slices < 2:
        raise InputError(f"a reconstruction needs at least 2 slices; the stack has {stack.n_slices}")
    times: dict[str, float] = {}
    report: dict[str, Any] = {}
    t0 = time.perf_counter()
    if tolerance is not None:
        stack, res = resampled(stack, tolerance)
        report["tolerance"] = {**res, "note": "exactness refers to the resampled contours"}
    z = stack.z
    R = stack.n_regions
    S = slice_point_sets(stack, size=size)
    times["slices"] = time.perf_counter() - t0

    # --- slabs, with the conformity loop
    t1 = time.perf_counter()
    n_slabs = stack.n_slices - 1
    # per slab: (kind, sorted tets, odd) of its Delaunay tets (:func:`_split_tets`)
    slab_tets: list[tuple | None] = [None] * n_slabs
    dirty = set(range(n_slabs))
    classes: list[SliceClasses | None] = [None] * stack.n_slices
    solids = [nested_solids(sl, R) for sl in stack.slices]
    rounds = 0
    sliver_rounds = 0
    t_classify = 0.0
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_slabs, desc="slabs", unit="slab", leave=False)
    n_workers = 1 if _debug is not None else auto_workers(
        workers, sum(len(s.xy) for s in S), PARALLEL_POINTS)
    while True:
        todo = sorted(dirty)
        for k, tets in zip(todo, _delaunay_slabs(S, z, todo, n_workers)):
            slab_tets[k] = tets
        if bar is not None and rounds == 0:
            bar.update(len(todo))
        tc = time.perf_counter()
        split: dict[int, NDArray[np.int64]] = {}
        conflict = None
        need = [k for k in range(stack.n_slices)
                if classes[k] is None or ({k - 1, k} & dirty)]
        # each slice on its own (an error is raised where the loop below reaches it)
        found = map_shared(lambda k: attempt(_classify, k, S, slab_tets, stack, solids[k]),
                           need, [len(S[k].xy) for k in need], n_workers)
        for k, res in zip(need, found):
            if isinstance(res, BaseException):
                raise res
            C, agree = res
            if not agree:
                conflict = k
                break
            classes[k] = C
            if len(C.missing):
                split[k] = C.missing
                classes[k] = None
        if conflict is not None:
            # Not reachable by construction: both slabs' faces on a slice are its 2D
            # Delaunay triangulation under CGAL's symbolic perturbation, which depends on
            # the slice's points only (tests/meshing/test_slab_agreement.py). A mismatch is
            # a bug (the only one seen mixed point ids), not an input to work around.
            raise MeshingError(f"slice {conflict} (z={z[conflict]:g}): the slabs below "
                               "and above disagree on the slice triangulation")
        # after the loop: the slabs' ids of slice k still count its old points when
        # slice k + 1 is checked
        for k, missing in split.items():
            S[k] = _split_edges(S[k], missing)
        changed = set(split)
        if not changed and sliver_rounds < MAX_SLIVER_ROUNDS:
            changed = _break_slivers(S, z, slab_tets, classes)
            sliver_rounds += 1
            for k in changed:
                classes[k] = None
        t_classify += time.perf_counter() - tc
        if not changed:
            break
        rounds += 1
        if rounds > MAX_CONFORM_ROUNDS:
            raise MeshingError("contour edges still missing from the slab triangulation after "
                               f"{MAX_CONFORM_ROUNDS} rounds of splitting")
        dirty = {j for k in changed for j in (k - 1, k) if 0 <= j < n_slabs}
    if bar is not None:
        bar.close()
    times["delaunay"] = time.perf_counter() - t1 - t_classify

    # --- global vertex ids: slice points first
    offsets = np.r_[0, np.cumsum([len(s.xy) for s in S])]
    pts = [np.column_stack((s.xy, np.full(len(s.xy), z[k]))) for k, s in enumerate(S)]
    n_points = int(offsets[-1])

    # --- per slab: classification of tets, components, pieces
    # (the output arrays grow in place slab by slab: see :func:`_append`)
    out_tets = np.empty((0, 4), np.int64)
    out_region = np.empty(0, np.int32)
    out_layer = np.empty(0, np.int8)
    n_sub = []
    per_slab = []
    t_sub = 0.0
    t_repair = 0.0
    three = levels == "auto"
    base = n_points
    # The slabs are chained only by ``touch`` (slice vertices that the slab below
    # touches with an intermediate region) and by the numbering of the cut vertices.
    # With workers, each later chunk of slabs runs ahead in a child from an empty
    # ``touch`` (numbering from ``base``); a slab's result stands where its ``touch`` was
    # right (once one is, the rest of its chunk is), else it is redone here.
    parts = balanced_chunks([len(t[0]) for t in slab_tets], n_workers)
    ahead: dict[int, tuple] = {}
    touch = np.zeros(len(S[0].xy), bool)
    to_smooth = []  # per two-layer slab: (cut vertex ids, a, b, target λ), smooth=True
    sm = stack if smooth else None
    with Children([lambda r=r: _slab_chunk(r, S, z, classes, slab_tets, R, three, offsets, base,
                                           sm)
                   for r in parts[1:]]) as kids:
        for k in range(n_slabs):
            for i, r in enumerate(parts[1:]):
                if r.start == k:
                    got = kids.result(i)
                    if isinstance(got, BaseException):
                        raise got
                    ahead = {kk: (tk, pk) for kk, tk, pk in got}
                    del got
            guess = ahead.pop(k, None)
            if guess is not None and np.array_equal(guess[0], touch):
                p = guess[1]
                if isinstance(p, BaseException):
                    raise p
                slab_tets[k] = None
            else:
                p = _slab_stage(k, S, z, classes, slab_tets, R, three, offsets, n_points, touch,
                                sm, _debug is not None)
            sub = p.sub
            if p.first_point != n_points:  # cut vertices numbered from ``base`` in a child
                sub = np.where(sub >= base, sub + (n_points - p.first_point), sub)
            if p.smooth is not None:
                to_smooth.append((p.smooth[0] + (n_points - p.first_point), *p.smooth[1:]))
            touch = p.touch
            t_classify += p.t_classify
            t_repair += p.t_repair
            t_sub += p.t_sub
            if p.debug is not None:
                _debug.setdefault("slabs", []).append(p.debug)
            pts.append(p.mid)
            n_points += len(p.mid)
            _append(out_tets, sub)
            _append(out_region, p.reg)
            _append(out_layer, p.layer)
            n_sub.append(len(sub))
            per_slab.append(p.info)
            del sub, p, guess
    times["classify"] = t_classify - t_repair
    times["repair"] = t_repair
    ts = time.perf_counter()
    if len(out_tets) == 0:
        raise MeshingError("the reconstruction is empty: no slab joins two slices")
    # drop unused points (frame, exterior Steiner points); renumber in place
    used_p = _used_nb(out_tets, n_points)
    remap = np.full(n_points, -1, np.int64)
    remap[used_p] = np.arange(int(used_p.sum()))
    if _debug is not None:
        _debug.update(points=np.concatenate(pts), remap=remap, S=S, classes=classes)
    _renumber_nb(out_tets, remap)
    if smooth:
        cid, ca, cb, clam = ((np.concatenate(c) for c in zip(*to_smooth)) if to_smooth else
                             (np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)),
                              np.zeros(0)))
        cid = remap[cid]
        u = cid >= 0           # (a cut vertex of no kept tet is gone)
        to_smooth = (cid[u], ca[u], cb[u], clam[u])
    del remap
    starts = np.cumsum([0] + [len(p) for p in pts])
    kept = [used_p[a:b] for a, b in zip(starts[:-1], starts[1:])]
    n_kept = np.array([int(u.sum()) for u in kept])
    points = np.empty((int(n_kept.sum()), 3))
    for i, (a, b) in enumerate(zip(np.cumsum(n_kept) - n_kept, np.cumsum(n_kept))):
        np.compress(kept[i], pts[i], axis=0, out=points[a:b])
        pts[i] = None
    del pts, kept
    if smooth:
        report["smoothing"] = move_cut_vertices(points, out_tets, out_region, *to_smooth)
    point_slice = np.repeat(np.r_[np.arange(len(S)), np.full(len(n_kept) - len(S), -1)], n_kept)
    slab = np.repeat(np.arange(n_slabs, dtype=np.int16 if n_slabs < 2**15 else np.int32), n_sub)
    mesh = TetMesh(points, out_tets, out_region, stack.region_names,
                   point_data={"slice": point_slice},
                   cell_data={"slab": slab, "layer": out_layer})
    del points, point_slice, out_tets, out_region, out_layer, slab
    times["subdivide"] = t_sub + time.perf_counter() - ts
    # per-label volumes in blocks (no array of all tet volumes)
    vols = np.zeros(R + 1)
    for a in range(0, mesh.n_tets, BLOCK):
        vols += np.bincount(mesh.region[a:a + BLOCK], minlength=R + 1,
                            weights=_volumes(mesh.points, mesh.tets[a:a + BLOCK]))
    report.update({
        "points": mesh.n_points,
        "tets": mesh.n_tets,
        "contour_points": stack.n_points,
        "slices": stack.n_slices,
        "labels": {lab: i + 1 for i, lab in enumerate(stack.labels)},
        "volumes": {stack.labels[r - 1]: float(vols[r]) for r in range(1, R + 1)},
        "conform_rounds": rounds,
        "per_slab": per_slab,
        "workers": n_workers,
    })
    verification = None
    tv = time.perf_counter()
    if verify:
        verification = _run_verify(mesh, stack)
    times["verify"] = time.perf_counter() - tv
    times["total"] = time.perf_counter() - t0
    report["times"] = times
    return Reconstruction(mesh, report, verification)


@dataclass(slots=True)
class _SlabPieces:
    """What :func:`_slab_stage` makes of one slab."""

    sub: NDArray[np.int64]      # its tets (global ids; cut vertices from ``first_point``)
    reg: NDArray[np.int64]
    layer: NDArray[np.int8]
    mid: NDArray[np.float64]    # its cut vertices
    first_point: int
    touch: NDArray[np.bool_]    # for the next slab (:func:`_touching_vertices`)
    info: dict
    t_classify: float           # repair included
    t_repair: float
    t_sub: float
    smooth: tuple | None        # (cut vertex ids, a, b, target λ) with ``smooth``
    debug: dict | None


def _slab_stage(k, S, z, classes, slab_tets, R, three, offsets, first_point,  # noqa: ANN001, ANN202
                touch, sm, debug):
    """Classification, components, repair and pieces of slab ``k`` (its Delaunay tets
    are taken out of ``slab_tets``). ``touch`` marks the slice-k vertices that the slab
    below touches with an intermediate region; the cut vertices get ids from
    ``first_point`` on. ``sm``: the stack with ``smooth=True``, else None."""
    tc = time.perf_counter()
    n_points = first_point
    nA = len(S[k].xy)
    CA, CB = classes[k], classes[k + 1]
    kind, v, odd = slab_tets[k]
    slab_tets[k] = None
    c1, c2 = _carrier_classes(kind, v, nA, CA, CB)
    flat = _flat(_slab_points(S, z, k), v, kind)
    # nested solids U_1 ⊇ U_2 ⊇ ... : carrier table per level, intersected downwards
    lower = np.zeros((R, len(kind)), bool)
    upper = np.zeros((R, len(kind)), bool)
    n_inter = 0
    blocked = np.zeros((R, len(kind)), bool)
    for j in range(R):
        inter = _inter(_components(kind, v, nA, c1, c2, CA, CB, j), v)
        lo, up = _keep_table(c1[j], c2[j])
        # Slivers (near-coplanar parents, e.g. parallel contour edges of scaled
        # contours) would give sub-tets of rounding-level volume of either sign. One
        # whose carriers are both contour simplices is free on both sides and touches
        # the slices only along them: drop it (the surface takes its inner faces).
        peel = flat & (c1[j] == CONTOUR) & (c2[j] == CONTOUR)
        blocked[j] = inter | peel
        lo &= ~blocked[j]
        up &= ~blocked[j]
        if j:
            lo &= lower[j - 1]
            up &= upper[j - 1]
        lower[j], upper[j] = lo, up
        n_inter += int(inter.sum()) if j == 0 else 0
    n_peel = int((flat & ~(lower[0] | upper[0])).sum())
    level_lower = lower.sum(0)
    level_upper = upper.sum(0)
    tr = time.perf_counter()
    n_touch = _separate_touching(kind, v, nA, level_lower, c1, blocked, touch)
    rep, level_mid = _repair(kind, v, odd, level_lower, level_upper, c1, c2, blocked,
                             np.concatenate([CA.vert_cls, CB.vert_cls], axis=1), touch,
                             three=three)
    n_layers = 2 + len(level_mid)
    rep["layers"] = n_layers
    t_repair = time.perf_counter() - tr
    touch_out = _touching_vertices(kind, v, nA, level_upper, c2, len(S[k + 1].xy))
    rep["touching_pieces_moved"] = n_touch
    lower, upper = level_lower > 0, level_upper > 0
    n_flat_kept = int((flat & (lower | upper)).sum())
    t_classify = time.perf_counter() - tc
    ts = time.perf_counter()
    used = np.flatnonzero(lower | upper)
    # cut vertices: one per cross edge of a kept tet
    cut_all, cross = cut_vertices(kind, v, lower | upper, (0, nA), n_points)
    ea, eb = cross[:, 0], cross[:, 1]
    pa = np.column_stack((S[k].xy, np.full(nA, z[k])))
    pb = np.column_stack((S[k + 1].xy, np.full(len(S[k + 1].xy), z[k + 1])))
    # the first cut plane, λ = 1/n
    mid = pa[ea] + (pb[eb - nA] - pa[ea]) / n_layers
    mid[:, 2] = z[k] + (z[k + 1] - z[k]) / n_layers
    # global ids of slab vertices
    g = np.concatenate((np.arange(nA) + offsets[k], np.arange(len(pb)) + offsets[k + 1]))
    vg = g[v[used]]
    vg_all = np.zeros((len(kind), 4), np.int64)
    vg_all[used] = vg
    to_smooth = None
    if sm is not None and not level_mid:
        lam = target_lambda(sm.slices[k], sm.slices[k + 1], pa[ea, :2],
                            pb[eb - nA, :2], CA.vert_cls[:, ea], CB.vert_cls[:, eb - nA])
        sel = np.flatnonzero(~np.isnan(lam))
        to_smooth = (n_points + sel, pa[ea[sel]], pb[eb[sel] - nA], lam[sel])
    if not level_mid:
        sub, parent, layer = pieces(kind, vg_all, cut_all, lower, upper, odd)
        reg = np.where(layer == 0, level_lower[parent], level_upper[parent])
    else:
        # n layers (R4): cuts at 1/n, then the part above as a slab of n - 1 layers
        lev = [level_lower, *level_mid, level_upper]
        sub, parent, li, planes = pieces_layers(kind, vg_all, cut_all,
                                                [x > 0 for x in lev], odd, n_points,
                                                n_points + len(mid))
        reg = np.choose(li, [x[parent] for x in lev])
        # layer ids: 0 lower, 1 upper, 2, 3, ... the middle layers from below
        layer = np.where(li == n_layers - 1, 1, np.where(li == 0, 0, li + 1)).astype(np.int8)
        new = [mid]
        for i, e in enumerate(planes):
            # plane (i + 2)/n: 1/(n - i - 1) of the way from the plane below up
            below = np.concatenate(new)[e[:, 0] - n_points]
            q = below + (pb[e[:, 1] - offsets[k + 1]] - below) / (n_layers - i - 1)
            q[:, 2] = z[k] + (i + 2) * (z[k + 1] - z[k]) / n_layers
            new.append(q)
        mid = np.concatenate(new)
    dbg = None
    if debug:
        dbg = dict(kind=kind, v=g[v], cut=cut_all, c1=c1, c2=c2,
                   level_lower=level_lower, level_upper=level_upper, level_mid=level_mid,
                   flat=flat, sub=sub, parent=parent, layer=layer, first_point=n_points)
    info = {"slab": k, "points": int(len(pa) + len(pb)), "delaunay_tets": int(len(kind)),
            "kept_whole": int((lower & upper).sum()),
            "cut": int((lower ^ upper).sum()), "inter_component": n_inter,
            "tets": len(sub), "slivers_dropped": n_peel,
            "slivers_kept": n_flat_kept,
            **rep}
    return _SlabPieces(sub, reg, layer, mid, first_point, touch_out, info, t_classify, t_repair,
                       time.perf_counter() - ts, to_smooth, dbg)


def _slab_chunk(r, S, z, classes, slab_tets, R, three, offsets, first, sm):  # noqa: ANN001, ANN201
    """Yield ``(k, touch, pieces or the exception)`` of :func:`_slab_stage` for the slabs
    ``k`` in the range ``r``, from an empty ``touch`` and cut vertices numbered from
    ``first`` (a worker's chunk, run ahead of the parent: see :func:`reconstruct`)."""
    touch = np.zeros(len(S[r.start].xy), bool)
    for k in r:
        p = attempt(_slab_stage, k, S, z, classes, slab_tets, R, three, offsets, first, touch,
                    sm, False)
        yield k, touch, p
        if isinstance(p, BaseException):
            return
        touch, first = p.touch, first + len(p.mid)


def _repair(kind, v, odd, level_lower, level_upper, c1, c2, blocked, vcls, touch=None,  # noqa: ANN001, ANN202
            rounds=8, three=True):
    """Repairs R1 (fans around contour edges), R2 (rings around cross edges) and R3
    (pieces at a slice vertex face-connected), on free pieces, until nothing changes;
    then, with ``three``, the levels of the middle pieces, layer by layer from below,
    where the slab needs more than two layers (R4,
    :func:`~slicefem.meshing._repair.middle_layers`), else ``[]``. Returns
    ``(figures, list of middle levels)``.

    Only the band of parents touching a contour vertex (of some level) can need a
    repair: elsewhere every piece is fixed. ``vcls`` is the (R, n) vertex class table of
    the slab's vertices."""
    contour = vcls == CONTOUR
    contour_any = contour.any(0)
    band = np.flatnonzero(contour_any[v].any(1))
    out = {"rings_broken": 0, "rings_fixed": 0, "rings_left": 0, "pinched_vertices": 0,
           "vertices_fixed": 0, "vertices_left": 0, "region_rings_fixed": 0,
           "region_rings_left": 0, "region_vertices_fixed": 0, "region_vertices_left": 0}
    if len(band) == 0:
        return out, []
    kb, vb, ob = kind[band], v[band], odd[band]
    lo, up = level_lower[band], level_upper[band]
    c1b, c2b, bb = c1[:, band], c2[:, band], blocked[:, band]
    rings = Rings(kb, vb, ob)
    fans_l = Rings(kb, vb, ob, LOWER_EDGES)
    fans_u = Rings(kb, vb, ob, UPPER_EDGES)
    faces = Faces(vb)   # shared by the vertex stars and mid faces
    stars_l = VertexStars(kb, vb, False, contour_any, faces)
    stars_u = VertexStars(kb, vb, True, contour_any, faces)

    def anchors(r, both):  # noqa: ANN001, ANN202
        a, b = r.edge_keys // r.n, r.edge_keys % r.n
        if both == "a":
            return contour[:, a]
        if both == "b":
            return contour[:, b]
        return contour[:, a] & contour[:, b]

    an_rl, an_ru = anchors(rings, "a"), anchors(rings, "b")
    mids = MidFaces(kb, vb, faces)
    del faces  # its keys, order and neighbours (12 ints per parent) are not needed now
    own2 = np.concatenate([c1b, c2b], axis=1)
    blk2 = np.concatenate([bb, bb], axis=1)
    an_fl, an_fu = anchors(fans_l, "ab"), anchors(fans_u, "ab")
    an_rl_any, an_ru_any = an_rl.any(0), an_ru.any(0)
    for rnd in range(rounds):
        before = (lo.copy(), up.copy())
        stats = [repair_rings(fans_l, lo, c1b, bb, an_fl, partner=(up, c2b)),
                 repair_rings(fans_u, up, c2b, bb, an_fu, partner=(lo, c1b)),
                 repair_rings(rings, lo, c1b, bb, an_rl),
                 repair_rings(rings, up, c2b, bb, an_ru)]
        vstats = [repair_vertices(stars_l, lo, c1b, bb, contour),
                  repair_vertices(stars_u, up, c2b, bb, contour),
                  repair_midpoints(rings, lo, up, c1b, c2b, bb, an_rl | an_ru)]
        # materials: region surfaces (moves between levels of free pieces only)
        n_sep = 0 if touch is None else _separate_touching(kb, vb, 0, lo, c1b, bb, touch)
        vr = [repair_region_vertices(stars_l, lo, c1b, bb),
              repair_region_vertices(stars_u, up, c2b, bb)]
        both = np.concatenate((lo, up))
        mstats = repair_mid_faces(mids, both, own2, blk2)
        lo[:], up[:] = both[:len(lo)], both[len(lo):]
        rstats = [repair_region_rings(rings, lo, c1b, bb, an_rl_any),
                  repair_region_rings(rings, up, c2b, bb, an_ru_any)]
        out["region_rings_fixed"] += sum(s_["fixed"] for s_ in rstats) + mstats["fixed"]
        out["region_rings_left"] = sum(s_["left"] for s_ in rstats) + mstats["left"]
        out["region_vertices_fixed"] += sum(s_["fixed"] for s_ in vr)
        out["region_vertices_left"] = sum(s_["left"] for s_ in vr)
        if rnd == 0:
            out["rings_broken"] = sum(s_["broken"] for s_ in stats)
            out["pinched_vertices"] = sum(s_["pinched"] for s_ in vstats)
        out["rings_fixed"] += sum(s_["fixed"] for s_ in stats)
        out["vertices_fixed"] += sum(s_["fixed"] for s_ in vstats)
        out["rings_left"] = sum(s_["left"] for s_ in stats)
        out["vertices_left"] = sum(s_["left"] for s_ in vstats)
        # stop when a round changed nothing (a round whose repairs undo each other is
        # not clean: the next one starts from the other state)
        moved = n_sep + sum(s_["fixed"] for s_ in stats + vstats + rstats + vr + [mstats])
        if moved == 0 or (np.array_equal(before[0], lo) and np.array_equal(before[1], up)
                          and not n_sep and not any(s_["fixed"] for s_ in rstats + vr + [mstats])):
            break
    level_lower[band] = lo
    level_upper[band] = up
    level_mid = []
    for mid in (middle_layers(rings, mids, lo, up, c1.shape[0], MAX_LAYERS) if three else []):
        level_mid.append(level_lower.copy())
        level_mid[-1][band] = mid
    return out, level_mid


def _intermediate(level, cls):  # noqa: ANN001, ANN202
    """Pieces whose level lies strictly between the levels their carrier is internal to
    and the levels it bounds: such a piece belongs to a region that is absent at its
    (contour) carrier, i.e. it touches the slice only along another region's contour."""
    lo_f = (cls == INTERNAL).sum(0)
    hi_f = lo_f + (cls == CONTOUR).sum(0)
    return (level > lo_f) & (level < hi_f), lo_f, hi_f


def _touching_vertices(kind, v, nA, level_upper, c2, n_b):  # noqa: ANN001, ANN202
    """Slice-(k+1) vertices touched by an intermediate-region upper piece of slab k."""
    mid, _, _ = _intermediate(level_upper, c2)
    out = np.zeros(n_b, bool)
    i2 = mid & (kind == 2)
    out[v[i2, 2:].ravel() - nA] = True
    i3 = mid & (kind == 3)
    out[v[i3, 3] - nA] = True
    return out


def _separate_touching(kind, v, nA, level_lower, c1, blocked, touch):  # noqa: ANN001, ANN202
    """A region absent from slice k may reach a contour vertex of slice k from the slab
    below and from the slab above: its region surface is then pinched there. The lower
    pieces of slab k doing so (free: contour carriers) move to the inner neighbour
    level (the union is unchanged; blocked ones stay). In place; returns the number of
    pieces moved."""
    if not touch.any():
        return 0
    mid, lo_f, hi_f = _intermediate(level_lower, c1)
    at = np.zeros(len(kind), bool)
    i2 = np.flatnonzero(mid & (kind == 2))
    at[i2] = touch[v[i2, 0]] | touch[v[i2, 1]]
    i1 = np.flatnonzero(mid & (kind == 1))
    at[i1] = touch[v[i1, 0]]
    idx = np.flatnonzero(at)
    moved = 0
    for p in idx:  # few
        L, H = int(level_lower[p]), int(hi_f[p])
        if not blocked[L:H, p].any():
            level_lower[p] = H
            moved += 1

    return moved


#: A parent tet is a sliver when 6 |volume| < FLAT * (longest edge)^3 and, for a T22,
#: its two in-plane edges are parallel up to the rounding of their coordinates:
#: ``|a x b| <= ROUNDING * eps * X * (|a| + |b|)`` (``X`` the largest xy coordinate
#: magnitude of its points). Without the second test the first one, absolute in the slab
#: height, takes T22s of fine contours that are merely thin (edges 1e-3 of the height at
#: angles of 1e-3: the 4000-point cone's top slab) for rounding slivers and breaks them.
FLAT = 1e-9
#: Rounding units (``eps * X * (|a| + |b|)``) within which a T22's in-plane edges count
#: as parallel: the rounding slivers of the named cases and phantoms come within 7, the
#: thin T22s of the cone at 4000 and 8000 points per contour beyond 4e8.
ROUNDING = 1e4


def _volumes(p, t):  # noqa: ANN001, ANN202
    """Signed tet volumes (numba, one pass: the array version gathers 12 coordinate
    columns of a large mesh at random, 0.4-0.7 s for 2M tets)."""
    return _volumes_nb(np.ascontiguousarray(p, np.float64), np.ascontiguousarray(t, np.int64))


@numba.njit(cache=True)
def _volumes_nb(p, t):  # noqa: ANN001, ANN202
    out = np.empty(len(t))
    for i in range(len(t)):
        a, b, c, d = t[i, 0], t[i, 1], t[i, 2], t[i, 3]
        ax, ay, az = p[b, 0] - p[a, 0], p[b, 1] - p[a, 1], p[b, 2] - p[a, 2]
        bx, by, bz = p[c, 0] - p[a, 0], p[c, 1] - p[a, 1], p[c, 2] - p[a, 2]
        cx, cy, cz = p[d, 0] - p[a, 0], p[d, 1] - p[a, 1], p[d, 2] - p[a, 2]
        out[i] = (ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx)
                  + az * (bx * cy - by * cx)) / 6.0
    return out


def _flat(p, v, kind):  # noqa: ANN001, ANN202
    """Slivers (:data:`FLAT`, :data:`ROUNDING`) among the tets ``v`` sorted as
    :func:`_split_tets` sorts them, of kinds ``kind`` (numba, one pass)."""
    return _flat_nb(np.ascontiguousarray(p, np.float64), np.ascontiguousarray(v, np.int64),
                    np.ascontiguousarray(kind, np.int64), FLAT,
                    ROUNDING * np.finfo(np.float64).eps)


@numba.njit(cache=True)
def _flat_nb(p, v, kind, flat, rounding):  # noqa: ANN001, ANN202
    out = np.empty(len(v), np.bool_)
    e = np.empty((6, 3))
    for i in range(len(v)):
        q0, q1, q2, q3 = v[i, 0], v[i, 1], v[i, 2], v[i, 3]
        for c in range(3):
            e[0, c] = p[q1, c] - p[q0, c]
            e[1, c] = p[q2, c] - p[q0, c]
            e[2, c] = p[q3, c] - p[q0, c]
            e[3, c] = p[q2, c] - p[q1, c]
            e[4, c] = p[q3, c] - p[q1, c]
            e[5, c] = p[q3, c] - p[q2, c]
        vol6 = abs(e[0, 0] * (e[1, 1] * e[2, 2] - e[1, 2] * e[2, 1])
                   - e[0, 1] * (e[1, 0] * e[2, 2] - e[1, 2] * e[2, 0])
                   + e[0, 2] * (e[1, 0] * e[2, 1] - e[1, 1] * e[2, 0]))
        l2 = 0.0
        for r in range(6):
            l2 = max(l2, e[r, 0] ** 2 + e[r, 1] ** 2 + e[r, 2] ** 2)
        out[i] = vol6 < flat * l2 ** 1.5
        if out[i] and kind[i] == 2:
            # in-plane edges a = q0q1 (lower slice) and b = q2q3 (upper slice)
            x = 0.0
            for q in (q0, q1, q2, q3):
                x = max(x, abs(p[q, 0]), abs(p[q, 1]))
            cross = abs(e[0, 0] * e[5, 1] - e[0, 1] * e[5, 0])
            la = (e[0, 0] ** 2 + e[0, 1] ** 2) ** 0.5
            lb = (e[5, 0] ** 2 + e[5, 1] ** 2) ** 0.5
            out[i] = cross <= rounding * x * (la + lb)
    return out


#: Rows per block of the whole-mesh volume pass.
BLOCK = 1 << 20


@numba.njit(cache=True)
def _used_nb(tets, n):  # noqa: ANN001, ANN202
    """Which of ``n`` points some tet uses (one pass, no index copies of the tets)."""
    used = np.zeros(n, np.bool_)
    for i in range(len(tets)):
        for c in range(4):
            used[tets[i, c]] = True
    return used


@numba.njit(cache=True)
def _renumber_nb(tets, remap):  # noqa: ANN001, ANN202
    """``tets = remap[tets]`` in place (one pass: numpy's would gather a copy per block)."""
    for i in range(len(tets)):
        for c in range(4):
            tets[i, c] = remap[tets[i, c]]


def _append(out: NDArray, rows: NDArray) -> None:
    """Append ``rows`` to ``out`` in place (``ndarray.resize``: ``realloc`` moves the pages
    of a large block instead of copying them, so the output never exists twice, and no
    per-slab pieces wait next to a concatenated copy). ``out`` must own its data and have
    no views."""
    n = len(out)
    out.resize((n + len(rows),) + out.shape[1:], refcheck=False)
    out[n:] = rows


#: Slice points in total for which ``workers=0`` uses two processes: from 4,000 (smaller
#: stacks gain too little), below 150,000 (memory: the 200k-point tooth peaked at 2.2 GB
#: in the parent alone with two, against the 2 GB target; the 100k one at 0.84 GB, the
#: worker's own pages at most 0.16 GB).
PARALLEL_POINTS = (4_000, 150_000)


def _classify(k: int, S: list[SlicePoints], slab_tets: list, stack: ContourStack,  # noqa: ANN202
              solids: Any):
    """:func:`classify_slice` of slice ``k`` from the faces of the slab above it (the
    last slice: below it), and whether the slab below it (if both exist) has the same
    triangles in the slice."""
    n_slabs = len(slab_tets)
    faces = []
    if k < n_slabs:
        kind, v, _ = slab_tets[k]
        faces.append(v[kind == 3, :3])
    if k > 0:
        kind, v, _ = slab_tets[k - 1]
        faces.append(v[kind == 1, 1:] - len(S[k - 1].xy))
    C = classify_slice(faces[-1] if k == n_slabs else faces[0], S[k].xy, S[k].edges,
                       S[k].tri, S[k].tri_fill, stack.slices[k], stack.n_regions, solids)
    if len(faces) < 2:
        return C, True
    other = np.sort(np.unique(_tri_key_sorted(faces[1], len(S[k].xy))))
    return C, bool(np.array_equal(other, C.tri_key))


def _slab_delaunay(S: list[SlicePoints], z: NDArray[np.float64], k: int):  # noqa: ANN202
    """:func:`_split_tets` of the 3D Delaunay triangulation of slab ``k``."""
    return _split_tets(delaunay_3(_slab_points(S, z, k)), len(S[k].xy))


def _delaunay_slabs(S: list[SlicePoints], z: NDArray[np.float64], todo: list[int],
                    workers: int) -> list:
    """:func:`_slab_delaunay` of the slabs ``todo``, in ``workers`` processes."""
    return map_shared(lambda k: _slab_delaunay(S, z, k), todo,
                      [len(S[k].xy) + len(S[k + 1].xy) for k in todo], workers)


def _tri_key_sorted(t, n):  # noqa: ANN001, ANN202
    from slicefem.meshing._classify import tri_keys

    return tri_keys(t, n)


def _break_slivers(S: list[SlicePoints], z: NDArray[np.float64], slab_tets: list,
                   classes: list[SliceClasses | None]) -> set[int]:
    """Slices that get Steiner points against sliver T22s; ``S`` updated in place.

    A T22 whose two in-plane edges lie on one plane is flat; when that plane holds a
    rectangle (pixel lattices above each other, or two parallel contour edges of the
    same length one above the other) and the lattice spacing is not a binary fraction,
    the rounded coordinates make it a sliver of relative volume ~1e-15 instead of a
    degeneracy that the symbolic perturbation resolves. Two kinds do harm:

    * the sub-tets of its kept half (an internal edge is a fixed keep) have volumes at
      the rounding level and degenerate angles; their signs depend on the frame (the
      verification centres the coordinates): every kept one is broken, not just those
      whose sub-tets come out inverted in the input's own coordinates;
    * its two crossing cross edges (the rectangle's diagonals) are edges of the
      neighbouring tets, and their mid-slab cut vertices coincide: the mesh would have
      two vertices at one point, whatever is kept of the sliver.

    An in-plane edge that is not a contour edge is removed from its slice's Delaunay
    triangulation by two points on its perpendicular bisector, a quarter of its length
    on either side (every circle through its ends holds one of them); a contour edge is
    split at its midpoint (the rectangle becomes a trapezoid that is not cyclic). Neither
    changes any region.
    """
    add: dict[int, set[tuple[int, int]]] = {}
    split: dict[int, set[tuple[int, int]]] = {}
    for k, (kind, v, _) in enumerate(slab_tets):
        i = np.flatnonzero(kind == 2)
        if not len(i):
            continue
        P = _slab_points(S, z, k)
        i = i[_flat(P, v[i], kind[i])]
        if not len(i):
            continue
        cr = _crossing_diagonals(P, v[i])
        nA = len(S[k].xy)
        CA, CB = classes[k], classes[k + 1]
        e1, e2 = CA.lookup_edge(v[i, :2]), CB.lookup_edge(v[i, 2:] - nA)
        in1 = (CA.edge_cls[:, e1] == INTERNAL).any(0)
        in2 = (CB.edge_cls[:, e2] == INTERNAL).any(0)
        on1 = (CA.edge_cls[:, e1] == CONTOUR).any(0)
        on2 = (CB.edge_cls[:, e2] == CONTOUR).any(0)
        # first choice: an edge that is not a contour edge (bisector points), else the
        # lower contour edge (split); the kept-half slivers need an internal edge
        bis1 = in1 | (cr & ~on1)
        bis2 = ~bis1 & (in2 | (cr & ~on2))
        cut1 = cr & ~bis1 & ~bis2
        for where, kk, rows, sel in ((add, k, v[i, :2], bis1), (add, k + 1, v[i, 2:] - nA, bis2),
                                     (split, k, v[i, :2], cut1)):
            for a, b in rows[sel]:
                where.setdefault(kk, set()).add((int(a), int(b)))
    for k, edges in add.items():
        sp = S[k]
        e = np.array(sorted(edges), np.int64)
        a, b = sp.xy[e[:, 0]], sp.xy[e[:, 1]]
        m, d = 0.5 * (a + b), b - a
        nrm = 0.25 * np.c_[-d[:, 1], d[:, 0]]
        new = np.r_[m + nrm, m - nrm]
        # keep clear of the contours (a Steiner point on a contour edge would split it)
        far = _contour_distance(sp, new) > 0.05 * np.r_[np.hypot(*d.T), np.hypot(*d.T)]
        S[k] = SlicePoints(np.r_[sp.xy, new[far]], sp.edges, sp.edge_loop, sp.tri,
                           sp.tri_fill)
    for k, edges in split.items():
        e = np.sort(np.array(sorted(edges), np.int64), axis=1)
        S[k] = _split_edges(S[k], e)
    return set(add) | set(split)


def _contour_distance(sp: SlicePoints, q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance of each point ``q`` to the contour edges of ``sp`` (NaN without edges):
    the nearest edge from an R-tree (GEOS's point-segment distance, as to all the edges
    at once, without a pass over every edge for every point)."""
    if not len(sp.edges):
        return np.full(len(q), np.nan)
    tree = shapely.STRtree(shapely.linestrings(sp.xy[sp.edges]))
    (i, _), dist = tree.query_nearest(shapely.points(q), return_distance=True,
                                      all_matches=False)
    out = np.empty(len(q))
    out[i] = dist
    return out


def _crossing_diagonals(P: NDArray[np.float64], v: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Which T22s ``(r, s | p, q)`` have two disjoint cross edges whose midpoints agree
    to 1e-9 of the longest edge (a rectangle's diagonals)."""
    r, s_, p, q = (P[v[:, c]] for c in range(4))
    L = np.sqrt(np.max([((x - y) ** 2).sum(1) for x, y in
                        ((r, s_), (p, q), (r, p), (r, q), (s_, p), (s_, q))], axis=0))
    d1 = np.abs((r + p) - (s_ + q)).max(1)
    d2 = np.abs((r + q) - (s_ + p)).max(1)
    return np.minimum(d1, d2) <= 1e-9 * L


def _split_edges(sp: SlicePoints, missing: NDArray[np.int64]) -> SlicePoints:
    """Split contour sub-edges at their midpoints (new points appended)."""
    key = np.minimum(sp.edges[:, 0], sp.edges[:, 1]) * len(sp.xy) + np.maximum(
        sp.edges[:, 0], sp.edges[:, 1])
    mk = missing[:, 0] * len(sp.xy) + missing[:, 1]
    hit = np.isin(key, mk)
    e = sp.edges[hit]
    new = np.arange(len(e)) + len(sp.xy)
    xy = np.r_[sp.xy, 0.5 * (sp.xy[e[:, 0]] + sp.xy[e[:, 1]])]
    edges = np.r_[sp.edges[~hit], np.c_[e[:, 0], new], np.c_[new, e[:, 1]]]
    loop = np.r_[sp.edge_loop[~hit], sp.edge_loop[hit], sp.edge_loop[hit]]
    return SlicePoints(xy, edges, loop, sp.tri, sp.tri_fill)


def _run_verify(mesh: TetMesh, stack: ContourStack) -> Any:
    import importlib

    try:
        vmod = importlib.import_module("slicefem.meshing.verify")
    except ImportError:  # pragma: no cover - the module is part of the package now
        return None
    result = vmod.verify(mesh, stack)
    if not getattr(result, "passed", True):
        result.raise_if_failed()
    return result
