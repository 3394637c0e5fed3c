"""``slicefem bench``: regenerate the speed-against-error reports of ``benchmarks/``."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

from slicefem._errors import InputError

HELP = "run the speed-against-error benchmark suites (reports into benchmarks/results/)"
EPILOG = """examples:
  slicefem bench                      # every suite, quick mode
  slicefem bench reconstruction --full
  slicefem bench solver --out /tmp/bench
"""


def _benchmarks_dir() -> Path:
    """The ``benchmarks/`` folder of the source checkout (benchmarks are not installed)."""
    candidates = [Path.cwd() / "benchmarks", Path(__file__).resolve().parents[3] / "benchmarks"]
    for c in candidates:
        if c.is_dir():
            return c
    raise InputError("no benchmarks/ folder found: run `slicefem bench` from a source checkout")


def suites() -> dict[str, Path]:
    """Map suite name → script (``benchmarks/bench_<name>.py``)."""
    return {p.stem.removeprefix("bench_"): p for p in sorted(_benchmarks_dir().glob("bench_*.py"))}


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("suite", nargs="*", help="suites to run (default: all); see --list")
    p.add_argument("--list", action="store_true", help="list the suites and exit")
    p.add_argument("--full", action="store_true", help="full sizes (default: --quick)")
    p.add_argument("--out", help="results folder (default: benchmarks/results)")


def run(args: argparse.Namespace) -> int:
    available = suites()
    if args.list:
        for name, path in available.items():
            print(f"{name:16s} {path}")  # noqa: T201
        return 0
    chosen = args.suite or list(available)
    unknown = [s for s in chosen if s not in available]
    if unknown:
        raise InputError(f"unknown suite(s) {unknown}; available: {sorted(available)}")
    env = dict(os.environ, MPLBACKEND="Agg")
    if args.out:
        env["SLICEFEM_BENCH_OUT"] = str(Path(args.out).resolve())
    failed = []
    for name in chosen:
        cmd = [sys.executable, str(available[name])] + ([] if args.full else ["--quick"])
        print(f"== {name}: {' '.join(cmd)}", flush=True)  # noqa: T201
        if subprocess.run(cmd, env=env, check=False).returncode != 0:
            failed.append(name)
    if failed:
        print(f"failed suites: {', '.join(failed)}", file=sys.stderr)  # noqa: T201
        return 1
    return 0
