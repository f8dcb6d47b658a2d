"""The Franka Panda hand's numbers and frames, for ROS messages and drawings, without
torch or the model. The values are ``model.geometry`` / ``model.gripper``'s (a test
checks they agree); docs/design.md §2 and docs/ros.md draw them.

Frames, all rigid offsets from the grasp pose the service returns (the grasp centre):

- ``grasp``: +z the approach, +x the closing direction (pads at ±width/2 along x),
  origin midway between the finger pads.
- ``hand base`` (the service's ``base_transform``, ACRONYM's convention): the same axes,
  ``HAND_DEPTH`` back along -z.
- ``panda_hand`` (franka_description's link): at the hand base, turned -90° about z, so
  its fingers slide along its ±y.
- ``panda_hand_tcp`` (franka_description, ``HAND_DEPTH`` along ``panda_hand``'s z): at
  the grasp centre, with ``panda_hand``'s axes.
"""
from __future__ import annotations

import numpy as np

from contract.scene import quat_matrix

#: Hand base (flange side) to the grasp centre along +z (m).
HAND_DEPTH = 0.1034
#: Largest opening between the finger pads (m); each finger joint's upper limit is half.
MAX_OPENING = 0.08
#: The finger joints (``panda_finger_joint1`` slides the left, +x, finger); 0.0584 m in
#: front of the hand base.
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
FINGER_JOINT_Z = 0.0584
#: How far the finger tips reach past the grasp centre along +z (m).
FINGER_TIP_Z = 0.008849
#: ``panda_hand`` in the grasp frame: a turn of -90° about z, quaternion [w, x, y, z].
HAND_LINK_QUAT = (float(np.sqrt(0.5)), 0.0, 0.0, -float(np.sqrt(0.5)))


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product of [w, x, y, z] quaternions ``(..., 4)``."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], -1)


def hand_link_poses(poses: np.ndarray) -> np.ndarray:
    """Grasp poses ``(K, 7)`` [x, y, z, qw, qx, qy, qz] to ``panda_hand`` link poses
    ``(K, 7)``, the same frame (the cloud's)."""
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
    r = quat_matrix(p[:, 3:])
    out = np.empty_like(p)
    out[:, :3] = p[:, :3] - HAND_DEPTH * r[:, :, 2]
    q = quat_mul(p[:, 3:], np.asarray(HAND_LINK_QUAT))
    out[:, 3:] = q * np.where(q[:, :1] < 0, -1.0, 1.0)
    return out


def outline(poses: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """The hand as four line segments per grasp (``model.gripper.PandaHand.outline``'s
    shape): hand base to palm, the palm bar, the two fingers to their tips, each finger
    at ±width/2.

    Shapes: poses (K, 7), widths (K,) -> (K, 4, 2, 3), the poses' frame.
    """
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
    half = np.clip(np.asarray(widths, dtype=np.float64).reshape(-1), 0.0, MAX_OPENING) / 2
    palm = FINGER_JOINT_Z - HAND_DEPTH
    segs = np.zeros((len(p), 4, 2, 3))
    segs[:, 0, 0, 2], segs[:, 0, 1, 2] = -HAND_DEPTH, palm
    segs[:, 1, 0, 0], segs[:, 1, 1, 0] = -half, half
    segs[:, 1, :, 2] = palm
    for k, sign in ((2, 1.0), (3, -1.0)):
        segs[:, k, :, 0] = sign * half[:, None]
        segs[:, k, 0, 2], segs[:, k, 1, 2] = palm, FINGER_TIP_Z
    r = quat_matrix(p[:, 3:])
    return segs @ np.swapaxes(r[:, None], -1, -2) + p[:, None, None, :3]
