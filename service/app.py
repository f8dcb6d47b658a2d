"""The FastAPI app (docs/design.md §9), built by :func:`create_app`.

The routes live in routers (``service/routes/``, ``service/viewer.py``); the planners are
loaded once, in the lifespan, by the app's :class:`~service.core.PlanService`, which the
handlers reach through ``app.state`` (``service/deps.py``). Errors are JSON
(``service/errors.py``).
"""
from __future__ import annotations

import time
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request

from . import errors
from .core import PlanService
from .metrics import Metrics
from .routes import grasp, meta
from .settings import Settings, get_settings
from .viewer import router as viewer_router

API_VERSION = "1"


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
            return await errors.error_response(
                413, f"body of {length} bytes exceeds the limit of {self.max_bytes} bytes",
            )(scope, receive, send)
        if scope["path"] in grasp.GRASP_PATHS:
            ctype = headers.get("content-type", "").split(";")[0].strip().lower()
            if ctype != "application/json":
                return await errors.error_response(
                    415, f"content type {ctype or '(none)'!r} is not supported; send "
                         "application/json")(scope, receive, send)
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
            await errors.error_response(413, f"body exceeds the limit of {self.max_bytes} "
                                             "bytes")(scope, receive, send)


class _BodyTooLarge(Exception):
    pass


def _lifespan(settings: Settings, svc: PlanService):
    """Start the plan service (loading the models) and the gRPC server; stop both."""

    @asynccontextmanager
    async def lifespan(app: FastAPI):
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

    return lifespan


def create_app(settings: Settings | None = None, planners: dict | None = None) -> FastAPI:
    """Build the app. ``planners`` (name → Planner) skips loading weights and plans in
    this process (tests); otherwise ``settings.worker_mode`` says where the models live."""
    settings = settings or get_settings()
    metrics = Metrics()
    svc = PlanService(settings, planners, metrics)
    app = FastAPI(title="IGSF grasp service", version=API_VERSION,
                  lifespan=_lifespan(settings, svc),
                  description="Task-oriented 6-DoF grasps from a partial point cloud.")
    app.state.settings = settings
    app.state.metrics = metrics
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    errors.install(app)

    @app.middleware("http")
    async def _count(request: Request, call_next):
        t0 = time.perf_counter()
        response = await call_next(request)
        path = getattr(request.scope.get("route"), "path", "unmatched")
        metrics.requests.labels(path, str(response.status_code)).inc()
        metrics.latency.labels(path).observe(time.perf_counter() - t0)
        return response

    app.include_router(grasp.router(svc.request_model))
    app.include_router(meta.router)
    app.include_router(viewer_router)
    return app
