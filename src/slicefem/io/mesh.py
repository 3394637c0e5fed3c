"""TetMesh files through meshio, with region names and named boundary patches.

=============  ==============================================================  ==========
extension      regions                                                         patches
=============  ==============================================================  ==========
``.vtu``       cell data ``region``; names in field data ``region:<name>``     field data ``patch:<name>`` (k, 3) faces
``.msh``       (Gmsh 2.2 ASCII) physical groups (dim 3) named by label                          physical groups (dim 2), triangles
``.inp``       ``*ELSET`` per region (named by label)                          ``*NSET N_<name>`` and ``*SURFACE S_<name>`` per patch
``.mesh``      MEDIT references (region id)                                    triangle references (1-based patch order)
``.xdmf``      cell data ``region``                                            not stored
``.vtk``       cell data ``region``                                            not stored
``.stl .ply .obj``  the boundary surface only                                  —
=============  ==============================================================  ==========

Abaqus/CalculiX names are made safe (letters, digits, ``_``; ``"a/b"`` → ``"a__b"``)
and a ``** slicefem`` comment block keeps the original names for :func:`read_mesh`.
"""

from __future__ import annotations

import os
import re
import warnings
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from numpy.typing import NDArray

from slicefem._atomic import atomic_path
from slicefem._errors import InputError, MissingDependencyError, SlicefemWarning
from slicefem.mesh import TetMesh, TriSurface

__all__ = ["MESH_FORMATS", "SURFACE_FORMATS", "abaqus_name", "read_mesh", "write_mesh",
           "write_surface"]

MESH_FORMATS = (".vtu", ".msh", ".inp", ".mesh", ".xdmf", ".vtk")
SURFACE_FORMATS = (".stl", ".ply", ".obj")

# Our local face j (opposite vertex j, slicefem.mesh.TET_FACES) → Abaqus C3D4 face S1..S4.
_ABAQUS_FACE = np.array([3, 4, 2, 1])


def _meshio():
    try:
        import meshio
    except ModuleNotFoundError as err:  # pragma: no cover - a core dependency
        raise MissingDependencyError("mesh files need meshio: pip install meshio") from err
    return meshio


def _suffix(path: str | os.PathLike[str]) -> str:
    s = Path(path).suffix.lower()
    if s not in MESH_FORMATS + SURFACE_FORMATS:
        raise InputError(f"{path}: unknown mesh extension {s!r}; use one of "
                         f"{', '.join(MESH_FORMATS + SURFACE_FORMATS)}")
    return s


def abaqus_name(name: str) -> str:
    """A name Abaqus and CalculiX accept: letters, digits, ``_``, starting with a letter.

    Examples
    --------
    >>> abaqus_name("enamel/dentin"), abaqus_name("3 roots")
    ('enamel__dentin', 'R3_roots')
    """
    s = re.sub(r"[^A-Za-z0-9_]", "_", name.replace("/", "__"))
    if not s or not s[0].isalpha():
        s = "R" + s
    return s[:80]


# ---------------------------------------------------------------------------- writing
def write_mesh(mesh: TetMesh, path: str | os.PathLike[str], *,
               patches: dict[str, NDArray[np.int64]] | None = None) -> Path:
    """Write a tet mesh (or its surface) by extension, atomically.

    Parameters
    ----------
    mesh : TetMesh
    path : str or Path
        ``.vtu`` (default when unsure), ``.msh``, ``.inp``, ``.mesh``, ``.xdmf``,
        ``.vtk``; ``.stl``/``.ply``/``.obj`` write the boundary surface.
    patches : dict of str to (k, 3) int, optional
        Named boundary patches (e.g. :func:`slicefem.meshing.patches.boundary_patches`),
        stored as described in the module docstring.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        For an unknown extension.
    """
    path = Path(path)
    ext = _suffix(path)
    if ext in SURFACE_FORMATS:
        return write_surface(mesh.surface(), path)
    patches = {str(k): np.asarray(v, np.int64).reshape(-1, 3) for k, v in (patches or {}).items()}
    meshio = _meshio()
    region = mesh.region.astype(np.int32)
    with atomic_path(path) as tmp:
        if ext in (".vtu", ".vtk", ".xdmf"):
            m = meshio.Mesh(mesh.points, [("tetra", mesh.tets)],
                            point_data=dict(mesh.point_data),
                            cell_data={"region": [region],
                                       **{k: [v] for k, v in mesh.cell_data.items()}})
            if ext == ".xdmf":
                meshio.xdmf.write(str(tmp), m, data_format="XML")  # no h5py needed
            else:
                meshio.write(str(tmp), m, file_format="vtu" if ext == ".vtu" else "vtk")
            if ext == ".vtu":
                _vtu_add_field_data(tmp, mesh.region_names, patches)
            elif patches:
                warnings.warn(f"{ext} files do not carry boundary patches; use .vtu, .msh or "
                              ".inp", SlicefemWarning, stacklevel=2)
        elif ext == ".msh":
            _write_msh(meshio, mesh, patches, tmp)
        elif ext == ".inp":
            _write_inp(meshio, mesh, patches, tmp)
        elif ext == ".mesh":
            cells = [("tetra", mesh.tets)] + [("triangle", f) for f in patches.values()]
            refs = [region] + [np.full(len(f), i + 1, np.int32) for i, f in enumerate(patches.values())]
            meshio.medit.write(str(tmp), meshio.Mesh(mesh.points, cells,
                                                     cell_data={"medit:ref": refs}))
    return path


