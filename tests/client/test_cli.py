"""``igsf-client`` against a fake service (httpx MockTransport): output, flags, errors."""
import functools
import json
import subprocess
import sys

import httpx
import numpy as np
import pytest

from client import GraspClient
from client import cli
from client.io import write_ply
from client.schemas import GraspRequest, GraspResponse


def grasp(score, refined=True):
    return {"pose": [0.01, -0.02, 0.3, 0.9238795, 0.0, 0.3826834, 0.0], "width": 0.052,
            "opening": 0.07, "stability": 0.91, "affordance": 0.7, "score": score,
            "refined": refined,
            "contact_angle": 12.34, "collision_free": True, "inside": False,
            "base_transform": [[1, 0, 0, 0.01], [0, 1, 0, -0.02], [0, 0, 1, 0.1966],
                               [0, 0, 0, 1]]}


def plan_body(task="handover", n=3, affordance=False):
    aff = {"points": [[0, 0, 0]] * 4, "task": [0.1] * 4, "regions": {"handle": [0.2] * 4}}
    return {"grasps": [grasp(1.6 - 0.1 * i, refined=i % 2 == 0) for i in range(n)],
            "affordance": aff if affordance else None, "task": task,
            "model": {"name": "igsf-compact", "version": "1.0", "sha256": "0123456789abcdef"},
            "timing_ms": {"preprocess": 1.5, "inference": 20.25, "refine": 3.0, "total": 26.0}}


class FakeService:
    """Answers like the service; records what it was sent."""

    def __init__(self, plan_status=200, plan_json=None, ready=True):
        self.requests = []
        self.plan_status, self.plan_json, self.ready = plan_status, plan_json, ready

    def __call__(self, request: httpx.Request) -> httpx.Response:
        self.requests.append(request)
        path = request.url.path
        if path == "/v1/grasp":
            if self.plan_json is not None:
                return httpx.Response(self.plan_status, json=self.plan_json)
            body = json.loads(request.content)
            return httpx.Response(200, json=plan_body(
                body["task"], body.get("num_grasps", 10), body.get("return_affordance")))
        if path == "/v1/tasks":
            return httpx.Response(200, json={"tasks": {"pour": ["spout", "rim"],
                                                       "handover": ["handle", "body"]}})
        if path == "/v1/models":
            return httpx.Response(200, json={"default": "igsf", "models": {"igsf": {
                "name": "igsf-compact", "version": "1.0", "sha256": "0123456789abcdef",
                "config": "full", "device": "cpu", "modes": ["igsf", "random"]}}})
        if path == "/healthz":
            return httpx.Response(200, json={"status": "ok"})
        if path == "/readyz":
            return httpx.Response(200 if self.ready else 503, json={"status": "ready"})
        return httpx.Response(404, json={"detail": "Not Found"})

    @property
    def last_body(self):
        return json.loads(self.requests[-1].content)


@pytest.fixture
def fake(monkeypatch):
    svc = FakeService()
    monkeypatch.setattr(cli, "GraspClient",
                        functools.partial(GraspClient, transport=httpx.MockTransport(svc)))
    monkeypatch.delenv("IGSF_SERVER", raising=False)
    monkeypatch.delenv("IGSF_API_KEY", raising=False)
    return svc


@pytest.fixture
def cloud_file(tmp_path):
    pts = np.random.default_rng(0).normal(scale=0.05, size=(300, 3)).astype(np.float32)
    pts[5] = np.nan
    return write_ply(tmp_path / "mug.ply", pts), np.delete(pts, 5, axis=0)


