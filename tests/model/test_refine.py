"""Refinement (eqs. 14-16): bounded, toward the centroid, deterministic, never infeasible."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from model.geometry import grasp_frame, rotation_angle_between
from model.gripper import PandaHand
from model.refine import Constraints, RefineParams, bounded_step, refine, task_region, turn_approach


@pytest.fixture(scope="module")
def hand():
    return PandaHand()


def cylinder_cloud(n=1500, r=0.03, h=0.12, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(0, h, n)
    pts = np.c_[r * np.cos(a), r * np.sin(a), z]
    return pts


def side_grasp(z, angle=0.0, r=0.03):
    """A grasp across the cylinder at height z, approaching from direction ``angle``."""
    approach = -np.array([np.cos(angle), np.sin(angle), 0.0])
    closing = np.array([-np.sin(angle), np.cos(angle), 0.0])
    t = np.eye(4)
    t[:3, :3] = grasp_frame(approach, closing)
    t[:3, 3] = [0.0, 0.0, z]
    return t


@given(t=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
       c=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
       eta=st.floats(0.0, 0.2))
@settings(max_examples=200, deadline=None)
def test_bounded_step_never_passes_the_target(t, c, eta):
    t, c = np.asarray(t)[None], np.asarray(c)
    t2 = bounded_step(t, c, eta)[0]
    before, after = np.linalg.norm(c - t[0]), np.linalg.norm(c - t2)
    assert np.linalg.norm(t2 - t[0]) <= eta + 1e-9
    assert after <= before + 1e-9
    assert np.isclose(after, max(before - eta, 0.0), atol=1e-9)


def test_turn_approach_is_bounded_and_a_rotation():
    r = np.stack([side_grasp(0.05, a)[:3, :3] for a in np.linspace(0, 3, 7)])
    d = np.array([0.0, 0.0, -1.0])
    out = turn_approach(r, d, np.deg2rad(20))
    np.testing.assert_allclose(np.linalg.det(out), 1.0, atol=1e-9)
    ang = rotation_angle_between(r, out, symmetric=False)
    assert (ang <= np.deg2rad(20) + 1e-6).all()
    before = np.arccos(np.clip(r[:, :, 2] @ d, -1, 1))
    after = np.arccos(np.clip(out[:, :, 2] @ d, -1, 1))
    assert (after < before).all()


def test_task_region_picks_the_heaviest_cluster():
    pts = cylinder_cloud()
    task = np.zeros(len(pts))
    top = pts[:, 2] > 0.1
    task[top] = 0.9
    task[(pts[:, 2] < 0.02) & (pts[:, 0] > 0)] = 0.6
    region = task_region(pts, task, RefineParams())
    assert region is not None
    assert region.centroid[2] > 0.1
    assert set(region.members.tolist()) <= set(np.nonzero(top)[0].tolist())


def test_refine_moves_toward_the_region_without_passing_it(hand):
    pts = cylinder_cloud()
    task = (pts[:, 2] > 0.09).astype(float)
    params = RefineParams(step=0.02, max_turn_deg=0.0)
    poses = np.stack([side_grasp(0.04, a) for a in (0.0, 1.0, 2.0)])
    cons = Constraints(pts, hand)
    res = refine(poses, np.full(3, 0.9), pts, task, cons, params)
    c = res.region.centroid
    assert res.refined.any()
    for p0, p1, moved in zip(poses, res.poses, res.refined, strict=True):
        d0, d1 = np.linalg.norm(c - p0[:3, 3]), np.linalg.norm(c - p1[:3, 3])
        if moved:
            assert d1 < d0 and np.linalg.norm(p1[:3, 3] - p0[:3, 3]) <= 0.02 + 1e-9
        else:
            np.testing.assert_array_equal(p0, p1)
    # Flags are true of what is returned.
    np.testing.assert_array_equal(res.collision_free, cons.collision_free(res.poses))
    np.testing.assert_array_equal(res.inside, cons.inside(res.poses))


@given(seed=st.integers(0, 10_000))
@settings(max_examples=25, deadline=None)
def test_refine_never_reports_a_constraint_it_breaks(seed):
    hand = PandaHand()
    rng = np.random.default_rng(seed)
    pts = cylinder_cloud(800, seed=seed % 7)
    task = (pts[:, 2] > rng.uniform(0.02, 0.1)).astype(float)
    poses = np.stack([side_grasp(rng.uniform(0.0, 0.12), rng.uniform(0, 2 * np.pi))
                      for _ in range(6)])
    poses[:, :3, 3] += rng.normal(scale=0.01, size=(6, 3))
    cons = Constraints(pts, hand)
    stab = rng.uniform(0, 1, 6)
    params = RefineParams(step=rng.uniform(0.0, 0.06), max_turn_deg=rng.uniform(0, 40))
    res = refine(poses, stab, pts, task, cons, params)
    truth = cons.check(res.poses)
    for name in ("inside", "above_support"):
        np.testing.assert_array_equal(getattr(res, name), truth[name])
    # The collision test runs only where the cheaper two pass ("tested and free"):
    # exact there, never a claim it did not test, and feasibility exactly the truth.
    tested = truth["inside"] & truth["above_support"]
    np.testing.assert_array_equal(res.collision_free[tested], truth["collision_free"][tested])
    assert not res.collision_free[~tested].any()
    np.testing.assert_array_equal(res.collision_free & tested,
                                  truth["collision_free"] & tested)
    assert not (res.refined & ~truth["collision_free"]).any()
    # Same input, same output (also through a fresh Constraints object).
    again = refine(poses, stab, pts, task, Constraints(pts, hand), params)
    np.testing.assert_array_equal(again.poses, res.poses)
    np.testing.assert_array_equal(again.refined, res.refined)


def test_empty_region_falls_back_to_unrefined(hand):
    pts = cylinder_cloud()
    poses = np.stack([side_grasp(0.05)])
    res = refine(poses, np.ones(1), pts, np.zeros(len(pts)), Constraints(pts, hand),
                 RefineParams())
    assert res.region is None and not res.refined.any()
    np.testing.assert_array_equal(res.poses, poses)
    assert "no task-affordance region" in res.reason


def test_support_plane_rejects_approach_from_below(hand):
    pts = cylinder_cloud()
    t = np.eye(4)
    t[:3, :3] = grasp_frame(np.array([0, 0, 1.0]), np.array([1.0, 0, 0]))  # upward approach
    t[:3, 3] = [0, 0, 0.01]
    assert not Constraints(pts, hand).above_support(t[None])[0]
    down = np.eye(4)
    down[:3, :3] = grasp_frame(np.array([0, 0, -1.0]), np.array([1.0, 0, 0]))
    down[:3, 3] = [0, 0, 0.1]
    assert Constraints(pts, hand).above_support(down[None])[0]


def _tilted_side_grasp(z, tilt_deg):
    """A grasp across the cylinder at height ``z``, its approach ``tilt_deg`` below the
    level (negative: from below the level)."""
    t = side_grasp(z)
    a = np.radians(tilt_deg)
    t[:3, :3] = grasp_frame(np.array([-np.cos(a), 0.0, -np.sin(a)]), np.array([0.0, 1.0, 0.0]))
    return t


def test_arm_clearance_refuses_low_level_approaches_and_keeps_the_rest(hand):
    """``arm_clearance``: the point ``ARM_BACK`` back along the approach must lie that far
    above the support; a level grasp low on the object fails, the same grasp higher up,
    tilted down, or from above passes, and without the setting all of them pass."""
    from model.refine import ARM_BACK

    pts = cylinder_cloud(h=0.2)  # the support is the cloud's lowest point, z = 0
    low, high = _tilted_side_grasp(0.03, 0.0), _tilted_side_grasp(0.08, 0.0)
    tilted = _tilted_side_grasp(0.03, 20.0)  # 0.03 + 0.3 sin 20° = 0.133 m at the wrist
    rising = _tilted_side_grasp(0.10, -10.0)  # 0.10 - 0.3 sin 10° = 0.048 m
    down = np.eye(4)
    down[:3, :3] = grasp_frame(np.array([0, 0, -1.0]), np.array([1.0, 0, 0]))
    down[:3, 3] = [0, 0, 0.02]
    poses = np.stack([low, high, tilted, rising, down])
    on = Constraints(pts, hand, arm_clearance=0.05).above_support(poses)
    assert on.tolist() == [False, True, True, False, True]
    assert Constraints(pts, hand).above_support(poses).all()
    # at the clearance over a support at z = 0: 0.5 mm over it passes, 0.5 mm under not
    at = _tilted_side_grasp(0.0505, 0.0)
    below = _tilted_side_grasp(0.0495, 0.0)
    got = Constraints(pts, hand, arm_clearance=0.05, floor=0.0).above_support(
        np.stack([at, below]))
    assert got.tolist() == [True, False]
    assert ARM_BACK == pytest.approx(0.3)


def test_a_step_toward_a_ring_centroid_is_kept_only_if_it_stays_on_the_ring(hand):
    """The centroid of a rim lies in the air at the middle of the opening: without the
    affordance check the bounded step carries a rim grasp off the rim; with it the grasp
    keeps at least the affordance it had."""
    r, h = 0.05, 0.12
    pts = cylinder_cloud(n=4000, r=r, h=h)
    rim = pts[:, 2] > h - 0.01
    task_map = rim.astype(np.float64)
    t = np.eye(4)
    t[:3, :3] = grasp_frame(np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0]))
    t[:3, 3] = [r - 0.002, 0.0, h - 0.006]
    poses, width = t[None], np.array([0.02])

    def a_of(ps, idx):
        mask = hand.points_between_fingers(ps, pts, width=width[idx])
        return (mask * task_map[None]).sum(1) / np.maximum(mask.sum(1), 1)

    cons = Constraints(pts, hand)
    # settled > 1: even a grasp already on the rim is offered a step (the check under test)
    params = RefineParams(step=0.03, max_turn_deg=0.0, settled=2.0)
    before = a_of(poses, np.arange(1))[0]
    assert before > 0.5
    blind = refine(poses, np.array([0.9]), pts, task_map, cons, params)
    checked = refine(poses, np.array([0.9]), pts, task_map, cons, params, affordance=a_of)
    assert blind.refined[0]  # moved toward the middle of the opening: off the rim
    assert a_of(blind.poses, np.arange(1))[0] < before
    assert a_of(checked.poses, np.arange(1))[0] >= before - 1e-9
    centre = np.array([0.0, 0.0, h - 0.005])
    d_after = np.linalg.norm(checked.poses[0, :3, 3] - centre)
    assert d_after <= np.linalg.norm(t[:3, 3] - centre) + 1e-9


def test_a_grasp_already_on_the_region_stays_put(hand):
    """A(G) >= settled (default: the threshold, 0.5): nothing to gain for the task, so the
    grasp is not moved; a stable grasp off the region still is."""
    pts = cylinder_cloud()
    task = (pts[:, 2] > 0.08).astype(float)
    poses = np.stack([side_grasp(0.04), side_grasp(0.115)])
    width = np.full(2, 0.07)

    def a_of(ps, idx):
        mask = hand.points_between_fingers(ps, pts, width=width[idx])
        return (mask * task[None]).sum(1) / np.maximum(mask.sum(1), 1)

    before = a_of(poses, np.arange(2))
    assert before[0] < 0.5 <= before[1]
    cons = Constraints(pts, hand)
    params = RefineParams(step=0.02, max_turn_deg=0.0)
    res = refine(poses, np.full(2, 0.9), pts, task, cons, params, affordance=a_of)
    assert res.refined[0] and not res.refined[1]
    np.testing.assert_array_equal(res.poses[1], poses[1])
    assert res.poses[0, 2, 3] > poses[0, 2, 3]  # moved up toward the region
    moved = refine(poses, np.full(2, 0.9), pts, task, cons,
                   RefineParams(step=0.02, max_turn_deg=0.0, settled=2.0), affordance=a_of)
    assert moved.refined[1]  # without the gate the on-region grasp is moved too


def test_lowest_along_up_agrees_with_lowest_z_and_turns_with_the_frame(hand):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    poses = np.tile(np.eye(4), (20, 1, 1))
    poses[:, :3, :3] = Rotation.random(20, random_state=4).as_matrix()
    poses[:, :3, 3] = rng.normal(scale=0.1, size=(20, 3))
    np.testing.assert_allclose(hand.lowest_along(poses, np.array([0.0, 0.0, 1.0]), 0.05),
                               hand.lowest_z(poses, 0.05))
    turn = Rotation.random(random_state=5).as_matrix()  # the same poses in a turned frame
    moved = poses.copy()
    moved[:, :3, :3] = turn @ poses[:, :3, :3]
    moved[:, :3, 3] = poses[:, :3, 3] @ turn.T
    np.testing.assert_allclose(hand.lowest_along(moved, turn[:, 2], 0.05),
                               hand.lowest_z(poses, 0.05), atol=1e-12)


def test_a_scene_support_plane_is_tested_as_a_plane_not_its_points(hand):
    """The table's points go; the hand must still clear the table at the grasp and
    along its approach, even where no table point was sampled."""
    pts = cylinder_cloud()
    table = np.c_[np.random.default_rng(1).uniform(-0.3, 0.3, (3000, 2)), np.zeros(3000)]
    box = np.random.default_rng(2).uniform(-0.02, 0.02, (300, 3)) + [0.2, 0.0, 0.05]
    cons = Constraints(pts, hand, obstacles=np.concatenate([table, box]), floor=0.0)
    assert len(cons.obstacles) == 300  # the table is the plane now
    # approaching from -x, away from the box: fingertips above / into the table
    high, low = side_grasp(0.06, angle=np.pi), side_grasp(0.004, angle=np.pi)
    far = side_grasp(0.004, angle=np.pi)
    far[:3, 3] = [1.0, 1.0, 0.004]  # beyond every sampled table point: the plane still counts
    assert cons.collision_free(np.stack([high, low, far])).tolist() == [True, False, False]
    blocked = side_grasp(0.06)  # approaching from +x: backing off runs into the box
    assert not cons.collision_free(blocked[None])[0]


def test_the_upright_axis_of_a_half_seen_cylinder_and_its_mirrored_back():
    """A cylinder seen from one side, with a handle's worth of outliers: the axis within
    2 mm; the mirrored view lies on the same circle on the far side. A cloud on no
    circle has no axis (and nothing mirrored)."""
    from model.refine import mirrored_back, upright_axis

    rng = np.random.default_rng(0)
    a = rng.uniform(-np.pi / 2, np.pi / 2, 1500)
    body = np.c_[0.3 + 0.04 * np.cos(a), -0.1 + 0.04 * np.sin(a), rng.uniform(0, 0.1, 1500)]
    body += rng.normal(0, 0.0007, body.shape)
    handle = np.c_[rng.uniform(0.345, 0.375, 300), rng.normal(-0.1, 0.004, 300),
                   rng.uniform(0.02, 0.08, 300)]
    pts = np.concatenate([body, handle])
    c = upright_axis(pts)
    assert np.linalg.norm(c - [0.3, -0.1]) < 0.002
    back = mirrored_back(body)
    assert len(back) == (len(body) + 1) // 2
    assert (back[:, 0] < 0.3 + 0.003).all()  # the far side (the view faced +x)
    r = np.hypot(back[:, 0] - 0.3, back[:, 1] + 0.1)
    assert np.abs(r - 0.04).max() < 0.006
    np.testing.assert_allclose(back[:, 2], body[::2, 2])
    scattered = rng.uniform(-0.1, 0.1, (800, 3))
    assert upright_axis(scattered) is None and len(mirrored_back(scattered)) == 0


@pytest.mark.parametrize("seed", range(4))
def test_the_upright_axis_of_a_tapered_cup_seen_from_one_side(seed):
    """A cup widening from 3 to 4.5 cm radius, a third of its circumference in view, with
    1 mm of depth noise: no one circle holds it, and the axis comes from every height at
    once (each with its radius), within 1 mm; one circle's fit misses it by 4 to 20 mm."""
    from model.refine import upright_axis

    rng = np.random.default_rng(seed)
    a = rng.uniform(-np.pi / 3, np.pi / 3, 2000)
    z = rng.uniform(0.0, 0.1, 2000)
    r = 0.03 + 0.15 * z
    pts = np.c_[0.2 + r * np.cos(a), 0.05 + r * np.sin(a), z] + rng.normal(0, 0.001, (2000, 3))
    assert np.linalg.norm(upright_axis(pts) - [0.2, 0.05]) < 0.001


