"""The IGSF network: PointNet++ encoder + implicit grasp field + affordance module
(docs/design.md §5.1-5.3), built from an :class:`~model.config.IGSFConfig`.

Weights are stored as safetensors with the config JSON in the file's metadata, so
``IGSF.load_weights(path)`` rebuilds exactly the network that was saved (no pickle).
"""
from __future__ import annotations

import functools
import json
from dataclasses import dataclass, fields
from pathlib import Path

import torch
from torch import nn

from .affordance import AffordanceModule
from .config import IGSFConfig, get_config
from .encoder import PointNet2Encoder
from .grasp_field import GraspField, contact_target_probability
from .ops import farthest_point_sample, gather_points, three_nn_interpolate

__all__ = ["IGSF", "IGSFOutput", "GraspPoses", "read_weights_config", "WEIGHTS_FORMAT",
           "contact_target_probability"]

WEIGHTS_FORMAT = "igsf-weights-v1"


class _class_or_instance:
    """Method descriptor: the function gets the class when called on the class, the
    instance when called on an instance (so ``net.load_weights`` cannot silently return a
    second network)."""

    def __init__(self, fn):
        self.fn = fn
        self.__doc__ = fn.__doc__

    def __get__(self, obj, cls):
        owner = cls if obj is None else obj
        return functools.partial(self.fn, owner)


