"""Training loss of IGSF (paper eq. 17)::

    L = λ_t L_trans + λ_r L_rot + λ_s L_stab + λ_w L_width + λ_ce L_CE + λ_dice L_Dice

- ``L_trans``: Smooth-L1 on the grasp-centre offset, positives only, in units of
  ``translation_scale`` (quadratic below ~1 cm, linear above).
- ``L_rot``: ``1 - max(|<q, q*>|, |<q, q* ⊗ (0,0,0,1)>|)``, positives only. ``|·|``
  makes it invariant to ``q -> -q``; the second term is the target turned 180° about its
  approach axis (``R* Rz(π)``), the parallel-jaw symmetry (docs/design.md §2). It equals
  ``1 - cos(θ/2)`` for the smaller geodesic angle ``θ`` of the two twins.
- ``L_width``: Smooth-L1 on the jaw opening, positives only.
- ``L_stab``: BCE on the stability logit over labelled queries (positive or negative).
- ``L_CE + L_Dice``: per-point region cross-entropy plus soft Dice, ignoring points
  labelled ``NO_REGION``.
- ``L_contact`` (networks with the contact stream, weight ``contact_ce``): cross-entropy
  of each finger's touched region (``NO_REGION`` is the stream's "none" class), over the
  positive queries whose grasp's label records where its fingers touched
  (``grasp_touched_valid``). The stream is fed that labelled grasp's pose
  (:func:`contact_teacher_poses`), so it learns where the fingers of a given grasp land.
- ``L_held`` (networks with the held judgement, weight ``held_bce``): binary
  cross-entropy of the stream's held-level logit over labelled grasps at their exact
  poses, stable and failed (the dataset's ``held_*`` items, :func:`held_poses`), plus the
  contact cross-entropy of those grasps' fingers (failed grasps too), in ``contact_ce``.

Targets are per input point, as the dataset stores them; the query targets are
gathered at ``output.query_idx``.
"""
from __future__ import annotations

from typing import Mapping

import torch
from torch.nn import functional as F

from .config import LossConfig
from .data.regions import NO_REGION
from .grasp_field import NO_CONTACT
from .igsf import GraspPoses, IGSFOutput
from .ops import gather_points

__all__ = ["quat_multiply", "flip_about_approach", "rotation_loss", "dice_loss",
           "igsf_loss", "contact_loss", "contact_teacher_poses", "TARGET_KEYS",
           "CONTACT_TARGET_KEYS", "held_poses", "held_loss"]

#: Per-point target tensors the loss reads (B batch, N points)
TARGET_KEYS = ("grasp_pos", "grasp_neg", "grasp_offset", "grasp_quat", "grasp_width", "regions")
#: Per-point targets of the contact stream (B, N, 2) and (B, N), read when present
CONTACT_TARGET_KEYS = ("grasp_touched", "grasp_touched_valid")


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of wxyz quaternions ``(..., 4)`` (broadcasting): the rotation
    ``R(a) R(b)``."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], -1)


_RZ_PI = (0.0, 0.0, 0.0, 1.0)  # wxyz of a 180° turn about z


def flip_about_approach(q: torch.Tensor) -> torch.Tensor:
    """The symmetric twin of a grasp, ``q ⊗ (0, 0, 0, 1)``: ``R Rz(π)``, a 180° turn about
    the grasp's own approach axis ``z``. ``(..., 4) -> (..., 4)``, wxyz."""
    return quat_multiply(q, q.new_tensor(_RZ_PI))


