"""FE-ready meshes side by side: ours (raw and improved) against the usual routes.

On the same contour stacks:

* **ours raw**: ``reconstruct(stack).mesh`` (slice-exact);
* **ours improved**: ``improve(raw, stack)`` (geometry kept, verified);
* **MC → TetGen -pq**: ``baselines.rasterised_pipeline`` (rasterise one voxel layer per
  slice, marching cubes, TetGen with quality);
* **MC → gmsh**: the same marching-cubes surface, remeshed by gmsh (classify, parametrise,
  Frontal-Delaunay 2D), Delaunay 3D with the Netgen optimiser;
* **MC → fTetWild**: the same surface through ``pytetwild``.

Figures: time, tet count, min / 1st percentile / median of the minimum dihedral angle, min
radius ratio, slice error (``verify``'s P3: the largest relative area error and symmetric
difference of the sections at the input slices), Hausdorff distance to the analytic surface
(symmetric, in 3D, between the mesh's boundary surface and the phantom's surface clipped to
the first and last slice, caps and nearly horizontal parts included, both sampled every
``HAUSDORFF_STEP`` × the stack's x extent, so exact to about that; phantoms only), and
the void check (the fraction of sample points well inside the void, e.g. the pulp when only
enamel and dentin are modelled, at the slice planes and, apart, half-way between them, that
lie inside the mesh: 0 when the cavity stays hollow; see ``void_points``).

Run ``.venv/bin/python benchmarks/bench_fe_ready.py --quick`` (a few minutes; add
``--cases NAME,...`` to choose). Writes ``benchmarks/results/fe_ready[_quick].md``,
``.png`` and ``.json`` (or into ``$SLICEFEM_BENCH_OUT``) and prints the markdown.
``--suite`` runs only the section *hard-case suite after improve* (every
``slicefem.cases.CASES`` stack and every phantom at its default stack: quality after
``improve`` against the targets, and whether the contour sampling is within
``SAMPLING_FACTOR`` of the slice spacing) into ``fe_ready_suite.{md,json}``.
Timings on a shared machine are noisy; the ratios are measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "benchmarks"))

#: Sampling step of the Hausdorff measure, times the stack's x extent.
HAUSDORFF_STEP = 0.01


# ----------------------------------------------------------------------------- inputs
def build_stacks(quick: bool, names: list[str] | None):
    """(name, stack, phantom or None, void label id in phantom or None, pixel, tolerances).

    ``tolerances``: the deviations (fractions of the median slice spacing) that *ours
    improved with a tolerance* is run with on that stack (the tooth only: its pulp
    contours are sampled much finer than the slice spacing)."""
    from slicefem import phantoms
    from slicefem.cases import CASES
    from slicefem.meshing.select import select

    out = []
    tooth = phantoms.get("tooth")
    st = tooth.stack() if quick else tooth.stack(points_per_contour=192)
    pulp = tooth.labels.index("pulp") + 1
    tols = (0.01, 0.03, 0.1) if quick else (0.01, 0.03, 0.1, 0.3)
    out.append(("tooth (enamel+dentin, pulp void)", select(st, voids=["pulp"]), tooth, pulp, 0.1, tols))
    cyl = phantoms.get("cylinder")
    out.append(("cylinder phantom", cyl.stack(), cyl, None, 0.2, ()))
    for case in (["annulus", "y_split"] if quick else ["annulus", "y_split", "cone", "cavity",
                                                        "two_to_two", "pixel_mask"]):
        out.append((f"case {case}", CASES[case].stack(), None, None, 0.02, ()))
    if names:
        out = [o for o in out if any(n in o[0] for n in names)]
    return out


# ----------------------------------------------------------------------------- methods
def mc_surface(stack, pixel: float):
    """Rasterise (one voxel layer per slice) → marching cubes, as ``baselines`` does."""
    from skimage.measure import marching_cubes

    zs = stack.z
    h = np.diff(zs)
    b = stack.bounds
    x = np.arange(b[0] - pixel, b[3] + 2 * pixel, pixel)
    y = np.arange(b[1] - pixel, b[4] + 2 * pixel, pixel)
    X, Y = np.meshgrid(x, y)
    vol = np.zeros((stack.n_slices + 2, len(y), len(x)), np.float32)
    for k, s in enumerate(stack.slices):
        vol[k + 1] = s.region_at(X, Y) > 0
    dz = float(h.mean())
    verts, faces, _, _ = marching_cubes(vol, 0.5, spacing=(dz, pixel, pixel))
    verts = np.c_[verts[:, 2] + x[0], verts[:, 1] + y[0], verts[:, 0] + zs[0] - dz]
    return verts, faces.astype(np.int64)


def _orient(p, t):
    t = np.asarray(t, np.int64).copy()
    v = np.einsum("ij,ij->i", p[t[:, 1]] - p[t[:, 0]], np.cross(p[t[:, 2]] - p[t[:, 0]], p[t[:, 3]] - p[t[:, 0]]))
    t[v < 0] = t[v < 0][:, [0, 2, 1, 3]]
    return t[v != 0]


def gmsh_on_surface(verts, faces, size: float):
    """gmsh: classify the surface, remesh it, Delaunay 3D + Netgen optimiser (one volume
    bounded by every surface loop, so enclosed cavities stay hollow)."""
    import gmsh

    from slicefem.mesh import TetMesh

    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("mc")
        gmsh.model.addDiscreteEntity(2, 1)
        gmsh.model.mesh.addNodes(2, 1, list(range(1, len(verts) + 1)), verts.ravel().tolist())
        gmsh.model.mesh.addElementsByType(1, 2, [], (faces + 1).ravel().tolist())
        gmsh.model.mesh.classifySurfaces(40 * np.pi / 180, True, True, np.pi)
        gmsh.model.mesh.createGeometry()
        surfs = [s[1] for s in gmsh.model.getEntities(2)]
        loop = gmsh.model.geo.addSurfaceLoop(surfs)
        gmsh.model.geo.addVolume([loop])
        gmsh.model.geo.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        gmsh.option.setNumber("Mesh.MeshSizeMin", size / 3)
        gmsh.option.setNumber("Mesh.Algorithm", 6)
        gmsh.option.setNumber("Mesh.Algorithm3D", 1)
        gmsh.option.setNumber("Mesh.Optimize", 1)
        gmsh.option.setNumber("Mesh.OptimizeNetgen", 1)
        gmsh.model.mesh.generate(3)
        nt, xyz, _ = gmsh.model.mesh.getNodes()
        idx = np.full(int(nt.max()) + 1, -1)
        idx[nt.astype(int)] = np.arange(len(nt))
        p = xyz.reshape(-1, 3)
        tets = []
        for _, tag in gmsh.model.getEntities(3):
            _, en = gmsh.model.mesh.getElementsByType(4, tag)
            tets.append(idx[en.astype(int)].reshape(-1, 4))
    finally:
        gmsh.finalize()
    t = _orient(p, np.concatenate(tets))
    used = np.unique(t)
    remap = np.full(len(p), -1)
    remap[used] = np.arange(len(used))
    return TetMesh(p[used], remap[t])


def ftetwild_on_surface(verts, faces, edge: float):
    import pytetwild

    from slicefem.mesh import TetMesh

    diag = float(np.linalg.norm(np.ptp(verts, axis=0)))
    p, t = pytetwild.tetrahedralize(verts.astype(np.float64), faces.astype(np.int32),
                                    edge_length_fac=max(edge / diag, 1e-3), quiet=True)
    t = _orient(p, t)
    used = np.unique(t)
    remap = np.full(len(p), -1)
    remap[used] = np.arange(len(used))
    return TetMesh(p[used], remap[t])


# ----------------------------------------------------------------------------- measures
def _analytic_regions(phantom, labels, z):
    """The union of ``labels``' regions of the phantom's section at ``z`` (shapely)."""
    import shapely

    from slicefem.contours import ContourStack

    sec = phantom.section(float(z), 4096)
    if not sec:
        return shapely.Polygon()
    one = ContourStack.from_arrays([float(z)], [[lp for _, lp in sec]], [[lab for lab, _ in sec]],
                                   label_order=list(phantom.labels)).slices[0]
    ids = [i + 1 for i, lab in enumerate(phantom.labels) if lab in labels]
    return shapely.union_all([g for r, g in one.region_polygons().items() if r in ids])


def _grid_in(geom, step):
    import shapely

    if geom.is_empty:
        return np.zeros((0, 2))
    x0, y0, x1, y1 = geom.bounds
    x, y = np.meshgrid(np.arange(x0, x1 + step, step), np.arange(y0, y1 + step, step))
    x, y = x.ravel(), y.ravel()
    inside = shapely.contains_xy(geom, x, y)
    return np.c_[x[inside], y[inside]]


def analytic_surface_points(phantom, labels, z0, z1, step):
    """Points on the boundary of the phantom's solid (``labels`` only) clipped to
    ``z0 <= z <= z1``, about ``step`` apart: the section boundaries every ``step`` in z, and
    the surface between two such heights where it is nearly horizontal (the symmetric
    difference of the two sections, at mid-height), including the end caps."""
    import shapely

    from slicefem.meshing.resample import _sampled

    hs = np.linspace(z0, z1, max(2, int(np.ceil((z1 - z0) / step)) + 1))
    geoms = [_analytic_regions(phantom, labels, h) for h in hs]
    out = []
    for h, g in zip(hs, geoms):
        for ring in shapely.get_parts(shapely.get_parts(g.boundary)):
            c = shapely.get_coordinates(ring)
            p = _sampled(c[:-1], step)
            out.append(np.c_[p, np.full(len(p), h)])
    empty = shapely.Polygon()
    for i in range(len(hs) + 1):
        a = geoms[i - 1] if i > 0 else empty
        b = geoms[i] if i < len(hs) else empty
        zz = hs[0] if i == 0 else hs[-1] if i == len(hs) else 0.5 * (hs[i - 1] + hs[i])
        p = _grid_in(shapely.symmetric_difference(a, b), step)
        out.append(np.c_[p, np.full(len(p), zz)])
    return np.concatenate(out)



def surface_samples(surface, step):
    """Points on a triangle surface about ``step`` apart (a barycentric grid per triangle)."""
    tri = surface.points[surface.faces]
    longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    n = np.maximum(1, np.ceil(longest / step).astype(int))
    out = [surface.points[np.unique(surface.faces)]]
    for k in np.unique(n):
        t = tri[n == k]
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        keep = i + j <= k
        w = np.c_[i[keep], j[keep], k - i[keep] - j[keep]] / k
        out.append(np.einsum("pv,tvd->tpd", w, t).reshape(-1, 3))
    return np.concatenate(out)


def surface_hausdorff(surface, phantom, labels, z0, z1, step):
    """Symmetric 3D Hausdorff distance between a mesh's boundary surface and the analytic
    surface of the phantom's solid (``labels``) clipped to the stack's z range, both sampled
    about ``step`` apart (so it is exact to about ``step``)."""
    from scipy.spatial import cKDTree

    a = analytic_surface_points(phantom, labels, z0, z1, step)
    m = surface_samples(surface, step)
    return float(max(cKDTree(m).query(a)[0].max(), cKDTree(a).query(m)[0].max()))


def void_points(phantom, void_id, stack, n=20000, seed=0, margin=0.01):
    """Sample points well inside the void: at the input slice planes and half-way between
    them, each with its disc of radius ``margin ×`` the stack's xy extent in the void at its
    own height and at the slice planes around it (so a mesh that interpolates the sections
    between slices has to keep them hollow; the void's walls and its ends between two
    slices are not sampled)."""
    rng = np.random.default_rng(seed)
    b = stack.bounds
    zs = np.asarray(stack.z, float)
    d = margin * float(max(b[3] - b[0], b[4] - b[1]))
    ring = d * np.c_[np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)]
    heights = np.r_[zs, 0.5 * (zs[:-1] + zs[1:])]
    m = n * 20
    xy = np.c_[rng.uniform(b[0], b[3], m), rng.uniform(b[1], b[4], m)]
    k = rng.integers(0, len(heights), m)
    z = heights[k]
    below = zs[np.clip(np.searchsorted(zs, z, side="right") - 1, 0, len(zs) - 1)]
    above = zs[np.clip(np.searchsorted(zs, z, side="left"), 0, len(zs) - 1)]
    ok = np.arange(m)
    for off in np.r_[np.zeros((1, 2)), ring]:
        for h in (z, below, above):  # the candidates left only: the first test drops most
            ok = ok[phantom.region_at(xy[ok, 0] + off[0], xy[ok, 1] + off[1], h[ok]) == void_id]
    return np.c_[xy[ok], z[ok]][:n]


def void_fraction(surface, phantom, void_id, stack, n=20000, seed=0):
    """Fractions of the :func:`void_points` at the slice planes and between them that lie
    inside the mesh (fast winding number of its boundary; 0 when the cavity stays hollow)."""
    import igl

    q = void_points(phantom, void_id, stack, n, seed)
    if len(q) == 0:
        return float("nan"), float("nan")
    w = igl.fast_winding_number(np.ascontiguousarray(surface.points),
                                np.ascontiguousarray(surface.faces), q)
    inside = np.abs(w) > 0.5
    at = np.isin(q[:, 2], np.asarray(stack.z, float))
    return (float(inside[at].mean()) if at.any() else float("nan"),
            float(inside[~at].mean()) if (~at).any() else float("nan"))


def measure(name, mesh, seconds, stack, phantom, void_id, labels):
    from slicefem.meshing.quality import tet_quality
    from slicefem.meshing.verify import verify

    t0 = time.perf_counter()
    q = tet_quality(mesh)
    surf = mesh.surface()
    rep = verify(mesh, stack)
    p3 = rep["P3"].figures
    zs = stack.z
    row = {
        "method": name, "time_s": seconds, "n_tets": int(mesh.n_tets),
        "min_dihedral": float(q["min_dihedral"].min()),
        "p1_dihedral": float(np.percentile(q["min_dihedral"], 1)),
        "median_dihedral": float(np.median(q["min_dihedral"])),
        "min_radius_ratio": float(q["radius_ratio"].min()),
        "slice_area_err": float(p3.get("max_area_rel_error", np.nan)),
        "slice_symdiff": float(p3.get("max_symdiff_rel", np.nan)),
        "verify": bool(rep.passed),
        "hausdorff": (surface_hausdorff(surf, phantom, labels, float(zs[0]), float(zs[-1]),
                                        step=HAUSDORFF_STEP * float(np.ptp(stack.bounds[[0, 3]])))
                      if phantom is not None else None),
        "void_inside": void_fraction(surf, phantom, void_id, stack) if void_id else None,  # planes, between
    }
    print(f"  {name}: {seconds:.1f} s, {mesh.n_tets} tets (measured in {time.perf_counter() - t0:.1f} s)",
          file=sys.stderr, flush=True)
    return row


def douglas_peucker(stack, tol, min_points=8):
    """The contours simplified by Douglas–Peucker within ``tol``, as the library did before
    the resampler (``improve.simplify_stack``): shapely, topology kept per contour, at
    least ``min_points`` per contour, the DP tolerance halved until the measured deviation
    (the same Hausdorff measure as the resampler's) is within ``tol``."""
    import shapely

    from slicefem.contours import ContourStack
    from slicefem.meshing.resample import hausdorff

    t = tol
    for _ in range(6):
        loops, dev = [], 0.0
        for s in stack.slices:
            out = []
            for lp in s.loops:
                q = np.asarray(shapely.simplify(shapely.LinearRing(lp), t,
                                                preserve_topology=True).coords)[:-1]
                if len(q) < min_points:
                    q = lp[np.linspace(0, len(lp), min(min_points, len(lp)), endpoint=False).astype(int)]
                dev = max(dev, hausdorff(lp, q, tol / 4))
                out.append(q)
            loops.append(out)
        try:
            new = ContourStack.from_arrays(stack.z, loops, [list(s.labels) for s in stack.slices],
                                           units=stack.units, label_order=stack.labels)
        except ValueError:
            t /= 2
            continue
        if dev <= tol:
            return new, dev
        t /= 2
    return stack, 0.0


def tolerance_rows(raw, t_raw, stack, phantom, void_id, labels, tolerances, hows=("DP", "resampled")):
    """What a tolerance buys: for each fraction f of the median slice spacing h, the
    contours may move by f·h, by Douglas–Peucker (old) and by resampling towards the
    slice spacing (new, what ``improve(..., tolerance=f·h)`` does): the raw reconstruction
    of the new contours and its improvement. Slice error and ``verify`` are against the
    INPUT stack (so they show the deviation); ``verify_own`` against the new contours."""
    from slicefem.meshing.improve import improve
    from slicefem.meshing.reconstruct import reconstruct
    from slicefem.meshing.resample import resampled
    from slicefem.meshing.verify import verify

    rows = []
    h = float(np.median(np.diff(stack.z)))
    for frac in tolerances:
        for how in hows:
            t0 = time.perf_counter()
            try:
                if how == "DP":
                    new, dev = douglas_peucker(stack, frac * h)
                else:
                    new, rep_r = resampled(stack, frac * h)
                    dev = rep_r["deviation"]
                t_mod = time.perf_counter() - t0
                raw_t = reconstruct(new, verify=False).mesh
                t_rec = time.perf_counter() - t0
                imp_t, rep_t = improve(raw_t, new)
                t_imp = time.perf_counter() - t0
            except Exception as err:  # a failing variant is reported, not fatal
                rows.append({"method": f"ours, {how} tol {frac:g}·h",
                             "error": f"{type(err).__name__}: {str(err)[:120]}"})
                continue
            print(f"#   {how} tol {frac:g}·h: {new.n_points} points, deviation {dev:.3g}, "
                  f"{t_imp:.0f} s", file=sys.stderr, flush=True)
            for name, mesh, secs in (("raw", raw_t, t_rec), ("improved", imp_t, t_imp)):
                row = measure(f"ours {name}, {how} tol {frac:g}·h", mesh, secs, stack, phantom,
                              void_id, labels)
                row.update(tolerance=frac * h, deviation=dev, how=how, stage=name,
                           points=new.n_points, input_points=stack.n_points,
                           modify_s=t_mod, verify_own=bool(verify(mesh, new).passed))
                if name == "improved":
                    row.update(bound_radius_ratio=rep_t.bound.get("radius_ratio"),
                               bound_min_dihedral=rep_t.bound.get("min_dihedral"),
                               geometry_kept=bool(rep_t.geometry.get("kept")))
                rows.append(row)
    return rows


def run_stack(title, stack, phantom, void_id, pixel, quick, tolerances=(), tolerance_only=False):
    from baselines import rasterised_pipeline

    from slicefem.meshing.improve import improve
    from slicefem.meshing.reconstruct import reconstruct

    labels = set(stack.labels)
    rows = []
    t = time.perf_counter()
    raw = reconstruct(stack, verify=False).mesh  # verified below, with every method
    t_raw = time.perf_counter() - t
    rows.append(measure("ours raw", raw, t_raw, stack, phantom, void_id, labels))
    rows[-1].update(tolerance=0.0, deviation=0.0, stage="raw", points=stack.n_points)
    if tolerance_only:
        rows += tolerance_rows(raw, t_raw, stack, phantom, void_id, labels, tolerances)
        for r in rows:
            r["stack"] = title
        return rows
    t = time.perf_counter()
    imp, rep = improve(raw, stack)
    t_imp = time.perf_counter() - t
    row = measure("ours improved", imp, t_raw + t_imp, stack, phantom, void_id, labels)
    row["bound_min_wedge"] = rep.bound.get("min_wedge")
    row["bound_radius_ratio"] = rep.bound.get("radius_ratio")
    row["bound_min_dihedral"] = rep.bound.get("min_dihedral")
    row["tolerance"], row["deviation"], row["stage"] = 0.0, 0.0, "improved"
    row["geometry_kept"] = bool(rep.geometry.get("kept"))
    rows.append(row)
    # --quick: only what improve(..., tolerance=) does; the DP comparison with --tolerance-only
    # or in the full run (a few minutes more on the tooth).
    rows += tolerance_rows(raw, t_raw, stack, phantom, void_id, labels, tolerances,
                           ("resampled",) if quick else ("DP", "resampled"))
    t = time.perf_counter()
    try:
        mc_tg, _ = rasterised_pipeline(stack, pixel)
        rows.append(measure("MC → TetGen -pq", mc_tg, time.perf_counter() - t, stack, phantom,
                            void_id, labels))
    except Exception as err:  # a baseline that fails is reported, not fatal
        rows.append({"method": "MC → TetGen -pq", "error": f"{type(err).__name__}: {str(err)[:120]}"})
    t = time.perf_counter()
    verts, faces = mc_surface(stack, pixel)
    t_mc = time.perf_counter() - t
    size = 2.5 * max(pixel, float(np.median(np.diff(stack.z))) / 2)
    for name, fn in (("MC → gmsh (Netgen opt.)", lambda: gmsh_on_surface(verts, faces, size)),
                     ("MC → fTetWild", lambda: ftetwild_on_surface(verts, faces, size))):
        t = time.perf_counter()
        try:
            m = fn()
            rows.append(measure(name, m, t_mc + time.perf_counter() - t, stack, phantom, void_id, labels))
        except Exception as err:  # a baseline that fails is reported, not fatal
            rows.append({"method": name, "error": f"{type(err).__name__}: {str(err)[:120]}"})
    for r in rows:
        r["stack"] = title
    return rows


# ----------------------------------------------------------------------------- report
def fmt(v, f="{:.3g}"):
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, float) and not np.isfinite(v):
        return str(v)
    return f.format(v)


