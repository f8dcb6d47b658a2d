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

from typing import Any, ClassVar, Literal, Optional

import numpy as np
from pydantic import (
    BaseModel, ConfigDict, Field, PrivateAttr, field_validator, model_validator,
)
from pydantic.json_schema import SkipJsonSchema

from .gripper import DEFAULT_GRIPPER, RequestGripper, request_gripper
from .limits import (
    DEFAULT_NUM_GRASPS, MAX_COORD, MAX_GRASPS, MIN_GRASPS, MIN_POINTS, MODES, ServerLimits,
)
from .scene import SceneError, decode_mask, quat_matrix, select_target, unit_vector
from .wire import (
    B64_CHARS_PER_POINT, CloudError, b64_points_pattern, check_cloud, points_from_b64,
    points_from_rows, points_to_b64,
)

__all__ = ["AffordanceMap", "Approach", "ErrorResponse", "Frame", "Grasp", "GraspOptions",
           "GraspRequest", "GraspResponse", "ModelInfo", "Target", "TargetBox", "Timing"]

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
    if limits.grippers is not None:
        props["gripper"]["anyOf"][0]["enum"] = list(limits.grippers)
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


def _vec(n: int, description: str, **kw: Any) -> Any:
    return Field(min_length=n, max_length=n, description=description, **kw)


#: base64 of bytes each 0 or 1 (3 bytes: A, A or Q, A or E, A or B), then the padded tail.
MASK_PATTERN = "^(?:A[AQ][AE][AB])*(?:A[AQ][AE]=|A[AQ]==)?$"

#: JSON Schema for "not every component 0" (null passes: it is not an array).
_NONZERO = {"not": {"type": "array", "items": {"const": 0}}}


def _finite(v: list[float], field: str) -> list[float]:
    if not all(np.isfinite(x) for x in v):
        raise ValueError(f"every component of {field} must be finite")
    return v


def _unit(v: list[float], field: str, n: int = 3) -> list[float]:
    """``v`` normalised (``contract.scene.unit_vector``); its refusal as a validator's
    ValueError, which pydantic prefixes with the field's location itself."""
    try:
        return unit_vector(v, field, n)
    except SceneError as exc:
        raise ValueError(str(exc).removeprefix(f"{field}: ")) from None


def _unit_quat(v: Optional[list[float]]) -> Optional[list[float]]:
    """An optional ``quat`` field: finite, then normalised."""
    if v is None:
        return v
    return _unit(_finite(v, "quat"), "quat", 4)


class TargetBox(BaseModel):
    """An oriented box in the cloud's frame: the points inside it are the target."""

    model_config = ConfigDict(extra="forbid", strict=True)

    center: list[float] = _vec(3, "Box centre [x, y, z], metres, cloud frame.")
    size: list[float] = _vec(3, "Full edge lengths along the box's own x, y, z (m), > 0.",
                             json_schema_extra={"items": {"type": "number",
                                                          "exclusiveMinimum": 0}})
    quat: Optional[list[float]] = _vec(
        4, "The box's orientation [w, x, y, z] in the cloud frame (normalised); "
           "absent: axis-aligned.", default=None, json_schema_extra=_NONZERO)

    @field_validator("center")
    @classmethod
    def _center(cls, v: list[float]) -> list[float]:
        return _finite(v, "center")

    @field_validator("size")
    @classmethod
    def _size(cls, v: list[float]) -> list[float]:
        if not all(np.isfinite(x) and x > 0 for x in v):
            raise ValueError("every edge length must be finite and > 0")
        return v

    @field_validator("quat")
    @classmethod
    def _quat(cls, v: Optional[list[float]]) -> Optional[list[float]]:
        return _unit_quat(v)


