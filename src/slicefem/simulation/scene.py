"""Scene files (TOML): a procedure as data — mesh, materials, supports, loads, outputs.

Minimal form (design issue 4)::

    mesh = "cylinder.vtu"          # or: contours = "stack.json"
    element = "P2"
    [materials.solid]              # by label name; or: preset = "dentin"
    E = 18600.0
    nu = 0.31
    [[supports]]
    where = "x < 1e-6"
    fix = ["x"]                    # any of "x", "y", "z", or ["all"]
    [[loads]]
    type = "pressure"              # also "force" (total, spread consistently) and "traction"
    where = "r < 0.6 + 1e-3"
    value = 10.0
    [output]
    file = "result.vtu"            # point data "displacement" and "von_mises"

Richer keys:

* ``mesh`` may be a table: ``{generator = "annulus" | "box", ...}`` (the arguments of
  :func:`~slicefem.simulation.meshgen.annulus_mesh` / ``box_mesh``), or ``{phantom = "tooth"}``
  (the phantom's contours reconstructed on the fly; ``stack = {...}`` and
  ``reconstruct = {...}`` pass options to ``Phantom.stack`` and ``reconstruct``), or
  ``{file = "m.vtu"}``;
  ``labels = [...]`` keeps only those regions.
* Selections (supports and loads): ``where`` (a boundary face is selected when all its
  vertices satisfy it; variables ``x, y, z, r`` and ``xmin … zmax`` of the mesh bounds),
  ``patch`` (a name or list of names of :func:`slicefem.meshing.boundary_patches`: a label's
  outer surface, ``"a/b"`` interfaces, ``"bottom"``, ``"top"``), ``region`` (a label: a
  support holds all its nodes, a body force acts on it, a surface load acts on its outer
  surface). Given together they intersect.
* Supports: ``fix`` (default all), ``displacement`` (a number or ``[ux, uy, uz]``, mm).
* Loads: ``type`` ``force`` (``value = [Fx, Fy, Fz]`` N total), ``traction`` (MPa vector),
  ``pressure`` (MPa, positive pushes into the body), ``body`` (N/mm³ vector).
* ``solver`` (``auto``, ``cholmod``, ``amg``, ``p2mg``, ``direct``), ``tol``;
  ``[output] quadratic = true`` writes tetra10 cells for P2.

A scene is data: expressions go through :func:`~slicefem.simulation.expr.parse_expression`,
which never evaluates Python.
"""

from __future__ import annotations

import logging
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from slicefem._errors import InputError
from slicefem.mesh import TetMesh, boundary_faces
from slicefem.simulation.boundary import Load, Support
from slicefem.simulation.expr import parse_expression, point_env
from slicefem.simulation.model import ElasticityResult, solve_elasticity

__all__ = ["load_scene", "run_scene", "scene_mesh"]

log = logging.getLogger(__name__)

_TOP_KEYS = {"mesh", "contours", "labels", "element", "materials", "supports", "loads",
             "output", "solver", "tol", "units", "title", "description"}


def load_scene(source: str | os.PathLike[str] | Mapping[str, Any],
               base: str | os.PathLike[str] | None = None) -> tuple[dict[str, Any], Path]:
    """Read a scene: ``(dict, base directory for relative paths)``.

    ``base`` (for a mapping) defaults to the current directory; for a file it is the file's
    folder.

    Raises
    ------
    InputError
        Unreadable TOML or unknown top-level keys.
    """
    if isinstance(source, Mapping):
        scene, base = dict(source), Path(base) if base is not None else Path.cwd()
    else:
        p = Path(source)
        if not p.is_file():
            raise InputError(f"scene file {str(p)!r} does not exist")
        try:
            scene = tomllib.loads(p.read_text())
        except tomllib.TOMLDecodeError as err:
            raise InputError(f"{p}: invalid TOML: {err}") from None
        base = p.parent
    unknown = set(scene) - _TOP_KEYS
    if unknown:
        raise InputError(f"scene: unknown key(s) {', '.join(sorted(unknown))}; known: "
                         f"{', '.join(sorted(_TOP_KEYS))}")
    units = scene.get("units", "mm")
    if str(units).lower() not in ("mm", "mm,n,mpa", "mm n mpa"):
        raise InputError(f"scene: units must be 'mm' (mm, N, MPa); got {units!r}")
    return scene, base


def _read_mesh_file(path: Path) -> TetMesh:
    try:
        from slicefem.io import read_mesh
    except (ImportError, AttributeError):  # pragma: no cover - io.mesh is part of the package
        read_mesh = None
    if read_mesh is not None:
        try:
            return read_mesh(path)
        except ModuleNotFoundError:  # pragma: no cover
            pass
    import meshio

    m = meshio.read(path)
    tets = m.get_cells_type("tetra")
    region = None
    if "region" in m.cell_data:
        blocks = [d for c, d in zip(m.cells, m.cell_data["region"]) if c.type == "tetra"]
        region = np.concatenate(blocks)
    return TetMesh(m.points[:, :3], tets, region)


