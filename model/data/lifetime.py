"""Process lifetime: a stopped or killed ``igsf-data`` or harness takes its worker
processes (and a service it spawned) with it. SIGTERM and SIGHUP stop a run like Ctrl-C
(:func:`sigterm_exits`); SIGKILL goes through the kernel's parent-death signal
(:func:`die_with_parent`)."""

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
    parent killed with SIGKILL: a killed ``igsf-data`` or harness must not leave its
    workers (or a service it spawned) running. ``parent`` closes the race of a parent
    that died before the call. Elsewhere a no-op.

    The signal follows the parent *thread* that started the process, so use it only for
    processes started from a thread that lives as long as they should (the main
    thread). The service's planner pool can be restarted from a request thread and
    watches its parent's pid instead (``service/workers.py``)."""
    if _PRCTL is None:
        return
    _PRCTL(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    if parent is not None and os.getppid() != parent:
        os._exit(1)


@contextlib.contextmanager
def sigterm_exits():
    """SIGTERM and SIGHUP end a run like Ctrl-C does (queued work cancelled, the workers
    and a spawned service stopped, the finished work kept) instead of killing the
    process on the spot, which would orphan them: they raise ``SystemExit(128 + signal)``.
    Only the main thread can set handlers; elsewhere as is."""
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