class Target(BaseModel):
    """Which points of a scene cloud are the object to grasp: exactly one of
    ``indices``, ``mask_b64`` or ``box``. The rest of the cloud are obstacles."""

    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra={
        "oneOf": [{"required": ["indices"]}, {"required": ["mask_b64"]},
                  {"required": ["box"]}]})

    # Plain types with a None default (not Optional): absent is None, and a bad value's
    # error names the field alone rather than each branch of a union.
    indices: list[int] = Field(  # type: ignore[assignment]
        default=None, description="Point indices into the cloud, each once, in range; at "
                                  f"least {MIN_POINTS}.",
        json_schema_extra={"minItems": MIN_POINTS, "uniqueItems": True,
                           "items": {"type": "integer", "minimum": 0}})
    mask_b64: str = Field(  # type: ignore[assignment]
        default=None, description="base64 of one uint8 per point of the cloud, in cloud "
                                  "order: 1 the target, 0 not.",
        # base64 of bytes that are each 0 or 1: 4 characters per 3 bytes, as the pattern
        json_schema_extra={"contentEncoding": "base64", "pattern": MASK_PATTERN})
    box: TargetBox = Field(  # type: ignore[assignment]
        default=None, description="The points inside this box.")

    @model_validator(mode="before")
    @classmethod
    def _exactly_one(cls, data: Any) -> Any:
        if isinstance(data, dict):
            given = [k for k in ("indices", "mask_b64", "box") if data.get(k) is not None]
            if len(given) != 1:
                raise ValueError("give exactly one of `indices`, `mask_b64` or `box`")
        return data

    @field_validator("indices", mode="before")
    @classmethod
    def _integral(cls, v: Any) -> Any:
        """JSON Schema's integers include 5.0; strict validation alone would refuse it."""
        if isinstance(v, list):
            return [int(i) if isinstance(i, float) and i.is_integer() else i for i in v]
        return v

    @field_validator("indices")
    @classmethod
    def _indices(cls, v: Optional[list[int]]) -> Optional[list[int]]:
        if v is not None:
            if any(i < 0 for i in v):
                raise ValueError("indices must be >= 0")
            if len(set(v)) != len(v):
                raise ValueError("an index is repeated; give each point once")
        return v

    @field_validator("mask_b64")
    @classmethod
    def _mask(cls, v: Optional[str]) -> Optional[str]:
        if v is not None:
            try:
                decode_mask(v, "mask_b64")
            except SceneError as exc:
                raise ValueError(str(exc).removeprefix("mask_b64: ")) from None
        return v

    def select(self, cloud: np.ndarray) -> np.ndarray:
        """The target's point indices into ``cloud (M, 3)``, ascending; raises
        ``contract.scene.SceneError`` naming the field."""
        return select_target(cloud, indices=self.indices, mask_b64=self.mask_b64,
                             box=None if self.box is None else self.box.model_dump())


class Approach(BaseModel):
    """A cone of approach directions: only grasps whose approach (+z of the grasp frame)
    lies within ``max_angle_deg`` of ``direction`` are returned. Under a card with
    ``face_origin`` (the shipped one) the direction's horizontal part also sets the side
    the network sees the cloud from, so the same physical approach gets the same grasps
    in any frame; a half-angle of 180 passes that heading and keeps every grasp."""

    model_config = ConfigDict(extra="forbid", strict=True)

    direction: list[float] = _vec(3, "The cone's axis [x, y, z], cloud frame, length > 0 "
                                     "(normalised).", json_schema_extra=_NONZERO)
    max_angle_deg: float = Field(gt=0.0, le=180.0,
                                 description="The cone's half-angle in degrees, (0, 180].")

    @field_validator("direction")
    @classmethod
    def _direction(cls, v: list[float]) -> list[float]:
        return _unit(v, "direction")

    @field_validator("max_angle_deg", mode="before")
    @classmethod
    def _angle(cls, v: Any) -> Any:
        if isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if isinstance(v, float) and not np.isfinite(v):
            raise ValueError("must be a finite number in (0, 180]")
        return v


#: Robots whose reach the service knows (``reach.robot``).
REACH_ROBOTS = ("panda",)


class RobotBase(BaseModel):
    """The pose of a robot arm's base in the cloud's frame."""

    model_config = ConfigDict(extra="forbid", strict=True)

    position: list[float] = _vec(3, "The base's origin [x, y, z], metres, cloud frame.")
    quat: Optional[list[float]] = _vec(
        4, "The base's orientation [w, x, y, z] in the cloud frame (normalised); absent: "
           "the cloud frame's axes.", default=None, json_schema_extra=_NONZERO)

    @field_validator("position")
    @classmethod
    def _position(cls, v: list[float]) -> list[float]:
        return _finite(v, "position")

    @field_validator("quat")
    @classmethod
    def _quat(cls, v: Optional[list[float]]) -> Optional[list[float]]:
        return _unit_quat(v)

    def matrix(self) -> np.ndarray:
        """``(4, 4)`` base-to-cloud transform."""
        t = np.eye(4)
        if self.quat is not None:
            t[:3, :3] = quat_matrix(self.quat)
        t[:3, 3] = self.position
        return t


