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

    python -m model.crop_judge train --data data/train \
        --out model/weights/igsf_crop_judge.safetensors
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch
from torch import nn

__all__ = ["BOX_HI", "BOX_LO", "CROP_POINTS", "CROP_POOL", "CropJudge", "crop_inputs",
           "load_crop_judge", "training_set", "train_crop_judge"]

#: The box around the open hand, grasp frame (m): the jaws' span across ``x`` (the
#: Panda opens 8 cm), the pads' width and a margin across ``y``, from behind the pads
#: toward the palm to beyond the fingertips along ``z``.
BOX_LO = (-0.06, -0.04, -0.05)
BOX_HI = (0.06, 0.04, 0.07)
#: Points per crop.
CROP_POINTS = 256
#: Per-crop inputs besides the points: gravity's ``up`` (3) and the cloud's centroid (3)
#: in the grasp frame, the opening over 8 cm, log(1 + points in the box) / 7.
GLOBAL_DIM = 8
#: How many of the feasible answers the crop judgement re-orders (at least).
CROP_POOL = 10
_POINT_SCALE = 20.0  # metres -> about unit inputs over the box


def crop_inputs(points: np.ndarray, poses: np.ndarray, widths: np.ndarray,
                up: Sequence[float] = (0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """The judgement's inputs for grasps ``poses (M, 4, 4)`` (grasp-centre transforms in
    the frame of ``points (P, 3)``, whose gravity-up is ``up``) with openings ``widths
    (M,)``: crops ``(M, CROP_POINTS, 3)`` and per-grasp inputs ``(M, GLOBAL_DIM)``, float32.
    A box with no point gives zeros."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    poses = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    m = len(poses)
    crops = np.zeros((m, CROP_POINTS, 3), np.float32)
    glob = np.zeros((m, GLOBAL_DIM), np.float32)
    if m == 0:
        return crops, glob
    rot, t = poses[:, :3, :3], poses[:, :3, 3]
    local = np.einsum("pj,mjk->mpk", pts, rot) - np.einsum("mj,mjk->mk", t, rot)[:, None]
    inside = np.all((local > np.asarray(BOX_LO)) & (local < np.asarray(BOX_HI)), axis=-1)
    centroid = pts.mean(0) if len(pts) else np.zeros(3)
    u = np.asarray(up, np.float64)
    u = u / max(np.linalg.norm(u), 1e-12)
    for i in range(m):
        idx = np.nonzero(inside[i])[0]
        if len(idx) >= CROP_POINTS:
            idx = idx[np.linspace(0, len(idx) - 1, CROP_POINTS).round().astype(int)]
        elif len(idx):
            idx = np.resize(idx, CROP_POINTS)
        if len(idx):
            crops[i] = local[i, idx]
    glob[:, :3] = np.einsum("j,mjk->mk", u, rot)
    glob[:, 3:6] = np.einsum("mj,mjk->mk", centroid[None] - t, rot)
    glob[:, 6] = np.asarray(widths, np.float64).reshape(-1) / 0.08
    glob[:, 7] = np.log1p(inside.sum(1)) / 7.0
    return crops, glob


class CropJudge(nn.Module):
    """Logit that a grasp holds the object and lifts it level, from
    :func:`crop_inputs`: ``crops (B, K, 3)``, ``glob (B, GLOBAL_DIM)`` -> ``(B,)``."""

    def __init__(self, width: int = 256):
        super().__init__()
        self.width = int(width)
        self.point_mlp = nn.Sequential(nn.Linear(3, 64), nn.ReLU(), nn.Linear(64, 128),
                                       nn.ReLU(), nn.Linear(128, self.width))
        self.head = nn.Sequential(nn.Linear(self.width + GLOBAL_DIM, 128), nn.ReLU(),
                                  nn.Linear(128, 64), nn.ReLU(), nn.Linear(64, 1))

    def forward(self, crops: torch.Tensor, glob: torch.Tensor) -> torch.Tensor:
        f = self.point_mlp(crops * _POINT_SCALE).amax(1)
        return self.head(torch.cat([f, glob], -1)).squeeze(-1)

    @torch.no_grad()
    def probability(self, points: np.ndarray, poses: np.ndarray, widths: np.ndarray,
                    up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
        """``C(G)`` in [0, 1] for each grasp, ``(M,)`` float64."""
        crops, glob = crop_inputs(points, poses, widths, up)
        if len(crops) == 0:
            return np.zeros(0)
        was = self.training
        self.eval()
        out = torch.sigmoid(self(torch.from_numpy(crops), torch.from_numpy(glob)))
        self.train(was)
        return out.numpy().astype(np.float64)


def load_crop_judge(path: str | Path) -> CropJudge:
    """A judgement saved by :func:`save_crop_judge`, checked against its card's sha256."""
    from safetensors.torch import load_file

    from .weights import read_card, sha256_of

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"crop judge weights {path} not found")
    card = read_card(path)
    if card.get("sha256") != sha256_of(path):
        raise ValueError(f"crop judge weights {path}: sha256 differs from its card's")
    net = CropJudge(width=int(card.get("width", 256)))
    net.load_state_dict(load_file(str(path)))
    return net.eval()


def save_crop_judge(net: CropJudge, path: str | Path, card: dict) -> dict:
    from safetensors.torch import save_file

    from .weights import write_card

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in net.state_dict().items()}, str(path))
    return write_card(path, {"name": path.stem, "version": "1", "width": net.width, **card})


