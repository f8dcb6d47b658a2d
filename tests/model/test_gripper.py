import numpy as np
import pytest
import trimesh

from model.geometry import HAND_DEPTH, MAX_OPENING, base_to_centre, centre_to_base, grasp_frame
from model.geometry import random_rotations
from model.gripper import (
    FINGER_JOINT_Z,
    PandaHand,
    R_GRASP_HAND,
    grasp_from_urdf_hand,
    urdf_hand_pose,
)


@pytest.fixture(scope="module")
def hand():
    return PandaHand()


def _pose(centre, approach=(0, 0, -1), closing=(1, 0, 0)):
    t = np.eye(4)
    t[:3, :3] = grasp_frame(np.array(approach, float), np.array(closing, float))
    t[:3, 3] = centre
    return t


def _random_poses(m, rng, spread=0.03):
    t = np.tile(np.eye(4), (m, 1, 1))
    t[:, :3, :3] = random_rotations(m, rng)
    t[:, :3, 3] = rng.normal(size=(m, 3)) * spread
    return t


def _brute_force(hand, poses, points, width, margin):
    """Every point against every part's full hull, no culling."""
    local = (points[None] - poses[:, None, :3, 3]) @ poses[:, :3, :3]
    out = np.zeros(len(poses), bool)
    for hull, sign in zip(hand._hulls, hand._open_sign, strict=True):
        q = local - np.array([sign * width, 0, 0])
        out |= np.all(q @ hull.A.T + hull.b <= margin, axis=-1).any(axis=1)
    return out


def test_parts_in_grasp_frame(hand):
    parts = hand.part_meshes(0.06)
    left, right, palm = parts["left_finger"], parts["right_finger"], parts["hand"]
    # Pads face each other across the closing axis at +-width/2 and straddle the centre.
    assert left.bounds[0, 0] == pytest.approx(0.03, abs=5e-4)
    assert right.bounds[1, 0] == pytest.approx(-0.03, abs=5e-4)
    assert left.bounds[0, 2] < 0 < left.bounds[1, 2]
    assert abs(left.bounds[:, 1]).max() < 0.012
    # The palm lies behind the centre, its back face at the hand base.
    assert palm.bounds[1, 2] < -0.03
    assert palm.bounds[0, 2] < -HAND_DEPTH
    assert len(hand.meshes(0.06).faces) == sum(len(p.faces) for p in parts.values())


def test_centre_base_round_trip_and_offset():
    rng = np.random.default_rng(1)
    t = _random_poses(20, rng)
    base = centre_to_base(t)
    assert np.allclose(base_to_centre(base), t)
    behind = t[:, :3, 3] - base[:, :3, 3]
    assert np.allclose(np.linalg.norm(behind, axis=1), HAND_DEPTH)
    assert np.allclose(np.einsum("mi,mi->m", behind, t[:, :3, 2]), HAND_DEPTH)


def test_urdf_hand_pose_axes_and_round_trip():
    rng = np.random.default_rng(2)
    t = _random_poses(10, rng)
    pos, quat = urdf_hand_pose(t)
    assert pos.shape == (10, 3) and quat.shape == (10, 4)
    assert np.allclose(np.linalg.norm(quat, axis=1), 1.0)
    assert np.allclose(pos, centre_to_base(t)[:, :3, 3])
    assert np.allclose(grasp_from_urdf_hand(pos, quat), t)
    # The fingers slide along the hand link's y, which must be the grasp's closing x.
    r_hand = t[:, :3, :3] @ R_GRASP_HAND
    assert np.allclose(r_hand[:, :, 1], t[:, :3, 0])
    assert np.allclose(r_hand[:, :, 0], -t[:, :3, 1])
    p1, q1 = urdf_hand_pose(t[0])
    assert p1.shape == (3,) and q1.shape == (4,)


