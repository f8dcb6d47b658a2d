"""Grasps as ROS messages: ``moveit_msgs/Grasp``-shaped mappings and a
``geometry_msgs/PoseArray``, as YAML or JSON (``igsf-client plan ... --format ros``).

Plain mappings with the messages' field names, not message objects: nothing here needs
ROS, and a ROS node fills its messages from them (``rosidl_runtime_py.set_message_fields``
takes exactly this shape). Quaternions are ROS's ``{x, y, z, w}``; the service's poses
are ``[x, y, z, qw, qx, qy, qz]``.

The TCP convention (docs/ros.md): ``grasp_pose`` is the grasp centre, midway between the
finger pads, +z approaching, +x closing; not the hand base and not ``panda_hand``.
:data:`TCP` states the fixed offsets, and the output carries it.
"""
from __future__ import annotations

import json
import math
from typing import Any, Optional, Sequence

import numpy as np

from contract.schemas import GraspResponse

from .panda import FINGER_JOINTS, HAND_DEPTH, HAND_LINK_QUAT, MAX_OPENING, quat_matrix
from .pointcloud2 import header

#: How far before the grasp the approach starts (m): the 0.1 m the service checks the
#: open hand clear along the approach in a scene, and the harness's pre-grasp.
APPROACH_DISTANCE = 0.10
APPROACH_MIN_DISTANCE = 0.05
#: The lift after closing, along the plan's ``up``.
RETREAT_DISTANCE = 0.10
RETREAT_MIN_DISTANCE = 0.05
#: Time the fingers get to reach a posture (s).
POSTURE_TIME = 0.5

TCP = {
    "grasp_pose": "the grasp centre: midway between the Panda finger pads, +z the "
                  "approach (palm to object), +x the closing direction, y = z x x; not the "
                  "hand base, not panda_hand",
    "hand_base": {
        "what": "the service's base_transform (ACRONYM convention): the same axes, "
                f"{HAND_DEPTH} m back along the approach",
        "from_grasp_pose": {"translation": [0.0, 0.0, -HAND_DEPTH],
                            "rotation_xyzw": [0.0, 0.0, 0.0, 1.0]},
    },
    "panda_hand": {
        "what": "franka_description's panda_hand link: at the hand base, turned -90 deg "
                "about z (its fingers slide along its y)",
        "from_grasp_pose": {"translation": [0.0, 0.0, -HAND_DEPTH],
                            "rotation_xyzw": [HAND_LINK_QUAT[1], HAND_LINK_QUAT[2],
                                              HAND_LINK_QUAT[3], HAND_LINK_QUAT[0]]},
    },
    "panda_hand_tcp": {
        "what": f"franka_description's panda_hand_tcp ({HAND_DEPTH} m along panda_hand's "
                "z): at the grasp centre, with panda_hand's axes",
        "from_grasp_pose": {"translation": [0.0, 0.0, 0.0],
                            "rotation_xyzw": [HAND_LINK_QUAT[1], HAND_LINK_QUAT[2],
                                              HAND_LINK_QUAT[3], HAND_LINK_QUAT[0]]},
    },
    "fingers": f"{FINGER_JOINTS[0]} and {FINGER_JOINTS[1]} at width/2 each (max "
               f"{MAX_OPENING / 2} m)",
}


def _r(v: float, n: int = 6) -> float:
    return round(float(v), n)


def pose_msg(pose: Sequence[float], *, exact: bool = False) -> dict:
    """``geometry_msgs/Pose`` from ``[x, y, z, qw, qx, qy, qz]``; positions to the
    micrometre and quaternions to 1e-7 for reading, unless ``exact``."""
    x, y, z, qw, qx, qy, qz = (float(v) for v in pose)
    p, q = (float, float) if exact else (_r, lambda v: _r(v, 7))
    return {"position": {"x": p(x), "y": p(y), "z": p(z)},
            "orientation": {"x": q(qx), "y": q(qy), "z": q(qz), "w": q(qw)}}


def _vector(frame_id: str, stamp, v) -> dict:
    return {"header": header(frame_id, stamp),
            "vector": {"x": _r(v[0]), "y": _r(v[1]), "z": _r(v[2])}}


def _posture(frame_id: str, stamp, finger: float) -> dict:
    """``trajectory_msgs/JointTrajectory``: both finger joints to ``finger`` metres."""
    sec = int(POSTURE_TIME)
    return {"header": header(frame_id, stamp), "joint_names": list(FINGER_JOINTS),
            "points": [{"positions": [_r(finger), _r(finger)], "velocities": [],
                        "accelerations": [], "effort": [],
                        "time_from_start": {"sec": sec,
                                            "nanosec": int(round((POSTURE_TIME - sec) * 1e9))}}]}


