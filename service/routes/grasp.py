"""``POST /v1/grasp``: plan task-oriented grasps for one object cloud.

``POST /grasp`` is the same operation under the path of the original product contract,
which the robot clients written against it still call; it is documented in the schema as
deprecated and answers exactly like ``/v1/grasp``.
"""
# No `from __future__ import annotations`: the handler's body type is a local of
# router(), and FastAPI reads the annotation as an object.
from typing import Annotated

from fastapi import APIRouter, Body

from contract.schemas import ErrorResponse, GraspRequest, GraspResponse

from ..deps import PlanServiceDep
from ..responses import to_response
from .meta import AUTH_ERRORS

GRASP_PATH = "/v1/grasp"
LEGACY_GRASP_PATH = "/grasp"
#: Paths whose body must be JSON (``service.app.BodyLimitMiddleware`` answers 415).
GRASP_PATHS = (GRASP_PATH, LEGACY_GRASP_PATH)

#: 500 only for a planner failure (logged with its traceback), with a JSON detail too.
PLAN_ERRORS = {**AUTH_ERRORS, 500: {"model": ErrorResponse}}
SUMMARY = "Plan task-oriented grasps for one object cloud"
LEGACY_DESCRIPTION = (
    "The same operation as `POST /v1/grasp`, under the path of the original product "
    "contract. It is kept because robot clients written against that contract POST "
    "`/grasp`; new clients use `/v1/grasp`.")


def router(request_model: type[GraspRequest]) -> APIRouter:
    """The grasp routes, their body validated by ``request_model`` (the contract's
    ``GraspRequest`` limited to this server: ``PlanService.request_model``)."""
    r = APIRouter()

    async def plan(req: Annotated[request_model, Body()],  # type: ignore[valid-type]
                   svc: PlanServiceDep) -> GraspResponse:
        return to_response(await svc.plan(req, req.cloud(), req.target_points()))

    r.add_api_route(GRASP_PATH, plan, methods=["POST"], response_model=GraspResponse,
                    responses=PLAN_ERRORS, summary=SUMMARY)
    r.add_api_route(LEGACY_GRASP_PATH, plan, methods=["POST"], response_model=GraspResponse,
                    responses=PLAN_ERRORS, summary=f"{SUMMARY} (alias of /v1/grasp)",
                    description=LEGACY_DESCRIPTION, deprecated=True)
    return r
