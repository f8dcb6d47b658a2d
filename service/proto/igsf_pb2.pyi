from collections.abc import Iterable as _Iterable
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar

from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from google.protobuf.internal import containers as _containers

DESCRIPTOR: _descriptor.FileDescriptor

class PlanRequest(_message.Message):
    __slots__ = ("mode", "model", "num_grasps", "points_f32", "refine", "return_affordance", "task")
    POINTS_F32_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    NUM_GRASPS_FIELD_NUMBER: _ClassVar[int]
    REFINE_FIELD_NUMBER: _ClassVar[int]
    RETURN_AFFORDANCE_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    points_f32: bytes
    task: str
    num_grasps: int
    refine: bool
    return_affordance: bool
    model: str
    mode: str
    def __init__(self, points_f32: bytes | None = ..., task: str | None = ..., num_grasps: int | None = ..., refine: bool | None = ..., return_affordance: bool | None = ..., model: str | None = ..., mode: str | None = ...) -> None: ...

class Grasp(_message.Message):
    __slots__ = ("affordance", "base_transform", "collision_free", "inside", "pose", "refined", "score", "stability", "width")
    POSE_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    STABILITY_FIELD_NUMBER: _ClassVar[int]
    AFFORDANCE_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    REFINED_FIELD_NUMBER: _ClassVar[int]
    COLLISION_FREE_FIELD_NUMBER: _ClassVar[int]
    INSIDE_FIELD_NUMBER: _ClassVar[int]
    BASE_TRANSFORM_FIELD_NUMBER: _ClassVar[int]
    pose: _containers.RepeatedScalarFieldContainer[float]
    width: float
    stability: float
    affordance: float
    score: float
    refined: bool
    collision_free: bool
    inside: bool
    base_transform: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, pose: _Iterable[float] | None = ..., width: float | None = ..., stability: float | None = ..., affordance: float | None = ..., score: float | None = ..., refined: bool | None = ..., collision_free: bool | None = ..., inside: bool | None = ..., base_transform: _Iterable[float] | None = ...) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("name", "sha256", "version")
    NAME_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    SHA256_FIELD_NUMBER: _ClassVar[int]
    name: str
    version: str
    sha256: str
    def __init__(self, name: str | None = ..., version: str | None = ..., sha256: str | None = ...) -> None: ...

class Timing(_message.Message):
    __slots__ = ("inference_ms", "preprocess_ms", "refine_ms", "total_ms")
    PREPROCESS_MS_FIELD_NUMBER: _ClassVar[int]
    INFERENCE_MS_FIELD_NUMBER: _ClassVar[int]
    REFINE_MS_FIELD_NUMBER: _ClassVar[int]
    TOTAL_MS_FIELD_NUMBER: _ClassVar[int]
    preprocess_ms: float
    inference_ms: float
    refine_ms: float
    total_ms: float
    def __init__(self, preprocess_ms: float | None = ..., inference_ms: float | None = ..., refine_ms: float | None = ..., total_ms: float | None = ...) -> None: ...

class PlanResponse(_message.Message):
    __slots__ = ("affordance_points_f32", "grasps", "model", "reason", "task", "task_map_f32", "timing")
    GRASPS_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    TIMING_FIELD_NUMBER: _ClassVar[int]
    AFFORDANCE_POINTS_F32_FIELD_NUMBER: _ClassVar[int]
    TASK_MAP_F32_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    grasps: _containers.RepeatedCompositeFieldContainer[Grasp]
    task: str
    model: ModelInfo
    timing: Timing
    affordance_points_f32: bytes
    task_map_f32: bytes
    reason: str
    def __init__(self, grasps: _Iterable[Grasp | _Mapping] | None = ..., task: str | None = ..., model: ModelInfo | _Mapping | None = ..., timing: Timing | _Mapping | None = ..., affordance_points_f32: bytes | None = ..., task_map_f32: bytes | None = ..., reason: str | None = ...) -> None: ...
