"""Scene files: the minimal form as written, selections, the safe parser, the CLI, examples."""

from __future__ import annotations

import json
from pathlib import Path

import meshio
import numpy as np
import pytest

from slicefem._errors import InputError
from slicefem.cli import main
from slicefem.mesh import TetMesh
from slicefem.simulation import annulus_mesh, box_mesh, parse_expression, run_scene
from slicefem.simulation.expr import point_env

from .helpers import lame_plane_strain

SCENES = Path(__file__).resolve().parents[2] / "examples" / "scenes"

MINIMAL = """\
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
"""

# the minimal form leaves y and z free on a quarter cylinder: two more supports close it
EXTRA = """\
[[supports]]
where = "y < 1e-6"
fix = ["y"]
[[supports]]
where = "z < 1e-6 or z > 0.3 - 1e-6"
fix = ["z"]
"""


def _write_cylinder(path: Path, writer: str = "meshio") -> None:
    m = annulus_mesh([0.6, 3.0], 8, 32, 1, 0.3, labels=["solid"], radial_ratio=6.0)
    if writer == "slicefem":  # region names travel in the file
        from slicefem.io import write_mesh

        write_mesh(m, path)
    else:  # an unnamed single region: the one material applies
        meshio.write(path, meshio.Mesh(m.points, [("tetra", m.tets)],
                                       cell_data={"region": [m.region]}))


@pytest.mark.parametrize("writer", ["meshio", "slicefem"])
def test_minimal_form_as_written(tmp_path, writer):
    _write_cylinder(tmp_path / "cylinder.vtu", writer)
    (tmp_path / "scene.toml").write_text(MINIMAL + EXTRA)
    res = run_scene(tmp_path / "scene.toml")
    out = meshio.read(tmp_path / "result.vtu")
    assert {"displacement", "von_mises"} <= set(out.point_data)
    ur, vm = lame_plane_strain(0.6, 3.0, 10.0, 18600.0, 0.31)
    p = out.points
    inner = np.isclose(np.hypot(p[:, 0], p[:, 1]), 0.6)
    u = out.point_data["displacement"][inner]
    got = np.einsum("ij,ij->i", u[:, :2], p[inner, :2]) / 0.6
    assert got.mean() == pytest.approx(ur(0.6), rel=5e-3)
    assert res.element == "P2"


def test_minimal_form_alone_is_a_rigid_motion_error(tmp_path):
    _write_cylinder(tmp_path / "cylinder.vtu")
    (tmp_path / "scene.toml").write_text(MINIMAL)
    rc = main(["simulate", str(tmp_path / "scene.toml")])
    assert rc == 2
    assert not (tmp_path / "result.vtu").exists()


def test_cli_example_cylinder(tmp_path, capsys):
    out = tmp_path / "cyl.vtu"
    rc = main(["simulate", str(SCENES / "thick_cylinder.toml"), "-o", str(out), "--json",
               str(tmp_path / "s.json")])
    assert rc == 0
    text = capsys.readouterr().out
    assert "units mm, N, MPa" in text
    s = json.loads((tmp_path / "s.json").read_text())
    ur, vm = lame_plane_strain(0.6, 3.0, 10.0, 18600.0, 0.31)
    assert s["max_displacement_mm"] == pytest.approx(ur(0.6), rel=5e-3)
    assert s["units"]["stress"] == "MPa"
    assert out.exists()


def test_patch_region_and_force_selection():
    # two labels stacked in z: 'dentin' below, 'enamel' on top; bite on the top cap
    m = box_mesh((2, 2, 4), size=(1.0, 1.0, 2.0))
    c = m.points[m.tets].mean(axis=1)
    mesh = TetMesh(m.points, m.tets, np.where(c[:, 2] < 1.0, 1, 2).astype(np.int32),
                   {1: "dentin", 2: "enamel"})
    import slicefem.simulation.scene as sc

    sel = sc._Selector(mesh)
    assert {"dentin", "enamel", "dentin/enamel", "bottom", "top"} <= set(sel.patches)
    supports, loads = sc.build_problem({
        "supports": [{"patch": "bottom"}],
        "loads": [{"type": "force", "patch": "enamel", "where": "z > zmax - 1e-6",
                   "value": [0, 0, -200.0]},
                  {"type": "body", "region": "dentin", "value": [0, 0, -1.0]}]}, mesh)
    from slicefem.simulation import Material, solve_elasticity

    res = solve_elasticity(mesh, {"dentin": "dentin", "enamel": Material(84100, 0.33)},
                           supports, loads, element="P1")
    np.testing.assert_allclose(res.applied_load, [0, 0, -201.0], atol=1e-10)
    np.testing.assert_allclose(res.support_reactions["support 1"], [0, 0, 201.0], atol=1e-8)
    with pytest.raises(InputError, match="unknown patch"):
        sc.build_problem({"supports": [{"patch": "nope"}]}, mesh)
    with pytest.raises(InputError, match="selects no boundary faces"):
        sc.build_problem({"supports": [{"where": "z > 100"}]}, mesh)


