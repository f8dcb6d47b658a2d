"""A small client for the IGSF grasp service. Depends on httpx, numpy and pydantic only."""
from .http import AsyncGraspClient, GraspClient, GraspServiceError, PlanResult
from .schemas import Grasp, GraspRequest, GraspResponse

__all__ = ["AsyncGraspClient", "GraspClient", "GraspServiceError", "PlanResult", "Grasp",
           "GraspRequest", "GraspResponse"]
