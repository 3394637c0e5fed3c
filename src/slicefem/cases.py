"""The hard-case suite: contour stacks that stress a reconstruction, with their topology.

Each :class:`Case` builds a :class:`~slicefem.contours.ContourStack` from a few parameters and
states what a correct reconstruction looks like: the number of solid components and the
genus (total, or per component). :func:`slicefem.meshing.verify.verify` checks a mesh
against both, plus the properties P1–P12.

=========================  =================================================================
name                       what it stresses
=========================  =================================================================
``cylinder``               identical contours in every slice: identical xy across slices,
                           a regular polygon (cocircular points) — heavy Delaunay degeneracy
``cone``                   scaled contours (shrinking circles)
``offset_circles``         two partly overlapping circles (a shifted disc)
``square_circle``          a 45°-rotated square against a circle (dissimilar contours)
``y_split``                one disc splitting into two (1 → 2): a crotch between slices
``merge``                  two discs merging into one (2 → 1)
``two_to_two``             two discs below, two discs turned by 90° above (2 → 2): a handle
``two_towers``             two disjoint towers (two components)
``annulus``                a tube: genus 1
``cavity``                 a hole that appears and disappears again: a closed cavity
``tooth``                  the tooth phantom, 3 nested labels (enamel ⊃ dentin ⊃ pulp)
``tooth_coarse``           the same with 12 points per contour (coarse polygons, thin layers)
``pixel_mask``             contours traced along pixel edges of a mask: integer coordinates,
                           cocircular points everywhere
``lattice_mask``           marching-squares contours of a label volume with a non-binary
                           voxel size (as from a CT): near-degenerate, not exactly degenerate
``lattice_shift``          marching-squares diamonds moving diagonally by 3 voxels per slice:
                           equal parallel contour edges one above the other (rectangles)
``pixel_gap_cap``          a two-voxel cap over a one-voxel gap between two towers (the CT
                           tooth's top slice)
``fine_contours``          2,000-point contours (the quadratic slab case without interior
                           points)
``thin_slices``            slices 0.001 × the diameter apart
``far_coordinates``        coordinates near 10^6
``single_slice``           a contour present in one slice only (next to a tower)
``near_touching``          two towers with a gap of 10^-4 × the diameter
``mirror_slivers``         a crop of the 100k-point tooth (mirror-symmetric contours): near
                           coplanar, cocircular T22s whose kept sliver needs Steiner points
                           in a middle slice
``mirror_slab``            one slab of the same tooth: a kept sliver whose sub-tets all come
                           out positive (rounding-level volumes, degenerate angles)
=========================  =================================================================

Examples
--------
>>> from slicefem.cases import CASES
>>> case = CASES["y_split"]
>>> stack = case.stack()
>>> stack.n_slices, case.expected_components, case.expected_genus
(4, 1, 0)
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from slicefem.contours import ContourStack

__all__ = ["CASES", "Case", "circle", "nested_random_stack", "pixel_contours", "star_polygon",
           "two_label_stack"]


@dataclass(frozen=True, slots=True)
class Case:
    """One hard case: a stack generator and the topology a correct mesh has.

    Attributes
    ----------
    name : str
    build : callable
        ``build(**params) -> ContourStack``; every parameter has a default.
    expected_components : int
        Number of solid (face-connected) components.
    expected_genus : int or tuple of int
        Total genus, or the genus of each component (sorted).
    notes : str
        What the case stresses and why the topology is what it is.
    slow : bool, default: False
        Heavier than a second or two to reconstruct (tests mark it ``slow``).
    """

    name: str
    build: Callable[..., ContourStack]
    expected_components: int
    expected_genus: int | tuple[int, ...]
    notes: str
    slow: bool = False
    params: dict[str, Any] = field(default_factory=dict)

    def stack(self, **params: Any) -> ContourStack:
        """``build(**{**self.params, **params})``."""
        return self.build(**{**self.params, **params})


# ----------------------------------------------------------------------------- shapes
def circle(r: float = 1.0, n: int = 64, cx: float = 0.0, cy: float = 0.0,
           phase: float = 0.0) -> NDArray[np.float64]:
    """A counter-clockwise regular ``n``-gon inscribed in a circle, ``(n, 2)``."""
    t = phase + np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.c_[cx + r * np.cos(t), cy + r * np.sin(t)]


def star_polygon(radii: Sequence[float], angles: Sequence[float] | None = None,
                 cx: float = 0.0, cy: float = 0.0) -> NDArray[np.float64]:
    """A polygon star-shaped about ``(cx, cy)``: vertex ``i`` at ``radii[i]`` and
    ``angles[i]`` (increasing in ``[0, 2π)``; default evenly spaced), ``(n, 2)``."""
    r = np.asarray(radii, float)
    t = (np.linspace(0.0, 2.0 * np.pi, len(r), endpoint=False) if angles is None
         else np.asarray(angles, float))
    return np.c_[cx + r * np.cos(t), cy + r * np.sin(t)]


def pixel_contours(mask: NDArray[np.bool_], pixel: float = 1.0) -> list[NDArray[np.float64]]:
    """Contours along the pixel edges of a 2D mask: integer multiples of ``pixel``.

    Returns the exterior and hole rings of the union of the pixel squares (collinear
    vertices along straight runs kept, so every point is a grid point), without the
    repeated last point.
    """
    iy, ix = np.nonzero(np.asarray(mask, bool))
    boxes = shapely.box(ix, iy, ix + 1.0, iy + 1.0)
    geom = shapely.union_all(boxes)
    loops = []
    for poly in shapely.get_parts(geom):
        for ring in [poly.exterior, *poly.interiors]:
            c = np.asarray(ring.coords)[:-1]
            loops.append(_grid_densified(c) * pixel)
    return loops


def _grid_densified(c: NDArray[np.float64]) -> NDArray[np.float64]:
    """Insert every integer grid point along axis-parallel edges (pixel contours)."""
    out = []
    for a, b in zip(c, np.roll(c, -1, axis=0)):
        k = int(round(np.abs(b - a).max()))
        if k <= 1:
            out.append(a[None])
        else:
            out.append(a + (b - a) * (np.arange(k)[:, None] / k))
    return np.round(np.concatenate(out))


def nested_random_stack(seed: int, inner: str = "scaled", n_labels: int = 2, *,
                        slices: tuple[int, int] = (3, 8), points: tuple[int, int] = (20, 60)
                        ) -> ContourStack:
    """A random stack of nested labelled contours (seeded, deterministic).

    Per slice a star-shaped outer contour ``r(θ) = 1 + Σ_{k≤4} a_k cos kθ + b_k sin kθ``
    whose coefficients drift smoothly from slice to slice (and whose centre drifts a
    little); inside it, the same contour scaled by 0.4–0.8 about the centre, as a second
    label ("dentin" outer, "pulp" inner). ``inner="rotated"`` turns the inner copy by up
    to ±0.3 rad, ``"shifted"`` moves it by up to 0.05; ``n_labels=3`` adds a third,
    smaller copy ("enamel" ⊃ "dentin" ⊃ "pulp"). Drawn again (same generator) until the
    contours are valid.

    Parameters
    ----------
    seed : int
    inner : {"scaled", "rotated", "shifted"}
    n_labels : {2, 3}
    slices, points : (int, int)
        Ranges (inclusive) of the number of slices and of points per contour.
    """
    if inner not in ("scaled", "rotated", "shifted") or n_labels not in (2, 3):
        raise ValueError(f"inner must be scaled/rotated/shifted and n_labels 2 or 3; got "
                         f"{inner!r}, {n_labels!r}")
    rng = np.random.default_rng(seed)
    names = ("dentin", "pulp") if n_labels == 2 else ("enamel", "dentin", "pulp")
    kk = np.arange(1, 5)[:, None]
    while True:
        ns = int(rng.integers(slices[0], slices[1] + 1))
        n = int(rng.integers(points[0], points[1] + 1))
        a = rng.normal(0, 0.08, 4) + rng.normal(0, 0.03, (ns, 4)).cumsum(0)
        b = rng.normal(0, 0.08, 4) + rng.normal(0, 0.03, (ns, 4)).cumsum(0)
        scales = np.sort(rng.uniform(0.4, 0.8, n_labels - 1))[::-1]
        t = np.linspace(0, 2 * np.pi, n, endpoint=False) + rng.uniform(0, 2 * np.pi / n)
        h = rng.uniform(0.1, 0.5)
        loops = []
        for k in range(ns):
            r = 1 + (a[k][:, None] * np.cos(kk * t) + b[k][:, None] * np.sin(kk * t)).sum(0)
            c = np.array([0.05 * k, 0.0])
            outer = c + np.c_[r * np.cos(t), r * np.sin(t)]
            ring = [outer]
            for sc in scales:
                q = sc * (outer - c)
                if inner == "rotated":
                    th = rng.uniform(-0.3, 0.3)
                    q = q @ np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])
                elif inner == "shifted":
                    q = q + rng.uniform(-0.05, 0.05, 2)
                ring.append(c + q)
            loops.append(ring)
        try:
            return ContourStack.from_arrays(h * np.arange(ns), loops, [list(names)] * ns,
                                            label_order=names,
                                            source=f"case:nested_random:{inner}:{seed}")
        except ValueError:
            continue


def two_label_stack(seed: int) -> ContourStack:
    """A random two-label stack of 3-5 slices (seeded, deterministic): per slice an outer
    star (8-13 points, label "outer") with an inner star of label "inner" in it (60 %),
    or the inner label alone filling the outer star (30 %: it reaches the outside there,
    so the outer label's surfaces touch between slices, as at a tooth's enamel margin),
    or the outer star alone (10 %). Random radii, angles and spacing, drawn again (same
    generator) until the contours are valid. Smaller and rougher than
    :func:`nested_random_stack`, and more often hard for the region repairs.
    """
    rng = np.random.default_rng(seed)
    while True:
        ns, n, m = rng.integers(3, 6), rng.integers(8, 14), rng.integers(5, 12)
        loops, labels = [], []
        for _ in range(ns):
            t = (np.arange(n) + rng.uniform(-0.3, 0.3, n)) * 2 * np.pi / n
            ring, lab = [star_polygon(rng.uniform(0.6, 1.0, n), t)], ["outer"]
            u = rng.random()
            if u < 0.3:
                lab = ["inner"]
            elif u < 0.9:
                ti = (np.arange(m) + rng.uniform(-0.3, 0.3, m) + rng.random()) * 2 * np.pi / m
                ring.append(star_polygon(rng.uniform(0.2, 0.5, m), ti))
                lab.append("inner")
            loops.append(ring)
            labels.append(lab)
        try:
            return ContourStack.from_arrays(rng.uniform(0.1, 0.6) * np.arange(ns), loops,
                                            labels, label_order=("outer", "inner"),
                                            source=f"case:two_label:{seed}")
        except ValueError:
            continue


# ----------------------------------------------------------------------------- builders
def _heights(n: int, h: float, z0: float = 0.0) -> NDArray[np.float64]:
    return z0 + h * np.arange(n)


def _cylinder(n_points: int = 64, n_slices: int = 6, radius: float = 1.0,
              spacing: float = 0.3) -> ContourStack:
    c = circle(radius, n_points)
    return ContourStack.from_arrays(_heights(n_slices, spacing), [[c]] * n_slices,
                                    source="case:cylinder")


def _cone(n_points: int = 64, n_slices: int = 6, radius: float = 1.0, top: float = 0.2,
          spacing: float = 0.3) -> ContourStack:
    r = np.linspace(radius, top, n_slices)
    return ContourStack.from_arrays(_heights(n_slices, spacing),
                                    [[circle(rk, n_points)] for rk in r], source="case:cone")


def _offset_circles(n_points: int = 64, offset: float = 0.8, spacing: float = 0.5,
                    n_slices: int = 3) -> ContourStack:
    loops = [[circle(1.0, n_points, cx=offset * k / max(n_slices - 1, 1))]
             for k in range(n_slices)]
    return ContourStack.from_arrays(_heights(n_slices, spacing), loops,
                                    source="case:offset_circles")


def _square(half: float, per_side: int) -> NDArray[np.float64]:
    s = np.linspace(-half, half, per_side, endpoint=False)
    sq = np.concatenate([np.c_[s, np.full_like(s, -half)], np.c_[np.full_like(s, half), s],
                         np.c_[-s, np.full_like(s, half)], np.c_[np.full_like(s, -half), -s]])
    rot = np.array([[1.0, -1.0], [1.0, 1.0]]) / np.sqrt(2.0)   # 45°
    return sq @ rot.T


def _square_circle(n_points: int = 64, per_side: int = 16, spacing: float = 0.5
                   ) -> ContourStack:
    loops = [[_square(0.9, per_side)], [circle(1.0, n_points)], [_square(0.9, per_side)]]
    return ContourStack.from_arrays(_heights(3, spacing), loops, source="case:square_circle")


def _branches(lower: int, upper: int, n_points: int, spacing: float, rotate: bool = False
              ) -> list[list[NDArray[np.float64]]]:
    def level(k: int, turn: bool) -> list[NDArray[np.float64]]:
        if k == 1:
            return [circle(1.0, n_points)]
        if turn:
            return [circle(0.5, n_points // 2, cy=-0.6), circle(0.5, n_points // 2, cy=0.6)]
        return [circle(0.5, n_points // 2, cx=-0.6), circle(0.5, n_points // 2, cx=0.6)]
    return [level(lower, False)] * 2 + [level(upper, rotate)] * 2


def _y_split(n_points: int = 64, spacing: float = 0.4) -> ContourStack:
    return ContourStack.from_arrays(_heights(4, spacing), _branches(1, 2, n_points, spacing),
                                    source="case:y_split")


def _merge(n_points: int = 64, spacing: float = 0.4) -> ContourStack:
    return ContourStack.from_arrays(_heights(4, spacing), _branches(2, 1, n_points, spacing),
                                    source="case:merge")


def _two_to_two(n_points: int = 64, spacing: float = 0.4) -> ContourStack:
    return ContourStack.from_arrays(_heights(4, spacing),
                                    _branches(2, 2, n_points, spacing, rotate=True),
                                    source="case:two_to_two")


def _two_towers(n_points: int = 48, n_slices: int = 4, spacing: float = 0.4,
                gap: float = 0.5) -> ContourStack:
    cx = 1.0 + gap / 2
    loops = [[circle(1.0, n_points, cx=-cx), circle(1.0, n_points, cx=cx)]] * n_slices
    return ContourStack.from_arrays(_heights(n_slices, spacing), loops,
                                    source="case:two_towers")


def _annulus(n_points: int = 64, n_slices: int = 5, spacing: float = 0.3,
             inner: float = 0.5) -> ContourStack:
    loops = [[circle(1.0, n_points), circle(inner, max(n_points // 2, 8), phase=0.1)]]
    return ContourStack.from_arrays(_heights(n_slices, spacing), loops * n_slices,
                                    source="case:annulus")


def _cavity(n_points: int = 64, spacing: float = 0.3) -> ContourStack:
    disc = [circle(1.0, n_points)]
    holed = [circle(1.0, n_points), circle(0.4, 24, phase=0.05)]
    loops = [disc, disc, holed, holed, disc, disc]
    return ContourStack.from_arrays(_heights(6, spacing), loops, source="case:cavity")


def _tooth(points_per_contour: int | None = None, slice_spacing: float | None = None
           ) -> ContourStack:
    from slicefem import phantoms

    return phantoms.get("tooth").stack(slice_spacing=slice_spacing,
                                       points_per_contour=points_per_contour)


def _pixel_mask(size: int = 40, n_slices: int = 5, spacing: float = 3.0) -> ContourStack:
    yy, xx = np.mgrid[0:size, 0:size] + 0.5
    c = size / 2.0
    loops = []
    for k in range(n_slices):
        # an ellipse drifting and growing a little: the staircases change from slice to slice
        a, b = 0.35 * size + k, 0.28 * size + 0.5 * k
        mask = ((xx - c - 0.5 * k) / a) ** 2 + ((yy - c) / b) ** 2 <= 1.0
        loops.append(pixel_contours(mask))
    return ContourStack.from_arrays(_heights(n_slices, spacing), loops, source="case:pixel_mask")


def _voxel_stack(vol: NDArray, pixel: float, spacing: float, corner: tuple[int, int],
                 name: str) -> ContourStack:
    """The contours of a one-label voxel mask with a CT's voxel size, its first voxel at
    voxel indices ``corner`` from the origin (as in a crop far from the origin), by the
    label-volume reader's marching squares."""
    from slicefem.io.volumes import contours_from_labels
    from slicefem.volume import ImageVolume

    img = ImageVolume(vol, np.array([pixel, pixel, spacing]),
                      np.array([corner[0] * pixel, corner[1] * pixel, 0.0]), "label")
    st = contours_from_labels(img, labels={"tooth": 1})
    return ContourStack.from_arrays(st.z, [s_.loops for s_ in st.slices], source=f"case:{name}")


