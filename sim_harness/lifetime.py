"""Process lifetime: a harness that is stopped or killed takes its worker processes and
a service it spawned with it."""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from typing import Optional


def _prctl():
    """libc's ``prctl`` (Linux), resolved once, or None elsewhere."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _prctl()
_PR_SET_PDEATHSIG = 1
#: Whether :func:`die_with_parent` does anything here.
PDEATHSIG_WORKS = _PRCTL is not None


def die_with_parent(parent: Optional[int] = None, sig: int = signal.SIGTERM) -> None:
    """Ask the kernel to send this process ``sig`` when its parent dies (Linux), even a
    parent killed with SIGKILL: a harness that is killed must not leave its PyBullet
    workers or its spawned service running. ``parent`` closes the race of a parent that
    died before the call. Elsewhere a no-op."""
    if _PRCTL is None:
        return
    _PRCTL(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    if parent is not None and os.getppid() != parent:
        os._exit(1)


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
