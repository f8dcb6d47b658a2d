"""The service with its models in worker processes (the default ``worker_mode``)."""
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from contract import GraspRequest
from service.app import create_app
from service.settings import Settings

ROOT = Path(__file__).resolve().parents[2]


def _settings(**kw):
    return Settings(random_init="compact", grpc_port=0, worker_mode="process", workers=2,
                    max_batch=4, batch_wait_ms=2.0, **kw)


def _body(cloud, task="lift", **kw):
    return {"points_b64": GraspRequest.encode_points(cloud), "task": task, **kw}


@pytest.fixture(scope="module")
def proc_client():
    with TestClient(create_app(_settings())) as c:
        yield c


def test_process_workers_answer_like_the_in_process_planner(proc_client, planner, mug_cloud):
    """Same weights (random init, seed 0), same cloud: the same grasps and maps."""
    for task in ("handover", "drink"):
        r = proc_client.post("/v1/grasp", json=_body(mug_cloud, task, num_grasps=5))
        assert r.status_code == 200, r.text
        want = planner.plan(mug_cloud, task, num_grasps=5)
        got = np.array([g["pose"] for g in r.json()["grasps"]]).reshape(-1, 7)
        np.testing.assert_allclose(got, want.poses, atol=1e-6)
        np.testing.assert_allclose(r.json()["affordance"]["task"], want.task_map, atol=1e-4)
    models = proc_client.get("/v1/models").json()["models"]
    assert models["igsf"]["config"] == "compact" and "igsf" in models["igsf"]["modes"]
    tasks = proc_client.get("/v1/tasks").json()["tasks"]
    assert tasks == planner.task_targets() and tasks["drink"] == ["rim"]


def test_process_workers_keep_validation_in_the_service(proc_client, mug_cloud):
    r = proc_client.post("/v1/grasp", json=_body(mug_cloud, "juggle"))
    assert r.status_code == 422 and "known tasks" in r.json()["detail"]
    r = proc_client.post("/v1/grasp", json=_body(mug_cloud, mode="telepathy"))
    assert r.status_code == 422 and "modes of model" in r.json()["detail"]


def test_a_killed_worker_gives_503_then_the_pool_recovers(mug_cloud):
    with TestClient(create_app(_settings())) as c:
        svc = c.app.state.service
        pids = list(svc.pool._pool._processes)
        assert len(pids) == 2
        os.kill(pids[0], signal.SIGKILL)
        codes = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            r = c.post("/v1/grasp", json=_body(mug_cloud, num_grasps=2))
            codes.append(r.status_code)
            if r.status_code == 200 and 503 in codes:
                break
            assert r.status_code in (200, 503), r.text
            if r.status_code == 503:
                assert r.headers["retry-after"] == "1"
                assert "worker" in r.json()["detail"]
            time.sleep(0.5)
        assert 503 in codes and codes[-1] == 200, codes
        assert not set(svc.pool._pool._processes) & set(pids[:1])


def test_the_service_process_never_imports_torch():
    """HTTP, validation and batching stay torch-free; only the workers load it."""
    script = textwrap.dedent("""
        import sys
        import numpy as np
        from fastapi.testclient import TestClient
        from contract import GraspRequest
        from service.app import create_app
        from service.settings import Settings
        s = Settings(random_init="compact", grpc_port=0, worker_mode="process", workers=1)
        pts = np.random.default_rng(0).normal(size=(3000, 3)).astype(np.float32) * 0.04
        with TestClient(create_app(s)) as c:
            r = c.post("/v1/grasp", json={"points_b64": GraspRequest.encode_points(pts),
                                          "task": "lift", "num_grasps": 2})
            print(r.status_code, "torch" in sys.modules)
    """)
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-2:] == ["200", "False"], out.stdout


def test_workers_exit_when_the_service_process_is_killed():
    """A SIGKILLed service never shuts its pool down; its workers must not live on."""
    script = textwrap.dedent("""
        import os, time
        from service.settings import Settings
        from service.workers import WorkerPool
        pool = WorkerPool(Settings(random_init="compact", grpc_port=0, worker_mode="process",
                                   workers=2), 2)
        pool.start()
        print(" ".join(str(p) for p in pool._pool._processes), flush=True)
        time.sleep(600)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        workers = [int(x) for x in proc.stdout.readline().split()]
        assert len(workers) == 2
        proc.kill()
        proc.wait(timeout=10)
        deadline = time.monotonic() + 15
        alive = workers
        while alive and time.monotonic() < deadline:
            time.sleep(0.2)
            alive = [w for w in alive if _alive(w)]
        assert not alive, f"worker processes {alive} outlived the killed service"
    finally:
        proc.kill()


def _alive(pid: int) -> bool:
    try:
        os.waitpid(pid, os.WNOHANG)  # reap it if it is ours (it is not: init adopts it)
    except ChildProcessError:
        pass
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie has exited
        return f.read().split(") ")[-1][0] != "Z"


def test_a_worker_that_cannot_load_says_why(tmp_path):
    from service.workers import WorkerPool, WorkerStartError

    pool = WorkerPool(_settings(ontology=tmp_path / "missing_ontology.json"), 1)
    try:
        with pytest.raises(WorkerStartError, match="missing_ontology.json"):
            pool.start()
    finally:
        pool.shutdown()


def test_serve_refuses_bad_weights_in_one_line(tmp_path, capsys, monkeypatch):
    """Card and sha256 are checked before any worker starts: exit 2, no traceback."""
    import shutil

    from service import cli

    shipped = ROOT / "model" / "weights" / "igsf_compact.safetensors"
    bad = tmp_path / "igsf_compact.safetensors"
    shutil.copy(shipped, bad)
    shutil.copy(shipped.with_suffix(".json"), bad.with_suffix(".json"))
    with open(bad, "r+b") as fh:  # one flipped byte
        fh.seek(1000)
        b = fh.read(1)
        fh.seek(1000)
        fh.write(bytes([b[0] ^ 0xFF]))
    monkeypatch.delenv("IGSF_MODELS", raising=False)
    assert cli.main(["serve", "--weights", str(bad), "--grpc-port", "0"]) == 2
    err = capsys.readouterr().err
    assert "model 'igsf'" in err and "sha256 mismatch" in err and "Traceback" not in err
    monkeypatch.setenv("IGSF_MODELS", '{"extra": "%s"}' % (tmp_path / "nope.safetensors"))
    assert cli.main(["serve", "--grpc-port", "0"]) == 2
    assert "model 'extra': weights file" in capsys.readouterr().err
