"""The implicit multi-stream grasp field (docs/design.md §5.2, paper eqs. 8-10).

A continuous function of a query point ``q`` conditioned on the cloud::

    z(q)  = [f_global, F_local(q), γ(q)]                         (eq. 8)
    t(q)  = q + Δ_t(z),   Δ_t = offset_scale · MLP_t(z)          (eq. 9, translation)
    r(q)  = q̃ / ‖q̃‖,     q̃ = MLP_r(z)                           (eq. 9, rotation)
    s(q)  = σ(MLP_s(z))                                          (eq. 10, stability)

``γ(q) = [q, sin(2π f q), cos(2π f q)]`` over the configured frequencies (cycles per
metre). The translation stream also predicts the jaw opening,
``w = MAX_OPENING · σ(·)``. ``multi_stream=False`` replaces the three streams by one
shared trunk with a single output layer (the paper's "w/o multi-stream" ablation).

The quaternion is only normalised here (wxyz, either sign): the canonical ``qw >= 0``
sign is applied downstream, so the output stays differentiable and the loss is
sign-invariant anyway.

The optional contact stream (:class:`ContactStream`, ``IGSFConfig.use_contact_head``)
predicts, for a grasp pose, which region each of its two fingers will touch: per finger
a distribution over the regions of ``REGIONS`` plus "none" (``CONTACT_CLASSES`` logits,
``NO_CONTACT`` last). It is a function of the grasp pose, not of the query point: each
finger's pad around its expected contact ``c_f = t ± (w/2)·x`` (finger 0 on ``+x``, as
the labels' ``touched_regions``) reads the cloud's point features there, so the same
stream scores the grasps the field predicts, grasps moved by the refinement, or any
other pose.
:func:`contact_target_probability` turns its logits into the probability that both
fingers land on a task's target regions.
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from .config import GraspFieldConfig
from .data.regions import REGION_INDEX, REGIONS
from .geometry import MAX_OPENING, PAD_LENGTH
from .ops import _rank_distance, _smallest_k, gather_points

__all__ = ["positional_encoding", "ConditionedMLP", "GraspField", "ContactStream",
           "CONTACT_CLASSES", "NO_CONTACT", "quat_axes", "finger_points",
           "contact_target_probability"]

#: Classes of the contact stream per finger: the regions of ``REGIONS``, then "none".
CONTACT_CLASSES = len(REGIONS) + 1
#: The contact stream's class for a finger that touches nothing (label ``NO_REGION``).
NO_CONTACT = len(REGIONS)
#: Distances from a finger's expected contact to the cloud are fed in these units (m),
#: clipped at ``_GAP_CLIP`` of them.
_GAP_SCALE = 0.01
_GAP_CLIP = 5.0


def positional_encoding(q: torch.Tensor, freqs: tuple[float, ...]) -> torch.Tensor:
    """``γ(q)``: ``(..., 3) -> (..., 3 + 6·len(freqs))``, ``[q, sin(2πfq), cos(2πfq)]``."""
    if not freqs:
        return q
    f = torch.tensor(freqs, dtype=q.dtype, device=q.device) * (2.0 * math.pi)
    ang = (q.unsqueeze(-1) * f).flatten(-2)  # (..., 3·F)
    return torch.cat([q, ang.sin(), ang.cos()], -1)


class ConditionedMLP(nn.Module):
    """MLP on ``[g, x]`` where ``g (B, G)`` is one vector per cloud and ``x (B, Q, D)``
    one per query.

    The first layer is split into ``W_g g + W_x x`` (identical to a Linear on the
    concatenation) so the global part is computed once per cloud, not once per query.
    Hidden layers are ``Linear -> LayerNorm -> ReLU``; the last layer is linear.

    Shapes: ``g (B, G)``, ``x (B, Q, D)`` -> ``(B, Q, out)``.
    """

    def __init__(self, global_dim: int, local_dim: int, hidden: int, num_layers: int,
                 out_dim: int):
        super().__init__()
        self.inp_local = nn.Linear(local_dim, hidden)
        self.inp_global = nn.Linear(global_dim, hidden, bias=False)
        self.inp_norm = nn.LayerNorm(hidden)
        layers: list[nn.Module] = []
        for _ in range(num_layers - 2):
            layers += [nn.Linear(hidden, hidden), nn.LayerNorm(hidden), nn.ReLU(inplace=True)]
        self.hidden = nn.Sequential(*layers)
        self.out = nn.Linear(hidden, out_dim)

    def forward(self, g: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        h = self.inp_local(x) + self.inp_global(g).unsqueeze(1)
        h = F.relu(self.inp_norm(h))
        return self.out(self.hidden(h))


class GraspField(nn.Module):
    """Grasp field head.

    Shapes
    ------
    f_global : (B, G)
    local : (B, Q, C_point), ``F_local(q)``
    queries : (B, Q, 3), the query points (centred cloud frame, metres)

    Returns a dict:
    ``offsets (B, Q, 3)`` metres, ``grasp_centres (B, Q, 3) = queries + offsets``,
    ``quats (B, Q, 4)`` unit wxyz (either sign), ``stability_logits (B, Q)``,
    ``widths (B, Q)`` metres in ``(0, MAX_OPENING)``.

    With ``contact=True`` it also holds the :class:`ContactStream` as ``contact``, which
    the network runs on grasp poses (:meth:`model.igsf.IGSF.forward`); ``None`` otherwise.
    """

    def __init__(self, cfg: GraspFieldConfig, global_dim: int, point_dim: int,
                 contact: bool = False, held: bool = False):
        super().__init__()
        self.cfg = cfg
        local_dim = point_dim + cfg.posenc_dim
        h, nl = cfg.hidden, cfg.num_layers
        if cfg.multi_stream:
            self.translation = ConditionedMLP(global_dim, local_dim, h, nl, 4)  # offset, width
            self.rotation = ConditionedMLP(global_dim, local_dim, h, nl, 4)
            self.stability = ConditionedMLP(global_dim, local_dim, h, nl, 1)
        else:
            self.trunk = ConditionedMLP(global_dim, local_dim, h, nl, 9)
        self._init_heads()
        # Built after the pose streams, so that they draw the same initial weights with
        # and without it. Its inputs (features at the fingers, the pose) differ from the
        # other streams', so it is a stream of its own in the single-stream variant too.
        self.contact = (ContactStream(cfg, global_dim, point_dim, held=held) if contact
                        else None)

    def _init_heads(self) -> None:
        # Start near "no offset, half-open jaws, identity-ish rotation, p = 0.5": small
        # output weights keep the first steps well-conditioned.
        outs = ([self.translation.out, self.rotation.out, self.stability.out]
                if self.cfg.multi_stream else [self.trunk.out])
        for lin in outs:
            nn.init.normal_(lin.weight, std=1e-2)
            nn.init.zeros_(lin.bias)
        if self.cfg.multi_stream:
            self.rotation.out.bias.data[0] = 1.0
        else:
            self.trunk.out.bias.data[4] = 1.0

    def forward(self, f_global: torch.Tensor, local: torch.Tensor,
                queries: torch.Tensor) -> dict[str, torch.Tensor]:
        z = torch.cat([local, positional_encoding(queries, self.cfg.posenc_freqs)], -1)
        if self.cfg.multi_stream:
            tw = self.translation(f_global, z)
            raw_q = self.rotation(f_global, z)
            s = self.stability(f_global, z)[..., 0]
        else:
            out = self.trunk(f_global, z)
            tw, raw_q, s = out[..., :4], out[..., 4:8], out[..., 8]
        offsets = tw[..., :3] * self.cfg.offset_scale
        return {
            "offsets": offsets,
            "grasp_centres": queries + offsets,
            "quats": F.normalize(raw_q, dim=-1, eps=1e-8),
            "stability_logits": s,
            "widths": torch.sigmoid(tw[..., 3]) * MAX_OPENING,
        }


# ------------------------------------------------------------------------ contact stream
def quat_axes(quats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The closing axis ``x`` and the approach axis ``z`` (columns 0 and 2 of the
    rotation) of wxyz quaternions ``(..., 4)`` (normalised here; either sign):
    ``(..., 3)`` each."""
    q = F.normalize(quats, dim=-1, eps=1e-8)
    w, x, y, z = q.unbind(-1)
    ax = torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], -1)
    az = torch.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], -1)
    return ax, az


