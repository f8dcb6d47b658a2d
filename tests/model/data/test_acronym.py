import h5py
import numpy as np
import pytest
import trimesh

from model.data.acronym import (
    contacts_from_mesh,
    load_acronym_object,
    read_acronym_h5,
    write_acronym_h5,
)
from model.data.regions import REGIONS
from model.geometry import HAND_DEPTH, base_to_centre, centre_to_base, grasp_frame


def side_grasps(n, rng, half_width=0.03, height=0.05):
    """Grasp-centre poses across a box of half width ``half_width`` (centred at x=y=0,
    centre at ``height``): approach horizontal, closing along x or y."""
    az = rng.choice([0.0, np.pi / 2, np.pi, 3 * np.pi / 2], size=n)
    approach = -np.stack([np.cos(az), np.sin(az), np.zeros(n)], 1)
    closing = np.stack([-np.sin(az), np.cos(az), np.zeros(n)], 1)
    t = np.tile(np.eye(4), (n, 1, 1))
    t[:, :3, :3] = grasp_frame(approach, closing)
    t[:, :3, 3] = [0, 0, height]
    t[:, 2, 3] += rng.uniform(-0.02, 0.02, size=n)
    return t


def write_real_layout(path, transforms, success, success_dtype):
    """A file as ACRONYM ships them: fixed-length byte string object/file, scalar
    floats, extra flex qualities, no igsf group, no attributes."""
    with h5py.File(path, "w") as f:
        f["object/file"] = np.bytes_("meshes/Mug/10f6e09036350e92b3f21f1137c3c347.obj")
        f["object/scale"] = np.float64(0.0125)
        f["object/mass"] = np.float64(0.31)
        f["object/friction"] = np.float64(1.0)
        f["object/com"] = np.zeros(3)
        f["gripper/type"] = np.bytes_("franka_panda")
        f["gripper/configuration"] = np.full(len(transforms), 0.04)
        f["grasps/transforms"] = transforms.astype(np.float64)
        flex = f.create_group("grasps/qualities/flex")
        flex["object_in_gripper"] = success.astype(success_dtype)
        flex["object_motion_during_shaking_linear"] = np.linspace(0, 1, len(transforms))


@pytest.mark.parametrize("success_dtype", [np.int64, np.float64])
def test_reads_a_file_in_the_real_acronym_layout(tmp_path, success_dtype):
    rng = np.random.default_rng(0)
    centres = side_grasps(20, rng)
    base = centre_to_base(centres)
    success = rng.integers(0, 2, size=20)
    path = tmp_path / "Mug_10f6e09036350e92b3f21f1137c3c347_0.0125.h5"
    write_real_layout(path, base, success, success_dtype)

    gs = read_acronym_h5(path)
    assert len(gs) == 20
    assert gs.object_file == "meshes/Mug/10f6e09036350e92b3f21f1137c3c347.obj"
    assert gs.scale == pytest.approx(0.0125) and gs.mass == pytest.approx(0.31)
    assert gs.gripper == "franka_panda" and gs.complete is None
    assert gs.success.dtype == bool
    np.testing.assert_array_equal(gs.success, success == 1)
    np.testing.assert_allclose(gs.transforms_base, base)
    np.testing.assert_allclose(gs.centres, centres, atol=1e-12)
    # the centre is HAND_DEPTH ahead of the base along the approach axis
    np.testing.assert_allclose(gs.centres[:, :3, 3] - base[:, :3, 3],
                               HAND_DEPTH * base[:, :3, 2], atol=1e-12)
    assert gs.widths is None and gs.contacts is None and gs.contact_regions is None
    assert set(gs.qualities) == {"object_in_gripper", "object_motion_during_shaking_linear"}


def test_contacts_are_recovered_from_the_mesh(tmp_path):
    box = trimesh.creation.box([0.06, 0.06, 0.1])
    box.apply_translation([0, 0, 0.05])
    centres = side_grasps(16, np.random.default_rng(1))
    path = tmp_path / "g.h5"
    write_real_layout(path, centre_to_base(centres), np.ones(16), np.int64)

    gs = read_acronym_h5(path, mesh=box)
    c = gs.contacts
    assert c.shape == (16, 2, 3) and np.all(np.isfinite(c))
    x = centres[:, :3, 0]
    # finger 0 on the +x side of the grasp, both on the box's faces at |coord| = 0.03
    np.testing.assert_allclose(np.einsum("ij,ij->i", c[:, 0] - centres[:, :3, 3], x), 0.03,
                               atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(c[:, 0] - c[:, 1], axis=1), 0.06, atol=1e-9)
    np.testing.assert_allclose(c[..., 2] - centres[:, None, 2, 3], 0.0, atol=1e-9)

    # a grasp whose fingers close on air has no contacts
    away = centres[:1].copy()
    away[0, :3, 3] = [0.5, 0.5, 0.05]
    assert np.all(np.isnan(contacts_from_mesh(away, None, box)))


