"""Named boundary patches: coverage, orientation, interfaces, caps."""

from __future__ import annotations

import numpy as np
import pytest

from slicefem.mesh import TetMesh, boundary_faces
from slicefem.meshing.patches import boundary_patches, face_owners
from slicefem.simulation import meshgen


def box_mesh(n=(3, 3, 2), size=(1.0, 1.0, 1.0), split_x=None):
    """A structured tet mesh of a box; region 2 where the tet centre has x > split_x."""
    base = meshgen.box_mesh(n, size)
    region = np.ones(base.n_tets, np.int32)
    if split_x is not None:
        region[base.points[base.tets].mean(axis=1)[:, 0] > split_x] = 2
    return TetMesh(base.points, base.tets, region, {1: "enamel", 2: "dentin"})


def _area_normal(mesh, faces):
    p = mesh.points[faces]
    return 0.5 * np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def test_labels_partition_the_outer_surface():
    m = box_mesh(split_x=0.5)
    pat = boundary_patches(m)
    outer, _ = boundary_faces(m.tets)
    labelled = np.concatenate([pat["enamel"], pat["dentin"]])
    assert len(labelled) == len(outer)
    assert {tuple(sorted(f)) for f in labelled} == {tuple(sorted(f)) for f in outer}
    # Outer surface of the unit box: area 6, closed (sum of area vectors 0).
    an = _area_normal(m, labelled)
    assert np.linalg.norm(an, axis=1).sum() == pytest.approx(6.0)
    np.testing.assert_allclose(an.sum(axis=0), 0, atol=1e-12)


def test_outward_orientation_by_divergence():
    m = box_mesh(split_x=0.5)
    pat = boundary_patches(m)
    f = np.concatenate([pat["enamel"], pat["dentin"]])
    p = m.points[f]
    vol = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6
    assert vol == pytest.approx(1.0)


def test_interface_plane_and_orientation():
    m = box_mesh(n=(4, 3, 2), split_x=0.5)
    pat = boundary_patches(m)
    assert set(pat) == {"enamel", "dentin", "enamel/dentin", "bottom", "top"}
    f = pat["enamel/dentin"]
    np.testing.assert_allclose(m.points[f][..., 0], 0.5)
    an = _area_normal(m, f)
    assert np.linalg.norm(an, axis=1).sum() == pytest.approx(1.0)  # the plane x=0.5
    assert (an[:, 0] > 0).all()  # from enamel (x < 0.5) towards dentin
    owner, _ = face_owners(m.tets, f)
    assert (m.region[owner] == 1).all()


def test_caps_are_the_z_planes_and_also_in_label_patches():
    m = box_mesh(split_x=0.5)
    pat = boundary_patches(m)
    for name, z0, sign in (("bottom", 0.0, -1), ("top", 1.0, 1)):
        f = pat[name]
        np.testing.assert_allclose(m.points[f][..., 2], z0)
        an = _area_normal(m, f)
        assert np.linalg.norm(an, axis=1).sum() == pytest.approx(1.0)
        assert (np.sign(an[:, 2]) == sign).all()
        labelled = {tuple(x) for x in np.concatenate([pat["enamel"], pat["dentin"]])}
        assert all(tuple(x) in labelled for x in f)


def test_region_order_sets_interface_name():
    m = box_mesh(n=(4, 2, 2), split_x=0.5)
    swapped = TetMesh(m.points, m.tets, 3 - m.region, {1: "dentin", 2: "enamel"})
    pat = boundary_patches(swapped)
    assert "dentin/enamel" in pat and "enamel/dentin" not in pat
    assert (_area_normal(swapped, pat["dentin/enamel"])[:, 0] < 0).all()


def test_face_owners_reject_inward_faces():
    m = box_mesh()
    f, owner = boundary_faces(m.tets)
    o, loc = face_owners(m.tets, f)
    np.testing.assert_array_equal(o, owner)
    from slicefem.mesh import TET_FACES
    np.testing.assert_array_equal(np.sort(m.tets[o[:, None], TET_FACES[loc]], axis=1),
                                  np.sort(f, axis=1))
    o2, _ = face_owners(m.tets, f[:, ::-1])
    assert (o2 == -1).all()
