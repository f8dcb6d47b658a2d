"""The web viewer: routes and assets through TestClient, then the page in a real browser.

The browser test starts headless Chromium (Debian's ``chromium``; ``IGSF_CHROMIUM`` names
another binary) and drives it over the DevTools protocol on a pipe
(``--remote-debugging-pipe``: NUL-separated JSON on fds 3 and 4), so it needs no websocket
library and no port for the browser. It loads ``/viewer`` from a live uvicorn server on a
free loopback port with a random-init planner, plans on a bundled example, uploads a PLY
file and plans again, and fails on any console error. The screenshot lands in the pytest
tmp dir and, when ``IGSF_SCREENSHOT_DIR`` is set, there too.
"""
from __future__ import annotations

import base64
import io
import json
import os
import re
import select
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from client.io import read_cloud, write_ply
from service.app import create_app
from service.viewer import EXAMPLES_DIR, STATIC_DIR, plotly_js_path

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = os.environ.get("IGSF_CHROMIUM", "/usr/bin/chromium")
PAGE_FILES = ("index.html", "viewer.js", "viewer.css")


@pytest.fixture
def client(settings):
    # The viewer's routes need no planner; without the lifespan nothing is loaded.
    return TestClient(create_app(settings, planners={}))


# --------------------------------------------------------------------------- routes
def test_page_and_assets_are_served(client):
    r = client.get("/viewer")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    html = r.text
    refs = re.findall(r'(?:src|href)="([^"]+)"', html)
    assert "viewer/static/plotly.min.js" in refs and "viewer/static/viewer.js" in refs
    for ref in refs:
        if ref.startswith("data:"):
            continue
        # Relative to /viewer, as the browser resolves them.
        a = client.get("/" + ref)
        assert a.status_code == 200, ref
        kind = "text/javascript" if ref.endswith(".js") else "text/css"
        assert a.headers["content-type"].startswith(kind), ref


def test_viewer_routes_stay_out_of_the_contract(client):
    paths = client.app.openapi()["paths"]
    assert not [p for p in paths if p.startswith("/viewer")]


def test_page_works_offline():
    """No CDN, no external URL anywhere in the page's own files."""
    for name in PAGE_FILES:
        text = (STATIC_DIR / name).read_text()
        assert not re.search(r"https?://|//cdn|\burl\(\s*['\"]?//", text, re.I), name


def test_plotly_bundle_comes_from_the_installed_package(client):
    path = plotly_js_path()
    assert path is not None, "plotly is not installed (it is in the serve extra)"
    r = client.get("/viewer/static/plotly.min.js")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/javascript")
    assert len(r.content) == path.stat().st_size and b"plotly.js" in r.content[:200]
    assert "max-age" in r.headers["cache-control"]


def test_page_files_are_package_data():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "viewer_static/*" in cfg["tool"]["setuptools"]["package-data"]["service"]
    assert any(d.startswith("plotly") for d in cfg["project"]["optional-dependencies"]["serve"])


def test_examples_list_and_get(client):
    listed = client.get("/viewer/examples").json()["examples"]
    names = [e["name"] for e in listed]
    assert {"mug", "bottle", "pitcher"} <= set(names)
    r = client.get("/viewer/examples/mug")
    assert r.status_code == 200
    data = r.json()
    pts = np.asarray(data["points"], dtype=np.float32)
    want = read_cloud(EXAMPLES_DIR / "mug.ply")
    assert data["count"] == len(want) and pts.shape == want.shape
    np.testing.assert_allclose(pts, want, atol=1e-6)


@pytest.mark.parametrize("name", [
    "nope", "%2E%2E", "mug.ply", "..%2Fpyproject.toml", "%2E%2E%2F%2E%2E%2Fetc%2Fpasswd",
    "make_examples", "..%5Cmug",
])
def test_unknown_or_traversal_example_is_404_json(client, name):
    r = client.get(f"/viewer/examples/{name}")
    assert r.status_code == 404 and r.headers["content-type"] == "application/json"
    assert r.json()["detail"]


@pytest.mark.parametrize("name", ["nope.js", "..%2Fapp.py", "..%2F..%2Fpyproject.toml",
                                  "%2E%2E%2Fviewer.py"])
