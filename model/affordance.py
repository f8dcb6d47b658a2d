"""The attention-DGCNN affordance module (docs/design.md §5.3, paper eqs. 11-13).

::

    h_i^(l+1) = max_{j ∈ N_k(i)} MLP([h_i, h_j - h_i])          (eq. 11, EdgeConv)
    H'        = LayerNorm(H + MHSA(H))                           (eq. 12)
    P(r | p_i) = softmax_r(W H'_i)                               (eq. 13)

``h^(0) = [xyz, F_point]`` fuses the geometry with the encoder's point features. The
first EdgeConv runs on the k-NN graph of the coordinates, later ones on k-NN graphs
rebuilt in the current feature space (DGCNN's dynamic graph).

Each EdgeConv's MLP is one linear layer ``θ·[h_i, h_j - h_i]``, as in DGCNN, followed by
normalisation and LeakyReLU. A linear map of ``[h_i, h_j - h_i]`` is
``(θ_a - θ_b) h_i + θ_b h_j``, so the layer is computed as
``act(norm((θ_a - θ_b) h_i + max_j θ_b h_j))``: two per-point matmuls and a gathered max
instead of a matmul over all ``N·k`` edges. Without the normalisation this is exactly
``max_j act(θ·[h_i, h_j - h_i])`` (the max commutes with a monotone activation); DGCNN
normalises every edge before the max, here the normalisation acts per point after it.

With ``attention_keys = m > 0`` (the compact preset) every point attends to the first
``m`` points in FPS order instead of to all ``N`` (cost ``N·m`` instead of ``N²``);
``0`` is plain self-attention over all points.
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from .config import AffordanceConfig
from .ops import gather_points, knn, neighbour_max

__all__ = ["EdgeConv", "AffordanceModule"]


class EdgeConv(nn.Module):
    """One EdgeConv layer (eq. 11).

    Shapes: ``h (B, N, C_in)``, ``nbrs (B, N, k)`` long -> ``(B, N, C_out)``.
    """

    def __init__(self, in_ch: int, out_ch: int):
        super().__init__()
        self.theta = nn.Linear(2 * in_ch, out_ch)  # acts on [h_i, h_j - h_i]
        self.norm = nn.BatchNorm1d(out_ch)
        self.in_ch = in_ch
        self.out_ch = out_ch

    def forward(self, h: torch.Tensor, nbrs: torch.Tensor) -> torch.Tensor:
        w_a, w_b = self.theta.weight[:, : self.in_ch], self.theta.weight[:, self.in_ch :]
        centre = F.linear(h, w_a - w_b, self.theta.bias)  # (B, N, C_out)
        nb = F.linear(h, w_b)  # (B, N, C_out)
        e = centre + neighbour_max(nb, nbrs)
        b, n, c = e.shape
        return F.leaky_relu(self.norm(e.reshape(b * n, c)).view(b, n, c), 0.2)


class AffordanceModule(nn.Module):
    """EdgeConv stack -> fusion -> multi-head self-attention -> per-point region logits.

    Shapes
    ------
    xyz : (B, N, 3) centred cloud, metres
    point_feats : (B, N, C_point), ``F_point`` from the encoder
    fps_idx : (B, >= attention_keys) long, the cloud's FPS order; needed only when
        ``cfg.attention_keys > 0``

    Returns ``(B, N, R)`` region logits (``R = len(REGIONS)``); softmax over the last
    axis gives ``P(region | point)``.
    """

    def __init__(self, cfg: AffordanceConfig, point_dim: int):
        super().__init__()
        self.cfg = cfg
        self.edges = nn.ModuleList()
        c = 3 + point_dim
        for w in cfg.edge_widths:
            self.edges.append(EdgeConv(c, w))
            c = w
        fused_in = sum(cfg.edge_widths) + point_dim
        d = cfg.embed_dim
        self.fuse = nn.Sequential(nn.Linear(fused_in, d), nn.LayerNorm(d), nn.ReLU(inplace=True))
        if cfg.attention:
            self.attn = nn.MultiheadAttention(d, cfg.num_heads, batch_first=True)
            self.attn_norm = nn.LayerNorm(d)
        else:
            self.attn = None
        self.head = nn.Sequential(
            nn.Linear(d, cfg.head_hidden), nn.ReLU(inplace=True),
            nn.Linear(cfg.head_hidden, cfg.num_regions),
        )

    def forward(self, xyz: torch.Tensor, point_feats: torch.Tensor,
                fps_idx: torch.Tensor | None = None) -> torch.Tensor:
        n = xyz.shape[1]
        k = min(self.cfg.k, n)
        h = torch.cat([xyz, point_feats], -1)
        # the max over neighbours ignores their order: skip sorting them
        nbrs = knn(xyz, k, sorted=False)  # geometric graph for the first layer
        outs = []
        for i, layer in enumerate(self.edges):
            if i > 0:
                nbrs = knn(h, k, sorted=False)  # dynamic graph in feature space
            h = layer(h, nbrs)
            outs.append(h)
        x = self.fuse(torch.cat(outs + [point_feats], -1))
        if self.attn is not None:
            keys = None
            m = self.cfg.attention_keys
            if 0 < m < n:
                if fps_idx is None or fps_idx.shape[1] < m:
                    raise ValueError(f"attention_keys={m} needs the cloud's FPS order "
                                     f"(fps_idx with at least {m} entries)")
                keys = gather_points(x, fps_idx[:, :m])
            x = self.attn_norm(x + self._self_attention(x, keys))
        return self.head(x)

    def _self_attention(self, x: torch.Tensor, keys: torch.Tensor | None = None) -> torch.Tensor:
        """``nn.MultiheadAttention(x, x, x)`` computed with its own parameters through
        ``scaled_dot_product_attention`` (the memory-efficient kernel, also on CPU),
        which beats the module's inference fast path by ~1.5x on 1-2k points.
        ``keys`` (B, M, D), a subset of the rows of ``x``, restricts what is attended to.

        Shapes: ``(B, N, D) -> (B, N, D)``."""
        attn = self.attn
        b, n, d = x.shape
        h = attn.num_heads
        if keys is None:
            qkv = F.linear(x, attn.in_proj_weight, attn.in_proj_bias)
            q, k, v = qkv.view(b, n, 3, h, d // h).permute(2, 0, 3, 1, 4).unbind(0)
        else:
            w, bias = attn.in_proj_weight, attn.in_proj_bias
            q = F.linear(x, w[:d], bias[:d]).view(b, n, h, d // h).transpose(1, 2)
            kv = F.linear(keys, w[d:], bias[d:]).view(b, keys.shape[1], 2, h, d // h)
            k, v = kv.permute(2, 0, 3, 1, 4).unbind(0)
        o = F.scaled_dot_product_attention(q, k, v)  # (B, h, N, d/h)
        return attn.out_proj(o.transpose(1, 2).reshape(b, n, d))
