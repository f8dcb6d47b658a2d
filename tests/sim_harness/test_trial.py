"""Physical trials on a hand-made 5 cm cylinder: a good grasp holds, a grasp in the air
fails, in the floating-hand mode and with the arm; reachability and collision checks;
TA from real contacts; a trial is a pure function of its seed."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("pybullet")

from model.geometry import grasp_frame, matrix_to_pose  # noqa: E402
from sim_harness.runner import trial_seed  # noqa: E402
from sim_harness.trial import PlanReply, TrialConfig, TrialRunner, TrialSpec  # noqa: E402


def _grasp(start, height, approach=(0.0, 0.0, -1.0), closing=(0.0, 1.0, 0.0), offset=(0, 0, 0)):
    """A world grasp-centre pose ``height`` above the object's origin (its base centre)."""
    t = np.eye(4)
    t[:3, :3] = grasp_frame(np.asarray(approach, float), np.asarray(closing, float))
    t[:3, 3] = start[:3, 3] + [0, 0, height] + np.asarray(offset, float)
    return t


@pytest.fixture(scope="module", params=["floating", "arm"])
def runner(request):
    r = TrialRunner(TrialConfig(robot=request.param))
    yield r
    r.close()


def _run(runner, folder, t_of_start, seed=1):
    hobj = runner.object(folder)
    runner.setup(hobj, np.random.default_rng(seed))
    start = runner.scene.object_pose()
    reach = runner.robot.check(t_of_start(start))
    ex = runner.execute(reach, hobj) if reach.ok else None
    return reach, ex, hobj, start


def test_good_grasp_lifts_and_holds(runner, cylinder_folder):
    reach, ex, _, _ = _run(runner, cylinder_folder, lambda s: _grasp(s, 0.07))
    assert reach.ok, reach.reason
    assert ex["success"] and ex["touching_both"]
    assert ex["rise"] >= 0.1 - 0.005
    # The hand went up the full lift, and the object did not turn in it.
    assert ex["hand_rise"] == pytest.approx(0.1, abs=0.005)
    assert ex["object_turn_deg"] < 3.0
    assert ex["closing"]["touched"] == ["body", "body"]
    # The fingers closed on the 5 cm cylinder, not past it.
    assert 0.045 < ex["closing"]["width"] < 0.06
    # Height over time, from the start of the lift: rising for 1 s, then steady for 5 s.
    t, z = np.array(ex["heights"]).T
    assert t[0] == 0.0 and t[-1] == pytest.approx(1.0 + 5.0, abs=0.05)
    lifting, holding = z[t <= 1.0], z[t >= 1.0]
    assert np.all(np.diff(lifting) > -1e-3) and lifting[-1] > 0.09
    assert np.ptp(holding) < 0.005


def test_side_grasp_holds(runner, cylinder_folder):
    def side(start):
        radial = start[:3, 3] * [1, 1, 0]
        radial /= np.linalg.norm(radial)
        return _grasp(start, 0.05, approach=radial, closing=np.cross(radial, [0, 0, 1]))

    reach, ex, _, _ = _run(runner, cylinder_folder, side)
    assert reach.ok, reach.reason
    assert ex["success"]


def test_grasp_in_the_air_fails(runner, cylinder_folder):
    reach, ex, _, _ = _run(runner, cylinder_folder, lambda s: _grasp(s, 0.25))
    assert reach.ok
    assert not ex["success"] and not ex["touching_both"]
    assert ex["closing"]["n_points"] == [0, 0]
    assert ex["rise"] < 0.01


def test_collisions_and_reach_are_checked(runner, cylinder_folder):
    # Into the table: the fingers would end 3 cm under the table top.
    reach, _, _, _ = _run(runner, cylinder_folder, lambda s: _grasp(s, -0.02, offset=(0.08, 0, 0)))
    assert not reach.ok
    assert reach.collision_free is False and "table" in reach.reason
    # Through the object: the palm would end inside the cylinder.
    reach, _, _, _ = _run(runner, cylinder_folder, lambda s: _grasp(s, -0.0))
    assert not reach.ok and reach.collision_free is False
    if runner.cfg.robot == "arm":
        # The quick hand-only test (for grasps below the top one) finds it without IK.
        quick = runner.robot.check(
            _grasp(runner.scene.object_pose(), -0.02, offset=(0.08, 0, 0)), full=False
        )
        assert quick.reason.startswith("hand collision") and "table" in quick.reason
        assert quick.reachable is None and not quick.ok
        far = lambda s: _grasp(s, 0.05, offset=(1.2, 0, 0))  # noqa: E731
        reach, _, _, _ = _run(runner, cylinder_folder, far)
        assert not reach.reachable and reach.reason.startswith("ik")


def test_task_alignment_from_contacts(runner, cylinder_folder):
    """Fingers on the top band (rim) are task-aligned for drink, not for lift. (The
    Panda finger's collision hull meets a wall first near its tip, ~7 mm below the pad
    centre along the approach, hence a centre at the very top.)"""
    reach, ex, hobj, start = _run(runner, cylinder_folder, lambda s: _grasp(s, 0.099))
    assert ex["closing"]["touched"] == ["rim", "rim"]
    row = {
        "chosen": {"pose_world": matrix_to_pose(reach.centre_T).tolist()},
        "execution": ex,
        "top": reach.summary(),
    }
    drink = runner.flags(row, hobj, "drink", start, np.zeros((0, 7)))
    lift = runner.flags(row, hobj, "lift", start, np.zeros((0, 7)))
    assert drink["targets"] == ["rim"] and drink["task_aligned"]
    assert lift["targets"] == ["body"] and not lift["task_aligned"]
    assert drink["inside"] and drink["kinematic_valid"]


