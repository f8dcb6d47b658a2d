"""PointNet++ encoder (docs/design.md §5.1): set abstraction down to ``f_global``, feature
propagation back up to every input point (``F_point``).

All tensors are channels-last: points ``(B, N, 3)``, features ``(B, N, C)``. The
shared MLPs are ``Linear`` layers on the flattened rows (a 1x1 convolution by another
name) with the configured normalisation and ReLU.

Farthest point sampling runs once per forward pass: FPS is prefix-consistent (see
:func:`model.ops.farthest_point_sample`), so the centroids of layer ``l`` are the first
``sa_centroids[l]`` points of layer ``l - 1``'s, exactly what FPS on that layer's points
would choose. A caller whose cloud is already FPS-ordered from its first point (the
planner downsamples by FPS) passes ``fps_ordered=True`` and skips FPS altogether.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from .config import EncoderConfig
from .ops import ball_query, farthest_point_sample, gather_points, three_nn_interpolate

__all__ = ["LinearNormAct", "SharedMLP", "SetAbstraction", "FeaturePropagation", "PointNet2Encoder",
           "EncoderOutput"]


def _norm(kind: str, channels: int) -> nn.Module:
    if kind == "batch":
        return nn.BatchNorm1d(channels)
    if kind == "group":
        groups = next(g for g in (8, 4, 2, 1) if channels % g == 0)
        return nn.GroupNorm(groups, channels)
    return nn.Identity()


class LinearNormAct(nn.Module):
    """``Linear -> norm -> ReLU`` on rows ``(..., C_in) -> (..., C_out)``.

    In eval mode a batch norm is folded into the linear layer (one matmul, identical
    result up to rounding). :meth:`weights` exposes the effective ``(W, b)`` so callers
    can split the matmul over parts of the input (see :class:`SetAbstraction`).
    """

    def __init__(self, in_ch: int, out_ch: int, norm: str = "batch"):
        super().__init__()
        self.linear = nn.Linear(in_ch, out_ch, bias=norm == "none")
        self.norm = _norm(norm, out_ch)
        self.out_ch = out_ch

    def _folded(self) -> bool:
        return not self.training and isinstance(self.norm, nn.BatchNorm1d)

    def weights(self) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Effective weight (C_out, C_in) and bias of the part before :meth:`post`."""
        w, b = self.linear.weight, self.linear.bias
        if self._folded():
            bn = self.norm
            scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
            return w * scale[:, None], bn.bias - bn.running_mean * scale
        return w, b

    def post(self, pre: torch.Tensor) -> torch.Tensor:
        """Norm (unless folded) and ReLU of a pre-activation ``(..., C_out)``."""
        if not self._folded() and not isinstance(self.norm, nn.Identity):
            shape = pre.shape
            pre = self.norm(pre.reshape(-1, shape[-1])).view(shape)
        return pre.relu_()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        w, b = self.weights()
        return self.post(F.linear(x, w, b))


class SharedMLP(nn.Module):
    """Per-row MLP of :class:`LinearNormAct` layers, ``(..., in_ch) -> (..., widths[-1])``.

    With batch norm the statistics run over every row of the batch (every point and
    neighbour), as a 1x1 conv + BN would.
    """

    def __init__(self, in_ch: int, widths: tuple[int, ...], norm: str = "batch"):
        super().__init__()
        layers = []
        c = in_ch
        for w in widths:
            layers.append(LinearNormAct(c, w, norm))
            c = w
        self.layers = nn.ModuleList(layers)
        self.out_ch = c

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers:
            x = layer(x)
        return x


class SetAbstraction(nn.Module):
    """One PointNet++ set-abstraction layer (single scale grouping).

    For each centroid: ball query of ``nsample`` neighbours within ``radius``, their
    coordinates relative to the centroid (divided by ``radius`` so they are O(1) at every
    scale) concatenated with their features, the shared MLP, max over the neighbours.

    The first layer is linear in ``[rel_xyz, f_j]``, so ``W [rel, f_j] = W_r rel + (W_f f)_j``:
    the feature part is computed once per source point and then gathered, instead of once
    per (centroid, neighbour) pair. Same function, ``nsample``-fold fewer FLOPs there.

    Shapes: ``xyz (B, n, 3)``, ``feats (B, n, C) | None``, ``centroids (B, m, 3)``
    -> ``(B, m, mlp[-1])``.
    """

    def __init__(self, in_ch: int, mlp: tuple[int, ...], radius: float, nsample: int,
                 norm: str = "batch", mode: str = "index"):
        super().__init__()
        self.radius = float(radius)
        self.nsample = int(nsample)
        self.mode = mode
        self.in_ch = in_ch
        self.first = LinearNormAct(3 + in_ch, mlp[0], norm)  # acts on [rel_xyz, f_j]
        self.rest = SharedMLP(mlp[0], tuple(mlp[1:]), norm)
        self.out_ch = mlp[-1]

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor | None,
                centroids: torch.Tensor) -> torch.Tensor:
        idx = ball_query(xyz, centroids, self.radius, self.nsample, self.mode)  # (B, m, k)
        rel = (gather_points(xyz, idx) - centroids.unsqueeze(2)) * (1.0 / self.radius)
        w, b = self.first.weights()
        pre = F.linear(rel, w[:, :3], b)
        if feats is not None:
            pre = pre + gather_points(F.linear(feats, w[:, 3:]), idx)
        h = self.rest(self.first.post(pre))
        if torch.is_grad_enabled() and h.requires_grad:
            # max(dim) backpropagates through its indices: cheaper than amax's tie mask
            return h.max(dim=2).values
        return h.amax(dim=2)  # ~20x faster than max(dim) when no indices are needed


