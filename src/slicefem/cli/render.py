"""``slicefem render``: pictures of a mesh/result with a field, a CT volume, or both."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from slicefem._errors import InputError

HELP = "render a mesh or result (coloured by a field) and/or CT volumes to PNG, HTML, glTF, VRML"
EPILOG = """examples:
  slicefem render tooth.vtu --field von_mises -o stress.png
  slicefem render --volume /usr/share/doc/invesalius-examples/examples/Cranium.inv3 \\
      --preset bone --clip 122,122,80,0,1,0 -o skull.png
  slicefem render tooth.vtu --volume ct.nii.gz --preset teeth --shift -100 --mode dvrt -o t.png
  slicefem render --volume ct.nrrd --mode mip --turntable 12 --html spin.html -o mip.png

--clip takes ox,oy,oz,nx,ny,nz (a point and the normal of the kept side); repeat it.
--tf reads a transfer function JSON (see slicefem.rendering.transfer) instead of --preset.
"""


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", nargs="?", help="mesh or result file (.vtu, .msh, ...); optional "
                   "when --volume is given")
    p.add_argument("--volume", action="append", default=[], metavar="CT",
                   help="CT/CBCT volume (.inv3, .nii[.gz], .nrrd, DICOM folder); repeatable")
    p.add_argument("--field", help="point/cell data to colour the mesh by (e.g. von_mises)")
    p.add_argument("--mode", default=None,
                   choices=("dvr", "dvrt", "mip", "minip", "surface"),
                   help="dvr (VTK ray casting), dvrt (our 3D-texture renderer), mip, minip, "
                   "surface (mesh only); default dvr with a volume, else surface")
    p.add_argument("--preset", default="bone", help="bone, teeth or dental-cbct")
    p.add_argument("--tf", help="transfer function JSON (overrides --preset)")
    p.add_argument("--shift", type=float, default=0.0, help="move the transfer function (HU)")
    p.add_argument("--clip", action="append", default=[], metavar="ox,oy,oz,nx,ny,nz")
    p.add_argument("--size", default="512x512", help="WIDTHxHEIGHT (default 512x512)")
    p.add_argument("--azimuth", type=float, default=30.0)
    p.add_argument("--elevation", type=float, default=20.0)
    p.add_argument("--mapper", default="auto", choices=("auto", "fixed_point", "gpu"))
    p.add_argument("--no-shade", action="store_true", help="no lighting of the volume")
    p.add_argument("--turntable", type=int, default=0, metavar="N",
                   help="also write N frames OUT_000.png ... around the scene")
    p.add_argument("--html", help="also write an offline HTML turntable viewer")
    p.add_argument("--gltf", help="also export the geometry as glTF")
    p.add_argument("--vrml", help="also export the geometry as VRML (.wrl)")
    p.add_argument("-o", "--output", required=True, help="output PNG")


def _clip(text: str):
    from slicefem.rendering.reference import ClipPlane
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError as err:
        raise InputError(f"--clip {text!r}: expected six numbers ox,oy,oz,nx,ny,nz") from err
    if len(v) != 6 or not any(v[3:]):
        raise InputError(f"--clip {text!r}: expected ox,oy,oz,nx,ny,nz with a non-zero normal")
    return ClipPlane(tuple(v[:3]), tuple(v[3:]))


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError as err:
        raise InputError(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 512x512") from err
    if w < 8 or h < 8 or w > 8192 or h > 8192:
        raise InputError(f"--size {text!r}: width and height must be in 8..8192")
    return h, w


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from slicefem.io.ct import read_ct
    from slicefem.rendering.api import render_scene
    from slicefem.rendering.transfer import PRESETS, load_transfer_function

    t0 = time.perf_counter()
    if not args.input and not args.volume:
        raise InputError("give a mesh/result file and/or --volume CT")
    mesh = None
    if args.input:
        from slicefem.io import read_mesh
        mesh = read_mesh(args.input)
        if args.field and args.field not in mesh.point_data and args.field not in mesh.cell_data:
            raise InputError(f"{args.input}: no field {args.field!r}; it has "
                             f"{sorted(set(mesh.point_data) | set(mesh.cell_data))}")
    vols = [read_ct(v) for v in args.volume]
    if args.tf:
        tf = load_transfer_function(args.tf)
    else:
        if args.preset not in PRESETS:
            raise InputError(f"--preset {args.preset!r}: choose one of {', '.join(PRESETS)}")
        tf = args.preset
    mode = args.mode or ("dvr" if vols else "surface")
    if mode != "surface" and not vols:
        raise InputError(f"--mode {mode} needs --volume")
    clips = [_clip(c) for c in args.clip]
    size = _size(args.size)
    kw = dict(field=args.field, volumes=vols, tf=tf, mode=mode, clip=clips, shift=args.shift,
              shade=not args.no_shade, size=size, mapper=args.mapper)
    img = render_scene(mesh, azimuth=args.azimuth, elevation=args.elevation, out=args.output,
                       **kw)
    written = [args.output]
    if args.turntable or args.html or args.gltf or args.vrml:
        from slicefem.rendering.api import scene_for
        scene = scene_for(mesh, azimuth=args.azimuth, elevation=args.elevation, **kw)
        if args.turntable:
            out = Path(args.output)
            frames = scene.turntable(args.turntable)
            from slicefem.rendering.scene import save_png
            for k, fr in enumerate(tqdm(frames, desc="turntable", disable=not sys.stderr.isatty())):
                written.append(str(save_png(fr, out.with_name(f"{out.stem}_{k:03d}.png"))))
        if args.html:
            written.append(str(scene.export_html(args.html)))
        if args.gltf:
            written.append(str(scene.export_gltf(args.gltf)))
        if args.vrml:
            written.append(str(scene.export_vrml(args.vrml)))
        scene.close()
    print(f"slicefem render: {mode}, {size[1]}x{size[0]} px, "  # noqa: T201
          f"{time.perf_counter() - t0:.1f} s")
    if mesh is not None:
        print(f"  mesh   {args.input}: {mesh.n_points} points, {mesh.n_tets} tets"  # noqa: T201
              + (f", field {args.field}" if args.field else ""))
    for v, m in zip(vols, img.info.get("mappers", []), strict=False):
        print(f"  volume {v.meta.get('source', v.name)}: {v.shape} -> {m['mapper']} "  # noqa: T201
              f"({m['reason']})")
    for c in clips:
        print(f"  clip   origin {c.origin}, normal {c.normal}")  # noqa: T201
    for w in written:
        print(f"  wrote  {w}")  # noqa: T201
    return 0
