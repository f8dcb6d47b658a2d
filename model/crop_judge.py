"""The crop judgement ``C(G)``: does a grasp lift the object level, judged from the cloud
points the hand itself would meet.

The held judgement ``H(G)`` of the contact stream reads the network's point features at
a few sites on each pad. ``C(G)`` looks at the geometry directly, the way grasp
evaluators that classify a grasp from its own view of the cloud do: the points inside a
box around the open hand, in the grasp frame (``x`` closing, ``y`` along the pads'
width, ``z`` approach; the box spans the fingers, the palm side and what lies beyond
the fingertips), 256 of them, through a small PointNet (a shared per-point MLP and a max
pool), together with the direction of gravity and the cloud's centroid in the grasp
frame (the lever) and the jaw opening. It is trained on the planner rows of
``igsf-data planned`` (a planner's best grasps on training views, verified in the label
physics) and on labelled candidates the same views saw, each view downsampled as the
planner downsamples a cloud.

In the planner (``Planner(crop_judge=..., crop_weight=w)``, the card's ``planner``
section) ``C`` re-ranks the feasible answers: the best ``CROP_POOL`` (or more, when more
are asked for) are re-ordered by ``score + w·C(G)``, and that is their score.

Deterministic: the crop takes evenly spaced points of the box (repeating them when it
holds fewer); no randomness at inference.

Training lives in :mod:`model.crop_training`:

    python -m model.crop_training train --data data/train \
        --out model/weights/igsf_crop_judge.safetensors
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch
from torch import nn

__all__ = ["BOX_HI", "BOX_LO", "CROP_POINTS", "CROP_POOL", "GLOBAL_DIM", "HEADS",
           "CropEnsemble", "CropJudge", "crop_inputs", "load_crop_judge", "save_crop_judge"]

#: The box around the open hand, grasp frame (m): the jaws' span across ``x`` (the
#: Panda opens 8 cm), the pads' width and a margin across ``y``, from behind the pads
#: toward the palm to beyond the fingertips along ``z``.
BOX_LO = (-0.06, -0.04, -0.05)
BOX_HI = (0.06, 0.04, 0.07)
#: Points per crop (a judgement's default; its card records its own).
CROP_POINTS = 256
#: Per-crop inputs besides the points: gravity's ``up`` (3) and the cloud's centroid (3)
#: in the grasp frame, the opening over 8 cm, log(1 + points in the box) / 7.
GLOBAL_DIM = 8
#: How many of the feasible answers the crop judgement re-orders (at least).
CROP_POOL = 10
_POINT_SCALE = 20.0  # metres -> about unit inputs over the box


def crop_inputs(points: np.ndarray, poses: np.ndarray, widths: np.ndarray,
                up: Sequence[float] = (0.0, 0.0, 1.0), values: Optional[np.ndarray] = None,
                num: int = CROP_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """The judgement's inputs for grasps ``poses (M, 4, 4)`` (grasp-centre transforms in
    the frame of ``points (P, 3)``, whose gravity-up is ``up``) with openings ``widths
    (M,)``: crops ``(M, num, 3 + F)`` (each point in the grasp frame, then its
    ``values (P, F)`` when given, e.g. the task's affordance ``A_T``) and per-grasp inputs
    ``(M, GLOBAL_DIM)``, float32. A box with no point gives zeros."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    poses = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    vals = None if values is None else np.asarray(values, np.float32).reshape(len(pts), -1)
    m = len(poses)
    crops = np.zeros((m, num, 3 + (0 if vals is None else vals.shape[1])),
                     np.float32)
    glob = np.zeros((m, GLOBAL_DIM), np.float32)
    if m == 0:
        return crops, glob
    rot, t = poses[:, :3, :3], poses[:, :3, 3]
    local = (pts[None] - t[:, None]) @ rot  # (M, P, 3): every point in each grasp's frame
    inside = np.all((local > np.asarray(BOX_LO)) & (local < np.asarray(BOX_HI)), axis=-1)
    centroid = pts.mean(0) if len(pts) else np.zeros(3)
    u = np.asarray(up, np.float64)
    u = u / max(np.linalg.norm(u), 1e-12)
    for i in range(m):
        idx = np.nonzero(inside[i])[0]
        if len(idx) >= num:
            idx = idx[np.linspace(0, len(idx) - 1, num).round().astype(int)]
        elif len(idx):
            idx = np.resize(idx, num)
        if len(idx):
            crops[i, :, :3] = local[i, idx]
            if vals is not None:
                crops[i, :, 3:] = vals[idx]
    glob[:, :3] = np.einsum("j,mjk->mk", u, rot)
    glob[:, 3:6] = np.einsum("mj,mjk->mk", centroid[None] - t, rot)
    glob[:, 6] = np.asarray(widths, np.float64).reshape(-1) / 0.08
    glob[:, 7] = np.log1p(inside.sum(1)) / 7.0
    return crops, glob


#: The outputs of a task-aware judgement, in order.
HEADS = ("level", "task")


class CropJudge(nn.Module):
    """Logit that a grasp holds the object and lifts it level, from
    :func:`crop_inputs`: ``crops (B, K, 3)``, ``glob (B, GLOBAL_DIM)`` -> ``(B,)``.

    ``task_aware``: every crop point also carries the task's affordance ``A_T`` (crops
    ``(B, K, 4)``), and the judgement has two outputs ``(B, 2)`` in :data:`HEADS` order:
    held and lifted level, and held, lifted level *and* both fingers on the task's
    target regions."""

    def __init__(self, width: int = 256, task_aware: bool = False,
                 points: int = CROP_POINTS):
        super().__init__()
        self.width = int(width)
        self.points = int(points)  # per crop, in :meth:`probability`
        self.task_aware = bool(task_aware)
        self.point_mlp = nn.Sequential(nn.Linear(4 if task_aware else 3, 64), nn.ReLU(),
                                       nn.Linear(64, 128), nn.ReLU(),
                                       nn.Linear(128, self.width))
        self.head = nn.Sequential(nn.Linear(self.width + GLOBAL_DIM, 128), nn.ReLU(),
                                  nn.Linear(128, 64), nn.ReLU(),
                                  nn.Linear(64, len(HEADS) if task_aware else 1))

    def forward(self, crops: torch.Tensor, glob: torch.Tensor) -> torch.Tensor:
        x = crops[..., :3] * _POINT_SCALE
        if self.task_aware:
            x = torch.cat([x, crops[..., 3:4]], -1)
        out = self.head(torch.cat([self.point_mlp(x).amax(1), glob], -1))
        return out if self.task_aware else out.squeeze(-1)

    @torch.no_grad()
    def probability(self, points: np.ndarray, poses: np.ndarray, widths: np.ndarray,
                    up: Sequence[float] = (0.0, 0.0, 1.0),
                    task_map: Optional[np.ndarray] = None, head: str = "task") -> np.ndarray:
        """``C(G)`` in [0, 1] for each grasp, ``(M,)`` float64. A task-aware judgement
        reads ``task_map (P,)`` (``A_T`` of each point; None: 1 everywhere, every point a
        target) and answers its ``head`` (:data:`HEADS`); the others ignore both."""
        if head not in HEADS:
            raise ValueError(f"head must be one of {', '.join(HEADS)}, got {head!r}")
        values = None
        if self.task_aware:
            n = len(np.asarray(points).reshape(-1, 3))
            values = (np.ones(n, np.float32) if task_map is None
                      else np.asarray(task_map, np.float32).reshape(n))
        crops, glob = crop_inputs(points, poses, widths, up, values=values, num=self.points)
        if len(crops) == 0:
            return np.zeros(0)
        was = self.training
        self.eval()
        out = torch.sigmoid(self(torch.from_numpy(crops), torch.from_numpy(glob)))
        self.train(was)
        if self.task_aware:
            out = out[:, HEADS.index(head)]
        return out.numpy().astype(np.float64)


class CropEnsemble(CropJudge):
    """Several judgements of one shape (width, points, task awareness) as one: each
    output is the mean of the members' probabilities (``forward`` gives its logit), so
    :meth:`CropJudge.probability` answers their mean (members trained with different
    objectives or seeds, e.g. ``crop_training train --pairwise``)."""

    def __init__(self, members: Sequence[CropJudge]):
        nn.Module.__init__(self)
        members = list(members)
        if len(members) < 2:
            raise ValueError("an ensemble wants at least 2 judgements")
        shapes = {(m.width, m.points, m.task_aware) for m in members}
        if len(shapes) > 1 or any(isinstance(m, CropEnsemble) for m in members):
            raise ValueError("an ensemble's judgements must share width, points and task "
                             "awareness (and not be ensembles)")
        self.width, self.points, self.task_aware = shapes.pop()
        self.members = nn.ModuleList(members)

    def forward(self, crops: torch.Tensor, glob: torch.Tensor) -> torch.Tensor:
        p = torch.stack([torch.sigmoid(m(crops, glob)) for m in self.members]).mean(0)
        return torch.logit(p, eps=1e-6)


def load_crop_judge(path: str | Path) -> CropJudge:
    """A judgement saved by :func:`save_crop_judge`, checked against its card's sha256
    (a :class:`CropEnsemble` where its card names ``members``)."""
    from safetensors.torch import load_file

    from .weights import checked_card

    card = checked_card(path, "crop judge weights")

    def one():
        return CropJudge(width=int(card.get("width", 256)),
                         task_aware=bool(card.get("task_aware", False)),
                         points=int(card.get("points", CROP_POINTS)))

    members = int(card.get("members", 0))
    net = CropEnsemble([one() for _ in range(members)]) if members else one()
    net.load_state_dict(load_file(str(path)))
    return net.eval()


def save_crop_judge(net: CropJudge, path: str | Path, card: dict) -> dict:
    from safetensors.torch import save_file

    from .weights import write_card

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in net.state_dict().items()}, str(path))
    return write_card(path, {"name": path.stem, "version": "2" if net.task_aware else "1",
                              "width": net.width, "points": net.points,
                              "task_aware": net.task_aware,
                              **({"members": len(net.members)}
                                 if isinstance(net, CropEnsemble) else {}), **card})