def scene_mesh(scene: Mapping[str, Any], base: Path) -> TetMesh:
    """Build the mesh a scene asks for (file, contours, generator or phantom) and keep its
    ``labels``."""
    spec = scene.get("mesh")
    if spec is None and "contours" in scene:
        spec = {"contours": scene["contours"]}
    if spec is None:
        raise InputError("scene needs 'mesh' (a file or a table) or 'contours'")
    if isinstance(spec, str):
        spec = {"file": spec}
    spec = dict(spec)
    if "file" in spec:
        mesh = _read_mesh_file(base / spec.pop("file"))
    elif "contours" in spec or "phantom" in spec:
        from slicefem.meshing.reconstruct import reconstruct

        if "phantom" in spec:
            from slicefem import phantoms

            args = {k: v for k, v in spec.items()
                    if k not in ("phantom", "reconstruct", "stack")}
            stack = phantoms.get(spec["phantom"], **args).stack(**dict(spec.get("stack", {})))
        else:
            from slicefem.io import read_contours

            stack = read_contours(base / spec["contours"])
        mesh = reconstruct(stack, **dict(spec.get("reconstruct", {}))).mesh
    elif "generator" in spec:
        from slicefem.simulation import meshgen

        gen = spec.pop("generator")
        fns = {"annulus": meshgen.annulus_mesh, "box": meshgen.box_mesh}
        if gen not in fns:
            raise InputError(f"mesh generator must be one of {', '.join(fns)}; got {gen!r}")
        try:
            mesh = fns[gen](**spec)
        except TypeError as err:
            raise InputError(f"mesh generator {gen!r}: {err}") from None
    else:
        raise InputError(f"mesh table needs 'file', 'contours', 'phantom' or 'generator'; "
                         f"got {sorted(spec)}")
    keep = scene.get("labels")
    if keep:
        names = {v: k for k, v in mesh.region_names.items()}
        bad = [lab for lab in keep if lab not in names]
        if bad:
            raise InputError(f"labels {bad} not in the mesh (labels: {sorted(names)})")
        mesh = mesh.selected(np.isin(mesh.region, [names[lab] for lab in keep]))
        mesh = TetMesh(mesh.points, mesh.tets, mesh.region,
                       {k: v for k, v in mesh.region_names.items() if v in keep})
    return mesh


class _Selector:
    """Resolves ``where`` / ``patch`` / ``region`` selections on one mesh."""

    def __init__(self, mesh: TetMesh) -> None:
        self.mesh = mesh
        self.outer = boundary_faces(mesh.tets)[0]
        b = mesh.bounds
        self.bounds = dict(zip(("xmin", "ymin", "zmin", "xmax", "ymax", "zmax"), map(float, b)))
        self._patches: dict[str, NDArray[np.int64]] | None = None

    @property
    def patches(self) -> dict[str, NDArray[np.int64]]:
        if self._patches is None:
            try:
                from slicefem.meshing.patches import boundary_patches
                self._patches = boundary_patches(self.mesh)
            except ImportError:  # the fallback: label surfaces and the z caps
                self._patches = self._own_patches()
        return self._patches

    def _own_patches(self) -> dict[str, NDArray[np.int64]]:
        faces, owner = boundary_faces(self.mesh.tets)
        out = {}
        for rid, lab in self.mesh.region_names.items():
            out[lab] = faces[self.mesh.region[owner] == rid]
        z = self.mesh.points[faces][:, :, 2]
        tol = 1e-9 * max(1.0, float(np.ptp(self.mesh.points)))
        out["bottom"] = faces[(np.abs(z - self.bounds["zmin"]) <= tol).all(1)]
        out["top"] = faces[(np.abs(z - self.bounds["zmax"]) <= tol).all(1)]
        return out

    def region_mask(self, labels: Any) -> NDArray[np.bool_]:
        labels = [labels] if isinstance(labels, str) else list(labels)
        ids = {v: k for k, v in self.mesh.region_names.items()}
        bad = [lab for lab in labels if lab not in ids]
        if bad:
            raise InputError(f"region {bad} not in the mesh (labels: {sorted(ids)})")
        return np.isin(self.mesh.region, [ids[lab] for lab in labels])

    def faces(self, item: Mapping[str, Any], what: str) -> NDArray[np.int64]:
        cand = None
        if "patch" in item:
            names = [item["patch"]] if isinstance(item["patch"], str) else list(item["patch"])
            bad = [n for n in names if n not in self.patches]
            if bad:
                raise InputError(f"{what}: unknown patch {bad}; patches: "
                                 f"{', '.join(sorted(self.patches))}")
            cand = np.vstack([self.patches[n] for n in names])
        if "region" in item:
            mask = self.region_mask(item["region"])
            faces, owner = boundary_faces(self.mesh.tets)
            reg = faces[mask[owner]]
            cand = reg if cand is None else _intersect(cand, reg)
        if cand is None:
            cand = self.outer
        if "where" in item:
            expr = parse_expression(str(item["where"]), ("x", "y", "z", "r", *self.bounds))
            env = point_env(self.mesh.points, self.bounds)
            ok = np.broadcast_to(np.asarray(expr(env), bool), (self.mesh.n_points,))
            cand = cand[ok[cand].all(axis=1)]
        if len(cand) == 0:
            raise InputError(f"{what} selects no boundary faces")
        return np.ascontiguousarray(cand)


