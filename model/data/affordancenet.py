"""Reader for 3D AffordanceNet records, mapped onto our affordance regions (docs/design.md §4).

The dataset ships pickles holding a list of dicts::

    {"shape_id": str, "semantic class": str, "affordance": [names],
     "full_shape": {"coordinate": (2048, 3), "label": {name: (2048,) or (2048, 1)}}}

Partial-view files carry ``"partial": {view_id: {"coordinate": ..., "label": ...}}``
instead (or as well); each view becomes its own shape, with its ``view_id`` set.
Coordinates are kept as stored (PartNet frame: y up, unit scale); ``y_up_to_z_up``
turns them into our z-up convention.

Pickles can run arbitrary code when loaded, so ``load_pickle`` uses a restricted
unpickler: only a few harmless builtins and numpy's array / dtype / scalar
reconstruction may be named; anything else raises ``pickle.UnpicklingError``.
"""
from __future__ import annotations

import pickle
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .regions import REGION_INDEX, REGIONS

#: The 18 affordances of 3D AffordanceNet, in the dataset's order (its own spelling).
AFFORDANCES: tuple[str, ...] = (
    "grasp", "contain", "lift", "openable", "layable", "sittable", "support", "wrap_grasp",
    "pourable", "move", "displaY", "pushable", "pull", "listen", "wear", "press", "cut",
    "stab",
)

#: Affordance -> region. Affordances not listed carry no region information and are
#: ignored (they still appear in ``AffordanceNetShape.scores``).
AFFORDANCE_TO_REGION: dict[str, str] = {
    "grasp": "handle",
    "wrap_grasp": "body",
    "pourable": "rim",
    "contain": "rim",
}
#: Per semantic class overrides of ``AFFORDANCE_TO_REGION``. A bottle pours through its
#: neck, which our vocabulary calls ``spout`` (docs/design.md §4). 3D AffordanceNet has no
#: kettle or teapot class; add rows here for datasets that do.
CLASS_OVERRIDES: dict[str, dict[str, str]] = {
    "Bottle": {"pourable": "spout"},
}
#: AffordanceNet semantic classes that are one of our categories.
CLASS_TO_CATEGORY: dict[str, str] = {
    "Mug": "mug", "Bottle": "bottle", "Bowl": "bowl", "Vase": "vase",
}
#: A mapped score must reach this for a point to take that region.
SCORE_THRESHOLD = 0.5
#: Region of points no mapped affordance claims. On the household objects we use
#: (mugs, bottles, bowls, vases) the unclaimed surface is overwhelmingly the outer wall,
#: so "body" is the least wrong guess; pass ``unlabelled=NO_REGION`` to mask them.
UNLABELLED_REGION = REGION_INDEX["body"]


@dataclass
class AffordanceNetShape:
    """One shape (or one partial view of it).

    Attributes
    ----------
    shape_id, semantic_class : as stored
    points : (N, 3) float32, PartNet frame (y up, unit scale)
    regions : (N,) int64, region index into ``REGIONS`` (or the ``unlabelled`` value)
    scores : affordance name -> (N,) float32 per-point score in [0, 1], as stored
    affordances : the names the record lists as present
    view_id : the partial view's key, None for a full shape
    """

    shape_id: str
    semantic_class: str
    points: np.ndarray
    regions: np.ndarray
    scores: dict[str, np.ndarray] = field(default_factory=dict)
    affordances: list[str] = field(default_factory=list)
    view_id: str | None = None

    @property
    def category(self) -> str | None:
        """Our category for this semantic class, or None."""
        return CLASS_TO_CATEGORY.get(self.semantic_class)


_SAFE_GLOBALS = {
    ("builtins", "set"), ("builtins", "frozenset"), ("builtins", "complex"),
    ("builtins", "slice"), ("builtins", "range"), ("builtins", "bytearray"),
    ("collections", "OrderedDict"),
    # Protocol-2 pickles of numpy arrays carry their bytes through _codecs.encode.
    ("_codecs", "encode"),
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy._core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "scalar"),
    ("numpy._core.numeric", "_frombuffer"),
}


class _SafeUnpickler(pickle.Unpickler):
    """Resolves only the globals in ``_SAFE_GLOBALS``; numpy 1.x module names
    (``numpy.core.*``) are mapped to numpy 2's ``numpy._core.*``."""

    def find_class(self, module: str, name: str):
        if module.startswith("numpy.core"):
            module = "numpy._core" + module[len("numpy.core"):]
        if (module, name) in _SAFE_GLOBALS:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(
            f"refusing to load {module}.{name} from a pickle: only builtins containers and "
            "numpy arrays are allowed in 3D AffordanceNet files"
        )


