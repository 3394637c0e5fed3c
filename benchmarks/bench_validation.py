"""Input validation speed: ``ContourStack.from_arrays`` and the JSON reader on 10k–400k points.

For tooth-phantom stacks of growing size (few long contours) and stacks of many small
contours, times (best of several runs):

* ``from_arrays`` — clean, check finiteness, simplicity, crossings/touching, nest, orient;
* ``read_contours`` of the JSON file (parse + ``from_arrays``) and ``write_contours``;
* stacks of 50 concentric circles per slice (every pair nested: the pairwise worst case);
* the baseline, measured in the same run: ``shapely.is_valid`` on one polygon per contour,
  the least any validator must do (it checks each ring alone: no crossings between
  contours, no nesting, no cleaning).

Prints a markdown table with ratios against the baseline and writes ``validation.md`` and
``validation.png`` into ``benchmarks/results/`` (or ``$SLICEFEM_BENCH_OUT``).

    python benchmarks/bench_validation.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import shapely

from slicefem import ContourStack, phantoms
from slicefem.io import read_contours, write_contours

OUT = Path(os.environ.get("SLICEFEM_BENCH_OUT", Path(__file__).parent / "results"))


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def many_small(n_points: int, per_contour: int = 32) -> ContourStack:
    """A grid of small circles per slice (stresses the per-contour and pairwise work)."""
    n_contours = n_points // per_contour
    n_slices = 20
    per_slice = max(1, n_contours // n_slices)
    side = int(np.ceil(np.sqrt(per_slice)))
    t = 2 * np.pi * np.arange(per_contour) / per_contour
    circle = 0.45 * np.c_[np.cos(t), np.sin(t)]
    centres = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)
    loops = [circle + c for c in centres[:per_slice]]
    return ContourStack.from_arrays(np.arange(n_slices, dtype=float), [loops] * n_slices)


def nested(n_points: int, per_slice: int = 50, n_slices: int = 20) -> ContourStack:
    """Concentric circles, ``per_slice`` per slice: every pair of contours is nested, the
    worst case for the pairwise crossing tests (n^2 / 2 pairs per slice)."""
    k = n_points // (per_slice * n_slices)
    t = 2 * np.pi * np.arange(k) / k
    loops = [(1.0 + 0.5 * i) * np.c_[np.cos(t), np.sin(t)] for i in range(per_slice)]
    return ContourStack.from_arrays(np.arange(n_slices, dtype=float), [loops] * n_slices)


def arrays_of(stack: ContourStack):
    return (stack.z, [list(s.loops) for s in stack.slices],
            [list(s.labels) for s in stack.slices])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer sizes and repeats")
    args = ap.parse_args()
    repeat = 3 if args.quick else 5
    tooth = phantoms.get("tooth")
    sizes = [48, 120, 400, 1200] if args.quick else [48, 120, 400, 1200, 4800]
    cases = [(f"tooth, {k} pts/contour", tooth.stack(points_per_contour=k)) for k in sizes]
    small_sizes = [10_000, 100_000] if args.quick else [10_000, 100_000, 400_000]
    cases += [(f"{n // 32} circles of 32 pts", many_small(n)) for n in small_sizes]
    cases += [("20 x 50 concentric circles", nested(100_000))]

    rows = []
    tmp = Path(tempfile.mkdtemp())
    for name, stack in cases:
        z, loops, labels = arrays_of(stack)
        flat = [lp for sl in loops for lp in sl]
        rings = shapely.linearrings(np.concatenate(flat), indices=np.repeat(
            np.arange(len(flat)), [len(lp) for lp in flat]))
        polys = shapely.polygons(rings)
        path = tmp / "s.json"
        t_base = best_of(lambda polys=polys: shapely.is_valid(polys), repeat)
        t_ours = best_of(lambda z=z, loops=loops, labels=labels:
                         ContourStack.from_arrays(z, loops, labels), repeat)
        t_write = best_of(lambda stack=stack, path=path: write_contours(stack, path), repeat)
        t_read = best_of(lambda path=path: read_contours(path), repeat)
        rows.append((name, stack.n_slices, stack.n_contours, stack.n_points, t_base, t_ours,
                     t_read, t_write))

    head = ("| stack | slices | contours | points | baseline is_valid (s) | from_arrays (s) "
            "| ratio | read JSON (s) | ratio | write JSON (s) |")
    lines = [head, "|" + "---|" * 10]
    for name, ns, nc, npnt, tb, to, tr, tw in rows:
        lines.append(f"| {name} | {ns} | {nc} | {npnt} | {tb:.4f} | {to:.4f} | {to / tb:.1f} "
                     f"| {tr:.4f} | {tr / tb:.1f} | {tw:.4f} |")
    table = "\n".join(lines)
    print(table)  # noqa: T201
    near = min(rows, key=lambda r: abs(r[3] - 100_000) if "tooth" in r[0] else 1e18)
    verdict = (f"Validation of the {near[3]}-point tooth stack: {near[5] * 1e3:.0f} ms "
               f"(JSON read including parsing: {near[6] * 1e3:.0f} ms).")
    print(verdict)  # noqa: T201

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for label, idx, color in (("baseline shapely.is_valid", 4, "k"),
                              ("ContourStack.from_arrays", 5, "C0"),
                              ("read_contours (JSON)", 6, "C1")):
        for kind, ls, mk in (("tooth", "-", "o"), ("circles of", ":", "s"),
                             ("concentric", "", "^")):
            pts = [(r[3], r[idx]) for r in rows if kind in r[0]]
            if pts:
                x, y = zip(*pts)
                ax.loglog(x, y, color=color, ls=ls, marker=mk, label=f"{label} ({kind})")
    ax.axhline(1.0, color="r", lw=0.8)
    ax.set_xlabel("contour points")
    ax.set_ylabel(f"time (s), best of {repeat}")
    ax.set_title("Input validation time")
    ax.legend(fontsize=7)
    fig.tight_layout()
    OUT.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT / "validation.png", dpi=110)
    (OUT / "validation.md").write_text(
        "# Input validation speed\n\n"
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()}; best of {repeat} runs"
        f"{' (quick)' if args.quick else ''}.\n\n"
        "Baseline (same run): `shapely.is_valid` on one polygon per contour. `from_arrays` "
        "adds cleaning, crossing/touching tests between contours, nesting and orientation; "
        "`read JSON` adds parsing.\n\n"
        f"{table}\n\n{verdict}\n\n![validation](validation.png)\n")


if __name__ == "__main__":
    main()
