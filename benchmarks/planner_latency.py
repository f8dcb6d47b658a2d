"""Planner latency on this machine (issue B): p50/p95 for one 2,048-point cloud and one
20,000-point raw cloud per config, and batched throughput. Writes JSON + Markdown.

    .venv/bin/python benchmarks/planner_latency.py --out benchmarks/results/planner_latency
    .venv/bin/python benchmarks/planner_latency.py --weights model/weights/igsf_compact.safetensors

Clouds are partial views of generated test objects, upsampled with 1 mm jitter to the
raw size. Timings are wall clock around ``Planner.plan`` / ``plan_batch`` after a warm-up;
the machine's load average is recorded beside them because this box is shared.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

TARGET_P50_MS_20K = 60.0  # issue B: compact, 20k-point raw cloud, 2-core CPU


def clouds(n_raw: int, count: int, seed: int = 0) -> list[np.ndarray]:
    from model.data.objects import build, split_specs
    from model.data.views import DEFAULT_INTRINSICS, random_camera, render_view

    rng = np.random.default_rng(seed)
    out = []
    specs = split_specs("test")
    for i in range(count):
        obj = build(specs[(7 * i) % len(specs)])
        v = render_view(obj, random_camera(rng), DEFAULT_INTRINSICS, rng=rng)
        idx = rng.integers(0, len(v.points), size=n_raw)
        out.append((v.points[idx] + rng.normal(scale=0.001, size=(n_raw, 3))).astype(np.float32))
    return out


def percentile_ms(samples: list[float]) -> dict:
    a = np.asarray(samples) * 1000.0
    return {"p50_ms": float(np.percentile(a, 50)), "p95_ms": float(np.percentile(a, 95)),
            "mean_ms": float(a.mean()), "n": len(a)}


def bench(planner, task_clouds: list[np.ndarray], repeats: int) -> dict:
    planner.plan(task_clouds[0], "handover")  # warm-up
    times, stages = [], {"preprocess": [], "inference": [], "refine": []}
    for r in range(repeats):
        for c in task_clouds:
            t0 = time.perf_counter()
            out = planner.plan(c, ("handover", "pour", "drink", "lift", "grasp")[r % 5])
            times.append(time.perf_counter() - t0)
            for k in stages:
                stages[k].append(out.timings.get(k, 0.0))
    res = percentile_ms(times)
    res["stage_median_ms"] = {k: float(np.median(v)) for k, v in stages.items()}
    return res


def bench_interleaved(planners: dict, task_clouds: list[np.ndarray], repeats: int) -> dict:
    """p50 of every planner on the same clouds, one call each in turn per cloud, so that
    the machine's load falls on all of them alike (a ratio within one loop)."""
    times: dict = {name: [] for name in planners}
    tasks = ("handover", "pour", "drink", "lift", "grasp")
    for r in range(repeats):
        for c in task_clouds:
            for name, planner in planners.items():
                t0 = time.perf_counter()
                planner.plan(c, tasks[r % 5])
                times[name].append(time.perf_counter() - t0)
    return {name: percentile_ms(t) for name, t in times.items()}


def bench_batch(planner, task_clouds: list[np.ndarray], batch: int, repeats: int) -> dict:
    from model.planner import PlanItem

    items = [PlanItem(points=c, task="handover") for c in task_clouds[:batch]]
    planner.plan_batch(items)
    t0 = time.perf_counter()
    for _ in range(repeats):
        planner.plan_batch(items)
    dt = time.perf_counter() - t0
    return {"batch": batch, "clouds_per_s": batch * repeats / dt}


