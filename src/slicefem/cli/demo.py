"""``slicefem demo``: the whole pipeline on the built-in tooth phantom.

phantom contours → reconstruction (verified) → FE-ready mesh (geometry kept, verified) →
solver formats → 200 N bite simulation (P2) → pictures (stress on the tooth; the tooth
inside its CT-like phantom volume) → one JSON report.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from slicefem._atomic import atomic_path

HELP = "run the whole pipeline on the built-in tooth phantom (the main job)"
EPILOG = """examples:
  slicefem demo                          # writes into ./slicefem-demo/
  slicefem demo --out /tmp/tooth --points 96
  slicefem demo --quick                  # coarser phantom, P1, small pictures

outputs (in --out):
  tooth.json            the phantom's contour stack (enamel, dentin, pulp)
  tooth_raw.vtu         the reconstruction (slice-exact, manifold, 3 materials)
  tooth.vtu/.msh/.inp   the FE-ready mesh with region ids and named boundary patches
  bite.vtu              displacement, stress and von Mises under a 200 N occlusal load
  tooth_stress.png      the tooth coloured by von Mises, clipped open
  tooth_in_ct.png       the tooth inside its CT-like phantom volume (volume rendering)
  report.json           verification, quality, solver and timing figures
"""


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="slicefem-demo", help="output folder (default: %(default)s)")
    p.add_argument("--points", type=int, default=40,
                   help="points per contour of the phantom (default: %(default)s)")
    p.add_argument("--spacing", type=float, default=1.0,
                   help="slice spacing in mm (default: %(default)s)")
    p.add_argument("--quick", action="store_true",
                   help="coarser phantom, P1 elements and small pictures (a smoke run)")
    p.add_argument("--no-render", action="store_true", help="skip the pictures")


def _molar_scene() -> dict[str, Any]:
    import tomllib

    text = resources.files("slicefem").joinpath("data/molar_bite.toml").read_text()
    return tomllib.loads(text)


class _Stages:
    """A progress bar over the demo's stages, with per-stage wall times."""

    def __init__(self, names: list[str]) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=len(names), desc="demo", unit="stage", file=sys.stderr,
                        disable=None, bar_format="{desc}: {n}/{total} {bar} {elapsed}")
        self.times: dict[str, float] = {}
        self._t = time.perf_counter()

    def start(self, name: str) -> None:
        self.bar.set_description(f"demo: {name}")
        self._name, self._t = name, time.perf_counter()

    def done(self) -> None:
        self.times[self._name] = round(time.perf_counter() - self._t, 3)
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def run(args: argparse.Namespace) -> int:
    from slicefem import phantoms
    from slicefem.io import write_contours, write_mesh
    from slicefem.meshing.improve import improve
    from slicefem.meshing.patches import boundary_patches
    from slicefem.meshing.quality import quality_summary
    from slicefem.meshing.reconstruct import reconstruct

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = ["phantom", "reconstruct", "improve", "export", "simulate"]
    if not args.no_render:
        names.append("render")
    st = _Stages(names)
    report: dict[str, Any] = {"units": "mm, N, MPa"}

    st.start("phantom")
    tooth = phantoms.get("tooth")
    points = min(args.points, 24) if args.quick else args.points
    stack = tooth.stack(points_per_contour=points, slice_spacing=args.spacing)
    write_contours(stack, out / "tooth.json")
    report["input"] = {"slices": stack.n_slices, "contours": stack.n_contours,
                       "points": stack.n_points, "labels": list(stack.labels),
                       "analytic_volumes": tooth.volumes}
    st.done()

    st.start("reconstruct")
    rec = reconstruct(stack, progress=False)  # raises VerificationError on a failed property
    raw = rec.mesh
    write_mesh(raw, out / "tooth_raw.vtu")
    report["reconstruction"] = {
        "points": raw.n_points, "tets": raw.n_tets,
        "volumes": raw.region_volumes(),
        "verification": rec.verification.to_dict() if rec.verification else None,
        "times": rec.report.get("times"),
        "quality": quality_summary(raw),
    }
    st.done()

    st.start("improve")
    mesh, imp = improve(raw, stack)
    report["improved"] = {"points": mesh.n_points, "tets": mesh.n_tets,
                          "quality": quality_summary(mesh), "report": _jsonable(imp)}
    st.done()

    st.start("export")
    patches = boundary_patches(mesh)
    for ext in (".vtu", ".msh", ".inp"):
        write_mesh(mesh, out / f"tooth{ext}", patches=patches)
    report["patches"] = {k: int(len(v)) for k, v in patches.items()}
    st.done()

    st.start("simulate")
    from slicefem.simulation import run_scene

    scene = _molar_scene()
    scene["mesh"] = {"file": "tooth.vtu"}
    scene["output"] = {"file": "bite.vtu"}
    if args.quick:
        scene["element"] = "P1"
    res = run_scene(scene, base=out)
    report["simulation"] = {
        "element": scene.get("element", "P2"), "dofs": int(res.space.n_dofs),
        "max_displacement_mm": float(np.linalg.norm(res.displacement, axis=1).max()),
        "max_von_mises_MPa": float(res.von_mises.max()),
        "strain_energy_Nmm": float(res.strain_energy),
        "support_reactions_N": {k: np.asarray(v).tolist()
                                for k, v in res.support_reactions.items()},
        "applied_load_N": res.applied_load.tolist(),
        "solver": _jsonable(res.info), "timings_s": res.timings,
    }
    st.done()

    if not args.no_render:
        st.start("render")
        from slicefem.rendering import ClipPlane, render_scene

        size = (320, 320) if args.quick else (640, 640)
        field_mesh = res.mesh.with_data(cell_data={"von_mises": res.von_mises})
        centre = mesh.points.mean(axis=0)
        clip = ClipPlane(origin=tuple(centre), normal=(0.0, -1.0, 0.0))
        clim = (0.0, float(np.percentile(res.von_mises, 99.5)))
        img1 = render_scene(field_mesh, field="von_mises", mode="surface", clip=clip,
                            size=size, cmap="turbo", clim=clim, out=out / "tooth_stress.png")
        spacing = 0.4 if args.quick else 0.25
        ct = tooth.ct_volume(spacing)
        img2 = render_scene(mesh, volumes=ct, tf="teeth", mode="dvr", clip=clip,
                            clip_mesh=True, mesh_opacity=0.5, size=size,
                            out=out / "tooth_in_ct.png")
        report["render"] = {"tooth_stress.png": _jsonable(img1.info),
                            "tooth_in_ct.png": _jsonable(img2.info)}
        st.done()
    st.close()
    report["stage_times_s"] = st.times
    with atomic_path(out / "report.json") as tmp:
        tmp.write_text(json.dumps(_jsonable(report), indent=2))
    _summary(out, report)
    return 0


