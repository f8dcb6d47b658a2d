"""Typed, validated configuration of the IGSF network (docs/design.md §5).

Every config is a dataclass checked in ``__post_init__``: a bad value raises
``ValueError`` naming the field, the value and what would be right. Configs round-trip
through plain JSON (:meth:`IGSFConfig.to_dict` / :meth:`IGSFConfig.from_dict`) and are
stored inside the weights file, so a checkpoint always rebuilds the network it came from.

Named presets (:func:`get_config`):

- ``paper``: the paper's Table 2 (docs/design.md §5.1): N = 2048 points, four set-abstraction
  layers with 512/256/128/64 centroids, radii 0.1/0.2/0.4/0.8 m, MLPs [64,64,128]
  [128,128,256] [256,256,512] [512,512,1024], ``f_global`` 1024, ``F_point`` 512.
- ``compact``: the same structure at N = 1024 points: 256/128/64/32 centroids, 16
  neighbours, half the paper's SA widths (``f_global`` 512), single-layer feature
  propagation (``F_point`` 128), two EdgeConv layers of 64, attention over the 256
  FPS-first points as keys. Sized so that a 2-core CPU can train it (about 1-1.5 s per
  Adam step at batch 16) and serve it in a few tens of milliseconds. Its radii are scaled
  to household objects (a few centimetres to 0.3 m): 2.5/5/10/20 cm.

Variants (suffix on either preset, e.g. ``compact-no-attention``), for the paper's
ablations and baselines:

- ``-no-attention``: the affordance module without multi-head self-attention;
- ``-single-stream``: one shared MLP trunk and one output layer for translation,
  rotation, stability and width instead of separate streams;
- ``-task-agnostic``: no affordance module at all (no region output, no region loss);
- ``-no-multitask``: the same network, but the affordance module learns on detached
  encoder features, so the region loss never shapes the shared encoder and the pose
  losses never shape the affordance module (the heads are trained "separately").

A ``-contact`` suffix after any of these names (``compact-contact``,
``compact-task-agnostic-contact``, ...) turns on the grasp field's contact stream
(``use_contact_head``): per grasp, which region each finger will touch
(:class:`model.grasp_field.ContactStream`), trained by the ``contact_ce`` loss term. Off
in every other config, so their weights files hold no contact-stream tensors.

A ``-held`` suffix (``compact-held``, ...) is the ``-contact`` network whose contact stream
also judges each grasp (``use_held_head``): the probability that the grasp holds the
object and lifts it level under the shared success rule, read from the same pad
descriptors (:class:`model.grasp_field.ContactStream`) and trained by the ``held_bce``
loss term on labelled grasps, stable and failed, at their exact poses.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

from .data.regions import REGIONS

__all__ = [
    "EncoderConfig",
    "GraspFieldConfig",
    "AffordanceConfig",
    "LossConfig",
    "IGSFConfig",
    "PRESETS",
    "VARIANTS",
    "get_config",
    "config_names",
    "CONTACT_SUFFIX",
]

NORMS = ("batch", "group", "none")
BALL_QUERY_MODES = ("index", "nearest")


# --------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------
def _fail(obj: object, name: str, value: Any, expected: str) -> None:
    raise ValueError(f"{type(obj).__name__}.{name} = {value!r} is invalid: expected {expected}")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) and math.isfinite(v)


def _pos_int(obj: object, name: str, minimum: int = 1) -> None:
    v = getattr(obj, name)
    if not _is_int(v) or v < minimum:
        _fail(obj, name, v, f"an integer >= {minimum}")


def _pos_float(obj: object, name: str) -> None:
    v = getattr(obj, name)
    if not _is_num(v) or v <= 0:
        _fail(obj, name, v, "a finite number > 0")
    setattr(obj, name, float(v))


def _nonneg_float(obj: object, name: str) -> None:
    v = getattr(obj, name)
    if not _is_num(v) or v < 0:
        _fail(obj, name, v, "a finite number >= 0")
    setattr(obj, name, float(v))


def _bool(obj: object, name: str) -> None:
    v = getattr(obj, name)
    if not isinstance(v, bool):
        _fail(obj, name, v, "true or false")


def _tuple(obj: object, name: str, item_ok, expected: str, nonempty: bool = True) -> tuple:
    v = getattr(obj, name)
    if not isinstance(v, (list, tuple)) or (nonempty and len(v) == 0):
        _fail(obj, name, v, f"a {'non-empty ' if nonempty else ''}sequence of {expected}")
    if not all(item_ok(x) for x in v):
        _fail(obj, name, v, f"a sequence of {expected}")
    t = tuple(v)
    setattr(obj, name, t)
    return t


def _widths(obj: object, name: str) -> tuple[tuple[int, ...], ...]:
    """A non-empty sequence of non-empty sequences of positive ints (MLP widths)."""
    v = getattr(obj, name)

    def ok(m: Any) -> bool:
        return isinstance(m, (list, tuple)) and len(m) > 0 and all(
            _is_int(c) and c > 0 for c in m
        )

    if not isinstance(v, (list, tuple)) or len(v) == 0 or not all(ok(m) for m in v):
        _fail(obj, name, v, "a non-empty sequence of non-empty sequences of positive integers")
    t = tuple(tuple(m) for m in v)
    setattr(obj, name, t)
    return t


def _choice(obj: object, name: str, choices: tuple[str, ...]) -> None:
    v = getattr(obj, name)
    if v not in choices:
        _fail(obj, name, v, f"one of {', '.join(choices)}")


# --------------------------------------------------------------------------------------
# the configs
# --------------------------------------------------------------------------------------
@dataclass
class EncoderConfig:
    """PointNet++ encoder (docs/design.md §5.1).

    Layer ``l`` takes ``sa_centroids[l]`` centroids (farthest point sampling; each layer's
    centroids are a prefix of the previous layer's points), groups ``sa_nsample[l]``
    neighbours within ``sa_radii[l]`` metres and runs the shared MLP ``sa_mlps[l]``.
    ``fp_mlps[i]`` is the MLP of the i-th feature-propagation layer, deepest first (the
    last one brings features back to all input points).
    """

    num_points: int = 1024
    sa_centroids: tuple[int, ...] = (256, 128, 64, 32)
    sa_radii: tuple[float, ...] = (0.025, 0.05, 0.1, 0.2)
    sa_nsample: tuple[int, ...] = (16, 16, 16, 16)
    sa_mlps: tuple[tuple[int, ...], ...] = ((32, 32, 64), (64, 64, 128), (128, 128, 256),
                                            (256, 256, 512))
    fp_mlps: tuple[tuple[int, ...], ...] = ((256,), (256,), (128,), (128,))
    #: normalisation in the shared MLPs: "batch" (PointNet++), "group" or "none"
    norm: str = "batch"
    #: ball query: "index" (PointNet++: first points in index order) or "nearest"
    ball_query: str = "index"

    def __post_init__(self) -> None:
        _pos_int(self, "num_points", minimum=3)
        cents = _tuple(self, "sa_centroids", lambda c: _is_int(c) and c >= 1, "integers >= 1")
        radii = _tuple(self, "sa_radii", lambda r: _is_num(r) and r > 0, "numbers > 0")
        self.sa_radii = tuple(float(r) for r in radii)
        ns = _tuple(self, "sa_nsample", lambda c: _is_int(c) and c >= 1, "integers >= 1")
        mlps = _widths(self, "sa_mlps")
        fps = _widths(self, "fp_mlps")
        n = len(cents)
        for name, seq in (("sa_radii", radii), ("sa_nsample", ns), ("sa_mlps", mlps),
                          ("fp_mlps", fps)):
            if len(seq) != n:
                _fail(self, name, seq, f"{n} entries, one per set-abstraction layer")
        if any(b > a for a, b in zip(cents, cents[1:], strict=False)):
            _fail(self, "sa_centroids", cents, "non-increasing counts (each layer samples "
                  "its centroids from the previous layer's)")
        if cents[0] > self.num_points:
            _fail(self, "sa_centroids", cents, f"at most num_points={self.num_points} "
                  "centroids in the first layer")
        _choice(self, "norm", NORMS)
        _choice(self, "ball_query", BALL_QUERY_MODES)

    @property
    def num_layers(self) -> int:
        return len(self.sa_centroids)

    @property
    def global_dim(self) -> int:
        """Width of ``f_global`` (the last SA layer's output)."""
        return self.sa_mlps[-1][-1]

    @property
    def point_dim(self) -> int:
        """Width of ``F_point`` (the last feature-propagation layer's output)."""
        return self.fp_mlps[-1][-1]


@dataclass
class GraspFieldConfig:
    """The implicit multi-stream grasp field (docs/design.md §5.2, eqs. 8-10)."""

    #: hidden width of each stream (or of the shared trunk)
    hidden: int = 128
    #: linear layers per stream, output layer included
    num_layers: int = 3
    #: default number of query points (an FPS subset of the cloud)
    num_queries: int = 256
    #: positional encoding frequencies of the query point, cycles per metre:
    #: ``[q, sin(2π f q), cos(2π f q)]`` for each ``f``
    posenc_freqs: tuple[float, ...] = (2.0, 4.0, 8.0, 16.0, 32.0, 64.0)
    #: separate streams for translation(+width), rotation, stability; False = one trunk
    multi_stream: bool = True
    #: the translation stream predicts ``offset / offset_scale`` (metres)
    offset_scale: float = 0.02

    def __post_init__(self) -> None:
        _pos_int(self, "hidden")
        _pos_int(self, "num_layers", minimum=2)
        _pos_int(self, "num_queries")
        freqs = _tuple(self, "posenc_freqs", lambda f: _is_num(f) and f > 0, "numbers > 0",
                       nonempty=False)
        self.posenc_freqs = tuple(float(f) for f in freqs)
        _bool(self, "multi_stream")
        _pos_float(self, "offset_scale")

    @property
    def posenc_dim(self) -> int:
        return 3 + 6 * len(self.posenc_freqs)


@dataclass
class AffordanceConfig:
    """The attention-DGCNN affordance module (docs/design.md §5.3, eqs. 11-13)."""

    #: neighbours of the k-NN graphs
    k: int = 20
    #: output width of each EdgeConv layer (the first on the xyz graph, the rest on
    #: k-NN graphs rebuilt in feature space)
    edge_widths: tuple[int, ...] = (64, 64)
    #: width of the fused per-point feature the attention runs on
    embed_dim: int = 64
    attention: bool = True
    num_heads: int = 4
    #: keys/values of the attention: 0 = every point (plain self-attention, eq. 12);
    #: m > 0 = the first m points in FPS order (every point still attends and is
    #: updated; cost N·m instead of N²)
    attention_keys: int = 0
    #: hidden width of the per-point classifier
    head_hidden: int = 64
    num_regions: int = len(REGIONS)

    def __post_init__(self) -> None:
        _pos_int(self, "k")
        _tuple(self, "edge_widths", lambda c: _is_int(c) and c >= 1, "integers >= 1")
        _pos_int(self, "embed_dim")
        _bool(self, "attention")
        _pos_int(self, "num_heads")
        if self.embed_dim % self.num_heads:
            _fail(self, "num_heads", self.num_heads,
                  f"a divisor of embed_dim={self.embed_dim}")
        _pos_int(self, "head_hidden")
        _pos_int(self, "attention_keys", minimum=0)
        if self.num_regions != len(REGIONS):
            _fail(self, "num_regions", self.num_regions,
                  f"{len(REGIONS)}, the size of the region vocabulary {REGIONS}")


@dataclass
class LossConfig:
    """Weights and scales of the training loss (eq. 17); see :mod:`model.losses`."""

    translation: float = 1.0
    rotation: float = 1.0
    stability: float = 1.0
    width: float = 0.5
    region_ce: float = 1.0
    region_dice: float = 1.0
    #: Smooth-L1 on translation / width works in units of these lengths (metres), i.e.
    #: quadratic below about 1 cm of error, linear above
    translation_scale: float = 0.01
    width_scale: float = 0.01
    #: BCE weight of the positive class of the stability labels
    stability_pos_weight: float = 1.0
    #: cross-entropy of the contact stream's per-finger touched region (only for networks
    #: with ``use_contact_head``)
    contact_ce: float = 1.0
    #: binary cross-entropy of the contact stream's held-level judgement of labelled
    #: grasps (only for networks with ``use_held_head``)
    held_bce: float = 1.0

    def __post_init__(self) -> None:
        for name in ("translation", "rotation", "stability", "width", "region_ce",
                     "region_dice", "contact_ce", "held_bce"):
            _nonneg_float(self, name)
        for name in ("translation_scale", "width_scale", "stability_pos_weight"):
            _pos_float(self, name)


@dataclass
class IGSFConfig:
    """The whole network plus its loss."""

    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    grasp_field: GraspFieldConfig = field(default_factory=GraspFieldConfig)
    affordance: AffordanceConfig = field(default_factory=AffordanceConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    #: False = the task-agnostic variant: no affordance module, no region output
    use_affordance: bool = True
    #: False = the "w/o multi-task loss" ablation: the affordance module sees detached
    #: encoder features, so the pose and region losses do not share gradients
    multitask: bool = True
    #: True = the grasp field's contact stream: per grasp, the region each finger will
    #: touch (``IGSFOutput.contact_logits``); the ``-contact`` configs
    use_contact_head: bool = False
    #: True = the contact stream also predicts, per grasp pose, whether it holds the
    #: object and lifts it level (``IGSF.score_grasps``); needs ``use_contact_head``;
    #: the ``-held`` configs
    use_held_head: bool = False
    #: preset / variant name, for model cards and logs
    variant: str = "compact"

    def __post_init__(self) -> None:
        for name, cls in (("encoder", EncoderConfig), ("grasp_field", GraspFieldConfig),
                          ("affordance", AffordanceConfig), ("loss", LossConfig)):
            v = getattr(self, name)
            if isinstance(v, dict):
                setattr(self, name, _from_dict(cls, v, f"IGSFConfig.{name}"))
            elif not isinstance(v, cls):
                _fail(self, name, v, f"a {cls.__name__}")
        _bool(self, "use_affordance")
        _bool(self, "multitask")
        _bool(self, "use_contact_head")
        _bool(self, "use_held_head")
        if self.use_held_head and not self.use_contact_head:
            raise ValueError("IGSFConfig.use_held_head needs use_contact_head: the held "
                             "judgement is read from the contact stream's descriptors")
        if not isinstance(self.variant, str) or not self.variant.strip():
            _fail(self, "variant", self.variant, "a non-empty name")
        if self.affordance.attention_keys > self.encoder.sa_centroids[0]:
            raise ValueError(
                f"IGSFConfig.affordance.attention_keys = {self.affordance.attention_keys} is "
                f"invalid: expected 0 (all points) or at most encoder.sa_centroids[0] = "
                f"{self.encoder.sa_centroids[0]} (the keys are the FPS-first points)"
            )
        if self.grasp_field.num_queries > self.encoder.num_points:
            raise ValueError(
                f"IGSFConfig.grasp_field.num_queries = {self.grasp_field.num_queries} is "
                f"invalid: expected at most encoder.num_points = {self.encoder.num_points} "
                "(default queries are a subset of the cloud)"
            )

    # ---- JSON round trip -------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples become lists)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "IGSFConfig":
        """Inverse of :meth:`to_dict`. Unknown keys are rejected; missing keys take
        their defaults."""
        return _from_dict(cls, d, "IGSFConfig")

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, s: str) -> "IGSFConfig":
        return cls.from_dict(json.loads(s))


def _from_dict(cls, d: Any, where: str):
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(d).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {', '.join(unknown)}; known fields: "
                         f"{', '.join(sorted(names))}")
    return cls(**d)  # __post_init__ validates and turns lists back into tuples


# --------------------------------------------------------------------------------------
# presets
# --------------------------------------------------------------------------------------
def _paper() -> IGSFConfig:
    return IGSFConfig(
        encoder=EncoderConfig(
            num_points=2048,
            sa_centroids=(512, 256, 128, 64),
            sa_radii=(0.1, 0.2, 0.4, 0.8),
            sa_nsample=(32, 32, 32, 32),
            sa_mlps=((64, 64, 128), (128, 128, 256), (256, 256, 512), (512, 512, 1024)),
            fp_mlps=((512, 512), (512, 512), (512, 512), (512, 512)),
        ),
        grasp_field=GraspFieldConfig(hidden=256, num_layers=3, num_queries=512),
        affordance=AffordanceConfig(k=20, edge_widths=(64, 64, 128), embed_dim=128,
                                    num_heads=4, head_hidden=128, attention_keys=0),
        variant="paper",
    )


def _compact() -> IGSFConfig:
    return IGSFConfig(
        encoder=EncoderConfig(
            num_points=1024,
            sa_centroids=(256, 128, 64, 32),
            sa_radii=(0.025, 0.05, 0.1, 0.2),
            sa_nsample=(16, 16, 16, 16),
            sa_mlps=((32, 32, 64), (64, 64, 128), (128, 128, 256), (256, 256, 512)),
            fp_mlps=((256,), (256,), (128,), (128,)),
        ),
        grasp_field=GraspFieldConfig(hidden=128, num_layers=3, num_queries=256),
        # attention over the 256 FPS-first points as keys: N·256 instead of N² per layer
        affordance=AffordanceConfig(k=20, edge_widths=(64, 64), embed_dim=64, num_heads=4,
                                    head_hidden=64, attention_keys=256),
        variant="compact",
    )


PRESETS = {"paper": _paper, "compact": _compact}


def _no_attention(c: IGSFConfig) -> None:
    c.affordance = dataclasses.replace(c.affordance, attention=False)


def _single_stream(c: IGSFConfig) -> None:
    c.grasp_field = dataclasses.replace(c.grasp_field, multi_stream=False)


def _task_agnostic(c: IGSFConfig) -> None:
    c.use_affordance = False
    c.loss = dataclasses.replace(c.loss, region_ce=0.0, region_dice=0.0)


def _no_multitask(c: IGSFConfig) -> None:
    c.multitask = False


VARIANTS = {
    "": lambda c: None,
    "-no-attention": _no_attention,
    "-single-stream": _single_stream,
    "-task-agnostic": _task_agnostic,
    "-no-multitask": _no_multitask,
}


#: Appended to any preset or variant name: the same network with the contact stream.
CONTACT_SUFFIX = "-contact"
#: Appended to any preset or variant name: the contact stream with its held judgement.
HELD_SUFFIX = "-held"


def config_names() -> list[str]:
    """Every name :func:`get_config` accepts."""
    base = [p + v for p in PRESETS for v in VARIANTS]
    return (base + [n + CONTACT_SUFFIX for n in base]
            + [n + HELD_SUFFIX for n in base])


def get_config(name: str) -> IGSFConfig:
    """A fresh copy of a named preset (``paper``, ``compact``, ``compact-no-attention``,
    ``compact-contact``, ``compact-held``, ...; see :func:`config_names`). Unknown names
    raise ``ValueError`` listing the known ones."""
    held = isinstance(name, str) and name.endswith(HELD_SUFFIX)
    contact = held or (isinstance(name, str) and name.endswith(CONTACT_SUFFIX))
    base = (name[:-len(HELD_SUFFIX)] if held
            else name[:-len(CONTACT_SUFFIX)] if contact else name)
    for preset, make in PRESETS.items():
        for suffix, apply in VARIANTS.items():
            if base == preset + suffix:
                cfg = make()
                apply(cfg)
                cfg.use_contact_head = contact
                cfg.use_held_head = held
                cfg.variant = name
                return cfg
    raise ValueError(f"unknown config {name!r}; known configs: {', '.join(config_names())}")