def rotation_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Sign- and symmetry-invariant quaternion distance, elementwise.

    ``pred``, ``target`` : (..., 4) wxyz (``pred`` unit, ``target`` normalised here)
    -> (...,) in ``[0, 1 - 1/√2]``, zero iff the rotations agree up to the 180° flip.
    """
    t = F.normalize(target, dim=-1)
    d1 = (pred * t).sum(-1).abs()
    d2 = (pred * flip_about_approach(t)).sum(-1).abs()
    return 1.0 - torch.maximum(d1, d2)


def dice_loss(probs: torch.Tensor, labels: torch.Tensor, valid: torch.Tensor,
              smooth: float = 1.0) -> torch.Tensor:
    """Soft Dice loss over classes present in the labels.

    ``probs (B, N, R)``, ``labels (B, N)`` long, ``valid (B, N)`` bool -> scalar.
    Sums run over the whole batch; classes absent from the labels are left to the
    cross-entropy (their Dice would only reward predicting nothing).
    """
    r = probs.shape[-1]
    v = valid.unsqueeze(-1).to(probs.dtype)
    onehot = F.one_hot(labels.clamp_min(0), r).to(probs.dtype) * v
    p = probs * v
    inter = (p * onehot).sum((0, 1))
    denom = p.sum((0, 1)) + onehot.sum((0, 1))
    dice = 1.0 - (2.0 * inter + smooth) / (denom + smooth)
    present = onehot.sum((0, 1)) > 0
    if not bool(present.any()):
        return probs.sum() * 0.0
    return dice[present].mean()


def _masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    # where, not multiply: targets of unlabelled points may be NaN placeholders
    return torch.where(mask, x, torch.zeros_like(x)).sum() / mask.sum().clamp_min(1)


def _nearest_member(out, targets, idx, pos, off_t, rot, width_t):
    """Per positive query, the member of its grasp set whose rotation is nearest the
    prediction: its offset (B, Q, 3), rotation loss (B, Q) and width (B, Q). Queries
    without a valid member keep the single targets."""
    dev = out.offsets.device
    k = targets["grasp_set_quat"].shape[2]
    b, q = idx.shape

    def gather(t: torch.Tensor) -> torch.Tensor:  # (B, N, K, ...) -> (B, Q, K, ...)
        t = t.to(dev).float()
        tail = t.shape[3:]
        ix = idx.reshape(b, q, 1, *([1] * len(tail))).expand(b, q, k, *tail)
        return torch.gather(t, 1, ix)

    valid = (gather(targets["grasp_set_valid"]) > 0.5) & pos.unsqueeze(-1)
    quat = torch.where(valid.unsqueeze(-1), gather(targets["grasp_set_quat"]),
                       out.quats.new_tensor([1.0, 0.0, 0.0, 0.0]))
    r = rotation_loss(out.quats.unsqueeze(2), quat)
    best = torch.where(valid, r, torch.full_like(r, float("inf"))).argmin(-1, keepdim=True)
    has = valid.any(-1)
    offs = torch.where(valid.unsqueeze(-1), gather(targets["grasp_set_offset"]), 0.0)
    width = torch.where(valid, gather(targets["grasp_set_width"]), 0.0)
    pick_off = torch.gather(offs, 2, best.unsqueeze(-1).expand(b, q, 1, 3))[:, :, 0]
    return (torch.where(has.unsqueeze(-1), pick_off, off_t),
            torch.where(has, torch.gather(r, 2, best)[..., 0], rot),
            torch.where(has, torch.gather(width, 2, best)[..., 0], width_t))


def _gather_rows(t: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``t (B, N, ...)`` at ``idx (B, Q)`` -> ``(B, Q, ...)``."""
    t = t.to(idx.device)
    b, q = idx.shape
    tail = t.shape[2:]
    ix = idx.reshape(b, q, *([1] * len(tail))).expand(b, q, *tail)
    return torch.gather(t, 1, ix)


def contact_teacher_poses(targets: Mapping[str, torch.Tensor], points: torch.Tensor,
                          query_idx: torch.Tensor) -> GraspPoses:
    """The labelled grasp of each query (``grasp_offset``, ``grasp_quat``,
    ``grasp_width`` at ``query_idx``; the centre is the point plus its offset), to feed
    the contact stream in training (``IGSF.forward(..., contact_poses=...)``). Its mask
    is set at the positive queries whose label records touched regions."""
    idx = query_idx.long()
    pts = _gather_rows(points, idx)
    mask = _gather_rows(targets["grasp_pos"].float(), idx) > 0.5
    if "grasp_touched_valid" in targets:
        mask &= _gather_rows(targets["grasp_touched_valid"].float(), idx) > 0.5
    else:
        mask &= False
    return GraspPoses(
        centres=pts + _gather_rows(targets["grasp_offset"].to(pts.dtype), idx),
        quats=_gather_rows(targets["grasp_quat"].to(pts.dtype), idx),
        widths=_gather_rows(targets["grasp_width"].to(pts.dtype), idx),
        mask=mask)


