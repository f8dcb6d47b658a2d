"""``igsf-data``: generate the procedural training/test data.

Every stage writes into one object folder per object and skips work that is already on
disk, so an interrupted run resumes where it stopped. Seeds derive from the object seed,
so the same command always regenerates the same data.

    igsf-data objects --split test --out data/test            # the 50 fixed test objects
    igsf-data objects --split train --count 300 --out data/train
    igsf-data labels  --root data/train --workers 2           # ACRONYM-style grasps.h5
    igsf-data views   --root data/train --workers 2           # partial views (views.npz)
    igsf-data all     --split train --count 300 --out data/train --workers 2
    igsf-data all     --split train --count 300 --out /shared/train --ray auto   # docs/ray.md
    igsf-data planned --root data/train --workers 2           # planner rows (planned.npz)
    igsf-data preview --root data/test --out preview.png
    igsf-data list-test
"""
from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing
import os
import signal
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from . import ray_backend
from .lifetime import die_with_parent, sigterm_exits
from .mesh import is_object_folder
from .objects import SPLITS


@dataclass(frozen=True)
class StageConfig:
    """What one worker does to one object folder."""

    candidates: int = 1000
    views: int = 8
    label: bool = True
    render: bool = True


def _object_folders(root: Path) -> list[Path]:
    if is_object_folder(root):
        return [root]
    folders = sorted(p for p in root.iterdir() if is_object_folder(p)) if root.is_dir() else []
    if not folders:
        raise SystemExit(f"igsf-data: no object folders (with object.json) under {root}")
    return folders


def _build_one(spec, out: Path) -> tuple[str, float]:
    from .objects import build

    folder = out / spec.name
    meta = folder / "object.json"
    if meta.is_file() and json.loads(meta.read_text()).get("seed") == spec.seed:
        return spec.name, 0.0
    t0 = time.perf_counter()
    build(spec).save(folder)
    return spec.name, time.perf_counter() - t0


def _process_one(folder: Path, stages: StageConfig) -> dict:
    """Label and render one object folder; returns a summary row (timings in seconds)."""
    from .mesh import LabelledObject

    row: dict = {"object": folder.name}
    obj = None
    seed = json.loads((folder / "object.json").read_text())["seed"]
    if stages.label:
        from .labels import label_object

        t0 = time.perf_counter()
        summary = label_object(folder, n_candidates=stages.candidates, seed=seed)
        row["label_s"] = round(time.perf_counter() - t0, 3)
        row.update(_summary_dict(summary))
    if stages.render and stages.views > 0:
        from .views import render_views, save_views, views_path

        if views_path(folder).is_file():
            row["views_s"] = 0.0
        else:
            obj = obj or LabelledObject.load(folder)
            t0 = time.perf_counter()
            save_views(folder, render_views(obj, stages.views, seed=seed))
            row["views_s"] = round(time.perf_counter() - t0, 3)
    return row


def _summary_dict(summary) -> dict:
    fields = getattr(summary, "__dataclass_fields__", None)
    if fields is None:
        return dict(summary) if isinstance(summary, dict) else {}
    out = {}
    for k in fields:
        v = getattr(summary, k)
        if isinstance(v, (int, float, str, bool)) or v is None:
            out[k] = v
    return out


def _init_worker(parent: int) -> None:
    """A pool worker: it goes when ``igsf-data`` is killed, and leaves Ctrl-C (which the
    terminal sends to the whole process group) to ``igsf-data``, which stops it. A
    forked worker inherits ``sigterm_exits``' handler, which would turn the parent-death
    SIGTERM into an exception of the current object and go on to the next one: SIGTERM
    must end the worker."""
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent)


