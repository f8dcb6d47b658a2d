"""Workers go when the process that started them is killed, even with SIGKILL (Linux's
parent-death signal): ``igsf-data``'s pool here; the harness uses the same guard."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="the parent-death signal is Linux's")

ROOT = Path(__file__).resolve().parents[3]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return "\nState:\tZ" not in f.read()
    except FileNotFoundError:
        return False


def _wait_gone(pids, timeout: float) -> list[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(map(_alive, pids)):
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


def _children(pid: int) -> list[int]:
    kids = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as f:
            kids += [int(k) for k in f.read().split()]
    return kids


def _middle(guard: bool):
    """A process that starts a sleeping grandchild (with or without the guard) and
    prints its pid."""
    child = ("from model.data.lifetime import die_with_parent; import os, time; "
             + ("die_with_parent(os.getppid()); " if guard else "")
             + "print('ready', flush=True); time.sleep(120)")
    code = textwrap.dedent(f"""
        import subprocess, sys, time
        p = subprocess.Popen([sys.executable, "-c", {child!r}], stdout=subprocess.PIPE, text=True)
        assert p.stdout.readline().strip() == "ready"
        print(p.pid, flush=True)
        time.sleep(120)
    """)
    mid = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE,
                           text=True)
    return mid, int(mid.stdout.readline())


def test_a_guarded_child_goes_when_its_parent_is_killed():
    mid, grandchild = _middle(guard=True)
    mid.kill()
    mid.wait()
    assert _wait_gone([grandchild], 10.0) == []


def test_without_the_guard_the_child_would_be_orphaned():
    mid, grandchild = _middle(guard=False)
    mid.kill()
    mid.wait()
    try:
        assert _wait_gone([grandchild], 1.5) == [grandchild]
    finally:
        os.kill(grandchild, signal.SIGKILL)


def _start_igsf_data(out: Path, err: Path) -> tuple[subprocess.Popen, list[int]]:
    """``igsf-data all`` in a session of its own (as from a terminal), once its two
    labelling workers are at work (the objects stage's pool ends by itself, so its
    workers prove nothing). Its stderr goes to a file: an unread pipe could fill up and
    block it. SIGINT is reset to the default first: a test run in the background (as
    ``nohup ... &`` does) inherits it ignored, and Python then keeps ignoring Ctrl-C."""
    with err.open("w") as fh:
        proc = subprocess.Popen(
            [sys.executable, "-m", "model.data.cli", "all", "--split", "train", "--count",
             "8", "--candidates", "400", "--views", "2", "--workers", "2", "--out", str(out)],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=fh, start_new_session=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 60
    workers: list[int] = []
    while time.monotonic() < deadline and len(workers) < 2 and proc.poll() is None:
        time.sleep(0.1)
        if "label+views" in err.read_text():
            workers = _children(proc.pid)
    time.sleep(1.0)
    if proc.poll() is not None or len(workers) < 2:
        proc.kill()
        pytest.fail("igsf-data did not get its workers going")
    return proc, workers


def _reap(workers: list[int]) -> list[int]:
    """The workers still alive 10 s on, after killing them: a failing run must not leave
    them labelling."""
    left = _wait_gone(workers, 10.0)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    return left


def test_a_killed_igsf_data_takes_its_workers_with_it(tmp_path):
    """They used to live on as orphans, labelling the queue's remaining objects."""
    pytest.importorskip("pybullet")
    proc, workers = _start_igsf_data(tmp_path / "d", tmp_path / "stderr.txt")
    proc.kill()  # igsf-data only, not its process group
    proc.wait()
    assert _reap(workers) == []


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm"])
def test_a_stopped_igsf_data_ends_at_once_and_says_how_to_resume(tmp_path, how):
    """Ctrl-C used to leave igsf-data labelling the whole queue before it exited."""
    pytest.importorskip("pybullet")
    err_file = tmp_path / "stderr.txt"
    proc, workers = _start_igsf_data(tmp_path / "d", err_file)
    if how == "ctrl-c":  # the terminal signals the whole foreground process group
        os.killpg(proc.pid, signal.SIGINT)
    else:
        proc.send_signal(signal.SIGTERM)
    try:
        rc = proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("igsf-data went on after the signal; its stderr:\n"
                    + err_file.read_text()[-3000:])
    assert _reap(workers) == []
    assert rc == (130 if how == "ctrl-c" else 128 + signal.SIGTERM)
    err = err_file.read_text()
    assert "stopped; the finished objects are kept" in err
    assert "Traceback" not in err
