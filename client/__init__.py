"""A small client for the IGSF grasp service. Depends on httpx, numpy, pydantic and the
``contract`` package only (never torch, the service or the model)."""
from contract.schemas import Grasp, GraspRequest, GraspResponse

from .http import AsyncGraspClient, GraspClient, GraspServiceError, PlanResult

__all__ = ["AsyncGraspClient", "GraspClient", "GraspServiceError", "PlanResult", "Grasp",
           "GraspRequest", "GraspResponse"]