def _run_pool(fn, items, workers: int, desc: str, on_result=None, ray: str | None = None) -> list:
    """Run ``fn(*item)`` over items with a progress bar; workers = 1 runs in-process.
    ``on_result`` sees each result as soon as it is done (so logs survive a stop).
    ``ray`` (an address, or ``ray_backend.LOCAL``) runs the items as Ray tasks instead.

    Stopped (Ctrl-C, SIGTERM), the queued items are dropped and the running workers
    terminated at once: finished objects are kept, and a rerun resumes from them."""
    results = []

    def done(r):
        results.append(r)
        if on_result is not None:
            on_result(r)

    if ray is not None:
        _run_ray(fn, items, workers, desc, done, ray)
        return results
    if workers <= 1:
        for item in tqdm(items, desc=desc, unit="obj"):
            done(fn(*item))
        return results
    pool = None
    try:
        pool = ProcessPoolExecutor(max_workers=workers, initializer=_init_worker,
                                   initargs=(os.getpid(),))
        futures = [pool.submit(fn, *item) for item in items]
        for fut in tqdm(as_completed(futures), total=len(futures), desc=desc, unit="obj"):
            done(fut.result())
        pool.shutdown()
    except BaseException:
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
        for proc in multiprocessing.active_children():  # only the pool's workers
            proc.terminate()
        raise
    return results


def _run_ray(fn, items, workers: int, desc: str, done, address: str) -> None:
    """``_run_pool`` on Ray: the same units, bar and results. A unit whose worker died on
    every attempt (or that raised) is named on stderr and fails the command once the
    other units are done; a rerun resumes from what finished."""
    failed = []
    with ray_backend.connected(address, workers, "igsf-data") as ray, \
            ray_backend.submitted(ray, fn, items) as finished:
        for item, r in tqdm(finished, total=len(items), desc=desc, unit="obj"):
            if isinstance(r, ray_backend.Failure):
                name = getattr(item[0], "name", item[0])
                tqdm.write(f"igsf-data: {name} failed: {r.error}", file=sys.stderr)
                failed.append(name)
            else:
                done(r)
    if failed:
        raise SystemExit(f"igsf-data: {len(failed)} of {len(items)} units failed "
                         f"({', '.join(map(str, failed[:10]))}"
                         f"{', ...' if len(failed) > 10 else ''}); the others are on disk, "
                         "and the same command retries the failed ones")


def cmd_objects(args) -> int:
    specs = args.specs
    args.out.mkdir(parents=True, exist_ok=True)
    rows = _run_pool(_build_one, [(s, _absolute(args.out)) for s in specs], args.workers,
                     "objects", ray=args.ray)
    built = sum(1 for _, t in rows if t > 0)
    print(f"{len(specs)} object folders in {args.out} ({built} built, {len(specs) - built} kept)")
    return 0


def _round_robin(folders: list[Path]) -> list[Path]:
    """Interleave the categories (bottle_0, bowl_0, ..., bottle_1, ...), each in its own
    order, so that a run stopped part-way leaves a subset balanced across categories."""
    by_category: dict[str, list[Path]] = {}
    for f in folders:
        by_category.setdefault(f.name.rsplit("_", 1)[0], []).append(f)
    queues = list(by_category.values())
    order = []
    for i in range(max((len(q) for q in queues), default=0)):
        order.extend(q[i] for q in queues if i < len(q))
    return order


def _absolute(path: Path) -> Path:
    """A Ray worker (on another node) does not share the driver's working directory: the
    folders it is given are absolute (the same path on every node; docs/ray.md)."""
    return path.absolute()


def _process_folders(folders: list[Path], stages: StageConfig, workers: int, log: Path,
                     desc: str, ray: str | None = None) -> int:
    folders = _round_robin([_absolute(f) for f in folders])
    with log.open("a") as fh:
        def write(row: dict) -> None:
            fh.write(json.dumps(row) + "\n")
            fh.flush()

        rows = _run_pool(_process_one, [(f, stages) for f in folders], workers, desc,
                         on_result=write, ray=ray)
    _print_totals(rows)
    return 0


def _print_totals(rows: list[dict]) -> None:
    if not rows:
        return
    n = len(rows)
    for key in ("label_s", "views_s"):
        vals = [r[key] for r in rows if r.get(key)]
        if vals:
            print(f"{key}: {sum(vals):.1f} s total, {sum(vals) / len(vals):.2f} s per object "
                  f"({len(vals)} of {n} objects did work)")
    cands = [r["n_verified"] for r in rows if r.get("n_verified")]
    pos = [r["n_positive"] for r in rows if r.get("n_verified")]
    if cands:
        print(f"candidates: {sum(cands)} verified, {sum(pos)} stable "
              f"({100.0 * sum(pos) / max(sum(cands), 1):.1f}%)")


