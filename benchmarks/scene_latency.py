"""End-to-end ``POST /v1/grasp`` latency for a whole scene with a ``target`` against the
same object's cloud alone (issue G): p50 of each, side by side, interleaved request by
request on one live service, and their ratio. Writes JSON + Markdown.

    .venv/bin/python benchmarks/scene_latency.py --out benchmarks/results/scene_latency

Each scene: a generated test object's partial view upsampled to ``--object-points``
(1 mm jitter), a 0.6 m x 0.6 m table under it and a 6 cm box beside it, together
``--scene-points`` points; the target is the object's points as a mask. The object-only
request sends the object's points. Both ask for 10 grasps without the affordance map,
the cloud as base64 float32. The machine is shared, so only the ratio is compared.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

TARGET_RATIO = 2.0  # issue G: scene p50 <= 2x the object-only p50


def scenes(count: int, object_points: int, scene_points: int, seed: int = 0):
    """``count`` (object cloud, scene cloud, target mask) triples, z-up, metres."""
    from model.data.objects import build, split_specs
    from model.data.views import DEFAULT_INTRINSICS, random_camera, render_view

    rng = np.random.default_rng(seed)
    specs = split_specs("test")
    out = []
    for i in range(count):
        obj = build(specs[(7 * i) % len(specs)])
        v = render_view(obj, random_camera(rng), DEFAULT_INTRINSICS, rng=rng)
        idx = rng.integers(0, len(v.points), size=object_points)
        pts = v.points[idx] + rng.normal(scale=0.001, size=(object_points, 3))
        rest = scene_points - object_points
        n_table = (3 * rest) // 4
        table = np.c_[rng.uniform(-0.3, 0.3, (n_table, 2)), rng.normal(0, 0.001, n_table)]
        box = rng.uniform(-0.03, 0.03, (rest - n_table, 3)) + [0.15, 0.0, 0.03]
        scene = np.concatenate([pts, table, box]).astype(np.float32)
        mask = np.zeros(len(scene), bool)
        mask[:object_points] = True
        out.append((pts.astype(np.float32), scene, mask))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/scene_latency"))
    ap.add_argument("--scenes", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=6, help="requests per scene and kind")
    ap.add_argument("--object-points", type=int, default=20000)
    ap.add_argument("--scene-points", type=int, default=60000)
    args = ap.parse_args()

    from client import GraspClient
    from fuzz import free_port, wait_ready  # the live-server helpers of the fuzz run
    import subprocess

    port = free_port()
    url = f"http://127.0.0.1:{port}"
    bindir = Path(sys.executable).parent
    server = subprocess.Popen([str(bindir / "igsf"), "serve", "--port", str(port),
                               "--grpc-port", "0", "--log-level", "warning"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    times: dict[str, list[float]] = {"object": [], "scene": []}
    try:
        wait_ready(url, 180)
        data = scenes(args.scenes, args.object_points, args.scene_points)
        with GraspClient(url, timeout=120) as c:
            c.plan(data[0][0], "handover", num_grasps=10, return_affordance=False)  # warm-up
            c.plan(data[0][1], "handover", num_grasps=10, return_affordance=False,
                   target=data[0][2])
            for r in range(args.repeats):
                for obj, scene, mask in data:
                    task = ("handover", "pour", "drink", "lift", "grasp")[r % 5]
                    t0 = time.perf_counter()
                    c.plan(obj, task, num_grasps=10, return_affordance=False)
                    times["object"].append(time.perf_counter() - t0)
                    t0 = time.perf_counter()
                    c.plan(scene, task, num_grasps=10, return_affordance=False, target=mask)
                    times["scene"].append(time.perf_counter() - t0)
    finally:
        server.terminate()
        server.wait(30)
    p50 = {k: float(np.percentile(np.asarray(v) * 1e3, 50)) for k, v in times.items()}
    p95 = {k: float(np.percentile(np.asarray(v) * 1e3, 95)) for k, v in times.items()}
    ratio = p50["scene"] / p50["object"]
    res = {
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "load_avg_1m": os.getloadavg()[0],
        "object_points": args.object_points, "scene_points": args.scene_points,
        "requests_per_kind": len(times["object"]),
        "p50_ms": p50, "p95_ms": p95, "ratio_p50": ratio,
        "target_ratio": TARGET_RATIO, "met": ratio <= TARGET_RATIO,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(res, indent=2) + "\n")
    out.with_suffix(".md").write_text(
        "# Scene latency: a 60k-point scene with a target against the object alone\n\n"
        f"{res['date']}, {res['machine']}, load average {res['load_avg_1m']:.2f}; "
        f"{res['requests_per_kind']} requests of each kind, interleaved, one live service "
        "(shipped weights, 10 grasps, no affordance map, base64 cloud).\n\n"
        "| request | points | p50 (ms) | p95 (ms) |\n|---|---|---|---|\n"
        f"| object only | {args.object_points:,} | {p50['object']:.1f} | {p95['object']:.1f} |\n"
        f"| scene + target | {args.scene_points:,} | {p50['scene']:.1f} | {p95['scene']:.1f} |\n\n"
        f"Ratio of the p50s: {ratio:.2f} (target <= {TARGET_RATIO}: "
        f"{'met' if res['met'] else 'not met'}).\n")
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