def test_expression_parser_is_safe_and_correct():
    x = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 1.0]])
    env = point_env(x, {"zmax": 1.0})
    f = parse_expression("r >= 5 - 1e-9 and z == zmax or not (x < 1)", ("x", "y", "z", "r", "zmax"))
    assert f(env).tolist() == [False, True]
    g = parse_expression("sqrt(x**2 + y**2) - r + abs(-2) * 3 % 4 + (1 if x > 1 else 0)")
    np.testing.assert_allclose(g(env), [2.0, 3.0])
    for bad in ["__import__('os').system('true')", "x.real", "(lambda: 1)()", "[1][0]",
                "'abc'", "open('f')", "x if", "y := 2", "a < 1", "True"]:
        with pytest.raises(InputError, match="expression"):
            parse_expression(bad)


def test_bad_scene_inputs(tmp_path):
    with pytest.raises(InputError, match="unknown key"):
        run_scene({"mesh": "x.vtu", "suports": []})
    with pytest.raises(InputError, match="does not exist"):
        run_scene(tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_text("mesh = [")
    assert main(["simulate", str(tmp_path / "bad.toml")]) == 2
    scene = {"mesh": {"generator": "box", "n": 2}, "materials": {"solid": {"E": 1.0, "nu": 0.3}},
             "supports": [{"where": "z < 1e-9"}], "loads": [{"type": "torque", "value": 1}]}
    with pytest.raises(InputError, match="type must be"):
        run_scene(scene)
    scene["loads"] = [{"type": "pressure", "where": "z > 1 - 1e-9", "value": 1.0}]
    scene["materials"] = {"other": "dentin"}
    with pytest.raises(InputError, match="no material for region"):
        run_scene(scene)


@pytest.mark.slow
def test_molar_bite_scene(tmp_path):
    res = run_scene(SCENES / "molar_bite.toml", output=tmp_path / "molar.vtu")
    np.testing.assert_allclose(res.applied_load, [0, 0, -200.0], atol=1e-8)
    total = sum(res.support_reactions.values()) + res.applied_load
    assert np.abs(total).max() < 1e-6 * 200
    assert res.info.residual < 1e-7
    assert (tmp_path / "molar.vtu").exists()
    # the enamel carries the bite: its mean von Mises exceeds the pulp's
    vm = res.von_mises
    names = {v: k for k, v in res.mesh.region_names.items()}
    reg = res.mesh.region
    assert vm[reg == names["enamel"]].mean() > vm[reg == names["pulp"]].mean()
    import shutil

    if shutil.which("ccx"):
        from slicefem.simulation.calculix import run_calculix

        u = run_calculix(res, tmp_path)
        peak = np.abs(res.node_displacement).max()
        assert np.abs(u).max() == pytest.approx(peak, rel=1e-5)


def test_quadratic_output_carries_mid_edge_displacements(tmp_path):
    scene = {"mesh": {"generator": "box", "n": 2}, "element": "P2",
             "materials": {"solid": "titanium"},
             "supports": [{"patch": "bottom"}],
             "loads": [{"type": "traction", "patch": "top", "value": [1.0, 0.0, 0.0]}],
             "output": {"file": "q.vtu", "quadratic": True}}
    res = run_scene(scene, base=tmp_path)
    out = meshio.read(tmp_path / "q.vtu")
    assert out.cells[0].type == "tetra10"
    np.testing.assert_allclose(out.point_data["displacement"], res.node_displacement)
    np.testing.assert_allclose(out.points, res.space.nodes)
