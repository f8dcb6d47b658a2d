"""The floating-hand protocol with a gripper built from a description (the Robotiq
2F-85's boxes): it opens to its own stroke, holds a 5 cm cylinder it closes on, fails
in the air, and a whole trial runs end to end with the gripper recorded in the row."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from contract.gripper import builtin_grippers  # noqa: E402
from model.geometry import grasp_frame, matrix_to_pose  # noqa: E402
from model.gripper import urdf_hand_pose  # noqa: E402
from sim_harness.runner import trial_seed  # noqa: E402
from sim_harness.trial import PlanReply, TrialConfig, TrialRunner, TrialSpec  # noqa: E402

from .test_trial import _run as run_grasp  # noqa: E402

GRIPPER = "robotiq_2f85"


def _grasp(start, height):
    t = np.eye(4)
    t[:3, :3] = grasp_frame(np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0]))
    t[:3, 3] = start[:3, 3] + [0, 0, height]
    return t


@pytest.fixture(scope="module")
def runner():
    r = TrialRunner(TrialConfig(robot="floating", gripper=GRIPPER))
    yield r
    r.close()


def _run(runner, folder, height, seed=1):
    reach, ex, _, _ = run_grasp(runner, folder, lambda start: _grasp(start, height), seed)
    return reach, ex


def test_the_body_is_the_description(runner, cylinder_folder):
    desc = builtin_grippers()[GRIPPER]
    runner.setup(runner.object(cylinder_folder), np.random.default_rng(0))
    robot = runner.robot
    robot.open_fingers()
    assert robot.finger_width() == pytest.approx(desc.max_opening)
    assert robot.depth == desc.base_to_centre
    # The hand link sits base_to_centre behind the grasp centre.
    t = _grasp(np.eye(4), 0.5)
    pos, _ = urdf_hand_pose(t, robot.depth)
    assert pos[2] == pytest.approx(0.5 + desc.base_to_centre)


def test_good_grasp_lifts_and_holds(runner, cylinder_folder):
    # The 2F-85's grasp centre is the middle of its 37.5 mm pads; at 5 cm on the 10 cm
    # cylinder the tips stay above the table.
    reach, ex = _run(runner, cylinder_folder, 0.05)
    assert reach.ok, reach.reason
    assert ex["success"] and ex["touching_both"], ex
    assert ex["rise"] >= 0.1 - 0.005
    # A finger box is flat from the palm to the tip, so it also meets the rim band.
    assert set(ex["closing"]["touched"]) <= {"body", "rim"}
    assert 0.045 < ex["closing"]["width"] < 0.06


def test_grasp_in_the_air_fails(runner, cylinder_folder):
    reach, ex = _run(runner, cylinder_folder, 0.25)
    assert reach.ok
    assert not ex["success"] and ex["closing"]["n_points"] == [0, 0]


def _top_down(points, spec, k):
    """Top-down at the cloud's top (a stand-in for the service)."""
    c = points.mean(0)
    t = np.eye(4)
    t[:3, :3] = grasp_frame(np.array([0, 0, -1.0]), np.array([0, 1.0, 0]))
    t[:3, 3] = [c[0], c[1], points[:, 2].max() - 0.03]
    return PlanReply(matrix_to_pose(t)[None])


def test_trial_end_to_end(cylinder_folder, tmp_path):
    r = TrialRunner(TrialConfig(robot="floating", gripper=GRIPPER), _top_down, out_dir=tmp_path)
    try:
        spec = TrialSpec(str(cylinder_folder), "cyl_test", "lift", 0,
                         trial_seed("cyl_test", "lift", 0), robot="floating", gripper=GRIPPER)
        row = r.run(spec)
    finally:
        r.close()
    assert row["gripper"] == GRIPPER and row["run"] == f"igsf@floating:{GRIPPER}"
    assert row["key"].startswith(f"igsf@floating:{GRIPPER}|")
    assert row["flags"]["executed"] and row["flags"]["success"], row


def test_the_arm_carries_the_panda_only():
    with pytest.raises(ValueError, match="floating"):
        TrialConfig(robot="arm", gripper=GRIPPER)
    with pytest.raises(ValueError, match="unknown gripper"):
        TrialConfig(robot="floating", gripper="nope")