def test_hand_inside_box_collides_far_box_does_not(hand):
    box = trimesh.creation.box([0.1, 0.1, 0.1])
    inside = _pose([0, 0, 0.0])  # centre in the box: the fingers cut through its faces
    far = _pose([0.5, 0.5, 0.5])
    between = _pose([0, 0, 0])
    small = trimesh.creation.box([0.03, 0.03, 0.03])  # fits between the open fingers
    poses = np.stack([inside, far])
    assert hand.collides_with_mesh(poses, box).tolist() == [True, False]
    pts = trimesh.sample.sample_surface(box, 3000, seed=0)[0]
    assert hand.collides_with_points(poses, pts, margin=0.0).tolist() == [True, False]
    # A 3 cm cube held by the open hand touches nothing; closed to 2 cm it collides.
    assert not hand.collides_with_mesh(between, small)[0]
    assert hand.collides_with_mesh(between, small, width=0.02)[0]
    small_pts = trimesh.sample.sample_surface(small, 3000, seed=0)[0]
    assert not hand.collides_with_points(between, small_pts, margin=0.0)[0]
    assert hand.collides_with_points(between, small_pts, width=0.02, margin=0.0)[0]


def test_mesh_and_point_queries_agree(hand):
    rng = np.random.default_rng(3)
    cyl = trimesh.creation.cylinder(radius=0.025, height=0.1, sections=48)
    poses = _random_poses(60, rng, spread=0.05)
    mesh_hit = hand.collides_with_mesh(poses, cyl)
    dense = trimesh.sample.sample_surface_even(cyl, 20000, seed=0)[0]
    point_hit = hand.collides_with_points(poses, dense, margin=0.0)
    assert 0 < mesh_hit.sum() < len(poses)
    assert np.mean(mesh_hit == point_hit) >= 0.95
    assert not np.any(point_hit & ~mesh_hit)  # a point inside a part is a real contact


@pytest.mark.parametrize("width,margin", [(0.08, 0.002), (0.03, 0.0), (0.05, 0.01)])
def test_points_query_matches_brute_force(hand, width, margin):
    rng = np.random.default_rng(4)
    poses = _random_poses(50, rng, spread=0.04)
    pts = rng.normal(size=(700, 3)) * 0.05
    fast = hand.collides_with_points(poses, pts, width=width, margin=margin, chunk=7)
    assert np.array_equal(fast, _brute_force(hand, poses, pts, width, margin))


def test_points_query_per_pose_widths(hand):
    pose = _pose([0, 0, 0])
    pts = np.array([[0.02, 0.0, 0.0]])  # 2 cm along the closing axis
    poses = np.stack([pose, pose])
    hit = hand.collides_with_points(poses, pts, width=np.array([0.08, 0.04]), margin=0.0)
    assert hit.tolist() == [False, True]
    assert hand.collides_with_points(poses, np.zeros((0, 3))).tolist() == [False, False]


def test_points_between_fingers(hand):
    pose = _pose([0.1, 0.2, 0.3], approach=(1, 0, 0), closing=(0, 1, 0))
    z = pose[:3, 2]
    pts = np.array([pose[:3, 3], pose[:3, 3] - 0.05 * z, pose[:3, 3] + 0.03 * pose[:3, 0],
                    pose[:3, 3] + 0.05 * pose[:3, 0]])
    assert hand.points_between_fingers(pose, pts).tolist() == [True, False, True, False]
    narrow = hand.points_between_fingers(pose, pts, width=0.04)
    assert narrow.tolist() == [True, False, False, False]
    many = hand.points_between_fingers(np.stack([pose, pose]), pts, width=np.array([0.08, 0.04]))
    assert many.shape == (2, 4) and many[1].tolist() == [True, False, False, False]