def held_poses(targets: Mapping[str, torch.Tensor]) -> GraspPoses:
    """The labelled grasps of the batch's ``held_*`` items, to judge in training
    (``IGSF.judge_grasps``); ``mask`` marks the real rows (``held_valid``)."""
    return GraspPoses(centres=targets["held_centre"].float(),
                      quats=targets["held_quat"].float(),
                      widths=targets["held_width"].float(),
                      mask=targets["held_valid"].float() > 0.5)


def held_loss(logits: torch.Tensor, label: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean binary cross-entropy of held-level logits ``(...)`` against 0/1 ``label``
    over the ``valid`` rows (0 with no gradient when none is valid)."""
    v = valid.to(logits.device).bool()
    if not bool(v.any()):
        return logits.sum() * 0.0
    return F.binary_cross_entropy_with_logits(logits[v], label.to(logits.device).float()[v])


def contact_loss(logits: torch.Tensor, touched: torch.Tensor,
                 valid: torch.Tensor) -> torch.Tensor:
    """Mean cross-entropy of the per-finger touched region over the valid grasps.

    ``logits (..., 2, R + 1)``, ``touched (..., 2)`` region index per finger or
    ``NO_REGION`` (the "none" class), ``valid (...)`` bool -> scalar (0 with no gradient
    when nothing is valid)."""
    t = touched.to(logits.device).long()
    t = torch.where(t == NO_REGION, torch.full_like(t, NO_CONTACT), t)
    v = valid.to(logits.device).bool()
    if not bool(v.any()):
        return logits.sum() * 0.0
    return F.cross_entropy(logits[v].reshape(-1, logits.shape[-1]), t[v].reshape(-1))


def igsf_loss(out: IGSFOutput, targets: Mapping[str, torch.Tensor],
              cfg: LossConfig | None = None,
              judged: tuple[torch.Tensor, torch.Tensor] | None = None,
              ) -> dict[str, torch.Tensor]:
    """Eq. 17.

    Parameters
    ----------
    out : the network output; needs ``out.query_idx`` (queries at input points)
    targets : per input point, ``B`` clouds, ``N`` points:
        ``grasp_pos (B, N)`` bool/0-1, the point is a positive query;
        ``grasp_neg (B, N)`` bool/0-1, a labelled negative (neither = unlabelled);
        ``grasp_offset (B, N, 3)`` grasp centre - point, metres;
        ``grasp_quat (B, N, 4)`` wxyz; ``grasp_width (B, N)`` metres;
        ``regions (B, N)`` long region index or ``NO_REGION`` (-1);
        optionally the set of stable grasps per point, ``grasp_set_valid (B, N, K)``,
        ``grasp_set_offset (B, N, K, 3)``, ``grasp_set_quat (B, N, K, 4)``,
        ``grasp_set_width (B, N, K)``: each positive query is then scored against the
        member nearest its predicted rotation (translation and width follow that member),
        so the rotation regresses one mode instead of the mean of several;
        for a network with the contact stream, ``grasp_touched (B, N, 2)`` long, the
        region each finger of the point's grasp touched (``NO_REGION`` for none), and
        ``grasp_touched_valid (B, N)`` 0/1, where that is recorded
    cfg : weights and scales (default :class:`LossConfig`)
    judged : for a network with the held judgement, its ``(contact logits (B, E, 2, R +
        1), held logits (B, E))`` of the batch's labelled grasps (:func:`held_poses`,
        ``IGSF.judge_grasps``); the targets then hold ``held_label``, ``held_touched``
        and ``held_valid``

    Returns
    -------
    dict of scalar tensors: ``translation``, ``rotation``, ``width``, ``stability``,
    ``region_ce``, ``region_dice`` (unweighted components), with the contact stream also
    ``contact_ce``, and ``total`` (weighted sum). Components without labels in the batch
    are 0 (and carry no gradient). ``contact_ce`` is scored on ``out.contact_logits`` as
    they are: train by feeding the labelled poses (:func:`contact_teacher_poses`).
    """
    cfg = cfg or LossConfig()
    if out.query_idx is None:
        raise ValueError("igsf_loss needs queries at input points (out.query_idx); "
                         "arbitrary query points have no per-point targets")
    missing = [k for k in TARGET_KEYS if k not in targets]
    if missing:
        raise ValueError(f"targets lack {', '.join(missing)}; expected {', '.join(TARGET_KEYS)}")
    idx = out.query_idx
    pts_pos = targets["grasp_pos"]
    b, n = pts_pos.shape[:2]
    if idx.shape[0] != b:
        raise ValueError(f"targets are for {b} clouds, the output for {idx.shape[0]}")

    def at_queries(t: torch.Tensor) -> torch.Tensor:
        t = t.to(out.offsets.device)
        if t.dim() == 2:
            return torch.gather(t, 1, idx)
        return gather_points(t, idx)

    pos = at_queries(targets["grasp_pos"].float()) > 0.5
    neg = at_queries(targets["grasp_neg"].float()) > 0.5
    # Pose targets of non-positive points are never used; zero them so that NaN
    # placeholders cannot reach the loss or (as 0 * NaN) its gradient.
    p3 = pos.unsqueeze(-1)
    off_t = torch.where(p3, at_queries(targets["grasp_offset"].float()), 0.0)
    quat_t = torch.where(p3, at_queries(targets["grasp_quat"].float()),
                         off_t.new_tensor([1.0, 0.0, 0.0, 0.0]))
    width_t = torch.where(pos, at_queries(targets["grasp_width"].float()), 0.0)

    rot = rotation_loss(out.quats, quat_t)
    if "grasp_set_quat" in targets:
        off_t, rot, width_t = _nearest_member(out, targets, idx, pos, off_t, rot, width_t)
    s = cfg.translation_scale
    trans = F.smooth_l1_loss(out.offsets / s, off_t / s, reduction="none", beta=1.0).sum(-1)
    l_trans = _masked_mean(trans, pos)
    l_rot = _masked_mean(rot, pos)
    w = cfg.width_scale
    l_width = _masked_mean(F.smooth_l1_loss(out.widths / w, width_t / w, reduction="none",
                                            beta=1.0), pos)
    labelled = pos | neg
    bce = F.binary_cross_entropy_with_logits(
        out.stability_logits, pos.float(), reduction="none",
        pos_weight=out.stability_logits.new_tensor(cfg.stability_pos_weight))
    l_stab = _masked_mean(bce, labelled)

    zero = out.offsets.sum() * 0.0
    if out.region_logits is not None:
        labels = targets["regions"].to(out.region_logits.device).long()
        valid = labels != NO_REGION
        logits = out.region_logits
        if bool(valid.any()):
            l_ce = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), labels.reshape(-1),
                                   ignore_index=NO_REGION)
        else:
            l_ce = logits.sum() * 0.0
        l_dice = dice_loss(logits.softmax(-1), labels, valid)
    else:
        l_ce = l_dice = zero

    total = (cfg.translation * l_trans + cfg.rotation * l_rot + cfg.width * l_width
             + cfg.stability * l_stab + cfg.region_ce * l_ce + cfg.region_dice * l_dice)
    losses = {"translation": l_trans, "rotation": l_rot, "width": l_width,
              "stability": l_stab, "region_ce": l_ce, "region_dice": l_dice}
    if out.contact_logits is not None:
        if all(k in targets for k in CONTACT_TARGET_KEYS):
            valid = pos & (at_queries(targets["grasp_touched_valid"].float()) > 0.5)
            touched = _gather_rows(targets["grasp_touched"], idx)
            l_contact = contact_loss(out.contact_logits, touched, valid)
        else:
            l_contact = out.contact_logits.sum() * 0.0
        if judged is not None:
            rows = targets["held_valid"] > 0.5
            if "held_contact_valid" in targets:  # colliding poses: no regions to learn
                rows = rows & (targets["held_contact_valid"] > 0.5)
            l_contact = l_contact + contact_loss(judged[0], targets["held_touched"], rows)
        losses["contact_ce"] = l_contact
        total = total + cfg.contact_ce * l_contact
    if judged is not None:
        l_held = held_loss(judged[1], targets["held_label"], targets["held_valid"] > 0.5)
        losses["held_bce"] = l_held
        total = total + cfg.held_bce * l_held
    losses["total"] = total
    return losses