def _lattice_mask(seed: int = 4, size: int = 20, n_slices: int = 8,
                  pixel: float = 0.9570312, spacing: float = 1.5) -> ContourStack:
    rng = np.random.default_rng(seed)
    x, y = np.mgrid[0:size, 0:size] + 0.5
    vol = np.zeros((size, size, n_slices), np.uint8)
    c = size / 2.0
    for k in range(n_slices):
        cx, cy = c + rng.normal(0, 0.7), c + rng.normal(0, 0.7)
        a, b = 0.3 * size + rng.normal(0, 1), 0.25 * size + rng.normal(0, 1)
        th = rng.uniform(0, np.pi)
        u = (x - cx) * np.cos(th) + (y - cy) * np.sin(th)
        v = -(x - cx) * np.sin(th) + (y - cy) * np.cos(th)
        vol[..., k] = (u / a) ** 2 + (v / b) ** 2 <= 1
    # a CT's voxel size and a region of interest far from the origin, as in a crop
    return _voxel_stack(vol, pixel, spacing, (148, 66), "lattice_mask")


def _lattice_shift(r: float = 5.0, step: int = 3, n_slices: int = 4, pixel: float = 0.4785156,
                   spacing: float = 1.5, centre: tuple[int, int] = (19, 7)) -> ContourStack:
    size = int(max(centre) + step * n_slices + r + 2)
    x, y = np.mgrid[0:size, 0:size] + 0.5
    vol = np.zeros((size, size, n_slices), np.uint8)
    for k in range(n_slices):
        cx, cy = centre[0] - step * k, centre[1] + step * k
        vol[..., k] = np.abs(x - cx) + np.abs(y - cy) <= r
    # the voxel lattice as in a CT crop: where a rectangle rounds to a sliver depends on
    # the absolute voxel indices, so these are fixed
    return _voxel_stack(vol, pixel, spacing, (305, 155), "lattice_shift")


