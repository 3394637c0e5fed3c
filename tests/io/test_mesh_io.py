"""Mesh files through meshio: round trips of points, tets, regions, names and patches."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from slicefem._errors import InputError
from slicefem.io.mesh import read_mesh, write_mesh
from slicefem.mesh import TetMesh, check_mesh
from slicefem.meshing.patches import boundary_patches
from slicefem.simulation import meshgen


def box_mesh(n=(3, 2, 2), size=(1.0, 1.0, 1.0), split_x=0.5):
    """A Kuhn-split box, two regions split at ``x = split_x``, irregular coordinates."""
    base = meshgen.box_mesh(n, size)
    g, tets = base.points, base.tets
    region = np.where(g[tets].mean(axis=1)[:, 0] > split_x, 2, 1).astype(np.int32)
    # Irregular point coordinates: the round trip must keep all digits.
    g = g + 1e-3 * np.sin(np.arange(g.size)).reshape(g.shape) * (0 < g).all(axis=1)[:, None] \
        * (g < np.array(size)).all(axis=1)[:, None]
    return TetMesh(g * 7.123456789, tets, region, {1: "enamel", 2: "dentin"})


def _face_set(f):
    return {tuple(np.roll(x, -int(np.argmin(x)))) for x in np.asarray(f)}


def write_read(mesh, tmp_path, ext, *, patches=None, atol=1e-12):
    """Object → file → object; the input is not mutated."""
    before = (mesh.points.copy(), mesh.tets.copy(), mesh.region.copy(), dict(mesh.region_names))
    path = tmp_path / f"m{ext}"
    write_mesh(mesh, path, patches=patches)
    assert path.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp left over
    np.testing.assert_array_equal(mesh.points, before[0])
    np.testing.assert_array_equal(mesh.tets, before[1])
    assert mesh.region_names == before[3]
    back, pat = read_mesh(path, patches=True)
    check_mesh(back)
    np.testing.assert_allclose(back.points, mesh.points, atol=atol, rtol=0)
    np.testing.assert_array_equal(back.tets, mesh.tets)
    np.testing.assert_array_equal(back.region, mesh.region)
    return back, pat


@pytest.mark.parametrize("ext", [".vtu", ".msh", ".inp", ".mesh", ".xdmf", ".vtk"])
def test_round_trip_geometry_and_regions(tmp_path, ext):
    m = box_mesh()
    atol = 1e-9 if ext == ".inp" else 1e-12  # meshio's Abaqus writer keeps 16 digits
    back, _ = write_read(m, tmp_path, ext, atol=atol * 10)
    if ext in (".vtu", ".msh", ".inp"):
        assert back.region_names == m.region_names


@pytest.mark.parametrize("ext", [".vtu", ".msh", ".inp"])
def test_round_trip_patches_with_names(tmp_path, ext):
    m = box_mesh()
    pat = boundary_patches(m)
    assert "enamel/dentin" in pat
    _, back = write_read(m, tmp_path, ext, patches=pat, atol=1e-10)
    assert set(back) == set(pat)
    for k in pat:
        assert _face_set(back[k]) == _face_set(pat[k]), k  # same faces, same orientation


def test_medit_patches_by_reference(tmp_path):
    m = box_mesh()
    pat = boundary_patches(m)
    _, back = write_read(m, tmp_path, ".mesh", patches=pat)
    assert [_face_set(v) for v in back.values()] == [_face_set(v) for v in pat.values()]


def test_point_and_cell_data_round_trip_vtu(tmp_path):
    m = box_mesh()
    m = m.with_data(point_data={"T": m.points[:, 0] ** 2},
                    cell_data={"E": np.linspace(1, 2, m.n_tets)})
    back, _ = write_read(m, tmp_path, ".vtu")
    np.testing.assert_allclose(back.point_data["T"], m.point_data["T"])
    np.testing.assert_allclose(back.cell_data["E"], m.cell_data["E"])


@pytest.mark.parametrize("ext", [".stl", ".ply", ".obj"])
def test_surface_formats_write_the_closed_boundary(tmp_path, ext):
    import meshio

    m = box_mesh()
    write_mesh(m, tmp_path / f"s{ext}")
    s = meshio.read(tmp_path / f"s{ext}")
    tri = s.cells_dict["triangle"]
    p = s.points[tri]
    vol = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6
    assert vol == pytest.approx(m.volume, rel=1e-6)


def test_unknown_extension_and_failure_leave_nothing(tmp_path):
    with pytest.raises(InputError, match="unknown mesh extension"):
        write_mesh(box_mesh(), tmp_path / "m.xyz")
    m = box_mesh()
    bad = {"x": np.array([[0, 1, 2]])}  # not an outward face of any tet
    target = tmp_path / "m.inp"
    target.write_text("old")
    with pytest.raises(InputError, match="patch 'x'"):
        write_mesh(m, target, patches=bad)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.inp"]


def test_gmsh_reads_physical_groups(tmp_path):
    gmsh = pytest.importorskip("gmsh")
    m = box_mesh()
    pat = boundary_patches(m)
    write_mesh(m, tmp_path / "m.msh", patches=pat)
    gmsh.initialize(["-noenv"])
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(str(tmp_path / "m.msh"))
        groups = {(d, gmsh.model.getPhysicalName(d, t)) for d, t in gmsh.model.getPhysicalGroups()}
        n_tets = sum(len(gmsh.model.mesh.getElements(3, e)[1][0])
                     for _, e in gmsh.model.getEntities(3))
    finally:
        gmsh.finalize()
    assert {(3, "enamel"), (3, "dentin"), (2, "enamel"), (2, "enamel/dentin"),
            (2, "bottom")} <= groups
    assert n_tets == m.n_tets


@pytest.mark.skipif(shutil.which("ccx") is None, reason="CalculiX (ccx) not installed")
def test_calculix_solves_exported_inp(tmp_path):
    """Uniaxial compression of the bar: the top displacement is -F L / (E A)."""
    m = box_mesh(n=(2, 2, 4), size=(1.0, 1.0, 4.0), split_x=0.5)
    m = TetMesh(m.points / 7.123456789, m.tets, m.region, m.region_names)  # undo the scaling
    pat = boundary_patches(m)
    write_mesh(m, tmp_path / "bar.inp", patches=pat)
    E, nu, F = 1000.0, 0.0, 10.0
    top = np.unique(pat["top"])
    step = f"""*MATERIAL, NAME=MAT
