"""Hash the reconstruction's output on a fixed corpus, to check that a speed change is
exact: every case in :data:`slicefem.cases.CASES`, the phantoms, the tooth at 96 and 241
points per contour and 160 random nested stacks (seeds 0-19 × scaled/rotated/shifted ×
2/3 labels). Prints one digest per input and a digest of them all.

    PYTHONPATH=src python benchmarks/hash_meshes.py [OUT.json] [--workers N]

``--workers 2`` forces the parallel path (``reconstruct(workers=2)``) on every input.
"""

from __future__ import annotations

import hashlib
import json
import sys

import numpy as np

from slicefem import phantoms
from slicefem.cases import CASES, nested_random_stack
from slicefem.meshing.reconstruct import reconstruct


def _digest(mesh) -> str:  # noqa: ANN001
    h = hashlib.sha256()
    arrays = [("points", mesh.points), ("tets", mesh.tets), ("region", mesh.region)]
    arrays += [(f"cell:{k}", v) for k, v in sorted(mesh.cell_data.items())]
    arrays += [(f"point:{k}", v) for k, v in sorted(mesh.point_data.items())]
    for name, a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def corpus():  # noqa: ANN201
    for name, case in CASES.items():
        yield f"case:{name}", case.stack
    for name in phantoms.NAMES:
        yield f"phantom:{name}", phantoms.get(name).stack
    for ppc in (96, 241):
        yield f"tooth:{ppc}", lambda ppc=ppc: phantoms.get("tooth").stack(points_per_contour=ppc)
    for labels in (2, 3):
        for inner in ("scaled", "rotated", "shifted"):
            for seed in range(20):
                yield (f"random:{seed},{inner},{labels}",
                       lambda s=seed, i=inner, lab=labels: nested_random_stack(s, i, lab))


def main(argv: list[str]) -> int:
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("out", nargs="?")
    ap.add_argument("--workers", type=int, default=0)
    args = ap.parse_args(argv)
    out = {}
    for key, build in corpus():
        try:
            out[key] = _digest(reconstruct(build(), verify=False, workers=args.workers).mesh)
        except Exception as e:  # noqa: BLE001 - a failure is part of the output
            out[key] = f"{type(e).__name__}: {e}"[:120]
        print(key, out[key], flush=True)
    total = hashlib.sha256(json.dumps(out, sort_keys=True).encode()).hexdigest()[:16]
    print(f"{len(out)} inputs, all: {total}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=0, sort_keys=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
