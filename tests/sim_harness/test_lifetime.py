"""A harness that is stopped or killed leaves no process behind: its PyBullet workers and
a service it spawned go with it (SIGTERM ends a run like Ctrl-C; SIGKILL through the
kernel's parent-death signal)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

pytest.importorskip("pybullet")
pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="the parent-death signal is Linux's")

ROOT = Path(__file__).resolve().parents[2]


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


def _middle(guard: bool):
    """A process that starts a sleeping grandchild (with or without the guard) and
    prints its pid."""
    child = ("from sim_harness.lifetime import die_with_parent; import os, time; "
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


def _children(pid: int) -> list[int]:
    kids = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as f:
            kids += [int(k) for k in f.read().split()]
    return kids


def test_sigterm_ends_a_parallel_run_and_stops_its_workers(tmp_path, cylinder_folder):
    out = tmp_path / "run"
    code = textwrap.dedent(f"""
        from pathlib import Path
        from sim_harness.methods import resolve
        from sim_harness.runner import RunConfig, run
        from sim_harness.trial import TrialConfig
        from tests.sim_harness.test_runner import top_down_planner
        run(RunConfig(out=Path({str(out)!r}), objects=[Path({str(cylinder_folder)!r})],
                      method=resolve("igsf"), tasks=["lift"], trials=500, workers=2,
                      progress=False, trial=TrialConfig(robot="floating", cloud_points=256),
                      planner_factory=top_down_planner))
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT)
    rows = out / "trials.jsonl"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if rows.is_file() and len(rows.read_text().splitlines()) >= 2:
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the run ended before it could be stopped"
    workers = _children(proc.pid)
    assert len(workers) >= 2  # the two PyBullet workers (and multiprocessing's tracker)
    proc.send_signal(signal.SIGTERM)
    try:
        rc = proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert rc == 128 + signal.SIGTERM
    assert _wait_gone(workers, 10.0) == []
    done = [json.loads(line) for line in rows.read_text().splitlines()]
    assert 2 <= len(done) < 500  # the queued trials were cancelled, not run
