"""``slicefem reconstruct``: contour stack → verified, slice-exact tetrahedral mesh."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from slicefem._atomic import atomic_path
from slicefem._errors import InputError, VerificationError

HELP = "reconstruct a slice-exact, manifold, region-tagged tet mesh from planar contours"
EPILOG = """examples:
  slicefem reconstruct tooth.json -o tooth.vtu
  slicefem reconstruct tooth.json -o tooth.msh --labels enamel,dentin --report tooth.json.report
  slicefem reconstruct seg.nii.gz -o seg.vtu --labels dentin=2,pulp=3
  slicefem reconstruct plan.dcm -o organ.inp --labels Liver --tolerance 0.05
  slicefem reconstruct tooth.json -o crown.vtu --voids pulp --z-range 4,9
  slicefem reconstruct branch.json -o branch.vtu --smooth
  slicefem reconstruct tooth.json -o part.vtu --merge enamel=crown,dentin=crown --box=-2,-2,3,2,2,8

The mesh carries cell data `region` (1-based label ids, names in the field data and the
report), `slab` and `layer`. The mesh is verified (P1-P12, see `slicefem check --help`)
before it is written; a failing property writes no mesh and exits 1.
--tolerance T resamples every contour first, its vertices spaced towards the slice
spacing (the best element shapes) with every contour within T of the input and sharp
corners kept; exactness then refers to the resampled contours, and the report gives the
measured deviation from the input (symmetric Hausdorff distance, per label).
exit status: 0 written, 1 verification failed, 2 bad input.
"""


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", metavar="INPUT",
                   help="contour stack (.json, DICOM RTSTRUCT .dcm, label volume .nii/.nrrd/...)")
    p.add_argument("-o", "--output", metavar="MESH", required=True,
                   help="output mesh (.vtu .msh .inp .mesh .xdmf .vtk; .stl/.ply = surface)")
    p.add_argument("--labels", help="labels to keep, in region-id order (a,b) or, for label "
                   "volumes, name=value pairs")
    add_select_args(p)
    p.add_argument("--tolerance", type=float, metavar="T",
                   help="resample the contours towards the slice spacing, each within distance T "
                   "of the input (fewer points, better shapes; the deviation is reported)")
    p.add_argument("--size", type=float, metavar="H",
                   help="interior point spacing (default max(slice spacing, contour spacing))")
    p.add_argument("--smooth", action="store_true",
                   help="move the mid-slab cut vertices along their cross edges towards the "
                   "interpolated surface (softer crotches and hole ends; slices untouched)")
    p.add_argument("--report", metavar="R.json", help="write the JSON report here")
    p.add_argument("--raw", action="store_true",
                   help="write the reconstruction as is (no quality post-processing; the "
                   "only mode for now)")
    p.add_argument("--no-verify", action="store_true", help="skip the verification")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_select_args(p: argparse.ArgumentParser) -> None:
    """``--merge``, ``--voids``, ``--z-range``, ``--box``: the part of the stack a scene needs
    (:func:`slicefem.meshing.select.select`, applied after ``--labels``)."""
    p.add_argument("--merge", metavar="OLD=NEW,...",
                   help="rename labels; labels renamed to one name become one material")
    p.add_argument("--voids", metavar="LABEL,...",
                   help="labels whose regions become empty cavities (e.g. pulp)")
    p.add_argument("--z-range", metavar="ZMIN,ZMAX", help="keep the slices with ZMIN <= z <= ZMAX")
    p.add_argument("--box", metavar="X0,Y0,Z0,X1,Y1,Z1",
                   help="keep what lies in this box, closed with caps at its sides")


def selected(stack, args: argparse.Namespace):  # noqa: ANN001, ANN201
    """``stack`` reduced by the :func:`add_select_args` flags (itself when none is given)."""
    from slicefem.meshing.select import parse_box, parse_merge, parse_z_range, select

    merge = parse_merge(args.merge) if getattr(args, "merge", None) else None
    voids = [v.strip() for v in args.voids.split(",")] if getattr(args, "voids", None) else None
    z_range = parse_z_range(args.z_range) if getattr(args, "z_range", None) else None
    box = parse_box(args.box) if getattr(args, "box", None) else None
    if merge is None and voids is None and z_range is None and box is None:
        return stack
    return select(stack, merge=merge, voids=voids, z_range=z_range, box=box)


def run(args: argparse.Namespace) -> int:
    from slicefem.io import read_contours, write_mesh
    from slicefem.meshing.reconstruct import reconstruct

    check_tolerance(args.tolerance)
    if args.size is not None and not args.size > 0:
        raise InputError(f"--size must be positive; got {args.size}")
    stack = selected(read_contours(args.input, labels=args.labels), args)
    out = Path(args.output)
    progress = not args.no_progress and sys.stderr.isatty()
    failed: VerificationError | None = None
    try:
        rec = reconstruct(stack, tolerance=args.tolerance, size=args.size, progress=progress,
                          verify=not args.no_verify, smooth=args.smooth)
        report, verification, mesh = rec.report, rec.verification, rec.mesh
    except VerificationError as err:
        failed = err
        report, verification, mesh = {}, err.report, None
    doc = {"input": str(args.input), "output": None if mesh is None else str(out),
           "labels": {lab: i + 1 for i, lab in enumerate(stack.labels)}, **report}
    if verification is not None and hasattr(verification, "to_dict"):
        doc["verification"] = verification.to_dict()
    if args.report:
        with atomic_path(args.report) as tmp:
            tmp.write_text(json.dumps(doc, indent=1, default=_jsonable))
    if failed is not None:
        print(f"slicefem reconstruct: verification failed, no mesh written: {failed}",  # noqa: T201
              file=sys.stderr)
        if verification is not None and hasattr(verification, "summary"):
            print(verification.summary())  # noqa: T201
        return 1
    write_mesh(mesh, out)
    t = report.get("times", {})
    lines = [
        f"reconstructed {stack.n_slices} slices, {stack.n_contours} contours, "
        f"{stack.n_points} contour points -> {out}",
        f"  mesh      {mesh.n_points} points, {mesh.n_tets} tets",
        "  regions   " + ", ".join(f"{lab} (id {i + 1}): {report['volumes'].get(lab, 0.0):.6g} "
                                   f"{stack.units}^3" for i, lab in enumerate(stack.labels)),
        "  time      " + ", ".join(f"{k} {v:.2f} s" for k, v in t.items()),
    ]
    if "tolerance" in report:
        lines.append("  " + tolerance_line(report["tolerance"]))
    if verification is not None and hasattr(verification, "summary"):
        lines.append(verification.summary())
    elif args.no_verify:
        lines.append("  verification skipped (--no-verify)")
    print("\n".join(lines))  # noqa: T201
    return 0


def check_tolerance(tolerance: float | None) -> None:
    """``--tolerance`` must be a positive finite distance (when given)."""
    if tolerance is not None and not (math.isfinite(tolerance) and tolerance > 0):
        raise InputError(f"--tolerance must be a positive finite distance; got {tolerance}")


def tolerance_line(res: dict) -> str:
    """One line on a resampling: tolerance, measured deviation (per label), points."""
    per = ", ".join(f"{lab} {d:.3g}" for lab, d in res["deviation_per_label"].items())
    return (f"tolerance {res['tolerance']:g}: contours resampled, {res['input_points']} -> "
            f"{res['resampled_points']} points, deviation from the input {res['deviation']:.3g} "
            f"({per}); exactness refers to the resampled contours")


def _jsonable(x):  # noqa: ANN001, ANN202
    import numpy as np

    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)
