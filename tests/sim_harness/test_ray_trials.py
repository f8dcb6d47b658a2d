"""``igsf-harness run --ray``: trials as Ray tasks on a local instance give the pool's
outcomes, resume like it, and a trial whose worker is killed is retried, not lost."""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim_harness.runner import read_rows, run
from tests.sim_harness.test_lifetime import long_run_code
from tests.sim_harness.test_runner import _cfg, top_down_planner

pytest.importorskip("pybullet")
try:  # the live service's fixture, for the one test that needs it (it skips without uvicorn)
    from tests.sim_harness.test_live_service import LAUNCHER, _run_args, service  # noqa: F401
except pytest.skip.Exception:
    service = None

ROOT = Path(__file__).resolve().parents[2]
ray = pytest.importorskip("ray", reason="Ray is an optional extra "
                          "(pip install -c constraints.txt -e '.[ray]')")


@pytest.fixture(scope="module")
def local_ray():
    """One small local instance for the module (``RunConfig.ray`` uses it)."""
    ray.init(num_cpus=2, include_dashboard=False, logging_level="warning")
    yield ray
    ray.shutdown()


def _outcome(row: dict) -> dict:
    """A trial's row without what a run's speed changes (its and the service's timings)."""
    out = {k: v for k, v in row.items() if k not in ("timings", "traceback")}
    if isinstance(out.get("plan"), dict):
        out["plan"] = {k: v for k, v in out["plan"].items() if k != "timing_ms"}
    return out


def _by_key(out: Path) -> dict:
    return {r["key"]: _outcome(r) for r in read_rows(out)}


def _planner_dying_once(marker: str):
    """``top_down_planner``, whose first plan anywhere kills its worker process."""
    plan = top_down_planner()

    def dying(points, spec, k):
        if not os.path.exists(marker):
            Path(marker).touch()
            os._exit(1)
        return plan(points, spec, k)

    return dying


def test_ray_trials_match_the_pools(tmp_path, local_ray, cylinder_folder, box_folder):
    objects = [cylinder_folder, box_folder]
    pool = dataclasses.replace(_cfg(tmp_path / "pool", objects, 1), workers=2)
    on_ray = dataclasses.replace(pool, out=tmp_path / "ray", ray="local")
    s_pool, s_ray = run(pool), run(on_ray)
    assert (s_pool["ran"], s_ray["ran"], s_ray["errors"]) == (2, 2, 0)
    rows = _by_key(tmp_path / "ray")
    assert len(rows) == 2 and all(r["status"] == "ok" for r in rows.values())
    assert rows == _by_key(tmp_path / "pool")
    for r in rows.values():  # the same cloud was saved as well
        name = r["cloud_file"]
        assert (tmp_path / "ray" / name).read_bytes() == (tmp_path / "pool" / name).read_bytes()
    # Resumable: the same run again runs nothing (and starts no Ray work).
    again = run(on_ray)
    assert (again["ran"], again["skipped"]) == (0, 2)
    assert len(read_rows(tmp_path / "ray")) == 2


def test_a_trial_whose_worker_is_killed_is_retried(tmp_path, local_ray, cylinder_folder,
                                                   box_folder):
    marker = tmp_path / "died"
    cfg = dataclasses.replace(
        _cfg(tmp_path / "run", [cylinder_folder, box_folder], 1), ray="local", workers=2,
        planner_factory=functools.partial(_planner_dying_once, str(marker)))
    summary = run(cfg)
    assert marker.exists()  # a worker did die mid-trial
    assert (summary["ran"], summary["errors"]) == (2, 0)
    rows = read_rows(tmp_path / "run")
    assert len(rows) == 2 and all(r["status"] == "ok" for r in rows)
    reference = run(_cfg(tmp_path / "ref", [cylinder_folder, box_folder], 1))
    assert reference["ran"] == 2 and _by_key(tmp_path / "run") == _by_key(tmp_path / "ref")


@pytest.mark.slow
@pytest.mark.skipif(service is None, reason="the live service needs the serve extra (uvicorn)")
def test_against_a_service_shared_and_spawned_per_node(service, tmp_path, local_ray,  # noqa: F811
                                                       cylinder_folder, box_folder):
    """The CLI: the pool and Ray against one shared service, and Ray with a service
    spawned on its (one) node, give the same outcomes."""
    from sim_harness.cli import main

    objects = [cylinder_folder, box_folder]
    assert main(_run_args(service.url, objects, tmp_path / "pool", "random")
                + ["--workers", "2"]) == 0
    assert main(_run_args(service.url, objects, tmp_path / "ray", "random") + ["--ray"]) == 0
    spawn = _run_args(service.url, objects, tmp_path / "node", "random")
    spawn[1:3] = ["--spawn-server", "--server-cmd", f'{{python}} -c "{LAUNCHER}"', "--ray"]
    assert main(spawn) == 0
    pool = _by_key(tmp_path / "pool")
    assert len(pool) == 2 and all(r["status"] == "ok" for r in pool.values()), pool
    assert _by_key(tmp_path / "ray") == pool
    assert _by_key(tmp_path / "node") == pool
    assert list((tmp_path / "node").glob("server-*.log"))  # the node's service wrote its log
    summaries = [json.loads(x) for x in (tmp_path / "node" / "runs.jsonl").read_text().splitlines()]
    assert summaries[-1]["ran"] == 2


def _session(sid: int) -> list[int]:
    """The processes of a session (a Ray instance's processes stay in its driver's)."""
    pids = []
    for d in filter(str.isdigit, os.listdir("/proc")):
        try:
            if os.getsid(int(d)) == sid:
                pids.append(int(d))
        except OSError:
            pass
    return pids


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_cancels_the_ray_trials_and_stops_the_instance(tmp_path, cylinder_folder):
    out = tmp_path / "run"
    code = long_run_code(out, cylinder_folder, extra=', ray="local"')
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, start_new_session=True)
    rows = out / "trials.jsonl"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if rows.is_file() and len(rows.read_text().splitlines()) >= 2:
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the run ended before it could be stopped"
    assert len(_session(proc.pid)) > 3  # the driver, Ray's own processes and its workers
    proc.send_signal(signal.SIGTERM)
    try:
        rc = proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert rc == 128 + signal.SIGTERM
    deadline = time.monotonic() + 20
    while _session(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _session(proc.pid) == []  # Ray's instance and workers went with it
    done = read_rows(out)
    assert 2 <= len(done) < 500 and all(r["status"] == "ok" for r in done)