def finger_points(centres: torch.Tensor, quats: torch.Tensor,
                  widths: torch.Tensor) -> torch.Tensor:
    """Each finger's expected contact, ``t ± (w/2)·x``: ``(..., 2, 3)``, finger 0 on the
    grasp's ``+x`` (the finger order of the labels' ``touched_regions``)."""
    ax, _ = quat_axes(quats)
    half = (0.5 * widths).unsqueeze(-1) * ax
    return torch.stack([centres + half, centres - half], -2)


class ContactStream(nn.Module):
    """Per-finger touched region of grasp poses.

    Each finger's pad is sampled at three sites along the approach axis ``z``: its
    expected contact ``c_f`` (:func:`finger_points`) and ``c_f ± (PAD_LENGTH/2)·z``, the
    pad's two ends. Finger ``f`` (the other finger ``o``) is described by::

        [P_f, P_o, F(t), γ(t), z, w/w_max, -s_f x],   P = [F(p), γ(p), gap(p)] per pad site p

    ``F(·)`` is the point feature interpolated from the 3 nearest cloud points, ``γ`` the
    positional encoding, ``gap`` the distance to the nearest cloud point (in cm, clipped
    at 5: a pad end far from every observed point hangs in the air, or over a side the
    camera did not see), ``t`` the grasp centre, ``-s_f x`` the finger's closing direction
    (``s_0 = +1``, ``s_1 = -1``) and ``w`` the jaw opening. The pad's ends matter because
    the labels' touched region is the one carrying most of the pad's contact force: a
    pad across a region boundary (a rim grasp reaching down onto the body, a pad across
    handle and body) touches the region that presses hardest, not the one at its middle.

    One :class:`ConditionedMLP` (conditioned on ``f_global``) maps the description to
    ``CONTACT_CLASSES`` logits, with the same weights for both fingers: the grasp turned
    by 180° about its approach axis (the same grasp for a parallel jaw) gets its two
    fingers' logits swapped, exactly.

    With ``held=True`` a second :class:`ConditionedMLP` reads the same per-finger
    descriptions and :meth:`judge` also returns, per grasp, the logit that it holds the
    object and lifts it level: the mean of the two fingers' outputs, so that it is exactly
    invariant to the 180° turn as well. Trained on labelled grasps at their exact poses,
    stable and failed (``losses.held_loss``), it judges any pose, the refined ones too,
    where the field's ``s(q)`` belongs to a query point.

    Shapes: ``f_global (B, G)``, ``points (B, N, 3)``, ``feats (B, N, C)``, ``centres
    (B, Q, 3)``, ``quats (B, Q, 4)``, ``widths (B, Q)`` -> ``(B, Q, 2, CONTACT_CLASSES)``
    (and :meth:`judge`: that and ``(B, Q)``).
    """

    #: pad sites per finger, in units of half the pad length along ``z``
    PAD_SITES = (-1.0, 0.0, 1.0)

    def __init__(self, cfg: GraspFieldConfig, global_dim: int, point_dim: int,
                 held: bool = False):
        super().__init__()
        self.cfg = cfg
        site = point_dim + cfg.posenc_dim
        pad = len(self.PAD_SITES) * (site + 1)
        in_dim = 2 * pad + site + 3 + 1 + 3
        self.mlp = ConditionedMLP(global_dim, in_dim, cfg.hidden, cfg.num_layers,
                                  CONTACT_CLASSES)
        nn.init.normal_(self.mlp.out.weight, std=1e-2)
        nn.init.zeros_(self.mlp.out.bias)
        self.held = (ConditionedMLP(global_dim, in_dim, cfg.hidden, cfg.num_layers, 1)
                     if held else None)
        if self.held is not None:
            nn.init.normal_(self.held.out.weight, std=1e-2)
            nn.init.zeros_(self.held.out.bias)

    def forward(self, f_global: torch.Tensor, points: torch.Tensor, feats: torch.Tensor,
                centres: torch.Tensor, quats: torch.Tensor,
                widths: torch.Tensor) -> torch.Tensor:
        b, q = centres.shape[:2]
        x = self._describe(points, feats, centres, quats, widths)
        return self.mlp(f_global, x).reshape(b, q, 2, CONTACT_CLASSES)

    def judge(self, f_global: torch.Tensor, points: torch.Tensor, feats: torch.Tensor,
              centres: torch.Tensor, quats: torch.Tensor,
              widths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Contact logits ``(B, Q, 2, CONTACT_CLASSES)`` and held-level logits ``(B, Q)``
        from one description of the pads. Raises ``ValueError`` without the held MLP."""
        if self.held is None:
            raise ValueError("this contact stream has no held judgement (use_held_head)")
        b, q = centres.shape[:2]
        x = self._describe(points, feats, centres, quats, widths)
        contact = self.mlp(f_global, x).reshape(b, q, 2, CONTACT_CLASSES)
        return contact, self.held(f_global, x).reshape(b, q, 2).mean(-1)

    def _describe(self, points, feats, centres, quats, widths) -> torch.Tensor:
        """Each finger's description (the class docstring): ``(B, 2 Q, D)``, finger-minor."""
        b, q = centres.shape[:2]
        k = len(self.PAD_SITES)
        ax, az = quat_axes(quats)
        fingers = finger_points(centres, quats, widths)  # (B, Q, 2, 3)
        along = az.new_tensor(self.PAD_SITES).view(1, 1, 1, k, 1) * (0.5 * PAD_LENGTH)
        pads = fingers.unsqueeze(3) + along * az[:, :, None, None, :]  # (B, Q, 2, k, 3)
        pads = pads.reshape(b, 2 * k * q, 3)
        sites = torch.cat([pads, centres], 1)  # (B, (2k + 1) Q, 3)
        local, nearest = _interpolate(sites, points, feats)
        enc = torch.cat([local, positional_encoding(sites, self.cfg.posenc_freqs)], -1)
        gap = nearest[:, :2 * k * q] / _GAP_SCALE
        gap = gap.clamp(max=_GAP_CLIP).reshape(b, q, 2, k, 1)
        own = torch.cat([enc[:, :2 * k * q].reshape(b, q, 2, k, -1), gap], -1)
        own = own.reshape(b, q, 2, -1)  # (B, Q, 2, k (D + 1))
        other = own.flip(2)
        sign = own.new_tensor([1.0, -1.0]).view(1, 1, 2, 1)
        inward = -sign * ax.unsqueeze(2)
        common = torch.cat([enc[:, 2 * k * q:], az, (widths / MAX_OPENING).unsqueeze(-1)], -1)
        x = torch.cat([own, other, common.unsqueeze(2).expand(b, q, 2, -1), inward], -1)
        return x.reshape(b, 2 * q, -1)


def _interpolate(sites: torch.Tensor, points: torch.Tensor, feats: torch.Tensor,
                 eps: float = 1e-8) -> tuple[torch.Tensor, torch.Tensor]:
    """``ops.three_nn_interpolate`` (inverse-distance weights over the 3 nearest cloud
    points) that also returns each site's distance to its nearest point, from the same
    neighbour search: ``sites (B, M, 3)`` -> ``(B, M, C)``, ``(B, M)`` (no gradient)."""
    k = min(3, points.shape[1])
    with torch.no_grad():
        q, kx = sites.detach(), points.detach()
        _, idx = _smallest_k(_rank_distance(q, kx), k, sorted=False)
        dist = torch.linalg.vector_norm(gather_points(kx, idx) - q.unsqueeze(2), dim=-1)
        w = 1.0 / (dist + eps)
        w = w / w.sum(-1, keepdim=True)
    nb = gather_points(feats, idx)  # (B, M, k, C)
    return (nb * w.unsqueeze(-1).to(nb.dtype)).sum(2), dist.amin(-1)


def _target_indices(target_regions) -> list[int]:
    out = []
    for r in target_regions:
        if isinstance(r, str):
            if r not in REGION_INDEX:
                raise ValueError(f"unknown region {r!r}; known regions: {', '.join(REGIONS)}")
            out.append(REGION_INDEX[r])
        else:
            i = int(r)
            if not 0 <= i < len(REGIONS):
                raise ValueError(f"region index {i} is not in [0, {len(REGIONS)})")
            out.append(i)
    return sorted(set(out))


def contact_target_probability(logits, target_regions):
    """``P_contact``: the probability that both fingers land on target regions.

    Parameters
    ----------
    logits : ``(..., 2, CONTACT_CLASSES)`` contact-stream logits (``IGSFOutput.
        contact_logits``, e.g. one cloud's ``(Q, 2, 6)``), a torch tensor or a NumPy array
    target_regions : the task's target regions on this object: names from ``REGIONS``
        (``Ontology.select_targets(task, present)``) or region indices

    Returns
    -------
    ``(...,)``, e.g. ``(Q,)``: ``Π_f Σ_{r ∈ targets} softmax(logits)[..., f, r]``, the
    product over the two fingers of each finger's probability of touching a target ("none"
    is never a target); zeros for an empty target set. Same type as ``logits`` (NumPy
    arrays in float64).
    """
    idx = _target_indices(target_regions)
    if isinstance(logits, torch.Tensor):
        if logits.shape[-2:] != (2, CONTACT_CLASSES):
            raise ValueError(f"logits must have shape (..., 2, {CONTACT_CLASSES}), got "
                             f"{tuple(logits.shape)}")
        p = logits.float().softmax(-1)[..., idx].sum(-1)
        return p.prod(-1)
    a = np.asarray(logits, dtype=np.float64)
    if a.shape[-2:] != (2, CONTACT_CLASSES):
        raise ValueError(f"logits must have shape (..., 2, {CONTACT_CLASSES}), got {a.shape}")
    a = a - a.max(-1, keepdims=True)
    e = np.exp(a)
    p = (e[..., idx].sum(-1) / e.sum(-1))
    return p.prod(-1)
