"""What HTTP and gRPC share: validation, auth, batching and the planner call.

``PlanService.plan`` takes the shared ``GraspRequest`` schema and returns the shared
``GraspResponse``; both transports map ``ApiError.status`` onto their own codes.
"""
from __future__ import annotations

import asyncio
import functools
import hmac
import logging
import time
from typing import Any

import numpy as np

from client.schemas import AffordanceMap, Grasp, GraspRequest, GraspResponse, ModelInfo, Timing

from .batching import MicroBatcher, QueueFull
from .metrics import Metrics
from .settings import Settings
from .workers import WorkerPool, WorkersRestarting

log = logging.getLogger("igsf.service")


class ApiError(Exception):
    """A client-caused failure: HTTP status, readable detail, extra headers."""

    def __init__(self, status: int, detail: str, headers: dict | None = None):
        super().__init__(detail)
        self.status, self.detail, self.headers = status, detail, headers or {}


def load_planners(settings: Settings) -> dict[str, Any]:
    """The default model plus every named model of the settings, loaded once."""
    from model.planner import Planner

    kw = dict(device=settings.device, ontology=settings.ontology)
    for name in ("num_queries", "lam", "antipodal_weight"):  # unset: the planner's own
        if getattr(settings, name) is not None:
            kw[name] = getattr(settings, name)
    if settings.random_init:
        default = Planner.random_init(settings.random_init, **kw)
    else:
        default = Planner.from_weights(settings.weights, **kw)
    planners = {settings.default_model: default}
    for name, path in settings.models.items():
        planners[name] = Planner.from_weights(path, **kw)
    return planners


class PlanService:
    """``planners`` (name → Planner) plan in this process; with ``planners=None`` the
    models are loaded in a :class:`WorkerPool` of ``settings.workers`` processes."""

    def __init__(self, settings: Settings, planners: dict[str, Any] | None, metrics: Metrics):
        self.settings = settings
        self.planners: dict[str, Any] = planners or {}
        self.pool: WorkerPool | None = None if planners is not None else WorkerPool(
            settings, settings.workers)
        self.metrics = metrics
        self.batchers: dict[str, MicroBatcher] = {}
        self.ready = False

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        if self.pool is not None:  # load and warm in the worker processes
            self.planners = await loop.run_in_executor(None, self.pool.start)
        else:
            for planner in self.planners.values():
                if hasattr(planner, "warmup"):
                    await loop.run_in_executor(None, planner.warmup)
        for name, planner in self.planners.items():
            fn = (planner.plan_batch if self.pool is None
                  else functools.partial(self.pool.plan_batch, name))
            b = MicroBatcher(fn, max_batch=self.settings.max_batch,
                             max_wait_s=self.settings.batch_wait_ms / 1000.0,
                             workers=self.settings.workers,
                             max_queue=self.settings.max_queue,
                             on_batch=self.metrics.batch_size.observe)
            b.start()
            self.batchers[name] = b
        self.ready = True

    async def stop(self) -> None:
        """Refuse new work, finish what is queued or in flight."""
        self.ready = False
        await asyncio.gather(*(b.close() for b in self.batchers.values()))
        if self.pool is not None:
            await asyncio.get_running_loop().run_in_executor(None, self.pool.shutdown)

    def check_key(self, given: str | None) -> None:
        key = self.settings.api_key
        if key is None:
            return
        if given is None or not hmac.compare_digest(given.encode(), key.encode()):
            raise ApiError(401, "missing or wrong API key (send it as the x-api-key header)",
                           {"WWW-Authenticate": "ApiKey"})

    def require_ready(self) -> None:
        if not self.ready:
            raise ApiError(503, "the service is starting or stopping; retry shortly",
                           {"Retry-After": "1"})

    @property
    def default(self) -> Any:
        return self.planners[self.settings.default_model]

    async def plan(self, req: GraspRequest) -> GraspResponse:
        t_start = time.perf_counter()
        self.require_ready()
        name = req.model or self.settings.default_model
        if name not in self.planners:
            raise ApiError(422, f"model: unknown model {name!r}; hosted models: "
                                f"{', '.join(sorted(self.planners))}")
        planner = self.planners[name]
        try:
            cloud = req.cloud()
        except ValueError as exc:
            raise ApiError(422, f"points: {exc}") from None
        if len(cloud) > self.settings.max_points:
            raise ApiError(422, f"points: the cloud has {len(cloud)} points, the limit is "
                                f"{self.settings.max_points}")
        if req.task not in planner.tasks:
            raise ApiError(422, f"task: unknown task {req.task!r}; known tasks: "
                                f"{', '.join(planner.tasks)}")
        mode = req.mode or "igsf"
        if mode not in planner.modes:
            raise ApiError(422, f"mode: unknown mode {mode!r}; modes of model {name!r}: "
                                f"{', '.join(planner.modes)}")
        from model.plan_types import PlanItem

        item = PlanItem(points=cloud, task=req.task, num_grasps=req.num_grasps,
                        refine=req.refine, mode=mode, return_affordance=req.return_affordance)
        batcher = self.batchers[name]
        self.metrics.queue_depth.set(batcher.depth)
        try:
            out = await asyncio.wait_for(batcher.submit(item), timeout=self.settings.deadline_s)
        except (QueueFull, WorkersRestarting) as exc:
            raise ApiError(503, f"{exc}; retry shortly", {"Retry-After": "1"}) from None
        except asyncio.TimeoutError:
            raise ApiError(504, "planning took longer than the deadline of "
                                f"{self.settings.deadline_s} s") from None
        except ValueError as exc:  # the planner refused this input
            raise ApiError(422, str(exc)) from None
        except Exception as exc:  # a planner bug: logged here, one line for the client
            log.exception("planning failed (model %s, task %s, %d points)", name, req.task,
                          len(cloud))
            raise ApiError(500, f"planning failed: {type(exc).__name__}: {exc}") from None
        finally:
            self.metrics.queue_depth.set(batcher.depth)
        resp = to_response(out, planner, req, (time.perf_counter() - t_start) * 1000.0)
        self.metrics.grasps.inc(len(resp.grasps))
        return resp


def to_response(out: Any, planner: Any, req: GraspRequest, total_ms: float) -> GraspResponse:
    """Planner output (numpy arrays) → the wire schema."""
    grasps = [
        Grasp(pose=[float(v) for v in out.poses[i]], width=float(out.widths[i]),
              stability=float(out.stability[i]), affordance=float(out.affordance[i]),
              score=float(out.scores[i]), refined=bool(out.refined[i]),
              contact_angle=float(out.contact_angles[i]),
              collision_free=bool(out.collision_free[i]), inside=bool(out.inside[i]),
              base_transform=np.asarray(out.base_transforms[i], dtype=float).tolist())
        for i in range(len(out.poses))
    ]
    aff = None
    if req.return_affordance and out.points is not None and out.task_map is not None:
        regions = {}
        if out.region_probs is not None:
            regions = {r: np.round(out.region_probs[:, j].astype(float), 5).tolist()
                       for j, r in enumerate(out.region_names)}
        aff = AffordanceMap(points=np.round(out.points.astype(float), 6).tolist(),
                            task=np.round(out.task_map.astype(float), 5).tolist(),
                            regions=regions)
    t = out.timings
    return GraspResponse(
        grasps=grasps, affordance=aff, task=req.task, model=ModelInfo(**planner.info),
        timing_ms=Timing(preprocess=t.get("preprocess", 0.0), inference=t.get("inference", 0.0),
                         refine=t.get("refine", 0.0), total=total_ms),
        reason=out.reason)