def test_unknown_or_traversal_asset_is_404_json(client, name):
    r = client.get(f"/viewer/static/{name}")
    assert r.status_code == 404 and r.json()["detail"]


# --------------------------------------------------------------------------- browser
class DevTools:
    """A minimal DevTools-protocol client over Chromium's ``--remote-debugging-pipe``."""

    FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--disable-dev-shm-usage", "--hide-scrollbars", "--window-size=1400,1000",
             "--remote-debugging-pipe")

    def __init__(self, binary: str, profile: Path, log: Path):
        cmd_r, self._w = os.pipe()  # we write commands, Chromium reads them on fd 3
        self._r, out_w = os.pipe()  # Chromium writes replies and events on fd 4
        self._log = open(log, "wb")
        self.proc = subprocess.Popen(
            ["bash", "-c", f'exec "$0" "$@" 3<&{cmd_r} 4>&{out_w}', binary, *self.FLAGS,
             f"--user-data-dir={profile}", "about:blank"],
            pass_fds=(cmd_r, out_w), stdin=subprocess.DEVNULL, stdout=self._log,
            stderr=subprocess.STDOUT)
        os.close(cmd_r)
        os.close(out_w)
        self._buf, self._id, self.events = b"", 0, []
        self.session = None

    def call(self, method: str, timeout: float = 30.0, **params):
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params}
        if self.session and not method.startswith(("Target.", "Browser.")):
            msg["sessionId"] = self.session
        data = json.dumps(msg).encode() + b"\0"
        while data:
            data = data[os.write(self._w, data):]
        deadline = time.monotonic() + timeout
        while True:
            m = self._next(deadline)
            if m.get("id") == self._id:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})
            self.events.append(m)

    def _next(self, deadline: float) -> dict:
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._r], [], [], left)[0]:
                raise TimeoutError("no answer from Chromium")
            chunk = os.read(self._r, 1 << 20)
            if not chunk:
                raise RuntimeError(f"Chromium closed the pipe (exit {self.proc.poll()})")
            self._buf += chunk
        raw, _, self._buf = self._buf.partition(b"\0")
        return json.loads(raw)

    def open_page(self) -> None:
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target,
                                 flatten=True)["sessionId"]
        for domain in ("Page", "Runtime", "Log", "DOM"):
            self.call(f"{domain}.enable")

    def js(self, expr: str, timeout: float = 30.0):
        r = self.call("Runtime.evaluate", timeout=timeout, expression=expr,
                      returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise AssertionError(f"{expr!r} threw: {r['exceptionDetails']}")
        return r["result"].get("value")

    def wait_for(self, expr: str, timeout: float = 90.0):
        deadline = time.monotonic() + timeout
        # While the page is still loading the expression may throw; that means "not yet".
        guarded = f"(() => {{ try {{ return ({expr}); }} catch (e) {{ return null; }} }})()"
        while time.monotonic() < deadline:
            value = self.js(guarded)
            if value:
                return value
            time.sleep(0.1)
        raise AssertionError(f"timed out waiting for {expr!r}")

    def console_errors(self) -> list[str]:
        out = []
        for ev in self.events:
            p = ev.get("params", {})
            if ev.get("method") == "Runtime.exceptionThrown":
                d = p["exceptionDetails"]
                out.append(d.get("exception", {}).get("description") or d.get("text", ""))
            elif ev.get("method") == "Runtime.consoleAPICalled" and p["type"] in ("error",
                                                                                   "assert"):
                out.append(" ".join(str(a.get("value", a.get("description", "")))
                                    for a in p["args"]))
            elif ev.get("method") == "Log.entryAdded" and p["entry"]["level"] == "error":
                out.append(f"{p['entry'].get('url', '')}: {p['entry']['text']}")
        return out

    def screenshot(self, path: Path) -> None:
        size = self.call("Page.getLayoutMetrics")["cssContentSize"]
        clip = {"x": 0, "y": 0, "width": size["width"], "height": size["height"], "scale": 1}
        png = self.call("Page.captureScreenshot", format="png", clip=clip,
                        captureBeyondViewport=True)["data"]
        path.write_bytes(base64.b64decode(png))

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout=5)
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._w)
        os.close(self._r)
        self._log.close()


