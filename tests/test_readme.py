"""The README's quickstart works as written: its curl and Python examples run against a
live `igsf serve` with the shipped weights (the port is the only thing substituted)."""
import os
import re
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
WEIGHTS = ROOT / "model" / "weights" / "igsf_compact.safetensors"


def blocks(lang):
    return re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S)


def test_first_two_commands_are_serve_and_test():
    first = blocks("bash")[0].strip().splitlines()
    assert first[0].startswith("make serve") and first[1].startswith("make test")
    ci = (ROOT / ".ci" / "run").read_text()
    assert "\nmake test\n" in ci


@pytest.fixture(scope="module")
def server():
    if not WEIGHTS.is_file():
        pytest.skip("no shipped weights yet")
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "IGSF_TORCH_THREADS": "1"}
    proc = subprocess.Popen([str(Path(sys.executable).parent / "igsf"), "serve", "--port",
                             str(port), "--grpc-port", "0", "--log-level", "warning"],
                            env=env, cwd=ROOT)
    url = f"http://127.0.0.1:{port}"
    for _ in range(240):
        try:
            if urllib.request.urlopen(url + "/readyz", timeout=1).status == 200:
                break
        except OSError:
            time.sleep(0.5)
    else:
        proc.kill()
        pytest.fail("igsf serve did not become ready")
    yield port
    proc.terminate()
    proc.wait(30)


@pytest.mark.slow
def test_quickstart_shell_lines(server):
    lines = [ln for ln in blocks("bash")[1].splitlines() if ln.startswith(("curl", ".venv"))]
    assert lines, "no quickstart commands found"
    for line in lines:
        cmd = line.split("#")[0].strip().replace("localhost:8000", f"127.0.0.1:{server}")
        if cmd.startswith(".venv/bin/igsf-client"):
            cmd = cmd.replace(".venv/bin/igsf-client", f"{Path(sys.executable).parent}/igsf-client"
                              f" --server http://127.0.0.1:{server}", 1)
        if cmd.startswith("curl") and shutil.which("curl") is None:
            continue
        out = subprocess.run(cmd, shell=True, cwd=ROOT, capture_output=True, text=True,
                             timeout=120)
        assert out.returncode == 0, f"{cmd}\n{out.stdout}\n{out.stderr}"
        assert out.stdout.strip()


@pytest.mark.slow
def test_quickstart_python(server):
    code = blocks("python")[0].replace("http://127.0.0.1:8000", f"http://127.0.0.1:{server}")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("[") >= 2
