"""Voxelisation: contour stacks to signed distances, tet meshes to labels, FE fields to grids."""

from __future__ import annotations

import numpy as np
import pytest
from rendering_helpers import box_mesh

from slicefem.contours import ContourStack
from slicefem.mesh import TetMesh
from slicefem.rendering.voxelize import (
    label_volume_from_mesh,
    locate_in_tets,
    resample_field,
    signed_distance_volume,
)


def _circle(r, n=128):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.c_[r * np.cos(t), r * np.sin(t)]


def test_signed_distance_of_a_cylinder_stack():
    z = np.array([0.0, 2.0, 4.0])
    stack = ContourStack.from_arrays(z, [[_circle(5.0)], [_circle(5.0)], [_circle(5.0)]],
                                     units="mm")
    sdf = signed_distance_volume(stack, 0.25)
    assert sdf.name == "signed_distance"
    X, Y, Z = np.meshgrid(*[sdf.axis_coordinates(a) for a in range(3)], indexing="ij")
    r = np.hypot(X, Y)
    mid = (Z > 0.5) & (Z < 3.5)
    exact = r - 5.0
    near = mid & (np.abs(exact) < 2.0)
    assert np.abs(sdf.values[near] - exact[near]).max() < 0.3      # pixel-level accuracy
    assert (sdf.values[mid & (r < 4.5)] < 0).all() and (sdf.values[mid & (r > 5.5)] > 0).all()
    assert (sdf.values[Z < -0.3] > 0).all() and (sdf.values[Z > 4.3] > 0).all()


def test_signed_distance_interpolates_between_slices():
    # radius 4 at z=0 and 6 at z=2: half-way the zero level sits at radius ~5
    stack = ContourStack.from_arrays(np.array([0.0, 2.0]), [[_circle(4.0)], [_circle(6.0)]],
                                     units="mm")
    sdf = signed_distance_volume(stack, 0.1)
    k = int(np.argmin(np.abs(sdf.axis_coordinates(2) - 1.0)))
    xs = sdf.axis_coordinates(0)
    j = int(np.argmin(np.abs(sdf.axis_coordinates(1))))
    prof = sdf.values[:, j, k]
    right = xs > 0
    zero = xs[right][np.argmin(np.abs(prof[right]))]
    assert zero == pytest.approx(5.0, abs=0.15)


def test_label_volume_counts_match_the_volume():
    mesh = box_mesh((0, 0, 0), (2, 1, 1), n=5)
    region = (mesh.points[mesh.tets].mean(1)[:, 0] > 1.0).astype(np.int32) + 1
    mesh = TetMesh(mesh.points, mesh.tets, region, {1: "left", 2: "right"})
    lab = label_volume_from_mesh(mesh, 0.05)
    assert lab.meta["label_names"] == {1: "left", 2: "right"}
    # every grid point of the closed box is inside: (41 * 21 * 21) points
    assert (lab.values > 0).sum() == 41 * 21 * 21
    xs = lab.axis_coordinates(0)
    assert (lab.values[xs < 0.99] == 1).all() and (lab.values[xs > 1.01] == 2).all()


def test_resampled_point_field_is_exact_for_linear_fields():
    mesh = box_mesh((-1, -1, -1), (1, 1, 1), n=4)
    f = 2.0 * mesh.points[:, 0] - mesh.points[:, 1] + 0.5 * mesh.points[:, 2] + 3.0
    mesh = mesh.with_data(point_data={"lin": f})
    vals, mask = resample_field(mesh, "lin", 0.1, margin=0.3)
    X, Y, Z = np.meshgrid(*[vals.axis_coordinates(a) for a in range(3)], indexing="ij")
    inside = mask.values.astype(bool)
    expect = 2 * X - Y + 0.5 * Z + 3.0
    assert inside.sum() == 21 ** 3
    np.testing.assert_allclose(vals.values[inside], expect[inside], atol=1e-10)
    assert (vals.values[~inside] == 0).all()
    assert (np.abs(X[~inside]).max() > 1.0)


def test_resampled_cell_field_and_vector_magnitude():
    mesh = box_mesh(n=3)
    mesh = mesh.with_data(point_data={"u": np.tile([3.0, 4.0, 0.0], (mesh.n_points, 1))})
    vals, _ = resample_field(mesh, "u", 0.25)
    np.testing.assert_allclose(vals.values, 5.0)
    cid, mask = resample_field(mesh, "cell_id", 0.25)
    tet, _ = locate_in_tets(mesh, cid.origin, cid.spacing, cid.shape)
    assert np.array_equal(cid.values[mask.values == 1], tet[mask.values == 1].astype(float))
    with pytest.raises(ValueError, match="not on the mesh"):
        resample_field(mesh, "nope", 0.5)
