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
