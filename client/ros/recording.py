"""An MCAP recording of one plan that Foxglove (or ``ros2 bag play``) opens, written with
``mcap`` and ``mcap-ros2-support``: ROS 2 ``cdr`` messages, ``ros2msg`` schemas (the
ROS 2 Humble definitions, from ``rosbags``' type store).

Channels (every message in the cloud's ``frame_id``, at its stamp):

================  =================================  ====================================
topic             type                               what
================  =================================  ====================================
/igsf/cloud       sensor_msgs/msg/PointCloud2        the points sent (finite, float32)
/igsf/affordance  sensor_msgs/msg/PointCloud2        the service's downsampled points,
                                                     ``affordance`` (A_T in [0, 1]) and
                                                     ``rgb`` (packed) from it
/igsf/grasps      geometry_msgs/msg/PoseArray        the grasp centres, best first
/igsf/grippers    visualization_msgs/msg/MarkerArray a LINE_LIST Panda outline per grasp
/igsf/plan        std_msgs/msg/String                JSON: task, model, timings, scores,
                                                     the TCP convention
/igsf/outcome     std_msgs/msg/String                JSON, when given (a harness trial)
================  =================================  ====================================
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Optional, Sequence, Union

import numpy as np

from contract.schemas import GraspResponse

from . import RosInputError, need
from .messages import TCP, pose_msg
from .panda import outline
from .pointcloud2 import encode, header

TOPICS = {
    "/igsf/cloud": "sensor_msgs/msg/PointCloud2",
    "/igsf/affordance": "sensor_msgs/msg/PointCloud2",
    "/igsf/grasps": "geometry_msgs/msg/PoseArray",
    "/igsf/grippers": "visualization_msgs/msg/MarkerArray",
    "/igsf/plan": "std_msgs/msg/String",
    "/igsf/outcome": "std_msgs/msg/String",
}
LINE_LIST = 5
#: Outline line width (m).
LINE_WIDTH = 0.002

# Affordance colours: blue (0) through white-ish to red (1), a diverging ramp that reads
# on Foxglove's dark and light backgrounds.
_RAMP = np.array([[0.23, 0.30, 0.75], [0.55, 0.69, 1.00], [0.87, 0.87, 0.87],
                  [0.96, 0.60, 0.48], [0.71, 0.02, 0.15]])


def affordance_colours(values: np.ndarray) -> np.ndarray:
    """``(M,)`` in [0, 1] -> ``(M, 3)`` RGB in [0, 1]."""
    v = np.clip(np.nan_to_num(np.asarray(values, dtype=np.float64)), 0.0, 1.0)
    x = v * (len(_RAMP) - 1)
    i = np.minimum(x.astype(int), len(_RAMP) - 2)
    f = (x - i)[:, None]
    return _RAMP[i] * (1 - f) + _RAMP[i + 1] * f


def _rank_colour(rank: int, n: int) -> dict:
    """Best green, fading to yellow down the ranking."""
    t = 0.0 if n <= 1 else rank / (n - 1)
    return {"r": float(t), "g": 0.8, "b": 0.1, "a": 1.0 if rank == 0 else 0.6}


def _schemas(writer) -> dict:
    typesys = need("rosbags.typesys", "writing MCAP recordings")
    store = typesys.get_typestore(typesys.Stores.ROS2_HUMBLE)
    out = {}
    for typ in sorted(set(TOPICS.values())):
        text, _ = store.generate_msgdef(typ, ros_version=2)
        out[typ] = writer.register_msgdef(typ, text)
    return out


def markers(poses: np.ndarray, widths: np.ndarray, frame_id: str, stamp: Sequence[int],
            scores: Optional[np.ndarray] = None) -> dict:
    """``visualization_msgs/msg/MarkerArray``: one LINE_LIST Panda outline per grasp.

    Shapes: poses (K, 7) [x, y, z, qw, qx, qy, qz], widths (K,), scores (K,) or None.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
    segs = outline(poses, widths)
    out = []
    for rank, s in enumerate(segs):
        out.append({
            "header": header(frame_id, stamp), "ns": "igsf_grasps", "id": rank,
            "type": LINE_LIST, "action": 0,
            "pose": pose_msg([0, 0, 0, 1, 0, 0, 0]),
            "scale": {"x": LINE_WIDTH, "y": 0.0, "z": 0.0},
            "color": _rank_colour(rank, len(segs)),
            "lifetime": {"sec": 0, "nanosec": 0}, "frame_locked": False,
            "points": [{"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}
                       for p in s.reshape(-1, 3)],
            "text": f"#{rank}" if scores is None else f"#{rank} score {scores[rank]:.3f}",
        })
    return {"markers": out}


def plan_summary(response: GraspResponse, **extra: Any) -> dict:
    """The ``/igsf/plan`` JSON: what a person looking at the recording wants to know."""
    return {
        "task": response.task, "model": response.model.model_dump(),
        "timing_ms": response.timing_ms.model_dump(), "reason": response.reason,
        "frame": None if response.frame is None else response.frame.model_dump(),
        "grasps": [{"rank": i, "score": g.score, "stability": g.stability,
                    "affordance": g.affordance, "width": g.width,
                    "collision_free": g.collision_free, "inside": g.inside}
                   for i, g in enumerate(response.grasps)],
        "tcp": TCP, **extra,
    }


def write_plan(path: Union[str, Path], points: np.ndarray, response: GraspResponse, *,
               frame_id: str, stamp: Sequence[int] = (0, 0), outcome: Optional[dict] = None,
               extra: Optional[dict] = None) -> Path:
    """Write the service's answer for ``points (M, 3)`` (the cloud sent, ``frame_id``)
    as an MCAP file (:func:`write_recording`; the module docstring lists the channels)."""
    gs = response.grasps
    aff = response.affordance
    return write_recording(
        path, points, frame_id=frame_id, stamp=stamp,
        poses=np.asarray([g.pose for g in gs], dtype=np.float64).reshape(-1, 7),
        widths=np.asarray([g.width for g in gs], dtype=np.float64),
        scores=np.asarray([g.score for g in gs], dtype=np.float64),
        affordance=None if aff is None else (np.asarray(aff.points), np.asarray(aff.task)),
        plan=plan_summary(response, **(extra or {})), outcome=outcome)


def write_recording(path: Union[str, Path], points: np.ndarray, *, frame_id: str,
                    poses: np.ndarray, widths: np.ndarray,
                    scores: Optional[np.ndarray] = None, stamp: Sequence[int] = (0, 0),
                    affordance: Optional[tuple[np.ndarray, np.ndarray]] = None,
                    plan: Optional[dict] = None, outcome: Optional[dict] = None) -> Path:
    """Write an MCAP file of a cloud and grasps, all in ``frame_id`` at ``stamp``
    (``(sec, nanosec)``; 0 is recorded at the current time, as Foxglove needs a time,
    while the headers keep 0). Returns the path.

    Shapes: points (M, 3); poses (K, 7) [x, y, z, qw, qx, qy, qz] grasp centres, widths
    (K,), scores (K,); affordance ``(points (P, 3), A_T (P,))``; ``plan`` and ``outcome``
    are JSON-able dicts for ``/igsf/plan`` and ``/igsf/outcome``.
    """
    writer_mod = need("mcap_ros2.writer", "writing MCAP recordings")
    path = Path(path)
    stamp = (int(stamp[0]), int(stamp[1]))
    log_ns = stamp[0] * 1_000_000_000 + stamp[1] or time.time_ns()
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        f = open(path, "wb")  # noqa: SIM115 (closed below, after finish())
    except OSError as exc:
        raise RosInputError(f"cannot write {path}: {exc.strerror or exc}") from None
    with f:
        w = writer_mod.Writer(f)
        sch = _schemas(w)

        def put(topic: str, msg: dict) -> None:
            w.write_message(topic, sch[TOPICS[topic]], msg, log_time=log_ns,
                            publish_time=log_ns)

        put("/igsf/cloud", encode(points, frame_id=frame_id, stamp=stamp))
        if affordance is not None and len(affordance[0]):
            a = np.asarray(affordance[1], dtype=np.float32)
            put("/igsf/affordance", encode(affordance[0], frame_id=frame_id, stamp=stamp,
                                           extra={"affordance": a},
                                           rgb=affordance_colours(a)))
        put("/igsf/grasps", {"header": header(frame_id, stamp),
                             "poses": [pose_msg(p, exact=True) for p in poses]})
        put("/igsf/grippers", markers(poses, widths, frame_id, stamp, scores))
        if plan is not None:
            put("/igsf/plan", {"data": json.dumps(plan)})
        if outcome is not None:
            put("/igsf/outcome", {"data": json.dumps(outcome)})
        w.finish()
    return path
