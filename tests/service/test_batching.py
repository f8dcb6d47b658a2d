import asyncio
import threading

import pytest

from service.batching import MicroBatcher, QueueFull


def run(coro):
    return asyncio.run(coro)


def test_concurrent_requests_share_a_batch_and_keep_order():
    sizes = []

    def fn(items):
        sizes.append(len(items))
        return [x * 10 for x in items]

    async def go():
        b = MicroBatcher(fn, max_batch=8, max_wait_s=0.05, max_queue=64)
        b.start()
        out = await asyncio.gather(*(b.submit(i) for i in range(6)))
        await b.close()
        return out

    assert run(go()) == [0, 10, 20, 30, 40, 50]
    assert max(sizes) > 1 and sum(sizes) == 6


def test_batches_never_exceed_max_batch():
    sizes = []

    def fn(items):
        sizes.append(len(items))
        return list(items)

    async def go():
        b = MicroBatcher(fn, max_batch=3, max_wait_s=0.02, max_queue=64)
        b.start()
        await asyncio.gather(*(b.submit(i) for i in range(10)))
        await b.close()

    run(go())
    assert max(sizes) <= 3 and sum(sizes) == 10


def test_full_queue_raises():
    gate = threading.Event()

    def fn(items):
        gate.wait(5)
        return list(items)

    async def go():
        b = MicroBatcher(fn, max_batch=1, max_wait_s=0.0, max_queue=2)
        b.start()
        first = asyncio.ensure_future(b.submit(0))
        second = asyncio.ensure_future(b.submit(1))
        await asyncio.sleep(0.05)
        with pytest.raises(QueueFull):
            await b.submit(2)
        gate.set()
        assert await first == 0 and await second == 1
        await b.close()

    run(go())


def test_per_item_exception_reaches_only_its_caller():
    def fn(items):
        return [ValueError("bad") if x < 0 else x for x in items]

    async def go():
        b = MicroBatcher(fn, max_batch=4, max_wait_s=0.02)
        b.start()
        res = await asyncio.gather(b.submit(1), b.submit(-1), return_exceptions=True)
        await b.close()
        return res

    ok, bad = run(go())
    assert ok == 1 and isinstance(bad, ValueError)


def test_close_finishes_queued_work():
    def fn(items):
        return list(items)

    async def go():
        b = MicroBatcher(fn, max_batch=2, max_wait_s=0.01)
        b.start()
        futs = [asyncio.ensure_future(b.submit(i)) for i in range(5)]
        await asyncio.sleep(0)
        await b.close()
        return [f.result() for f in futs]

    assert run(go()) == [0, 1, 2, 3, 4]


def test_two_workers_run_two_batches_at_once_and_close_cleanly():
    """With workers=2 a second batch starts while the first is still computing; both
    finish, results keep their order, and close() stops both workers."""
    running, peak, lock = [0], [0], threading.Lock()
    both = threading.Barrier(2, timeout=5)

    def fn(items):
        with lock:
            running[0] += 1
            peak[0] = max(peak[0], running[0])
        both.wait()  # only returns when two batches are in flight together
        with lock:
            running[0] -= 1
        return [x + 1 for x in items]

    async def go():
        b = MicroBatcher(fn, max_batch=1, max_wait_s=0.0, workers=2)
        b.start()
        out = await asyncio.gather(*(b.submit(i) for i in range(4)))
        await b.close()
        return out, b.depth

    out, depth = run(go())
    assert out == [1, 2, 3, 4] and peak[0] == 2 and depth == 0
    with pytest.raises(ValueError):
        MicroBatcher(lambda items: items, workers=0)