def _pixel_gap_cap(pixel: float = 0.9570312, spacing: float = 1.5, n_below: int = 2
                   ) -> ContourStack:
    vol = np.zeros((7, 6, n_below + 1), np.uint8)
    vol[2, 3, :n_below] = 1          # a lone voxel: a diamond
    vol[4, 2:4, :n_below] = 1        # two voxels across: a hexagon
    vol[3:5, 3, n_below] = 1         # the cap: over the gap and half the hexagon
    return _voxel_stack(vol, pixel, spacing, (153, 71), "pixel_gap_cap")


def _fine_contours(n_points: int = 2000, n_slices: int = 3, spacing: float = 0.3
                   ) -> ContourStack:
    loops = [[circle(1.0 - 0.05 * k, n_points, phase=0.3 * k / n_points)]
             for k in range(n_slices)]
    return ContourStack.from_arrays(_heights(n_slices, spacing), loops,
                                    source="case:fine_contours")


def _thin_slices(n_points: int = 64, n_slices: int = 4, ratio: float = 1e-3) -> ContourStack:
    h = ratio * 2.0                     # the diameter is 2
    loops = [[circle(1.0 - 0.01 * k, n_points)] for k in range(n_slices)]
    return ContourStack.from_arrays(_heights(n_slices, h), loops, source="case:thin_slices")


