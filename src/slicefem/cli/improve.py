"""``slicefem improve``: better element shapes, the geometry (and the slices) kept."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from slicefem._errors import InputError

HELP = "raise element quality without moving the boundary, the interfaces or the slices"
EPILOG = """examples:
  slicefem improve tooth.vtu -o tooth_fe.vtu --contours tooth.json
  slicefem improve tooth.vtu -o tooth.inp --contours tooth.json --report improve.json
  slicefem improve tooth.vtu -o tooth.msh --size "1.0;region:enamel:0.3"
  slicefem improve tooth.vtu -o fine.vtu --contours tooth.json --size "0.8;point:0,0,12:0.2:1"
  slicefem improve tooth.vtu -o coarse.vtu --contours tooth.json --tolerance 0.02
  slicefem improve crown.vtu -o crown_fe.vtu --contours tooth.json --voids pulp --z-range 4,9

The boundary surface and every material interface keep their points (points may be added
on them), every face in a slice plane stays in it, so the sections at the slices stay
exact; with --contours every result is checked (`slicefem check`) and one that fails is
refused. --tolerance lets the contours move by up to T: they are resampled towards the
slice spacing (sharp corners kept) and reconstructed first, the result is checked against
the resampled contours, and the measured deviation from the input is reported. --merge/--voids/--z-range/--box
select from --contours what the mesh was made of (as for `slicefem reconstruct`).
Size: BASE, or ';'-separated BASE, point:x,y,z:SIZE[:RADIUS[:GRADING]],
plane:nx,ny,nz,d:SIZE[...], region:LABEL:SIZE.
Outputs carry named boundary patches (labels, interfaces a/b, bottom, top) in .vtu, .msh
and .inp. Exit status: 0 done (the result passes the checks), 1 the result fails a
check, 2 bad input.
"""


def add_args(p: argparse.ArgumentParser) -> None:
    from slicefem.cli.reconstruct import add_select_args

    p.add_argument("mesh", metavar="MESH", help="input tet mesh (.vtu .msh .inp .mesh .xdmf .vtk)")
    p.add_argument("-o", "--output", required=True, metavar="MESH2",
                   help="output mesh; format by extension")
    p.add_argument("--contours", metavar="INPUT",
                   help="the contour stack of the mesh (slice heights and the check)")
    p.add_argument("--labels", help="labels of INPUT to use (as for `slicefem reconstruct`)")
    add_select_args(p)
    p.add_argument("--min-dihedral", type=float, default=12.0, metavar="D",
                   help="dihedral angle to aim at, degrees (default 12)")
    p.add_argument("--tolerance", type=float, metavar="T",
                   help="allow the contours to move by up to T: resampled towards the slice "
                   "spacing first (needs --contours)")
    p.add_argument("--size", metavar="SPEC", help="size field (see below)")
    p.add_argument("--mesher", choices=("auto", "gmsh", "hxt", "tetgen"), default="auto",
                   help="volume mesher between the kept facets (default auto)")
    p.add_argument("--smooth", type=int, default=4, metavar="N",
                   help="smoothing sweeps (default 4, 0: none)")
    p.add_argument("--growth", type=float, default=0.5, metavar="G",
                   help="edge splits may add at most this fraction of the tets (default 0.5, "
                   "0: no splits)")
    p.add_argument("--report", metavar="R.json", help="write the full report as JSON")
    p.add_argument("--histogram", metavar="PNG", help="write quality histograms before/after")
    p.add_argument("--no-patches", action="store_true", help="do not write boundary patches")


def run(args: argparse.Namespace) -> int:
    from slicefem._atomic import atomic_path
    from slicefem.cli.reconstruct import check_tolerance
    from slicefem.io.mesh import read_mesh, write_mesh
    from slicefem.meshing.improve import improve
    from slicefem.meshing.patches import boundary_patches
    from slicefem.meshing.quality import write_quality_histogram

    mesh = read_mesh(Path(args.mesh))
    stack = None
    if args.contours:
        from slicefem.cli.reconstruct import selected
        from slicefem.io import read_contours

        stack = selected(read_contours(args.contours, labels=args.labels), args)
    if args.tolerance is not None and stack is None:
        raise InputError("--tolerance needs --contours")
    check_tolerance(args.tolerance)
    bar = _progress()
    try:
        out, rep = improve(mesh, stack, min_dihedral=args.min_dihedral, tolerance=args.tolerance,
                           size=args.size, max_steps=args.smooth, growth=args.growth, mesher=args.mesher,
                           progress=bar)
    finally:
        bar.close()
    patches = None if args.no_patches else boundary_patches(out)
    write_mesh(out, args.output, patches=patches)
    if args.report:
        with atomic_path(args.report) as tmp:
            tmp.write_text(json.dumps(_jsonable(rep.to_dict()), indent=1))
    if args.histogram:
        write_quality_histogram({"input": mesh, "improved": out}, args.histogram,
                                title=f"{Path(args.mesh).name} → {Path(args.output).name}")
    print(f"{args.mesh} -> {args.output}: {mesh.n_tets} -> {out.n_tets} tets"  # noqa: T201
          + (f", checked against {args.contours}" if stack is not None else ""))
    print(rep.summary())  # noqa: T201
    if not rep.targets.get("reached"):
        print(f"note: target (min dihedral >= {args.min_dihedral:g}, 1st percentile >= "  # noqa: T201
              "25) not reached; see 'kept geometry allows' above")
    failed = rep.verification is not None and not rep.verification["passed"]
    return 1 if failed or (rep.geometry and not rep.geometry.get("kept", True)) else 0


class _progress:
    """A tqdm bar over the named steps on stderr (silent when not a terminal)."""

    def __init__(self) -> None:
        from tqdm import tqdm

        self._bar = tqdm(total=None, desc="improve", unit="step", file=sys.stderr,
                         disable=not sys.stderr.isatty(), leave=False)

    def __call__(self, name: str) -> None:
        self._bar.set_postfix_str(name)
        self._bar.update(1)

    def close(self) -> None:
        self._bar.close()


def _jsonable(x):  # noqa: ANN001, ANN202
    import math

    import numpy as np

    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else str(v)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x
