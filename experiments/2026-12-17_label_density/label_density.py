"""How much of the top-1 precision the label density decides (issue B).

Top-1 precision counts a top grasp as a hit when a labelled stable grasp lies within 2 cm
and 20° of it. The test objects' labels verify 600 antipodal candidates each in PyBullet
(573 labelled grasps per object on average, stable or not); ACRONYM, the paper's data, has 2,000
verified grasps per object. A top grasp the labels never tried counts as a miss whatever it would
do. This scores the same plans against two labellings of the same objects and views:

    make data-test data-test-dense      # 600 and 2,000 candidates per object
    .venv/bin/python experiments/2026-12-17_label_density/label_density.py \
        --sparse data/test --dense data/test_dense

It plans each setting (``--settings λ:γ,...``, the ranking ``S + λA − γθ``) once on the
sparse folders' views, then judges every top grasp against both labellings
(``model.evaluate.rejudge_plans``); p is the exact McNemar test of the plans whose
judgement differs. ``--plans FILE`` (rows of ``igsf-eval --plans-out``) judges plans
made before instead of planning. Writes JSON + Markdown to ``--out``.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path



def label_counts(folders) -> dict:
    from model.data.acronym import read_acronym_h5

    n = stable = 0
    for f in folders:
        gs = read_acronym_h5(f / "grasps.h5")
        n, stable = n + len(gs), stable + int(gs.success.sum())
    return {"objects": len(folders), "grasps": n, "stable": stable,
            "grasps_per_object": n / max(len(folders), 1)}


def summarise(rows: list[dict]) -> dict:
    from model.evaluate import top1_label_metrics

    m = top1_label_metrics(rows)
    return {"plans": len(rows), "top1_precision": m["top1_precision"],
            "top1_unlabelled_share": m["top1_unlabelled_share"],
            "top1_precision_labelled": m["top1_precision_labelled"],
            "per_category": m["top1_precision_per_category"]}


def plan_rows(setting: str, a: argparse.Namespace) -> list[dict]:
    import torch

    from model.data.dataset import object_folders
    from model.evaluate import evaluate_planner
    from model.planner import Planner

    torch.set_num_threads(1)
    lam, gamma = (float(x) for x in setting.split(":"))
    planner = Planner.from_weights(a.weights, lam=lam, antipodal_weight=gamma)
    rows: list[dict] = []
    evaluate_planner(planner, object_folders(a.sparse), views_per_object=a.views_per_object,
                     plans=rows, progress=not a.no_progress)
    return rows


def main(argv=None) -> int:
    from model.data.dataset import object_folders
    from model.evaluate import paired_comparison, rejudge_plans

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sparse", type=Path, default=Path("data/test"))
    p.add_argument("--dense", type=Path, default=Path("data/test_dense"))
    p.add_argument("--weights", type=Path,
                   default=Path("model/weights/igsf_compact.safetensors"))
    p.add_argument("--settings", default="1:0,1.5:0.01",
                   help="comma-separated λ:γ rankings to plan with (the first is the default)")
    p.add_argument("--plans", type=Path, nargs="*", default=None,
                   help="igsf-eval --plans-out files to judge instead of planning")
    p.add_argument("--views-per-object", type=int, default=1)
    p.add_argument("--out", type=Path, default=Path(__file__).with_name("label_density"))
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    for folder in (a.sparse, a.dense):
        if not folder.is_dir():
            p.error(f"{folder} is not a folder of labelled objects (make data-test "
                    "data-test-dense)")
    dense = object_folders(a.dense)
    t0 = time.perf_counter()
    if a.plans:
        runs = {str(f): [json.loads(x) for x in f.read_text().splitlines() if x.strip()]
                for f in a.plans}
    else:
        runs = {s: plan_rows(s, a) for s in a.settings.split(",") if s}
    res: dict = {"sparse": {"folder": str(a.sparse), **label_counts(object_folders(a.sparse))},
                 "dense": {"folder": str(a.dense), **label_counts(dense)},
                 "weights": str(a.weights), "runs": {}}
    dense_rows = {}
    for name, rows in runs.items():
        dense_rows[name] = rejudge_plans(rows, dense)
        cmp = paired_comparison(rows, dense_rows[name], keys=("hit", "labelled"))
        res["runs"][name] = {"sparse": summarise(rows), "dense": summarise(dense_rows[name]),
                             "sparse_vs_dense": cmp}
    names = list(runs)
    if len(names) > 1:  # each later setting against the first, judged by the dense labels
        res["against_first_dense"] = {
            n: paired_comparison(dense_rows[names[0]], dense_rows[n], keys=("hit",))
            for n in names[1:]}
    res["wall_s"] = round(time.perf_counter() - t0, 1)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.with_suffix(".json").write_text(json.dumps(res, indent=2) + "\n")
    a.out.with_suffix(".md").write_text(markdown(res, a) + "\n")
    print(markdown(res, a))
    return 0


def markdown(res: dict, a: argparse.Namespace) -> str:
    s, d = res["sparse"], res["dense"]
    lines = ["# Top-1 precision and the density of the labels", "",
             f"The same plans ({a.views_per_object} view per object, five tasks) judged "
             f"against two labellings of the same {s['objects']} objects: `{s['folder']}` "
             f"({s['grasps_per_object']:.0f} labelled grasps per object, "
             f"{s['stable']} stable of {s['grasps']}) and `{d['folder']}` "
             f"({d['grasps_per_object']:.0f} per object, {d['stable']} stable of "
             f"{d['grasps']}). Unlabelled: the top grasp has no labelled candidate, stable "
             "or not, within 2 cm and 20°. p: exact McNemar test of the plans whose "
             "judgement differs.", "",
             "| ranking | plans | precision (sparse) | precision (dense) | p | unlabelled "
             "(sparse) | unlabelled (dense) | precision where labelled (sparse / dense) |",
             "|---|---|---|---|---|---|---|---|"]
    for name, r in res["runs"].items():
        sp, de, c = r["sparse"], r["dense"], r["sparse_vs_dense"]["hit"]
        lines.append(f"| {name} | {sp['plans']} | {sp['top1_precision']:.3f} "
                     f"| {de['top1_precision']:.3f} | {c['p_value']:.2g} "
                     f"| {sp['top1_unlabelled_share']:.3f} | {de['top1_unlabelled_share']:.3f} "
                     f"| {sp['top1_precision_labelled']:.3f} / "
                     f"{de['top1_precision_labelled']:.3f} |")
    first = next(iter(res["runs"].values()))
    cats = list(first["sparse"]["per_category"])
    lines += ["", "Per category, the first ranking (sparse → dense):", "",
              "| " + " | ".join(cats) + " |", "|" + "---|" * len(cats),
              "| " + " | ".join(f"{first['sparse']['per_category'][c]:.2f} → "
                                f"{first['dense']['per_category'][c]:.2f}" for c in cats) + " |"]
    for name, c in res.get("against_first_dense", {}).items():
        h = c["hit"]
        lines += ["", f"Dense labels, {name} against {next(iter(res['runs']))}: precision "
                  f"{h['a']:.3f} → {h['b']:.3f} ({h['a_only']} plans lost, {h['b_only']} "
                  f"gained, p = {h['p_value']:.2g})."]
    lines += ["", "`python experiments/2026-12-17_label_density/label_density.py "
              f"--sparse {s['folder']} --dense "
              f"{d['folder']}` regenerates this ({res['wall_s']:.0f} s here)."]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
