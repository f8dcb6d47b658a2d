"""``igsf-train``: train an IGSF network on generated (or real) views.

    igsf-train --config compact --data data/train --val data/test --steps 4000 \\
        --batch-size 32 --out runs/compact
    torchrun --nproc-per-node 4 -m model.train ...      # several GPUs (DDP)

Adam (lr 1e-4, batch 32 by default), the losses of eq. 17, the design's augmentations.
A ``-contact`` config (``compact-contact``) also trains the grasp field's contact stream,
fed the labelled grasp of each positive query; ``--init-from`` may then name weights
without the stream (the shipped ``compact``): everything else starts from them, the
stream from its initialisation.
Checkpoints every ``--ckpt-every`` steps to ``OUT/checkpoint.pt`` and resumes from it
(``--resume``, on by default); per-interval train losses and per-evaluation validation
metrics go to ``OUT/log.jsonl``; the last validation report to ``OUT/val.json``; the
final weights to ``OUT/<name>.safetensors`` with their card.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

import torch
from torch.utils.data import DataLoader

from .config import get_config
from .igsf import IGSF, read_weights_config
from .losses import contact_teacher_poses, held_poses, igsf_loss


@dataclass
class TrainConfig:
    config: str = "compact"
    data: list[str] = field(default_factory=lambda: ["data/train"])
    val: Optional[str] = "data/test"
    out: str = "runs/compact"
    name: str = "igsf_compact"
    steps: int = 4000
    batch_size: int = 32
    lr: float = 1e-4
    #: With ``lr_final`` set, the rate falls from ``lr`` to ``lr_final`` along a cosine
    #: between steps ``lr_decay_from`` and ``steps`` (a fine-tune phase of a resumed run).
    lr_final: Optional[float] = None
    lr_decay_from: int = 0
    #: The rotation stream's rate is ``lr`` times this (a stream to re-learn while the
    #: rest is fine-tuned); 1 keeps one parameter group.
    rotation_lr_scale: float = 1.0
    #: Start a new run from these weights (a checkpoint.pt or .safetensors file): fresh
    #: optimiser, step 0. Ignored when OUT already holds a checkpoint to resume.
    init_from: Optional[str] = None
    weight_decay: float = 0.0
    queries: int = 256
    positive_share: float = 0.5
    unlabelled_negative: bool = True
    seed: int = 0
    workers: int = 1
    threads: int = 0
    log_every: int = 25
    ckpt_every: int = 200
    eval_every: int = 1000
    val_views: int = 200
    resume: bool = True
    max_minutes: float = 0.0
    #: Of the ``HELD_GRASPS`` labelled grasps per view the held judgement learns from, how
    #: many failed ones are colliding poses instead (``GraspViewDataset(held_colliding=)``);
    #: only for configs with the held judgement.
    held_colliding: int = 0
    #: Of the same rows, how many come from the view's planner rows (``planned.npz``,
    #: ``igsf-data planned``; ``GraspViewDataset(held_planned=)``) where it has them.
    held_planned: int = 0

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "queries", "log_every", "ckpt_every", "eval_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if self.lr_final is not None and not 0 < self.lr_final <= self.lr:
            raise ValueError(f"lr_final must lie in (0, lr], got {self.lr_final}")
        if not self.rotation_lr_scale > 0:
            raise ValueError(f"rotation_lr_scale must be > 0, got {self.rotation_lr_scale}")
        if self.init_from is not None and not Path(self.init_from).is_file():
            raise ValueError(f"init_from {self.init_from!r} is not a file")
        if not 0 <= self.lr_decay_from < self.steps:
            raise ValueError(f"lr_decay_from must lie in [0, steps), got {self.lr_decay_from}")
        if not 0.0 <= self.positive_share <= 1.0:
            raise ValueError(f"positive_share must lie in [0, 1], got {self.positive_share}")
        if not 0 <= self.held_colliding <= HELD_GRASPS // 2:
            raise ValueError(f"held_colliding must lie in 0..{HELD_GRASPS // 2} (the failed "
                             f"half of the {HELD_GRASPS} held rows), got {self.held_colliding}")
        rest = HELD_GRASPS - self.held_planned
        if not 0 <= self.held_planned <= HELD_GRASPS or self.held_colliding > rest - rest // 2:
            raise ValueError(f"held_planned must lie in 0..{HELD_GRASPS} (the held rows) and "
                             f"leave the {self.held_colliding} colliding rows room in the "
                             f"failed half of the rest, got {self.held_planned}")
        get_config(self.config)  # raises, listing the known names


def learning_rate(tc: TrainConfig, step: int) -> float:
    """The rate for optimiser step ``step`` (0-based); a pure function of the config, so a
    resumed run follows the same schedule (and a new ``--lr`` wins over the checkpoint's)."""
    if tc.lr_final is None or step < tc.lr_decay_from:
        return tc.lr
    t = (step - tc.lr_decay_from) / max(1, tc.steps - tc.lr_decay_from)
    return tc.lr_final + 0.5 * (tc.lr - tc.lr_final) * (1.0 + math.cos(math.pi * min(t, 1.0)))


def sample_queries(grasp_pos: torch.Tensor, q: int, share: float,
                   gen: torch.Generator) -> torch.Tensor:
    """Training queries ``(B, q)``: up to ``share·q`` positives per cloud, the rest drawn
    uniformly from all points (so the stability stream sees the cloud as the planner's
    FPS queries do)."""
    b, n = grasp_pos.shape
    out = torch.empty(b, q, dtype=torch.long)
    for i in range(b):
        pos = torch.nonzero(grasp_pos[i] > 0.5).flatten()
        k = min(int(round(share * q)), len(pos))
        pick = pos[torch.randperm(len(pos), generator=gen)[:k]] if k else pos[:0]
        rest = torch.randint(0, n, (q - k,), generator=gen)
        out[i] = torch.cat([pick, rest])
    return out


def _dist() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        torch.distributed.init_process_group(backend)
    rank = torch.distributed.get_rank() if world > 1 else 0
    return rank, world


def _device(rank: int) -> torch.device:
    if torch.cuda.is_available():
        local = int(os.environ.get("LOCAL_RANK", rank))
        torch.cuda.set_device(local)
        return torch.device("cuda", local)
    return torch.device("cpu")


def train(tc: TrainConfig) -> dict:
    """Run (or resume) one training job; returns the final validation report."""
    from tqdm import tqdm

    from .data.dataset import GraspViewDataset

    rank, world = _dist()
    device = _device(rank)
    if tc.threads:
        torch.set_num_threads(tc.threads)
    torch.manual_seed(tc.seed + rank)
    out = Path(tc.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = get_config(tc.config)
    net = IGSF(cfg).to(device)
    opt = torch.optim.Adam(_param_groups(net, tc), lr=tc.lr, weight_decay=tc.weight_decay)
    step, elapsed = 0, 0.0
    ckpt = out / "checkpoint.pt"
    if tc.init_from and not (tc.resume and ckpt.is_file()):
        _init_weights(net, tc.init_from, device)
        if rank == 0:
            print(f"initialised from {tc.init_from}")
    if tc.resume and ckpt.is_file():
        state = torch.load(ckpt, map_location=device, weights_only=True)
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optim"])
        step, elapsed = int(state["step"]), float(state.get("elapsed", 0.0))
        if rank == 0:
            print(f"resumed from {ckpt} at step {step}")
    model = net
    if world > 1:
        model = torch.nn.parallel.DistributedDataParallel(
            net, device_ids=[device.index] if device.type == "cuda" else None)

    ds = GraspViewDataset(tc.data, cfg.encoder.num_points, augment=True, seed=tc.seed,
                          progress=rank == 0,
                          held_grasps=HELD_GRASPS if cfg.use_held_head else 0,
                          held_colliding=tc.held_colliding if cfg.use_held_head else 0,
                          held_planned=tc.held_planned if cfg.use_held_head else 0)
    sampler = (torch.utils.data.distributed.DistributedSampler(ds, seed=tc.seed)
               if world > 1 else None)
    gen = torch.Generator().manual_seed(tc.seed * 1000 + rank)
    val_ds = None
    if tc.val and rank == 0:
        val_ds = GraspViewDataset(tc.val, cfg.encoder.num_points, augment=False, progress=True)
    steps_per_epoch = max(1, len(ds) // (tc.batch_size * world))
    log = (out / "log.jsonl").open("a") if rank == 0 else None
    if rank == 0:
        (out / "train_config.json").write_text(json.dumps(asdict(tc), indent=2) + "\n")
        print(f"{len(ds)} training views, {steps_per_epoch} steps per epoch, "
              f"{net.num_parameters():,} parameters, device {device}")
    bar = tqdm(total=tc.steps, initial=step, desc="train", disable=rank != 0, unit="step")
    report: dict = {}
    t_start = time.perf_counter() - elapsed
    running: dict[str, float] = {}
    n_run = 0
    stop = False
    while step < tc.steps and not stop:
        epoch = step // steps_per_epoch
        ds.set_epoch(epoch)
        if sampler is not None:
            sampler.set_epoch(epoch)
        loader = DataLoader(ds, batch_size=tc.batch_size, shuffle=sampler is None,
                            sampler=sampler, num_workers=tc.workers, drop_last=True,
                            generator=torch.Generator().manual_seed(tc.seed + epoch),
                            persistent_workers=False)
        skip = step % steps_per_epoch  # resume mid-epoch: same order, skip what was done
        for b_i, batch in enumerate(loader):
            if b_i < skip:
                continue
            if step >= tc.steps:
                break
            model.train()
            batch = {k: v.to(device) for k, v in batch.items()}
            if tc.unlabelled_negative:
                # Contact-GraspNet: a point without a stable contact nearby is a negative.
                batch["grasp_neg"] = 1.0 - batch["grasp_pos"]
            qidx = sample_queries(batch["grasp_pos"].cpu(), tc.queries, tc.positive_share,
                                  gen).to(device)
            teacher = (contact_teacher_poses(batch, batch["points"], qidx)
                       if cfg.use_contact_head else None)
            pred = model(batch["points"], query_idx=qidx, contact_poses=teacher)
            judged = (net.judge_grasps(batch["points"], held_poses(batch), output=pred)
                      if cfg.use_held_head else None)
            losses = igsf_loss(pred, batch, cfg.loss, judged)
            opt.zero_grad(set_to_none=True)
            losses["total"].backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
            for group in opt.param_groups:
                group["lr"] = learning_rate(tc, step) * group.get("lr_scale", 1.0)
            opt.step()
            step += 1
            for k, v in losses.items():
                running[k] = running.get(k, 0.0) + float(v.detach())
            n_run += 1
            bar.update(1)
            if rank == 0 and step % tc.log_every == 0:
                row = {"step": step, "epoch": epoch, "lr": learning_rate(tc, step - 1),
                       "time_s": round(time.perf_counter() - t_start, 1),
                       **{f"train_{k}": round(v / n_run, 5) for k, v in running.items()}}
                log.write(json.dumps(row) + "\n")
                log.flush()
                bar.set_postfix(loss=f"{row['train_total']:.3f}")
                running, n_run = {}, 0
            if rank == 0 and step % tc.ckpt_every == 0:
                _save_ckpt(ckpt, net, opt, step, time.perf_counter() - t_start)
            if rank == 0 and val_ds is not None and step % tc.eval_every == 0:
                report = _validate(net, val_ds, tc, device, step, log, out)
            if tc.max_minutes and (time.perf_counter() - t_start) / 60 > tc.max_minutes:
                stop = True
                break
    bar.close()
    if rank == 0:
        _save_ckpt(ckpt, net, opt, step, time.perf_counter() - t_start)
        if val_ds is not None and (not report or report.get("step") != step):
            report = _validate(net, val_ds, tc, device, step, log, out)
        _export(net, tc, out, step, time.perf_counter() - t_start, report)
        log.close()
    if world > 1:
        torch.distributed.destroy_process_group()
    return report


def _param_groups(net, tc: TrainConfig) -> list[dict]:
    rot = getattr(net.grasp_field, "rotation", None)  # absent in the single-stream head
    if tc.rotation_lr_scale == 1.0 or rot is None:
        return [{"params": list(net.parameters())}]
    ids = {id(p) for p in rot.parameters()}
    return [{"params": [p for p in net.parameters() if id(p) not in ids]},
            {"params": list(rot.parameters()), "lr_scale": tc.rotation_lr_scale}]


#: Labelled grasps per training view that the held judgement is trained on.
HELD_GRASPS = 64


#: Parameters that a warm start may find missing from its weights: the contact stream,
#: new to a network whose weights were trained without it.
_NEW_STREAM_PREFIX = "grasp_field.contact."


def _init_weights(net, path: str, device) -> None:
    """Load ``path`` into ``net``. The file must hold the same network, except that a
    network with the contact stream accepts weights without it (the stream keeps its
    initialisation), and one with the held judgement accepts weights without that (its
    hidden layers start as a copy of the contact stream's, when the file has one);
    anything else raises ``ValueError``."""
    new_held = False
    if str(path).endswith(".safetensors"):
        from safetensors.torch import load_file

        stored = read_weights_config(path)
        new_contact = net.cfg.use_contact_head and not stored.use_contact_head
        new_held = net.cfg.use_held_head and not stored.use_held_head
        if not (new_contact or new_held):
            net.load_weights(path)  # refuses a file of another config
            return
        if _structure(stored) != _structure(net.cfg):
            raise ValueError(f"{path}: stored config (variant {stored.variant!r}) differs from "
                             f"this network's (variant {net.cfg.variant!r}) beyond the "
                             "contact stream")
        state = load_file(str(path), device=str(device))
    else:
        state = torch.load(path, map_location=device, weights_only=True)["model"]
        new_held = net.cfg.use_held_head and not any(k.startswith(_HELD_PREFIX) for k in state)
    missing, unexpected = net.load_state_dict(state, strict=False)
    bad = [k for k in missing if not k.startswith(_NEW_STREAM_PREFIX)]
    if (missing and not net.cfg.use_contact_head) or bad or unexpected:
        raise ValueError(f"{path} does not fit config {net.cfg.variant!r}: missing "
                         f"{bad or missing}, unexpected {list(unexpected)}")
    stream = net.grasp_field.contact
    if new_held and stream is not None and any(k.startswith(_CONTACT_MLP_PREFIX) for k in state):
        with torch.no_grad():
            src, dst = stream.mlp.state_dict(), stream.held.state_dict()
            for k, v in dst.items():
                if not k.startswith("out."):
                    v.copy_(src[k])


#: The contact stream's held judgement, and its per-finger region MLP.
_HELD_PREFIX = "grasp_field.contact.held."
_CONTACT_MLP_PREFIX = "grasp_field.contact.mlp."


def _structure(cfg) -> dict:
    """The parts of a config that shape the tensors, other than the contact stream."""
    d = cfg.to_dict()
    return {k: v for k, v in d.items()
            if k not in ("variant", "loss", "use_contact_head", "use_held_head")}


def _save_ckpt(path: Path, net, opt, step: int, elapsed: float) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"model": net.state_dict(), "optim": opt.state_dict(), "step": step,
                "elapsed": elapsed}, tmp)
    os.replace(tmp, path)


def _validate(net, val_ds, tc: TrainConfig, device, step: int, log, out: Path) -> dict:
    from .evaluate import evaluate_network

    report = evaluate_network(net, val_ds, max_views=tc.val_views, device=device)
    report["step"] = step
    (out / "val.json").write_text(json.dumps(report, indent=2) + "\n")
    log.write(json.dumps({"step": step, **{f"val_{k}": v for k, v in report.items()
                                           if isinstance(v, (int, float))}}) + "\n")
    log.flush()
    return report


def _export(net, tc: TrainConfig, out: Path, step: int, seconds: float, report: dict) -> Path:
    from .weights import write_card

    path = out / f"{tc.name}.safetensors"
    net.save_weights(path)
    write_card(path, {
        "name": tc.name,
        "version": "1",
        "config_name": tc.config,
        "config": net.cfg.to_dict(),
        "train_command": "igsf-train " + " ".join(_cli_args(tc)),
        "train_config": asdict(tc),
        "steps": step,
        "training_time_s": round(seconds, 1),
        "hardware": f"{platform.processor() or platform.machine()}, "
                    f"{os.cpu_count()} CPU threads" + (
                        f", {torch.cuda.get_device_name()}" if torch.cuda.is_available() else ""),
        "metrics": {k: v for k, v in report.items() if isinstance(v, (int, float))},
    })
    return path


def _cli_args(tc: TrainConfig) -> list[str]:
    return ["--config", tc.config, "--data", *tc.data, "--val", str(tc.val), "--out", tc.out,
            "--name", tc.name, "--steps", str(tc.steps), "--batch-size", str(tc.batch_size),
            "--lr", str(tc.lr), "--seed", str(tc.seed)] + (
                ["--lr-final", str(tc.lr_final), "--lr-decay-from", str(tc.lr_decay_from)]
                if tc.lr_final is not None else []) + (
                ["--rotation-lr-scale", str(tc.rotation_lr_scale)]
                if tc.rotation_lr_scale != 1.0 else []) + (
                ["--init-from", tc.init_from] if tc.init_from else []) + (
                ["--held-colliding", str(tc.held_colliding)] if tc.held_colliding else []) + (
                ["--held-planned", str(tc.held_planned)] if tc.held_planned else [])


def build_parser() -> argparse.ArgumentParser:
    d = TrainConfig()
    p = argparse.ArgumentParser(prog="igsf-train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default=d.config, help="model config (compact, paper, variants)")
    p.add_argument("--data", nargs="+", default=d.data, help="training data folder(s)")
    p.add_argument("--val", default=d.val, help="validation data folder ('' to skip)")
    p.add_argument("--out", default=d.out)
    p.add_argument("--name", default=d.name, help="weights file name (without suffix)")
    p.add_argument("--steps", type=int, default=d.steps)
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--lr", type=float, default=d.lr,
                   help="learning rate (applies to a resumed run too)")
    p.add_argument("--lr-final", type=float, default=d.lr_final,
                   help="cosine-decay the rate to this value by --steps")
    p.add_argument("--lr-decay-from", type=int, default=d.lr_decay_from,
                   help="step at which the cosine decay starts (default 0)")
    p.add_argument("--rotation-lr-scale", type=float, default=d.rotation_lr_scale,
                   help="the rotation stream learns at --lr times this (default 1)")
    p.add_argument("--init-from", default=d.init_from,
                   help="start a new run from these weights (checkpoint.pt or .safetensors)")
    p.add_argument("--queries", type=int, default=d.queries)
    p.add_argument("--held-colliding", type=int, default=d.held_colliding,
                   help=f"of the {HELD_GRASPS} labelled grasps per view the held judgement "
                        f"learns from, how many failed ones are colliding poses instead "
                        f"(configs with the held judgement; 0: none)")
    p.add_argument("--held-planned", type=int, default=d.held_planned,
                   help=f"of the same {HELD_GRASPS} rows, how many come from the view's "
                        f"planner rows (planned.npz, written by igsf-data planned) where it "
                        f"has them (0: none)")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--workers", type=int, default=d.workers, help="DataLoader workers")
    p.add_argument("--threads", type=int, default=d.threads, help="torch threads (0 = default)")
    p.add_argument("--log-every", type=int, default=d.log_every)
    p.add_argument("--ckpt-every", type=int, default=d.ckpt_every)
    p.add_argument("--eval-every", type=int, default=d.eval_every)
    p.add_argument("--val-views", type=int, default=d.val_views)
    p.add_argument("--max-minutes", type=float, default=d.max_minutes,
                   help="stop (and export) once the run's training time, counted across "
                        "resumes, passes this; resume later with a larger value")
    p.add_argument("--no-resume", dest="resume", action="store_false")
    return p


def main(argv: Optional[list[str]] = None) -> int:
    from .data.dataset import labelled_folders

    a = build_parser().parse_args(argv)
    try:
        tc = TrainConfig(config=a.config, data=a.data, val=a.val or None, out=a.out,
                         name=a.name, steps=a.steps, batch_size=a.batch_size, lr=a.lr,
                         lr_final=a.lr_final, lr_decay_from=a.lr_decay_from,
                         rotation_lr_scale=a.rotation_lr_scale, init_from=a.init_from,
                         queries=a.queries, seed=a.seed, workers=a.workers, threads=a.threads,
                         log_every=a.log_every, ckpt_every=a.ckpt_every,
                         eval_every=a.eval_every, val_views=a.val_views, resume=a.resume,
                         max_minutes=a.max_minutes, held_colliding=a.held_colliding,
                         held_planned=a.held_planned)
        labelled_folders(tc.data)
        if tc.val:
            labelled_folders(tc.val)
    except ValueError as exc:
        print(f"igsf-train: {exc}")
        return 2
    report = train(tc)
    if report:
        print(json.dumps({k: v for k, v in report.items() if not isinstance(v, dict)}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
