"""Antipodal sampling, the PyBullet physics check and the label writer, on cylinders."""
import json
import os

import h5py
import numpy as np
import pytest
import trimesh

from model.data.antipodal import GraspCandidates, sample_antipodal
from model.data.mesh import LabelledObject
from model.data.regions import NO_REGION, REGION_INDEX, REGIONS
from model.geometry import HAND_DEPTH, base_to_centre, grasp_frame
from model.gripper import PandaHand

pybullet = pytest.importorskip("pybullet")
coacd = pytest.importorskip("coacd")

from model.data import physics  # noqa: E402
from model.data.labels import LABEL_VERSION, is_complete, label_object, perturbed_candidates  # noqa: E402


def cylinder(radius=0.025, height=0.1, mass=0.2, friction=0.8, sections=48) -> LabelledObject:
    """A solid cylinder standing on z = 0: side = body, top = rim, bottom = base."""
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    m.apply_translation([0, 0, height / 2])
    nz = m.face_normals[:, 2]
    reg = np.full(len(m.faces), REGION_INDEX["body"])
    reg[nz > 0.9] = REGION_INDEX["rim"]
    reg[nz < -0.9] = REGION_INDEX["base"]
    return LabelledObject(f"cyl_{int(radius * 2000)}mm", "bottle", 0, m, reg, mass, friction)


def side_grasp(z=0.05, approach=(1.0, 0.0, 0.0), closing=(0.0, 1.0, 0.0), offset=(0, 0, 0)):
    t = np.eye(4)
    t[:3, :3] = grasp_frame(np.array(approach), np.array(closing))
    t[:3, 3] = np.array([0.0, 0.0, z]) + np.asarray(offset, float)
    return t


@pytest.fixture(scope="module")
def hand():
    return PandaHand()


@pytest.fixture(scope="module")
def small():
    return cylinder()


@pytest.fixture(scope="module")
def small_grasps(small, hand):
    return sample_antipodal(small, 120, np.random.default_rng(0), hand)


@pytest.fixture(scope="module")
def small_folder(small, tmp_path_factory):
    folder = tmp_path_factory.mktemp("objects") / "cyl_0001"
    small.save(folder)
    return folder


# ------------------------------------------------------------------ antipodal
def test_small_cylinder_grasps_are_antipodal_frames(small_grasps):
    g = small_grasps
    assert isinstance(g, GraspCandidates) and len(g) == 120
    assert g.transforms.shape == (120, 4, 4) and g.contacts.shape == (120, 2, 3)
    assert g.widths.shape == (120,) and g.contact_regions.shape == (120, 2)
    r = g.transforms[:, :3, :3]
    assert np.allclose(np.swapaxes(r, 1, 2) @ r, np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(r), 1.0)
    assert np.allclose(g.transforms[:, 3], [0, 0, 0, 1])
    # Across the 5 cm body: the 48-gon's face-to-face distance, 2 r cos(pi / 48).
    assert np.allclose(g.widths, 0.05 * np.cos(np.pi / 48), atol=1e-3)
    # Side grasps close horizontally, through the axis (within half a facet: rays leave
    # a flat facet along its normal); the centre is the midpoint.
    assert np.abs(r[:, 2, 0]).max() < 1e-6
    assert np.allclose(g.transforms[:, :2, 3], 0.0, atol=0.025 * np.sin(np.pi / 48) + 1e-4)
    assert np.allclose(g.contacts.mean(axis=1), g.transforms[:, :3, 3])
    # Contact 0 is on the +x side of the centre.
    side = np.einsum("mi,mi->m", g.contacts[:, 0] - g.transforms[:, :3, 3], r[:, :, 0])
    assert np.all(side > 0)
    assert np.all(g.contact_regions == REGION_INDEX["body"])
    assert np.allclose(base_to_centre(g.base_transforms), g.transforms)


def test_small_cylinder_grasps_are_collision_free_and_above_table(small, small_grasps, hand):
    g = small_grasps
    assert not hand.collides_with_mesh(g.transforms, small.mesh).any()
    dense = trimesh.sample.sample_surface_even(small.mesh, 5000, seed=1)[0]
    assert not hand.collides_with_points(g.transforms, dense, margin=0.0).any()
    assert np.all(hand.lowest_z(g.transforms) >= 0.0)
    # Approaches vary (several rolls per pair), none from straight below.
    approach = g.transforms[:, :3, 2]
    assert approach[:, 2].max() < 0.9 and np.ptp(approach[:, 2]) > 0.5