def grasp_messages(response: GraspResponse, frame_id: str, stamp: Sequence[int] = (0, 0),
                   *, source: Optional[str] = None) -> dict:
    """The answer as ROS message mappings: ``grasps`` (``moveit_msgs/Grasp`` each, best
    first), ``pose_array`` (``geometry_msgs/PoseArray`` of the same poses) and ``tcp``
    (the convention, :data:`TCP`), in ``frame_id`` at ``stamp`` (``(sec, nanosec)``).

    Per grasp: ``grasp_pose`` the grasp centre; ``pre_grasp_approach`` along the grasp's
    +z; ``post_grasp_retreat`` along the plan's ``up``; ``pre_grasp_posture`` each finger
    at opening/2 (the answer's pre-grasp opening: the fingers clear the cloud by 1 cm on
    the last 10 cm of the way in); ``grasp_posture`` each finger at width/2 (the
    predicted opening at contact); ``grasp_quality`` the score.
    """
    up = response.frame.up if response.frame is not None else [0.0, 0.0, 1.0]
    grasps, poses = [], []
    for rank, g in enumerate(response.grasps):
        approach = quat_matrix(np.asarray(g.pose[3:]))[:, 2]
        pose = pose_msg(g.pose)
        poses.append(pose)
        grasps.append({
            "id": f"igsf_{rank}",
            "pre_grasp_posture": _posture(frame_id, stamp, min(g.opening, MAX_OPENING) / 2),
            "grasp_posture": _posture(frame_id, stamp, min(g.width, MAX_OPENING) / 2),
            "grasp_pose": {"header": header(frame_id, stamp), "pose": pose},
            "grasp_quality": _r(g.score),
            "pre_grasp_approach": {"direction": _vector(frame_id, stamp, approach),
                                   "desired_distance": APPROACH_DISTANCE,
                                   "min_distance": APPROACH_MIN_DISTANCE},
            "post_grasp_retreat": {"direction": _vector(frame_id, stamp, up),
                                   "desired_distance": RETREAT_DISTANCE,
                                   "min_distance": RETREAT_MIN_DISTANCE},
            "post_place_retreat": {"direction": _vector(frame_id, stamp, [0.0, 0.0, 0.0]),
                                   "desired_distance": 0.0, "min_distance": 0.0},
            "max_contact_force": 0.0,
            "allowed_touch_objects": [],
        })
    out: dict[str, Any] = {
        "tcp": TCP,
        "frame_id": frame_id,
        "stamp": {"sec": int(stamp[0]), "nanosec": int(stamp[1])},
    }
    if source is not None:
        out["source"] = source
    out["task"] = response.task
    out["grasps"] = grasps
    out["pose_array"] = {"header": header(frame_id, stamp), "poses": poses}
    return out


def to_json(doc: Any) -> str:
    return json.dumps(doc, indent=2)


def to_yaml(doc: Any) -> str:
    """Block-style YAML of plain data (dicts, lists, strings, numbers, bools, None),
    without a YAML library; strings are quoted, so any text stays text."""
    lines: list[str] = []

    def scalar(v: Any) -> str:
        if v is None:
            return "null"
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, np.integer)):
            return str(int(v))
        if isinstance(v, (float, np.floating)):
            f = float(v)
            if math.isnan(f):
                return ".nan"
            if math.isinf(f):
                return ".inf" if f > 0 else "-.inf"
            return repr(f)
        return json.dumps(str(v))  # a JSON string is a valid double-quoted YAML scalar

    def block(v: Any) -> bool:  # nested: its own lines; scalars and lists of them: inline
        if isinstance(v, dict):
            return bool(v)
        return isinstance(v, list) and any(isinstance(x, (dict, list)) for x in v)

    def emit(v: Any, indent: int) -> None:
        pad = " " * indent
        if isinstance(v, dict):
            for k, item in v.items():
                key = json.dumps(str(k)) if not str(k).isidentifier() else str(k)
                if block(item):
                    lines.append(f"{pad}{key}:")
                    emit(item, indent + 2)
                else:
                    lines.append(f"{pad}{key}: {flow(item)}")
        elif isinstance(v, list):
            for item in v:
                if block(item):
                    start = len(lines)
                    emit(item, indent + 2)
                    lines[start] = f"{pad}- {lines[start][indent + 2:]}"
                else:
                    lines.append(f"{pad}- {flow(item)}")

    def flow(v: Any) -> str:
        if isinstance(v, dict):
            return "{" + ", ".join(f"{json.dumps(str(k))}: {flow(x)}" for k, x in v.items()) \
                + "}"
        if isinstance(v, list):
            return "[" + ", ".join(flow(x) for x in v) + "]"
        return scalar(v)

    emit(doc, 0)
    return "\n".join(lines)
