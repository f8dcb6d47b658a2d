"""The planner over gRPC (``service/proto/igsf.proto``), on the same event loop, batcher
and validation as HTTP, plus the standard ``grpc.health.v1`` service.

Status codes: 422 → INVALID_ARGUMENT, 401 → UNAUTHENTICATED, 503 → RESOURCE_EXHAUSTED
(or UNAVAILABLE while starting), 504 → DEADLINE_EXCEEDED. Send the API key as the
``x-api-key`` metadata entry.
"""
from __future__ import annotations

import grpc
import numpy as np
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_health.v1._async import HealthServicer
from pydantic import ValidationError

from client.schemas import GraspRequest

from .core import ApiError, PlanService
from .proto import igsf_pb2, igsf_pb2_grpc

SERVICE_NAME = "igsf.v1.GraspPlanner"
_CODES = {
    401: grpc.StatusCode.UNAUTHENTICATED,
    413: grpc.StatusCode.RESOURCE_EXHAUSTED,
    422: grpc.StatusCode.INVALID_ARGUMENT,
    503: grpc.StatusCode.RESOURCE_EXHAUSTED,
    504: grpc.StatusCode.DEADLINE_EXCEEDED,
}


def request_from_proto(msg: igsf_pb2.PlanRequest) -> GraspRequest:
    """The shared schema from a proto request; raises ApiError(422) with the reason."""
    if len(msg.points_f32) % 12:
        raise ApiError(422, f"points_f32: {len(msg.points_f32)} bytes is not a multiple of 12 "
                            "(3 little-endian float32 per point)")
    fields = {
        "points_b64": GraspRequest.encode_points(
            np.frombuffer(msg.points_f32, dtype="<f4").reshape(-1, 3)),
        "task": msg.task,
        "num_grasps": msg.num_grasps or 10,
        "refine": msg.refine if msg.HasField("refine") else True,
        "return_affordance": (msg.return_affordance if msg.HasField("return_affordance")
                              else True),
        "model": msg.model or None,
        "mode": msg.mode or None,
    }
    try:
        return GraspRequest(**fields)
    except ValidationError as exc:
        detail = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
        raise ApiError(422, detail) from None


def response_to_proto(resp) -> igsf_pb2.PlanResponse:
    out = igsf_pb2.PlanResponse(task=resp.task, reason=resp.reason or "")
    for g in resp.grasps:
        out.grasps.add(pose=g.pose, width=g.width, stability=g.stability,
                       affordance=g.affordance, score=g.score, refined=g.refined,
                       collision_free=g.collision_free, inside=g.inside,
                       contact_angle=g.contact_angle,
                       base_transform=np.asarray(g.base_transform).ravel().tolist())
    out.model.CopyFrom(igsf_pb2.ModelInfo(**resp.model.model_dump()))
    t = resp.timing_ms
    out.timing.CopyFrom(igsf_pb2.Timing(preprocess_ms=t.preprocess, inference_ms=t.inference,
                                        refine_ms=t.refine, total_ms=t.total))
    if resp.affordance is not None:
        out.affordance_points_f32 = np.asarray(resp.affordance.points, "<f4").tobytes()
        out.task_map_f32 = np.asarray(resp.affordance.task, "<f4").tobytes()
    return out


class GraspPlannerServicer(igsf_pb2_grpc.GraspPlannerServicer):
    def __init__(self, svc: PlanService):
        self.svc = svc

    async def Plan(self, request, context):  # noqa: N802 (gRPC method name)
        try:
            meta = dict(context.invocation_metadata() or ())
            self.svc.check_key(meta.get("x-api-key"))
            resp = await self.svc.plan(request_from_proto(request))
        except ApiError as exc:
            code = _CODES.get(exc.status, grpc.StatusCode.INTERNAL)
            if exc.status == 503 and not self.svc.ready:
                code = grpc.StatusCode.UNAVAILABLE
            await context.abort(code, exc.detail)
        return response_to_proto(resp)


async def start_grpc(svc: PlanService, host: str, port: int) -> grpc.aio.Server:
    """Start the gRPC server on ``host:port`` (port 0 picks a free one: see
    ``server.bound_port``)."""
    server = grpc.aio.server(options=[("grpc.max_receive_message_length",
                                       svc.settings.max_body_bytes)])
    igsf_pb2_grpc.add_GraspPlannerServicer_to_server(GraspPlannerServicer(svc), server)
    health = HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health, server)
    bound = server.add_insecure_port(f"{host}:{port}")
    await server.start()
    for name in ("", SERVICE_NAME):
        await health.set(name, health_pb2.HealthCheckResponse.SERVING)
    server.bound_port = bound
    return server