def test_lowest_z_and_outline(hand):
    top_down = _pose([0, 0, 0.05])  # approach -z: fingertips are the lowest point
    assert hand.lowest_z(top_down)[0] == pytest.approx(0.05 - hand.finger_tip_z, abs=1e-6)
    from_below = _pose([0, 0, 0.05], approach=(0, 0, 1))
    assert hand.lowest_z(from_below)[0] < 0.05 - HAND_DEPTH
    seg = hand.outline(top_down, 0.06)
    assert seg.shape == (4, 2, 3)
    assert seg[0, 0] == pytest.approx([0, 0, 0.05 + HAND_DEPTH])  # the base, up the z axis
    assert {round(v, 6) for v in seg[2:, :, 0].ravel()} == {0.03, -0.03}
    assert hand.outline(np.stack([top_down] * 3)).shape == (3, 4, 2, 3)
    # The palm bar sits where the fingers are mounted, HAND_DEPTH - FINGER_JOINT_Z behind.
    assert seg[1, :, 2] == pytest.approx([0.05 + HAND_DEPTH - FINGER_JOINT_Z] * 2)


def test_widths_are_clipped_to_the_hand(hand):
    pose = _pose([0, 0, 0])
    pts = np.array([[0.045, 0.0, 0.0]])
    # Asking for more than the hand opens behaves as fully open.
    assert hand.collides_with_points(pose, pts, width=0.2, margin=0.0)[0] == \
        hand.collides_with_points(pose, pts, width=MAX_OPENING, margin=0.0)[0]


def test_masks_at_several_openings_match_one_call_per_opening():
    """``points_between_fingers_at`` (one pass over the grasp-frame coordinates, as the
    ranking uses for ``A`` and ``A_c``) gives exactly the masks of separate calls."""
    from model.contacts import contact_affordance

    rng = np.random.default_rng(4)
    hand = PandaHand()
    pts = rng.uniform(-0.05, 0.05, (600, 3))
    poses = np.tile(np.eye(4), (40, 1, 1))
    poses[:, :3, :3] = random_rotations(40, rng)
    poses[:, :3, 3] = rng.uniform(-0.03, 0.03, (40, 3))
    widths = rng.uniform(0.0, 0.08, 40)
    at_w, full = hand.points_between_fingers_at(poses, pts, [widths, None])
    np.testing.assert_array_equal(at_w, hand.points_between_fingers(poses, pts, width=widths))
    np.testing.assert_array_equal(full, hand.points_between_fingers(poses, pts))
    assert full.any() and (at_w <= full).all() and (at_w != full).any()
    tmap = rng.uniform(0, 1, len(pts))
    np.testing.assert_array_equal(contact_affordance(hand, poses, pts, tmap, inside=full),
                                  contact_affordance(hand, poses, pts, tmap))


def _open_cup(radius=0.03, wall=0.004, height=0.08, n=160, rows=24):
    """Points on an open cup's inner and outer walls (no bottom), z up from 0."""
    a, z = np.meshgrid(np.linspace(0, 2 * np.pi, n, endpoint=False), np.linspace(0, height, rows))
    return np.concatenate([np.stack([r * np.cos(a).ravel(), r * np.sin(a).ravel(), z.ravel()], 1)
                           for r in (radius, radius - wall)])


def test_the_parts_argument_limits_the_collision_test(hand):
    palm_only = np.array([[0.0, 0.0, -0.06]])  # inside the palm, far from the fingers
    t = np.eye(4)
    assert hand.collides_with_points(t, palm_only)[0]
    assert not hand.collides_with_points(t, palm_only, parts=(1, 2))[0]
    assert hand.collides_with_points(t, palm_only, parts=(0,))[0]


