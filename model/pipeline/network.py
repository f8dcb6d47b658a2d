"""Stage 2, network: one forward pass of the ``IGSF`` network for a batch of prepared
clouds → a :class:`NetworkOutput` per cloud (docs/design.md §5)."""
from __future__ import annotations

import numpy as np
import torch

from .types import NetworkOutput, Prepared


@torch.no_grad()
def run_network(net, prepared: list[Prepared], *, device: torch.device,
                num_queries: int, with_contacts: bool = False) -> list[NetworkOutput]:
    """Grasp-field predictions (``num_queries`` per cloud) and per-point region
    probabilities of every cloud in ``prepared`` (at least one). ``with_contacts`` (for
    a network with the contact stream) keeps each cloud's encoding, so that the stream
    can score any grasp later (``NetworkOutput.contact_logits``)."""
    batch = torch.from_numpy(np.stack([p.points for p in prepared])).to(device)
    # every cloud is in FPS order (none padded): the encoder skips its own FPS
    ordered = all(p.fps_ordered for p in prepared)
    with_contacts = with_contacts and net.grasp_field.contact is not None
    held = with_contacts and net.grasp_field.contact.held is not None
    out = net(batch, fps_ordered=ordered, num_queries=num_queries, with_contacts=False)
    centres = out.grasp_centres.float().cpu().numpy()
    quats = out.quats.float().cpu().numpy()
    stab = torch.sigmoid(out.stability_logits).float().cpu().numpy()
    widths = out.widths.float().cpu().numpy() if out.widths is not None else None
    probs = (torch.softmax(out.region_logits, dim=-1).float().cpu().numpy()
             if out.region_logits is not None else None)
    return [NetworkOutput(centres=centres[j], quats=quats[j], stability=stab[j],
                          widths=None if widths is None else widths[j],
                          region_probs=None if probs is None else probs[j],
                          contact_logits=(_contact_scorer(net, batch, out, j)
                                          if with_contacts else None),
                          judge=_contact_scorer(net, batch, out, j, held=True) if held else None)
            for j in range(len(prepared))]


def _contact_scorer(net, batch: torch.Tensor, out, j: int, held: bool = False):
    """Cloud ``j``'s contact stream as a NumPy function of grasp poses (centred frame):
    their contact logits, or with ``held`` a pair (contact logits, held-level
    probability ``(K,)``) from one pass of the stream."""
    from ..geometry import matrix_to_quat
    from ..grasp_field import CONTACT_CLASSES
    from ..igsf import GraspPoses

    points, feats, f_global = batch[j:j + 1], out.point_feats[j:j + 1], out.f_global[j:j + 1]

    @torch.no_grad()
    def logits(poses: np.ndarray, widths: np.ndarray) -> np.ndarray:
        if len(poses) == 0:
            empty = np.zeros((0, 2, CONTACT_CLASSES), np.float32)
            return (empty, np.zeros(0)) if held else empty
        dt = points.dtype
        g = GraspPoses(
            torch.as_tensor(np.asarray(poses)[:, :3, 3], dtype=dt, device=points.device)[None],
            torch.as_tensor(matrix_to_quat(np.asarray(poses)[:, :3, :3]), dtype=dt,
                            device=points.device)[None],
            torch.as_tensor(np.asarray(widths), dtype=dt, device=points.device)[None])
        if held:
            c, h = net.grasp_field.contact.judge(f_global, points, feats, g.centres, g.quats,
                                                 g.widths)
            return (c[0].float().cpu().numpy(),
                    torch.sigmoid(h[0]).double().cpu().numpy())
        return net._contacts(f_global, points, feats, g)[0].float().cpu().numpy()

    return logits