def test_hidden_points_count_for_the_collision_test_only(hand):
    """``hidden``: a grasp whose hand holds only hidden points collides; the hull (and so
    ``inside``) is the observed cloud's."""
    pts = cylinder_cloud()
    grasp = side_grasp(0.06)
    far = pts + [1.0, 0.0, 0.0]  # the observed cloud, away from the hand
    probe = np.random.default_rng(5).uniform(-0.15, 0.15, (20000, 3)) + grasp[:3, 3]
    moved = np.repeat(grasp[None], len(probe), axis=0)
    moved[:, :3, 3] = grasp[:3, 3] - probe  # per probe point: inside the hand at grasp?
    held = probe[hand.collides_with_points(moved, np.zeros((1, 3)), width=0.08, margin=0.0)]
    assert len(held) > 50
    plain, with_hidden = Constraints(far, hand), Constraints(far, hand, hidden=held)
    assert plain.collision_free(grasp[None])[0] and not with_hidden.collision_free(grasp[None])[0]
    assert plain.inside(grasp[None])[0] == with_hidden.inside(grasp[None])[0]


def _cylinder_points(radius, height=0.1, wall=None):
    a, z = np.meshgrid(np.linspace(0, 2 * np.pi, 160, endpoint=False), np.linspace(0, height, 30))
    radii = (radius,) if wall is None else (radius, radius - wall)
    return np.concatenate([np.stack([r * np.cos(a).ravel(), r * np.sin(a).ravel(), z.ravel()], 1)
                           for r in radii])


