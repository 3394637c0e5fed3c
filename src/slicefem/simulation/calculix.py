"""A minimal CalculiX (``ccx``) export of a solved problem, and a runner that reads back the
displacements — for cross-checking against a peer solver on the same mesh.

The export writes the *same* discrete problem: C3D4 / C3D10 elements on our nodes (the
10-node order is the same), one ``*MATERIAL`` per region, the supported DOFs as
``*BOUNDARY`` and our consistent nodal forces as ``*CLOAD``. The general mesh exporter is
:func:`slicefem.io.write_mesh`; this module adds the analysis step.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from slicefem._atomic import atomic_path
from slicefem._errors import MissingDependencyError, SlicefemError

__all__ = ["read_dat_displacements", "run_calculix", "write_inp"]


def _name(label: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_]", "_", label).upper()
    return s if s and s[0].isalpha() else f"R_{s}"


def write_inp(result, path: str | os.PathLike[str]) -> Path:  # noqa: ANN001
    """Write ``result``'s problem (mesh, materials, supports, nodal loads) as a CalculiX
    ``.inp`` with a linear static step printing all displacements to the ``.dat`` file.

    Parameters
    ----------
    result : ElasticityResult
    path : str or Path

    Returns
    -------
    Path
    """
    sp_ = result.space
    mesh = result.mesh
    etype = "C3D4" if sp_.order == 1 else "C3D10"
    lines = ["*HEADING", f"slicefem export ({result.element}, units mm N MPa)", "*NODE"]
    ids = np.arange(1, sp_.n_nodes + 1)
    lines += [f"{i}, {x:.12e}, {y:.12e}, {z:.12e}" for i, (x, y, z) in zip(ids, sp_.nodes)]
    eid = 1
    for rid in np.unique(mesh.region):
        label = mesh.region_names[int(rid)]
        sel = np.flatnonzero(mesh.region == rid)
        lines.append(f"*ELEMENT, TYPE={etype}, ELSET=E_{_name(label)}")
        conn = sp_.elements[sel] + 1
        for k, row in enumerate(conn):
            lines.append(f"{eid + k}, " + ", ".join(map(str, row)))
        eid += len(sel)
    for rid in np.unique(mesh.region):
        label = mesh.region_names[int(rid)]
        m = result.materials[label]
        lines += [f"*MATERIAL, NAME=M_{_name(label)}", "*ELASTIC", f"{m.E:.12e}, {m.nu:.12e}",
                  f"*SOLID SECTION, ELSET=E_{_name(label)}, MATERIAL=M_{_name(label)}"]
    lines += ["*NSET, NSET=NALL, GENERATE", f"1, {sp_.n_nodes}, 1", "*STEP", "*STATIC",
              "*BOUNDARY"]
    fixed = np.flatnonzero(result.fixed)
    for d in fixed:
        n, c = divmod(int(d), 3)
        lines.append(f"{n + 1}, {c + 1}, {c + 1}, {result.prescribed[d]:.12e}")
    big = np.abs(result.load).max(initial=0.0)
    loaded = np.flatnonzero((np.abs(result.load) > 1e-14 * big) & ~result.fixed)
    if len(loaded):
        lines.append("*CLOAD")
        for d in loaded:
            n, c = divmod(int(d), 3)
            lines.append(f"{n + 1}, {c + 1}, {result.load[d]:.12e}")
    lines += ["*NODE PRINT, NSET=NALL", "U", "*END STEP", ""]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines))
    return Path(path)


def read_dat_displacements(path: str | os.PathLike[str], n_nodes: int) -> NDArray[np.float64]:
    """Displacements ``(n_nodes, 3)`` from a CalculiX ``.dat`` written by ``*NODE PRINT``."""
    u = np.full((n_nodes, 3), np.nan)
    on = False
    for line in Path(path).read_text().splitlines():
        if "displacements" in line:
            on = True
            continue
        if on:
            parts = line.split()
            if len(parts) == 4:
                try:
                    i = int(parts[0])
                    u[i - 1] = [float(v) for v in parts[1:]]
                except ValueError:
                    pass
    if np.isnan(u).any():
        raise SlicefemError(f"{path}: displacements missing for {int(np.isnan(u[:, 0]).sum())} "
                            "nodes")
    return u


def run_calculix(result, workdir: str | os.PathLike[str] | None = None,  # noqa: ANN001
                 timeout: float = 600.0) -> NDArray[np.float64]:
    """Export ``result``'s problem, solve it with ``ccx`` and return its nodal
    displacements ``(n_nodes, 3)``.

    Raises
    ------
    MissingDependencyError
        If ``ccx`` is not on the PATH (Debian package ``calculix-ccx``).
    """
    exe = shutil.which("ccx")
    if exe is None:
        raise MissingDependencyError("CalculiX 'ccx' not found (apt install calculix-ccx)")
    with tempfile.TemporaryDirectory(dir=workdir) as d:
        inp = write_inp(result, Path(d) / "job.inp")
        env = dict(os.environ, OMP_NUM_THREADS="1")
        proc = subprocess.run([exe, "-i", "job"], cwd=d, capture_output=True, text=True,
                              timeout=timeout, env=env, check=False)
        dat = inp.with_suffix(".dat")
        if proc.returncode != 0 or not dat.exists():
            raise SlicefemError(f"ccx failed ({proc.returncode}): {proc.stdout[-500:]}")
        return read_dat_displacements(dat, result.space.n_nodes)