def write_surface(surface: TriSurface, path: str | os.PathLike[str]) -> Path:
    """Write a triangle surface (``.stl``, ``.ply``, ``.obj``, or any meshio format)."""
    path = Path(path)
    meshio = _meshio()
    used = np.unique(surface.faces)
    remap = np.full(len(surface.points), -1, np.int64)
    remap[used] = np.arange(len(used))
    cell_data = {}
    if path.suffix.lower() == ".ply" and "region" in surface.face_data:
        cell_data = {"region": [np.asarray(surface.face_data["region"], np.int32)]}
    m = meshio.Mesh(surface.points[used], [("triangle", remap[surface.faces])], cell_data=cell_data)
    with atomic_path(path) as tmp:
        fmt = {".stl": "stl", ".ply": "ply", ".obj": "obj"}.get(path.suffix.lower())
        kw = {"binary": True} if fmt == "stl" else {}
        meshio.write(str(tmp), m, file_format=fmt, **kw)
    return path


def _vtu_add_field_data(path: Path, names: dict[int, str], patches: dict[str, np.ndarray]) -> None:
    arrays = [f'<DataArray type="Int64" Name={quoteattr("region:" + n)} format="ascii">'
              f"{r} 3</DataArray>" for r, n in sorted(names.items())]
    for n, f in patches.items():
        txt = " ".join(map(str, f.ravel()))
        arrays.append(f'<DataArray type="Int64" Name={quoteattr("patch:" + n)} '
                      f'NumberOfComponents="3" format="ascii">{txt}</DataArray>')
    text = path.read_text()
    i = text.index("<UnstructuredGrid>") + len("<UnstructuredGrid>")
    path.write_text(text[:i] + "\n<FieldData>\n" + "\n".join(arrays) + "\n</FieldData>" + text[i:])


def _physical_names_block(groups: list[tuple[int, int, str]]) -> str:
    lines = [f'{dim} {tag} "{name}"' for dim, tag, name in groups]
    return "$PhysicalNames\n" + f"{len(lines)}\n" + "\n".join(lines) + "\n$EndPhysicalNames\n"


def _write_msh(meshio, mesh: TetMesh, patches: dict[str, np.ndarray], tmp: Path) -> None:
    region = mesh.region.astype(np.int32)
    cells = [("tetra", mesh.tets)] + [("triangle", f) for f in patches.values()]
    phys = [region] + [np.full(len(f), i + 1, np.int32) for i, f in enumerate(patches.values())]
    m = meshio.Mesh(mesh.points, cells, point_data=dict(mesh.point_data),
                    cell_data={"gmsh:physical": phys, "gmsh:geometrical": phys})
    # meshio's field_data is keyed by name, but a label names both its volume group and its
    # outer-surface group, so the $PhysicalNames section is written here.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        meshio.gmsh.write(str(tmp), m, fmt_version="2.2", binary=False)
    groups = [(3, r, n) for r, n in sorted(mesh.region_names.items())]
    groups += [(2, i + 1, n) for i, n in enumerate(patches)]
    text = tmp.read_text()
    i = text.index("$EndMeshFormat\n") + len("$EndMeshFormat\n")
    tmp.write_text(text[:i] + _physical_names_block(groups) + text[i:])


