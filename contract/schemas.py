"""The HTTP contract (docs/design.md §9): the JSON bodies of ``POST /v1/grasp`` and the
answers of the service, as pydantic models shared by the service and the clients.

Shapes and frames: every pose is ``[x, y, z, qw, qx, qy, qz]`` (metres, scalar-first unit
quaternion, ``qw >= 0``) in the frame of the cloud the client sent; ``base_transform`` is
the 4x4 hand-base (ACRONYM) transform of the same grasp.

Validation happens here, once, at the service's edge. :class:`GraspRequest` checks what
needs no server (strict types, ranges, the cloud's encoding, size and values);
``GraspRequest.for_server(limits)`` is the same model limited to what one server hosts
(its tasks, models and their modes, its point limit), and ``GraspOptions.for_server``
the same for gRPC, whose cloud comes as bytes. Each states in its JSON schema exactly
what it accepts, so that a schema-valid request is never refused.
"""
from __future__ import annotations

from typing import Any, ClassVar, Optional

import numpy as np
from pydantic import (
    BaseModel, ConfigDict, Field, PrivateAttr, field_validator, model_validator,
)
from pydantic.json_schema import SkipJsonSchema

from .limits import (
    DEFAULT_NUM_GRASPS, MAX_COORD, MAX_GRASPS, MIN_GRASPS, MIN_POINTS, MODES, ServerLimits,
)
from .wire import (
    B64_CHARS_PER_POINT, CloudError, b64_points_pattern, check_cloud, points_from_b64,
    points_from_rows, points_to_b64,
)

__all__ = ["AffordanceMap", "ErrorResponse", "Grasp", "GraspOptions", "GraspRequest",
           "GraspResponse", "ModelInfo", "Timing"]

def _example_cloud() -> np.ndarray:
    """96 points on a 6 cm x 6 cm x 10 cm box: a tiny valid cloud for the schema example."""
    g = np.linspace(-0.03, 0.03, 4)
    z = np.linspace(0.0, 0.1, 6)
    side = np.array([(x, -0.03, h) for x in g for h in z] + [(x, 0.03, h) for x in g for h in z]
                    + [(-0.03, y, h) for y in g for h in z] + [(0.03, y, h) for y in g for h in z])
    return side.astype(np.float32)


_EXAMPLE_B64 = points_to_b64(_example_cloud())


def _server_schema(schema: dict[str, Any], cls: type) -> None:
    """The JSON schema of a server's request model states its limits
    (:meth:`GraspOptions.for_server`); the plain models state the server-free ones."""
    limits: ServerLimits | None = getattr(cls, "_limits", None)
    props = schema.get("properties", {})
    if limits is None:
        return
    props["task"]["enum"] = list(limits.tasks)
    props["model"]["anyOf"][0]["enum"] = list(limits.models)
    if "points" in props:
        props["points"]["maxItems"] = limits.max_points
        props["points_b64"]["maxLength"] = limits.max_points * B64_CHARS_PER_POINT
    # A model without the affordance head offers fewer modes: say which, per model.
    rules = []
    for name, modes in limits.models.items():
        if tuple(modes) == MODES:
            continue
        named = {"required": ["model"], "properties": {"model": {"const": name}}}
        if name == limits.default_model:  # no model, or null, means the default
            named = {"anyOf": [named, {"properties": {"model": {"type": "null"}}}]}
        rules.append({"if": named, "then": {"properties": {"mode": {
            "anyOf": [{"type": "string", "enum": list(modes)}, {"type": "null"}]}}}})
    if rules:
        schema["allOf"] = rules


def _request_schema(schema: dict[str, Any], cls: type) -> None:
    for name in ("points", "points_b64"):  # absent, not null: exactly one is given
        schema["properties"][name].pop("default", None)
    schema["oneOf"] = [{"required": ["points"]}, {"required": ["points_b64"]}]
    schema["examples"] = [{"points_b64": _EXAMPLE_B64, "task": "handover", "num_grasps": 5}]
    _server_schema(schema, cls)


