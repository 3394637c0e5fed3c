"""``slicefem simulate SCENE.toml [-o RESULT.vtu]``: run a linear-elastic scene."""

from __future__ import annotations

import argparse
import json
import sys

HELP = "run a linear-elastic scene (TOML): supports, loads, materials per label; units mm, N, MPa"
EPILOG = """examples:
  slicefem simulate examples/scenes/thick_cylinder.toml -o cylinder.vtu
  slicefem simulate molar_bite.toml --solver amg --json summary.json

The result .vtu has point data 'displacement' (mm), 'von_mises' and 'stress' (MPa, L2
projection) and cell data 'region', 'von_mises', 'stress', 'principal_stress', 'strain'.
"""


def add_args(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``simulate``."""
    parser.add_argument("scene", help="scene file (.toml)")
    parser.add_argument("-o", "--output", help="result file (.vtu); overrides [output] file")
    parser.add_argument("--element", choices=["P1", "P2"], help="override the scene's element")
    parser.add_argument("--solver", choices=["auto", "cholmod", "amg", "p2mg", "direct"],
                        help="override the scene's solver")
    parser.add_argument("--quadratic", action="store_true",
                        help="write tetra10 cells (P2) instead of the linear mesh")
    parser.add_argument("--json", metavar="FILE", help="also write a JSON summary")


def run(args: argparse.Namespace) -> int:
    """Run ``simulate``; 0 on success."""
    from slicefem._atomic import atomic_path
    from slicefem.simulation.scene import load_scene, run_scene

    scene, base = load_scene(args.scene)
    if args.element:
        scene["element"] = args.element
    if args.solver:
        scene["solver"] = args.solver
    if args.quadratic:
        scene.setdefault("output", {})["quadratic"] = True
    out = args.output
    if out is None and "file" in scene.get("output", {}):
        out = str(base / scene["output"]["file"])
    show = sys.stderr.isatty()
    if show:
        print(f"simulating {args.scene} ...", file=sys.stderr)  # noqa: T201
    result = run_scene(scene, output=out, base=base)
    print(result.summary())  # noqa: T201
    if out:
        print(f"wrote {out}")  # noqa: T201
    if args.json:
        info = result.info
        summary = {
            "units": result.units, "element": result.element, "n_tets": result.mesh.n_tets,
            "n_dofs": info.n_dofs, "solver": info.method, "iterations": info.iterations,
            "residual": info.residual, "max_displacement_mm":
                float(abs(result.displacement).max()),
            "max_von_mises_MPa": float(result.von_mises.max()),
            "strain_energy_Nmm": result.strain_energy,
            "applied_load_N": result.applied_load.tolist(),
            "reactions_N": {k: v.tolist() for k, v in result.support_reactions.items()},
            "timings_s": result.timings,
        }
        with atomic_path(args.json) as tmp:
            tmp.write_text(json.dumps(summary, indent=2))
    return 0