*ELASTIC
{E}, {nu}
*SOLID SECTION, ELSET=enamel, MATERIAL=MAT
*SOLID SECTION, ELSET=dentin, MATERIAL=MAT
*BOUNDARY
N_bottom, 3, 3, 0.0
1, 1, 2, 0.0
*STEP
*STATIC
*DLOAD
S_top, P, {F}
*NODE PRINT, NSET=N_top
U
*END STEP
"""
    # Fix x, y at one bottom corner node and y at another so that rigid modes are removed.
    corner = int(np.flatnonzero((np.abs(m.points) < 1e-12).all(axis=1))[0]) + 1
    xnode = int(np.flatnonzero((np.abs(m.points - [1, 0, 0]) < 1e-12).all(axis=1))[0]) + 1
    step = step.replace("1, 1, 2, 0.0", f"{corner}, 1, 2, 0.0\n{xnode}, 2, 2, 0.0")
    deck = (tmp_path / "bar.inp").read_text() + step
    (tmp_path / "job.inp").write_text(deck)
    res = subprocess.run(["ccx", "-i", "job"], cwd=tmp_path, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stdout[-2000:]
    disp = {}
    for ln in (tmp_path / "job.dat").read_text().splitlines():
        parts = ln.split()
        if len(parts) == 4 and parts[0].isdigit():
            disp[int(parts[0])] = [float(x) for x in parts[1:]]
    assert set(disp) == {int(i) + 1 for i in top}
    uz_top = np.array([disp[i + 1][2] for i in top])
    # Pressure P pushes into the surface: compression, u_z = -F L / E for unit area.
    np.testing.assert_allclose(uz_top, -F * 4.0 / E, rtol=1e-6)