def _far_coordinates(n_points: int = 48, n_slices: int = 4, offset: float = 1e6,
                     spacing: float = 0.3) -> ContourStack:
    loops = [[circle(1.0 - 0.1 * k, n_points, cx=offset, cy=-offset)] for k in range(n_slices)]
    return ContourStack.from_arrays(_heights(n_slices, spacing, z0=offset), loops,
                                    source="case:far_coordinates")


def _single_slice(n_points: int = 48, spacing: float = 0.4) -> ContourStack:
    tower = circle(1.0, n_points)
    lone = circle(0.5, 24, cx=2.5)
    loops = [[tower], [tower], [tower, lone], [tower], [tower]]
    return ContourStack.from_arrays(_heights(5, spacing), loops, source="case:single_slice")


def _near_touching(n_points: int = 64, n_slices: int = 4, spacing: float = 0.4,
                   ratio: float = 1e-4) -> ContourStack:
    return _two_towers(n_points, n_slices, spacing, gap=ratio * 2.0)


def _stored(name: str) -> Callable[[], ContourStack]:
    """Builder of a case stored as a JSON stack in ``slicefem/data/<name>.json``."""

    def build() -> ContourStack:
        from importlib import resources

        from slicefem.io.contours import stack_from_json

        src = f"data/{name}.json"
        doc = json.loads(resources.files("slicefem").joinpath(src).read_text())
        return stack_from_json(doc, source=f"case:{name} ({src})")

    return build


