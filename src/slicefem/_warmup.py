"""Compile the numba kernels once, at set-up time (``python -m slicefem._warmup``).

The reconstruction, its verification, the quality measures and the improvement's
smoothing and flips use numba kernels cached on disk (``cache=True``). Compiling them all takes 15–40 s, which the first
``slicefem demo`` on a fresh checkout would otherwise pay inside its first stage. This
runs the same code paths on a small three-label stack (the 12-point tooth), so the
kernels are compiled with the argument types the real runs use. When the cache is
already current it takes a few seconds.
"""

from __future__ import annotations

import time


def main() -> int:
    t0 = time.perf_counter()
    import importlib

    from slicefem.cases import CASES
    from slicefem.meshing._optimise import optimise
    from slicefem.meshing.quality import quality_summary
    from slicefem.meshing.reconstruct import reconstruct

    improve = importlib.import_module("slicefem.meshing.improve")  # the module, not the function

    for name in ("tooth_coarse", "y_split"):
        stack = CASES[name].stack()
        rec = reconstruct(stack)  # verifies, so verify's kernels compile too
        quality_summary(rec.mesh)
    # improve's smoothing and flip kernels (one round on the last raw mesh; no mesher)
    planes = improve.slice_planes(rec.mesh, stack)
    fixed, planar = improve._movable(rec.mesh, rec.mesh, planes)
    optimise(rec.mesh, improve.constraint_faces(rec.mesh, planes)[0], fixed, planar=planar, rounds=1)
    print(f"slicefem: numba kernels ready ({time.perf_counter() - t0:.1f} s)")  # noqa: T201
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
