"""The HTTP schemas, kept under their first import path: they live in
:mod:`contract.schemas` (``from contract import GraspRequest``)."""
from contract.schemas import (  # noqa: F401
    AffordanceMap, ErrorResponse, Grasp, GraspRequest, GraspResponse, ModelInfo, Timing,
)
from contract.limits import MAX_COORD, MAX_GRASPS, MIN_POINTS  # noqa: F401

__all__ = ["AffordanceMap", "ErrorResponse", "Grasp", "GraspRequest", "GraspResponse",
           "ModelInfo", "Timing", "MAX_COORD", "MAX_GRASPS", "MIN_POINTS"]