def _intersect(a: NDArray[np.int64], b: NDArray[np.int64]) -> NDArray[np.int64]:
    ka = {tuple(sorted(f)) for f in b.tolist()}
    return a[np.array([tuple(sorted(f)) in ka for f in a.tolist()], bool)]


def _vector(v: Any, what: str, n: int = 3) -> NDArray[np.float64]:
    arr = np.asarray(v, float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise InputError(f"{what} must be a number or a list of {n} numbers; got {v!r}")
    return arr


def build_problem(scene: Mapping[str, Any], mesh: TetMesh) -> tuple[list[Support], list[Load]]:
    """Supports and loads of a scene on ``mesh``."""
    sel = _Selector(mesh)
    supports = []
    for k, s in enumerate(scene.get("supports", [])):
        what = f"supports[{k}]" + (f" ({s['name']})" if "name" in s else "")
        unknown = set(s) - {"where", "patch", "region", "fix", "displacement", "name"}
        if unknown:
            raise InputError(f"{what}: unknown key(s) {sorted(unknown)}")
        disp = _vector(s.get("displacement", 0.0), f"{what}.displacement")
        name = str(s.get("name", f"support {k + 1}"))
        if "region" in s and not ({"where", "patch"} & set(s)):
            supports.append(Support(region=sel.region_mask(s["region"]),
                                    components=s.get("fix", "all"), displacement=disp,
                                    name=name))
        else:
            supports.append(Support(faces=sel.faces(s, what), components=s.get("fix", "all"),
                                    displacement=disp, name=name))
    loads = []
    for k, ld in enumerate(scene.get("loads", [])):
        what = f"loads[{k}]" + (f" ({ld['name']})" if "name" in ld else "")
        unknown = set(ld) - {"where", "patch", "region", "type", "value", "name"}
        if unknown:
            raise InputError(f"{what}: unknown key(s) {sorted(unknown)}")
        kind = str(ld.get("type", "")).lower()
        if "value" not in ld:
            raise InputError(f"{what}: missing 'value'")
        name = str(ld.get("name", f"load {k + 1}"))
        if kind == "body":
            region = sel.region_mask(ld["region"]) if "region" in ld else None
            loads.append(Load("body", _vector(ld["value"], f"{what}.value"), region=region,
                              name=name))
        elif kind in ("force", "traction"):
            loads.append(Load(kind, _vector(ld["value"], f"{what}.value"),
                              faces=sel.faces(ld, what), name=name))
        elif kind == "pressure":
            try:
                p = float(ld["value"])
            except (TypeError, ValueError):
                raise InputError(f"{what}.value must be a number (MPa); got {ld['value']!r}") \
                    from None
            loads.append(Load("pressure", p, faces=sel.faces(ld, what), name=name))
        else:
            raise InputError(f"{what}: type must be force, traction, pressure or body; "
                             f"got {ld.get('type')!r}")
    return supports, loads


def run_scene(source: str | os.PathLike[str] | Mapping[str, Any], *,
              output: str | os.PathLike[str] | None = None, write: bool = True,
              base: str | os.PathLike[str] | None = None) -> ElasticityResult:
    """Run a scene (a TOML file or an already-parsed dict) and write its output.

    Parameters
    ----------
    source : path or mapping
    output : path, optional
        Overrides ``[output] file``.
    write : bool, default: True
        Write the output file (when one is named).
    base : path, optional
        Folder that relative paths of a mapping scene refer to (default: the current one).

    Returns
    -------
    ElasticityResult
    """
    scene, base_dir = load_scene(source, base)
    mesh = scene_mesh(scene, base_dir)
    supports, loads = build_problem(scene, mesh)
    mats = scene.get("materials")
    if not mats:
        raise InputError("scene needs [materials.<label>] tables")
    result = solve_elasticity(mesh, mats, supports, loads, element=scene.get("element", "P2"),
                              solver=str(scene.get("solver", "auto")),
                              tol=float(scene.get("tol", 1e-8)))
    out = scene.get("output", {})
    target = output if output is not None else (base_dir / out["file"] if "file" in out else None)
    if write and target is not None:
        result.write(str(target), quadratic=bool(out.get("quadratic", False)))
        log.info("wrote %s", target)
    return result