def _void(v):
    if v is None:
        return "—"
    return " / ".join(fmt(x, "{:.1%}") for x in v)


def markdown(rows):
    lines = ["| stack | method | time (s) | × ours raw | tets | min dih. (°) | 1% dih. (°) | median | "
             "min radius ratio | slice area err | slice sym. diff | verify | Hausdorff | void inside: slices / between |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    base = {}
    for r in rows:
        if r["method"] == "ours raw" and "time_s" in r:
            base[r["stack"]] = r["time_s"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['stack']} | {r['method']} | failed: {r['error']} |" + " |" * 11)
            continue
        ratio = r["time_s"] / base[r["stack"]] if r["stack"] in base else float("nan")
        lines.append(
            f"| {r['stack']} | {r['method']} | {r['time_s']:.2f} | {ratio:.2f} | {r['n_tets']} | "
            f"{r['min_dihedral']:.2f} | {r['p1_dihedral']:.2f} | {r['median_dihedral']:.1f} | "
            f"{r['min_radius_ratio']:.3g} | {fmt(r['slice_area_err'], '{:.1e}')} | "
            f"{fmt(r['slice_symdiff'], '{:.1e}')} | {fmt(r['verify'])} | {fmt(r['hausdorff'], '{:.3g}')} | "
            f"{_void(r['void_inside'])} |")
    return "\n".join(lines)


def tolerance_table(rows):
    """Per stack with tolerance rows: deviation allowed / achieved, by Douglas–Peucker and
    by resampling, against the quality of the raw and improved meshes, the bound the kept
    (modified) geometry allows, and the time."""
    stacks = {r["stack"] for r in rows if r.get("how")}
    sel = [r for r in rows if "error" not in r and r.get("stack") in stacks
           and r.get("tolerance") is not None]
    if not sel:
        return ""
    lines = ["| stack | contours | deviation allowed | achieved | points | mesh | tets | "
             "min dih. (°) | 1% dih. (°) | min radius ratio | kept geometry allows: radius "
             "ratio / min dih. (°) | time (s) | slice area err vs input | verify (own contours) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sel:
        lines.append(
            f"| {r['stack']} | {r.get('how', 'input')} | {r['tolerance']:.3g} | "
            f"{fmt(r['deviation'], '{:.3g}')} | {fmt(r.get('points'), '{}')} | {r.get('stage', '')} | "
            f"{r['n_tets']} | {r['min_dihedral']:.2f} | {r['p1_dihedral']:.2f} | "
            f"{r['min_radius_ratio']:.3g} | "
            f"{fmt(r.get('bound_radius_ratio'), '{:.3g}')} / {fmt(r.get('bound_min_dihedral'), '{:.2f}')} | "
            f"{r['time_s']:.1f} | {fmt(r['slice_area_err'], '{:.1e}')} | "
            f"{fmt(r.get('verify_own', r['verify']))} |")
    return "\n".join(lines)


def plot(rows, path):
    from matplotlib.figure import Figure

    from slicefem._atomic import atomic_path

    fig = Figure(figsize=(11, 4.2), dpi=110, layout="constrained")
    axes = fig.subplots(1, 2)
    methods = sorted({r["method"] for r in rows if "error" not in r})
    stacks = sorted({r["stack"] for r in rows})
    markers = "osD^v<>p*"
    for key, ax, lab in (("min_dihedral", axes[0], "min dihedral (°)"),
                         ("p1_dihedral", axes[1], "1st percentile of min dihedral (°)")):
        for mi, m in enumerate(methods):
            pts = [(r["time_s"], r[key], stacks.index(r["stack"])) for r in rows
                   if r.get("method") == m and "error" not in r]
            if not pts:
                continue
            x, y, s = zip(*pts, strict=True)
            ax.scatter(x, y, label=m, marker=markers[mi % len(markers)], s=40)
        ax.set_xscale("log")
        ax.set_xlabel("time (s), log")
        ax.set_ylabel(lab)
        ax.axhline(10 if key == "min_dihedral" else 25, color="grey", lw=0.8, ls="--")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("quality against time, one point per method and stack (" + ", ".join(stacks) + ")",
                 fontsize=8)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")


# ----------------------------------------------------------------------------- hard-case suite
#: The contour sampling counts as "within 5x of the slice spacing" when the median contour
#: edge and the median slice spacing differ by at most this factor (issue 6: the radius
#: ratio target applies there only).
SAMPLING_FACTOR = 5.0


def sampling_ratio(stack):
    """(median contour edge, median slice spacing, the larger over the smaller)."""
    edges = np.concatenate([np.linalg.norm(np.roll(lp, -1, axis=0) - lp, axis=1)
                            for sl in stack.slices for lp in sl.loops])
    e = float(np.median(edges))
    h = float(np.median(np.diff(stack.z))) if stack.n_slices > 1 else float("nan")
    return e, h, max(h / e, e / h)


def suite_stacks(names=None):
    """(name, stack): every ``slicefem.cases.CASES`` stack, then the phantoms at their
    default stacks."""
    from slicefem import phantoms
    from slicefem.cases import CASES

    # Case.stack applies the case's parameters (tooth_coarse: 12 points per contour); the
    # tooth phantom's default stack is the case "tooth" already
    out = [(f"case {k}", c.stack) for k, c in CASES.items()]
    out += [(f"phantom {k}", phantoms.get(k).stack) for k in phantoms.NAMES if k != "tooth"]
    if names:
        out = [o for o in out if any(n in o[0] for n in names)]
    return out


def suite_row(name, stack):
    """``improve(reconstruct(stack).mesh, stack=stack)`` on one stack: the quality after,
    against the targets and the bound the kept geometry allows."""
    from slicefem.meshing.improve import improve
    from slicefem.meshing.quality import quality_summary
    from slicefem.meshing.reconstruct import reconstruct

    e, h, ratio = sampling_ratio(stack)
    row = {"stack": name, "edge": e, "spacing": h, "sampling_ratio": ratio}
    try:
        t = time.perf_counter()
        raw = reconstruct(stack, verify=False).mesh
        row["t_raw"] = time.perf_counter() - t
        t = time.perf_counter()
        imp, rep = improve(raw, stack=stack)
        row["t_improve"] = time.perf_counter() - t
    except Exception as err:  # a stack that fails is reported, not fatal
        row["error"] = f"{type(err).__name__}: {str(err)[:120]}"
        return row
    b, a = quality_summary(raw), quality_summary(imp)
    row.update(n_tets=int(imp.n_tets), raw_min=b["min_dihedral"]["min"], raw_p1=b["min_dihedral"]["p1"],
               min_dihedral=a["min_dihedral"]["min"], p1_dihedral=a["min_dihedral"]["p1"],
               min_radius_ratio=a["radius_ratio"]["min"], kept=bool(rep.geometry.get("kept")),
               verify=None if rep.verification is None else bool(rep.verification["passed"]),
               bound_radius_ratio=rep.bound.get("radius_ratio"),
               bound_min_dihedral=min(rep.bound.get("min_dihedral", 180.0), rep.bound.get("min_wedge", 180.0)))
    within = ratio <= SAMPLING_FACTOR
    row["missed"] = [k for k, bad in (("min", row["min_dihedral"] < 10), ("p1", row["p1_dihedral"] < 25),
                                      ("rr", within and row["min_radius_ratio"] < 0.1)) if bad]
    return row


def suite_table(rows):
    lines = ["| stack | contour edge / slice spacing (ratio) | tets | raw min / 1% dih. (°) | "
             "improved min dih. (°) | 1% dih. (°) | min radius ratio | kept geometry allows: rr / min dih. (°) | "
             "geometry kept, verify | raw s | improve s (× raw) | misses |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        head = f"| {r['stack']} | {r['edge']:.3g} / {r['spacing']:.3g} ({r['sampling_ratio']:.2f}) |"
        if "error" in r:
            lines.append(head + f" failed: {r['error']} |" + " |" * 9)
            continue
        lines.append(
            head + f" {r['n_tets']} | {r['raw_min']:.2f} / {r['raw_p1']:.2f} | {r['min_dihedral']:.2f} | "
            f"{r['p1_dihedral']:.2f} | {r['min_radius_ratio']:.3g} | "
            f"{r['bound_radius_ratio']:.3g} / {r['bound_min_dihedral']:.2f} | "
            f"{fmt(r['kept'])}, {fmt(r['verify'])} | {r['t_raw']:.2f} | {r['t_improve']:.2f} "
            f"({r['t_improve'] / max(r['t_raw'], 1e-9):.0f}×) | {', '.join(r['missed']) or '—'} |")
    return "\n".join(lines)


def run_suite(names, out_dir):
    """The section "hard-case suite after improve": one row per stack (see ``suite_row``)."""
    from slicefem._atomic import atomic_path

    rows, t_all = [], time.perf_counter()
    for name, build in suite_stacks(names):
        print(f"# {name}", file=sys.stderr, flush=True)
        rows.append(suite_row(name, build()))
    text = ("# FE-ready meshes: hard-case suite after improve\n\n"
            "`improve(reconstruct(stack).mesh, stack=stack)` on every `slicefem.cases.CASES` "
            "stack and every phantom at its default stack (geometry kept, verified). Targets "
            "(issue 6): min dihedral >= 10°, 1st percentile >= 25°, and min radius ratio >= 0.1 "
            f"where the median contour edge is within {SAMPLING_FACTOR:g}× of the median slice "
            "spacing. *Misses*: the targets not reached (rr only counted within the sampling "
            "factor). *Kept geometry allows*: `geometric_bound` (best radius ratio / min "
            "dihedral, the sharpest wedge included, a tet on the worst kept facet can have).\n\n"
            + suite_table(rows) + f"\n\nWhole run: {time.perf_counter() - t_all:.0f} s.\n")
    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(out_dir / "fe_ready_suite.md") as tmp:
        tmp.write_text(text)
    with atomic_path(out_dir / "fe_ready_suite.json") as tmp:
        tmp.write_text(json.dumps(rows, indent=1, default=str))
    print(text)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small inputs, a few minutes")
    ap.add_argument("--cases", help="comma-separated substrings of the stacks to run")
    ap.add_argument("--tolerance-only", action="store_true",
                    help="only the raw mesh and the tolerance rows (files *_tolerance*)")
    ap.add_argument("--suite", action="store_true",
                    help="only the hard-case suite after improve (files fe_ready_suite.*)")
    args = ap.parse_args(argv)
    out_dir = Path(os.environ.get("SLICEFEM_BENCH_OUT", ROOT / "benchmarks" / "results"))
    if args.suite:
        return run_suite(args.cases.split(",") if args.cases else None, out_dir)
    stem = "fe_ready_quick" if args.quick else "fe_ready"
    if args.tolerance_only:
        stem = stem.replace("fe_ready", "fe_ready_tolerance")
    rows = []
    t_all = time.perf_counter()
    for title, stack, phantom, void_id, pixel, tols in build_stacks(args.quick, args.cases.split(",") if args.cases else None):
        print(f"# {title}", file=sys.stderr, flush=True)
        if args.tolerance_only and not tols:
            continue
        rows += run_stack(title, stack, phantom, void_id, pixel, args.quick, tols,
                          args.tolerance_only)
    md = markdown(rows)
    tt = tolerance_table(rows)
    text = ("# FE-ready meshes side by side\n\n" + md + "\n\n"
            "Time of *ours improved* includes the reconstruction. Targets (issue 6): min dihedral "
            ">= 10°, 1st percentile >= 25°, slice sections exact (area error and symmetric "
            "difference ~1e-12), verify passing, void empty. Rows *DP / resampled tol f·h*: the "
            "contours allowed to move by f × the median slice spacing h, by Douglas–Peucker "
            "(old) or by resampling towards the slice spacing (new, `improve(..., tolerance=)`), "
            "then reconstructed (raw) and improved; their time includes the contour change and "
            "the reconstruction; their slice error and verify are against the input stack, so "
            "they show the deviation.\n"
            + ("\n## What a tolerance buys\n\n" + tt + "\n\nRows *input*: the exact input "
               "(deviation 0). *Achieved*: the measured symmetric Hausdorff distance between "
               "the input and the new contours. *Kept geometry allows*: the best radius ratio / "
               "min dihedral angle any tet on the worst kept facet triangle can have "
               "(`geometric_bound`). *Verify (own contours)*: against the contours the mesh "
               "was made from.\n" if tt else "")
            + f"\nWhole run: {time.perf_counter() - t_all:.0f} s.\n")
    from slicefem._atomic import atomic_path

    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(out_dir / f"{stem}.md") as tmp:
        tmp.write_text(text)
    with atomic_path(out_dir / f"{stem}.json") as tmp:
        tmp.write_text(json.dumps(rows, indent=1, default=str))
    plot(rows, out_dir / f"{stem}.png")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
