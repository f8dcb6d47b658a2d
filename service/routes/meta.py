"""Probes and what the service hosts: ``/healthz``, ``/readyz``, ``/v1/models``,
``/v1/tasks``, ``/v1/grippers``, ``/metrics``."""
from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import PlainTextResponse, Response

from contract.schemas import ErrorResponse

from ..deps import PlanServiceDep
from ..errors import error_response

#: The answers a route of the API may give besides 200.
AUTH_ERRORS = {code: {"model": ErrorResponse} for code in (401, 413, 415, 422, 503, 504)}

router = APIRouter()


@router.get("/healthz", summary="Liveness")
async def healthz() -> dict:
    return {"status": "ok"}


@router.get("/readyz", summary="Readiness: weights loaded",
            responses={503: {"model": ErrorResponse}})
async def readyz(request: Request):
    svc = getattr(request.app.state, "service", None)
    if svc is None or not svc.ready:
        return error_response(503, "not ready", {"Retry-After": "1"})
    return {"status": "ready", "models": sorted(svc.planners)}


@router.get("/v1/models", summary="Hosted models", responses=AUTH_ERRORS)
async def models(svc: PlanServiceDep) -> dict:
    """The default model's name and, per hosted model, its name, version, sha256,
    config, points, grasp-field queries, device, modes and tasks."""
    return {"default": svc.limits.default_model,
            "models": {n: p.describe() for n, p in svc.planners.items()}}


@router.get("/v1/tasks", summary="Tasks of the loaded ontology", responses=AUTH_ERRORS)
async def tasks(svc: PlanServiceDep) -> dict:
    """Each task's target regions, in the ontology's order of preference."""
    return {"tasks": svc.default.task_targets()}


@router.get("/v1/grippers", summary="Hosted grippers", responses=AUTH_ERRORS)
async def grippers(svc: PlanServiceDep) -> dict:
    """The default gripper's name and, per hosted gripper (the built-in ones and those of
    ``IGSF_GRIPPERS``), its dimensions in metres: max_opening, finger_length,
    finger_width, finger_thickness, palm [x, y, z], base_to_centre, mesh and source
    (docs/design.md §2.1)."""
    from contract.gripper import DEFAULT_GRIPPER

    return {"default": DEFAULT_GRIPPER,
            "grippers": {n: d.summary() for n, d in svc.grippers.items()}}


@router.get("/metrics", summary="Prometheus metrics", response_class=PlainTextResponse)
async def prometheus(request: Request) -> Response:
    return Response(request.app.state.metrics.render(), media_type="text/plain; version=0.0.4")
