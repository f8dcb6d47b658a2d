"""The HTTP contract (DESIGN §9), defined once and shared by the service and the client.

Only pydantic and numpy here: the client package must never need torch.

Shapes and frames: every pose is ``[x, y, z, qw, qx, qy, qz]`` (metres, scalar-first unit
quaternion, ``qw >= 0``) in the frame of the cloud the client sent; ``base_transform`` is
the 4x4 hand-base (ACRONYM) transform of the same grasp.
"""
from __future__ import annotations

import base64
import binascii
from typing import Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from pydantic.json_schema import SkipJsonSchema

MIN_POINTS = 64
MAX_GRASPS = 100
#: Largest coordinate magnitude accepted (m); anything beyond is a unit or sensor error.
MAX_COORD = 1000.0


def _example_cloud() -> np.ndarray:
    """96 points on a 6 cm x 6 cm x 10 cm box: a tiny valid cloud for the schema example."""
    g = np.linspace(-0.03, 0.03, 4)
    z = np.linspace(0.0, 0.1, 6)
    side = np.array([(x, -0.03, h) for x in g for h in z] + [(x, 0.03, h) for x in g for h in z]
                    + [(-0.03, y, h) for y in g for h in z] + [(0.03, y, h) for y in g for h in z])
    return side.astype(np.float32)


_EXAMPLE_B64 = base64.b64encode(np.ascontiguousarray(_example_cloud(), "<f4").tobytes()).decode()


class GraspRequest(BaseModel):
    """A cloud of one object plus a task."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "oneOf": [{"required": ["points"]}, {"required": ["points_b64"]}],
            "examples": [{"points_b64": _EXAMPLE_B64, "task": "handover", "num_grasps": 5}],
        },
    )

    points: list[list[float]] | SkipJsonSchema[None] = Field(
        default=None, description="The cloud as [[x, y, z], ...], metres, any frame.",
        json_schema_extra={"items": {"type": "array", "minItems": 3, "maxItems": 3,
                                     "items": {"type": "number", "minimum": -MAX_COORD,
                                               "maximum": MAX_COORD}}},
    )
    points_b64: str | SkipJsonSchema[None] = Field(
        default=None,
        description="Instead of `points`: base64 of little-endian float32, shape (M, 3).",
    )
    task: str = Field(description="A task of the loaded ontology (GET /v1/tasks).")
    num_grasps: int = Field(default=10, ge=1, le=MAX_GRASPS,
                            description="How many ranked grasps to return.")
    refine: bool = Field(default=True, description="Apply the deterministic refinement.")
    return_affordance: bool = Field(default=True, description="Include the per-point maps.")
    model: str | SkipJsonSchema[None] = Field(
        default=None, description="A hosted model (GET /v1/models).")
    mode: str | SkipJsonSchema[None] = Field(
        default=None,
        description="Planner mode: igsf (default), stability_only, affordance_only, random.",
    )

    @model_validator(mode="after")
    def _one_cloud(self) -> "GraspRequest":
        if (self.points is None) == (self.points_b64 is None):
            raise ValueError("give exactly one of `points` or `points_b64`")
        return self

    def cloud(self) -> np.ndarray:
        """The cloud as ``(M, 3) float32``; raises ``ValueError`` with a readable reason."""
        if self.points_b64 is not None:
            try:
                raw = base64.b64decode(self.points_b64, validate=True)
            except (binascii.Error, ValueError):
                raise ValueError("points_b64 is not valid base64") from None
            if len(raw) % 12:
                raise ValueError(
                    f"points_b64 decodes to {len(raw)} bytes, not a multiple of 12 "
                    "(3 little-endian float32 per point)"
                )
            arr = np.frombuffer(raw, dtype="<f4").reshape(-1, 3).astype(np.float32)
        else:
            rows = self.points or []
            bad = next((i for i, r in enumerate(rows) if len(r) != 3), None)
            if bad is not None:
                raise ValueError(f"points[{bad}] has {len(rows[bad])} values, expected 3 (x, y, z)")
            arr = np.asarray(rows, dtype=np.float32).reshape(-1, 3)
        if not np.isfinite(arr).all():
            raise ValueError("the cloud contains NaN or Inf; drop invalid depth pixels first")
        if len(arr) and np.abs(arr).max() > MAX_COORD:
            raise ValueError(f"coordinates beyond ±{MAX_COORD:g} m; send metres")
        if len(arr) < MIN_POINTS:
            raise ValueError(f"the cloud has {len(arr)} points, at least {MIN_POINTS} are needed")
        return arr

    @staticmethod
    def encode_points(points: np.ndarray) -> str:
        """base64 of ``points (M, 3)`` as little-endian float32."""
        arr = np.ascontiguousarray(np.asarray(points, dtype="<f4").reshape(-1, 3))
        return base64.b64encode(arr.tobytes()).decode("ascii")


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
