"""``slicefem phantom``: write a synthetic input (contour JSON or a volume)."""

from __future__ import annotations

import argparse
from pathlib import Path

from slicefem._errors import InputError

HELP = "write a phantom (tooth or analytic solid) as contour JSON or a label/CT volume"
EPILOG = """examples:
  slicefem phantom tooth -o tooth.json                       # ~30 slices, ~8k points
  slicefem phantom tooth -o tooth_40k.json --points 480      # ~40k points
  slicefem phantom torus_standing -o torus.json --spacing 0.25 --size 2
  slicefem phantom tooth -o tooth_labels.nii.gz --spacing 0.2   # label volume
  slicefem phantom tooth -o tooth_ct.nrrd --volume ct --spacing 0.3
  slicefem phantom tooth --support -o tooth_pdl_bone.json    # + pdl and bone labels

names: tooth, cylinder, cone, sphere, hollow_cylinder, y_branch, torus_lying,
torus_standing. Volume outputs: .nii .nii.gz .nrrd .mha .mhd .vti .npy (--spacing is then
the voxel size, default 0.25 x size).
"""


def add_args(p: argparse.ArgumentParser) -> None:
    from slicefem.phantoms import NAMES

    p.add_argument("name", choices=NAMES, metavar="NAME", help=f"one of {', '.join(NAMES)}")
    p.add_argument("-o", "--output", required=True, help="output .json or volume file")
    p.add_argument("--spacing", type=float, help="slice spacing (JSON) or voxel size (volume)")
    p.add_argument("--points", type=int, help="points per contour (JSON)")
    p.add_argument("--size", type=float, default=1.0, help="scale of every length (default 1)")
    p.add_argument("--volume", choices=("labels", "ct"), help="volume kind for volume outputs "
                   "(default labels)")
    p.add_argument("--support", action="store_true",
                   help="tooth only: add a 0.2 mm PDL layer and an alveolar bone block")
    p.add_argument("--noise", type=float, default=20.0, help="CT noise standard deviation")
    p.add_argument("--seed", type=int, default=0, help="CT noise seed")


def run(args: argparse.Namespace) -> int:
    from slicefem import phantoms
    from slicefem.io.contours import VOLUME_SUFFIXES, _suffix, write_contours

    out = Path(args.output)
    suf = _suffix(out)
    if suf not in (".json", *VOLUME_SUFFIXES):
        raise InputError(f"{out}: unknown output suffix {suf!r}; use .json or one of "
                         f"{', '.join(VOLUME_SUFFIXES)}")
    if args.size is not None and not args.size > 0:
        raise InputError(f"--size must be positive; got {args.size}")
    if args.spacing is not None and not args.spacing > 0:
        raise InputError(f"--spacing must be positive; got {args.spacing}")
    if args.points is not None and args.points < 3:
        raise InputError(f"--points must be at least 3; got {args.points}")
    if args.support and args.name != "tooth":
        raise InputError("--support applies to the tooth phantom only")
    ph = phantoms.get(args.name, size=args.size, **({"support": True} if args.support else {}))
    if suf == ".json":
        if args.volume:
            raise InputError("--volume applies to volume outputs, not .json")
        try:
            stack = ph.stack(args.spacing, args.points)
        except ValueError as err:
            raise InputError(str(err)) from None
        write_contours(stack, out)
        z = stack.z
        print(f"{out}: phantom '{args.name}' (size {args.size:g}), {stack.n_slices} slices "  # noqa: T201
              f"z {z[0]:.6g} .. {z[-1]:.6g}, {stack.n_contours} contours, "
              f"{stack.n_points} points, labels {', '.join(stack.labels)}")
        return 0
    from slicefem.io.volumes import write_volume

    if args.points is not None:
        raise InputError("--points applies to .json outputs")
    h = args.spacing if args.spacing is not None else 0.25 * args.size
    if args.volume == "ct":
        vol = ph.ct_volume(h, noise=args.noise, seed=args.seed)
        write_volume(vol, out, labels={n: i + 1 for i, n in enumerate(ph.labels)})
    else:
        vol = ph.label_volume(h)
        write_volume(vol, out, labels={n: i + 1 for i, n in enumerate(ph.labels)}, integer=True)
    print(f"{out}: phantom '{args.name}' (size {args.size:g}) as a "  # noqa: T201
          f"{'CT' if args.volume == 'ct' else 'label'} volume {vol.shape}, voxel {h:g}, "
          f"labels {', '.join(f'{n}={i + 1}' for i, n in enumerate(ph.labels))}")
    return 0
