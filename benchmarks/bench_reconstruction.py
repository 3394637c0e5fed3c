"""Reconstruction benchmark: stage times against the bare CGAL Delaunay, scaling, memory,
and side by side the rasterise → marching cubes → TetGen pipeline.

Run ``.venv/bin/python benchmarks/bench_reconstruction.py --quick`` (a few minutes) or
without ``--quick`` for sizes up to 200k contour points. Every measurement runs in its own
process, so its peak RSS is its own; within a process the baseline and the
reconstruction run on the same stack one after the other (best of ``repeat`` runs for
small inputs). Writes ``benchmarks/results/reconstruction[_quick].md`` and ``.png`` (or
into ``$SLICEFEM_BENCH_OUT``) and prints the markdown.

Tables
  1. Stage times (``report["times"]``) against the bare CGAL Delaunay of the input
     contour points slab by slab with the tets as arrays (the lower bound), ratio,
     verification time and result, peak memory.
  2. Scaling with points per contour (similar convex contours: the quadratic trap) and
     with the number of slices: exponents of log-log fits.
  3. Side by side with rasterise → marching cubes → TetGen: time, slice error (verify's
     P3/P4 figures) and volume error against the analytic phantom volume.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "benchmarks"))

TOOTH_DEFAULT_PPC = 96


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _cpu() -> float:
    """CPU seconds of this process and of its children that have ended (the
    reconstruction's forked workers)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _status_mib(key: str) -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return float(line.split()[1]) / 1024.0
    return float("nan")


def _current_rss_mib() -> float:
    return _status_mib("VmRSS")


def _reset_peak_rss() -> bool:
    """Reset the process's peak RSS (``VmHWM``, Linux >= 4.0) so that the next
    ``_status_mib("VmHWM")`` is the peak of what runs in between."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        return False
    return True


# ----------------------------------------------------------------------------- worker
def _build(spec: dict):  # noqa: ANN202
    from slicefem import phantoms

    if spec["kind"] == "phantom":
        ph = phantoms.get(spec["name"])
        st = ph.stack(slice_spacing=spec.get("slice_spacing"),
                      points_per_contour=spec.get("ppc"))
        return st, ph
    from slicefem.cases import CASES

    return CASES[spec["name"]].stack(**spec.get("params", {})), None


def _clipped_volume(ph, zs, n_gauss: int = 16) -> float:  # noqa: ANN001
    """Analytic volume of the phantom between the first and the last slice (Gauss–Legendre
    on each slab of the exact section areas)."""
    x, w = np.polynomial.legendre.leggauss(n_gauss)
    total = 0.0
    for a, b in zip(zs[:-1], zs[1:]):
        z = 0.5 * (a + b) + 0.5 * (b - a) * x
        total += 0.5 * (b - a) * float(sum(wi * ph.slice_areas(zi).sum() for zi, wi in zip(z, w)))
    return total


def worker(spec: dict) -> dict:
    """One measurement (runs in a fresh process)."""
    from baselines import cgal_slab_delaunay, rasterised_pipeline

    from slicefem.meshing._slice import slice_point_sets
    from slicefem.meshing.reconstruct import reconstruct
    from slicefem.meshing.verify import verify

    # numba kernels come from the on-disk cache once per process (~0.5 s): load them before
    # the clock runs, so the first input of a worker is not charged for them
    t0 = time.perf_counter()
    from slicefem.cases import CASES

    warm = CASES["y_split"].stack()
    cgal_slab_delaunay(warm)
    reconstruct(warm)
    warm_up_s = time.perf_counter() - t0
    rss0 = _current_rss_mib()
    stack, ph = _build(spec)
    out: dict = {"spec": spec, "contour_points": stack.n_points, "slices": stack.n_slices,
                 "labels": list(stack.labels), "warm_up_s": warm_up_s}
    repeat = int(spec.get("repeat", 1))
    # the reconstruction's own slice point sets (Steiner points included, before any
    # conformity round): the second lower bound is the bare CGAL Delaunay of these
    own_xy = [p.xy for p in slice_point_sets(stack)]
    best_base, best_own, best_rec = None, None, None
    for _ in range(repeat):
        c0 = time.process_time()
        base = cgal_slab_delaunay(stack)
        base["cpu"] = time.process_time() - c0
        if best_base is None or base["total"] < best_base["total"]:
            best_base = base
        own = cgal_slab_delaunay(stack, own_xy)
        if best_own is None or own["total"] < best_own["total"]:
            best_own = own
        try:
            c0 = _cpu()
            rec = reconstruct(stack, verify=False, workers=int(spec.get("workers", 0)))
            rec.report["times"]["cpu"] = _cpu() - c0
        except Exception as err:  # report, do not hide
            out["error"] = f"{type(err).__name__}: {err}"
            out["baseline"] = best_base
            out["peak_rss_mib"] = _rss_mib()
            return out
        if best_rec is None or rec.report["times"]["total"] < best_rec.report["times"]["total"]:
            best_rec = rec
    out["baseline"] = best_base
    out["own_points_baseline"] = best_own
    times = dict(best_rec.report["times"])
    times.pop("verify", None)
    out["times"] = times
    mesh = best_rec.mesh
    out["tets"] = mesh.n_tets
    out["workers"] = best_rec.report["workers"]
    out["points"] = mesh.n_points
    # peak of the baseline and the reconstruction(s) alone, before verify and the raster
    # pipeline add theirs
    out["peak_rss_reconstruct_mib"] = _rss_mib()
    # the largest peak of a forked worker (its pages shared with this process count too)
    out["peak_rss_workers_mib"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    # verify's own peak (the mesh included): the kernel's high-water mark reset before it
    hwm = _reset_peak_rss()
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        rep = verify(mesh, stack)
    except MemoryError:  # the reconstruction's figures still stand; say why verify is absent
        out["verify_error"] = f"MemoryError under the {MAX_GIB:g} GiB cap"
        out["peak_rss_mib"] = _rss_mib()
        return out
    out["verify_time"] = time.perf_counter() - t0
    out["verify_cpu"] = time.process_time() - c0
    if hwm:
        out["peak_rss_verify_mib"] = _status_mib("VmHWM")
    out["verify_times"] = rep.counts.get("times", {})
    out["passed"] = rep.passed
    out["failed"] = rep.failed
    out["slice_error"] = {"area": rep["P3"].figures["max_area_rel_error"],
                          "symdiff": rep["P3"].figures["max_symdiff_rel"],
                          "hausdorff": rep["P3"].figures["max_hausdorff"]}
    out["volume"] = float(mesh.volume)
    out["rss_after_imports_mib"] = rss0
    if ph is not None:
        truth = float(sum(ph.volumes.values()))
        out["analytic_volume"] = truth
        out["volume_error"] = (out["volume"] - truth) / truth
        inner = _clipped_volume(ph, stack.z)
        out["analytic_volume_between_slices"] = inner
        out["volume_error_between_slices"] = (out["volume"] - inner) / inner
    for pixel in spec.get("raster_pixels", []):
        t0 = time.perf_counter()
        try:
            m2, info = rasterised_pipeline(stack, pixel)
        except Exception as err:
            out.setdefault("raster", []).append({"pixel": pixel, "error": f"{type(err).__name__}:"
                                                 f" {err}"})
            continue
        r2 = verify(m2, stack)
        row = {"pixel": pixel, "time": info["total"], "stages": info, "tets": m2.n_tets,
               "slice_error": {"area": r2["P3"].figures["max_area_rel_error"],
                               "symdiff": r2["P3"].figures["max_symdiff_rel"],
                               "hausdorff": r2["P3"].figures["max_hausdorff"]},
               "failed": r2.failed, "volume": float(m2.volume),
               "wall": time.perf_counter() - t0}
        if ph is not None:
            row["volume_error"] = (row["volume"] - out["analytic_volume"]) / out["analytic_volume"]
            row["volume_error_between_slices"] = (row["volume"] - inner) / inner
        out.setdefault("raster", []).append(row)
    out["peak_rss_mib"] = _rss_mib()
    return out


#: Address-space cap of a worker (GiB): a size that needs more fails cleanly with
#: MemoryError instead of pushing a shared machine into swap or the OOM killer.
MAX_GIB = float(os.environ.get("SLICEFEM_BENCH_MAX_GIB", "12"))


def _limit_memory() -> None:
    cap = int(MAX_GIB * 1024**3)
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))


def run_worker(spec: dict, timeout: float = 900.0) -> dict:
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONWARNINGS="ignore")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(spec)]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env,
                             check=False, preexec_fn=_limit_memory)
    except subprocess.TimeoutExpired:
        return {"spec": spec, "error": f"timed out after {timeout:.0f} s"}
    for line in reversed(res.stdout.splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    last = res.stderr.strip().splitlines()[-1:]
    if res.returncode < 0 or any("MemoryError" in x or "emory alloc" in x for x in last):
        return {"spec": spec, "error": f"worker stopped (rc {res.returncode}; memory cap "
                                       f"{MAX_GIB:g} GiB): {last}"}
    return {"spec": spec, "error": f"worker failed (rc {res.returncode}): {last}"}


# ----------------------------------------------------------------------------- suites
def plan(quick: bool) -> dict[str, list[dict]]:
    phantom_names = ["cylinder", "cone", "sphere", "hollow_cylinder", "y_branch",
                     "torus_standing", "tooth"]
    raster = {"cylinder": [0.2], "cone": [0.2], "sphere": [0.2], "hollow_cylinder": [0.2],
              "tooth": [0.2]} if quick else {
        "cylinder": [0.2, 0.1], "cone": [0.2, 0.1], "sphere": [0.2, 0.1],
        "hollow_cylinder": [0.2, 0.1], "tooth": [0.2, 0.1]}
    phantoms = [{"kind": "phantom", "name": n, "repeat": 2, "raster_pixels": raster.get(n, [])}
                for n in phantom_names]
    targets = [1000, 5000, 20000, 40000] + ([] if quick else [100000, 200000])
    # the tooth sizes serial (workers=1) and on both cores (workers=2, within the range
    # where the default workers=0 would use them), each in its own process
    sizes = [{"kind": "phantom", "name": "tooth", "ppc": max(8, round(TOOTH_DEFAULT_PPC * t / 7968)),
              "repeat": 2 if t <= 20000 else 1, "target": t, "workers": w}
             for t in targets for w in ((1,) if t < 5000 else (1, 2) if t <= 100000 else (0,))]
    ppcs = [500, 1000, 2000] + ([] if quick else [4000])
    per_contour = [{"kind": "phantom", "name": "cone", "ppc": k, "slice_spacing": 1.0,
                    "repeat": 2} for k in ppcs]
    n_sl = [15, 30, 60] + ([] if quick else [120])
    slices = [{"kind": "phantom", "name": "tooth", "slice_spacing": 20.0 / n, "repeat": 2}
              for n in n_sl]
    return {"phantoms": phantoms, "sizes": sizes, "per_contour": per_contour,
            "slices": slices}


def _warm_up_range(results: dict) -> str:
    w = [r["warm_up_s"] for rows in results.values() for r in rows if "warm_up_s" in r]
    return f"{min(w):.2f}–{max(w):.2f}" if w else "–"


def _fit(x, y) -> float:
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = (x > 0) & (y > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def _f(x, fmt=".2f") -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "–"
    return format(x, fmt)


def _name(r: dict) -> str:
    s = r["spec"]
    extra = []
    if s.get("ppc"):
        extra.append(f"{s['ppc']}/contour")
    if s.get("slice_spacing") and s["name"] == "tooth":
        extra.append(f"h={s['slice_spacing']:.3g}")
    if r.get("workers", 1) > 1:
        extra.append(f"{r['workers']} processes")
    return s["name"] + (f" ({', '.join(extra)})" if extra else "")


def table_stages(rows: list[dict]) -> str:
    head = ("| input | contour pts | slices | tets | slices s | delaunay s | classify s | "
            "repair s | subdivide s | **total s** | CGAL bare s (insert+extract) | **ratio** | "
            "ratio of CPU s | verify s (÷ total, ÷ CPU) | verified | peak RSS MiB: "
            "reconstruct / verify alone (mesh included) / whole run |")
    lines = [head, "|" + "---|" * 16]
    for r in rows:
        if "error" in r:
            b = r.get("baseline", {})
            lines.append(f"| {_name(r)} | {r.get('contour_points', '–')} | {r.get('slices', '–')}"
                         f" | – | – | – | – | – | – | error: {r['error'][:60]} | "
                         f"{_f(b.get('total'))} | – | – | – | – | "
                         f"{_f(r.get('peak_rss_mib'), '.0f')} |")
            continue
        t, b = r["times"], r["baseline"]
        if "verify_error" in r:
            lines.append(
                f"| {_name(r)} | {r['contour_points']} | {r['slices']} | {r['tets']} | "
                f"{_f(t.get('slices'))} | {_f(t.get('delaunay'))} | {_f(t.get('classify'))} | "
                f"{_f(t.get('repair'))} | {_f(t.get('subdivide'))} | **{_f(t['total'])}** | "
                f"{_f(b['total'])} ({_f(b['insert'])}+{_f(b['extract'])}) | "
                f"**{_f(t['total'] / b['total'])}** | {_f(t['cpu'] / b['cpu'])} | – | "
                f"not run: {r['verify_error']} | "
                f"{_f(r.get('peak_rss_reconstruct_mib'), '.0f')} / – / "
                f"{_f(r['peak_rss_mib'], '.0f')} |")
            continue
        ver = _verified(r)
        lines.append(
            f"| {_name(r)} | {r['contour_points']} | {r['slices']} | {r['tets']} | "
            f"{_f(t.get('slices'))} | {_f(t.get('delaunay'))} | {_f(t.get('classify'))} | "
            f"{_f(t.get('repair'))} | {_f(t.get('subdivide'))} | **{_f(t['total'])}** | {_f(b['total'])} "
            f"({_f(b['insert'])}+{_f(b['extract'])}) | **{_f(t['total'] / b['total'])}** | "
            f"{_f(t['cpu'] / b['cpu'])} | {_f(r['verify_time'])} "
            f"({_f(r['verify_time'] / t['total'])}, {_f(r['verify_cpu'] / t['cpu'])}) | {ver} | "
            f"{_f(r.get('peak_rss_reconstruct_mib'), '.0f')} / "
            f"{_f(r.get('peak_rss_verify_mib'), '.0f')} / {_f(r['peak_rss_mib'], '.0f')} |")
    return "\n".join(lines)


def table_points(rows: list[dict]) -> str:
    """Where the time goes beyond the bare Delaunay of the contour points: the slab
    Delaunay of the reconstruction's own points (contour and Steiner points) is a lower
    bound once those points are chosen."""
    lines = ["| input | contour pts | slice pts (ours) | × | bare CGAL s: contour pts / our pts | "
             "tets: bare / ours | total s | ratio to bare CGAL of: contour pts / **our pts** |",
             "|" + "---|" * 8]
    for r in rows:
        if "error" in r or "own_points_baseline" not in r:
            continue
        b, o, t = r["baseline"], r["own_points_baseline"], r["times"]["total"]
        lines.append(f"| {_name(r)} | {b['n_points']} | {o['n_points']} | "
                     f"{_f(o['n_points'] / b['n_points'], '.1f')} | {_f(b['total'])} / "
                     f"{_f(o['total'])} | {b['n_tets']} / {r['tets']} | {_f(t)} | "
                     f"{_f(t / b['total'])} / **{_f(t / o['total'])}** |")
    return "\n".join(lines)


def _verified(r: dict) -> str:
    """verify()'s verdict on a row: yes, the failing properties, or why it did not run."""
    if "verify_error" in r:
        return f"not run: {r['verify_error']}"
    return "yes" if r["passed"] else "no: " + ",".join(r["failed"])


def table_scaling(rows: list[dict], key: str) -> tuple[str, float, float]:
    ok = [r for r in rows if "error" not in r]
    xs = [r["spec"]["ppc"] if key == "ppc" else r["slices"] for r in ok]
    ours = [r["times"]["total"] for r in ok]
    base = [r["baseline"]["total"] for r in ok]
    tets = [r["tets"] for r in ok]
    e_ours, e_base, e_tets = _fit(xs, ours), _fit(xs, base), _fit(xs, tets)
    label = "points per contour" if key == "ppc" else "slices"
    lines = [f"| {label} | contour pts | tets | total s | CGAL bare s | ratio | ratio of CPU s"
             " | time × per doubling | verified |", "|---|---|---|---|---|---|---|---|---|"]
    prev = None
    for x, r, t0, tb in zip(xs, ok, ours, base):
        dbl = "–" if prev is None else _f((t0 / prev[1]) ** (np.log(2) / np.log(x / prev[0])))
        lines.append(f"| {x} | {r['contour_points']} | {r['tets']} | {_f(t0)} | {_f(tb)} | "
                     f"{_f(t0 / tb)} | {_f(r['times']['cpu'] / r['baseline']['cpu'])} | {dbl} | "
                     f"{_verified(r)} |")
        prev = (x, t0)
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['spec'].get('ppc', '?')} | – | – | error: {r['error'][:60]} | "
                         "– | – | – | – | – |")
    lines.append(f"\nlog-log exponents: reconstruction **{_f(e_ours)}** (time × "
                 f"{_f(2 ** e_ours)} per doubling), bare CGAL {_f(e_base)}, tets {_f(e_tets)}")
    return "\n".join(lines), e_ours, e_base


