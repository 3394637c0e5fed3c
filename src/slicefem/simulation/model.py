"""The linear-elastic model: materials per region, supports, loads → :class:`ElasticityResult`."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from slicefem._atomic import atomic_path
from slicefem._errors import InputError
from slicefem.mesh import TetMesh
from slicefem.simulation.assembly import assemble_stiffness
from slicefem.simulation.boundary import (
    Load,
    Support,
    check_restrained,
    dirichlet_arrays,
    load_vector,
)
from slicefem.simulation.materials import UNITS, Material, preset
from slicefem.simulation.post import (
    nodal_projection,
    principal_stresses,
    strain_at,
    stress_from_strain,
    stress_rule,
    von_mises,
)
from slicefem.simulation.solvers import SolveInfo, solve_system
from slicefem.simulation.space import TetSpace, tet_space

__all__ = ["ElasticityResult", "material_arrays", "solve_elasticity", "vertex_stress",
           "write_result"]


def _as_material(v: Any, label: str) -> Material:
    if isinstance(v, Material):
        return v
    if isinstance(v, str):
        return preset(v)
    if isinstance(v, Mapping):
        if "preset" in v:
            base = preset(v["preset"])
            return Material(float(v.get("E", base.E)), float(v.get("nu", base.nu)),
                            base.name, base.source)
        try:
            return Material(float(v["E"]), float(v["nu"]), str(v.get("name", label)))
        except KeyError as err:
            raise InputError(f"material {label!r} needs E and nu (or preset); got {dict(v)}") \
                from err
    if isinstance(v, Sequence) and len(v) == 2:
        return Material(float(v[0]), float(v[1]), label)
    raise InputError(f"material {label!r}: expected a Material, a preset name, {{E, nu}} or "
                     f"(E, nu); got {v!r}")


def material_arrays(mesh: TetMesh, materials: Any
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64], dict[str, Material]]:
    """Per-tet Lamé parameters from materials given by region label.

    Parameters
    ----------
    mesh : TetMesh
    materials : Material, or mapping of label to Material / preset name / {E, nu} / (E, nu)
        A single material applies to every region; so does a one-entry mapping on a
        mesh with a single unnamed region (``"region1"``, e.g. from a plain ``.vtu``).

    Returns
    -------
    lam, mu : (n_tets,) float
    used : dict of label to Material

    Raises
    ------
    InputError
        If a region of the mesh has no material (the message lists the labels).
    """
    regions = {int(r): mesh.region_names[int(r)] for r in np.unique(mesh.region)}
    if isinstance(materials, (Material, str)):
        materials = {lab: materials for lab in regions.values()}
    materials = dict(materials)
    (rid0, name0), = list(regions.items())[:1] or [(0, "")]
    if len(regions) == 1 and len(materials) == 1 and name0 == f"region{rid0}":
        # an unnamed single region (e.g. a plain .vtu) and one material: apply it
        materials = {next(iter(regions.values())): next(iter(materials.values()))}
    missing = [lab for lab in regions.values() if lab not in materials]
    if missing:
        raise InputError(f"no material for region(s) {', '.join(map(repr, missing))}; the mesh "
                         f"has labels {', '.join(map(repr, regions.values()))}")
    lam_r = np.zeros(max(regions) + 1)
    mu_r = np.zeros(max(regions) + 1)
    used = {}
    for rid, lab in regions.items():
        m = _as_material(materials[lab], lab)
        used[lab] = m
        lam_r[rid], mu_r[rid] = m.lame
    return lam_r[mesh.region], mu_r[mesh.region], used


@dataclass(frozen=True, slots=True)
class ElasticityResult:
    """A solved linear-elastic problem (units: mm, N, MPa).

    Attributes
    ----------
    mesh : TetMesh
    space : TetSpace
    displacement : (n_points, 3) float
        At the mesh vertices (mm).
    node_displacement : (n_nodes, 3) float
        At every node of the space (P2: vertices then mid-edge nodes).
    strain, stress : (n_tets, 3, 3) float
        Element means (the P2 fields are linear in each element: centroid value).
    von_mises : (n_tets,) float
        Of the element-mean stress (MPa).
    principal_stress : (n_tets, 3) float
        Descending.
    nodal_stress : (n_points, 3, 3) float
        L2 projection (consistent P1 mass) of the stress at the quadrature points.
    nodal_von_mises : (n_points,) float
        Von Mises of ``nodal_stress``.
    strain_energy : float
        ``½ uᵀ K u`` (N·mm).
    reactions : (n_nodes, 3) float
        Reaction forces at supported DOFs (zero elsewhere), ``K u − f``.
    support_reactions : dict of str to (3,) float
        Total reaction of each support.
    applied_load : (3,) float
        Total applied force (surface + body).
    materials : dict of str to Material
    lam, mu : (n_tets,) float
    info : SolveInfo
    fixed : (n_dofs,) bool
        Supported DOFs.
    prescribed : (n_dofs,) float
        Their prescribed values.
    load : (n_dofs,) float
        The assembled load vector (consistent nodal forces).
    timings : dict of str to float
    units : dict of str to str
    """

    mesh: TetMesh
    space: TetSpace
    displacement: NDArray[np.float64]
    node_displacement: NDArray[np.float64]
    strain: NDArray[np.float64]
    stress: NDArray[np.float64]
    von_mises: NDArray[np.float64]
    principal_stress: NDArray[np.float64]
    nodal_stress: NDArray[np.float64]
    nodal_von_mises: NDArray[np.float64]
    strain_energy: float
    reactions: NDArray[np.float64]
    support_reactions: dict[str, NDArray[np.float64]]
    applied_load: NDArray[np.float64]
    materials: dict[str, Material]
    lam: NDArray[np.float64]
    mu: NDArray[np.float64]
    info: SolveInfo
    fixed: NDArray[np.bool_] | None = None
    prescribed: NDArray[np.float64] | None = None
    load: NDArray[np.float64] | None = None
    timings: dict[str, float] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=lambda: dict(UNITS))

    @property
    def element(self) -> str:
        """``"P1"`` or ``"P2"``."""
        return f"P{self.space.order}"

    def stress_at(self, bary: NDArray[np.float64]) -> NDArray[np.float64]:
        """Stress at barycentric points ``(q, 4)`` of every element, ``(n_tets, q, 3, 3)``."""
        eps = strain_at(self.space, self.node_displacement, bary)
        return stress_from_strain(eps, self.lam, self.mu)

    def summary(self) -> str:
        """A few lines for a terminal."""
        u = np.linalg.norm(self.displacement, axis=1)
        i = self.info
        lines = [
            f"{self.element} elasticity: {self.mesh.n_tets} tets, {i.n_dofs} dofs "
            f"({i.n_free} free); units mm, N, MPa",
            f"solver {i.method}: {i.iterations} it, residual {i.residual:.2e}, "
            f"setup {i.setup_s:.2f} s, solve {i.solve_s:.2f} s",
            f"max |u| = {u.max():.6g} mm; max von Mises {self.von_mises.max():.6g} MPa "
            f"(element), {self.nodal_von_mises.max():.6g} MPa (nodal)",
            f"strain energy {self.strain_energy:.6g} N mm; applied load "
            f"{np.array2string(self.applied_load, precision=4)} N",
        ]
        for name, r in self.support_reactions.items():
            lines.append(f"reaction {name}: {np.array2string(r, precision=4)} N")
        return "\n".join(lines)

    def write(self, path: str, *, quadratic: bool = False) -> None:
        """Write a ``.vtu`` (see :func:`write_result`)."""
        write_result(self, path, quadratic=quadratic)

    def __repr__(self) -> str:
        return (f"<ElasticityResult {self.element}: {self.info.n_dofs} dofs, max |u| "
                f"{np.linalg.norm(self.displacement, axis=1).max():.4g} mm, max von Mises "
                f"{self.von_mises.max():.4g} MPa>")


def solve_elasticity(mesh: TetMesh, materials: Any, supports: Sequence[Support],
                     loads: Sequence[Load] = (), *, element: int | str = "P2",
                     solver: str = "auto", tol: float = 1e-8,
                     lumped_projection: bool = False) -> ElasticityResult:
    """Solve static linear elasticity on ``mesh``.

    Parameters
    ----------
    mesh : TetMesh
    materials : Material or mapping of region label to material
        See :func:`material_arrays`.
    supports : sequence of Support
    loads : sequence of Load
    element : {"P2", "P1"}, default: "P2"
    solver : {"auto", "cholmod", "amg", "p2mg", "direct"}, default: "auto"
    tol : float, default: 1e-8
        Relative residual of the iterative solvers.
    lumped_projection : bool, default: False
        Nodal stresses by lumped instead of consistent L2 projection.

    Returns
    -------
    ElasticityResult

    Raises
    ------
    RigidMotionError
        If the supports leave a rigid motion free (names the free modes).
    InputError
        Missing materials, empty selections, bad options.

    Examples
    --------
    >>> from slicefem.simulation import box_mesh, Support, Load, Material, solve_elasticity
    >>> m = box_mesh(2)
    >>> bottom = m.surface().faces[(m.points[m.surface().faces][:, :, 2] < 1e-9).all(1)]
    >>> top = m.surface().faces[(m.points[m.surface().faces][:, :, 2] > 1 - 1e-9).all(1)]
    >>> r = solve_elasticity(m, Material(1000.0, 0.0), [Support(faces=bottom)],
    ...                      [Load("force", [0, 0, -1.0], faces=top)], element="P1")
    >>> bool(np.allclose(r.support_reactions["support 1"], [0, 0, 1.0]))
    True
    """
    t0 = time.perf_counter()
    space = tet_space(mesh, element)
    lam, mu, used = material_arrays(mesh, materials)
    supports = list(supports)
    if not supports:
        raise InputError("no supports given: the model is free to move rigidly")
    fixed, values, per = dirichlet_arrays(space, supports)
    check_restrained(space, fixed)
    t1 = time.perf_counter()
    K = assemble_stiffness(space, lam, mu)
    f = load_vector(space, list(loads))
    t2 = time.perf_counter()
    edges = space.edges if space.order == 2 else None
    contrast = float(np.max(mu) / np.min(mu))
    u, info = solve_system(K, f, fixed, values, space.nodes, method=solver, tol=tol,
                           p2_edges=edges, contrast=contrast)
    t3 = time.perf_counter()
    U = u.reshape(-1, 3)
    R = (K @ u - f)
    R[~fixed] = 0.0
    bary, w = stress_rule(space.order)
    eps_q = strain_at(space, U, bary)
    sig_q = stress_from_strain(eps_q, lam, mu)
    eps = eps_q.mean(axis=1) if space.order == 1 else strain_at(space, U)[:, 0]
    sig = stress_from_strain(eps, lam, mu)
    nodal = nodal_projection(space, sig_q, bary, w, lumped=lumped_projection)
    t4 = time.perf_counter()
    names = []
    for k, s in enumerate(supports):
        nm = s.name or f"support {k + 1}"
        names.append(nm if nm not in names else f"{nm} ({k + 1})")
    sup_r = {}
    for nm, dofs in zip(names, per):
        sel = np.zeros(space.n_dofs, bool)
        sel[dofs] = True
        sup_r[nm] = np.where(sel, R, 0.0).reshape(-1, 3).sum(axis=0)
    res = ElasticityResult(
        mesh=mesh, space=space, displacement=U[: mesh.n_points].copy(), node_displacement=U,
        strain=eps, stress=sig, von_mises=von_mises(sig), principal_stress=principal_stresses(sig),
        nodal_stress=nodal, nodal_von_mises=von_mises(nodal),
        strain_energy=float(0.5 * u @ (K @ u)), reactions=R.reshape(-1, 3),
        support_reactions=sup_r, applied_load=f.reshape(-1, 3).sum(axis=0), materials=used,
        lam=np.asarray(lam), mu=np.asarray(mu), info=info, fixed=fixed, prescribed=values, load=f,
        timings={"setup": t1 - t0, "assembly": t2 - t1, "solve": t3 - t2, "post": t4 - t3},
    )
    for a in (res.displacement, res.node_displacement, res.strain, res.stress, res.von_mises,
              res.principal_stress, res.nodal_stress, res.nodal_von_mises, res.reactions):
        a.flags.writeable = False
    return res


def write_result(result: ElasticityResult, path: str, *, quadratic: bool = False) -> None:
    """Write the result as a ``.vtu`` (or any meshio format) through an atomic rename.

    Point data: ``displacement`` (mm), ``von_mises`` and ``stress`` (nodal, MPa);
    cell data: ``region``, ``von_mises``, ``stress``, ``principal_stress`` (element means,
    MPa), ``strain``. With ``quadratic`` (P2 only) the cells are ``tetra10`` on all nodes
    and only ``displacement`` is written as point data at the mid-edge nodes exactly; the
    nodal stresses there are the P1 interpolation.
    """
    import meshio

    r = result
    sp_ = r.space
    pd = {"displacement": r.displacement, "von_mises": r.nodal_von_mises,
          "stress": r.nodal_stress.reshape(-1, 9)}
    if quadratic and sp_.order == 2:
        pts = sp_.nodes
        e = sp_.edges
        ext = {k: np.vstack([v, 0.5 * (v[e[:, 0]] + v[e[:, 1]])]) if v.ndim == 2 else
               np.r_[v, 0.5 * (v[e[:, 0]] + v[e[:, 1]])] for k, v in pd.items()}
        ext["displacement"] = r.node_displacement
        pd = ext
        cells = [("tetra10", sp_.elements)]
    else:
        pts = r.mesh.points
        cells = [("tetra", r.mesh.tets)]
    cd = {"region": [r.mesh.region], "von_mises": [r.von_mises],
          "stress": [r.stress.reshape(-1, 9)], "principal_stress": [r.principal_stress],
          "strain": [r.strain.reshape(-1, 9)]}
    out = meshio.Mesh(pts, cells, point_data=pd, cell_data=cd)
    with atomic_path(path) as tmp:
        meshio.write(tmp, out, file_format=_format_of(str(path)))


def _format_of(path: str) -> str | None:
    return "vtu" if path.lower().endswith(".vtu") else None


def vertex_stress(result: ElasticityResult) -> NDArray[np.float64]:
    """Stress at the vertices: each element's (P2: linear) stress evaluated at the vertex,
    averaged over the tets around it, ``(n_points, 3, 3)``. Sharper than the L2
    projection on boundaries."""
    from slicefem.simulation.post import vertex_average

    return vertex_average(result.space, result.stress_at(np.eye(4)))