def test_plan_prints_a_table_and_sends_the_cloud(fake, cloud_file, capsys):
    path, pts = cloud_file
    assert cli.main(["plan", str(path), "--task", "handover", "-n", "3"]) == 0
    out, err = capsys.readouterr()
    assert "read 299 points" in err and "dropped 1 of 300" in err
    lines = out.splitlines()
    assert lines[0].startswith("task handover, model igsf-compact v1.0 (0123456789ab), 3 grasps")
    header = lines[1].split()
    assert header == ["rank", "x", "y", "z", "qw", "qx", "qy", "qz", "width", "opening",
                      "stability", "affordance", "contact°", "score", "flags"]
    rows = [ln.split() for ln in lines[2:5]]
    assert [r[0] for r in rows] == ["1", "2", "3"]
    assert rows[0][1:5] == ["0.0100", "-0.0200", "0.3000", "0.9239"]
    assert rows[0][8:10] == ["0.0520", "0.070"]  # width, opening
    assert rows[0][-3:] == ["12.3", "1.600", "RC-"] and rows[1][-1] == "-C-"
    assert "flags: R refined" in lines[5]
    sent = GraspRequest.model_validate(fake.last_body)
    np.testing.assert_array_equal(sent.cloud(), pts)
    assert sent.task == "handover" and sent.num_grasps == 3 and sent.refine
    assert sent.return_affordance is False  # a table needs no per-point maps
    assert str(fake.requests[-1].url).startswith("http://127.0.0.1:8000/")


def test_plan_json_is_the_full_response(fake, cloud_file, capsys):
    path, _ = cloud_file
    argv = ["plan", str(path), "--task", "pour", "--json", "--no-refine", "--mode", "random",
            "--model", "ablation"]
    assert cli.main(argv) == 0
    out, _ = capsys.readouterr()
    resp = GraspResponse.model_validate(json.loads(out))
    assert resp.task == "pour" and len(resp.grasps) == 10 and resp.affordance is not None
    body = fake.last_body
    assert body["refine"] is False and body["mode"] == "random" and body["model"] == "ablation"
    assert body["return_affordance"] is True


def test_plan_save_writes_a_loadable_response(fake, cloud_file, tmp_path, capsys):
    path, _ = cloud_file
    out_file = tmp_path / "result.json"
    assert cli.main(["plan", str(path), "--task", "handover", "--save", str(out_file),
                     "--no-affordance"]) == 0
    out, err = capsys.readouterr()
    assert "rank" in out and f"saved the response to {out_file}" in err
    saved = GraspResponse.model_validate_json(out_file.read_text())
    assert len(saved.grasps) == 10 and saved.affordance is None
    assert fake.last_body["return_affordance"] is False


def test_server_and_key_from_flags_or_environment(fake, cloud_file, monkeypatch):
    path, _ = cloud_file
    monkeypatch.setenv("IGSF_SERVER", "http://env-host:9000")
    monkeypatch.setenv("IGSF_API_KEY", "from-env")
    assert cli.main(["plan", str(path), "--task", "pour"]) == 0
    req = fake.requests[-1]
    assert req.url.host == "env-host" and req.url.port == 9000
    assert req.headers["x-api-key"] == "from-env"
    # Flags win over the environment, before or after the command.
    assert cli.main(["--server", "http://a:1", "plan", str(path), "--task", "pour",
                     "--api-key", "flag"]) == 0
    req = fake.requests[-1]
    assert req.url.host == "a" and req.headers["x-api-key"] == "flag"


