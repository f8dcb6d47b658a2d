"""Stage 7, response: the selected grasps moved back into the input cloud's frame, with
their contact angles, as a :class:`~model.plan_types.PlanOutput`."""
from __future__ import annotations

import numpy as np

from ..geometry import centre_to_base, matrix_to_pose
from ..plan_types import PlanItem, PlanOutput
from .types import Scene, Selection


def to_output(sel: Selection, scene: Scene, item: PlanItem) -> PlanOutput:
    """The answer to ``item``; the per-point maps only with ``item.return_affordance``."""
    c, keep = sel.checked.candidates, sel.keep
    # θ of every answer: measured already when the ranking used it, else now
    theta = (c.contact_angles[keep] if c.contact_angles is not None
             else scene.contact_angles(c.poses[keep]))
    final = c.poses[keep].copy()
    final[:, :3, 3] += scene.centroid
    points = scene.points + scene.centroid
    frame = scene.frame
    rot = None if frame is None else frame.rotation
    if rot is not None:  # gravity frame -> the frame the cloud was sent in
        final[:, :3, :] = np.einsum("ji,kjl->kil", rot, final[:, :3, :])
        points = (points.astype(np.float64) @ rot).astype(np.float32)
    maps = item.return_affordance
    return PlanOutput(
        poses=matrix_to_pose(final).reshape(-1, 7),
        base_transforms=centre_to_base(final, scene.hand.depth).reshape(-1, 4, 4),
        widths=np.asarray(c.widths)[keep].astype(np.float64),
        openings=scene.constraints.openings(c.poses[keep]),
        stability=np.asarray(c.stability)[keep].astype(np.float64),
        affordance=np.asarray(c.affordance)[keep].astype(np.float64),
        scores=np.asarray(c.scores)[keep].astype(np.float64),
        contact_angles=np.asarray(theta, dtype=np.float64),
        refined=np.asarray(sel.checked.refined)[keep],
        collision_free=sel.checked.collision_free[keep],
        inside=sel.checked.inside[keep],
        points=points.astype(np.float32) if maps else None,
        task_map=scene.task_map if maps else None,
        region_probs=scene.region_probs if maps else None,
        reason=sel.reason,
        **({} if frame is None else {"up": np.asarray(frame.up, np.float64),
                                     "up_source": frame.up_source}),
    )