def _write_inp(meshio, mesh: TetMesh, patches: dict[str, np.ndarray], tmp: Path) -> None:
    from slicefem.meshing.patches import face_owners, patch_points

    cell_sets = {abaqus_name(n): [np.flatnonzero(mesh.region == r)]
                 for r, n in sorted(mesh.region_names.items()) if (mesh.region == r).any()}
    point_sets = {abaqus_name("N_" + n): patch_points(f) for n, f in patches.items()}
    m = meshio.Mesh(mesh.points, [("tetra", mesh.tets)], point_sets=point_sets,
                    cell_sets=cell_sets)
    # CalculiX reads fields of at most 20 characters: 13 significant digits.
    meshio.abaqus.write(str(tmp), m, float_fmt=".12e")
    lines = ["** slicefem mesh: region and patch names", "**"]
    lines += [f"** slicefem region {r} {abaqus_name(n)} {n}" for r, n in sorted(mesh.region_names.items())]
    lines += [f"** slicefem patch {abaqus_name('S_' + n)} {n}" for n in patches]
    for n, f in patches.items():
        owner, local = face_owners(mesh.tets, f)
        if (owner < 0).any():
            raise InputError(f"patch {n!r}: {int((owner < 0).sum())} faces are not outward "
                             "faces of any tet")
        lines.append(f"*SURFACE, NAME={abaqus_name('S_' + n)}, TYPE=ELEMENT")
        lines += [f"{e + 1}, S{s}" for e, s in zip(owner, _ABAQUS_FACE[local], strict=True)]
    with open(tmp, "a") as fh:
        fh.write("\n".join(lines) + "\n")


# ---------------------------------------------------------------------------- reading
def read_mesh(path: str | os.PathLike[str], *, patches: bool = False
              ) -> TetMesh | tuple[TetMesh, dict[str, NDArray[np.int64]]]:
    """Read a tet mesh written by :func:`write_mesh` (or any meshio tet mesh).

    Parameters
    ----------
    path : str or Path
    patches : bool, default: False
        Also return the named boundary patches stored in the file.

    Returns
    -------
    TetMesh, or (TetMesh, dict of str to (k, 3) int) when ``patches``
        Tets re-oriented positive if the file had them negative; region ids from
        ``region`` cell data, gmsh physical tags, MEDIT refs or Abaqus element sets.

    Raises
    ------
    InputError
        If the file cannot be read or holds no tetrahedra.
    """
    path = Path(path)
    ext = _suffix(path)
    if ext in SURFACE_FORMATS:
        raise InputError(f"{path}: a surface file holds no tetrahedra")
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    meshio = _meshio()
    try:
        m = meshio.read(str(path))
    except Exception as err:  # meshio raises many kinds
        raise InputError(f"{path}: cannot read as {ext} mesh: {err}") from err
    blocks = [i for i, c in enumerate(m.cells) if c.type == "tetra"]
    if not blocks:
        raise InputError(f"{path}: no tetrahedra in the file")
    tets = np.concatenate([m.cells[i].data for i in blocks]).astype(np.int64)

    def tet_cell_data(key: str) -> np.ndarray | None:
        if key not in m.cell_data:
            return None
        return np.concatenate([np.asarray(m.cell_data[key][i]) for i in blocks])

    names: dict[int, str] = {}
    found: dict[str, np.ndarray] = {}
    region = None
    for key in ("region", "gmsh:physical", "medit:ref", "CellEntityIds"):
        region = tet_cell_data(key)
        if region is not None:
            break
    if ext == ".vtu":
        for k, v in m.field_data.items():
            if k.startswith("region:"):
                names[int(np.ravel(v)[0])] = k[len("region:"):]
            elif k.startswith("patch:"):
                found[k[len("patch:"):]] = np.asarray(v, np.int64).reshape(-1, 3)
    elif ext == ".msh":
        groups = _read_physical_names(path)
        names = {tag: n for (dim, tag), n in groups.items() if dim == 3}
        pnames = {tag: n for (dim, tag), n in groups.items() if dim == 2}
        for i, c in enumerate(m.cells):
            if c.type == "triangle":
                tags = np.asarray(m.cell_data["gmsh:physical"][i])
                for t in np.unique(tags):
                    n = pnames.get(int(t), f"patch{int(t)}")
                    f = c.data[tags == t].astype(np.int64)
                    found[n] = np.concatenate([found[n], f]) if n in found else f
    elif ext == ".mesh":
        for i, c in enumerate(m.cells):
            if c.type == "triangle":
                refs = np.asarray(m.cell_data["medit:ref"][i])
                for t in np.unique(refs):
                    found[f"patch{int(t)}"] = c.data[refs == t].astype(np.int64)
    elif ext == ".inp":
        region, names, found = _inp_regions_patches(path, m, blocks, tets)
    if region is None:
        region = np.ones(len(tets), np.int32)
    region = np.asarray(region, np.int32)

    order = tet_cell_data("tet_index")
    if order is not None:
        order = np.asarray(order).astype(np.int64).ravel()
        if np.array_equal(np.sort(order), np.arange(len(tets))):
            inv = np.empty_like(order)
            inv[order] = np.arange(len(order))
            tets, region = tets[inv], region[inv]
    # Positive orientation (foreign files may be negative).
    from slicefem.mesh import tet_volumes

    neg = tet_volumes(np.asarray(m.points, float)[:, :3], tets) < 0
    if neg.any():
        tets = tets.copy()
        tets[neg] = tets[neg][:, [0, 2, 1, 3]]
    point_data = {k: v for k, v in m.point_data.items()
                  if not k.startswith(("gmsh:", "medit:")) and len(v) == len(m.points)}
    cell_data = {}
    if ext in (".vtu", ".vtk", ".xdmf"):
        for k in m.cell_data:
            if k != "region":
                v = tet_cell_data(k)
                if v is not None:
                    cell_data[k] = v
    mesh = TetMesh(np.asarray(m.points, float)[:, :3], tets, region, names, point_data, cell_data)
    return (mesh, found) if patches else mesh