@dataclass
class IGSFOutput:
    """One forward pass. ``B`` clouds, ``N`` points, ``Q`` queries, ``R`` regions; all
    positions in the centred cloud frame the network was given, metres.

    Attributes
    ----------
    query_points : (B, Q, 3) the query points ``q``
    query_idx : (B, Q) long indices of the queries into the input points, or ``None``
        when arbitrary query points were given
    offsets : (B, Q, 3) predicted ``grasp centre - q``
    grasp_centres : (B, Q, 3) ``t``, the grasp centres (``q + offsets``)
    quats : (B, Q, 4) unit quaternions, wxyz, either sign (not canonicalised)
    stability_logits : (B, Q) logit of ``S(G)``
    widths : (B, Q) predicted jaw opening, metres, in ``(0, 0.08)``
    region_logits : (B, N, R) per-point region logits, ``None`` for task-agnostic models
    f_global : (B, C_global) global shape feature
    contact_logits : (B, Q, 2, R + 1) with the contact stream (``use_contact_head``): per
        grasp and finger (finger 0 on the grasp's ``+x``), logits over the regions and
        "none" (last) of the region that finger will touch; ``None`` without the stream.
        They are the predicted grasps' unless :meth:`IGSF.forward` was given
        ``contact_poses``. :func:`~model.grasp_field.contact_target_probability` turns
        them into ``P_contact``.
    point_feats : (B, N, C_point) the encoder's per-point features, kept with the contact
        stream only, so that :meth:`IGSF.score_contacts` can score other poses of the
        same clouds without encoding them again; ``None`` otherwise
    """

    query_points: torch.Tensor
    query_idx: torch.Tensor | None
    offsets: torch.Tensor
    grasp_centres: torch.Tensor
    quats: torch.Tensor
    stability_logits: torch.Tensor
    widths: torch.Tensor
    region_logits: torch.Tensor | None
    f_global: torch.Tensor
    contact_logits: torch.Tensor | None = None
    point_feats: torch.Tensor | None = None

    @property
    def stability(self) -> torch.Tensor:
        """(B, Q) ``S(G)`` in [0, 1]."""
        return torch.sigmoid(self.stability_logits)

    @property
    def region_probs(self) -> torch.Tensor | None:
        """(B, N, R) ``P(region | point)`` (softmax of the logits), or ``None``."""
        return None if self.region_logits is None else self.region_logits.softmax(-1)

    @property
    def contact_probs(self) -> torch.Tensor | None:
        """(B, Q, 2, R + 1) per-finger touched-region probabilities, or ``None``."""
        return None if self.contact_logits is None else self.contact_logits.softmax(-1)

    def to_dict(self) -> dict[str, torch.Tensor | None]:
        """The fields by name; without the contact stream, exactly the fields of a network
        built before it existed (its two fields are left out)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        for name in ("contact_logits", "point_feats"):
            if d[name] is None:
                del d[name]
        return d


@dataclass
class GraspPoses:
    """Grasp poses in a network's input frame (the centred cloud), one per query.

    centres : (B, Q, 3) grasp centres, metres
    quats : (B, Q, 4) wxyz (either sign; normalised where used)
    widths : (B, Q) jaw openings at contact, metres
    mask : (B, Q) bool, where these poses stand in for the predicted ones
        (:meth:`IGSF.forward`'s ``contact_poses``); ``None`` = everywhere
    """

    centres: torch.Tensor
    quats: torch.Tensor
    widths: torch.Tensor
    mask: torch.Tensor | None = None


class IGSF(nn.Module):
    """Implicit Geometric-Semantic Fusion network.

    ``IGSF(get_config("compact"))``; see :meth:`forward` for shapes.
    """

    def __init__(self, cfg: IGSFConfig | str = "compact"):
        super().__init__()
        if isinstance(cfg, str):
            cfg = get_config(cfg)
        self.cfg = cfg
        enc = cfg.encoder
        self.encoder = PointNet2Encoder(enc)
        self.grasp_field = GraspField(cfg.grasp_field, enc.global_dim, enc.point_dim,
                                      contact=cfg.use_contact_head,
                                      held=cfg.use_held_head)
        self.affordance = (AffordanceModule(cfg.affordance, enc.point_dim)
                           if cfg.use_affordance else None)

    # ---- forward ---------------------------------------------------------------------
    def forward(
        self,
        points: torch.Tensor,
        queries: torch.Tensor | None = None,
        query_idx: torch.Tensor | None = None,
        num_queries: int | None = None,
        fps_ordered: bool = False,
        contact_poses: GraspPoses | None = None,
        with_contacts: bool = True,
    ) -> IGSFOutput:
        """Run the network.

        Parameters
        ----------
        points : (B, N, 3) float32, the cloud centred on its centroid, metres;
            ``N >= cfg.encoder.sa_centroids[0]`` (training and the shipped weights use
            ``cfg.encoder.num_points``)
        queries : (B, Q, 3) arbitrary query points (any 3D positions; their local
            feature is interpolated from the 3 nearest cloud points). Exclusive with
            ``query_idx``.
        query_idx : (B, Q) long, query at these input points (e.g. to pick training
            queries); local features are then gathered exactly.
        num_queries : default-query count (FPS subset of the cloud);
            ``cfg.grasp_field.num_queries`` when omitted
        fps_ordered : the cloud is already in FPS order from its first point (as the
            planner's FPS downsampling leaves it); FPS is then skipped, with the same
            result
        contact_poses : with the contact stream, the grasps (one per query) whose
            contacts to predict where ``contact_poses.mask`` is set, instead of the
            predicted grasps (training feeds the labelled grasps); ignored without the
            stream. The predicted poses enter the stream detached: the contact loss
            shapes the encoder and the stream, never the pose streams.
        with_contacts : False skips the contact stream in this pass (``contact_logits``
            is ``None``, ``point_feats`` still kept), e.g. to score only the candidates a
            caller keeps, afterwards, with :meth:`score_contacts`

        Returns
        -------
        :class:`IGSFOutput`
        """
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must have shape (B, N, 3), got {tuple(points.shape)}")
        if queries is not None and query_idx is not None:
            raise ValueError("pass either queries or query_idx, not both")
        b, n, _ = points.shape
        enc = self.encoder(points, fps_ordered=fps_ordered)
        feats = enc.point_feats
        if queries is not None:
            if queries.dim() != 3 or queries.shape[0] != b or queries.shape[-1] != 3:
                raise ValueError(f"queries must have shape ({b}, Q, 3), got "
                                 f"{tuple(queries.shape)}")
            queries = queries.to(points.dtype)
            local = three_nn_interpolate(queries, points, feats)
        else:
            if query_idx is None:
                q = num_queries or self.cfg.grasp_field.num_queries
                if not 1 <= q <= n:
                    raise ValueError(f"num_queries must be in [1, N={n}], got {q}")
                if q <= enc.fps_idx.shape[1]:  # FPS is prefix-consistent: reuse it
                    query_idx = enc.fps_idx[:, :q]
                elif fps_ordered:
                    query_idx = torch.arange(q, device=points.device).expand(b, q)
                else:
                    query_idx = farthest_point_sample(points, q)
            elif query_idx.dim() != 2 or query_idx.shape[0] != b:
                raise ValueError(f"query_idx must have shape ({b}, Q), got "
                                 f"{tuple(query_idx.shape)}")
            query_idx = query_idx.long()
            queries = gather_points(points, query_idx)
            local = gather_points(feats, query_idx)
        g = self.grasp_field(enc.f_global, local, queries)
        region_logits = None
        if self.affordance is not None:
            aff_in = feats if self.cfg.multitask else feats.detach()
            region_logits = self.affordance(points, aff_in, enc.fps_idx)
        contact = {}
        if self.grasp_field.contact is not None:
            poses = GraspPoses(g["grasp_centres"].detach(), g["quats"].detach(),
                               g["widths"].detach())
            if contact_poses is not None:
                poses = _blend(poses, contact_poses)
            contact = {"contact_logits": (self._contacts(enc.f_global, points, feats, poses)
                                          if with_contacts else None),
                       "point_feats": feats}
        return IGSFOutput(
            query_points=queries,
            query_idx=query_idx,
            offsets=g["offsets"],
            grasp_centres=g["grasp_centres"],
            quats=g["quats"],
            stability_logits=g["stability_logits"],
            widths=g["widths"],
            region_logits=region_logits,
            f_global=enc.f_global,
            **contact,
        )

    # ---- contact stream --------------------------------------------------------------
    def _contacts(self, f_global, points, feats, poses: GraspPoses) -> torch.Tensor:
        return self.grasp_field.contact(f_global, points, feats,
                                        poses.centres.to(points.dtype),
                                        poses.quats.to(points.dtype),
                                        poses.widths.to(points.dtype))

    def score_contacts(self, points: torch.Tensor, poses: GraspPoses,
                       output: IGSFOutput | None = None,
                       fps_ordered: bool = False) -> torch.Tensor:
        """Contact-stream logits ``(B, K, 2, R + 1)`` of any ``K`` grasps per cloud
        (``poses``, the network's input frame; its ``mask`` is ignored), e.g. grasps the
        refinement moved. ``output``, the forward pass of the same ``points``, saves
        encoding them again (its ``point_feats`` and ``f_global``). Raises
        ``ValueError`` for a network without the stream."""
        if self.grasp_field.contact is None:
            raise ValueError(f"config {self.cfg.variant!r} has no contact stream "
                             "(use_contact_head is off)")
        feats, f_global = self._encoding(points, output, fps_ordered)
        return self._contacts(f_global, points, feats, poses)

    def _encoding(self, points: torch.Tensor, output: IGSFOutput | None,
                  fps_ordered: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """``(point_feats, f_global)`` of ``points``: ``output``'s when it kept them (the
        forward pass of the same cloud), else a fresh encoding."""
        if output is not None and output.point_feats is not None:
            return output.point_feats, output.f_global
        enc = self.encoder(points, fps_ordered=fps_ordered)
        return enc.point_feats, enc.f_global

    def judge_grasps(self, points: torch.Tensor, poses: GraspPoses,
                     output: IGSFOutput | None = None,
                     fps_ordered: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """The contact stream's contact logits ``(B, K, 2, R + 1)`` and held-level logits
        ``(B, K)`` (the grasp holds the object and lifts it level, the shared success
        rule) of any ``K`` grasps per cloud, as :meth:`score_contacts`. Raises
        ``ValueError`` for a network without the held judgement (``use_held_head``)."""
        if self.grasp_field.contact is None or self.grasp_field.contact.held is None:
            raise ValueError(f"config {self.cfg.variant!r} has no held judgement "
                             "(use_held_head is off)")
        feats, f_global = self._encoding(points, output, fps_ordered)
        return self.grasp_field.contact.judge(f_global, points, feats,
                                              poses.centres.to(points.dtype),
                                              poses.quats.to(points.dtype),
                                              poses.widths.to(points.dtype))

    # ---- bookkeeping -----------------------------------------------------------------
    @property
    def config(self) -> IGSFConfig:
        """The :class:`IGSFConfig` this network was built from (same as ``cfg``)."""
        return self.cfg

    def num_parameters(self, trainable_only: bool = False) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad or not trainable_only)

    def parameter_counts(self) -> dict[str, int]:
        """Parameters per top-level module, plus ``total``."""
        out = {name: sum(p.numel() for p in m.parameters())
               for name, m in self.named_children() if m is not None}
        out["total"] = self.num_parameters()
        return out

    # ---- weights ---------------------------------------------------------------------
    def save_weights(self, path: str | Path, metadata: dict[str, str] | None = None) -> None:
        """Write the state dict as safetensors; the config JSON goes in the metadata
        (``igsf_config``), with any extra string ``metadata``."""
        from safetensors.torch import save_file

        meta = {"format": WEIGHTS_FORMAT, "igsf_config": self.cfg.to_json()}
        for k, v in (metadata or {}).items():
            if k in meta:
                raise ValueError(f"metadata key {k!r} is reserved")
            meta[k] = str(v)
        state = {k: v.detach().contiguous().cpu() for k, v in self.state_dict().items()}
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        save_file(state, str(path), metadata=meta)

    @classmethod
    def from_weights(cls, path: str | Path, map_location: str | torch.device = "cpu") -> "IGSF":
        """A new network built from the config stored in ``path``, with its weights,
        on ``map_location``, in eval mode."""
        from safetensors.torch import load_file

        model = cls(read_weights_config(path))
        model.load_state_dict(load_file(str(path), device="cpu"), strict=True)
        return model.to(map_location).eval()

    def _load_weights_into(self, path: str | Path) -> "IGSF":
        from safetensors.torch import load_file

        cfg = read_weights_config(path)
        if cfg.to_dict() != self.cfg.to_dict():
            raise ValueError(f"{path}: stored config (variant {cfg.variant!r}) differs from "
                             f"this network's (variant {self.cfg.variant!r}); build the "
                             "network from the file with IGSF.load_weights(path)")
        device = next(self.parameters()).device
        self.load_state_dict(load_file(str(path), device=str(device)), strict=True)
        return self

    @_class_or_instance
    def load_weights(owner, path: str | Path, map_location: str | torch.device = "cpu"):
        """Load a weights file written by :meth:`save_weights`.

        - ``IGSF.load_weights(path, map_location="cpu")`` (on the class) builds the
          network from the config stored in the file, in eval mode (same as
          :meth:`from_weights`);
        - ``net.load_weights(path)`` (on an instance) loads in place, e.g. to resume,
          and raises ``ValueError`` if the stored config differs; returns ``net``.
        """
        if isinstance(owner, type):
            return owner.from_weights(path, map_location=map_location)
        return owner._load_weights_into(path)


def _blend(predicted: GraspPoses, given: GraspPoses) -> GraspPoses:
    """``given`` where its mask is set (everywhere without one), else ``predicted``."""
    if given.mask is None:
        return GraspPoses(given.centres, given.quats, given.widths)
    m = given.mask.to(torch.bool)
    return GraspPoses(
        torch.where(m.unsqueeze(-1), given.centres.to(predicted.centres), predicted.centres),
        torch.where(m.unsqueeze(-1), given.quats.to(predicted.quats), predicted.quats),
        torch.where(m, given.widths.to(predicted.widths), predicted.widths))


def read_weights_config(path: str | Path) -> IGSFConfig:
    """The :class:`IGSFConfig` stored in a weights file's metadata."""
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
    if meta.get("format") != WEIGHTS_FORMAT or "igsf_config" not in meta:
        raise ValueError(f"{path} is not an IGSF weights file (no {WEIGHTS_FORMAT} metadata)")
    return IGSFConfig.from_dict(json.loads(meta["igsf_config"]))