def test_422_is_one_clean_line_and_exit_2(monkeypatch, cloud_file, capsys):
    detail = "task: unknown task 'fly'; known tasks: pour, handover, drink, lift"
    svc = FakeService(plan_status=422, plan_json={"detail": detail})
    monkeypatch.setattr(cli, "GraspClient",
                        functools.partial(GraspClient, transport=httpx.MockTransport(svc)))
    path, _ = cloud_file
    assert cli.main(["plan", str(path), "--task", "fly"]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.strip().splitlines()
    assert lines[-1] == f"igsf-client: error: the service refused the request: HTTP 422: {detail}"
    assert len(lines) == 2 and lines[0].startswith("read 299 points")
    assert "Traceback" not in err


@pytest.mark.parametrize("exc, code, fragment", [
    (httpx.ConnectError("[Errno 111] Connection refused"), 3, "cannot reach the service"),
    (httpx.ReadTimeout("timed out"), 3, "within 30 s"),
    (httpx.RemoteProtocolError("peer closed connection"), 3, "peer closed connection"),
])
def test_transport_failures_are_one_line(monkeypatch, cloud_file, capsys, exc, code, fragment):
    def handler(request):
        raise exc

    monkeypatch.setattr(cli, "GraspClient",
                        functools.partial(GraspClient, transport=httpx.MockTransport(handler)))
    path, _ = cloud_file
    assert cli.main(["plan", str(path), "--task", "pour"]) == code
    err = capsys.readouterr().err
    assert fragment in err.splitlines()[-1] and "Traceback" not in err


def test_service_failure_and_missing_key_hints(monkeypatch, cloud_file, capsys):
    path, _ = cloud_file
    for status, code, fragment in ((401, 2, "give --api-key"), (504, 3, "the service failed")):
        svc = FakeService(plan_status=status, plan_json={"detail": "nope"})
        monkeypatch.setattr(cli, "GraspClient",
                            functools.partial(GraspClient, transport=httpx.MockTransport(svc)))
        assert cli.main(["plan", str(path), "--task", "pour"]) == code
        assert fragment in capsys.readouterr().err


def test_unreadable_cloud_exits_2_before_any_request(fake, tmp_path, capsys):
    bad = tmp_path / "broken.ply"
    bad.write_text("ply\nformat ascii 1.0\nelement vertex 1\n")
    assert cli.main(["plan", str(bad), "--task", "pour"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"igsf-client: error: {bad}: ") and "end_header" in err
    assert fake.requests == []


def test_usage_errors_exit_2(fake, cloud_file, capsys):
    path, _ = cloud_file
    with pytest.raises(SystemExit) as exit_:
        cli.main(["plan", str(path), "--task", "pour", "-n", "0"])
    assert exit_.value.code == 2 and "1 to 100" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["plan", str(path)])  # --task is required


def test_tasks_models_health(fake, capsys):
    assert cli.main(["tasks"]) == 0
    assert capsys.readouterr().out.splitlines() == ["pour      spout, rim",
                                                    "handover  handle, body"]
    assert cli.main(["tasks", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["tasks"]["pour"] == ["spout", "rim"]
    assert cli.main(["models"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("igsf (default): igsf-compact v1.0 sha256 0123456789ab")
    assert "modes igsf, random" in out
    assert cli.main(["health"]) == 0
    assert "live (ok), ready" in capsys.readouterr().out
    fake.ready = False
    assert cli.main(["health"]) == 1
    assert "NOT ready" in capsys.readouterr().out


def test_real_process_no_traceback_and_no_heavy_imports(tmp_path):
    """The installed command path: no server listening gives exit 3 and one line; the
    client modules import neither torch, grpc nor the service."""
    cloud = write_ply(tmp_path / "c.ply", np.zeros((70, 3)))
    r = subprocess.run([sys.executable, "-m", "client.cli", "--server", "http://127.0.0.1:9",
                        "--timeout", "5", "plan", str(cloud), "--task", "pour"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 3, r.stderr
    assert "cannot reach the service at http://127.0.0.1:9" in r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    code = ("import sys, client.io, client.cli, client.grpc_client; "
            "sys.exit(' '.join(m for m in ('torch', 'grpc', 'service', 'model') "
            "if m in sys.modules) or None)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


def test_a_closed_pipe_is_a_quiet_exit(fake, monkeypatch):
    """`igsf-client tasks | head -1`: the reader goes away; no traceback, exit 0."""
    class ClosedPipe:
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            pass

    monkeypatch.setattr(sys, "stdout", ClosedPipe())
    assert cli.main(["tasks"]) == 0


def test_a_loaded_cloud_file_goes_straight_to_the_client(fake, cloud_file):
    """``GraspClient.plan(load_cloud(path), ...)``: the file's finite points are sent."""
    from client.io import load_cloud

    path, finite = cloud_file
    cloud = load_cloud(path)
    assert len(cloud) == len(finite) and np.asarray(cloud).dtype == np.float32
    res = cli.GraspClient("http://svc").plan(cloud, "pour", num_grasps=2)
    assert res.poses.shape == (2, 7)
    sent = GraspRequest.model_validate(fake.last_body).cloud()
    np.testing.assert_array_equal(sent, finite)
