"""The implicit multi-stream grasp field (DESIGN §5.2, paper eqs. 8-10).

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
"""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from .config import GraspFieldConfig
from .geometry import MAX_OPENING

__all__ = ["positional_encoding", "ConditionedMLP", "GraspField"]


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
    """

    def __init__(self, cfg: GraspFieldConfig, global_dim: int, point_dim: int):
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