def test_a_rim_pinch_opens_only_as_far_as_clears_the_wall_and_misses_the_far_rim(hand):
    """On a 6 cm cup's rim, the fully open inner finger reaches across the mouth to the
    far wall; the pre-grasp opening keeps both fingers 1 cm clear of everything."""
    pts = _open_cup(radius=0.03)
    rim = _pose([0.028, 0.0, 0.075])  # top-down, closing across the wall
    assert hand.collides_with_points(rim, pts, width=MAX_OPENING)[0]
    w = hand.pregrasp_openings(rim, pts)[0]
    assert 0.02 <= w < MAX_OPENING
    assert not hand.collides_with_points(rim, pts, width=w, margin=0.0099)[0]
    # one rung narrower would not clear the wall by the clearance
    assert hand.collides_with_points(rim, pts, width=w - 0.01, margin=0.0099, parts=(1, 2))[0]


def test_the_way_in_counts_as_well_as_the_grasp(hand):
    """Points above the grasp, beyond the palm's reach but on the narrow fingers' way in
    (13-14 cm back along the approach, 0.5-2.5 cm off the centre): the full hand misses
    them at the grasp, and the opening is the first rung whose fingers pass them by."""
    grasp = _pose([0.0, 0.0, 0.0])  # top-down: the way in comes from +z
    g = np.meshgrid(np.linspace(0.005, 0.025, 9), np.linspace(-0.01, 0.01, 9), [0.135, 0.14])
    plate = np.stack([a.ravel() for a in g], 1)
    plate = np.concatenate([plate, plate * [-1, 1, 1]])  # on both sides of the centre
    assert not hand.collides_with_points(grasp, plate, width=MAX_OPENING)[0]
    assert hand.pregrasp_openings(grasp, np.zeros((0, 3)))[0] == pytest.approx(0.02)
    w = hand.pregrasp_openings(grasp, plate)[0]
    assert w >= 0.07
    for back in (0.05, 0.1):
        moved = grasp.copy()
        moved[:3, 3] -= back * moved[:3, 2]
        assert not hand.collides_with_points(moved, plate, width=w, margin=0.0099, parts=(1, 2))[0]
    moved = grasp.copy()
    moved[:3, 3] -= 0.1 * moved[:3, 2]
    assert hand.collides_with_points(moved, plate, width=w - 0.01, margin=0.0099, parts=(1, 2))[0]


def test_the_interval_test_agrees_with_the_collision_test(hand):
    """Each rung's verdict equals the fingers' own collision test (grown by the
    clearance) at the grasp and along the way in, on random poses near a cup."""
    from model.gripper import PREGRASP_BACKOFFS

    rng = np.random.default_rng(3)
    pts = _open_cup(radius=0.03)
    poses = _random_poses(40, rng, spread=0.03)
    poses[:, 2, 3] += 0.07
    got = hand.pregrasp_openings(poses, pts)
    for t, w in zip(poses, got, strict=True):
        want = hand.max_opening
        for rung in np.arange(0.02, hand.max_opening - 1e-9, 0.01):
            moved = np.repeat(t[None], len(PREGRASP_BACKOFFS) + 1, axis=0)
            moved[:, :3, 3] -= np.r_[0.0, PREGRASP_BACKOFFS][:, None] * t[:3, 2]
            if not hand.collides_with_points(moved, pts, width=rung, margin=0.01,
                                             parts=(1, 2)).any():
                want = rung
                break
        assert w == pytest.approx(want)
    assert (got < hand.max_opening).any() and (got == hand.max_opening).any()


def test_openings_are_per_pose_on_the_ladder_and_need_no_points(hand):
    pts = _open_cup(radius=0.03)
    poses = np.stack([_pose([0.028, 0.0, 0.075]), _pose([0.0, 0.0, 0.2])])
    w = hand.pregrasp_openings(poses, pts)
    assert w.shape == (2,)
    np.testing.assert_allclose(w[1], 0.02)  # nothing near: the ladder's first rung
    np.testing.assert_allclose(np.round(w / 0.01), w / 0.01, atol=1e-9)
    np.testing.assert_allclose(hand.pregrasp_openings(poses, np.zeros((0, 3))), [0.02, 0.02])
    assert hand.pregrasp_openings(np.zeros((0, 4, 4)), pts).shape == (0,)
