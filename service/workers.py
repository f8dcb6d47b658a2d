"""Planner worker processes: the hosted models run in ``IGSF_WORKERS`` processes of
their own, so that two requests plan on two cores at once.

Threads cannot do that: the planner's Python loops (farthest point sampling,
refinement) hold the GIL, so two planner threads plan about as fast as one, while two
processes plan about twice as fast. Each process loads every hosted model once, limits
PyTorch and BLAS to one thread (more threads per process only fight each other) and
warms up before the service reports ready. The service's own process does HTTP, gRPC, validation and
batching and never imports torch.

A worker that dies (killed, out of memory) breaks the pool; the next call answers with
:class:`WorkersRestarting` (the service's 503) and a fresh pool is started.
"""
from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Sequence

_PLANNERS: dict[str, Any] = {}
_INIT_ERROR: list[str] = []  # why this worker could not load its models, if it could not


class WorkersRestarting(Exception):
    """A worker process died; the pool is being restarted. Retry shortly."""


class WorkerStartError(RuntimeError):
    """A worker process could not load or warm its models (the message says why)."""


#: How often (s) a worker checks that the service process that started it still lives.
PARENT_POLL_S = 1.0


def _exit_with_parent(parent: int, poll_s: float = PARENT_POLL_S) -> None:
    """Exit this worker once its parent is gone. A service that is killed (SIGKILL, the
    OOM killer) never shuts its pool down, and its workers would otherwise live on as
    orphans holding their models (about 350 MB each)."""
    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(0)

    threading.Thread(target=watch, name="igsf-parent-watch", daemon=True).start()


def _init_worker(settings_json: str, parent: int) -> None:
    """Runs once in each worker process: thread limits, then load and warm every model.
    A failure is kept and reported by the first call (an initializer that raises would
    only break the pool, and the reason would be lost in the worker's stderr)."""
    _exit_with_parent(parent)
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1)
        import torch

        from .hosted import load_planners
        from .settings import Settings

        settings = Settings.model_validate_json(settings_json)
        torch.set_num_threads(settings.torch_threads or 1)
        _PLANNERS.update(load_planners(settings))
        for planner in _PLANNERS.values():
            planner.warmup()
    except Exception as exc:  # noqa: BLE001 - reported to the service by _describe
        _INIT_ERROR.append(f"{type(exc).__name__}: {exc}")


def _describe() -> dict[str, dict]:
    if _INIT_ERROR:
        raise WorkerStartError(f"a planner worker could not load its models: {_INIT_ERROR[0]}")
    return {name: {"info": p.info, "describe": p.describe(), "targets": p.task_targets()}
            for name, p in _PLANNERS.items()}


def _plan_batch(name: str, items: Sequence[Any]) -> list:
    return _PLANNERS[name].plan_batch(items)


class RemotePlanner:
    """What the service process knows of a model hosted in the workers: its metadata.
    Planning goes through :meth:`WorkerPool.plan_batch`."""

    def __init__(self, name: str, meta: dict):
        self.name = name
        self.info = meta["info"]
        self._describe = meta["describe"]
        self.tasks = list(self._describe["tasks"])
        self.modes = tuple(self._describe["modes"])
        self._targets = meta["targets"]

    def describe(self) -> dict:
        return dict(self._describe)

    def task_targets(self) -> dict[str, list[str]]:
        return {t: list(r) for t, r in self._targets.items()}


class WorkerPool:
    """``processes`` planner processes, each hosting every model of ``settings``."""

    def __init__(self, settings, processes: int):
        if processes < 1:
            raise ValueError(f"processes must be >= 1, got {processes}")
        self.settings = settings
        self.processes = processes
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None

    def _new_pool(self) -> ProcessPoolExecutor:
        # spawn, not fork: the service process runs uvicorn's and gRPC's threads
        return ProcessPoolExecutor(self.processes, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_init_worker,
                                   initargs=(self.settings.model_dump_json(), os.getpid()))

    def start(self) -> dict[str, RemotePlanner]:
        """Start every process (blocking until each has loaded and warmed its models) and
        return the hosted models' metadata. Raises the workers' error if loading fails."""
        self._pool = self._new_pool()
        metas = self._start_processes(self._pool)
        return {name: RemotePlanner(name, meta) for name, meta in metas[0].items()}

    def _start_processes(self, pool: ProcessPoolExecutor) -> list[dict]:
        """One call per process at once makes the pool start all of them; each answers
        only after its initializer has loaded and warmed the models."""
        return [f.result() for f in [pool.submit(_describe) for _ in range(self.processes)]]

    def plan_batch(self, name: str, items: Sequence[Any]) -> list:
        """Plan ``items`` with model ``name`` in some worker; blocks until done."""
        pool = self._pool
        if pool is None:
            raise WorkersRestarting("the planner workers are not running")
        try:
            fut: Future = pool.submit(_plan_batch, name, list(items))
            return fut.result()
        except BrokenProcessPool:
            self._restart(pool)
            raise WorkersRestarting("a planner worker process died; restarting the "
                                    "workers") from None

    def _restart(self, broken: ProcessPoolExecutor) -> None:
        with self._lock:
            if self._pool is not broken:  # another caller restarted it already
                return
            broken.shutdown(wait=False, cancel_futures=True)
            self._pool = self._new_pool()
            # start the processes now, in the background, not on the next request
            threading.Thread(target=self._warm, args=(self._pool,), daemon=True).start()

    def _warm(self, pool: ProcessPoolExecutor) -> None:
        try:
            self._start_processes(pool)
        except Exception:  # noqa: BLE001 - a failed restart shows up on the next call
            pass

    def shutdown(self) -> None:
        """Wait for the work in flight, then stop the processes."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