_NOTES = {
    "two_to_two": "every lower disc overlaps every upper disc, the centre is void in both "
                  "slices: the four links form a loop around it, a handle (genus 1)",
    "cavity": "the hole closes at mid-slab below and above: one component whose surface has "
              "two shells (outer and cavity), both spheres",
    "single_slice": "the lone contour must become a slab of material, never a zero-volume "
                    "sheet (dropping it would lose a section): two components",
    "near_touching": "the gap is 2e-4 of a diameter-2 disc; the towers must stay separate "
                     "(P9) without the gap being closed",
    "lattice_mask": "marching-squares contours of a label volume whose voxel size (a CT's, "
                    "0.9570312) is not a binary fraction: the lattice's exact collinearities "
                    "(diagonal runs above each other in adjacent slices) are broken by "
                    "rounding into near-degeneracies the exact Delaunay keeps as slivers "
                    "(a kept one is broken by Steiner points)",
    "lattice_shift": "L1 discs (diamonds) of radius 5 voxels, each slice's moved by 3 voxels "
                     "along a diagonal: marching squares gives diagonal contour edges, and an "
                     "edge of one slice with its copy in the next spans a rectangle. With the "
                     "InVesalius CT's voxel size (0.4785156, not a binary fraction) rounding "
                     "turns that cyclic quad into a sliver T22 whose two diagonals, both edges "
                     "of the neighbouring tets, would share one mid-slab cut vertex (a contour "
                     "edge of the sliver is split)",
    "mirror_slivers": "slices 23-25 of the tooth phantom at 1205 points per contour, clipped "
                      "to x in [-6, -3], |y| <= 1 (enamel and dentin): the contours are "
                      "mirror-symmetric in y, so two mirror pairs of adjacent slices are an "
                      "isosceles trapezoid, coplanar and cocircular up to rounding; the exact "
                      "Delaunay keeps such slivers, and the ones kept (an edge internal to the "
                      "enamel) get Steiner points that split contour edges of the middle slice",
    "mirror_slab": "slices 22-23 of the tooth phantom at 1205 points per contour, clipped to "
                   "x in [-6, -3.5], |y| <= 0.5: the same mirror trapezoids; a kept "
                   "sliver's sub-tets (volume ~1e-18, dihedral angles 0 and 180 degrees) "
                   "all came out positive, so no Steiner points were added, and the angle "
                   "sums at its collapsed mid-slab quad failed P5/P6 (in the whole tooth "
                   "others were negative once centred, P1): every kept sliver is broken",
    "pixel_gap_cap": "the last slice's hexagon lies over a one-voxel gap between a lone "
                     "voxel and the hexagon it overlaps, its end vertex right above the lone "
                     "voxel's corner: the triangle there takes that corner (another "
                     "component) as apex unless a void point sits in the gap, one voxel "
                     "(under half the slab height) from both: two components, and the cap "
                     "must be whole (P3)",
}


