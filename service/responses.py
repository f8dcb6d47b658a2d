"""A planned request (:class:`service.core.Planned`) as the HTTP answer
(``contract.schemas.GraspResponse``). gRPC encodes the same arrays straight into its
messages (``service/grpc_server.py``); both round the per-point maps alike
(:func:`affordance_arrays`)."""
from __future__ import annotations

from typing import Optional

import numpy as np

from contract.schemas import AffordanceMap, Frame, Grasp, GraspResponse, ModelInfo, Timing

#: Decimals the per-point maps travel with: 1 µm for the points, 1e-5 for probabilities.
POINT_DECIMALS, MAP_DECIMALS = 6, 5


def affordance_arrays(planned) -> Optional[tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]]:
    """``(points (N, 3), task map (N,), {region: (N,)})`` as float64, rounded for the
    wire, or None when the answer carries no maps."""
    out = planned.output
    if not planned.return_affordance or out.points is None or out.task_map is None:
        return None
    regions = {}
    if out.region_probs is not None:
        regions = {r: np.round(out.region_probs[:, j].astype(np.float64), MAP_DECIMALS)
                   for j, r in enumerate(out.region_names)}
    return (np.round(out.points.astype(np.float64), POINT_DECIMALS),
            np.round(out.task_map.astype(np.float64), MAP_DECIMALS), regions)


def timing(planned) -> Timing:
    t = planned.output.timings
    return Timing(preprocess=t.get("preprocess", 0.0), inference=t.get("inference", 0.0),
                  refine=t.get("refine", 0.0), total=planned.total_ms)


def to_response(planned) -> GraspResponse:
    """The planner's arrays as the JSON answer, grasps best first."""
    out = planned.output
    grasps = [
        Grasp(pose=out.poses[i].tolist(), width=float(out.widths[i]),
              opening=float(out.openings[i]),
              stability=float(out.stability[i]), affordance=float(out.affordance[i]),
              score=float(out.scores[i]), refined=bool(out.refined[i]),
              contact_angle=float(out.contact_angles[i]),
              collision_free=bool(out.collision_free[i]), inside=bool(out.inside[i]),
              base_transform=np.asarray(out.base_transforms[i], dtype=np.float64).tolist())
        for i in range(len(out.poses))
    ]
    maps = affordance_arrays(planned)
    aff = None if maps is None else AffordanceMap(
        points=maps[0].tolist(), task=maps[1].tolist(),
        regions={r: m.tolist() for r, m in maps[2].items()})
    frame = Frame(up=[float(x) for x in out.up], up_source=out.up_source)
    return GraspResponse(grasps=grasps, gripper=planned.gripper, frame=frame,
                         affordance=aff, task=planned.task,
                         model=ModelInfo(**planned.model), timing_ms=timing(planned),
                         reason=out.reason)