def test_our_file_round_trips(tmp_path):
    rng = np.random.default_rng(2)
    centres = side_grasps(12, rng)
    base = centre_to_base(centres)
    ok = rng.integers(0, 2, size=12)
    extras = {
        "widths": rng.uniform(0.01, 0.08, 12),
        "contacts": rng.normal(size=(12, 2, 3)),
        "contact_regions": rng.integers(0, len(REGIONS), size=(12, 2)),
        "touched_regions": rng.integers(0, len(REGIONS), size=(12, 2)),
    }
    path = write_acronym_h5(tmp_path / "grasps.h5", base, ok, object_file="mug_0001",
                            mass=0.25, friction=0.6, extras=extras, complete=False)
    with h5py.File(path, "r") as f:
        assert f["grasps/transforms"].dtype == np.float64
        assert f["grasps/qualities/flex/object_in_gripper"].shape == (12,)
        assert list(f.attrs["region_names"]) == list(REGIONS)
        assert f["grasps/igsf/contact_regions"].dtype == np.int8
        assert f["gripper/type"][()] == b"panda"

    gs = read_acronym_h5(path)
    assert gs.complete is False and gs.object_file == "mug_0001"
    assert gs.mass == pytest.approx(0.25) and gs.friction == pytest.approx(0.6)
    np.testing.assert_allclose(base_to_centre(gs.transforms_base), centres, atol=1e-12)
    np.testing.assert_array_equal(gs.success, ok == 1)
    np.testing.assert_allclose(gs.widths, extras["widths"])
    np.testing.assert_allclose(gs.contacts, extras["contacts"])
    np.testing.assert_array_equal(gs.contact_regions, extras["contact_regions"])
    np.testing.assert_array_equal(gs.touched_regions, extras["touched_regions"])


def test_region_indices_follow_the_stored_names(tmp_path):
    base = centre_to_base(side_grasps(2, np.random.default_rng(0)))
    path = write_acronym_h5(tmp_path / "g.h5", base, np.array([1, 0]), object_file="x",
                            mass=1.0, friction=1.0,
                            extras={"contact_regions": np.array([[0, 1], [2, 0]])})
    with h5py.File(path, "r+") as f:  # a file written under an older vocabulary
        f.attrs["region_names"] = np.array(["body", "handle", "lid"], dtype=h5py.string_dtype())
    gs = read_acronym_h5(path)
    body, handle = REGIONS.index("body"), REGIONS.index("handle")
    np.testing.assert_array_equal(gs.contact_regions, [[body, handle], [-1, body]])


def test_writer_rejects_bad_input(tmp_path):
    good = centre_to_base(side_grasps(3, np.random.default_rng(0)))
    kw = dict(object_file="x", mass=1.0, friction=1.0)
    with pytest.raises(ValueError, match="M, 4, 4"):
        write_acronym_h5(tmp_path / "a.h5", good[:, :3], np.ones(3), **kw)
    with pytest.raises(ValueError, match="only 0 and 1"):
        write_acronym_h5(tmp_path / "a.h5", good, np.array([0, 1, 2]), **kw)
    with pytest.raises(ValueError, match="rows"):
        write_acronym_h5(tmp_path / "a.h5", good, np.ones(3), extras={"widths": np.ones(2)}, **kw)
    bad = good.copy()
    bad[0, :3, :3] *= 2
    with pytest.raises(ValueError, match="rotation"):
        write_acronym_h5(tmp_path / "a.h5", bad, np.ones(3), **kw)
    assert not (tmp_path / "a.h5").exists()


def test_load_acronym_object_scales_the_mesh(tmp_path):
    mesh_dir = tmp_path / "root" / "meshes" / "Mug"
    mesh_dir.mkdir(parents=True)
    trimesh.creation.box([2.0, 2.0, 4.0]).export(mesh_dir / "10f6e09036350e92b3f21f1137c3c347.obj")
    path = tmp_path / "g.h5"
    write_real_layout(path, centre_to_base(side_grasps(2, np.random.default_rng(0))),
                      np.ones(2), np.int64)
    mesh = load_acronym_object(path, tmp_path / "root")
    np.testing.assert_allclose(mesh.extents, [0.025, 0.025, 0.05])
    with pytest.raises(FileNotFoundError, match="tried"):
        load_acronym_object(path, tmp_path / "elsewhere")
