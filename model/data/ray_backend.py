"""Ray as an optional backend for the work units of ``igsf-data`` (one object's labels
and views) and ``igsf-harness run`` (one trial): the same units as the process pools, as
Ray tasks on a local instance or a cluster (docs/ray.md).

A unit's result depends only on its inputs (the object's or trial's seed), never on the
node or the worker that ran it, so a Ray run writes what a pool run writes. A worker that
dies (killed, out of memory, its node lost) has its unit retried on another worker up to
``max_retries`` times; a unit that still fails comes back as a :class:`Failure` for the
caller to report. Stopped (Ctrl-C, SIGTERM), the outstanding tasks are cancelled and
their workers killed; finished units are on disk, and a rerun resumes from them.

Ray is imported only here and only when asked for: the pools need nothing of it."""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Sequence

#: ``--ray`` with no address: a new local instance of ``--workers`` CPUs (Ray's own
#: name for it). ``auto`` joins the cluster this machine runs (``ray start``).
LOCAL = "local"
#: How often the driver wakes from waiting on tasks, so that Ctrl-C and SIGTERM (Python
#: handlers, run between bytecodes) stop a run at once rather than after the next result.
_POLL_S = 0.5
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
INSTALL_HINT = "pip install -c constraints.txt -e '.[ray]'"


def need_ray(prog: str):
    """The ``ray`` module, or a one-line exit naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise SystemExit(f"{prog}: --ray needs Ray, an optional extra: {INSTALL_HINT}") from None
    return ray


def add_ray_argument(parser, what: str) -> None:
    """``--ray [ADDRESS]`` for a command whose units are ``what``."""
    parser.add_argument(
        "--ray", nargs="?", const=LOCAL, default=None, metavar="ADDRESS",
        help=f"run {what} as Ray tasks instead of worker processes: alone, on a local Ray "
             "instance of --workers CPUs; 'auto' joins the cluster this machine is part of "
             "(ray start); or a cluster's address (docs/ray.md). Needs the ray extra")


@contextlib.contextmanager
def connected(address: str, workers: int, prog: str) -> Iterator[Any]:
    """Ray, initialised for the block and shut down after it (a local instance is
    stopped; a cluster is only left). Already initialised (a caller's own session, a
    test's), it is used as it is and left running."""
    ray = need_ray(prog)
    if ray.is_initialized():
        yield ray
        return
    kwargs: dict = {"include_dashboard": False, "logging_level": logging.WARNING}
    if address == LOCAL:
        kwargs["num_cpus"] = max(1, workers)
    # ray.init gives the driver a SIGTERM handler of its own, which ends the process at
    # once: the caller's (``lifetime.sigterm_exits``: cancel the work, keep what is done)
    # is put back.
    main = threading.current_thread() is threading.main_thread()
    handlers = {s: signal.getsignal(s) for s in _STOP_SIGNALS} if main else {}
    try:
        ray.init(address=address, **kwargs)
    except ConnectionError as e:  # no cluster at that address: one line, not a traceback
        raise SystemExit(f"{prog}: could not join the Ray cluster at {address!r}: {e}") from None
    for s, h in handlers.items():
        if h is not None:
            signal.signal(s, h)
    try:
        yield ray
    finally:
        ray.shutdown()


@dataclass(frozen=True)
class Failure:
    """A unit that failed on every attempt Ray gave it."""

    error: str


def describe(exc: BaseException) -> str:
    """One line for a unit's failure: the unit's own exception where it raised one, else
    Ray's (a worker that died, a node that was lost)."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, BaseException):
        exc = cause
    lines = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {lines[0] if lines else ''}".rstrip(": ")


def _unit(fn: Callable, *item):
    """One unit in a Ray worker. Ctrl-C, which a terminal sends to its whole process
    group, is for the driver, which cancels the work (as the pools' workers do)."""
    with contextlib.suppress(ValueError):  # not the main thread: nothing to do
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    return fn(*item)


@contextlib.contextmanager
def _deferred_signals() -> Iterator[None]:
    """The caller's SIGTERM and SIGHUP handlers, held back while Ray waits. An exception
    raised by a handler inside ``ray.wait`` (``lifetime.sigterm_exits``' SystemExit(143))
    comes out of it as Ray's SystemExit(1), which reads as an ordinary failure: the
    signal is noted there, and its handler runs once the wait has returned."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    noted: list[int] = []
    held = {s: h for s in (signal.SIGTERM, signal.SIGHUP) if callable(h := signal.getsignal(s))}
    for s in held:
        signal.signal(s, lambda signum, _frame: noted.append(signum))
    try:
        yield
    finally:
        for s, h in held.items():
            signal.signal(s, h)
    for s in noted[:1]:
        held[s](s, None)


def gathered(ray, refs: Sequence) -> list:
    """``ray.get(refs)``, waited for in short polls that leave Ctrl-C and SIGTERM to the
    caller's handlers (see ``_deferred_signals``)."""
    pending = list(refs)
    while pending:
        with _deferred_signals():
            _, pending = ray.wait(pending, num_returns=len(pending), timeout=_POLL_S)
    return ray.get(list(refs))


@contextlib.contextmanager
def submitted(ray, fn: Callable, items: Sequence[tuple], *, max_retries: int = 3,
              num_cpus: float = 1) -> Iterator[Iterator[tuple]]:
    """Submit ``fn(*item)`` for every item as a Ray task; the block gets an iterator of
    ``(item, result)`` in the order the tasks finish, where ``result`` is a
    :class:`Failure` for a unit that failed ``max_retries + 1`` times (its worker died)
    or raised. Leaving the block early (an exception, Ctrl-C, SIGTERM) cancels every
    task not yet finished and kills the workers running them."""
    task = ray.remote(num_cpus=num_cpus, max_retries=max_retries)(_unit).options(
        name=getattr(fn, "__name__", "unit"))
    item_of = {task.remote(fn, *item): item for item in items}
    pending = list(item_of)

    def finished() -> Iterator[tuple]:
        while pending:
            with _deferred_signals():
                ready, rest = ray.wait(pending, num_returns=len(pending), timeout=_POLL_S)
            pending[:] = rest
            for ref in ready:
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayError as e:
                    result = Failure(describe(e))
                yield item_of[ref], result

    try:
        yield finished()
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
