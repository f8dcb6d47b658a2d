"""A gRPC client of the IGSF planner (``contract/proto/igsf.proto``), returning the same
``PlanResult`` as the HTTP clients.

    from client.grpc_client import GrpcGraspClient
    with GrpcGraspClient("127.0.0.1:50051", api_key="...") as c:
        result = c.plan(points, task="handover", num_grasps=5)
        result.poses          # (K, 7) float64, [x, y, z, qw, qx, qy, qz], cloud frame
        c.health()            # "SERVING"

Needs the ``serve`` extra (grpcio, grpcio-health-checking) for the generated stubs in
``contract/proto``; they are imported when a client is made, never by ``import client``,
so the HTTP client keeps working without them.

Differences from HTTP: the wire carries float32, so values match the HTTP answer to
float32 precision; the affordance map has the points and the task map but no per-region
maps (``regions`` is empty). gRPC status codes map back to the HTTP statuses of
``GraspServiceError``: INVALID_ARGUMENT 422, UNAUTHENTICATED 401, RESOURCE_EXHAUSTED 503,
DEADLINE_EXCEEDED 504, UNAVAILABLE 503. RESOURCE_EXHAUSTED (queue full) and UNAVAILABLE
are retried with exponential backoff, like a 503 over HTTP.
"""
from __future__ import annotations

import time
from typing import Any, Optional

import numpy as np

from contract.limits import MAX_GRASPS, MIN_GRASPS
from contract.schemas import AffordanceMap, Frame, Grasp, GraspResponse, ModelInfo, Timing
from contract.wire import points_from_bytes, points_to_bytes

from .http import GraspServiceError, PlanResult, scene_fields

# Status names rather than grpc.StatusCode members: grpc is imported lazily.
HTTP_STATUS = {
    "INVALID_ARGUMENT": 422,
    "OUT_OF_RANGE": 422,
    "FAILED_PRECONDITION": 422,
    "UNAUTHENTICATED": 401,
    "PERMISSION_DENIED": 403,
    "NOT_FOUND": 404,
    "RESOURCE_EXHAUSTED": 503,
    "UNAVAILABLE": 503,
    "DEADLINE_EXCEEDED": 504,
    "UNIMPLEMENTED": 501,
}
_RETRY = ("RESOURCE_EXHAUSTED", "UNAVAILABLE")
_MAX_MESSAGE = 64 * 1024 * 1024


def _imports():
    try:
        import grpc
        from grpc_health.v1 import health_pb2, health_pb2_grpc

        from contract.proto import igsf_pb2, igsf_pb2_grpc
    except ImportError as exc:
        raise ImportError(
            f"the gRPC client needs grpcio and grpcio-health-checking for the IGSF stubs "
            f"(contract/proto): install the serve extra, `pip install -e .[serve]` ({exc})"
        ) from exc
    return grpc, health_pb2, health_pb2_grpc, igsf_pb2, igsf_pb2_grpc


