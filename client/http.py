"""Python clients for the IGSF service (sync and async), over httpx.

    from client import GraspClient
    with GraspClient("http://127.0.0.1:8000") as c:
        result = c.plan(points, task="handover", num_grasps=5)
        result.poses          # (K, 7) float64, [x, y, z, qw, qx, qy, qz], cloud frame
        result.base_transforms()  # (K, 4, 4) gripper-base transforms (Panda: ACRONYM's)

Clouds travel as base64 float32 by default (about 5x smaller than JSON). 503 answers
(queue full) are retried with exponential backoff, honouring ``Retry-After``.
"""
from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from typing import Any, Optional

import httpx
import numpy as np

from contract.schemas import GraspResponse
from contract.wire import points_to_b64


class GraspServiceError(RuntimeError):
    """The service answered with an error; ``status`` (the HTTP status, or the one a gRPC
    code maps to) and ``detail`` say which; ``grpc_code`` names the gRPC status code when
    the call went over gRPC."""

    def __init__(self, status: int, detail: str, grpc_code: str | None = None):
        where = f"gRPC {grpc_code}" if grpc_code else f"HTTP {status}"
        super().__init__(f"{where}: {detail}")
        self.status = status
        self.detail = detail
        self.grpc_code = grpc_code


@dataclass
class PlanResult:
    """A planned answer with numpy views of the grasps.

    Attributes
    ----------
    poses : (K, 7) float64, wxyz, cloud frame, grasp centres
    widths, openings, stability, affordance, scores : (K,) float64
    response : the full typed ``GraspResponse``
    """

    response: GraspResponse

    @property
    def up(self) -> Optional[np.ndarray]:
        """``(3,)`` the unit up the plan used, cloud frame (None from an older server)."""
        f = self.response.frame
        return None if f is None else np.asarray(f.up, dtype=np.float64)

    @property
    def poses(self) -> np.ndarray:
        return np.asarray([g.pose for g in self.response.grasps], dtype=np.float64).reshape(-1, 7)

    @property
    def widths(self) -> np.ndarray:
        return np.asarray([g.width for g in self.response.grasps], dtype=np.float64)

    @property
    def openings(self) -> np.ndarray:
        """``(K,)`` how far to open the hand before approaching each grasp (m)."""
        return np.asarray([g.opening for g in self.response.grasps], dtype=np.float64)

    @property
    def stability(self) -> np.ndarray:
        return np.asarray([g.stability for g in self.response.grasps], dtype=np.float64)

    @property
    def affordance(self) -> np.ndarray:
        return np.asarray([g.affordance for g in self.response.grasps], dtype=np.float64)

    @property
    def scores(self) -> np.ndarray:
        return np.asarray([g.score for g in self.response.grasps], dtype=np.float64)

    @property
    def contact_angles(self) -> np.ndarray:
        """``(K,)`` degrees between each closing axis and the surface at its contacts."""
        return np.asarray([g.contact_angle for g in self.response.grasps], dtype=np.float64)

    def base_transforms(self) -> np.ndarray:
        """(K, 4, 4) hand-base transforms, as the service computed them."""
        return np.asarray([g.base_transform for g in self.response.grasps],
                          dtype=np.float64).reshape(-1, 4, 4)

    def __len__(self) -> int:
        return len(self.response.grasps)


def scene_fields(n_points: int, up: Any = None, target: Any = None,
                 approach: Any = None, reach: Any = None) -> dict:
    """The request's ``up``, ``target``, ``approach`` and ``reach`` as the contract's JSON
    fields (absent ones left out). ``target`` is a contract dict (``{"indices": ...}``,
    ``{"mask_b64": ...}``, ``{"box": {...}}``), a bool array of ``n_points`` (a mask) or
    an int array (indices); ``approach`` a dict or ``(direction, max_angle_deg)``;
    ``reach`` a dict or ``(robot, base)`` with ``base`` a ``(4, 4)`` base-to-cloud
    transform or a ``[x, y, z]`` position (the cloud frame's axes)."""
    from contract.scene import encode_mask

    out: dict[str, Any] = {}
    if up is not None:
        out["up"] = [float(x) for x in np.asarray(up, dtype=np.float64).reshape(-1)]
    if target is not None:
        if isinstance(target, dict):
            out["target"] = target
        else:
            t = np.asarray(target)
            if t.dtype == bool:
                if len(t) != n_points:
                    raise ValueError(f"a target mask needs one value per point ({n_points}), "
                                     f"got {len(t)}")
                out["target"] = {"mask_b64": encode_mask(t)}
            else:
                out["target"] = {"indices": [int(i) for i in t.reshape(-1)]}
    if approach is not None:
        if not isinstance(approach, dict):
            direction, angle = approach
            approach = {"direction": [float(x) for x in np.asarray(direction).reshape(-1)],
                        "max_angle_deg": float(angle)}
        out["approach"] = approach
    if reach is not None:
        if not isinstance(reach, dict):
            robot, base = reach
            base = np.asarray(base, dtype=np.float64)
            if base.shape == (4, 4):
                from contract.scene import matrix_quat

                pose = {"position": [float(x) for x in base[:3, 3]],
                        "quat": [float(x) for x in matrix_quat(base[:3, :3])]}
            else:
                pose = {"position": [float(x) for x in base.reshape(-1)]}
            reach = {"robot": str(robot), "base": pose}
        out["reach"] = reach
    return out