def test_sampling_is_deterministic(small, hand):
    a = sample_antipodal(small, 30, np.random.default_rng(5), hand)
    b = sample_antipodal(small, 30, np.random.default_rng(5), hand)
    c = sample_antipodal(small, 30, np.random.default_rng(6), hand)
    assert np.array_equal(a.transforms, b.transforms)
    assert np.array_equal(a.contacts, b.contacts)
    assert not np.array_equal(a.transforms, c.transforms)


def test_wide_cylinder_has_no_grasp_across_the_body(hand):
    wide = cylinder(radius=0.06, height=0.1)
    g = sample_antipodal(wide, 100, np.random.default_rng(0), hand, max_draws=3000)
    assert len(g) == 0
    assert g.transforms.shape == (0, 4, 4)


def test_sampler_never_exceeds_the_opening(hand):
    # A short wide disc: top-to-bottom fits (6 cm) but only with a finger under the table.
    disc = cylinder(radius=0.06, height=0.06)
    g = sample_antipodal(disc, 50, np.random.default_rng(0), hand, max_draws=2000)
    assert len(g) == 0
    free = sample_antipodal(disc, 50, np.random.default_rng(0), hand, max_draws=2000, table_z=None)
    assert len(free) > 0 and np.all(free.widths <= 0.08)
    assert np.allclose(free.widths, 0.06, atol=1e-3)


# ----------------------------------------------------------- region mapping
def test_touched_regions_from_contacts():
    f = physics.touched_regions_from_contacts
    assert f([], [], []).tolist() == [NO_REGION, NO_REGION]
    body, rim, handle = REGION_INDEX["body"], REGION_INDEX["rim"], REGION_INDEX["handle"]
    out = f([0, 0, 0, 1], [body, rim, rim, handle], [5.0, 1.0, 1.0, 0.0])
    assert out.tolist() == [body, handle]  # force wins over the number of points
    assert f([1, 1], [rim, body]).tolist()[0] == NO_REGION
    with pytest.raises(ValueError):
        f([0], [1, 2])


def test_pieces_file_round_trip(tmp_path):
    a = trimesh.creation.box([0.02, 0.02, 0.02])
    b = trimesh.creation.icosphere(subdivisions=1, radius=0.01)
    pieces = [(a.vertices, a.faces), (b.vertices, b.faces)]
    path = physics.write_pieces_obj(pieces, tmp_path / "c.obj")
    back = physics.read_pieces_obj(path)
    assert len(back) == 2
    assert np.allclose(back[0][0], a.vertices, atol=1e-6) and np.array_equal(back[1][1], b.faces)


def test_convex_pieces_cached(small, small_folder):
    path = physics.convex_pieces(small, small_folder)
    assert path == small_folder / physics.COLLISION_FILE and path.is_file()
    pieces = physics.read_pieces_obj(path)
    assert len(pieces) >= 1
    vol = sum(trimesh.Trimesh(v, f).convex_hull.volume for v, f in pieces)
    assert vol == pytest.approx(small.mesh.volume, rel=0.1)
    mtime = path.stat().st_mtime_ns
    assert physics.convex_pieces(small, small_folder) == path
    assert path.stat().st_mtime_ns == mtime  # reused, not recomputed


