from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class TargetBox(_message.Message):
    __slots__ = ("center", "size", "quat")
    CENTER_FIELD_NUMBER: _ClassVar[int]
    SIZE_FIELD_NUMBER: _ClassVar[int]
    QUAT_FIELD_NUMBER: _ClassVar[int]
    center: _containers.RepeatedScalarFieldContainer[float]
    size: _containers.RepeatedScalarFieldContainer[float]
    quat: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, center: _Optional[_Iterable[float]] = ..., size: _Optional[_Iterable[float]] = ..., quat: _Optional[_Iterable[float]] = ...) -> None: ...

class TargetIndices(_message.Message):
    __slots__ = ("values",)
    VALUES_FIELD_NUMBER: _ClassVar[int]
    values: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, values: _Optional[_Iterable[int]] = ...) -> None: ...

class Target(_message.Message):
    __slots__ = ("indices", "mask", "box")
    INDICES_FIELD_NUMBER: _ClassVar[int]
    MASK_FIELD_NUMBER: _ClassVar[int]
    BOX_FIELD_NUMBER: _ClassVar[int]
    indices: TargetIndices
    mask: bytes
    box: TargetBox
    def __init__(self, indices: _Optional[_Union[TargetIndices, _Mapping]] = ..., mask: _Optional[bytes] = ..., box: _Optional[_Union[TargetBox, _Mapping]] = ...) -> None: ...

class Approach(_message.Message):
    __slots__ = ("direction", "max_angle_deg")
    DIRECTION_FIELD_NUMBER: _ClassVar[int]
    MAX_ANGLE_DEG_FIELD_NUMBER: _ClassVar[int]
    direction: _containers.RepeatedScalarFieldContainer[float]
    max_angle_deg: float
    def __init__(self, direction: _Optional[_Iterable[float]] = ..., max_angle_deg: _Optional[float] = ...) -> None: ...

class Reach(_message.Message):
    __slots__ = ("robot", "base_position", "base_quat")
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    BASE_POSITION_FIELD_NUMBER: _ClassVar[int]
    BASE_QUAT_FIELD_NUMBER: _ClassVar[int]
    robot: str
    base_position: _containers.RepeatedScalarFieldContainer[float]
    base_quat: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, robot: _Optional[str] = ..., base_position: _Optional[_Iterable[float]] = ..., base_quat: _Optional[_Iterable[float]] = ...) -> None: ...

class PlanRequest(_message.Message):
    __slots__ = ("points_f32", "task", "num_grasps", "refine", "return_affordance", "model", "mode", "up", "target", "approach", "gripper", "reach")
    POINTS_F32_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    NUM_GRASPS_FIELD_NUMBER: _ClassVar[int]
    REFINE_FIELD_NUMBER: _ClassVar[int]
    RETURN_AFFORDANCE_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    UP_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    APPROACH_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_FIELD_NUMBER: _ClassVar[int]
    REACH_FIELD_NUMBER: _ClassVar[int]
    points_f32: bytes
    task: str
    num_grasps: int
    refine: bool
    return_affordance: bool
    model: str
    mode: str
    up: _containers.RepeatedScalarFieldContainer[float]
    target: Target
    approach: Approach
    gripper: str
    reach: Reach
    def __init__(self, points_f32: _Optional[bytes] = ..., task: _Optional[str] = ..., num_grasps: _Optional[int] = ..., refine: _Optional[bool] = ..., return_affordance: _Optional[bool] = ..., model: _Optional[str] = ..., mode: _Optional[str] = ..., up: _Optional[_Iterable[float]] = ..., target: _Optional[_Union[Target, _Mapping]] = ..., approach: _Optional[_Union[Approach, _Mapping]] = ..., gripper: _Optional[str] = ..., reach: _Optional[_Union[Reach, _Mapping]] = ...) -> None: ...