def _request_body(points: np.ndarray, task: str, *, b64: bool, **fields: Any) -> dict:
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (M, 3), got {pts.shape}")
    body: dict[str, Any] = {"task": task}
    if b64:
        body["points_b64"] = points_to_b64(pts)
    else:
        body["points"] = pts.tolist()
    body.update({k: v for k, v in fields.items() if v is not None})
    return body


def _error(resp: httpx.Response) -> GraspServiceError:
    try:
        detail = resp.json().get("detail", resp.text)
    except ValueError:
        detail = resp.text
    return GraspServiceError(resp.status_code, str(detail))


def _retry_delay(resp: httpx.Response, attempt: int, backoff: float) -> float:
    after = resp.headers.get("retry-after")
    try:
        return max(float(after), 0.0) if after is not None else backoff * 2**attempt
    except ValueError:
        return backoff * 2**attempt


class _Base:
    def __init__(self, base_url: str = "http://127.0.0.1:8000", *, api_key: Optional[str] = None,
                 timeout: float = 30.0, retries: int = 3, backoff: float = 0.1,
                 b64: bool = True):
        self.base_url = base_url.rstrip("/")
        self.headers = {"x-api-key": api_key} if api_key else {}
        self.timeout = timeout
        self.retries = retries
        self.backoff = backoff
        self.b64 = b64


class GraspClient(_Base):
    """Synchronous client. Use as a context manager or call ``close()``."""

    def __init__(self, base_url: str = "http://127.0.0.1:8000", *,
                 transport: Optional[httpx.BaseTransport] = None, **kw: Any):
        super().__init__(base_url, **kw)
        self._http = httpx.Client(base_url=self.base_url, headers=self.headers,
                                  timeout=self.timeout, transport=transport)

    def __enter__(self) -> "GraspClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _send(self, method: str, path: str, **kw: Any) -> httpx.Response:
        for attempt in range(self.retries + 1):
            resp = self._http.request(method, path, **kw)
            if resp.status_code != 503 or attempt == self.retries:
                break
            time.sleep(_retry_delay(resp, attempt, self.backoff))
        if resp.status_code >= 400:
            raise _error(resp)
        return resp

    def plan(self, points: np.ndarray, task: str, *, num_grasps: int = 10, refine: bool = True,
             return_affordance: bool = True, model: Optional[str] = None,
             mode: Optional[str] = None, up: Any = None, target: Any = None,
             approach: Any = None, gripper: Any = None, reach: Any = None) -> PlanResult:
        """Plan for ``points (M, 3)``; ``up``, ``target``, ``approach`` and ``reach`` as in
        :func:`scene_fields` (docs/design.md §9); ``gripper`` a hosted gripper's name
        (:meth:`grippers`) or a description dict (``contract.gripper``), None the
        service's default (``panda``)."""
        body = _request_body(points, task, b64=self.b64, num_grasps=num_grasps, refine=refine,
                             return_affordance=return_affordance, model=model, mode=mode,
                             gripper=gripper,
                             **scene_fields(len(points), up, target, approach, reach))
        resp = self._send("POST", "/v1/grasp", json=body)
        return PlanResult(GraspResponse.model_validate(resp.json()))

    def tasks(self) -> dict:
        return self._send("GET", "/v1/tasks").json()

    def models(self) -> dict:
        return self._send("GET", "/v1/models").json()

    def grippers(self) -> dict:
        """``GET /v1/grippers``: the default gripper and each hosted one's dimensions."""
        return self._send("GET", "/v1/grippers").json()

    def health(self) -> dict:
        return self._send("GET", "/healthz").json()

    def ready(self) -> bool:
        try:
            return self._http.get("/readyz").status_code == 200
        except httpx.HTTPError:
            return False


class AsyncGraspClient(_Base):
    """Asynchronous client with the same methods as ``GraspClient``."""

    def __init__(self, base_url: str = "http://127.0.0.1:8000", *,
                 transport: Optional[httpx.AsyncBaseTransport] = None, **kw: Any):
        super().__init__(base_url, **kw)
        self._http = httpx.AsyncClient(base_url=self.base_url, headers=self.headers,
                                       timeout=self.timeout, transport=transport)

    async def __aenter__(self) -> "AsyncGraspClient":
        return self

    async def __aexit__(self, *exc: Any) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _send(self, method: str, path: str, **kw: Any) -> httpx.Response:
        for attempt in range(self.retries + 1):
            resp = await self._http.request(method, path, **kw)
            if resp.status_code != 503 or attempt == self.retries:
                break
            await asyncio.sleep(_retry_delay(resp, attempt, self.backoff))
        if resp.status_code >= 400:
            raise _error(resp)
        return resp

    async def plan(self, points: np.ndarray, task: str, *, num_grasps: int = 10,
                   refine: bool = True, return_affordance: bool = True,
                   model: Optional[str] = None, mode: Optional[str] = None, up: Any = None,
                   target: Any = None, approach: Any = None,
                   gripper: Any = None, reach: Any = None) -> PlanResult:
        body = _request_body(points, task, b64=self.b64, num_grasps=num_grasps, refine=refine,
                             return_affordance=return_affordance, model=model, mode=mode,
                             gripper=gripper,
                             **scene_fields(len(points), up, target, approach, reach))
        resp = await self._send("POST", "/v1/grasp", json=body)
        return PlanResult(GraspResponse.model_validate(resp.json()))

    async def tasks(self) -> dict:
        return (await self._send("GET", "/v1/tasks")).json()

    async def models(self) -> dict:
        return (await self._send("GET", "/v1/models")).json()

    async def grippers(self) -> dict:
        return (await self._send("GET", "/v1/grippers")).json()