def _jsonable(obj: Any) -> Any:
    """Plain JSON data from dataclasses, numpy scalars/arrays and nested containers."""
    import dataclasses

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        if hasattr(obj, "to_dict"):
            return _jsonable(obj.to_dict())
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist() if obj.size <= 64 else f"<array {obj.shape} {obj.dtype}>"
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float | int | str | bool) or obj is None:
        return obj
    return str(obj)


def _summary(out: Path, r: dict[str, Any]) -> None:
    inp, rec, imp, sim = r["input"], r["reconstruction"], r["improved"], r["simulation"]
    ver = rec["verification"] or {}
    qr, qi = rec["quality"], imp["quality"]

    def q(s: dict, key: str, stat: str) -> str:
        v = s.get(key, {}).get(stat)
        return "-" if v is None else f"{v:.3g}"

    lines = [
        f"slicefem demo → {out}/",
        f"  input        {inp['slices']} slices, {inp['contours']} contours, "
        f"{inp['points']} points, labels {', '.join(inp['labels'])}",
        f"  reconstruct  {rec['points']} points, {rec['tets']} tets; verification "
        f"{'PASSED' if ver.get('passed') else 'FAILED'}",
        "  volumes      " + ", ".join(f"{k} {v:.4g} mm³ (analytic {inp['analytic_volumes'][k]:.4g})"
                                      for k, v in rec["volumes"].items()),
        f"  improve      {imp['points']} points, {imp['tets']} tets; min dihedral "
        f"{q(qr, 'min_dihedral', 'min')}° → {q(qi, 'min_dihedral', 'min')}°, 1st pct "
        f"{q(qr, 'min_dihedral', 'p1')}° → {q(qi, 'min_dihedral', 'p1')}°",
        f"  simulate     {sim['element']}, {sim['dofs']} DOFs: max |u| "
        f"{sim['max_displacement_mm']:.4g} mm, max von Mises {sim['max_von_mises_MPa']:.4g} MPa",
        "  times (s)    " + ", ".join(f"{k} {v:.2f}" for k, v in r["stage_times_s"].items()),
        f"  files        {', '.join(sorted(p.name for p in out.iterdir() if p.is_file()))}",
    ]
    print("\n".join(lines))  # noqa: T201