class GraspOptions(BaseModel):
    """Everything of a request but the cloud; gRPC sends the cloud as raw bytes and
    validates these fields with this model (``for_server``)."""

    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra=_server_schema)

    #: The limits of the server this model validates for; None: no server's limits.
    _limits: ClassVar[Optional[ServerLimits]] = None

    task: str = Field(description="A task of the loaded ontology (GET /v1/tasks).")
    num_grasps: int = Field(default=DEFAULT_NUM_GRASPS, ge=MIN_GRASPS, le=MAX_GRASPS,
                            description="How many ranked grasps to return.")
    refine: bool = Field(default=True, description="Apply the deterministic refinement.")
    return_affordance: bool = Field(default=True, description="Include the per-point maps.")
    model: Optional[str] = Field(
        default=None, description="A hosted model (GET /v1/models); null: the default.")
    mode: Optional[str] = Field(
        default=None, json_schema_extra={"anyOf": [{"type": "string", "enum": list(MODES)},
                                                   {"type": "null"}]},
        description="Planner mode, a research setting: igsf (the full model, the "
                    "default), or one of the paper's baselines stability_only, "
                    "affordance_only, random (docs/design.md §5.6). GET /v1/models lists "
                    "each model's modes.")

    @classmethod
    def for_server(cls, limits: ServerLimits) -> type:
        """This model limited to one server: ``task`` one of ``limits.tasks``, ``model``
        one of ``limits.models`` and ``mode`` one of that model's modes, the cloud at
        most ``limits.max_points`` points. The JSON schema says so too."""
        return type(cls.__name__, (cls,), {"_limits": limits, "__module__": cls.__module__,
                                           "__doc__": cls.__doc__})

    @field_validator("num_grasps", mode="before")
    @classmethod
    def _integral(cls, n: Any) -> Any:
        """JSON Schema's integers include 5.0; strict validation alone would refuse it."""
        return int(n) if isinstance(n, float) and n.is_integer() else n

    @field_validator("task")
    @classmethod
    def _known_task(cls, task: str) -> str:
        if cls._limits is not None and task not in cls._limits.tasks:
            raise ValueError(f"unknown task {task!r}; known tasks: "
                             f"{', '.join(cls._limits.tasks)}")
        return task

    @field_validator("model")
    @classmethod
    def _known_model(cls, model: Optional[str]) -> Optional[str]:
        if model is not None and cls._limits is not None and model not in cls._limits.models:
            raise ValueError(f"unknown model {model!r}; hosted models: "
                             f"{', '.join(sorted(cls._limits.models))}")
        return model

    @field_validator("mode")
    @classmethod
    def _known_mode(cls, mode: Optional[str], info) -> Optional[str]:
        if mode is None:
            return mode
        limits = cls._limits
        if limits is not None and "model" in info.data:  # the model passed its own check
            name = info.data["model"] or limits.default_model
            if mode not in limits.models[name]:
                raise ValueError(f"unknown mode {mode!r}; modes of model {name!r}: "
                                 f"{', '.join(limits.models[name])}")
        elif mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; modes: {', '.join(MODES)}")
        return mode

    @property
    def hosted_model(self) -> Optional[str]:
        """The hosted model this request names, the server's default when it names none
        (None outside a server's model)."""
        if self.model is not None or self._limits is None:
            return self.model
        return self._limits.default_model


