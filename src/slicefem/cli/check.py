"""``slicefem check``: verify any tet mesh (P1–P12), against its contours when given."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HELP = "verify a tet mesh: validity, manifoldness, topology and, with --contours, exact slices"
EPILOG = """examples:
  slicefem check tooth.vtu --contours tooth.json
  slicefem check tooth.vtu --contours tooth.json --expect-components 1 --expect-genus 0
  slicefem check other_tool.msh --contours seg.nii.gz --labels dentin=2 --rtol 1e-3
  slicefem check tooth.vtu --json > report.json

exit status: 0 every property passed, 1 a property failed, 2 bad input.
Properties: P1 valid tets, P2 conformity, P3 exact sections, P4 boundary on the contours
(no terraces), P5 edge-manifold, P6 vertex-manifold, P7 closed and outward, P8 topology,
P9 separation, P10 volume sanity, P11 no tet straddles a slice, P12 materials do not overlap.
Without --contours, P3, P4 and P10-P12 are not checked.
"""


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("mesh", metavar="MESH", help="tet mesh (.vtu .msh .inp .mesh .xdmf .vtk ...)")
    p.add_argument("--contours", metavar="INPUT",
                   help="the contour stack the mesh represents (.json, RTSTRUCT, label volume)")
    p.add_argument("--labels", help="labels of INPUT to use (as for `slicefem reconstruct`)")
    p.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    p.add_argument("--expect-genus", type=int, metavar="G", help="expected total genus")
    p.add_argument("--expect-components", type=int, metavar="C",
                   help="expected number of solid components")
    p.add_argument("--atol", type=float,
                   help="distance of a section boundary to the contours (default 1e-9 x size)")
    p.add_argument("--plane-atol", type=float,
                   help="distance of a point to a slice plane (default 1e-9 x size; raise it "
                        "for files with rounded coordinates)")
    p.add_argument("--rtol", type=float, default=1e-9,
                   help="relative tolerance of section areas (default 1e-9)")
    p.add_argument("--allow-terraces", action="store_true",
                   help="report terraces without failing P4")


def run(args: argparse.Namespace) -> int:
    from slicefem.io import read_mesh
    from slicefem.meshing.verify import _jsonable, verify

    mesh = read_mesh(Path(args.mesh))
    stack = None
    if args.contours:
        from slicefem.io import read_contours

        stack = read_contours(args.contours, labels=args.labels)
    rep = verify(mesh, stack, expected_components=args.expect_components,
                 expected_genus=args.expect_genus, atol=args.atol,
                 plane_atol=args.plane_atol, rtol=args.rtol,
                 allow_terraces=args.allow_terraces)
    quality = None
    try:
        from slicefem.meshing.quality import quality_summary
    except ImportError:
        quality_summary = None
    if quality_summary is not None and mesh.n_tets:
        quality = quality_summary(mesh)
    if args.json:
        out = rep.to_dict()
        out["mesh"] = str(args.mesh)
        out["contours"] = args.contours
        if quality is not None:
            out["quality"] = quality
        json.dump(_jsonable(out), sys.stdout, indent=1, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(f"{args.mesh}" + (f" against {args.contours}" if args.contours else  # noqa: T201
                                " (no contours: P3, P4, P10-P12 not checked)"))
        print(rep.summary())  # noqa: T201
        if quality is not None:
            print(_quality_lines(quality))  # noqa: T201
    return 0 if rep.passed else 1


def _quality_lines(q: dict) -> str:
    lines = ["quality (min / median / max):"]
    for key in ("min_dihedral", "max_dihedral", "radius_ratio", "edge_ratio", "scaled_jacobian"):
        if key in q:
            d = q[key]
            lines.append(f"  {key:<16} {d['min']:.4g} / {d['median']:.4g} / {d['max']:.4g}")
    return "\n".join(lines)
