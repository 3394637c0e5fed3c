"""Compile the numba kernels once, at set-up time (``python -m slicefem._warmup``).

The reconstruction, its verification and the quality measures use numba kernels cached
on disk (``cache=True``). Compiling them all takes 15–40 s, which the first
``slicefem demo`` on a fresh checkout would otherwise pay inside its first stage. This
runs the same code paths on a small three-label stack (the 12-point tooth), so the
kernels are compiled with the argument types the real runs use. When the cache is
already current it takes a few seconds.
"""

from __future__ import annotations

import time


def main() -> int:
    t0 = time.perf_counter()
    from slicefem.cases import CASES
    from slicefem.meshing.quality import quality_summary
    from slicefem.meshing.reconstruct import reconstruct

    for name in ("tooth_coarse", "y_split"):
        stack = CASES[name].stack()
        rec = reconstruct(stack)  # verifies, so verify's kernels compile too
        quality_summary(rec.mesh)
    print(f"slicefem: numba kernels ready ({time.perf_counter() - t0:.1f} s)")  # noqa: T201
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