class Reach(BaseModel):
    """The arm that will execute the grasp: only grasps it reaches are returned (the
    pre-grasp 10 cm back along the approach, the straight approach and a straight
    10 cm lift, inside its joint limits; docs/design.md §5.0)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    robot: str = Field(json_schema_extra={"enum": list(REACH_ROBOTS)},
                       description="The arm: " + ", ".join(REACH_ROBOTS) + ".")
    base: RobotBase = Field(description="Where the arm's base is, in the cloud's frame.")

    @field_validator("robot")
    @classmethod
    def _robot(cls, v: str) -> str:
        if v not in REACH_ROBOTS:
            raise ValueError(f"unknown robot {v!r}; known: {', '.join(REACH_ROBOTS)}")
        return v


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
    up: Optional[list[float]] = Field(
        default=None, min_length=3, max_length=3,
        description="The direction opposite gravity in the cloud's frame, [x, y, z], any "
                    "length > 0 (normalised). Absent: estimated from the scene's dominant "
                    "plane when `target` is given, else +z.",
        json_schema_extra=_NONZERO)
    target: Optional[Target] = Field(
        default=None, description="The object to grasp in a scene cloud; every other "
                                  "point is an obstacle. Absent: the cloud is one object.")
    approach: Optional[Approach] = Field(
        default=None, description="Only grasps approaching within this cone.")
    reach: Optional[Reach] = Field(
        default=None, description="Only grasps this arm reaches from where its base is.")
    gripper: str | RequestGripper = Field(
        default=DEFAULT_GRIPPER,
        description="The gripper to plan for: a hosted one's name (GET /v1/grippers), or "
                    "a description of its boxes (docs/design.md §2.1). Its geometry drives "
                    "the collision and width checks and `base_transform`; grasps wider "
                    "than its max_opening are never returned.")

    @field_validator("gripper", mode="before")
    @classmethod
    def _gripper(cls, v: Any) -> Any:
        if isinstance(v, dict):
            return request_gripper(v)
        if isinstance(v, str) and cls._limits is not None and \
                cls._limits.grippers is not None and v not in cls._limits.grippers:
            raise ValueError(f"unknown gripper {v!r}; hosted grippers: "
                             f"{', '.join(cls._limits.grippers)} (GET /v1/grippers)")
        return v

    @field_validator("up")
    @classmethod
    def _up(cls, v: Optional[list[float]]) -> Optional[list[float]]:
        return None if v is None else _unit(v, "up")

    def target_indices(self, cloud: np.ndarray) -> Optional[np.ndarray]:
        """The target's indices into ``cloud`` (None without a target); raises
        ``contract.scene.SceneError`` naming the field."""
        return None if self.target is None else self.target.select(cloud)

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
    """A cloud (one object, or a scene with a `target`) plus a task."""

    # The cloud is decoded and checked (contract.wire.check_cloud) when the request is
    # made; cloud() returns it.

    model_config = ConfigDict(json_schema_extra=_request_schema)

    points: list[list[float]] | SkipJsonSchema[None] = Field(
        default=None, description="The cloud as [[x, y, z], ...], metres, in the "
                                  "sensor's frame (`up` says where gravity points).",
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
    _target: Optional[np.ndarray] = PrivateAttr(default=None)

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
        try:
            self._target = self.target_indices(arr)
        except SceneError as exc:
            raise ValueError(str(exc)) from None
        return self

    def target_points(self) -> Optional[np.ndarray]:
        """The target's point indices into :meth:`cloud`, ascending, or None."""
        return self._target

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
    width: float = Field(description="Predicted opening (m), at most 0.08 and at most "
                                     "the gripper's max_opening.")
    opening: float = Field(
        default=0.08,
        description="How far to open the hand before approaching (m): the smallest of "
                    "1, 2, 3, ... cm at which both fingers clear the cloud by 1 cm at the "
                    "grasp and on the last 10 cm of the way in, else the gripper's "
                    "max_opening. A hand opened this far does not reach across a cup's "
                    "mouth to the far rim.")
    stability: float = Field(description="S'(G), predicted probability the grasp holds: the "
                             "grasp field's S, blended with the held judgement H where the "
                             "model's card weighs it (docs/design.md §5.5).")
    affordance: float = Field(description="A(G), task affordance between the finger pads.")
    score: float = Field(description="Ranking score, best first: in the igsf mode "
                         "S' + λA + μA_c + νP_c − γθ with the model card's weights, plus "
                         "w·C (the crop judgement) where the card re-ranks by it "
                         "(docs/design.md §5.5); a baseline mode's own score.")
    contact_angle: float = Field(
        default=0.0, description="θ, degrees between the closing axis and the observed surface "
                                 "at the finger contacts (0 = head-on; 90 = nothing between "
                                 "the fingers).")
    refined: bool = Field(description="True when the refinement moved this grasp.")
    collision_free: bool = Field(description="No hand collision with the observed cloud.")
    inside: bool = Field(description="Grasp centre inside the cloud's convex hull.")
    base_transform: list[list[float]] = Field(
        description="4x4 transform of the gripper's base: the pose moved back by its "
                    "base_to_centre along the approach (the Panda's 0.1034 m: ACRONYM's).")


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


class Frame(BaseModel):
    up: list[float] = Field(min_length=3, max_length=3,
                            description="The unit `up` the plan used, cloud frame.")
    up_source: Literal["given", "estimated", "default"] = Field(
        description="given: the request's `up`; estimated: from the scene's dominant plane "
                    "(a `target` without `up`); default: +z.")


class GraspResponse(BaseModel):
    grasps: list[Grasp] = Field(description="Sorted best first.")
    gripper: Optional[str] = Field(default=None,
                                   description="The name of the gripper planned for.")
    frame: Optional[Frame] = Field(default=None,
                                   description="The gravity direction the plan used.")
    affordance: Optional[AffordanceMap] = None
    task: str
    model: ModelInfo
    timing_ms: Timing
    reason: Optional[str] = Field(default=None,
                                  description="Why fewer grasps than asked came back, if so.")


class ErrorResponse(BaseModel):
    detail: str