# ------------------------------------------------------------------ physics
def test_hand_urdf_frame_in_pybullet():
    """The floating hand's base pose is the hand base and its fingers open along grasp x."""
    p = pybullet
    cid = p.connect(p.DIRECT)
    try:
        hand = p.loadURDF(str(physics.hand_urdf_path()), physicsClientId=cid)
        t = side_grasp(z=0.3, approach=(0.0, 0.6, -0.8), closing=(1.0, 0.0, 0.0))
        from model.gripper import urdf_hand_pose

        pos, orn = urdf_hand_pose(t)
        p.resetBasePositionAndOrientation(hand, pos.tolist(), orn.tolist(), physicsClientId=cid)
        got = np.array(p.getBasePositionAndOrientation(hand, physicsClientId=cid)[0])
        assert np.allclose(got, t[:3, 3] - HAND_DEPTH * t[:3, 2], atol=1e-6)
        names = {p.getJointInfo(hand, j, physicsClientId=cid)[1].decode(): j
                 for j in range(p.getNumJoints(hand, physicsClientId=cid))}
        for name, sign in (("panda_finger_joint1", 1.0), ("panda_finger_joint2", -1.0)):
            j = names[name]
            p.resetJointState(hand, j, 0.04, physicsClientId=cid)
            link = np.array(p.getLinkState(hand, j, computeForwardKinematics=True,
                                           physicsClientId=cid)[4])
            local = t[:3, :3].T @ (link - t[:3, 3])
            assert np.allclose(local, [sign * 0.04, 0.0, physics.FINGER_JOINT_Z - HAND_DEPTH],
                               atol=1e-6)
    finally:
        p.disconnect(cid)


def test_grasp_across_small_cylinder_holds_and_air_grasp_fails(small, small_folder):
    pieces = physics.convex_pieces(small, small_folder)
    good = side_grasp(z=0.05)
    tilted = side_grasp(z=0.06, approach=(0.0, -0.7, -0.7), closing=(1.0, 0.0, 0.0))
    air = side_grasp(z=0.05, offset=(0.1, 0.0, 0.0))
    res = physics.verify_grasps(small, pieces, np.stack([good, tilted, air]), seed=0)
    assert res.object_in_gripper.tolist() == [True, True, False]
    body = REGION_INDEX["body"]
    assert res.touched_regions[:2].tolist() == [[body, body], [body, body]]
    assert res.touched_regions[2].tolist() == [NO_REGION, NO_REGION]
    assert res.widths[0] == pytest.approx(0.05, abs=0.004)
    assert np.isnan(res.contacts[2]).all()
    # Finger 0 (+x) touched the +x side of the cylinder.
    x = good[:3, 0]
    assert (res.contacts[0, 0] - good[:3, 3]) @ x > 0.02
    # Deterministic for a seed.
    again = physics.verify_grasps(small, pieces, np.stack([good, tilted, air]), seed=0)
    assert np.array_equal(again.object_in_gripper, res.object_in_gripper)


def test_slippery_cylinder_falls(small_folder):
    slippery = cylinder(friction=0.02, mass=0.5)
    pieces = physics.convex_pieces(slippery, small_folder)  # same shape: cached pieces
    res = physics.verify_grasps(slippery, pieces, side_grasp(z=0.05)[None], seed=0)
    assert not res.object_in_gripper[0]


def test_sim_config_validates():
    with pytest.raises(ValueError, match="grip_force"):
        physics.SimConfig(grip_force=0)
    with pytest.raises(ValueError, match="shake_time"):
        physics.SimConfig(shake_time=-1)


