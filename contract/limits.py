"""Every limit of the grasp contract, defined once.

Plain Python on purpose (no pydantic, no numpy): the service's schemas, the clients and
the planner (``model/``) all read these numbers from here, and none of them needs
another's dependencies to do so.

Clouds are ``(M, 3)`` points in metres in the sensor's frame (a request's ``up`` says where
gravity points; ``+z`` by default); on the wire each point is three
little-endian float32 (12 bytes).

Tasks are not a fixed list: they are the tasks of the ontology the service loads
(``model/ontology.json`` unless ``IGSF_ONTOLOGY`` names another), listed by
``GET /v1/tasks`` and stated as an enum in the service's own OpenAPI schema. Hosted model
names likewise come from the service's settings (``GET /v1/models``).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

#: The fewest points a cloud may have.
MIN_POINTS = 64
#: The most points a cloud may have unless the service sets another limit
#: (``IGSF_MAX_POINTS``).
DEFAULT_MAX_POINTS = 200_000
#: Largest coordinate magnitude accepted, in metres (inclusive); anything beyond is a
#: unit or sensor error.
MAX_COORD = 1000.0
#: Bytes per point on the wire: x, y, z as little-endian float32.
BYTES_PER_POINT = 12

#: How many ranked grasps one request may ask for, and how many it gets by default.
MIN_GRASPS = 1
MAX_GRASPS = 100
DEFAULT_NUM_GRASPS = 10

#: Planner modes. ``igsf`` is the full model and the default; ``igsf_paper`` the full
#: model ranked by the paper's ``S + λA`` (the ranking ablation); the others are the
#: paper's baselines, kept as a research setting (docs/design.md §5.6).
MODES = ("igsf", "igsf_paper", "stability_only", "affordance_only", "random")
DEFAULT_MODE = "igsf"
#: Modes that need the network's affordance head; a task-agnostic model lacks them.
AFFORDANCE_MODES = ("affordance_only",)


def modes_for(has_affordance: bool) -> tuple[str, ...]:
    """The modes a model offers: all of :data:`MODES`, less :data:`AFFORDANCE_MODES`
    when it has no affordance head."""
    if has_affordance:
        return MODES
    return tuple(m for m in MODES if m not in AFFORDANCE_MODES)


@dataclass(frozen=True)
class ServerLimits:
    """What one running service accepts beyond the fixed limits above.

    tasks : the tasks of its ontology, in the ontology's order
    models : hosted model name -> the modes it offers (:func:`modes_for`)
    default_model : the model a request without ``model`` gets
    max_points : the most points a cloud may have
    grippers : the gripper names a request may give (``GET /v1/grippers``); None: any
        name passes the edge and the planner judges it
    """

    tasks: tuple[str, ...]
    models: Mapping[str, tuple[str, ...]]
    default_model: str
    max_points: int = DEFAULT_MAX_POINTS
    grippers: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if self.default_model not in self.models:
            raise ValueError(f"the default model {self.default_model!r} is not among the "
                             f"hosted models {sorted(self.models)}")
        if self.max_points < MIN_POINTS:
            raise ValueError(f"max_points must be at least {MIN_POINTS}, got {self.max_points}")