@pytest.fixture
def live_server(settings, planner):
    import uvicorn

    app = create_app(settings, planners={"igsf": planner})
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(timeout=10)
    sock.close()


@pytest.fixture
def browser(tmp_path):
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        pytest.skip(f"browser test skipped: no Chromium at {CHROMIUM} "
                    "(apt-get install -y chromium, or set IGSF_CHROMIUM)")
    dt = DevTools(CHROMIUM, tmp_path / "profile", tmp_path / "chromium.log")
    try:
        dt.open_page()
        dt.call("Emulation.setDeviceMetricsOverride", width=1400, height=1000,
                deviceScaleFactor=1, mobile=False)
        yield dt
    finally:
        dt.close()


def _save_screenshot(dt: DevTools, tmp_path: Path, name: str) -> Path:
    shot = tmp_path / name
    dt.screenshot(shot)
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    extra = os.environ.get("IGSF_SCREENSHOT_DIR")
    if extra:
        Path(extra).mkdir(parents=True, exist_ok=True)
        shutil.copy(shot, Path(extra) / name)
    return shot


def _js_parse(dt: DevTools, name: str, data: bytes) -> np.ndarray:
    b64 = base64.b64encode(data).decode()
    flat = dt.js(f"Array.from(igsfViewer.parseCloud({name!r}, Uint8Array.from(atob({b64!r}), "
                 "c => c.charCodeAt(0)).buffer))")
    return np.asarray(flat, dtype=np.float32).reshape(-1, 3)


@pytest.mark.slow
def test_viewer_plans_in_a_real_browser(browser, live_server, tmp_path):
    dt = browser
    n = 5
    dt.call("Page.navigate", url=f"{live_server}/viewer?example=mug&task=handover&mode=random"
                                 f"&num_grasps={n}&autorun=1")
    state = dt.wait_for("['done', 'error'].includes(document.body.dataset.state) && "
                        "document.body.dataset.state")
    assert state == "done", dt.js("document.getElementById('error').textContent")
    rows = dt.js("[...document.querySelectorAll('#grasps tbody tr[data-rank]')].map(r => "
                 "[...r.cells].map(c => c.textContent))")
    assert len(rows) == n and [r[0] for r in rows] == [str(i + 1) for i in range(n)]
    assert all(r[7] for r in rows)  # flags
    assert dt.js("document.getElementById('error').hidden")
    assert "handover" in dt.js("document.getElementById('summary').textContent")
    # The 3D view: the cloud coloured by the task map, the grippers, the top one on its own.
    traces = dt.js("document.getElementById('plot').data.map(t => [t.name, t.mode, "
                   "Array.isArray(t.marker && t.marker.color)])")
    assert traces[0] == ["cloud", "markers", True]
    assert [t[0] for t in traces[1:]] == ["grasps", "top grasp"]
    assert dt.js("document.querySelectorAll('#plot canvas').length") > 0
    # The drawn hand base is the response's base transform; the tips are one width apart
    # along the grasp x axis.
    geo = dt.js("(() => { const g = igsfViewer.state.response.grasps[0];"
                " return [igsfViewer.gripperLines(g.pose, g.width), g.base_transform,"
                " g.width]; })()")
    lines, base_t, width = np.asarray(geo[0][0]), np.asarray(geo[1]), geo[2]
    fingers = np.asarray(geo[0][1])
    np.testing.assert_allclose(lines[0], base_t[:3, 3], atol=1e-6)
    np.testing.assert_allclose(fingers[3] - fingers[0], width * base_t[:3, 0], atol=1e-6)
    _save_screenshot(dt, tmp_path, "viewer.png")

    # Upload a file (ascii PLY with an extra property) and plan again from the button.
    cloud = read_cloud(EXAMPLES_DIR / "bottle.ply")
    upload = tmp_path / "scan.ply"
    rows_txt = "".join(f"{x:.6f} {y:.6f} {z:.6f} 7\n" for x, y, z in cloud.tolist())
    upload.write_text("ply\nformat ascii 1.0\ncomment a scan\nelement vertex "
                      f"{len(cloud)}\nproperty float x\nproperty float y\nproperty float z\n"
                      f"property uchar intensity\nend_header\n{rows_txt}")
    node = dt.call("Runtime.evaluate", expression="document.getElementById('file')")
    dt.call("DOM.setFileInputFiles", files=[str(upload)], objectId=node["result"]["objectId"])
    dt.wait_for("document.getElementById('cloud-info').textContent.includes('scan.ply')")
    assert f"{len(cloud)} points" in dt.js("document.getElementById('cloud-info').textContent")
    np.testing.assert_allclose(
        np.asarray(dt.js("Array.from(igsfViewer.state.cloud)")).reshape(-1, 3), cloud,
        atol=1e-6)
    dt.js("document.getElementById('task').value = 'pour'; "
          "document.getElementById('run').click()")
    dt.wait_for("document.body.dataset.state === 'done' && "
                "document.getElementById('summary').textContent.includes('pour')")
    assert dt.js("document.querySelectorAll('#grasps tbody tr[data-rank]').length") == n
    assert dt.console_errors() == []

    # A service error reaches the page as its detail.
    dt.js("const m = document.getElementById('model'); m.add(new Option('nope', 'nope'));"
          "m.value = 'nope'; igsfViewer.plan()")
    assert dt.wait_for("document.body.dataset.state === 'error'")
    err = dt.js("document.getElementById('error').textContent")
    assert "422" in err and "unknown model 'nope'" in err
    others = [e for e in dt.console_errors() if "422" not in e]
    assert others == []