class Frame(_message.Message):
    __slots__ = ("up", "up_source")
    UP_FIELD_NUMBER: _ClassVar[int]
    UP_SOURCE_FIELD_NUMBER: _ClassVar[int]
    up: _containers.RepeatedScalarFieldContainer[float]
    up_source: str
    def __init__(self, up: _Optional[_Iterable[float]] = ..., up_source: _Optional[str] = ...) -> None: ...

class Grasp(_message.Message):
    __slots__ = ("pose", "width", "stability", "affordance", "score", "refined", "collision_free", "inside", "base_transform", "contact_angle", "opening")
    POSE_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    STABILITY_FIELD_NUMBER: _ClassVar[int]
    AFFORDANCE_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    REFINED_FIELD_NUMBER: _ClassVar[int]
    COLLISION_FREE_FIELD_NUMBER: _ClassVar[int]
    INSIDE_FIELD_NUMBER: _ClassVar[int]
    BASE_TRANSFORM_FIELD_NUMBER: _ClassVar[int]
    CONTACT_ANGLE_FIELD_NUMBER: _ClassVar[int]
    OPENING_FIELD_NUMBER: _ClassVar[int]
    pose: _containers.RepeatedScalarFieldContainer[float]
    width: float
    stability: float
    affordance: float
    score: float
    refined: bool
    collision_free: bool
    inside: bool
    base_transform: _containers.RepeatedScalarFieldContainer[float]
    contact_angle: float
    opening: float
    def __init__(self, pose: _Optional[_Iterable[float]] = ..., width: _Optional[float] = ..., stability: _Optional[float] = ..., affordance: _Optional[float] = ..., score: _Optional[float] = ..., refined: _Optional[bool] = ..., collision_free: _Optional[bool] = ..., inside: _Optional[bool] = ..., base_transform: _Optional[_Iterable[float]] = ..., contact_angle: _Optional[float] = ..., opening: _Optional[float] = ...) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("name", "version", "sha256")
    NAME_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    SHA256_FIELD_NUMBER: _ClassVar[int]
    name: str
    version: str
    sha256: str
    def __init__(self, name: _Optional[str] = ..., version: _Optional[str] = ..., sha256: _Optional[str] = ...) -> None: ...

class Timing(_message.Message):
    __slots__ = ("preprocess_ms", "inference_ms", "refine_ms", "total_ms")
    PREPROCESS_MS_FIELD_NUMBER: _ClassVar[int]
    INFERENCE_MS_FIELD_NUMBER: _ClassVar[int]
    REFINE_MS_FIELD_NUMBER: _ClassVar[int]
    TOTAL_MS_FIELD_NUMBER: _ClassVar[int]
    preprocess_ms: float
    inference_ms: float
    refine_ms: float
    total_ms: float
    def __init__(self, preprocess_ms: _Optional[float] = ..., inference_ms: _Optional[float] = ..., refine_ms: _Optional[float] = ..., total_ms: _Optional[float] = ...) -> None: ...

class PlanResponse(_message.Message):
    __slots__ = ("grasps", "task", "model", "timing", "affordance_points_f32", "task_map_f32", "reason", "frame", "gripper")
    GRASPS_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    TIMING_FIELD_NUMBER: _ClassVar[int]
    AFFORDANCE_POINTS_F32_FIELD_NUMBER: _ClassVar[int]
    TASK_MAP_F32_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_FIELD_NUMBER: _ClassVar[int]
    grasps: _containers.RepeatedCompositeFieldContainer[Grasp]
    task: str
    model: ModelInfo
    timing: Timing
    affordance_points_f32: bytes
    task_map_f32: bytes
    reason: str
    frame: Frame
    gripper: str
    def __init__(self, grasps: _Optional[_Iterable[_Union[Grasp, _Mapping]]] = ..., task: _Optional[str] = ..., model: _Optional[_Union[ModelInfo, _Mapping]] = ..., timing: _Optional[_Union[Timing, _Mapping]] = ..., affordance_points_f32: _Optional[bytes] = ..., task_map_f32: _Optional[bytes] = ..., reason: _Optional[str] = ..., frame: _Optional[_Union[Frame, _Mapping]] = ..., gripper: _Optional[str] = ...) -> None: ...