def _case(name: str, build: Callable[..., ContourStack], comps: int,
          genus: int | tuple[int, ...], notes: str, *, slow: bool = False) -> Case:
    return Case(name, build, comps, genus, _NOTES.get(name, notes), slow)


CASES: dict[str, Case] = {c.name: c for c in [
    _case("cylinder", _cylinder, 1, 0, "identical regular 64-gons in 6 slices"),
    _case("cone", _cone, 1, 0, "circles shrinking from radius 1 to 0.2"),
    _case("offset_circles", _offset_circles, 1, 0, "unit discs shifted by 0.4 per slice"),
    _case("square_circle", _square_circle, 1, 0, "45°-rotated square, circle, square"),
    _case("y_split", _y_split, 1, 0, "disc (2 slices) then two discs of radius 0.5 (2 slices)"),
    _case("merge", _merge, 1, 0, "two discs (2 slices) then one disc (2 slices)"),
    _case("two_to_two", _two_to_two, 1, 1, ""),
    _case("two_towers", _two_towers, 2, (0, 0), "two unit discs 0.5 apart in 4 slices"),
    _case("annulus", _annulus, 1, 1, "a tube of radii 1 and 0.5 in 5 slices"),
    _case("cavity", _cavity, 1, 0, ""),
    _case("tooth", _tooth, 1, 0, "phantom molar, 3 labels, ~8k contour points", slow=True),
    Case("tooth_coarse", _tooth, 1, 0, "tooth phantom with 12 points per contour: coarse, "
         "strongly dissimilar polygons between neighbouring slices", True,
         {"points_per_contour": 12}),
    _case("pixel_mask", _pixel_mask, 1, 0, "staircase contours of a drifting ellipse mask"),
    _case("lattice_mask", _lattice_mask, 1, 0, ""),
    _case("lattice_shift", _lattice_shift, 1, 0, ""),
    _case("pixel_gap_cap", _pixel_gap_cap, 2, (0, 0), ""),
    _case("fine_contours", _fine_contours, 1, 0, "three 2,000-point circles", slow=True),
    _case("thin_slices", _thin_slices, 1, 0, "slices 0.002 apart under a diameter of 2"),
    _case("far_coordinates", _far_coordinates, 1, 0, "a cone shifted to x, -y, z ≈ 1e6"),
    _case("single_slice", _single_slice, 2, (0, 0), ""),
    _case("near_touching", _near_touching, 2, (0, 0), ""),
    _case("mirror_slivers", _stored("mirror_slivers"), 1, 0, ""),
    _case("mirror_slab", _stored("mirror_slab"), 1, 0, ""),
]}