@pytest.mark.slow
def test_browser_cloud_parsers_match_client_io(browser, live_server, tmp_path):
    """The page's PLY / XYZ / NPY readers agree with client.io on the same bytes."""
    dt = browser
    dt.call("Page.navigate", url=f"{live_server}/viewer")
    dt.wait_for("document.body.dataset.state === 'ready'")
    rng = np.random.default_rng(0)
    pts = rng.normal(0, 0.05, (100, 3)).astype(np.float32)

    binary_le = tmp_path / "a.ply"
    write_ply(binary_le, pts)
    # Big-endian doubles with colours, then a face element the reader must not trip on.
    rec = np.zeros(len(pts), dtype=[("x", ">f8"), ("y", ">f8"), ("z", ">f8"), ("r", "u1"),
                                     ("g", "u1"), ("b", "u1")])
    rec["x"], rec["y"], rec["z"] = pts.T
    faces = np.array([(3, (0, 1, 2))], dtype=[("n", "u1"), ("i", ">i4", (3,))])
    big = (f"ply\nformat binary_big_endian 1.0\nelement vertex {len(pts)}\n"
           "property double x\nproperty double y\nproperty double z\nproperty uchar red\n"
           "property uchar green\nproperty uchar blue\nelement face 1\n"
           "property list uchar int vertex_indices\nend_header\n").encode()
    big += rec.tobytes() + faces.tobytes()
    text = "x,y,z,intensity\n" + "".join(f"{x:.7g},{y:.7g},{z:.7g},1\n"
                                         for x, y, z in pts.tolist()) + "nan,0,0,1\n"
    buf = io.BytesIO()
    np.save(buf, np.hstack([pts.astype(np.float64), np.ones((len(pts), 1))]))
    cases = {"a.ply": binary_le.read_bytes(), "b.ply": big, "c.csv": text.encode(),
             "d.npy": buf.getvalue()}
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        want = read_cloud(tmp_path / name)
        got = _js_parse(dt, name, data)
        assert got.shape == want.shape == pts.shape, name
        np.testing.assert_allclose(got, want, atol=1e-6, err_msg=name)
    bad = dt.js("(() => { try { igsfViewer.parseCloud('x.ply', new TextEncoder()"
                ".encode('ply\\nformat ascii 1.0\\nelement vertex 3\\nproperty float x\\n"
                "end_header\\n1\\n2\\n3\\n').buffer); return 'parsed'; }"
                " catch (e) { return e.message; } })()")
    assert "lacks x, y or z" in bad
    assert dt.console_errors() == []