def main() -> int:
    from model.planner import Planner

    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--weights", type=Path, default=None,
                   help="trained weights; default: random-init compact and paper configs")
    p.add_argument("--configs", default="compact,paper")
    p.add_argument("--clouds", type=int, default=8)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--compare-queries", default="",
                   help="with --weights: also time these grasp-field query counts, e.g. 256")
    p.add_argument("--baseline", type=Path, action="append", default=[],
                   help="with --weights: also time these weights in the same run (e.g. the "
                        "previous version), for a ratio on the same machine state; repeat "
                        "for several (the first is the ratio's baseline)")
    p.add_argument("--interleaved", action="store_true",
                   help="with --baseline: also time every planner in turn on each 20k-point "
                        "cloud (the ratio the load cannot bias)")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/planner_latency"))
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=a.threads)  # BLAS threads too, as in the service's workers
    small = clouds(2048, a.clouds, seed=1)
    raw = clouds(20000, a.clouds, seed=2)
    runs = {}
    if a.weights:
        planners = {a.weights.stem: Planner.from_weights(a.weights)}
        for q in (int(x) for x in a.compare_queries.split(",") if x):
            base = planners[a.weights.stem]  # the same network, another query count
            planners[f"{a.weights.stem} ({q} queries)"] = Planner(base.net, num_queries=q)
        for i, path in enumerate(a.baseline):
            tag = "baseline" if i == 0 else "compared"
            planners[f"{path} ({tag})"] = Planner.from_weights(path)
    else:
        planners = {c: Planner.random_init(c) for c in a.configs.split(",")}
    for name, planner in planners.items():
        planner.warmup()
        reps = a.repeats if planner.num_points <= 1024 else max(1, a.repeats // 3)
        runs[name] = {
            "cloud_2048": bench(planner, small, reps),
            "cloud_20000": bench(planner, raw, reps),
            "batched": [bench_batch(planner, raw, b, 2) for b in (1, 4, 8)],
        }
        runs[name]["num_queries"] = planner.num_queries
        print(name, json.dumps(runs[name]["cloud_20000"]))
    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}, "
                   f"{a.threads} torch and BLAS thread(s)",
        "load_average_1m": os.getloadavg()[0],
        "weights": str(a.weights) if a.weights else "random-init (timing does not depend "
                                                     "on the weights except in refinement)",
        "target": {"compact_cloud_20000_p50_ms": TARGET_P50_MS_20K},
        "runs": runs,
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    lines = ["# Planner latency", "",
             f"{result['machine']}; load average {result['load_average_1m']:.2f}",
             f"weights: {result['weights']}", "",
             "| config | queries | cloud | p50 ms | p95 ms | preprocess | inference | refine |",
             "|---|---|---|---|---|---|---|---|"]
    for name, r in runs.items():
        for key in ("cloud_2048", "cloud_20000"):
            s = r[key]["stage_median_ms"]
            lines.append(f"| {name} | {r['num_queries']} | {key[6:]} pts | {r[key]['p50_ms']:.1f} "
                         f"| {r[key]['p95_ms']:.1f} | {s['preprocess']:.1f} "
                         f"| {s['inference']:.1f} | {s['refine']:.1f} |")
    lines += ["", "| config | batch | clouds/s |", "|---|---|---|"]
    for name, r in runs.items():
        for b in r["batched"]:
            lines.append(f"| {name} | {b['batch']} | {b['clouds_per_s']:.1f} |")
    lines += ["", f"Target (issue B): compact p50 < {TARGET_P50_MS_20K:.0f} ms for a 20k-point "
              "raw cloud."]
    if a.weights and a.baseline and a.interleaved:
        inter = bench_interleaved(planners, raw, a.repeats)
        result["interleaved_20000"] = inter
        base = inter[f"{a.baseline[0]} (baseline)"]["p50_ms"]
        lines += ["", "Interleaved (every planner in turn on each 20k-point cloud, "
                  f"{len(raw) * a.repeats} calls each):", "",
                  "| config | p50 ms | p95 ms | p50 / baseline |", "|---|---|---|---|"]
        for name, r in inter.items():
            lines.append(f"| {name} | {r['p50_ms']:.1f} | {r['p95_ms']:.1f} "
                         f"| {r['p50_ms'] / base:.2f} |")
    if a.weights and a.baseline:
        old = runs[f"{a.baseline[0]} (baseline)"]["cloud_20000"]["p50_ms"]
        ratios = {name: r["cloud_20000"]["p50_ms"] / old for name, r in runs.items()
                  if not name.endswith("(baseline)")}
        result["p50_ratio_20000_vs_baseline"] = ratios[a.weights.stem]
        result["p50_ratios_20000_vs_baseline"] = ratios
        a.out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
        lines += [""] + [f"p50 of the 20k-point cloud, {name} / baseline: {ratio:.2f}"
                         for name, ratio in ratios.items()]
    a.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out}.json and .md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
