"""A harness that is stopped leaves no process behind: SIGTERM ends a run like Ctrl-C and
stops its PyBullet workers. (SIGKILL goes through the kernel's parent-death signal,
tested in ``tests/model/data/test_lifetime.py``.)"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tests.model.data.test_lifetime import _children, _wait_gone

pytest.importorskip("pybullet")
pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="the parent-death signal is Linux's")

ROOT = Path(__file__).resolve().parents[2]


def long_run_code(out: Path, folder: Path, extra: str = "") -> str:
    """A Python script that runs 500 floating-hand trials of ``folder`` with 2 workers
    into ``out`` (long enough to be stopped); ``extra`` adds ``RunConfig`` arguments."""
    return textwrap.dedent(f"""
        from pathlib import Path
        from sim_harness.methods import resolve
        from sim_harness.runner import RunConfig, run
        from sim_harness.trial import TrialConfig
        from tests.sim_harness.test_runner import top_down_planner
        run(RunConfig(out=Path({str(out)!r}), objects=[Path({str(folder)!r})],
                      method=resolve("igsf"), tasks=["lift"], trials=500, workers=2,
                      progress=False, trial=TrialConfig(robot="floating", cloud_points=256),
                      planner_factory=top_down_planner{extra}))
    """)


def test_sigterm_ends_a_parallel_run_and_stops_its_workers(tmp_path, cylinder_folder):
    out = tmp_path / "run"
    code = long_run_code(out, cylinder_folder)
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
