"""Labelling through local Ray against the process pool (issue J): the same N objects
labelled and rendered both ways, side by side on this machine, their wall times and the
ratio; the two runs' object folders are also checked to be byte-identical. Writes JSON +
Markdown.

    .venv/bin/python benchmarks/ray_overhead.py            # 10 objects, as `make data-test`

The objects are the test split's first N, built once and copied into two folders before
labelling, so both runs start from the same files. Each run is what `igsf-data all
--workers W` (the pool) and `igsf-data all --workers W --ray` (a local Ray instance of W
CPUs) do after the objects exist: Ray's wall time includes starting and stopping its
instance, which a user of `--ray` pays too. The machine may be shared, so the load
average before each run is recorded.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

TARGET = 1.15  # issue J: local Ray within 15 % of the pool's wall time


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes()
            for p in sorted(root.glob("*/*")) if p.is_file()}


def _timed(folders, stages, workers: int, ray: str | None, log: Path) -> dict:
    from model.data import ray_backend
    from model.data.cli import _process_folders

    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    if ray is None:
        _process_folders(folders, stages, workers, log, "pool")
        start = 0.0
    else:
        with ray_backend.connected(ray, workers, "ray_overhead"):
            start = time.perf_counter() - t0
            _process_folders(folders, stages, workers, log, "ray", ray=ray)
    return {"wall_s": round(time.perf_counter() - t0, 2), "ray_start_s": round(start, 2),
            "load_before": round(load, 2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", type=int, default=10, help="objects labelled by each")
    ap.add_argument("--candidates", type=int, default=1000)
    ap.add_argument("--views", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/ray_overhead"),
                    help="path of the results without the extension (.json, .md)")
    ap.add_argument("--keep", type=Path, default=None,
                    help="label into this folder and keep it (default: a temporary one)")
    args = ap.parse_args()

    from model.data import ray_backend
    from model.data.cli import StageConfig, _build_one
    from model.data.objects import split_specs

    ray_backend.need_ray("ray_overhead")
    work = args.keep or Path(tempfile.mkdtemp(prefix="ray_overhead_"))
    specs = split_specs("test", args.objects)
    for s in specs:
        _build_one(s, work / "built")
    stages = StageConfig(candidates=args.candidates, views=args.views)
    runs = {}
    for name, ray in (("pool", None), ("ray", ray_backend.LOCAL)):
        shutil.rmtree(work / name, ignore_errors=True)
        shutil.copytree(work / "built", work / name)
        folders = [work / name / s.name for s in specs]
        runs[name] = _timed(folders, stages, args.workers, ray, work / name / "data_log.jsonl")
        print(f"{name}: {runs[name]['wall_s']} s", file=sys.stderr)
    identical = _files(work / "pool") == _files(work / "ray")
    ratio = runs["ray"]["wall_s"] / runs["pool"]["wall_s"]
    import ray as ray_module

    result = {
        "when": time.strftime("%Y-%m-%d %H:%M"),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "ray": ray_module.__version__,
        "objects": args.objects, "candidates": args.candidates, "views": args.views,
        "workers": args.workers, "runs": runs, "ratio": round(ratio, 3),
        "target": TARGET, "met": ratio <= TARGET, "identical": identical,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    out.with_suffix(".md").write_text(_markdown(result))
    print(f"ratio {ratio:.3f} (target <= {TARGET}); identical: {identical}; wrote "
          f"{out.with_suffix('.md')}")
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


def _markdown(r: dict) -> str:
    pool, ray = r["runs"]["pool"], r["runs"]["ray"]
    per = r["objects"]
    return "\n".join([
        f"# Labelling on local Ray against the process pool: {r['objects']} objects",
        "",
        f"{r['when']}, {r['machine']}, Ray {r['ray']}; the test split's first "
        f"{r['objects']} objects, {r['candidates']} candidates and {r['views']} views each, "
        f"{r['workers']} workers each way (`benchmarks/ray_overhead.py`).",
        "",
        "| run | wall (s) | per object (s) | of which Ray's start (s) | load before |",
        "|---|---|---|---|---|",
        f"| process pool | {pool['wall_s']:.1f} | {pool['wall_s'] / per:.1f} | - | "
        f"{pool['load_before']} |",
        f"| local Ray | {ray['wall_s']:.1f} | {ray['wall_s'] / per:.1f} | "
        f"{ray['ray_start_s']:.1f} | {ray['load_before']} |",
        "",
        f"Ratio Ray / pool: {r['ratio']:.3f} (target <= {r['target']}: "
        f"{'met' if r['met'] else 'not met'}). The object folders of the two runs are "
        f"{'byte-identical' if r['identical'] else 'NOT identical'}.",
        "",
    ])


if __name__ == "__main__":
    sys.exit(main())
