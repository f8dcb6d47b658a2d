"""What HTTP and gRPC share: auth, readiness, batching and the planner call.

Requests reach :meth:`PlanService.plan` already validated at the edge (the models of
:attr:`PlanService.request_model` / :attr:`PlanService.options_model`, built from the
server's :class:`contract.limits.ServerLimits`); each transport turns the returned
:class:`Planned` into its own answer and maps ``ApiError.status`` onto its own codes.
"""
from __future__ import annotations

import asyncio
import functools
import hmac
import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from contract.limits import DEFAULT_MODE, ServerLimits
from contract.schemas import GraspOptions, GraspRequest

from .batching import MicroBatcher, QueueFull
from .errors import ApiError
from .hosted import load_planners, server_limits
from .metrics import Metrics
from .settings import Settings
from .workers import WorkerPool, WorkersRestarting

log = logging.getLogger("igsf.service")


@dataclass(frozen=True)
class Planned:
    """One planned request, before either transport encodes it.

    output : the planner's ``PlanOutput`` (numpy arrays in the cloud's frame)
    task : the task planned for
    gripper : the name of the gripper planned for
    model : ``{"name", "version", "sha256"}`` of the model that planned
    return_affordance : whether the answer carries the per-point maps
    total_ms : time from the request's arrival at the service to the plan's end
    """

    output: Any
    task: str
    model: dict
    return_affordance: bool
    total_ms: float
    gripper: str = "panda"


class PlanService:
    """``planners`` (name → Planner) plan in this process; with ``planners=None`` the
    models are loaded at :meth:`start`, in a :class:`WorkerPool` of ``settings.workers``
    processes (``worker_mode="process"``) or in this process (``"thread"``).

    ``limits`` (default: :func:`service.hosted.server_limits`) say what the edge accepts;
    :attr:`request_model` and :attr:`options_model` are the contract's models limited to
    them."""

    def __init__(self, settings: Settings, planners: dict[str, Any] | None, metrics: Metrics,
                 limits: ServerLimits | None = None):
        self.settings = settings
        self.planners: dict[str, Any] = dict(planners or {})
        self._load_here = planners is None and settings.worker_mode == "thread"
        self.pool: WorkerPool | None = (
            WorkerPool(settings, settings.workers)
            if planners is None and settings.worker_mode == "process" else None)
        self.metrics = metrics
        self.limits = limits or server_limits(settings, planners)
        #: The hosted gripper descriptions by name (``GET /v1/grippers``).
        self.grippers = settings.gripper_descriptions()
        self.request_model: type[GraspRequest] = GraspRequest.for_server(self.limits)
        self.options_model: type[GraspOptions] = GraspOptions.for_server(self.limits)
        self.batchers: dict[str, MicroBatcher] = {}
        self.ready = False

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        if self.pool is not None:  # load and warm in the worker processes
            self.planners = await loop.run_in_executor(None, self.pool.start)
        else:
            if self.settings.torch_threads:
                import torch

                torch.set_num_threads(self.settings.torch_threads)
            if self._load_here:
                self.planners = await loop.run_in_executor(None, load_planners, self.settings)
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
        return self.planners[self.limits.default_model]

    async def plan(self, opts: GraspOptions, cloud: np.ndarray,
                   target: np.ndarray | None = None) -> Planned:
        """Plan for ``cloud (M, 3) float32`` with the validated options ``opts``;
        ``target`` the indices of the object to grasp in a scene cloud (validated at the
        edge: ``GraspRequest.target_points``), None for a cloud of one object."""
        t_start = time.perf_counter()
        self.require_ready()
        name = opts.hosted_model or self.limits.default_model
        from model.plan_types import PlanItem

        item = PlanItem(points=cloud, task=opts.task, num_grasps=opts.num_grasps,
                        refine=opts.refine, mode=opts.mode or DEFAULT_MODE,
                        return_affordance=opts.return_affordance,
                        up=None if opts.up is None else np.asarray(opts.up, np.float64),
                        target=target,
                        approach=(None if opts.approach is None else
                                  (np.asarray(opts.approach.direction, np.float64),
                                   float(opts.approach.max_angle_deg))),
                        reach=(None if opts.reach is None else
                               (opts.reach.robot, opts.reach.base.matrix())),
                        gripper=opts.gripper)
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
            log.exception("planning failed (model %s, task %s, %d points)", name, opts.task,
                          len(cloud))
            raise ApiError(500, f"planning failed: {type(exc).__name__}: {exc}") from None
        finally:
            self.metrics.queue_depth.set(batcher.depth)
        self.metrics.grasps.inc(len(out.poses))
        return Planned(output=out, task=opts.task, model=dict(self.planners[name].info),
                       return_affordance=opts.return_affordance,
                       total_ms=(time.perf_counter() - t_start) * 1000.0,
                       gripper=opts.gripper if isinstance(opts.gripper, str)
                       else opts.gripper.name)