def _vol_err(r: dict) -> str:
    a = r.get("volume_error", np.nan)
    b = r.get("volume_error_between_slices", np.nan)
    return f"{_f(100 * a, '+.2f')}% / {_f(100 * b, '+.2f')}%"


def table_side_by_side(rows: list[dict]) -> str:
    lines = ["| phantom | method | time s | tets | max slice area error | max sym. diff / area"
             " | max section Hausdorff | volume error: whole solid / between first and last "
             "slice | failing properties |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r or not r.get("raster"):
            continue
        se = r["slice_error"]
        lines.append(f"| {r['spec']['name']} | slicefem reconstruct | {_f(r['times']['total'])} "
                     f"| {r['tets']} | {_f(se['area'], '.1e')} | {_f(se['symdiff'], '.1e')} | "
                     f"{_f(se['hausdorff'], '.1e')} | {_vol_err(r)} | "
                     f"{','.join(r['failed']) or 'none'} |")
        for q in r["raster"]:
            if "error" in q:
                lines.append(f"| {r['spec']['name']} | raster {q['pixel']} → MC → TetGen | "
                             f"error: {q['error'][:60]} | | | | | | |")
                continue
            se = q["slice_error"]
            st = q["stages"]
            lines.append(
                f"| {r['spec']['name']} | raster {q['pixel']:g} → MC → TetGen | {_f(q['time'])} "
                f"({_f(st['rasterise'])}+{_f(st['marching_cubes'])}+{_f(st['tetgen'])}) | "
                f"{q['tets']} | {_f(se['area'], '.1e')} | {_f(se['symdiff'], '.1e')} | "
                f"{_f(se['hausdorff'], '.2g')} | {_vol_err(q)} "
                f"| {','.join(q['failed']) or 'none'} |")
    return "\n".join(lines)


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(16, 4.8))
    sz = [r for r in results["sizes"] if "error" not in r and r.get("workers", 1) == 1]
    two = [r for r in results["sizes"] if "error" not in r and r.get("workers", 1) > 1]
    if sz:
        x = [r["contour_points"] for r in sz]
        ax[0].loglog(x, [r["times"]["total"] for r in sz], "o-", label="slicefem reconstruct")
        if two:
            ax[0].loglog([r["contour_points"] for r in two], [r["times"]["total"] for r in two],
                         "o-", label="slicefem reconstruct, 2 processes")
        ax[0].loglog(x, [r["baseline"]["total"] for r in sz], "s--", label="bare CGAL (lower bound)")
        ax[0].loglog(x, [3 * r["baseline"]["total"] for r in sz], ":", color="grey",
                     label="3 × bare CGAL (target)")
        ax[0].loglog(x, [r.get("verify_time", np.nan) for r in sz], "^-", label="verify")
        ax[0].set_xlabel("contour points (tooth phantom)")
        ax[0].set_ylabel("time [s]")
        ax[0].legend()
        ax[0].set_title("time against input size")
    for key, axis, label in (("per_contour", ax[1], "points per contour (cone)"),):
        ok = [r for r in results[key] if "error" not in r]
        if ok:
            x = [r["spec"]["ppc"] for r in ok]
            axis.loglog(x, [r["times"]["total"] for r in ok], "o-", label="reconstruct")
            axis.loglog(x, [r["baseline"]["total"] for r in ok], "s--", label="bare CGAL")
            axis.set_xlabel(label)
            axis.set_ylabel("time [s]")
            axis.legend()
            axis.set_title(f"scaling: exponent {_fit(x, [r['times']['total'] for r in ok]):.2f}")
    pts = [(r["times"]["total"], max(r["slice_error"]["symdiff"], 1e-17), r["spec"]["name"], "o")
           for r in results["phantoms"] if "error" not in r and r.get("raster")]
    pts += [(q["time"], max(q["slice_error"]["symdiff"], 1e-17), r["spec"]["name"], "x")
            for r in results["phantoms"] if "error" not in r for q in r.get("raster", [])
            if "error" not in q]
    for t, e, name, mk in pts:
        ax[2].loglog(t, e, mk, color="C0" if mk == "o" else "C3")
        ax[2].annotate(name, (t, e), fontsize=7)
    ax[2].set_xlabel("time [s]")
    ax[2].set_ylabel("max slice sym. difference / area")
    ax[2].set_title("o reconstruct   x raster → MC → TetGen")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a few minutes)")
    ap.add_argument("--out", help="results folder (default: benchmarks/results or "
                                  "$SLICEFEM_BENCH_OUT)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(json.loads(args.worker))))  # noqa: T201
        return 0
    out_dir = Path(args.out or os.environ.get("SLICEFEM_BENCH_OUT") or ROOT / "benchmarks" /
                   "results")
    out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    results = {}
    for suite, specs in plan(args.quick).items():
        results[suite] = []
        for spec in specs:
            r = run_worker(spec)
            results[suite].append(r)
            msg = r.get("error") or (f"{r['contour_points']} pts, {r['tets']} tets, "
                                     f"{r['times']['total']:.2f} s vs CGAL "
                                     f"{r['baseline']['total']:.2f} s")
            print(f"[{suite}] {_name(r)}: {msg}", file=sys.stderr, flush=True)  # noqa: T201
    per_contour, e_ppc, e_ppc_base = table_scaling(results["per_contour"], "ppc")
    per_slices, e_sl, _ = table_scaling(results["slices"], "slices")
    tag = "_quick" if args.quick else ""
    md = [f"# Reconstruction benchmark{' (quick)' if args.quick else ''}", "",
          f"Machine: {os.cpu_count()} cores; run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
          f", {time.perf_counter() - t_start:.0f} s in all. Times are seconds of wall clock, best "
          "of 2 runs (one for the tooth sizes above 20k points); the bare CGAL Delaunay (lower bound) is "
          "measured in the same process on the same stack. `ratio` = reconstruct total / bare "
          "CGAL (target ≤ 3); `ratio of CPU s` divides process CPU times instead (robust when "
          "other jobs share the cores; the reconstruction's CPU includes its forked workers', "
          "so on two cores its wall time can be about half its CPU time). The reconstruction "
          "runs with its default `workers=0` (both cores from 4,000 to 150,000 slice "
          "points when the load average leaves one idle); its stage times then add up both "
          "processes' times. verify is run "
          "separately after the reconstruction. "
          "Each worker process first reconstructs and verifies the small `y_split` case "
          "(loading the numba kernels from their on-disk cache; "
          f"{_warm_up_range(results)} s per process) before any clock runs.",
          "",
          "## 1. Stage times against the bare CGAL Delaunay", "", "### Phantoms", "",
          table_stages(results["phantoms"]), "", "### Input size (tooth phantom, more points "
          "per contour)", "", table_stages(results["sizes"]), "",
          "### The points we triangulate", "",
          "The reconstruction triangulates more than the contour points: the Steiner points "
          "of its slice point sets (interior grids at about the slab thickness, graded, a "
          "fine band just outside the regions, the exterior frame, the neighbours' void "
          "points; spec Step 1b) and, after the Delaunay, it cuts every kept tet at mid-slab "
          "(spec §4.1), so it outputs many more tets. The second lower bound is the bare CGAL "
          "Delaunay of its own slice point sets (before any conformity round), timed the same "
          "way in the same process.", "",
          table_points(results["phantoms"] + results["sizes"] + results["slices"]), "",
          "## 2. Scaling", "", "### Points per contour (cone phantom: similar convex contours)",
          "", per_contour, "", "### Number of slices (tooth phantom)", "", per_slices, "",
          "## 3. Side by side: rasterise → marching cubes → TetGen", "",
          "Slice error = verify()'s P3/P4 figures at every input slice (relative area error, "
          "symmetric difference / area, Hausdorff distance of the section boundary to the "
          "contours, mm). The raster pipeline meshes the union of all labels; its z voxel "
          "size is the slice spacing.", "", table_side_by_side(results["phantoms"]), "",
          f"![plot](reconstruction{tag}.png)", ""]
    text = "\n".join(md)
    print(text)  # noqa: T201
    from slicefem._atomic import atomic_path

    with atomic_path(out_dir / f"reconstruction{tag}.md") as tmp:
        Path(tmp).write_text(text)
    with atomic_path(out_dir / f"reconstruction{tag}.json") as tmp:
        Path(tmp).write_text(json.dumps(results, indent=1, default=float))
    with atomic_path(out_dir / f"reconstruction{tag}.png") as tmp:
        plot(results, Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
