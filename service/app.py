"""The FastAPI app (DESIGN §9). Built by ``create_app``; the planners are loaded once in
the lifespan and reach the handlers through ``app.state``.

Every failure a client can cause gets a JSON ``{"detail": "..."}`` with a 4xx code:
422 bad cloud / task / field, 413 body too large, 415 not JSON, 401 bad API key,
503 + Retry-After queue full (or a planner worker restarting), 504 deadline passed. A
failure that is the service's own (a planner bug) is a JSON 500 with its reason, and its
traceback goes to the server log.
"""
from __future__ import annotations

import time
from contextlib import asynccontextmanager

from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from client.schemas import ErrorResponse, GraspRequest, GraspResponse

from .core import ApiError, PlanService, load_planners
from .metrics import Metrics
from .settings import Settings, get_settings

API_VERSION = "1"
GRASP_ROUTES = ("/grasp", "/v1/grasp")


def _err(status: int, detail: str, headers: dict | None = None) -> JSONResponse:
    return JSONResponse({"detail": detail}, status_code=status, headers=headers)


class BodyLimitMiddleware:
    """Pure ASGI: 413 for bodies over the limit (by Content-Length or while streaming),
    415 for grasp requests that are not JSON."""

    def __init__(self, app, max_bytes: int):
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] not in ("POST", "PUT", "PATCH"):
            return await self.app(scope, receive, send)
        headers = {k.decode().lower(): v.decode() for k, v in scope.get("headers", [])}
        length = headers.get("content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            return await _err(413, f"body of {length} bytes exceeds the limit of "
                                   f"{self.max_bytes} bytes")(scope, receive, send)
        if scope["path"] in GRASP_ROUTES:
            ctype = headers.get("content-type", "").split(";")[0].strip().lower()
            if ctype != "application/json":
                return await _err(415, f"content type {ctype or '(none)'!r} is not supported; "
                                       "send application/json")(scope, receive, send)
        seen = 0

        async def limited_receive():
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > self.max_bytes:
                    raise _BodyTooLarge()
            return msg

        try:
            await self.app(scope, limited_receive, send)
        except _BodyTooLarge:
            await _err(413, f"body exceeds the limit of {self.max_bytes} bytes")(
                scope, receive, send)


class _BodyTooLarge(Exception):
    pass


def _readable_validation(exc: RequestValidationError) -> str:
    parts = []
    for e in exc.errors():
        loc = ".".join(str(x) for x in e.get("loc", ()) if x != "body") or "body"
        msg = e.get("msg", "invalid")
        parts.append(f"{loc}: {msg}")
    return "; ".join(parts) or "invalid request"


def create_app(settings: Settings | None = None, planners: dict | None = None) -> FastAPI:
    """Build the app. ``planners`` (name → Planner) skips loading weights and plans in
    this process (tests); otherwise ``settings.worker_mode`` says where the models live."""
    settings = settings or get_settings()
    metrics = Metrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        if planners is None and settings.worker_mode == "process":
            loaded = None  # the worker processes load the models
        else:
            if settings.torch_threads:
                import torch

                torch.set_num_threads(settings.torch_threads)
            loaded = planners if planners is not None else load_planners(settings)
        svc = PlanService(settings, loaded, metrics)
        await svc.start()
        app.state.service = svc
        grpc_server = None
        if settings.grpc_port:
            from .grpc_server import start_grpc

            grpc_server = await start_grpc(svc, settings.host, settings.grpc_port)
        yield
        if grpc_server is not None:
            await grpc_server.stop(grace=5.0)
        await svc.stop()

    app = FastAPI(title="IGSF grasp service", version=API_VERSION, lifespan=lifespan,
                  description="Task-oriented 6-DoF grasps from a partial point cloud.")
    app.state.settings = settings
    app.state.metrics = metrics
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError):
        return _err(exc.status, exc.detail, exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        return _err(422, _readable_validation(exc))

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        if exc.status_code == 400:  # undecodable body: the same 422 as malformed JSON
            return _err(422, "body: could not be parsed as UTF-8 JSON")
        return _err(exc.status_code, str(exc.detail), getattr(exc, "headers", None))

    @app.middleware("http")
    async def _count(request: Request, call_next):
        t0 = time.perf_counter()
        response = await call_next(request)
        route = request.scope.get("route")
        path = getattr(route, "path", "unmatched")
        metrics.requests.labels(path, str(response.status_code)).inc()
        metrics.latency.labels(path).observe(time.perf_counter() - t0)
        return response

    def service(request: Request) -> PlanService:
        svc = getattr(request.app.state, "service", None)
        if svc is None:
            raise ApiError(503, "the service is starting; retry shortly", {"Retry-After": "1"})
        return svc

    def authorised(request: Request, svc: PlanService = Depends(service)) -> PlanService:
        given = request.headers.get("x-api-key")
        auth = request.headers.get("authorization", "")
        if given is None and auth.lower().startswith("bearer "):
            given = auth[7:]
        svc.check_key(given)
        return svc

    errors = {code: {"model": ErrorResponse} for code in (401, 413, 415, 422, 503, 504)}

    async def plan(req: GraspRequest, svc: PlanService = Depends(authorised)) -> GraspResponse:
        return await svc.plan(req)

    # 500 only for a planner failure (logged with its traceback), with a JSON detail too
    plan_errors = {**errors, 500: {"model": ErrorResponse}}
    for path in GRASP_ROUTES:
        app.post(path, response_model=GraspResponse, responses=plan_errors,
                 summary="Plan task-oriented grasps for one object cloud")(plan)

    @app.get("/healthz", summary="Liveness")
    async def healthz() -> dict:
        return {"status": "ok"}

    @app.get("/readyz", summary="Readiness: weights loaded",
             responses={503: {"model": ErrorResponse}})
    async def readyz(request: Request):
        svc = getattr(request.app.state, "service", None)
        if svc is None or not svc.ready:
            return _err(503, "not ready", {"Retry-After": "1"})
        return {"status": "ready", "models": sorted(svc.planners)}

    @app.get("/v1/models", summary="Hosted models", responses=errors)
    async def models(svc: PlanService = Depends(authorised)) -> dict:
        return {"default": settings.default_model,
                "models": {n: p.describe() for n, p in svc.planners.items()}}

    app.get("/v1/model", include_in_schema=False)(models)

    @app.get("/v1/tasks", summary="Tasks of the loaded ontology", responses=errors)
    async def tasks(svc: PlanService = Depends(authorised)) -> dict:
        return {"tasks": svc.default.task_targets()}

    @app.get("/metrics", summary="Prometheus metrics", response_class=PlainTextResponse)
    async def prometheus() -> Response:
        return Response(metrics.render(), media_type="text/plain; version=0.0.4")

    from .viewer import router as viewer_router
    app.include_router(viewer_router)
    return app