class GraspRequest(GraspOptions):
    """A cloud of one object plus a task."""

    # The cloud is decoded and checked (contract.wire.check_cloud) when the request is
    # made; cloud() returns it.

    model_config = ConfigDict(json_schema_extra=_request_schema)

    points: list[list[float]] | SkipJsonSchema[None] = Field(
        default=None, description="The cloud as [[x, y, z], ...], metres, any frame.",
        json_schema_extra={
            "minItems": MIN_POINTS,
            "items": {"type": "array", "minItems": 3, "maxItems": 3,
                      "items": {"type": "number", "minimum": -MAX_COORD,
                                "maximum": MAX_COORD}}},
    )
    points_b64: str | SkipJsonSchema[None] = Field(
        default=None,
        description="Instead of `points`: base64 of little-endian float32, shape (M, 3): "
                    "16 characters a point, no padding; every coordinate finite and within "
                    f"±{MAX_COORD:g} m (the pattern states both).",
        json_schema_extra={"minLength": MIN_POINTS * B64_CHARS_PER_POINT,
                           "pattern": b64_points_pattern(MIN_POINTS),
                           "contentEncoding": "base64",
                           "contentMediaType": "application/octet-stream"},
    )

    _cloud: np.ndarray = PrivateAttr()

    @model_validator(mode="before")
    @classmethod
    def _one_cloud(cls, data: Any) -> Any:
        if isinstance(data, dict):
            given = [k for k in ("points", "points_b64") if k in data]
            if len(given) != 1:
                raise ValueError("give exactly one of `points` or `points_b64`")
            if data[given[0]] is None:
                raise ValueError(f"`{given[0]}` is null; give the cloud in it")
        return data

    @model_validator(mode="after")
    def _decode_cloud(self) -> "GraspRequest":
        field = "points" if self.points is not None else "points_b64"
        limits = type(self)._limits
        try:
            if self.points is not None:
                arr = points_from_rows(self.points)
            else:
                arr = points_from_b64(self.points_b64 or "")
            check_cloud(arr, None if limits is None else limits.max_points)
        except CloudError as exc:
            raise ValueError(f"{field}: {exc}") from None
        self._cloud = arr
        return self

    def cloud(self) -> np.ndarray:
        """The cloud as ``(M, 3) float32``, in the frame it was sent in."""
        return self._cloud

    @staticmethod
    def encode_points(points: np.ndarray) -> str:
        """base64 of ``points (M, 3)`` as little-endian float32 (``points_b64``)."""
        return points_to_b64(np.asarray(points).reshape(-1, 3))


class Grasp(BaseModel):
    pose: list[float] = Field(min_length=7, max_length=7,
                              description="[x, y, z, qw, qx, qy, qz], cloud frame, grasp centre.")
    width: float = Field(description="Predicted opening (m), at most 0.08.")
    stability: float = Field(description="S(G), predicted probability the grasp holds.")
    affordance: float = Field(description="A(G), task affordance between the finger pads.")
    score: float = Field(description="Ranking score S + λA − γθ (igsf mode; S + λA with γ = 0).")
    contact_angle: float = Field(
        default=0.0, description="θ, degrees between the closing axis and the observed surface "
                                 "at the finger contacts (0 = head-on; 90 = nothing between "
                                 "the fingers).")
    refined: bool = Field(description="True when the refinement moved this grasp.")
    collision_free: bool = Field(description="No hand collision with the observed cloud.")
    inside: bool = Field(description="Grasp centre inside the cloud's convex hull.")
    base_transform: list[list[float]] = Field(description="4x4 hand-base transform (ACRONYM).")


class AffordanceMap(BaseModel):
    points: list[list[float]] = Field(description="The downsampled points the maps refer to.")
    task: list[float] = Field(description="Per-point task affordance A_T(p) in [0, 1].")
    regions: dict[str, list[float]] = Field(description="Per-point P(region | p).")


class ModelInfo(BaseModel):
    name: str
    version: str
    sha256: str


class Timing(BaseModel):
    preprocess: float
    inference: float
    refine: float
    total: float


class GraspResponse(BaseModel):
    grasps: list[Grasp] = Field(description="Sorted best first.")
    affordance: Optional[AffordanceMap] = None
    task: str
    model: ModelInfo
    timing_ms: Timing
    reason: Optional[str] = Field(default=None,
                                  description="Why fewer grasps than asked came back, if so.")


class ErrorResponse(BaseModel):
    detail: str
