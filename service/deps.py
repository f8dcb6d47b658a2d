"""FastAPI dependencies of the routes, as ``Annotated`` aliases:

    async def tasks(svc: PlanServiceDep) -> dict: ...

``PlanServiceDep`` is the running :class:`~service.core.PlanService` after the API key
check; ``ServiceDep`` the same without the check (probes).
"""
from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from .core import PlanService
from .errors import ApiError


def get_service(request: Request) -> PlanService:
    """The app's plan service (503 while there is none)."""
    svc = getattr(request.app.state, "service", None)
    if svc is None:
        raise ApiError(503, "the service is starting; retry shortly", {"Retry-After": "1"})
    return svc


ServiceDep = Annotated[PlanService, Depends(get_service)]


def authorised(request: Request, svc: ServiceDep) -> PlanService:
    """The plan service once the request's API key (``x-api-key``, or ``Authorization:
    Bearer``) matches the configured one; 401 otherwise."""
    given = request.headers.get("x-api-key")
    auth = request.headers.get("authorization", "")
    if given is None and auth.lower().startswith("bearer "):
        given = auth[7:]
    svc.check_key(given)
    return svc


PlanServiceDep = Annotated[PlanService, Depends(authorised)]