def load_pickle(path: str | Path):
    """Unpickle a 3D AffordanceNet file with the restricted unpickler."""
    with open(path, "rb") as f:
        return _SafeUnpickler(f, encoding="latin1").load()


def _mapping(semantic_class: str) -> dict[str, str]:
    table = dict(AFFORDANCE_TO_REGION)
    table.update(CLASS_OVERRIDES.get(semantic_class, {}))
    return table


def map_regions(
    scores: dict[str, np.ndarray],
    semantic_class: str,
    n: int,
    unlabelled: int = UNLABELLED_REGION,
    threshold: float = SCORE_THRESHOLD,
) -> np.ndarray:
    """Per-point region ``(n,) int64`` from per-affordance scores.

    A region's score is the maximum over the affordances mapped to it; a point takes
    the region with the highest score (ties: vocabulary order) if that reaches
    ``threshold``, otherwise ``unlabelled``.
    """
    region_scores = np.zeros((n, len(REGIONS)), dtype=np.float32)
    for aff, region in _mapping(semantic_class).items():
        if aff in scores:
            r = REGION_INDEX[region]
            region_scores[:, r] = np.maximum(region_scores[:, r], scores[aff])
    best = np.argmax(region_scores, axis=1)
    top = region_scores[np.arange(n), best]
    return np.where(top >= threshold, best, unlabelled).astype(np.int64)


def _shape(record: dict, data: dict, view_id, unlabelled: int) -> AffordanceNetShape:
    points = np.asarray(data["coordinate"], dtype=np.float32).reshape(-1, 3)
    n = len(points)
    scores = {}
    for name, value in dict(data.get("label", {})).items():
        s = np.asarray(value, dtype=np.float32).reshape(-1)
        if s.shape != (n,):
            raise ValueError(
                f"shape {record.get('shape_id')!r}: label {name!r} has {s.size} values for "
                f"{n} points"
            )
        scores[str(name)] = s
    cls = str(record.get("semantic class", ""))
    return AffordanceNetShape(
        shape_id=str(record.get("shape_id", "")),
        semantic_class=cls,
        points=points,
        regions=map_regions(scores, cls, n, unlabelled),
        scores=scores,
        affordances=[str(a) for a in record.get("affordance", [])],
        view_id=None if view_id is None else str(view_id),
    )


def parse_records(records, unlabelled: int = UNLABELLED_REGION) -> list[AffordanceNetShape]:
    """Shapes from the list of record dicts a 3D AffordanceNet pickle holds: one per
    ``full_shape`` and one per entry of ``partial``."""
    shapes = []
    for i, rec in enumerate(records):
        if not isinstance(rec, dict):
            raise ValueError(f"record {i} is a {type(rec).__name__}, expected a dict")
        if "full_shape" not in rec and "partial" not in rec:
            raise ValueError(f"record {i} ({rec.get('shape_id')!r}) has neither "
                             "'full_shape' nor 'partial'")
        if "full_shape" in rec:
            shapes.append(_shape(rec, rec["full_shape"], None, unlabelled))
        for view_id, data in dict(rec.get("partial", {})).items():
            shapes.append(_shape(rec, data, view_id, unlabelled))
    return shapes


def load_affordancenet(path: str | Path, unlabelled: int = UNLABELLED_REGION,
                       classes: set[str] | None = None) -> list[AffordanceNetShape]:
    """Read a 3D AffordanceNet pickle (full-shape or partial-view file); ``classes``
    keeps only those semantic classes (e.g. ``set(CLASS_TO_CATEGORY)``)."""
    records = load_pickle(path)
    if not isinstance(records, (list, tuple)):
        raise ValueError(f"{path}: expected a list of records, got {type(records).__name__}")
    if classes is not None:
        records = [r for r in records if isinstance(r, dict) and r.get("semantic class") in classes]
    return parse_records(records, unlabelled)


def y_up_to_z_up(points: np.ndarray) -> np.ndarray:
    """PartNet's y-up points ``(N, 3)`` in our z-up convention (+90° about x)."""
    p = np.asarray(points)
    return np.stack([p[:, 0], -p[:, 2], p[:, 1]], axis=1)