class FeaturePropagation(nn.Module):
    """One PointNet++ feature-propagation layer: inverse-distance interpolation from the
    3 nearest coarse points, concatenation with the fine level's skip features, shared MLP.

    Interpolation is linear with weights summing to one, so the first layer's coarse part
    is applied on the coarse points before interpolating (fewer rows, same function).

    Shapes: ``fine_xyz (B, n, 3)``, ``fine_feats (B, n, C_skip)``, ``coarse_xyz (B, m, 3)``,
    ``coarse_feats (B, m, C)`` -> ``(B, n, mlp[-1])``.
    """

    def __init__(self, coarse_ch: int, skip_ch: int, mlp: tuple[int, ...], norm: str = "batch"):
        super().__init__()
        self.coarse_ch = coarse_ch
        self.first = LinearNormAct(coarse_ch + skip_ch, mlp[0], norm)  # [interp(f), skip]
        self.rest = SharedMLP(mlp[0], tuple(mlp[1:]), norm)
        self.out_ch = mlp[-1]

    def forward(self, fine_xyz, fine_feats, coarse_xyz, coarse_feats) -> torch.Tensor:
        w, b = self.first.weights()
        c = self.coarse_ch
        up = three_nn_interpolate(fine_xyz, coarse_xyz, F.linear(coarse_feats, w[:, :c]))
        pre = up + F.linear(fine_feats, w[:, c:], b)
        return self.rest(self.first.post(pre))


@dataclass
class EncoderOutput:
    """What the encoder hands on.

    Attributes
    ----------
    f_global : (B, C_global), max over the last SA layer's centroid features
    point_feats : (B, N, C_point), ``F_point`` for every input point
    fps_idx : (B, sa_centroids[0]) long, FPS order of the input points (first-layer
        centroids; every deeper layer's centroids are a prefix of it)
    """

    f_global: torch.Tensor
    point_feats: torch.Tensor
    fps_idx: torch.Tensor


class PointNet2Encoder(nn.Module):
    """PointNet++ encoder.

    Shapes: ``xyz (B, N, 3)`` (centred, metres) -> :class:`EncoderOutput` with
    ``f_global (B, cfg.global_dim)`` and ``point_feats (B, N, cfg.point_dim)``.
    Needs ``N >= cfg.sa_centroids[0]``.
    """

    def __init__(self, cfg: EncoderConfig):
        super().__init__()
        self.cfg = cfg
        self.sa = nn.ModuleList()
        chans = [0]  # feature channels per level; level 0 = input points, none
        for r, ns, mlp in zip(cfg.sa_radii, cfg.sa_nsample, cfg.sa_mlps, strict=True):
            layer = SetAbstraction(chans[-1], mlp, r, ns, cfg.norm, cfg.ball_query)
            self.sa.append(layer)
            chans.append(layer.out_ch)
        # FP layer i goes from level L-i to level L-i-1; the input level's skip is xyz.
        self.fp = nn.ModuleList()
        up = chans[-1]
        n_levels = cfg.num_layers
        for i, mlp in enumerate(cfg.fp_mlps):
            fine = n_levels - 1 - i
            skip = chans[fine] if fine > 0 else 3
            layer = FeaturePropagation(up, skip, mlp, cfg.norm)
            self.fp.append(layer)
            up = layer.out_ch

    def forward(self, xyz: torch.Tensor, fps_ordered: bool = False) -> EncoderOutput:
        b, n, _ = xyz.shape
        m0 = self.cfg.sa_centroids[0]
        if n < m0:
            raise ValueError(f"the encoder needs at least {m0} points, got {n}")
        if fps_ordered:
            fps_idx = torch.arange(m0, device=xyz.device).expand(b, m0)
        else:
            fps_idx = farthest_point_sample(xyz, m0)
        level_xyz = [xyz]
        level_feats: list[torch.Tensor | None] = [None]
        first = gather_points(xyz, fps_idx)
        for i, (layer, m_l) in enumerate(zip(self.sa, self.cfg.sa_centroids, strict=True)):
            cents = first[:, :m_l] if i == 0 else level_xyz[-1][:, :m_l]
            level_feats.append(layer(level_xyz[-1], level_feats[-1], cents))
            level_xyz.append(cents)
        f_global = level_feats[-1].amax(dim=1)
        up = level_feats[-1]
        n_levels = self.cfg.num_layers
        for i, layer in enumerate(self.fp):
            fine = n_levels - 1 - i
            skip = level_feats[fine] if fine > 0 else xyz
            up = layer(level_xyz[fine], skip, level_xyz[fine + 1], up)
        return EncoderOutput(f_global=f_global, point_feats=up, fps_idx=fps_idx)