def training_set(folders: Sequence[str | Path], *, num_points: int = 1024,
                 candidates: int = 16, seed: int = 0, progress: bool = True
                 ) -> dict[str, np.ndarray]:
    """Crops of every planner row (``planned.npz``) of ``folders`` and of up to
    ``candidates`` stable and as many failed labelled grasps each planned view saw (a
    finger contact within 1 cm of its points), on the view downsampled to
    ``num_points`` as the planner downsamples a cloud. Returns ``crops``, ``glob``,
    ``label`` (1 = held and lifted level), ``object`` (index into ``folders``) and
    ``planned`` (the row is a planner row)."""
    from tqdm import tqdm

    from .data.dataset import labelled_grasps, seen_by_view
    from .data.planned import load_planned
    from .data.views import VIEWS_FILE
    from .pipeline.preprocess import downsample

    rng = np.random.default_rng(seed)
    out: dict[str, list] = {k: [] for k in ("crops", "glob", "label", "object", "planned")}

    def add(k, crops, glob, label, planned):
        out["crops"].append(crops)
        out["glob"].append(glob)
        out["label"].append(np.asarray(label, bool))
        out["object"].append(np.full(len(label), k))
        out["planned"].append(np.full(len(label), planned))

    for k, folder in enumerate(tqdm(list(folders), desc="crops", unit="obj",
                                    disable=not progress)):
        folder = Path(folder)
        rows = load_planned(folder)
        if rows is None or len(rows["label"]) == 0:
            continue
        labelled = (labelled_grasps(folder) if (folder / "grasps.h5").is_file()
                    and candidates > 0 else None)
        with np.load(folder / VIEWS_FILE) as z:
            points, offsets = z["points"], z["offsets"]
        for v in np.unique(rows["view"]):
            p = downsample(np.asarray(points[offsets[v]:offsets[v + 1]], np.float32),
                           num_points).astype(np.float64)
            m = rows["view"] == v
            poses = np.tile(np.eye(4), (int(m.sum()), 1, 1))
            poses[:, :3, :3], poses[:, :3, 3] = rows["rot"][m], rows["centre"][m]
            add(k, *crop_inputs(p, poses, rows["width"][m]), rows["label"][m], True)
            if labelled is None:
                continue
            seen = np.nonzero(seen_by_view(labelled["all_contact"], p))[0]
            lab = labelled["all_label"]
            pick = np.concatenate([rng.permutation(seen[lab[seen]])[:candidates],
                                   rng.permutation(seen[~lab[seen]])[:candidates]])
            if len(pick) == 0:
                continue
            poses = np.tile(np.eye(4), (len(pick), 1, 1))
            poses[:, :3, :3] = labelled["all_rot"][pick]
            poses[:, :3, 3] = labelled["all_centre"][pick]
            add(k, *crop_inputs(p, poses, labelled["all_width"][pick]), lab[pick], False)
    if not out["label"]:
        raise ValueError("no planner rows (planned.npz) under the given folders: run "
                         "igsf-data planned first")
    return {k: np.concatenate(v) for k, v in out.items()}


def train_crop_judge(data: dict[str, np.ndarray], *, epochs: int = 8, batch_size: int = 256,
                     lr: float = 1e-3, seed: int = 0, threads: int = 0,
                     progress: bool = True, log=None) -> CropJudge:
    """Binary cross-entropy of :class:`CropJudge` on ``data`` (:func:`training_set`),
    Adam, 1 mm of jitter on the crops' points. Deterministic for a seed (CPU)."""
    from tqdm import tqdm

    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(seed)
    net = CropJudge()
    opt = torch.optim.Adam(net.parameters(), lr)
    x = torch.from_numpy(data["crops"])
    g = torch.from_numpy(data["glob"])
    y = torch.from_numpy(data["label"].astype(np.float32))
    gen = torch.Generator().manual_seed(seed)
    for ep in range(epochs):
        perm = torch.randperm(len(y), generator=gen)
        total = 0.0
        for i in tqdm(range(0, len(perm), batch_size), desc=f"epoch {ep + 1}/{epochs}",
                      disable=not progress):
            b = perm[i:i + batch_size]
            xb = x[b] + 0.001 * torch.randn(x[b].shape, generator=gen)
            loss = nn.functional.binary_cross_entropy_with_logits(net(xb, g[b]), y[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(b)
        if log is not None:
            log({"epoch": ep + 1, "loss": total / max(len(y), 1)})
    return net.eval()


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.crop_judge",
                                description="train the crop judgement C(G)")
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train", help="train on the planner rows of labelled object folders")
    t.add_argument("--data", nargs="+", required=True, help="object folders, or folders of them")
    t.add_argument("--out", type=Path, required=True, help="weights file (.safetensors)")
    t.add_argument("--epochs", type=int, default=8)
    t.add_argument("--candidates", type=int, default=16,
                   help="stable and failed labelled grasps per planned view")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=0)
    a = p.parse_args(argv)
    from .data.dataset import object_folders

    if a.epochs < 1:
        print("crop_judge: --epochs must be >= 1", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        folders = object_folders(a.data)
        data = training_set(folders, candidates=a.candidates, seed=a.seed)
    except (ValueError, FileNotFoundError) as e:
        print(f"crop_judge: {e}", file=sys.stderr)
        return 2
    losses = []
    net = train_crop_judge(data, epochs=a.epochs, seed=a.seed, threads=a.threads,
                           log=losses.append)
    secs = time.perf_counter() - t0
    card = save_crop_judge(net, a.out, {
        "train_command": "python -m model.crop_judge " + " ".join(argv or sys.argv[1:]),
        "rows": int(len(data["label"])), "planner_rows": int(data["planned"].sum()),
        "objects": int(len(np.unique(data["object"]))),
        "held_share": round(float(data["label"].mean()), 4),
        "epochs": a.epochs, "losses": [round(r["loss"], 5) for r in losses],
        "seconds": round(secs, 1)})
    print(f"wrote {a.out} ({card['rows']} rows, {secs:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
