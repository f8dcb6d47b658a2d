"""Load benchmark of the HTTP service (issue C): N concurrent clients on loopback for a
fixed time; p50/p95/p99 latency, throughput, errors, server RSS (with its planner worker
processes) before and after.

    .venv/bin/python benchmarks/load.py --clients 1,8 --seconds 30
    .venv/bin/python benchmarks/load.py --clients 8 --seconds 300 --out benchmarks/results/soak

Starts ``igsf serve`` (shipped weights unless ``--random-init``) on a free port, sends
20,000-point partial-view clouds (base64) of generated test objects, and writes JSON +
Markdown. Targets (2-core CPU, compact model, 20k-point clouds): p50 < 100 ms at 1
client, >= 15 requests/s with 8 clients, zero errors, no memory growth over a 5-minute
soak.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from fuzz import free_port, wait_ready  # noqa: E402
from planner_latency import clouds  # noqa: E402

TARGETS = {"p50_ms_1_client": 100.0, "rps_8_clients": 15.0}


def _tree(pid: int) -> list[int]:
    """``pid`` and all its descendants (the planner worker processes)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        for task in Path(f"/proc/{p}/task").glob("*/children"):
            try:
                todo += [int(c) for c in task.read_text().split()]
            except OSError:  # the task ended meanwhile
                pass
    return out


def rss_mb(pid: int) -> float:
    """Resident memory of the server and its worker processes together (MB)."""
    total, found = 0.0, False
    for p in _tree(pid):
        try:
            lines = Path(f"/proc/{p}/status").read_text().splitlines()
        except OSError:
            continue
        for line in lines:
            if line.startswith("VmRSS:"):
                total += int(line.split()[1]) / 1024.0
                found = True
    return total if found else float("nan")


async def run_clients(url: str, bodies: list[dict], clients: int, seconds: float,
                      pid: int | None = None, rss_every: float = 10.0) -> dict:
    import httpx

    lat, errors, codes = [], 0, {}
    start = time.perf_counter()
    stop = start + seconds
    rss: list[list[float]] = []

    async def sample_rss() -> None:  # the server's memory over the run (leak check)
        while pid is not None and time.perf_counter() < stop:
            rss.append([round(time.perf_counter() - start, 1), round(rss_mb(pid), 1)])
            await asyncio.sleep(rss_every)

    async def worker(k: int) -> None:
        nonlocal errors
        async with httpx.AsyncClient(base_url=url, timeout=60) as c:
            i = k
            while time.perf_counter() < stop:
                t0 = time.perf_counter()
                try:
                    r = await c.post("/v1/grasp", json=bodies[i % len(bodies)])
                    codes[r.status_code] = codes.get(r.status_code, 0) + 1
                    if r.status_code != 200:
                        errors += 1
                    else:
                        lat.append(time.perf_counter() - t0)
                except httpx.HTTPError:
                    errors += 1
                i += clients

    t0 = time.perf_counter()
    sampler = asyncio.ensure_future(sample_rss())
    await asyncio.gather(*(worker(k) for k in range(clients)))
    wall = time.perf_counter() - t0
    sampler.cancel()
    if pid is not None:
        rss.append([round(time.perf_counter() - start, 1), round(rss_mb(pid), 1)])
    a = np.asarray(lat) * 1000.0 if lat else np.asarray([np.nan])
    return {"clients": clients, "seconds": round(wall, 1), "requests": len(lat) + errors,
            "ok": len(lat), "errors": errors, "status_codes": codes,
            "rps": len(lat) / wall, "p50_ms": float(np.percentile(a, 50)),
            "p95_ms": float(np.percentile(a, 95)), "p99_ms": float(np.percentile(a, 99)),
            "rss_mb_samples": rss}


def main() -> int:
    from client.schemas import GraspRequest

    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--clients", default="1,8")
    p.add_argument("--seconds", type=float, default=30)
    p.add_argument("--points", type=int, default=20000)
    p.add_argument("--random-init", action="store_true", help="serve random-init compact")
    p.add_argument("--threads", type=int, default=1, help="IGSF_TORCH_THREADS of the server")
    p.add_argument("--workers", type=int, default=2, help="IGSF_WORKERS of the server")
    p.add_argument("--worker-modes", default="process",
                   help="IGSF_WORKER_MODE values to run one after the other, e.g. process,thread")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/load")
    a = p.parse_args()
    bodies = [{"points_b64": GraspRequest.encode_points(c), "task": t, "num_grasps": 10,
               "return_affordance": False}
              for c, t in zip(clouds(a.points, 8, seed=3),
                              ["handover", "pour", "drink", "lift", "grasp"] * 2, strict=False)]
    runs, rss_before = [], {}
    for mode in a.worker_modes.split(","):
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        cmd = [str(Path(sys.executable).parent / "igsf"), "serve", "--port", str(port),
               "--grpc-port", "0", "--log-level", "warning"]
        if a.random_init:
            cmd += ["--random-init", "compact"]
        env = {**os.environ, "IGSF_TORCH_THREADS": str(a.threads),
               "IGSF_WORKERS": str(a.workers), "IGSF_WORKER_MODE": mode}
        server = subprocess.Popen(cmd, env=env)
        try:
            wait_ready(url, 180)
            asyncio.run(run_clients(url, bodies, 1, 3.0))  # warm-up
            rss_before[mode] = rss_mb(server.pid)
            for n in [int(x) for x in a.clients.split(",")]:
                r = asyncio.run(run_clients(url, bodies, n, a.seconds, pid=server.pid))
                r["rss_mb_after"] = rss_mb(server.pid)
                r["worker_mode"] = mode
                runs.append(r)
                print(json.dumps(r))
        finally:
            server.terminate()
            server.wait(30)
    res = {"machine": f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the end",
           "model": "random-init compact" if a.random_init else "shipped weights",
           "points_per_cloud": a.points, "workers": a.workers, "rss_mb_before": rss_before,
           "runs": runs, "targets": TARGETS}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.with_suffix(".json").write_text(json.dumps(res, indent=2) + "\n")
    before = ", ".join(f"{m} {mb:.0f} MB" for m, mb in rss_before.items())
    lines = ["# Load benchmark", "", f"{res['machine']}; {res['model']}; {a.points}-point clouds;"
             f" {a.workers} workers; server RSS (with its workers) before: {before}", "",
             "| workers | clients | s | ok | errors | req/s | p50 ms | p95 ms | p99 ms "
             "| RSS after MB |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| {r['worker_mode']} | {r['clients']} | {r['seconds']} | {r['ok']} | "
                     f"{r['errors']} | {r['rps']:.1f} | {r['p50_ms']:.0f} | {r['p95_ms']:.0f} | "
                     f"{r['p99_ms']:.0f} | {r['rss_mb_after']:.0f} |")
    for r in runs:
        smp = r["rss_mb_samples"]
        if len(smp) >= 3:
            lines += ["", f"Server RSS over the {r['worker_mode']} {r['clients']}-client run "
                      "(s: MB): " + ", ".join(f"{t:.0f}: {mb:.0f}" for t, mb in smp)]
    lines += ["", f"Targets: p50 < {TARGETS['p50_ms_1_client']:.0f} ms at 1 client, "
              f">= {TARGETS['rps_8_clients']:.0f} req/s at 8 clients, zero errors."]
    a.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