def cmd_labels(args) -> int:
    stages = StageConfig(candidates=args.candidates, render=False)
    folders = _object_folders(args.root)
    return _process_folders(folders, stages, args.workers, args.root / "labels_log.jsonl",
                            "labels", ray=args.ray)


def cmd_views(args) -> int:
    stages = StageConfig(views=args.views, label=False)
    folders = _object_folders(args.root)
    return _process_folders(folders, stages, args.workers, args.root / "views_log.jsonl",
                            "views", ray=args.ray)


def cmd_all(args) -> int:
    cmd_objects(args)
    stages = StageConfig(candidates=args.candidates, views=args.views)
    folders = [args.out / s.name for s in args.specs]
    return _process_folders(folders, stages, args.workers, args.out / "data_log.jsonl",
                            "label+views", ray=args.ray)


def cmd_preview(args) -> int:
    import numpy as np

    from .mesh import LabelledObject
    from .preview import render_preview

    folders = _object_folders(args.root)[: args.max]
    objects = [LabelledObject.load(f) for f in folders]
    grasps = None
    if args.grasps > 0:
        from .acronym import read_acronym_h5

        grasps = []
        for f in folders:
            h5 = f / "grasps.h5"
            if not h5.is_file():
                grasps.append(np.zeros((0, 4, 4)))
                continue
            gs = read_acronym_h5(h5)
            good = np.nonzero(gs.success)[0]
            pick = good[np.linspace(0, len(good) - 1, min(args.grasps, len(good))).astype(int)] \
                if len(good) else good
            grasps.append(gs.centres[pick])
    render_preview(objects, args.out, grasps=grasps)
    print(f"wrote {args.out}")
    return 0


def cmd_ceiling(args) -> int:
    from .ceiling import write_ceiling

    try:
        js, md = write_ceiling(args.root, args.out)
    except (ValueError, FileNotFoundError) as e:
        print(f"igsf-data ceiling: {e}", file=sys.stderr)
        return 2
    print(f"wrote {js} and {md}")
    return 0


def plan_folder(folder: Path, weights: Path, config, threads: int = 1,
                robust: int = 0) -> dict:
    """One unit of ``igsf-data planned``: plan, verify and save one object folder unless
    its rows (``model.data.planned``) are fresh, then give fresh rows ``robust`` shaken
    replays each unless they have them; a summary row."""
    import torch

    from .planned import (has_robust, load_planned, plan_object, planned_is_fresh,
                          planner_identity, robust_replays, save_planned)

    torch.set_num_threads(threads)
    folder = Path(folder)
    identity = planner_identity(weights)
    fresh = planned_is_fresh(folder, identity, config)
    rows = load_planned(folder) if fresh and robust else None  # read once, when needed
    if fresh and (robust == 0 or has_robust(rows, robust)):
        return {"object": folder.name, "skipped": True}
    t0 = time.perf_counter()
    if rows is None:
        rows = plan_object(folder, _planner(weights, identity), config=config)
    if robust:
        rows.update(robust_replays(folder, rows, robust))
    seconds = time.perf_counter() - t0
    save_planned(folder, rows, identity, config, seconds)
    out = {"object": folder.name, "rows": int(len(rows["label"])),
           "stable": int(rows["label"].sum()), "planned_s": round(seconds, 3)}
    if robust:
        out["robust_stable"] = round(float(rows["robust_label"].mean()), 4)
    return out


_PLANNERS: dict = {}


def _planner(weights, identity):
    """The planner of a weights file, kept per process (one pool worker plans many
    objects) under its :func:`~model.data.planned.planner_identity`."""
    from ..planner import Planner

    if identity not in _PLANNERS:
        _PLANNERS.clear()
        _PLANNERS[identity] = Planner.from_weights(weights)
    return _PLANNERS[identity]