def _frame(centre, approach, closing=(1.0, 0.0, 0.0)):
    t = np.eye(4)
    t[:3, :3] = grasp_frame(np.asarray(approach, float), np.asarray(closing, float))
    t[:3, 3] = centre
    return t


def test_finger_clearance_refuses_only_grasps_the_hand_must_approach_fully_open(hand):
    """A side grasp of a 7.2 cm bottle passes its open fingers within 4 mm of the body: free
    at the 2 mm margin, refused with a 4 mm finger clearance. A rim pinch whose open finger
    passes as close to a cup's far wall stays free: the hand opens 4 cm for it."""
    bottle = _cylinder_points(0.0361)
    side = _frame([0.0, -0.006, 0.05], approach=(0.0, 1.0, 0.0))[None]
    cup = _cylinder_points(0.034, height=0.08, wall=0.004)
    rim = _frame([0.032, 0.0, 0.075], approach=(0.0, 0.0, -1.0))[None]
    for pts, pose, opens_less in ((bottle, side, False), (cup, rim, True)):
        assert hand.collides_with_points(pose, pts, margin=0.004, parts=(1, 2))[0]
        assert Constraints(pts, hand).collision_free(pose)[0]
        assert (Constraints(pts, hand).openings(pose)[0] < hand.max_opening) == opens_less
        assert Constraints(pts, hand, finger_clearance=0.004).collision_free(pose)[0] == opens_less
    with pytest.raises(ValueError, match="finger_clearance"):
        from model.planner import Planner

        Planner.random_init("compact", finger_clearance=0.05)


