"""Linear elasticity on tetrahedra (P1 / P2), multi-material, scene files.

Units: mm, N, MPa throughout (energies in N·mm). Main entry points:

- :func:`solve_elasticity` (mesh, materials, supports, loads → :class:`ElasticityResult`);
- :func:`run_scene` (a TOML scene file or dict → :class:`ElasticityResult`);
- the pieces: :func:`tet_space`, :func:`assemble_stiffness`, :func:`solve_system`,
  :class:`Material` / :func:`preset`, :class:`Support`, :class:`Load`.
"""

from __future__ import annotations

from slicefem._lazy import lazy_getattr

_LAZY = {
    "Material": "materials", "PRESETS": "materials", "preset": "materials",
    "lame_from_young_poisson": "materials", "young_poisson_from_lame": "materials",
    "shear_from_young_poisson": "materials", "bulk_from_young_poisson": "materials",
    "young_poisson_from_bulk_shear": "materials",
    "TetSpace": "space", "tet_space": "space",
    "assemble_stiffness": "assembly", "assemble_body_force": "assembly",
    "Support": "boundary", "Load": "boundary", "RigidMotionError": "boundary",
    "check_restrained": "boundary",
    "solve_system": "solvers", "SolveInfo": "solvers", "SolverError": "solvers",
    "rigid_modes": "solvers",
    "von_mises": "post", "principal_stresses": "post",
    "ElasticityResult": "model", "solve_elasticity": "model", "write_result": "model",
    "material_arrays": "model", "vertex_stress": "model",
    "run_scene": "scene", "load_scene": "scene", "parse_expression": "expr",
    "box_mesh": "meshgen", "annulus_mesh": "meshgen", "distorted": "meshgen",
    "write_inp": "calculix", "run_calculix": "calculix",
}

__all__ = sorted(_LAZY)


__getattr__ = lazy_getattr("slicefem.simulation", _LAZY)
