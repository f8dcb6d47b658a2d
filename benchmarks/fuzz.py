"""Fuzz the HTTP contract with schemathesis against a live server (issue C).

    .venv/bin/python benchmarks/fuzz.py --max-examples 200      # the long run (make fuzz)
    .venv/bin/python benchmarks/fuzz.py --weights model/weights/igsf_compact.safetensors

Starts ``igsf serve`` on a free loopback port (random-init compact unless ``--weights``),
runs ``st run`` over every operation of openapi.json with the checks that matter for a
contract (no 5xx, documented status codes, content types, response schemas and headers,
405 for undeclared methods), stops the server, and writes a JSON summary. Exit code 0
only when no check failed.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: Every schemathesis check, positive_data_acceptance and negative_data_rejection included:
#: the schema states what the server enforces, so a schema-valid request is never refused.
CHECKS = "all"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_ready(url: str, timeout: float) -> None:
    t0 = time.time()
    while time.time() - t0 < timeout:
        try:
            with urllib.request.urlopen(url + "/readyz", timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.5)
    raise TimeoutError(f"server at {url} not ready after {timeout} s")


def fuzz(max_examples: int = 50, weights: str | None = None, seed: int = 1,
         timeout: float = 900.0) -> dict:
    bindir = Path(sys.executable).parent
    st = shutil.which("st", path=str(bindir)) or shutil.which("st")
    if st is None:
        raise RuntimeError("schemathesis (st) is not installed; make setup installs it")
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    cmd = [str(bindir / "igsf"), "serve", "--port", str(port), "--grpc-port", "0",
           "--log-level", "warning"]
    cmd += ["--weights", weights] if weights else ["--random-init", "compact"]
    env = {**os.environ, "IGSF_TORCH_THREADS": os.environ.get("IGSF_TORCH_THREADS", "1")}
    server = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        wait_ready(url, 120)
        t0 = time.perf_counter()
        hooks = {"SCHEMATHESIS_HOOKS": "fuzz_hooks",
                 "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT / "benchmarks"),
                                                             os.environ.get("PYTHONPATH")]))}
        run = subprocess.run(
            [st, "run", f"{url}/openapi.json", "--checks", CHECKS, "--max-examples",
             str(max_examples), "--seed", str(seed), "--no-color"],
            capture_output=True, text=True, timeout=timeout, env={**os.environ, **hooks})
        wall = time.perf_counter() - t0
    finally:
        server.terminate()
        server.wait(30)
    out = run.stdout + run.stderr
    gen = re.search(r"(\d+) generated", out)
    failures = re.findall(r"❌ (ST\d+ [^:\n]+): (\d+)", out)
    return {
        "requests_generated": int(gen.group(1)) if gen else None,
        "failures": {name: int(n) for name, n in failures},
        "exit_code": run.returncode,
        "passed": run.returncode == 0,
        "max_examples_per_operation": max_examples,
        "checks": CHECKS.split(","),
        "seed": seed,
        "model": weights or "random-init compact",
        "wall_s": round(wall, 1),
        "tail": out.strip().splitlines()[-12:],
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--max-examples", type=int, default=200)
    p.add_argument("--weights", default=None)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/fuzz.json")
    a = p.parse_args()
    res = fuzz(a.max_examples, a.weights, a.seed)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps({k: v for k, v in res.items() if k != "tail"}, indent=2))
    print("\n".join(res["tail"]))
    return 0 if res["passed"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