def _half_bottle(r=0.031, h=0.15, n=3000, seed=0):
    """The half of a bottle's body a camera on +x sees."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-np.pi / 2, np.pi / 2, n)
    return (np.c_[r * np.cos(a), r * np.sin(a), rng.uniform(0, h, n)]
            + rng.normal(0, 0.0005, (n, 3)))


@pytest.mark.parametrize("offset, kept", [(0.009, True), (0.02, False)])
def test_a_refused_grasp_off_a_bottles_axis_comes_back_centred(offset, kept):
    """A side grasp of a 6.2 cm bottle, ``offset`` along its closing axis from the body's
    axis: one finger is in the far side the camera missed (the mirrored view), so it is
    refused. With ``centre_refused`` 15 mm the refinement moves it onto the axis, widens
    it by what it moved on both sides and returns it as refined; 20 mm away it stays
    refused."""
    from model.data.regions import REGION_INDEX, REGIONS
    from model.geometry import matrix_to_quat
    from model.pipeline.preprocess import prepare
    from model.pipeline.types import NetworkOutput
    from model.planner import PlanItem, Planner

    pts = _half_bottle()
    quat = matrix_to_quat(grasp_frame(np.array([-1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))[None])
    for centre_refused in (0.0, 0.015):
        pl = Planner.random_init("compact", seed=0, mirror_hidden=True,
                                 centre_refused=centre_refused)
        prep = prepare(pts, pl.num_points)
        probs = np.zeros((len(prep.points), len(REGIONS)), np.float32)
        probs[:, REGION_INDEX["body"]] = 1.0
        net = NetworkOutput(centres=np.array([[0.012, offset, 0.07]]) - prep.centroid,
                            quats=quat, stability=np.array([0.9]), widths=np.array([0.05]),
                            region_probs=probs)
        out = pl.plan_stages(PlanItem(points=pts, task="lift", num_grasps=1), prep, net)
        if centre_refused == 0 or not kept:
            assert len(out) == 0 and "collide" in out.reason
            continue
        assert len(out) == 1 and out.refined[0] and out.collision_free[0]
        np.testing.assert_allclose(out.poses[0, :3], [0.012, 0.0, 0.07], atol=2e-4)
        assert out.widths[0] == pytest.approx(0.05 + 2 * offset, abs=5e-4)


def test_centre_on_axis_moves_level_grasps_along_their_closing_axis_only():
    """The shift puts the axis midway between the fingers and moves the grasp along its
    closing axis only; a shift beyond the bound, or a closing axis steeper than 45°, leaves
    the grasp where it is."""
    from model.refine import centre_on_axis

    axis = np.array([0.1, -0.2])
    level = _frame([0.1 + 0.004, -0.2 + 0.006, 0.05], approach=(1.0, 0.0, 0.0),
                   closing=(0.0, 1.0, 0.0))
    tilted = _frame([0.1 + 0.004, -0.2 + 0.006, 0.05], approach=(1.0, 0.0, 0.0),
                    closing=(0.0, 0.8, 0.6))
    far = _frame([0.1, -0.2 + 0.03, 0.05], approach=(1.0, 0.0, 0.0), closing=(0.0, 1.0, 0.0))
    steep = _frame([0.1, -0.2 + 0.006, 0.05], approach=(1.0, 0.0, 0.0),
                   closing=(0.0, 0.6, 0.8))
    out, moved = centre_on_axis(np.stack([level, tilted, far, steep]), axis, 0.015)
    assert moved.tolist() == [True, True, False, False]
    for k in (0, 1):
        step = out[k, :3, 3] - [level, tilted][k][:3, 3]
        np.testing.assert_allclose(np.cross(step, out[k, :3, 0]), 0.0, atol=1e-12)
        np.testing.assert_allclose((axis - out[k, :2, 3]) @ out[k, :2, 0], 0.0, atol=1e-12)
    np.testing.assert_array_equal(out[2:], np.stack([far, steep]))
    np.testing.assert_array_equal(out[:, :3, :3], np.stack([level, tilted, far, steep])[:, :3, :3])
    from model.planner import Planner

    with pytest.raises(ValueError, match="centre_refused"):
        Planner.random_init("compact", centre_refused=0.05)


@pytest.mark.parametrize("seed", range(6))
def test_dbscan_labels_number_the_clusters_as_scikit_learn_does(seed):
    """The refinement's own DBSCAN gives scikit-learn's labels exactly: the same core
    points, clusters numbered by their first core point, border points with the lowest
    neighbouring cluster, noise -1."""
    from sklearn.cluster import DBSCAN

    from model.refine import dbscan_labels

    rng = np.random.default_rng(seed)
    for _ in range(20):
        n, k = int(rng.integers(1, 500)), int(rng.integers(1, 6))
        centres = rng.uniform(-0.1, 0.1, (k, 3))
        pts = centres[rng.integers(0, k, n)] + rng.normal(scale=rng.uniform(0.003, 0.03),
                                                           size=(n, 3))
        eps, min_samples = float(rng.uniform(0.005, 0.03)), int(rng.integers(1, 12))
        want = DBSCAN(eps=eps, min_samples=min_samples).fit_predict(pts)
        np.testing.assert_array_equal(dbscan_labels(pts, eps, min_samples), want)
    assert dbscan_labels(np.zeros((0, 3)), 0.02, 8).shape == (0,)


def test_inside_margin_keeps_centres_that_far_inside_the_hull(hand):
    """A centre 1 mm below a box cloud's top face is inside the hull, and not once the
    centre must lie 2 mm inside; the box's middle is inside either way."""
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 0.1, size=(2000, 3))
    pts[:, 2] = np.where(rng.random(2000) < 0.5, 0.1, pts[:, 2])  # a dense top face
    pts = np.concatenate([pts, [[0, 0, 0], [0.1, 0.1, 0.1], [0, 0.1, 0.1], [0.1, 0, 0.1]]])
    poses = np.repeat(np.eye(4)[None], 2, axis=0)
    poses[0, :3, 3] = (0.05, 0.05, 0.099)
    poses[1, :3, 3] = (0.05, 0.05, 0.05)
    assert Constraints(pts, hand).inside(poses).tolist() == [True, True]
    assert Constraints(pts, hand, inside_margin=0.002).inside(poses).tolist() == [False, True]