def cmd_planned(args) -> int:
    from .planned import PlannedConfig
    from .views import VIEWS_FILE

    from ..weights import SHIPPED

    weights = SHIPPED if args.weights is None else args.weights
    if not Path(weights).is_file():
        print(f"igsf-data planned: no weights file {weights}", file=sys.stderr)
        return 2
    try:
        config = PlannedConfig(views=args.views, grasps=args.grasps)
    except ValueError as e:
        print(f"igsf-data planned: {e}", file=sys.stderr)
        return 2
    folders = [f for f in _object_folders(args.root) if (f / VIEWS_FILE).is_file()]
    if not folders:
        print(f"igsf-data planned: no object folder under {args.root} has {VIEWS_FILE} "
              f"(igsf-data views first)", file=sys.stderr)
        return 2
    if args.robust < 0:
        print("igsf-data planned: --robust must be >= 0", file=sys.stderr)
        return 2
    items = [(_absolute(f), Path(weights).absolute(), config, 1, args.robust)
             for f in _round_robin(folders)]
    with (args.root / "planned_log.jsonl").open("a") as fh:
        def write(row: dict) -> None:
            fh.write(json.dumps(row) + "\n")
            fh.flush()

        rows = _run_pool(plan_folder, items, args.workers, "planned", on_result=write,
                         ray=args.ray)
    done = [r for r in rows if not r.get("skipped")]
    if done:
        n, k = sum(r["rows"] for r in done), sum(r["stable"] for r in done)
        secs = sum(r["planned_s"] for r in done)
        print(f"planned: {len(done)} objects ({len(rows) - len(done)} already fresh), {n} rows, "
              f"{k} held and lifted level ({100.0 * k / max(n, 1):.1f}%), {secs:.1f} s "
              f"({secs / len(done):.2f} s per object)")
    else:
        print(f"planned: all {len(rows)} objects already fresh")
    return 0


def cmd_list_test(args) -> int:
    from .objects import split_specs

    for s in split_specs("test"):
        print(f"{s.name}\t{s.category}\t{s.seed}")
    return 0


def cmd_demo(args) -> int:
    """A few test objects, fully labelled and rendered, plus a preview with grasps."""
    from .objects import split_specs

    specs = split_specs("test")[: args.count]
    args.out.mkdir(parents=True, exist_ok=True)
    for s in specs:
        _build_one(s, args.out)
    stages = StageConfig(candidates=args.candidates, views=2)
    rows = _run_pool(_process_one, [(_absolute(args.out / s.name), stages) for s in specs],
                     args.workers, "demo", ray=args.ray)
    _print_totals(rows)
    preview = args.out / "preview.png"
    cmd_preview(argparse.Namespace(root=args.out, out=preview, max=len(specs), grasps=4))
    return 0


