"""Clutter trials: placement without overlap and deterministic under a seed, the target's
mask, the camera-frame round trip of clouds and poses, and a whole clutter trial with a
stand-in planner that sees only what the service would (camera frame, mask, up)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from model.geometry import grasp_frame, matrix_to_pose, pose_to_matrix
from sim_harness.clutter import (
    ApproachCone,
    ClutterConfig,
    angle_deg,
    choose_neighbours,
    direction_to_camera,
    parse_clutter,
    place_neighbours,
    points_to_camera,
    poses_to_camera,
    poses_to_world,
    sends_up,
)


def _random_pose(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return np.concatenate([rng.uniform(-1, 1, 3), q * np.sign(q[0])])


# ------------------------------------------------------------------ pure geometry
def test_placement_never_overlaps_and_is_deterministic():
    cfg = ClutterConfig()
    radii = [0.05, 0.08, 0.04, 0.1]
    for seed in range(40):
        spots = place_neighbours(np.random.default_rng(seed), (0.5, 0.0), 0.06, radii, cfg)
        again = place_neighbours(np.random.default_rng(seed), (0.5, 0.0), 0.06, radii, cfg)
        assert spots == again
        circles = [((0.5, 0.0), 0.06)] + [
            ((s[0], s[1]), r) for s, r in zip(spots, radii, strict=True) if s is not None
        ]
        assert len(circles) >= 3  # the area holds most of them
        for i, (a, ra) in enumerate(circles):
            for b, rb in circles[i + 1:]:
                assert np.hypot(a[0] - b[0], a[1] - b[1]) >= ra + rb + cfg.gap - 1e-12
        for s in spots:
            if s is not None:
                assert cfg.area_x[0] <= s[0] <= cfg.area_x[1]
                assert cfg.area_y[0] <= s[1] <= cfg.area_y[1]
                assert -np.pi <= s[2] <= np.pi
    # No room: the neighbour is left out, not overlapped.
    tight = ClutterConfig(area_x=(0.49, 0.51), area_y=(-0.01, 0.01), tries=20)
    assert place_neighbours(np.random.default_rng(0), (0.5, 0.0), 0.05, [0.05], tight) == [None]


def test_neighbours_come_from_the_others_and_follow_the_seed():
    pool = [f"obj{i}" for i in range(6)]
    counts = set()
    for seed in range(60):
        n = choose_neighbours(seed, "obj2", pool, (2, 5))
        assert n == choose_neighbours(seed, "obj2", pool, (2, 5))
        assert "obj2" not in n and len(set(n)) == len(n)
        counts.add(len(n) + 1)
    assert counts == {2, 3, 4, 5}
    assert len(choose_neighbours(0, "a", ["a", "b"], (3, 5))) == 1  # capped by the pool
    with pytest.raises(ValueError, match="two objects"):
        choose_neighbours(0, "a", ["a"], (2, 5))
    shares = np.mean([sends_up(s, 0.25) for s in range(2000)])
    assert 0.7 < shares < 0.8
    assert parse_clutter("5") == (2, 5) and parse_clutter("3-4") == (3, 4)
    for bad in ("1", "x", "4-3"):
        with pytest.raises(ValueError, match="--clutter"):
            parse_clutter(bad)


def test_camera_frame_round_trip():
    """What the harness sends (camera-frame points, up, cone) and what it does with the
    answer (camera-frame poses to the world) are one rigid transform and its inverse."""
    from model.data.views import look_at

    rng = np.random.default_rng(3)
    cam = look_at([0.2, -0.5, 0.9], [0.5, 0.0, 0.45])
    world = np.stack([_random_pose(rng) for _ in range(20)])
    in_cam = poses_to_camera(world, cam)
    back = poses_to_world(in_cam, cam)
    assert np.abs(back[:, :3] - world[:, :3]).max() < 1e-12
    # Quaternions may only differ by sign (both canonical here, qw >= 0).
    assert np.abs(np.abs(np.sum(back[:, 3:] * world[:, 3:], axis=1)) - 1).max() < 1e-12
    for pw, pc in zip(world, in_cam, strict=True):
        tw, tc = pose_to_matrix(pw), pose_to_matrix(pc)
        # The grasp centre is a point, the approach a direction: both map like the cloud.
        assert np.allclose(points_to_camera(tw[:3, 3][None], cam)[0], tc[:3, 3])
        assert np.allclose(direction_to_camera(tw[:3, 2], cam), tc[:3, 2])
    # The camera looks down at the table: up is toward -y (image up) and against +z.
    up = direction_to_camera([0, 0, 1.0], cam)
    assert up[1] < 0 and up[2] < 0 and abs(np.linalg.norm(up) - 1) < 1e-12
    assert angle_deg(up, up * 3) < 1e-6 and abs(angle_deg([1, 0, 0], [0, 1, 0]) - 90) < 1e-9


def test_approach_cone_points_from_the_robot_down_to_the_object():
    cone = ApproachCone(60.0, tilt_deg=45.0)
    d = cone.direction((0, 0, 0.4), (0.5, 0.5, 0.42))
    assert np.allclose(d, [0.5, 0.5, -np.sqrt(0.5)])
    assert np.allclose(ApproachCone(30.0, 90.0).direction((0, 0, 0), (0.5, 0, 0)), [0, 0, -1])
    for bad in (0.0, 181.0):
        with pytest.raises(ValueError, match="max_angle_deg"):
            ApproachCone(bad)


# ------------------------------------------------------------------ in PyBullet
pybullet = pytest.importorskip("pybullet")

from sim_harness.runner import trial_seed  # noqa: E402
from sim_harness.trial import PlanReply, TrialConfig, TrialRunner, TrialSpec  # noqa: E402


@pytest.fixture(scope="module")
def runner():
    r = TrialRunner(TrialConfig(robot="floating", clutter=ClutterConfig(no_up_share=0.0)))
    yield r
    r.close()


def _scene(runner, target, neighbour, seed):
    hobj = runner.object(target)
    runner.setup(hobj, np.random.default_rng(seed), [runner.object(neighbour)],
                 np.random.default_rng([seed, 3]))
    return hobj


def test_placed_scene_has_no_overlap_and_repeats(runner, cylinder_folder, box_folder):
    sc = runner.scene
    for seed in range(4):
        _scene(runner, cylinder_folder, box_folder, seed)
        assert len(sc.neighbours) == 1
        box = sc.neighbours[0][1]
        # Settled, apart (the footprints are conservative) and both standing on the table.
        assert len(sc.closest(sc.body, box, 0.005)) == 0
        for b in (sc.body, box):
            assert abs(sc.p.getAABB(b, **sc.kw)[0][2] - 0.4) < 0.003
        first = [sc.p.getBasePositionAndOrientation(b, **sc.kw) for b in (sc.body, box)]
        _scene(runner, cylinder_folder, box_folder, seed)
        again = [sc.p.getBasePositionAndOrientation(b, **sc.kw)
                 for b in (sc.body, sc.neighbours[0][1])]
        assert first == again


def test_mask_selects_only_the_target(runner, cylinder_folder, box_folder):
    from model.data.views import look_at

    from tests.sim_harness.conftest import CYL_HEIGHT, CYL_RADIUS

    sc = runner.scene
    _scene(runner, cylinder_folder, box_folder, 1)
    cyl = sc.object_pose()
    box = sc.neighbours[0][1]
    mid = (cyl[:3, 3] + np.asarray(sc.p.getBasePositionAndOrientation(box, **sc.kw)[0])) / 2
    cam = look_at(mid + [-0.35, -0.25, 0.45], mid)
    cap = sc.capture_scene(cam, np.random.default_rng(0), stride=2)
    seen = set(np.unique(cap.body).tolist())
    assert {sc.body, box, sc.table} <= seen  # the whole scene, not just the target
    target = cap.points[cap.body == sc.body]
    assert len(target) > 100
    local = sc.to_object_frame(target)
    # Every masked point lies on the cylinder (5 mm for the 1 mm depth noise) ...
    assert np.hypot(local[:, 0], local[:, 1]).max() < CYL_RADIUS + 0.005
    assert -0.005 < local[:, 2].min() and local[:, 2].max() < CYL_HEIGHT + 0.005
    # ... and no point of the neighbour or the table is in the mask.
    lo, hi = (np.asarray(v) for v in sc.p.getAABB(box, **sc.kw))
    inside_box = np.all((target > lo - 1e-3) & (target < hi + 1e-3), axis=1)
    assert not inside_box.any()
    others = cap.points[cap.body != sc.body]
    o_local = sc.to_object_frame(others)
    on_cyl = (np.hypot(o_local[:, 0], o_local[:, 1]) < CYL_RADIUS - 0.004) & (
        o_local[:, 2] > 0.005) & (o_local[:, 2] < CYL_HEIGHT - 0.005)
    assert not on_cyl.any()


def _camera_frame_planner(points, spec, k, up=None, target=None, approach=None):
    """A stand-in for the service that works only in the frame it was sent: a grasp from
    above (against ``up``) 3 cm under the target's top, closing across the camera's x."""
    assert up is not None and target is not None and len(target) == len(points)
    _camera_frame_planner.seen = (np.asarray(points), np.asarray(target), np.asarray(up))
    pts = np.asarray(points, dtype=np.float64)[np.asarray(target)]
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    top = pts[np.argmax(pts @ up)]
    centre = pts.mean(0) + ((top - pts.mean(0)) @ up - 0.03) * up
    closing = np.cross(up, [0.0, 0.0, 1.0])
    t = np.eye(4)
    t[:3, :3] = grasp_frame(-up, closing / np.linalg.norm(closing))
    t[:3, 3] = centre
    return PlanReply(matrix_to_pose(t)[None])


def test_a_clutter_trial_end_to_end(cylinder_folder, box_folder, tmp_path):
    """Cloud in the camera frame with the target's mask and up in; the camera-frame grasp
    mapped back to the world lifts the cylinder; the neighbour stays put."""
    cfg = TrialConfig(robot="floating", clutter=ClutterConfig(no_up_share=0.0))
    r = TrialRunner(cfg, _camera_frame_planner, out_dir=tmp_path)
    seed = trial_seed("cyl_test", "lift", 0)
    spec = TrialSpec(str(cylinder_folder), "cyl_test", "lift", 0, seed, robot="floating",
                     neighbours=(str(box_folder),))
    try:
        row = r.run(spec)
        again = r.run(spec)
    finally:
        r.close()
    json.dumps(row)
    strip = lambda x: {k: v for k, v in x.items() if k != "timings"}  # noqa: E731
    assert strip(row) == strip(again)
    assert row["key"] == "igsf@floating+clutter|cyl_test|lift|0" and row["run"].endswith("+clutter")
    points, mask, up = _camera_frame_planner.seen
    cam = np.asarray(row["camera"]["T"])
    # Sent in the camera frame: the scene's points are in front of the camera, up is the
    # world's +z seen from it, and the mask holds exactly the target's points.
    assert (points[:, 2] > 0).all()
    assert np.allclose(up, cam[:3, :3].T @ [0, 0, 1], atol=1e-6)
    assert mask.sum() == row["cloud_points"] < len(points) == row["scene"]["cloud_points"]
    sc = row["scene"]
    assert sc["objects"] == 2 and sc["up_sent"] and sc["cloud_frame"] == "camera"
    # Back in the world frame: straight down onto the cylinder, and it held.
    z = pose_to_matrix(np.asarray(row["chosen"]["pose_world"]))[:3, 2]
    assert z[2] < -0.99
    assert row["flags"]["success"], row["execution"]
    (nb,) = row["neighbours"]
    assert nb["name"] == "box_test" and nb["placed"] and 0 <= nb["moved_m"] < 0.02
    assert row["flags"]["neighbour_disturbed"] is False
    # The target's pose and the camera are the single-object trial's (same seed).
    single = TrialRunner(TrialConfig(robot="floating"), lambda p, s, k: PlanReply(np.zeros((0, 7))))
    try:
        one = single.run(TrialSpec(str(cylinder_folder), "cyl_test", "lift", 0, seed,
                                   robot="floating"))
    finally:
        single.close()
    assert one["placement"]["x"] == row["placement"]["x"]
    assert np.allclose(one["camera"]["T"], row["camera"]["T"], atol=1e-3)
    assert "scene" not in one and "neighbours" not in one and "frame" not in one["plan"]


def test_the_cone_goes_out_in_the_cloud_frame(cylinder_folder, box_folder):
    """A single-object trial sends the cone's axis in the world frame (its cloud's), a
    clutter trial in the camera frame; both are the world's straight down by default."""
    sent = {}

    def planner(points, spec, k, **fields):
        sent[bool(spec.neighbours)] = fields
        return PlanReply(np.zeros((0, 7)))

    seed = trial_seed("cyl_test", "lift", 0)
    rows = {}
    for clutter in (False, True):
        cfg = TrialConfig(robot="floating", approach=ApproachCone(60.0),
                          clutter=ClutterConfig() if clutter else None)
        r = TrialRunner(cfg, planner)
        try:
            rows[clutter] = r.run(TrialSpec(
                str(cylinder_folder), "cyl_test", "lift", 0, seed, robot="floating",
                neighbours=(str(box_folder),) if clutter else ()))
        finally:
            r.close()
    assert set(sent[False]) == {"approach"}
    direction, angle = sent[False]["approach"]
    assert angle == 60.0 and np.allclose(direction, [0, 0, -1])
    cam = np.asarray(rows[True]["camera"]["T"])
    direction, angle = sent[True]["approach"]
    assert np.allclose(cam[:3, :3] @ direction, [0, 0, -1], atol=1e-5)
    for row in rows.values():
        assert row["approach"] == {"direction": [0.0, 0.0, -1.0], "max_angle_deg": 60.0,
                                   "tilt_deg": 90.0}


