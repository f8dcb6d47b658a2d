"""Reachability: the probability that a robot arm reaches a grasp, the request's
``reach`` (docs/design.md §9, "Reach").

A robot stack that sends ``reach = {robot, base}`` (the arm's base pose in the cloud's
frame) gets only grasps its arm reaches: the pre-grasp, the straight approach onto the
grasp and the straight lift, inside the joint limits (the harness's motion,
``sim_harness.panda``; a model trained on ``--label ok`` also keeps the arm clear of the
table it is mounted on). The planner
asks a small MLP per robot, trained on poses the harness's arm was asked to reach
(``igsf-harness reach-samples``); a pose counts as reachable at probability >=
:data:`THRESHOLD`, and the test joins the approach cone's in the constraints (a refined
grasp that leaves the reachable set is not returned).

The input is flip-invariant, as the parallel-jaw hand is: the grasp centre in the base
frame, its approach axis ``z``, and the closing axis ``x`` as ``x xᵀ`` (its sign does
not matter). Weights live beside the model's (``model/weights/reach_<robot>.safetensors``
with a card); inference is three small matrix products.

    python -m model.reach train --data data/reach --out model/weights/reach_panda.safetensors
"""
from __future__ import annotations

import argparse
import time
from functools import lru_cache
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

__all__ = ["ROBOTS", "THRESHOLD", "ReachModel", "load_reach_model", "reach_features",
           "robot_model"]

#: Robots the service knows, by the name a request gives, and their weights.
ROBOTS = {"panda": "reach_panda.safetensors"}
#: Probability at which a pose counts as reachable.
THRESHOLD = 0.5
#: Feature scaling: grasp centres about the base's workspace centre, over its size (m).
_CENTRE = np.array([0.55, 0.0, 0.2])
_SCALE = 0.35
FEATURES = 12


def reach_features(poses: np.ndarray) -> np.ndarray:
    """``(K, 12)`` float32 inputs for grasp-centre poses ``(K, 4, 4)`` in the base frame."""
    poses = np.asarray(poses, dtype=np.float64)
    x, z = poses[:, :3, 0], poses[:, :3, 2]
    xx = np.stack([x[:, 0] ** 2, x[:, 1] ** 2, x[:, 2] ** 2,
                   x[:, 0] * x[:, 1], x[:, 0] * x[:, 2], x[:, 1] * x[:, 2]], axis=1)
    p = (poses[:, :3, 3] - _CENTRE) / _SCALE
    return np.concatenate([p, z, xx], axis=1).astype(np.float32)


class ReachModel:
    """The MLP's layers ``[(weight (out, in), bias (out,)), ...]`` and its forward pass.

    The pass runs in torch on the caller's torch threads: numpy's BLAS starts its own
    thread pool per product, which for a few dozen poses on a busy machine costs 10x
    the arithmetic."""

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]], card: Optional[dict] = None):
        import torch

        self.layers = [(torch.as_tensor(np.asarray(w, np.float32)),
                        torch.as_tensor(np.asarray(b, np.float32))) for w, b in layers]
        self.card = card or {}

    def probability(self, poses: np.ndarray) -> np.ndarray:
        """``(K,)`` float64 probability that each pose ``(K, 4, 4)`` (base frame) is reached."""
        import torch
        from torch.nn.functional import linear

        with torch.no_grad():
            h = torch.from_numpy(reach_features(poses))
            for i, (w, b) in enumerate(self.layers):
                h = linear(h, w, b)
                if i < len(self.layers) - 1:
                    h = torch.relu_(h)
            return torch.sigmoid(h[:, 0]).double().numpy()

    def reachable(self, poses: np.ndarray) -> np.ndarray:
        return self.probability(poses) >= THRESHOLD


def _net(width: int, depth: int):
    from torch import nn

    mods, d = [], FEATURES
    for _ in range(depth):
        mods += [nn.Linear(d, width), nn.ReLU()]
        d = width
    mods.append(nn.Linear(d, 1))
    return nn.Sequential(*mods)


def _layers(net) -> list[tuple[np.ndarray, np.ndarray]]:
    from torch import nn

    return [(m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy())
            for m in net if isinstance(m, nn.Linear)]


def load_reach_model(path: str | Path) -> ReachModel:
    """A model saved by :func:`train`, checked against its card's sha256."""
    from safetensors.numpy import load_file

    from .weights import checked_card

    card = checked_card(path, "reach weights")
    t = load_file(str(path))
    n = len([k for k in t if k.endswith(".weight")])
    return ReachModel([(t[f"{i}.weight"], t[f"{i}.bias"]) for i in range(n)], card)


@lru_cache(maxsize=None)
def robot_model(robot: str) -> ReachModel:
    """The shipped model of a robot in :data:`ROBOTS` (loaded once)."""
    if robot not in ROBOTS:
        raise KeyError(robot)
    return load_reach_model(Path(__file__).parent / "weights" / ROBOTS[robot])