def cmd_import_acronym(args) -> int:
    """Real ACRONYM grasp files (+ their meshes) -> object folders (``importer.py``)."""
    from .importer import (OVERLAY_WARN, ImportConfig, ImportFailure, find_grasp_files,
                           run_import)

    try:
        cfg = ImportConfig(mesh_root=args.mesh_root, out=args.out, regions=args.regions,
                           shape_id=args.shape_id, category=args.category, up=args.up)
        files = find_grasp_files(args.grasps, classes=args.classes, limit=args.limit)
        cfg.check_files(files)
    except ImportFailure as exc:
        print(f"igsf-data import-acronym: {exc}", file=sys.stderr)
        return 2

    def report(row: dict) -> None:
        if row["status"] == "failed":
            tqdm.write(f"igsf-data import-acronym: {row['error']}", file=sys.stderr)
        elif row.get("overlay", 0) > OVERLAY_WARN:
            tqdm.write(f"igsf-data import-acronym: {row['object']}: the AffordanceNet shape "
                       f"overlays the mesh poorly (mean distance {row['overlay']} bounding-"
                       "sphere radii); check that both are the same model", file=sys.stderr)

    rows = run_import(files, cfg, on_row=report)
    n = {s: sum(r["status"] == s for r in rows) for s in ("imported", "kept", "failed")}
    files_word = "grasp file" if len(rows) == 1 else "grasp files"
    print(f"{len(rows)} {files_word}: {n['imported']} imported, {n['kept']} kept (already in "
          f"{args.out}), {n['failed']} failed; log: {args.out / 'import_log.jsonl'}")
    done = [r for r in rows if r["status"] == "imported"]
    for r in done[:10]:
        regions = ", ".join(f"{k} {v}" for k, v in r["regions"].items())
        overlay = f", overlay {r['overlay']} at yaw {r['yaw_deg']}" if "overlay" in r else ""
        print(f"  {r['object']}: {r['category']}, {r['faces']} faces ({regions}), "
              f"{r['n_grasps']} grasps ({r['n_stable']} stable), regions from "
              f"{r['regions_from']}{overlay}")
    if len(done) > 10:
        print(f"  ... and {len(done) - 10} more")
    return 1 if n["failed"] else 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="igsf-data", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)

    def add_workers(sp):
        sp.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
        ray_backend.add_ray_argument(sp, "the objects")

    def add_split(sp):
        sp.add_argument("--split", choices=list(SPLITS), required=True)
        sp.add_argument("--count", type=int, default=None,
                        help="number of training objects (required for --split train)")
        sp.add_argument("--out", type=Path, required=True, help="data folder to write")
        sp.add_argument("--categories", type=lambda s: [c for c in s.split(",") if c],
                        default=None, help="comma-separated: only these categories' objects "
                        "of the split (the same objects, under the same names)")
        sp.add_argument("--start", type=int, default=0,
                        help="skip the split's first N objects (before --categories): "
                             "--count 700 --start 400 makes objects 400-699 only")

    sp = sub.add_parser("objects", help="write object folders for a split")
    add_split(sp)
    add_workers(sp)
    sp.set_defaults(fn=cmd_objects)

    sp = sub.add_parser("labels", help="ACRONYM-style grasp labels (grasps.h5) per object")
    sp.add_argument("--root", type=Path, required=True)
    sp.add_argument("--candidates", type=int, default=StageConfig.candidates,
                    help="antipodal candidates verified per object")
    add_workers(sp)
    sp.set_defaults(fn=cmd_labels)

    sp = sub.add_parser("views", help="partial-view clouds (views.npz) per object")
    sp.add_argument("--root", type=Path, required=True)
    sp.add_argument("--views", type=int, default=StageConfig.views)
    add_workers(sp)
    sp.set_defaults(fn=cmd_views)

    sp = sub.add_parser("all", help="objects, labels and views for a split")
    add_split(sp)
    sp.add_argument("--candidates", type=int, default=StageConfig.candidates)
    sp.add_argument("--views", type=int, default=StageConfig.views)
    add_workers(sp)
    sp.set_defaults(fn=cmd_all)

    sp = sub.add_parser("preview", help="PNG of objects coloured by region (+ labelled grasps)")
    sp.add_argument("--root", type=Path, required=True)
    sp.add_argument("--out", type=Path, default=Path("preview.png"))
    sp.add_argument("--max", type=int, default=10, help="at most this many objects")
    sp.add_argument("--grasps", type=int, default=3, help="stable grasps drawn per object")
    sp.set_defaults(fn=cmd_preview)

    sp = sub.add_parser("ceiling", help="per category and task, the labelled grasps that "
                        "lift level and touch the task's targets (what a planner can reach)")
    sp.add_argument("--root", type=Path, required=True, help="labelled object folders")
    sp.add_argument("--out", type=Path, default=Path("reports/label_ceiling"),
                    help="writes OUT.json and OUT.md (default reports/label_ceiling)")
    sp.set_defaults(fn=cmd_ceiling)

    sp = sub.add_parser("planned", help="the planner's best grasps on some views of each "
                        "object, verified in the label physics (planned.npz), for the held "
                        "judgement (igsf-train --held-planned)")
    sp.add_argument("--root", type=Path, required=True, help="object folders with views")
    sp.add_argument("--weights", type=Path, default=None,
                    help="the planner's weights (default: the shipped ones)")
    sp.add_argument("--views", type=int, default=4, help="views planned per object")
    sp.add_argument("--grasps", type=int, default=16, help="best grasps kept per view")
    sp.add_argument("--robust", type=int, default=0, metavar="K",
                    help="replay every row K times with its pose shaken by 2 mm / 2 deg "
                         "(robust labels for the crop judgement; added to fresh rows)")
    add_workers(sp)
    sp.set_defaults(fn=cmd_planned)

    sp = sub.add_parser("list-test", help="print the 50 fixed test objects")
    sp.set_defaults(fn=cmd_list_test)

    sp = sub.add_parser("demo", help="a few test objects, labelled, rendered and previewed")
    sp.add_argument("--out", type=Path, default=Path("data/demo"))
    sp.add_argument("--count", type=int, default=4)
    sp.add_argument("--candidates", type=int, default=200)
    add_workers(sp)
    sp.set_defaults(fn=cmd_demo)

    sp = sub.add_parser(
        "import-acronym",
        help="object folders from real ACRONYM grasp files and their ShapeNetSem meshes",
        description="Turn real ACRONYM grasp files into object folders (see docs/real_data.md): "
                    "the scaled mesh is stood up along +z on z = 0 (the same rigid transform "
                    "moves the grasps), its faces get regions, and object.json, one OBJ per "
                    "region and grasps.h5 are written. Existing folders are kept.")
    sp.add_argument("--grasps", type=Path, required=True,
                    help="an ACRONYM .h5 grasp file, or a folder of them")
    sp.add_argument("--mesh-root", type=Path, required=True,
                    help="folder the files' object/file paths are looked up under "
                         "(as written, without a leading meshes/, or by file name)")
    sp.add_argument("--out", type=Path, required=True, help="data folder to write")
    sp.add_argument("--regions", type=Path, default=None,
                    help="per-face regions: a .npy of region names or indices, a folder of "
                         "<grasp file stem>.npy / <mesh stem>.npy, or a 3D AffordanceNet "
                         "pickle (with --shape-id); default: every face is body")
    sp.add_argument("--shape-id", default=None,
                    help="the 3D AffordanceNet shape_id whose labels --regions transfers")
    sp.add_argument("--category", default=None,
                    help="category for object.json (default: the ShapeNetSem class, "
                         "lower-cased: Mug -> mug)")
    sp.add_argument("--classes", type=lambda s: [c for c in s.split(",") if c], default=None,
                    help="only grasp files of these ACRONYM classes, comma-separated "
                         "(the file-name prefix: Mug,Bottle)")
    sp.add_argument("--up", default="z", choices=["x", "y", "z", "-x", "-y", "-z"],
                    help="the models' up axis in their own frame (default z, as most "
                         "ShapeNetSem models)")
    sp.add_argument("--limit", type=int, default=None, help="only the first N grasp files")
    sp.set_defaults(fn=cmd_import_acronym)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "split", None) == "train" and not args.count:
        print("igsf-data: --split train needs --count N", file=sys.stderr)
        return 2
    if getattr(args, "split", None) is not None:
        from .objects import split_specs

        try:  # once, for the command: a bad split, count or category is one line here
            args.specs = split_specs(args.split, args.count, args.categories, args.start)
        except ValueError as e:
            print(f"igsf-data: {e}", file=sys.stderr)
            return 2
    ray = getattr(args, "ray", None)
    if ray is not None:
        ray_backend.need_ray("igsf-data")  # before any work, not after the objects
    try:
        with sigterm_exits(), (ray_backend.connected(ray, args.workers, "igsf-data")
                               if ray is not None else contextlib.nullcontext()):
            return args.fn(args)
    except (KeyboardInterrupt, SystemExit) as stop:
        code = 130 if isinstance(stop, KeyboardInterrupt) else stop.code
        if not isinstance(code, int) or code < 128:
            raise  # an ordinary exit, not a signal
        print("\nigsf-data: stopped; the finished objects are kept, and the same command "
              "resumes from them", file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
