"""Solver benchmark: slicefem vs scikit-fem on the same meshes, and speed against error.

Run ``python benchmarks/bench_solver.py --quick`` (≈ 1–2 min) or without ``--quick`` for the
full ladder 10 k → ~1 M DOFs (long; run it in the background). Every case runs in its own
process so that its peak RSS is its own. Writes ``benchmarks/results/solver[_quick].md`` and
``solver[_quick].png`` and prints the markdown.

Problem A (materials.md §4.1 "tooth" block): unit cube, n³ hexes × 6 tets, z < 0.1 PDL
(68.9 MPa, ν 0.45), z ≥ 0.8 enamel (84.1 GPa, 0.33), dentin between; bottom clamped, 100 N
downwards spread over the top. Problem B: Lamé thick cylinder (dentin, a = 0.6, b = 3 mm,
10 MPa, plane strain), errors against the closed form. Units mm, N, MPa.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

RESULTS = ROOT / "benchmarks" / "results"
MATS = {"pdl": (68.9, 0.45), "dentin": (18600.0, 0.31), "enamel": (84100.0, 0.33)}
SKFEM_SOLVE_MAX = 40_000  # scipy spsolve beyond this is minutes (325 s at 105 k, §4.1)


def _rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def block_mesh(n: int):
    from slicefem.mesh import TetMesh
    from slicefem.simulation import box_mesh

    m = box_mesh(n)
    zc = m.points[m.tets][:, :, 2].mean(axis=1)
    region = np.where(zc < 0.1, 1, np.where(zc >= 0.8, 3, 2)).astype(np.int32)
    return TetMesh(m.points, m.tets, region, {1: "pdl", 2: "dentin", 3: "enamel"})


def _lam_mu(mesh):
    from slicefem.simulation import lame_from_young_poisson

    lm = np.array([lame_from_young_poisson(*MATS[mesh.region_names[r]]) for r in (1, 2, 3)])
    return lm[mesh.region - 1, 0], lm[mesh.region - 1, 1]


def case_ours(element: str, n: int, solver: str) -> dict:
    from slicefem.mesh import boundary_faces
    from slicefem.simulation import assemble_stiffness, tet_space
    from slicefem.simulation.boundary import Load, Support, dirichlet_arrays, load_vector
    from slicefem.simulation.solvers import solve_system

    mesh = block_mesh(n)
    faces = boundary_faces(mesh.tets)[0]
    z = mesh.points[faces][:, :, 2]
    bottom, top = faces[(z < 1e-9).all(1)], faces[(z > 1 - 1e-9).all(1)]
    t0, c0 = time.perf_counter(), time.process_time()
    space = tet_space(mesh, element)
    lam, mu = _lam_mu(mesh)
    K = assemble_stiffness(space, lam, mu)
    f = load_vector(space, [Load("force", [0, 0, -100.0], faces=top)])
    t1, c1 = time.perf_counter(), time.process_time()
    fixed, values, _ = dirichlet_arrays(space, [Support(faces=bottom)])
    u, info = solve_system(K, f, fixed, values, space.nodes, method=solver,
                           p2_edges=space.edges if space.order == 2 else None)
    t2, c2 = time.perf_counter(), time.process_time()
    top_nodes = np.unique(top)
    return {"dofs": space.n_dofs, "tets": mesh.n_tets, "assembly": t1 - t0, "solve": t2 - t1,
            "assembly_cpu": c1 - c0, "solve_cpu": c2 - c1,
            "setup": info.setup_s, "method": info.method, "iterations": info.iterations,
            "residual": info.residual, "rss": _rss_gib(),
            "u_top": float(u.reshape(-1, 3)[top_nodes, 2].mean())}


def case_skfem(element: str, n: int, do_solve: bool) -> dict:
    from skfem import (
        Basis,
        BilinearForm,
        ElementTetP0,
        ElementTetP1,
        ElementTetP2,
        ElementVector,
        FacetBasis,
        LinearForm,
        MeshTet,
        asm,
        condense,
        solve,
    )
    from skfem.helpers import ddot, sym_grad, trace

    mesh = block_mesh(n)
    lam, mu = _lam_mu(mesh)
    t0, c0 = time.perf_counter(), time.process_time()
    m = MeshTet(mesh.points.T.copy(), mesh.tets.T.copy())
    e = ElementVector(ElementTetP1() if element == "P1" else ElementTetP2())
    ib = Basis(m, e, intorder=1 if element == "P1" else 2)
    b0 = ib.with_element(ElementTetP0())

    @BilinearForm
    def elast(u, v, w):
        eu, ev = sym_grad(u), sym_grad(v)
        return w["lam"] * trace(eu) * trace(ev) + 2.0 * w["mu"] * ddot(eu, ev)

    K = asm(elast, ib, lam=b0.interpolate(lam), mu=b0.interpolate(mu))
    fb = FacetBasis(m, e, facets=m.facets_satisfying(lambda x: x[2] > 1 - 1e-9),
                    intorder=2 * int(element[1]))

    @LinearForm
    def load(v, w):
        return -100.0 * v[2]

    f = asm(load, fb)
    t1, c1 = time.perf_counter(), time.process_time()
    out = {"dofs": K.shape[0], "assembly": t1 - t0, "assembly_cpu": c1 - c0,
           "solve": float("nan"), "u_top": float("nan")}
    if do_solve:
        D = ib.get_dofs(lambda x: x[2] < 1e-9).all()
        u = solve(*condense(K, f, D=D))
        out["solve"] = time.perf_counter() - t1
        top = m.nodes_satisfying(lambda x: x[2] > 1 - 1e-9)
        out["u_top"] = float(u[ib.nodal_dofs[2, top]].mean())
    out["rss"] = _rss_gib()
    return out


def case_cylinder(element: str, n: int, nu: float) -> dict:
    from slicefem.mesh import boundary_faces
    from slicefem.simulation import Load, Material, Support, annulus_mesh, solve_elasticity
    from slicefem.simulation.post import error_norms

    a, b, p, E, H = 0.6, 3.0, 10.0, 18600.0, 0.3
    A = p * a * a / (b * b - a * a)
    B = p * a * a * b * b / (b * b - a * a)

    def ur(r):
        return (1 + nu) / E * ((1 - 2 * nu) * A * r + B / r)

    def dur(r):
        return (1 + nu) / E * ((1 - 2 * nu) * A - B / r**2)

    def exact(x):
        r = np.hypot(x[:, 0], x[:, 1])
        return np.c_[ur(r) * x[:, 0] / r, ur(r) * x[:, 1] / r, 0 * r]

    def grad(x):
        r = np.hypot(x[:, 0], x[:, 1])
        nrm = np.c_[x[:, 0] / r, x[:, 1] / r]
        G = np.zeros((len(x), 3, 3))
        nn = nrm[:, :, None] * nrm[:, None, :]
        G[:, :2, :2] = dur(r)[:, None, None] * nn + (ur(r) / r)[:, None, None] * (np.eye(2) - nn)
        return G

    mesh = annulus_mesh([a, b], n, 4 * n, 1, H, labels=["solid"], radial_ratio=4.0)
    faces = boundary_faces(mesh.tets)[0]
    P = mesh.points[faces]
    rr = np.hypot(P[:, :, 0], P[:, :, 1])
    sel = lambda m: faces[m.all(1)]  # noqa: E731
    sup = [Support(faces=sel(P[:, :, 0] < 1e-9), components="x"),
           Support(faces=sel(P[:, :, 1] < 1e-9), components="y"),
           Support(faces=sel((P[:, :, 2] < 1e-9) | (P[:, :, 2] > H - 1e-9)), components="z")]
    t0 = time.perf_counter()
    res = solve_elasticity(mesh, Material(E, nu), sup,
                           [Load("pressure", p, faces=sel(np.abs(rr - a) < 1e-9))],
                           element=element)
    t = time.perf_counter() - t0
    idx = np.unique(sel(np.abs(rr - a) < 1e-9))
    x = mesh.points[idx]
    urh = np.einsum("ij,ij->i", res.displacement[idx, :2], x[:, :2]) / a
    err = error_norms(res.space, res.node_displacement, exact, grad, res.lam, res.mu)
    return {"dofs": res.info.n_dofs, "time": t, "ur_ratio": float(urh.mean() / ur(a)),
            "l2_rel": err["l2_rel"], "energy_rel": err["energy_rel"], "method": res.info.method}


def run_case(fn, *args) -> dict:
    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        try:
            return pool.apply(fn, args)
        except Exception as err:  # noqa: BLE001 - report the failure in the table
            return {"error": f"{type(err).__name__}: {err}"[:120]}


def _mem_available_gib() -> float:
    with open("/proc/meminfo") as fh:
        for line in fh:
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) / 1024**2
    return 0.0


def fmt(v, spec=".2f"):
    return "—" if v is None or (isinstance(v, float) and np.isnan(v)) else format(v, spec)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes only (~1-2 min)")
    ap.add_argument("--no-peer", action="store_true", help="skip scikit-fem")
    ap.add_argument("--from-log", metavar="FILE", nargs="+",
                    help="rebuild the report from the stderr log(s) of (partial) runs")
    ap.add_argument("--p1", type=int, nargs="*", help="P1 block sizes n (n³ hexes)")
    ap.add_argument("--p2", type=int, nargs="*", help="P2 block sizes n")
    ap.add_argument("--no-cylinder", action="store_true", help="skip table B")
    ap.add_argument("--peer-max-dofs", type=int, default=2_000_000,
                    help="run scikit-fem only up to this many DOFs")
    args = ap.parse_args(argv)
    if args.from_log:
        rows, cyl_rows, wall = [], [], 0.0
        for log in args.from_log:
            r, c, w = parse_log(Path(log))
            rows, cyl_rows, wall = rows + r, cyl_rows + c, wall + w
        md = report(rows, cyl_rows, args.quick, wall, float("nan"))
        md += ("\n(Rebuilt from the logs of partial runs (" + ", ".join(args.from_log) +
               "): the rows above are the cases they finished.)\n")
        suffix = "_quick" if args.quick else ""
        (RESULTS / f"solver{suffix}.md").write_text(md)
        plot(rows, cyl_rows, RESULTS / f"solver{suffix}.png")
        print(md)
        return 0
    os.environ.setdefault("MPLBACKEND", "Agg")
    if args.quick:
        ladder = {"P1": [14, 26], "P2": [7, 13]}          # ≈ 10 k, 60 k DOFs
        cyl = {"P1": [4, 8, 16], "P2": [2, 4, 8]}
    else:
        ladder = {"P1": [14, 32, 46, 68], "P2": [7, 16, 23, 34]}  # 10 k, 107 k, 311 k, ~1 M
        cyl = {"P1": [4, 8, 16, 32], "P2": [2, 4, 8, 16]}
    if args.p1 is not None or args.p2 is not None:
        ladder = {"P1": args.p1 or [], "P2": args.p2 or []}
    if args.no_cylinder:
        cyl = {}
    rows = []
    t_start = time.time()
    load0 = os.getloadavg()[0]
    for el, ns in ladder.items():
        for n in ns:
            ours = run_case(case_ours, el, n, "auto")
            extra = {}
            if not args.quick and el == "P2" and n >= 23:
                extra["amg"] = run_case(case_ours, el, n, "amg")
            peer = {}
            if not args.no_peer and 3 * (n * int(el[1]) + 1) ** 3 <= args.peer_max_dofs:
                need = 14.0 if n >= 34 or (el == "P1" and n >= 68) else 2.0
                if _mem_available_gib() > need + 4:
                    peer = run_case(case_skfem, el, n, ours.get("dofs", 0) <= SKFEM_SOLVE_MAX)
                else:
                    peer = {"error": f"skipped: needs ~{need:.0f} GiB"}
            rows.append((el, n, ours, peer, extra))
            print(f"[{time.time() - t_start:6.0f} s] {el} n={n}: ours {ours} | skfem {peer} "
                  f"| {extra}", file=sys.stderr)
    cyl_rows = []
    for nu in (0.31, 0.49) if cyl else ():
        for el, ns in cyl.items():
            for n in ns:
                r = run_case(case_cylinder, el, n, nu)
                cyl_rows.append((nu, el, n, r))
                print(f"[{time.time() - t_start:6.0f} s] cylinder nu={nu} {el} n={n}: {r}",
                      file=sys.stderr)
    md = report(rows, cyl_rows, args.quick, time.time() - t_start, load0)
    suffix = "_quick" if args.quick else ""
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"solver{suffix}.md").write_text(md)
    plot(rows, cyl_rows, RESULTS / f"solver{suffix}.png")
    print(md)
    return 0


def parse_log(path: Path):
    """Rows of a run from its stderr progress lines."""
    import ast
    import re

    def lit(text):
        v = ast.literal_eval(text.replace("nan", "None"))
        return {k: (float("nan") if x is None else x) for k, x in v.items()}

    rows, cyl_rows, wall = [], [], 0.0
    for line in path.read_text().splitlines():
        m = re.match(r"\[\s*(\d+) s\] (P\d) n=(\d+): ours (\{.*?\}) \| skfem (\{.*?\}) \| "
                     r"(\{.*\})$", line)
        if m:
            extra = ast.literal_eval(m.group(6).replace("nan", "None")) or {}
            rows.append((m.group(2), int(m.group(3)), lit(m.group(4)), lit(m.group(5)),
                         {k: {kk: (float("nan") if vv is None else vv) for kk, vv in v.items()}
                          for k, v in extra.items()}))
            wall = float(m.group(1))
            continue
        m = re.match(r"\[\s*(\d+) s\] cylinder nu=([\d.]+) (P\d) n=(\d+): (\{.*\})$", line)
        if m:
            cyl_rows.append((float(m.group(2)), m.group(3), int(m.group(4)), lit(m.group(5))))
            wall = float(m.group(1))
    return rows, cyl_rows, wall


def report(rows, cyl_rows, quick, wall, load0) -> str:
    import platform

    out = [f"# Solver benchmark{' (quick)' if quick else ''}", "",
           f"Machine: {os.cpu_count()} cores, {platform.python_version()}; wall {wall:.0f} s. "
           "Each case in its own process (peak RSS = that process). Units mm, N, MPa. "
           f"Load average (1 min) at start {load0:.1f}, at end {os.getloadavg()[0]:.1f}: the "
           "machine is shared, so absolute times vary; ratios within a row are same-run.", "",
           "## A. Layered block (materials.md §4.1): slicefem vs scikit-fem, same mesh", "",
           "| element | n | DOFs | ours assembly s (cpu) | skfem assembly s (cpu) "
           "| assembly ratio skfem/ours wall (cpu) "
           "| ours solve s (method, it) | skfem solve s (spsolve) | ours peak GiB | skfem peak GiB "
           "| u_top ours | rel. diff to skfem |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for el, n, o, p, extra in rows:
        if "error" in o:
            out.append(f"| {el} | {n} | — | {o['error']} | | | | | | | | |")
            continue
        pa = p.get("assembly")
        oc, pc = o.get("assembly_cpu"), p.get("assembly_cpu")
        ratio = fmt(pa / o["assembly"]) + "×" if pa else "—"
        if pa and oc and pc:
            ratio += f" ({pc / oc:.2f}×)"
        diff = (abs(o["u_top"] - p["u_top"]) / abs(p["u_top"])
                if p.get("u_top") and np.isfinite(p.get("u_top", np.nan)) else None)
        solve = f"{o['solve']:.2f} ({o['method']}, {o['iterations']} it"
        solve += f", cpu {o['solve_cpu']:.1f})" if o.get("solve_cpu") else ")"
        for name, x in extra.items():
            if "error" not in x:
                solve += f"; {name}: {x['solve']:.2f} ({x['iterations']} it)"
        oa = f"{o['assembly']:.2f}" + (f" ({oc:.2f})" if oc else "")
        pa_s = (fmt(pa) + (f" ({pc:.2f})" if pc else "")) if pa else p.get("error", "—")
        out.append(f"| {el} | {n} | {o['dofs']:,} | {oa} | "
                   f"{pa_s} | {ratio} | {solve} | "
                   f"{fmt(p.get('solve'))} | {o['rss']:.2f} | {fmt(p.get('rss'))} | "
                   f"{o['u_top']:.6e} | {fmt(diff, '.1e')} |")
    out += ["", "Times are wall seconds, CPU seconds (all threads) in parentheses: under contention "
            "the CPU time is the steadier measure. Solve includes factorisation / AMG setup. Targets (issue 4): 300 k-DOF solve "
            "< 15 s P1, < 40 s P2; 1 M DOFs P1 within 24 GB; assembly at least as fast as "
            "scikit-fem. scikit-fem's solve uses its default (scipy SuperLU) and is run only "
            f"up to {SKFEM_SOLVE_MAX:,} DOFs.", "",
            "## B. Thick cylinder: error against the closed form vs time, P1 vs P2", "",
            "| ν | element | n radial | DOFs | time s | u_r(a) FE/exact | rel. L2 | rel. energy |",
            "|---|---|---|---|---|---|---|---|"]
    for nu, el, n, r in cyl_rows:
        if "error" in r:
            out.append(f"| {nu} | {el} | {n} | {r['error']} | | | | |")
            continue
        out.append(f"| {nu} | {el} | {n} | {r['dofs']:,} | {r['time']:.2f} | "
                   f"{r['ur_ratio']:.4f} | {r['l2_rel']:.2e} | {r['energy_rel']:.2e} |")
    return "\n".join(out) + "\n"


def plot(rows, cyl_rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(12, 4.8))
    for el, mk in (("P1", "o"), ("P2", "s")):
        sel = [(o, p) for e, _, o, p, _ in rows if e == el and "error" not in o]
        d = [o["dofs"] for o, _ in sel]
        ax[0].loglog(d, [o["assembly"] for o, _ in sel], mk + "-", label=f"ours assembly {el}")
        ax[0].loglog(d, [o["solve"] for o, _ in sel], mk + "--", label=f"ours solve {el}")
        dp = [(o["dofs"], p["assembly"]) for o, p in sel if "assembly" in p]
        if dp:
            ax[0].loglog(*zip(*dp), mk + ":", label=f"scikit-fem assembly {el}")
    ax[0].set_xlabel("DOFs")
    ax[0].set_ylabel("seconds")
    ax[0].set_title("layered block: assembly and solve")
    ax[0].legend(fontsize=7)
    for nu, ls in ((0.31, "-"), (0.49, "--")):
        for el, mk in (("P1", "o"), ("P2", "s")):
            sel = [r for n_, e, _, r in cyl_rows if n_ == nu and e == el and "error" not in r]
            ax[1].loglog([r["time"] for r in sel], [r["energy_rel"] for r in sel], mk + ls,
                         label=f"{el}, ν={nu}")
    ax[1].set_xlabel("assembly + solve + post, s")
    ax[1].set_ylabel("relative energy error")
    ax[1].set_title("thick cylinder: error vs time")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
