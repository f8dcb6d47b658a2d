"""Process lifetime: a harness that is stopped or killed takes its worker processes and
a service it spawned with it (the parent-death guard itself is
:func:`model.data.lifetime.die_with_parent`)."""

from __future__ import annotations

import contextlib
import signal
import threading


@contextlib.contextmanager
def sigterm_exits():
    """SIGTERM and SIGHUP end the run like Ctrl-C does (queued trials cancelled, the
    workers and a spawned service stopped) instead of killing the harness on the spot,
    which would orphan them. Only the main thread can set handlers; elsewhere as is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, _frame):
        raise SystemExit(128 + signum)

    old = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
