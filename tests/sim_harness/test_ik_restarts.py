"""``ControlConfig.ik_restarts``: more IK starts reach a pre-grasp the five fixed ones
miss, from the same draw every time."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from model.geometry import pose_to_matrix  # noqa: E402
from sim_harness.panda import ControlConfig, PandaArm  # noqa: E402
from sim_harness.scene import Scene, SceneConfig  # noqa: E402

#: A drink grasp of a test bottle, from the side near the robot (world frame, wxyz): the
#: five fixed IK starts leave its pre-grasp outside the joint limits.
SIDE_GRASP = [0.515938, 0.010599, 0.554278, 0.364688, -0.601505, 0.595755, -0.387647]


@pytest.fixture(scope="module")
def scene():
    sc = Scene(SceneConfig())
    sc.reset()
    yield sc
    sc.close()


def test_random_restarts_reach_a_pre_grasp_the_fixed_starts_miss(scene):
    grasp = pose_to_matrix(np.asarray(SIDE_GRASP))
    fixed = PandaArm(scene).check(grasp)
    assert not fixed.ok and "outside the joint limits" in fixed.reason
    arm = PandaArm(scene, ControlConfig(ik_restarts=24))
    first, again = arm.check(grasp), arm.check(grasp)
    assert first.ok, first.reason
    np.testing.assert_allclose(first.q_approach, again.q_approach)
    assert first.pos_err_mm <= 5.0 and first.rot_err_deg <= 3.0
    with pytest.raises(ValueError, match="ik_restarts"):
        ControlConfig(ik_restarts=-1)