def test_a_single_object_cloud_sent_in_the_camera_frame_or_as_a_scene(cylinder_folder,
                                                                       tmp_path):
    """``cloud_frame``: "camera" sends the world run's object points in the camera's
    optical frame with ``up``, "scene" the whole render with ``up`` and the object's mask;
    both map the answer back, so the frame-only planner's grasp lifts the cylinder, and
    the placement and camera are the world run's (same seed)."""
    seed = trial_seed("cyl_test", "lift", 0)
    spec = TrialSpec(str(cylinder_folder), "cyl_test", "lift", 0, seed, robot="floating")
    seen = {}

    def planner(points, spec, k, up=None, target=None, approach=None):
        seen["points"], seen["up"], seen["target"] = np.asarray(points), up, target
        mask = np.ones(len(points), bool) if target is None else target
        return _camera_frame_planner(points, spec, k, up=up, target=mask)

    world_points = {}

    def world(points, spec, k, **fields):
        assert not fields
        world_points["p"] = np.asarray(points)
        return PlanReply(np.zeros((0, 7)))

    rows = {}
    for frame, fn in (("world", world), ("camera", planner), ("scene", planner)):
        r = TrialRunner(TrialConfig(robot="floating", cloud_frame=frame), fn,
                        out_dir=tmp_path / frame)
        try:
            rows[frame] = r.run(spec)
        finally:
            r.close()
        if frame != "world":
            seen[frame] = dict(seen)
    cam = np.asarray(rows["world"]["camera"]["T"])
    cam_pts = seen["camera"]["points"]
    back = cam_pts @ cam[:3, :3].T + cam[:3, 3]  # camera -> world
    assert np.allclose(back, world_points["p"], atol=1e-4)  # the same points, re-framed
    assert seen["camera"]["target"] is None
    for frame in ("camera", "scene"):
        row = rows[frame]
        assert np.allclose(seen[frame]["up"], cam[:3, :3].T @ [0, 0, 1], atol=1e-6)
        assert row["placement"] == rows["world"]["placement"]
        assert np.allclose(row["camera"]["T"], cam, atol=1e-6)
        assert row["scene"]["kind"] == frame and row["scene"]["up_sent"]
        assert row["flags"]["success"], (frame, row["execution"])
    sc = seen["scene"]
    assert sc["target"].sum() == rows["scene"]["cloud_points"] < len(sc["points"])
    with pytest.raises(ValueError, match="cloud_frame"):
        TrialConfig(cloud_frame="optical")
    with pytest.raises(ValueError, match="single-object"):
        TrialConfig(cloud_frame="camera", clutter=ClutterConfig())
