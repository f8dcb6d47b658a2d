"""Stage 2, network: one forward pass of the ``IGSF`` network for a batch of prepared
clouds → a :class:`NetworkOutput` per cloud (docs/design.md §5)."""
from __future__ import annotations

import numpy as np
import torch

from .types import NetworkOutput, Prepared


@torch.no_grad()
def run_network(net, prepared: list[Prepared], *, device: torch.device,
                num_queries: int) -> list[NetworkOutput]:
    """Grasp-field predictions (``num_queries`` per cloud) and per-point region
    probabilities of every cloud in ``prepared`` (at least one)."""
    batch = torch.from_numpy(np.stack([p.points for p in prepared])).to(device)
    # every cloud is in FPS order (none padded): the encoder skips its own FPS
    ordered = all(p.fps_ordered for p in prepared)
    out = net(batch, fps_ordered=ordered, num_queries=num_queries)
    centres = out.grasp_centres.float().cpu().numpy()
    quats = out.quats.float().cpu().numpy()
    stab = torch.sigmoid(out.stability_logits).float().cpu().numpy()
    widths = out.widths.float().cpu().numpy() if out.widths is not None else None
    probs = (torch.softmax(out.region_logits, dim=-1).float().cpu().numpy()
             if out.region_logits is not None else None)
    return [NetworkOutput(centres=centres[j], quats=quats[j], stability=stab[j],
                          widths=None if widths is None else widths[j],
                          region_probs=None if probs is None else probs[j])
            for j in range(len(prepared))]
