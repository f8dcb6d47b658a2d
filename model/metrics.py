"""Validation metrics of the network and the planner (issue B), pure numpy.

All poses are grasp-centre 4x4 transforms in one frame; distances in metres.
"""
from __future__ import annotations

import numpy as np

from .geometry import rotation_angle_between


def region_iou(pred: np.ndarray, target: np.ndarray, num_regions: int) -> np.ndarray:
    """Per-region IoU ``(R,)`` over flat label arrays; NaN where a region is absent from
    both prediction and target."""
    pred, target = np.asarray(pred).ravel(), np.asarray(target).ravel()
    ious = np.full(num_regions, np.nan)
    for r in range(num_regions):
        p, t = pred == r, target == r
        union = np.logical_or(p, t).sum()
        if union:
            ious[r] = np.logical_and(p, t).sum() / union
    return ious


def average_precision(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the precision-recall curve (sklearn's step-wise AP); NaN without
    positives."""
    from sklearn.metrics import average_precision_score

    labels = np.asarray(labels).astype(bool).ravel()
    if not labels.any():
        return float("nan")
    return float(average_precision_score(labels, np.asarray(scores).ravel()))


def pose_match(pred: np.ndarray, gt: np.ndarray, max_dist: float = 0.02,
               max_angle_deg: float | None = 20.0) -> np.ndarray:
    """``(P, G)`` bool: predicted grasp i lies within ``max_dist`` (and ``max_angle_deg``,
    symmetric about the approach axis, unless None) of ground-truth grasp j."""
    pred, gt = np.asarray(pred).reshape(-1, 4, 4), np.asarray(gt).reshape(-1, 4, 4)
    if len(pred) == 0 or len(gt) == 0:
        return np.zeros((len(pred), len(gt)), dtype=bool)
    d = np.linalg.norm(pred[:, None, :3, 3] - gt[None, :, :3, 3], axis=-1)
    ok = d <= max_dist
    if max_angle_deg is not None:
        ii, jj = np.nonzero(ok)
        if len(ii):
            ang = rotation_angle_between(pred[ii, :3, :3], gt[jj, :3, :3])
            ok[ii[ang > np.deg2rad(max_angle_deg)], jj[ang > np.deg2rad(max_angle_deg)]] = False
    return ok


def coverage(pred_pos: np.ndarray, gt: np.ndarray, max_dist: float = 0.02) -> float:
    """Fraction of ground-truth stable grasps with a predicted positive within
    ``max_dist`` (translation only, as in Contact-GraspNet's coverage)."""
    if len(gt) == 0:
        return float("nan")
    m = pose_match(pred_pos, gt, max_dist, None)
    return float(m.any(axis=0).mean()) if len(pred_pos) else 0.0


def top1_precision(top: np.ndarray | None, gt: np.ndarray, max_dist: float = 0.02,
                   max_angle_deg: float = 20.0) -> float:
    """1.0 when the top grasp lies within ``max_dist`` and ``max_angle_deg`` of a
    ground-truth stable grasp, else 0.0 (no grasp counts as a miss)."""
    if top is None or len(gt) == 0:
        return 0.0
    return float(pose_match(np.asarray(top)[None], gt, max_dist, max_angle_deg).any())
