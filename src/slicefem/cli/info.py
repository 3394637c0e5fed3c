"""``slicefem info``: what a contour input holds, and whether it is valid."""

from __future__ import annotations

import argparse
import json
from collections import Counter
from typing import Any

import numpy as np

from slicefem.contours import ContourStack

HELP = "describe a contour input (slices, labels, nesting) and validate it"
EPILOG = """examples:
  slicefem info tooth.json
  slicefem info plan.dcm --labels PTV,Rectum        # RTSTRUCT, selected ROIs
  slicefem info seg.nii.gz --labels enamel=3,dentin=2,pulp=1 --axis 2
  slicefem info tooth.json --json > summary.json

exit status: 0 valid, 2 invalid or unreadable input (the message names the file, slice
(index and z), contour (index and label) and the offending coordinate).
"""


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", help="contour JSON, RTSTRUCT .dcm or a label volume")
    p.add_argument("--labels", help="labels to keep ('a,b'), or for label volumes "
                   "'name=value,...' nested outer to inner")
    p.add_argument("--axis", type=int, default=2, choices=(0, 1, 2),
                   help="slice axis of a label volume (default 2 = z)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def summarize(stack: ContourStack) -> dict[str, Any]:
    """The facts ``slicefem info`` reports, as plain data."""
    z = stack.z
    dz = np.diff(z)
    per_label: dict[str, dict[str, Any]] = {}
    for lab in stack.labels:
        per_label[lab] = {"contours": 0, "points": 0, "holes": 0, "slices": 0,
                          "max_components": 0, "inside": Counter()}
    max_depth = 0
    for s in stack.slices:
        seen = Counter()
        for c, lab in enumerate(s.labels):
            d = per_label[lab]
            d["contours"] += 1
            d["points"] += len(s.loops[c])
            if s.fill[c] == 0:
                d["holes"] += 1
            else:
                seen[lab] += 1
            par = int(s.parent[c])
            d["inside"][s.labels[par] if par >= 0 else "(none)"] += 1
        for lab, n in seen.items():
            per_label[lab]["slices"] += 1
            per_label[lab]["max_components"] = max(per_label[lab]["max_components"], n)
        if s.n_loops:
            max_depth = max(max_depth, int(s.depth.max()))
    areas = stack.areas()
    volume = {}
    if len(z) > 1:  # trapezoid rule over the slices: a rough guide, not the mesh volume
        for i, lab in enumerate(stack.labels):
            volume[lab] = float(np.sum(0.5 * (areas[1:, i] + areas[:-1, i]) * dz))
    problems = []
    if len(dz) and dz.max() > 1.01 * dz.min():
        problems.append(f"slice spacing is not uniform: {dz.min():.6g} to {dz.max():.6g}")
    for lab, d in per_label.items():
        if d["contours"] == 0:
            problems.append(f"label '{lab}' has no contour")
    if stack.n_slices == 1:
        problems.append("a single slice: nothing to reconstruct between slices")
    b = stack.bounds
    return {
        "source": stack.source,
        "units": stack.units,
        "slices": stack.n_slices,
        "z_range": [float(z[0]), float(z[-1])],
        "spacing": ({"min": float(dz.min()), "max": float(dz.max()),
                     "median": float(np.median(dz))} if len(dz) else None),
        "bounds": b.tolist(),
        "contours": stack.n_contours,
        "points": stack.n_points,
        "max_nesting_depth": max_depth,
        "labels": {lab: {**{k: v for k, v in d.items() if k != "inside"},
                         "inside": dict(d["inside"]),
                         "area_max": float(areas[:, i].max()),
                         **({"volume_trapezoid": volume[lab]} if lab in volume else {})}
                   for i, (lab, d) in enumerate(per_label.items())},
        "problems": problems,
        "valid": True,
    }


def _print(s: dict[str, Any]) -> None:
    out = [f"{s['source']}: valid contour stack ({s['units']})"]
    zr, sp = s["z_range"], s["spacing"]
    spacing = (f"spacing {sp['median']:.6g}" + ("" if sp["max"] <= 1.01 * sp["min"] else
               f" (from {sp['min']:.6g} to {sp['max']:.6g})")) if sp else "one slice"
    out.append(f"  slices    {s['slices']}, z {zr[0]:.6g} .. {zr[1]:.6g}, {spacing}")
    b = s["bounds"]
    out.append(f"  bounds    x {b[0]:.6g} .. {b[3]:.6g}, y {b[1]:.6g} .. {b[4]:.6g}")
    out.append(f"  contours  {s['contours']} with {s['points']} points; nesting depth up "
               f"to {s['max_nesting_depth']}")
    out.append(f"  {'label':14s} {'contours':>8s} {'points':>8s} {'holes':>6s} "
               f"{'slices':>6s} {'parts':>5s}  inside")
    for lab, d in s["labels"].items():
        inside = ", ".join(f"{k} {v}" for k, v in sorted(d["inside"].items()))
        out.append(f"  {lab:14s} {d['contours']:8d} {d['points']:8d} {d['holes']:6d} "
                   f"{d['slices']:6d} {d['max_components']:5d}  {inside}")
    out.append("  problems  " + ("; ".join(s["problems"]) if s["problems"] else "none"))
    print("\n".join(out))  # noqa: T201


def run(args: argparse.Namespace) -> int:
    from slicefem.io.contours import read_contours

    stack = read_contours(args.input, labels=args.labels, axis=args.axis)
    summary = summarize(stack)
    if args.json:
        print(json.dumps(summary, indent=1))  # noqa: T201
    else:
        _print(summary)
    return 0