def _read_physical_names(path: Path) -> dict[tuple[int, int], str]:
    out: dict[tuple[int, int], str] = {}
    with open(path, "rb") as fh:
        data = fh.read()
    i = data.find(b"$PhysicalNames")
    if i < 0:
        return out
    j = data.find(b"$EndPhysicalNames", i)
    lines = data[i:j].decode("utf-8", "replace").splitlines()[2:]
    for line in lines:
        parts = line.split(maxsplit=2)
        if len(parts) == 3:
            out[(int(parts[0]), int(parts[1]))] = parts[2].strip().strip('"')
    return out


def _inp_regions_patches(path: Path, m, blocks: list[int], tets: np.ndarray):
    text = path.read_text(errors="replace")
    safe_to_name, safe_to_id, patch_names = {}, {}, {}
    for line in text.splitlines():
        if line.startswith("** slicefem region "):
            _, _, _, rid, safe, name = line.split(" ", 5)
            safe_to_name[safe.upper()] = name
            safe_to_id[safe.upper()] = int(rid)
        elif line.startswith("** slicefem patch "):
            _, _, _, safe, name = line.split(" ", 4)
            patch_names[safe.upper()] = name
    offsets = np.cumsum([0] + [len(m.cells[i].data) for i in range(len(m.cells))])
    region = np.zeros(len(tets), np.int32)
    names: dict[int, str] = {}
    next_id = 1
    tet_index = np.full(offsets[-1], -1, np.int64)
    pos = 0
    for i in blocks:
        n = len(m.cells[i].data)
        tet_index[offsets[i]:offsets[i] + n] = np.arange(pos, pos + n)
        pos += n
    for setname, per_block in m.cell_sets.items():
        sel = np.concatenate([tet_index[offsets[b] + np.asarray(idx, np.int64)]
                              for b, idx in enumerate(per_block) if len(idx)] or [np.zeros(0, np.int64)])
        sel = sel[sel >= 0]
        key = setname.upper()
        rid = safe_to_id.get(key)
        if rid is None:
            if safe_to_id:
                continue  # one of ours, but not a region set
            rid = next_id
        next_id = max(next_id, rid + 1)
        region[sel[region[sel] == 0]] = rid
        names[rid] = safe_to_name.get(key, setname)
    region[region == 0] = next_id if (region == 0).any() else 0
    # Surfaces: "*SURFACE, NAME=x, TYPE=ELEMENT" followed by "elem, Sk" lines.
    from slicefem.mesh import TET_FACES

    inv_face = np.argsort(_ABAQUS_FACE)  # Abaqus S(k) → our local face
    found: dict[str, np.ndarray] = {}
    cur, rows = None, []

    def flush() -> None:
        if cur is not None and rows:
            a = np.array(rows, np.int64)
            t = tet_index[a[:, 0] - 1]
            found[patch_names.get(cur.upper(), cur)] = tets[t][
                np.arange(len(t))[:, None], TET_FACES[inv_face[a[:, 1] - 1]]]

    for line in text.splitlines():
        s = line.strip()
        if s.startswith("*") and not s.startswith("**"):
            flush()
            cur, rows = None, []
            head = s.upper()
            if head.startswith("*SURFACE") and "TYPE=ELEMENT" in head.replace(" ", ""):
                mt = re.search(r"NAME\s*=\s*([^,\s]+)", s, re.IGNORECASE)
                cur = mt.group(1) if mt else None
        elif cur is not None and s and not s.startswith("**"):
            e, f = s.split(",")[:2]
            rows.append((int(e), int(f.strip().upper().lstrip("S"))))
    flush()
    return region, names, found
