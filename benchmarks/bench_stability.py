"""Stability sweep: reconstruct and verify many stacks, list every failure.

Inputs
  * ``slicefem.cases.nested_random_stack(seed, inner, labels)`` for every seed in
    ``--seeds A B`` (default 0 200), ``inner`` in scaled / rotated / shifted and 2 or 3
    labels (6 stacks per seed), each verified for P1–P12, one component and genus 0;
  * ``slicefem.cases.two_label_stack(seed)`` for the same seeds (small rough two-label
    stacks, the inner label sometimes alone), verified the same way;
  * every case of ``slicefem.cases.CASES`` with its expected topology;
  * the phantoms at their default stacks (one component; genus 1 for the tube and the
    tori, else 0).

Each stack is reconstructed (``reconstruct(stack, verify=False)``) and verified in one
of ``--workers`` long-lived worker processes (default 2); a stack that runs longer than
``--timeout`` seconds has its worker killed and replaced, and counts as a failure, as
does an exception. Each worker first reconstructs and verifies the small ``y_split``
case (imports, numba kernels) before it takes a stack. Workers run under an address-space
cap of ``SLICEFEM_BENCH_MAX_GIB`` (default 4) GiB. Writes ``benchmarks/results/stability.md`` (or ``--out``): counts per
group and a table of the failures (which stack, which properties), and prints it.
``--quick`` (what ``slicefem bench`` runs by default): seeds 0-19 and
``stability_quick.md``.

Run ``.venv/bin/python benchmarks/bench_stability.py`` (the full sweep, 1,400 random
stacks, a few minutes on 2 cores) or ``--seeds 0 20 --no-cases`` for a quick look.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import sys
import time
from multiprocessing.connection import wait
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

INNERS = ("scaled", "rotated", "shifted")
LABELS = (2, 3)
#: expected (components, genus) of the phantoms' default stacks
PHANTOM_TOPOLOGY = {"tooth": (1, 0), "cylinder": (1, 0), "cone": (1, 0), "sphere": (1, 0),
                    "hollow_cylinder": (1, 1), "y_branch": (1, 0), "torus_lying": (1, 1),
                    "torus_standing": (1, 1)}
MAX_GIB = float(os.environ.get("SLICEFEM_BENCH_MAX_GIB", "4"))


# ----------------------------------------------------------------------------- jobs
def jobs(seeds: range, cases: bool, phantoms: bool) -> list[tuple]:
    """``(group, name, build args)`` of every stack of the sweep, in a fixed order."""
    out = [("random", f"{seed},{inner},{labels}", (seed, inner, labels))
           for labels in LABELS for inner in INNERS for seed in seeds]
    out += [("two_label", str(seed), (seed,)) for seed in seeds]
    if cases:
        from slicefem.cases import CASES

        out += [("case", name, (name,)) for name in CASES]
    if phantoms:
        out += [("phantom", name, (name,)) for name in PHANTOM_TOPOLOGY]
    return out


def _stack_and_topology(group: str, args: tuple):  # noqa: ANN202
    if group == "random":
        from slicefem.cases import nested_random_stack

        seed, inner, labels = args
        return nested_random_stack(seed, inner, labels), 1, 0
    if group == "two_label":
        from slicefem.cases import two_label_stack

        return two_label_stack(args[0]), 1, 0
    if group == "case":
        from slicefem.cases import CASES

        case = CASES[args[0]]
        return case.stack(), case.expected_components, case.expected_genus
    from slicefem import phantoms

    comps, genus = PHANTOM_TOPOLOGY[args[0]]
    return phantoms.get(args[0]).stack(), comps, genus


def run_one(group: str, args: tuple) -> dict:
    """Reconstruct and verify one stack: ``{"failed": [...], "tets", "seconds"}``;
    ``failed`` is empty when every property holds."""
    from slicefem.meshing.reconstruct import reconstruct
    from slicefem.meshing.verify import verify

    t0 = time.perf_counter()
    try:
        stack, comps, genus = _stack_and_topology(group, args)
        r = reconstruct(stack, verify=False)
        rep = verify(r.mesh, stack, expected_components=comps, expected_genus=genus)
        failed = list(rep.failed)
        tets = int(r.mesh.n_tets)
    except Exception as err:  # a failure to report, not to hide
        failed, tets = [f"{type(err).__name__}: {str(err)[:120]}"], 0
    return {"failed": failed, "tets": tets, "seconds": time.perf_counter() - t0}


def _worker(conn) -> None:  # noqa: ANN001
    cap = int(MAX_GIB * 1024**3)
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    # imports and numba kernels (compiled or loaded from the cache) before any clock runs
    run_one("case", ("y_split",))
    conn.send("ready")
    while True:
        task = conn.recv()
        if task is None:
            return
        i, group, args = task
        conn.send((i, run_one(group, args)))


# ----------------------------------------------------------------------------- pool
class _Pool:
    """Long-lived workers fed one stack at a time; a worker past the timeout is killed
    and replaced (its stack counts as a failure)."""

    def __init__(self, n: int) -> None:
        self.ctx = mp.get_context("fork")
        self.slots = [self._start() for _ in range(n)]

    def _start(self) -> dict:
        parent, child = self.ctx.Pipe()
        proc = self.ctx.Process(target=_worker, args=(child,), daemon=True)
        proc.start()
        child.close()
        if not parent.poll(600) or parent.recv() != "ready":
            raise RuntimeError("a worker did not start in 600 s")
        return {"proc": proc, "conn": parent, "task": None, "since": 0.0}

    def run(self, tasks: list[tuple], timeout: float, on_done) -> None:  # noqa: ANN001
        todo = list(enumerate(tasks))[::-1]
        busy = 0
        while todo or busy:
            for slot in self.slots:
                if slot["task"] is None and todo:
                    i, (group, _, args) = todo.pop()
                    slot["conn"].send((i, group, args))
                    slot["task"], slot["since"] = i, time.monotonic()
                    busy += 1
            ready = wait([s["conn"] for s in self.slots if s["task"] is not None], timeout=1.0)
            now = time.monotonic()
            for k, slot in enumerate(self.slots):
                if slot["task"] is None:
                    continue
                if slot["conn"] in ready:
                    try:
                        i, res = slot["conn"].recv()
                    except EOFError:  # the worker died (memory cap, crash)
                        i = slot["task"]
                        res = {"failed": [f"worker died (exit {slot['proc'].exitcode}; cap "
                                          f"{MAX_GIB:g} GiB)"], "tets": 0,
                               "seconds": now - slot["since"]}
                        self._replace(k)
                    on_done(i, res)
                elif now - slot["since"] > timeout:
                    i = slot["task"]
                    self._replace(k)
                    on_done(i, {"failed": [f"timed out after {timeout:g} s"], "tets": 0,
                                "seconds": now - slot["since"]})
                else:
                    continue
                self.slots[k]["task"] = None
                busy -= 1

    def _replace(self, k: int) -> None:
        slot = self.slots[k]
        if slot["proc"].is_alive():
            slot["proc"].kill()
        slot["proc"].join()
        slot["conn"].close()
        self.slots[k] = self._start()

    def close(self) -> None:
        for slot in self.slots:
            try:
                slot["conn"].send(None)
            except (BrokenPipeError, OSError):
                pass
            slot["proc"].join(timeout=10)
            if slot["proc"].is_alive():
                slot["proc"].kill()


# ----------------------------------------------------------------------------- report
def report(tasks: list[tuple], results: dict[int, dict], seeds: range, wall: float,
           workers: int, timeout: float) -> str:
    groups: dict[str, list[int]] = {}
    for i, (group, name, args) in enumerate(tasks):
        key = group if group != "random" else f"random, {args[1]}, {args[2]} labels"
        groups.setdefault(key, []).append(i)
    fails = [i for i in range(len(tasks)) if results[i]["failed"]]
    md = ["# Stability sweep", "",
          f"Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {os.cpu_count()} cores, "
          f"{workers} workers, per-stack timeout {timeout:g} s, {wall:.0f} s in all. Random "
          f"stacks: `nested_random_stack(seed, inner, labels)` for seeds {seeds.start}–"
          f"{seeds.stop - 1} and `two_label_stack(seed)` for the same seeds, verified for P1–P12, "
          "one component, genus 0; cases with their expected topology; phantoms at their "
          "default stacks.", "",
          f"**{len(tasks)} stacks, {len(fails)} failures.**", "",
          "| group | stacks | failures | tets in all | seconds in all (sum over workers) |",
          "|---|---|---|---|---|"]
    for key, idx in groups.items():
        md.append(f"| {key} | {len(idx)} | {sum(bool(results[i]['failed']) for i in idx)} | "
                  f"{sum(results[i]['tets'] for i in idx)} | "
                  f"{sum(results[i]['seconds'] for i in idx):.1f} |")
    md += ["", "## Failures", ""]
    if not fails:
        md.append("none")
    else:
        md += ["| group | stack (seed,inner,labels or name) | failed properties |", "|---|---|---|"]
        md += [f"| {tasks[i][0]} | {tasks[i][1]} | {', '.join(results[i]['failed'])} |"
               for i in fails]
    return "\n".join(md) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", nargs=2, type=int, default=None, metavar=("A", "B"),
                    help="random seeds A..B-1 (default 0 200; with --quick 0 20)")
    ap.add_argument("--quick", action="store_true", help="seeds 0-19 only (140 random stacks)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per stack")
    ap.add_argument("--no-cases", action="store_true", help="skip the CASES suite")
    ap.add_argument("--no-phantoms", action="store_true", help="skip the phantoms")
    ap.add_argument("--out", help="results folder (default: benchmarks/results or "
                                  "$SLICEFEM_BENCH_OUT)")
    args = ap.parse_args(argv)
    seeds = range(*(args.seeds or ((0, 20) if args.quick else (0, 200))))
    tasks = jobs(seeds, not args.no_cases, not args.no_phantoms)
    results: dict[int, dict] = {}

    def done(i: int, res: dict) -> None:
        results[i] = res
        if res["failed"]:
            print(f"FAIL {tasks[i][0]} {tasks[i][1]}: {', '.join(res['failed'])}",
                  file=sys.stderr, flush=True)  # noqa: T201
        if len(results) % 100 == 0:
            print(f"{len(results)}/{len(tasks)}", file=sys.stderr, flush=True)  # noqa: T201

    t0 = time.perf_counter()
    pool = _Pool(max(1, args.workers))
    try:
        pool.run(tasks, args.timeout, done)
    finally:
        pool.close()
    text = report(tasks, results, seeds, time.perf_counter() - t0, args.workers, args.timeout)
    print(text)  # noqa: T201
    out_dir = Path(args.out or os.environ.get("SLICEFEM_BENCH_OUT") or ROOT / "benchmarks" /
                   "results")
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / f"stability{'_quick' if args.quick else ''}.md"
    from slicefem._atomic import atomic_path

    with atomic_path(out) as tmp:
        Path(tmp).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