# ------------------------------------------------------------------- labels
def test_label_object_writes_acronym_layout(small_folder):
    summary = label_object(small_folder, n_candidates=40, seed=0, max_verify=24)
    assert not summary.skipped
    # 24 antipodal + 16 near misses (one whose open hand collides is replaced by another).
    assert summary.n_verified == 24 and summary.n_candidates == 40
    assert summary.positive_rate > 0
    path = small_folder / "grasps.h5"
    assert summary.path == path
    with h5py.File(path, "r") as f:
        assert f.attrs["complete"]
        names = [n.decode() if isinstance(n, bytes) else n for n in f.attrs["region_names"]]
        assert names == list(REGIONS)
        file_ = f["object/file"][()]
        assert (file_.decode() if isinstance(file_, bytes) else file_) == "cyl_0001/object.json"
        assert float(f["object/scale"][()]) == 1.0
        assert float(f["object/mass"][()]) == pytest.approx(0.2)
        assert float(f["object/friction"][()]) == pytest.approx(0.8)
        gt = f["gripper/type"][()]
        assert (gt.decode() if isinstance(gt, bytes) else gt) == "panda"
        t = f["grasps/transforms"][()]
        ok = f["grasps/qualities/flex/object_in_gripper"][()]
        assert t.shape == (24, 4, 4) and ok.shape == (24,)
        assert ok.sum() == summary.n_positive
        assert f["grasps/igsf/widths"].shape == (24,)
        assert f["grasps/igsf/contacts"].shape == (24, 2, 3)
        assert f["grasps/igsf/contact_regions"].dtype == np.int8
        assert f["grasps/igsf/touched_regions"].shape == (24, 2)
        contacts = f["grasps/igsf/contacts"][()]
        # The shared success rule's measurements, and the rule itself.
        held = f["grasps/igsf/held"][()].astype(bool)
        rise, hand_rise = f["grasps/igsf/rise"][()], f["grasps/igsf/hand_rise"][()]
        turn = f["grasps/igsf/turn_deg"][()]
        rule = json.loads(f.attrs["igsf_success_rule"])
        assert held.shape == rise.shape == hand_rise.shape == turn.shape == (24,)
        assert rule["level_fraction"] == 0.95 and rule["max_turn_deg"] == 20.0
        level = held & (rise >= rule["level_fraction"] * hand_rise) & (turn <= rule["max_turn_deg"])
        np.testing.assert_array_equal(ok.astype(bool), level)
        assert np.all(turn >= 0) and np.all(hand_rise[held] > 0.09)  # lifted 0.1 m
        assert int(f.attrs["igsf_label_version"]) == LABEL_VERSION == 5
        # The harness's physics: 40 N, the object on a table, no shake.
        sim = json.loads(f.attrs["igsf_sim_config"])
        assert sim["grip_force"] == 40.0 and sim["table"] is True
        assert sim["shake_translation"] == sim["shake_rotation"] == 0.0
    # Stored in the hand-base convention: the centre is HAND_DEPTH along the approach.
    centres = base_to_centre(t)[:, :3, 3]
    assert np.allclose(centres, contacts.mean(axis=1), atol=1e-6)
    # Resumable: a complete file is not labelled again.
    again = label_object(small_folder, n_candidates=40, seed=0, max_verify=24)
    assert again.skipped and again.n_verified == 24 and again.n_positive == summary.n_positive
    # ...unless the object was regenerated after it.
    meta = small_folder / "object.json"
    old = meta.stat()
    later = path.stat().st_mtime + 10
    os.utime(meta, (later, later))
    try:
        assert not is_complete(path)
    finally:
        os.utime(meta, ns=(old.st_atime_ns, old.st_mtime_ns))
    assert is_complete(path)


def test_near_misses_are_collision_free_turned_copies(small, small_grasps, hand):
    rng = np.random.default_rng(3)
    near = perturbed_candidates(small, small_grasps, 30, rng, hand)
    assert 0 < len(near) <= 30
    assert not hand.collides_with_mesh(near.transforms, small.mesh).any()
    r = near.transforms[:, :3, :3]
    np.testing.assert_allclose(r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), r.shape),
                               atol=1e-9)
    # Each is turned away from every antipodal source frame (by at least the 5° minimum
    # unless the symmetric twin is closer) or shifted.
    src = small_grasps.transforms
    d = np.linalg.norm(near.transforms[:, None, :3, 3] - src[None, :, :3, 3], axis=2).min(1)
    assert (d > 1e-6).all()
    # Recovered contacts lie on the surface where a finger met it.
    hit = np.isfinite(near.contacts).all(axis=2)
    radial = np.linalg.norm(near.contacts[hit][:, :2], axis=1)
    assert np.all(np.isclose(radial, 0.025, atol=2e-3) | (near.contacts[hit][:, 2] > 0.099)
                  | (near.contacts[hit][:, 2] < 1e-3))


def test_region_boost_draws_the_boosted_region_more_often(small):
    from model.data.antipodal import _surface_samples

    rim = small.face_regions == REGION_INDEX["rim"]
    share = small.mesh.area_faces[rim].sum() / small.mesh.area_faces.sum()
    weights = np.where(rim, 5.0, 1.0)
    _, plain = _surface_samples(small.mesh, 20000, np.random.default_rng(0))
    _, boosted = _surface_samples(small.mesh, 20000, np.random.default_rng(0), weights)
    assert np.mean(rim[plain]) == pytest.approx(share, abs=0.01)
    assert np.mean(rim[boosted]) == pytest.approx(5 * share / (5 * share + 1 - share), abs=0.01)
    with pytest.raises(ValueError, match="region_boost"):
        sample_antipodal(small, 10, np.random.default_rng(0), region_boost={"rim": 0.0})
