"""The planner over gRPC (``contract/proto/igsf.proto``), on the same event loop, batcher
and validation as HTTP, plus the standard ``grpc.health.v1`` service.

The cloud arrives as raw little-endian float32 bytes and becomes an ``(M, 3)`` array
directly (``contract.wire``); the other fields are validated by the same contract model
as HTTP's (``PlanService.options_model``). The answer is encoded from the planner's
arrays, float32 on the wire.

Status codes: 422 → INVALID_ARGUMENT, 401 → UNAUTHENTICATED, 503 → RESOURCE_EXHAUSTED
(or UNAVAILABLE while starting), 504 → DEADLINE_EXCEEDED. Send the API key as the
``x-api-key`` metadata entry.
"""
from __future__ import annotations

import base64
from typing import Optional

import grpc
import numpy as np
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_health.v1._async import HealthServicer
from pydantic import ValidationError

from contract.limits import DEFAULT_NUM_GRASPS
from contract.proto import igsf_pb2, igsf_pb2_grpc
from contract.scene import SceneError
from contract.schemas import GraspOptions
from contract.wire import CloudError, check_cloud, points_from_bytes

from .core import Planned, PlanService
from .errors import ApiError, validation_error
from .responses import affordance_arrays

SERVICE_NAME = "igsf.v1.GraspPlanner"
_CODES = {
    401: grpc.StatusCode.UNAUTHENTICATED,
    413: grpc.StatusCode.RESOURCE_EXHAUSTED,
    422: grpc.StatusCode.INVALID_ARGUMENT,
    503: grpc.StatusCode.RESOURCE_EXHAUSTED,
    504: grpc.StatusCode.DEADLINE_EXCEEDED,
}


def request_from_proto(msg: igsf_pb2.PlanRequest, svc: PlanService
                       ) -> tuple[GraspOptions, np.ndarray, Optional[np.ndarray]]:
    """The validated options, the ``(M, 3) float32`` cloud and the target's point indices
    (None without a target) of a proto request; raises
    ``ApiError(422)`` naming the field. Proto defaults: ``num_grasps`` 0 and unset
    ``refine`` / ``return_affordance`` mean the contract's defaults, "" model or mode
    the server's, "" gripper the default (panda)."""
    fields = {
        "task": msg.task,
        "num_grasps": msg.num_grasps or DEFAULT_NUM_GRASPS,
        "refine": msg.refine if msg.HasField("refine") else True,
        "return_affordance": (msg.return_affordance if msg.HasField("return_affordance")
                              else True),
        "model": msg.model or None,
        "mode": msg.mode or None,
        "up": list(msg.up) or None,
        "target": _target_fields(msg.target) if msg.HasField("target") else None,
        "approach": ({"direction": list(msg.approach.direction),
                      "max_angle_deg": msg.approach.max_angle_deg}
                     if msg.HasField("approach") else None),
        "reach": ({"robot": msg.reach.robot,
                   "base": {"position": list(msg.reach.base_position),
                            **({"quat": list(msg.reach.base_quat)}
                               if msg.reach.base_quat else {})}}
                  if msg.HasField("reach") else None),
        **({"gripper": msg.gripper} if msg.gripper else {}),
    }
    try:
        opts = svc.options_model(**fields)
    except ValidationError as exc:
        raise validation_error(exc) from None
    try:
        cloud = check_cloud(points_from_bytes(msg.points_f32), svc.limits.max_points)
    except CloudError as exc:
        raise ApiError(422, f"points_f32: {exc}") from None
    try:
        target = opts.target_indices(cloud)
    except SceneError as exc:
        raise ApiError(422, str(exc)) from None
    return opts, cloud, target


def _target_fields(t: igsf_pb2.Target) -> dict:
    """A proto ``Target`` as the contract's JSON fields (the mask's raw bytes as base64),
    so that both transports validate it with the same model."""
    which = t.WhichOneof("selection")
    if which == "indices":
        return {"indices": [int(i) for i in t.indices.values]}
    if which == "mask":
        return {"mask_b64": base64.b64encode(t.mask).decode()}
    if which == "box":
        box = {"center": list(t.box.center), "size": list(t.box.size)}
        if len(t.box.quat):
            box["quat"] = list(t.box.quat)
        return {"box": box}
    return {}


def response_to_proto(planned: Planned) -> igsf_pb2.PlanResponse:
    """The planner's arrays as a proto answer: grasps best first, float32 fields."""
    out = planned.output
    msg = igsf_pb2.PlanResponse(task=planned.task, reason=out.reason or "",
                                gripper=planned.gripper,
                                model=igsf_pb2.ModelInfo(**planned.model),
                                frame=igsf_pb2.Frame(up=np.asarray(out.up, np.float64),
                                                     up_source=out.up_source))
    poses = np.asarray(out.poses, dtype=np.float64)
    transforms = np.asarray(out.base_transforms, dtype=np.float64).reshape(-1, 16)
    for i in range(len(poses)):
        msg.grasps.add(pose=poses[i], width=float(out.widths[i]),
                       opening=float(out.openings[i]),
                       stability=float(out.stability[i]), affordance=float(out.affordance[i]),
                       score=float(out.scores[i]), refined=bool(out.refined[i]),
                       collision_free=bool(out.collision_free[i]), inside=bool(out.inside[i]),
                       contact_angle=float(out.contact_angles[i]), base_transform=transforms[i])
    t = out.timings
    msg.timing.CopyFrom(igsf_pb2.Timing(
        preprocess_ms=t.get("preprocess", 0.0), inference_ms=t.get("inference", 0.0),
        refine_ms=t.get("refine", 0.0), total_ms=planned.total_ms))
    maps = affordance_arrays(planned)
    if maps is not None:  # per-region maps do not travel over gRPC
        msg.affordance_points_f32 = np.ascontiguousarray(maps[0], dtype="<f4").tobytes()
        msg.task_map_f32 = np.ascontiguousarray(maps[1], dtype="<f4").tobytes()
    return msg


class GraspPlannerServicer(igsf_pb2_grpc.GraspPlannerServicer):
    def __init__(self, svc: PlanService):
        self.svc = svc

    async def Plan(self, request, context):  # noqa: N802 (gRPC method name)
        try:
            meta = dict(context.invocation_metadata() or ())
            self.svc.check_key(meta.get("x-api-key"))
            opts, cloud, target = request_from_proto(request, self.svc)
            planned = await self.svc.plan(opts, cloud, target)
        except ApiError as exc:
            code = _CODES.get(exc.status, grpc.StatusCode.INTERNAL)
            if exc.status == 503 and not self.svc.ready:
                code = grpc.StatusCode.UNAVAILABLE
            await context.abort(code, exc.detail)
        return response_to_proto(planned)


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