class GrpcGraspClient:
    """Synchronous gRPC client over an insecure channel. Use as a context manager or call
    ``close()``.

    Parameters
    ----------
    target : ``host:port`` of the gRPC server (``igsf serve --grpc-port``)
    api_key : sent as the ``x-api-key`` metadata entry when given
    timeout : per-call deadline in seconds
    retries, backoff : retries of RESOURCE_EXHAUSTED / UNAVAILABLE, first delay in seconds
    """

    def __init__(self, target: str = "127.0.0.1:50051", *, api_key: Optional[str] = None,
                 timeout: float = 30.0, retries: int = 3, backoff: float = 0.1):
        (self._grpc, self._health_pb2, health_pb2_grpc, self._pb2,
         pb2_grpc) = _imports()
        self.target = target
        self.timeout = timeout
        self.retries = retries
        self.backoff = backoff
        self._metadata = (("x-api-key", api_key),) if api_key else ()
        self._channel = self._grpc.insecure_channel(
            target, options=[("grpc.max_receive_message_length", _MAX_MESSAGE),
                             ("grpc.max_send_message_length", _MAX_MESSAGE)])
        self._planner = pb2_grpc.GraspPlannerStub(self._channel)
        self._health = health_pb2_grpc.HealthStub(self._channel)

    def __enter__(self) -> "GrpcGraspClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        self._channel.close()

    def _call(self, method, request):
        for attempt in range(self.retries + 1):
            try:
                return method(request, timeout=self.timeout, metadata=self._metadata)
            except self._grpc.RpcError as exc:
                name = exc.code().name
                detail = exc.details() or name
                # A message over the size limit is RESOURCE_EXHAUSTED too; retrying is futile.
                futile = "larger than max" in detail
                if name not in _RETRY or futile or attempt == self.retries:
                    raise GraspServiceError(HTTP_STATUS.get(name, 500), detail,
                                            grpc_code=name) from None
            time.sleep(self.backoff * 2**attempt)
        raise AssertionError("unreachable")

    def plan(self, points: np.ndarray, task: str, num_grasps: int = 10, refine: bool = True,
             return_affordance: bool = True, model: Optional[str] = None,
             mode: Optional[str] = None, up: Any = None, target: Any = None,
             approach: Any = None, gripper: Optional[str] = None, reach: Any = None
             ) -> PlanResult:
        """Plan grasps for ``points (M, 3)`` (metres, any frame) and a task; the same
        arguments (``up``, ``target``, ``approach``, ``reach``:
        ``client.http.scene_fields``) and
        result type as ``GraspClient.plan``, except that ``gripper`` is a hosted
        gripper's name only (a description travels over HTTP)."""
        if gripper is not None and not isinstance(gripper, str):
            raise ValueError("gripper: over gRPC, give a hosted gripper's name (a "
                             "description dict travels over HTTP only)")
        pts = np.asarray(points, dtype=np.float32)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must have shape (M, 3), got {pts.shape}")
        if num_grasps < MIN_GRASPS:
            # 0 would mean "the default" on the proto wire; refuse it like HTTP does.
            raise ValueError(f"num_grasps must be {MIN_GRASPS}-{MAX_GRASPS}, got {num_grasps}")
        req = self._pb2.PlanRequest(
            points_f32=points_to_bytes(pts), task=task,
            num_grasps=int(num_grasps), refine=bool(refine),
            return_affordance=bool(return_affordance), model=model or "", mode=mode or "",
            gripper=gripper or "")
        self._scene(req, scene_fields(len(pts), up, target, approach, reach))
        return PlanResult(response_from_proto(self._call(self._planner.Plan, req)))

    def _scene(self, req: Any, fields: dict) -> None:
        """The contract's JSON scene fields onto the proto request (a mask as raw bytes)."""
        import base64

        if "up" in fields:
            req.up.extend(fields["up"])
        t = fields.get("target")
        if t is not None:
            if t.get("indices") is not None:
                req.target.indices.values.extend(int(i) for i in t["indices"])
            if t.get("mask_b64") is not None:
                req.target.mask = base64.b64decode(t["mask_b64"])
            if t.get("box") is not None:
                b = t["box"]
                req.target.box.center.extend(b["center"])
                req.target.box.size.extend(b["size"])
                req.target.box.quat.extend(b.get("quat") or [])
        a = fields.get("approach")
        if a is not None:
            req.approach.direction.extend(a["direction"])
            req.approach.max_angle_deg = float(a["max_angle_deg"])
        r = fields.get("reach")
        if r is not None:
            req.reach.robot = r["robot"]
            req.reach.base_position.extend(r["base"]["position"])
            req.reach.base_quat.extend(r["base"].get("quat") or [])

    def health(self, service: str = "") -> str:
        """The ``grpc.health.v1`` status of ``service`` ("" = the whole server, or
        ``igsf.v1.GraspPlanner``): ``"SERVING"``, ``"NOT_SERVING"``, ..."""
        req = self._health_pb2.HealthCheckRequest(service=service)
        resp = self._call(self._health.Check, req)
        return self._health_pb2.HealthCheckResponse.ServingStatus.Name(resp.status)


def response_from_proto(msg: Any) -> GraspResponse:
    """A proto ``PlanResponse`` as the shared ``GraspResponse`` schema."""
    grasps = [
        Grasp(pose=list(g.pose), width=g.width, opening=g.opening, stability=g.stability,
              affordance=g.affordance, score=g.score, refined=g.refined,
              collision_free=g.collision_free, inside=g.inside,
              contact_angle=g.contact_angle,
              base_transform=np.asarray(g.base_transform, dtype=np.float64)
              .reshape(4, 4).tolist())
        for g in msg.grasps
    ]
    affordance = None
    if msg.affordance_points_f32 or msg.task_map_f32:
        pts = points_from_bytes(msg.affordance_points_f32)
        task_map = np.frombuffer(msg.task_map_f32, dtype="<f4")
        affordance = AffordanceMap(points=pts.astype(np.float64).tolist(),
                                   task=task_map.astype(np.float64).tolist(), regions={})
    t = msg.timing
    frame = (Frame(up=list(msg.frame.up), up_source=msg.frame.up_source)
             if msg.HasField("frame") and msg.frame.up_source else None)
    return GraspResponse(
        grasps=grasps, frame=frame, affordance=affordance, task=msg.task,
        model=ModelInfo(name=msg.model.name, version=msg.model.version,
                        sha256=msg.model.sha256),
        timing_ms=Timing(preprocess=t.preprocess_ms, inference=t.inference_ms,
                         refine=t.refine_ms, total=t.total_ms),
        reason=msg.reason or None, gripper=msg.gripper or None)
