"""Label physics and the harness judge grasps by the same rule (``model.data.success``):
on the same object and grasp both call a good grasp lifted level and a grasp in the air
not held, and a harness trial's recorded measurements give its success again through
the rule."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from model.data.mesh import LabelledObject  # noqa: E402
from model.data.physics import convex_pieces, verify_grasps  # noqa: E402
from model.data.regions import REGIONS  # noqa: E402
from model.data.success import SuccessRule, judge_grasp  # noqa: E402
from model.geometry import grasp_frame  # noqa: E402
from sim_harness.trial import TrialConfig, TrialRunner  # noqa: E402


def _grasp(height: float) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = grasp_frame(np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0]))
    t[:3, 3] = [0.0, 0.0, height]
    return t


@pytest.fixture(scope="module")
def runner():
    r = TrialRunner(TrialConfig(robot="floating"))
    yield r
    r.close()


def test_labels_and_harness_agree(runner, cylinder_folder):
    grasps = np.stack([_grasp(0.07), _grasp(0.25)])  # on the cylinder; in the air above it
    obj = LabelledObject.load(cylinder_folder)
    labels = verify_grasps(obj, convex_pieces(obj, cylinder_folder), grasps)
    assert labels.object_in_gripper.tolist() == [True, False]
    assert labels.held.tolist() == [True, False]
    assert labels.rise[0] >= 0.95 * labels.hand_rise[0] and labels.turn_deg[0] < 5.0

    hobj = runner.object(cylinder_folder)
    outcomes = []
    for t in grasps:
        runner.setup(hobj, np.random.default_rng(1))
        start = runner.scene.object_pose()
        reach = runner.robot.check(start @ t)
        assert reach.ok, reach.reason
        ex = runner.execute(reach, hobj)
        outcomes.append((ex["success"], ex["held"]))
        # The row's measurements, judged again by the rule, give the row's verdict.
        cl = ex["closing"]
        again = judge_grasp(
            touching_both=ex["touching_both"], object_rise=ex["rise"],
            hand_rise=ex["hand_rise"], turn_deg=ex["turn_in_hand_deg"],
            finger=np.asarray(cl["finger"]),
            regions=np.asarray([REGIONS.index(r) if r else -1 for r in cl["regions"]]),
            normal_force=np.asarray(cl["normal_force"]),
            rule=SuccessRule(min_rise=runner.cfg.control.lift_height
                             - runner.cfg.control.rise_tolerance))
        assert again.lifted_level == ex["success"] == ex["lifted_level"]
        axis = np.asarray(ex["turn_axis_grasp"])  # unit, or zeros for no turn at all
        assert axis.shape == (3,) and (np.linalg.norm(axis) == pytest.approx(1.0, abs=2e-3)
                                       or not axis.any())
        assert [REGIONS[r] if r >= 0 else None for r in again.touched] == cl["touched"]
    assert outcomes == [(bool(x), bool(h)) for x, h in
                        zip(labels.object_in_gripper, labels.held, strict=True)]
