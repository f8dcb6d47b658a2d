"""Dynamic micro-batching: requests that arrive within a few milliseconds share one
forward pass. Batches run on ``workers`` threads, off the event loop, so that ``workers``
batches may run at once. In the service's process mode those threads only wait on the
planner processes (``service/workers.py``); in thread mode they plan themselves, and the
planner's Python loops hold the GIL, so two of them plan on about one core."""
from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any


class QueueFull(Exception):
    """The bounded queue is full; the caller should answer 503 with Retry-After."""


@dataclass
class _Job:
    item: Any
    future: asyncio.Future
    enqueued: float = field(default_factory=time.perf_counter)


class MicroBatcher:
    """Collects submitted items into batches of at most ``max_batch`` and runs
    ``fn(items) -> results`` (same order) on ``workers`` worker threads."""

    def __init__(self, fn: Callable[[Sequence[Any]], list], *, max_batch: int = 8,
                 max_wait_s: float = 0.003, max_queue: int = 64,
                 on_batch: Callable[[int], None] | None = None, workers: int = 1):
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.fn = fn
        self.max_batch = max_batch
        self.max_wait_s = max_wait_s
        self.max_queue = max_queue
        self.on_batch = on_batch
        self._queue: asyncio.Queue[_Job] | None = None
        self.workers = workers
        self._tasks: list[asyncio.Task] = []
        self._executor = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="igsf-infer")
        self._in_flight = 0
        self._closing = False

    @property
    def depth(self) -> int:
        """Jobs waiting plus jobs being computed."""
        return (self._queue.qsize() if self._queue else 0) + self._in_flight

    def start(self) -> None:
        self._queue = asyncio.Queue()
        loop = asyncio.get_running_loop()
        self._tasks = [loop.create_task(self._run()) for _ in range(self.workers)]

    async def submit(self, item: Any) -> Any:
        if self._queue is None or self._closing:
            raise QueueFull("the service is shutting down")
        if self.depth >= self.max_queue:
            raise QueueFull(f"queue full ({self.max_queue} requests waiting)")
        job = _Job(item, asyncio.get_running_loop().create_future())
        self._queue.put_nowait(job)
        return await job.future

    async def _run(self) -> None:
        assert self._queue is not None
        loop = asyncio.get_running_loop()
        while True:
            job = await self._queue.get()
            if job is None:  # shutdown sentinel
                return
            batch = [job]
            deadline = loop.time() + self.max_wait_s
            while len(batch) < self.max_batch:
                timeout = deadline - loop.time()
                if timeout <= 0 and self._queue.empty():
                    break
                try:
                    nxt = await asyncio.wait_for(self._queue.get(), max(timeout, 0))
                except asyncio.TimeoutError:
                    break
                if nxt is None:
                    self._queue.put_nowait(None)
                    break
                batch.append(nxt)
            live = [j for j in batch if not j.future.cancelled()]
            if not live:
                continue
            self._in_flight += len(live)
            if self.on_batch:
                self.on_batch(len(live))
            try:
                results = await loop.run_in_executor(self._executor, self.fn,
                                                     [j.item for j in live])
                for j, r in zip(live, results, strict=False):
                    if not j.future.done():
                        if isinstance(r, BaseException):
                            j.future.set_exception(r)
                        else:
                            j.future.set_result(r)
            except Exception as exc:  # the whole batch failed: tell every waiter
                for j in live:
                    if not j.future.done():
                        j.future.set_exception(exc)
            finally:
                self._in_flight -= len(live)

    async def close(self) -> None:
        """Stop accepting, finish what is queued and in flight, then stop the worker."""
        self._closing = True
        if self._queue is not None and self._tasks:
            for _ in self._tasks:  # one shutdown sentinel per worker
                self._queue.put_nowait(None)
            await asyncio.gather(*self._tasks)
        self._executor.shutdown(wait=True)