def load_samples(folder: Path, label: str = "reachable") -> tuple[np.ndarray, np.ndarray]:
    """Every ``chunk_*.npz`` under ``folder`` (``igsf-harness reach-samples``): grasp-centre
    poses ``(N, 4, 4)`` in the base frame and their ``label`` ``(N,)``: ``reachable``
    (the kinematics alone) or ``ok`` (reached with the arm clear of the table it is
    mounted on)."""
    files = sorted(Path(folder).glob("chunk_*.npz"))
    if not files:
        raise FileNotFoundError(f"no reach samples (chunk_*.npz) in {folder}")
    parts = [np.load(f) for f in files]
    missing = [f.name for f, p in zip(files, parts, strict=True) if label not in p]
    if missing:
        raise ValueError(f"reach samples in {folder} have no {label!r} labels "
                         f"({missing[0]}, ...); relabel them with igsf-harness reach-samples")
    return (np.concatenate([p["poses"] for p in parts]),
            np.concatenate([p[label] for p in parts]))


def train(data: Path | Sequence[Path], out: Path, *, width: int = 128, depth: int = 3,
          epochs: int = 60, holdout: float = 0.1, seed: int = 0, threads: int = 2,
          label: str = "reachable", card: Optional[dict] = None) -> dict:
    """Fit the MLP on ``igsf-harness reach-samples`` chunks' ``label``
    (:func:`load_samples`) of one folder or several; write weights and a card with the
    held-out accuracy. Returns the card."""
    import torch
    from safetensors.numpy import save_file
    from tqdm import tqdm

    from .weights import write_card

    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    folders = [Path(data)] if isinstance(data, (str, Path)) else [Path(d) for d in data]
    loaded = [load_samples(d, label) for d in folders]
    poses = np.concatenate([p for p, _ in loaded])
    reach = np.concatenate([r for _, r in loaded])
    feats = torch.from_numpy(reach_features(poses))
    labels = torch.from_numpy(reach.astype(np.float32))
    order = np.random.default_rng(seed).permutation(len(poses))
    n_hold = int(round(holdout * len(poses)))
    hold, fit = order[:n_hold], order[n_hold:]
    net = _net(width, depth)
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs)
    loss_fn = torch.nn.BCEWithLogitsLoss()
    t0 = time.perf_counter()
    losses = []
    for _ in tqdm(range(epochs), desc="reach model", unit="epoch"):
        perm = torch.from_numpy(np.random.default_rng(seed + len(losses)).permutation(fit))
        total = 0.0
        for i in range(0, len(perm), 256):
            idx = perm[i:i + 256]
            loss = loss_fn(net(feats[idx])[:, 0], labels[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        sched.step()
        losses.append(round(total / len(fit), 5))
    model = ReachModel(_layers(net))
    metrics = evaluate(model, poses[hold], reach[hold])
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_file({f"{i}.{k}": v.numpy() for i, (w, b) in enumerate(model.layers)
               for k, v in (("weight", w), ("bias", b))}, str(out))
    return write_card(out, {"name": out.stem, "version": "1", "width": width, "depth": depth,
                            "label": label, "data": [str(d) for d in folders],
                            "samples": int(len(poses)),
                            "positive_share": round(float(reach.mean()), 4), "epochs": epochs,
                            "losses": losses, "seconds": round(time.perf_counter() - t0, 1),
                            "holdout": metrics, **(card or {})})


def evaluate(model: ReachModel, poses: np.ndarray, reach: np.ndarray) -> dict:
    """Accuracy of ``model`` on labelled poses: accuracy, and the shares of the unreachable
    poses it calls reachable and of the reachable ones it refuses."""
    pred = model.reachable(poses)
    reach = np.asarray(reach, dtype=bool)
    return {"poses": int(len(reach)), "accuracy": round(float((pred == reach).mean()), 4),
            "unreachable_passed": round(float(pred[~reach].mean()), 4) if (~reach).any() else None,
            "reachable_refused": round(float((~pred[reach]).mean()), 4) if reach.any() else None}


def main(argv: Optional[list[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m model.reach", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train", help="fit a robot's reachability MLP on reach samples")
    t.add_argument("--data", type=Path, nargs="+", required=True,
                   help="folders of reach-samples chunks")
    t.add_argument("--out", type=Path, required=True, help="weights file (.safetensors)")
    t.add_argument("--width", type=int, default=128)
    t.add_argument("--depth", type=int, default=3)
    t.add_argument("--epochs", type=int, default=60)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--label", choices=("reachable", "ok"), default="reachable",
                   help="reachable: the kinematics alone (default, the shipped model's); "
                   "ok: reached with the arm clear of the table it is mounted on")
    args = ap.parse_args(argv)
    try:
        card = train(args.data, args.out, width=args.width, depth=args.depth,
                     epochs=args.epochs, threads=args.threads, label=args.label)
    except (FileNotFoundError, ValueError) as exc:
        raise SystemExit(f"python -m model.reach: {exc}") from None
    print({k: card[k] for k in ("samples", "label", "positive_share", "holdout", "seconds")})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
