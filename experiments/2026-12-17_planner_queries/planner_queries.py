"""Choose how many grasp-field queries the planner asks per cloud, on the validation
objects, then measure the choice once on the test objects.

    make data-val data-test
    # grid on data/val, pick, test (--update-card: + record it in the card):
    .venv/bin/python experiments/2026-12-17_planner_queries/planner_queries.py

The grasp field is implicit: it answers at any query point, and the network trains with
``cfg.grasp_field.num_queries`` FPS queries per cloud. At inference more queries give
the ranking more candidates. Each count is scored on the validation objects (1 view per
object by default, the five tasks) by top-1 precision; a count may not lower top-1 task
alignment by more than ``--max-ta-drop``, nor the share of top grasps that hold in the
label physics (``top1_held``, ``igsf-eval --verify``) by more than ``--max-held-drop``,
against the training count, and ties go to the smaller count (the cheaper one). The hold
rate is part of the rule because more queries raise label-matching precision and lower
it (experiments/2026-12-17_val50_candidates/val50_candidates.md). Only the training count
and the winner run
on the test objects, so the test numbers are not tuned on. Writes JSON + Markdown;
``--update-card`` records the winner as ``planner.num_queries`` in the weights' card,
which ``Planner.from_weights`` reads.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch


def score(planner, folders, views_per_object: int = 1, plans: list | None = None) -> dict:
    """The planner's top-1 shares (with the hold rate) on ``folders``; ``plans``, when a
    list, receives the per-plan rows (``evaluate_planner``)."""
    from model.evaluate import evaluate_planner

    r = evaluate_planner(planner, folders, views_per_object=views_per_object, progress=False,
                         verify=True, plans=plans)
    keep = ("top1_precision", "top1_held", "top1_task_alignment_mean", "top1_task_alignment",
            "feasible_share", "mesh_collision_free_share", "plans")
    return {k: r[k] for k in keep}


def plan_ms(planner, folders, tasks=("handover", "pour", "drink", "lift", "grasp")) -> float:
    """Median wall time of one plan (first view of each object, tasks in turn)."""
    from model.data.views import load_views

    clouds = [load_views(f)[0].points for f in folders]
    planner.plan(clouds[0], tasks[0])  # warm-up
    times = []
    for i, c in enumerate(clouds):
        t0 = time.perf_counter()
        planner.plan(c, tasks[i % len(tasks)], num_grasps=5)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1000.0)


def table(rows: list[tuple[int, dict]]) -> list[str]:
    lines = ["| queries | top-1 precision | top-1 held | task alignment (mean) | pour | "
             "handover | drink | lift | grasp | feasible | mesh collision-free | plan p50 ms |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for q, r in rows:
        ta = r["top1_task_alignment"]
        lines.append(f"| {q} | {r['top1_precision']:.3f} | {r['top1_held']:.3f} | "
                     f"{r['top1_task_alignment_mean']:.3f} | "
                     + " | ".join(f"{ta[t]:.2f}" for t in ("pour", "handover", "drink", "lift",
                                                            "grasp"))
                     + f" | {r['feasible_share']:.3f} | {r['mesh_collision_free_share']:.3f} | "
                     + (f"{r['plan_p50_ms']:.0f} |" if "plan_p50_ms" in r else "|"))
    return lines


def main(argv=None) -> int:
    from model.data.dataset import object_folders
    from model.planner import Planner
    from model.weights import load_checked, read_card, write_card

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", type=Path, default=Path("model/weights/igsf_compact.safetensors"))
    p.add_argument("--val", type=Path, default=Path("data/val"))
    p.add_argument("--test", type=Path, default=Path("data/test"))
    p.add_argument("--grid", default="256,512,768,1024", help="query counts to try")
    p.add_argument("--max-ta-drop", type=float, default=0.015)
    p.add_argument("--max-held-drop", type=float, default=0.0,
                   help="how much lower top1_held than the training count's may be")
    p.add_argument("--views-per-object", type=int, default=1)
    p.add_argument("--update-card", action="store_true")
    p.add_argument("--out", type=Path, default=Path(__file__).with_name("planner_queries"))
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    net, card = load_checked(a.weights)
    trained = int(net.cfg.grasp_field.num_queries)
    grid = sorted({trained, *(int(x) for x in a.grid.split(","))})
    val = object_folders(a.val)
    rows = []
    for q in grid:
        t0 = time.perf_counter()
        planner = Planner(net, num_queries=q)
        r = score(planner, val, a.views_per_object)
        r["plan_p50_ms"] = plan_ms(planner, val)
        rows.append((q, r))
        print(f"val  {q:5d} queries: precision {r['top1_precision']:.3f}, held "
              f"{r['top1_held']:.3f}, task alignment "
              f"{r['top1_task_alignment_mean']:.3f} ({time.perf_counter() - t0:.0f} s)",
              flush=True)
    base = dict(rows)[trained]
    ok = [(q, r) for q, r in rows
          if r["top1_task_alignment_mean"] >= base["top1_task_alignment_mean"] - a.max_ta_drop
          and r["top1_held"] >= base["top1_held"] - a.max_held_drop]
    chosen = max(ok, key=lambda qr: (qr[1]["top1_precision"], -qr[0]))[0]
    test = object_folders(a.test)
    tests = []
    for q in sorted({trained, chosen}):
        r = score(Planner(net, num_queries=q), test)
        tests.append((q, r))
        print(f"test {q:5d} queries: precision {r['top1_precision']:.3f}, held "
              f"{r['top1_held']:.3f}, task alignment "
              f"{r['top1_task_alignment_mean']:.3f}", flush=True)
    result = {"weights": str(a.weights), "sha256": card["sha256"], "trained_queries": trained,
              "val": {"objects": len(val), "views_per_object": a.views_per_object,
                      "rows": dict(rows)},
              "max_ta_drop": a.max_ta_drop, "max_held_drop": a.max_held_drop,
              "chosen": chosen, "test": {"objects": len(test), "rows": dict(tests)}}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [f"# Grasp-field queries per cloud ({a.weights.name})", "",
             f"The network trained with {trained} queries per cloud of "
             f"{net.cfg.encoder.num_points} points. Chosen on {len(val)} validation objects "
             f"(`{a.val}`, {a.views_per_object} view(s) each, 5 tasks): **{chosen}**, the "
             f"highest top-1 precision among the counts that keep task alignment within "
             f"{a.max_ta_drop} and the hold rate (top-1 held, the label physics) within "
             f"{a.max_held_drop} of {trained}'s.", "",
             f"Validation ({len(val)} objects):", "", *table(rows), "",
             f"Test ({len(test)} objects; only the training count and the choice are run):",
             "", *table(tests), "",
             "plan p50 ms: the median wall time of one plan over the validation objects' "
             "first views, single-threaded, every count in the same run (compare the counts "
             "with each other, not with other runs: this machine is shared).", "",
             "`python experiments/2026-12-17_planner_queries/planner_queries.py` regenerates "
             "this; `--update-card` "
             "records the choice in the weights' card, which the shipped card does not "
             "(see `model/weights/igsf_compact.md`)."]
    a.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out.with_suffix('.md')}")
    if a.update_card:
        card = read_card(a.weights)
        card["planner"] = {"num_queries": chosen,
                           "chosen_by": "experiments/2026-12-17_planner_queries/planner_queries.py "
                                        f"on {len(val)} "
                                        f"validation objects ({a.out.with_suffix('.md')})"}
        write_card(a.weights, card)
        print(f"recorded planner.num_queries = {chosen} in {a.weights.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