def _centroid_planner(points, spec, k):
    """Top-down at the cloud's top, then one in the air (a stand-in for the service)."""
    c = points.mean(0)
    t = np.eye(4)
    t[:3, :3] = grasp_frame(np.array([0, 0, -1.0]), np.array([0, 1.0, 0]))
    t[:3, 3] = [c[0], c[1], points[:, 2].max() - 0.03]
    air = t.copy()
    air[2, 3] += 0.3
    return PlanReply(np.stack([matrix_to_pose(t), matrix_to_pose(air)]))


def test_full_trial_row_and_determinism(cylinder_folder, tmp_path):
    r = TrialRunner(TrialConfig(robot="floating"), _centroid_planner, out_dir=tmp_path)
    try:

        def spec(i):
            seed = trial_seed("cyl_test", "lift", i)
            return TrialSpec(str(cylinder_folder), "cyl_test", "lift", i, seed, robot="floating")

        a = r.run(spec(0))
        r.run(spec(1))
        b = r.run(spec(0))
    finally:
        r.close()
    json.dumps(a)  # JSON-serialisable
    strip = lambda row: {k: v for k, v in row.items() if k != "timings"}  # noqa: E731
    assert strip(a) == strip(b)
    assert a["cloud_points"] > 500 and (tmp_path / a["cloud_file"]).is_file()
    assert np.load(tmp_path / a["cloud_file"]).shape[1] == 3
    assert a["chosen"]["rank"] == 0 and a["flags"]["executed"]
    assert a["flags"]["targets"] == ["body"]
    for k in ("setup", "render", "plan", "choose", "execute", "total"):
        assert a["timings"][k] >= 0
    # The object was placed inside the sampled area, yaw included.
    assert 0.45 <= a["placement"]["x"] <= 0.62 and -0.15 <= a["placement"]["y"] <= 0.15


def test_the_hand_opens_as_far_as_the_answer_says(runner, cylinder_folder):
    """``check(opening=...)``: the approach starts from that opening (clipped to the
    hand's), so an opening narrower than the 5 cm cylinder puts the fingers into it."""
    hobj = runner.object(cylinder_folder)
    runner.setup(hobj, np.random.default_rng(1))
    grasp = _grasp(runner.scene.object_pose(), 0.07)
    narrow = runner.robot.check(grasp, opening=0.03)
    assert not narrow.ok and narrow.collision_free is False and "object" in narrow.reason
    assert narrow.opening == pytest.approx(0.03)
    assert runner.robot.check(grasp).opening == pytest.approx(0.08)
    assert runner.robot.check(grasp, opening=0.5).opening == pytest.approx(0.08)
    reach = runner.robot.check(grasp, opening=0.065)
    assert reach.ok, reach.reason
    assert reach.summary()["opening"] == pytest.approx(0.065)
    runner.robot.start(reach)
    assert runner.robot.finger_width() == pytest.approx(0.065, abs=1e-6)
    ex = runner.execute(reach, hobj)
    assert ex["success"] and 0.045 < ex["closing"]["width"] < 0.06


def _opening_planner(opening):
    def plan(points, spec, k):
        reply = _centroid_planner(points, spec, k)
        reply.grasps = [{"pose": list(p), "opening": opening} for p in reply.poses]
        return reply
    return plan


@pytest.mark.parametrize("mode, expected", [("service", 0.07), ("full", 0.08)])
def test_the_trial_opens_to_the_answers_opening_unless_told_to_open_fully(
        cylinder_folder, mode, expected):
    r = TrialRunner(TrialConfig(robot="floating", pregrasp=mode), _opening_planner(0.07))
    try:
        row = r.run(TrialSpec(str(cylinder_folder), "cyl_test", "lift", 0,
                              trial_seed("cyl_test", "lift", 0), robot="floating"))
    finally:
        r.close()
    assert row["chosen"]["opening"] == pytest.approx(expected)
    assert row["top"]["opening"] == pytest.approx(expected)
    assert row["flags"]["executed"]
    with pytest.raises(ValueError, match="pregrasp"):
        TrialConfig(pregrasp="half")


@pytest.mark.parametrize("frame", ["world", "camera"])
def test_an_arm_trial_sends_its_base_as_reach(cylinder_folder, frame):
    """``TrialConfig(reach="panda")``: the planner gets ``reach = (robot, base)`` with the
    arm's base pose in the cloud's frame (the camera's, for a camera-frame trial)."""
    from sim_harness.scene import ROBOT_BASE

    seen = {}

    def plan(points, spec, k, **fields):
        seen.update(fields)
        return PlanReply(np.zeros((0, 7)), error="nothing")

    r = TrialRunner(TrialConfig(robot="arm", reach="panda", cloud_frame=frame), plan)
    try:
        row = r.run(TrialSpec(str(cylinder_folder), "cyl_test", "lift", 0,
                              trial_seed("cyl_test", "lift", 0), robot="arm"))
    finally:
        r.close()
    robot, base = seen["reach"]
    assert robot == "panda" and row["reach"]["robot"] == "panda"
    cam_T = np.asarray(row["camera"]["T"])
    world = cam_T @ base if frame == "camera" else base
    np.testing.assert_allclose(world[:3, 3], ROBOT_BASE, atol=1e-4)
    np.testing.assert_allclose(world[:3, :3], np.eye(3), atol=1e-4)
    with pytest.raises(ValueError, match="reach"):
        TrialConfig(robot="floating", reach="panda")
    with pytest.raises(ValueError, match="reach"):
        TrialConfig(reach="ur5")
