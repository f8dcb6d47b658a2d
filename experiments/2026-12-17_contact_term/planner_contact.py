"""Choose the weights of the planner's ranking ``S + λA − γθ`` on the validation objects,
then measure the choice once on the test objects.

    make data-val data-test
    # grid on data/val, pick, test:
    .venv/bin/python experiments/2026-12-17_contact_term/planner_contact.py

θ is the contact angle (``model.contacts``): degrees between the closing axis and the
observed surface at the finger contacts. The object's friction is not in the cloud, and
on low-friction objects only the grasps whose contacts lie inside a narrow friction cone
hold; preferring small θ prefers those. Each ``λ:γ`` setting of ``--grid`` plans the
validation objects (``--views-per-object`` views, the five tasks) and is paired plan by
plan with the paper's ranking ``1:0`` (exact McNemar p per outcome). A setting
qualifies unless it is significantly worse (lower, with McNemar p < ``--alpha``) than the
paper's ranking in top-1 task alignment or in the share of top grasps that hold in the
label physics (``top1_held``), or its task alignment falls under ``--min-ta``; of those
the highest top-1 precision wins (ties: the first in the grid). On 750 plans a drop of a
few plans either way is noise (30-50 plans change outcome each way between any two
settings), so the rule asks for evidence of a loss rather than none at all. Only the
baseline and the winner run on the test objects, where the same rule says whether the
choice holds up. Writes JSON + Markdown; the planner's defaults
(``model.planner.ANTIPODAL_WEIGHT`` and ``DEFAULT_LAM``) are set by hand, from this and
from the simulation protocol (``sim_contact.py`` beside this file).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

# planner_queries.score, from the experiment beside this one
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "2026-12-17_planner_queries"))

BASE = (1.0, 0.0)
TASKS = ("pour", "handover", "drink", "lift", "grasp")
OUTCOME = {"held": "the hold rate", "aligned": "task alignment"}


def parse_grid(text: str) -> list[tuple[float, float]]:
    out = []
    for item in text.split(","):
        lam, _, gamma = item.partition(":")
        out.append((float(lam), float(gamma or 0.0)))
    return out


def run(weights: str, data: str, lam: float, gamma: float, views_per_object: int) -> dict:
    """One setting on one folder of objects: the report's top-1 shares and the plan rows."""
    import torch
    from planner_queries import score

    from model.data.dataset import labelled_folders
    from model.planner import Planner

    torch.set_num_threads(1)
    planner = Planner.from_weights(weights, lam=lam, antipodal_weight=gamma)
    rows: list[dict] = []
    t0 = time.perf_counter()
    r = score(planner, labelled_folders(data), views_per_object, plans=rows)
    return {**r, "seconds": time.perf_counter() - t0, "rows": rows}


def qualifies(base: dict, r: dict, alpha: float, min_ta: float) -> bool:
    """Not significantly worse than ``base`` in held or task alignment, and on target."""
    if r["top1_task_alignment_mean"] < min_ta:
        return False
    return not losses(base, r, alpha)


def losses(base: dict, r: dict, alpha: float) -> dict[str, float]:
    """The outcomes (held, aligned) where ``r`` is significantly worse than ``base``: p."""
    from model.evaluate import paired_comparison

    if r is base:
        return {}
    cmp = paired_comparison(base["rows"], r["rows"], keys=("held", "aligned"))
    return {k: cmp[k]["p_value"] for k in ("held", "aligned")
            if cmp[k]["b"] < cmp[k]["a"] and cmp[k]["p_value"] < alpha}


def table(results: dict, base_key: str) -> list[str]:
    from model.evaluate import paired_comparison

    lines = ["| λ | γ (per °) | top-1 precision | p | top-1 held | p | task alignment | p | "
             + " | ".join(TASKS) + " | feasible |",
             "|---|---|---|---|---|---|---|---|" + "---|" * len(TASKS) + "---|"]
    base = results[base_key]
    for key, r in results.items():
        lam, gamma = key.split(":")
        outcomes = ("hit", "held", "aligned")
        if key == base_key:
            ps = dict.fromkeys(outcomes, "")
        else:
            cmp = paired_comparison(base["rows"], r["rows"], keys=outcomes)
            ps = {k: f"{cmp[k]['p_value']:.2g}" for k in outcomes}
        ta = r["top1_task_alignment"]
        lines.append(f"| {lam} | {gamma} | {r['top1_precision']:.3f} | {ps['hit']} | "
                     f"{r['top1_held']:.3f} | {ps['held']} | "
                     f"{r['top1_task_alignment_mean']:.3f} | {ps['aligned']} | "
                     + " | ".join(f"{ta[t]:.2f}" for t in TASKS)
                     + f" | {r['feasible_share']:.3f} |")
    return lines


def main(argv=None) -> int:
    from model.weights import check_weights

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", type=Path, default=Path("model/weights/igsf_compact.safetensors"))
    p.add_argument("--val", type=Path, default=Path("data/val"))
    p.add_argument("--test", type=Path, default=Path("data/test"))
    p.add_argument("--grid", default="1:0.01,1.5:0.01,2:0.01,2:0.02",
                   help="λ:γ settings to try beside the paper's 1:0")
    p.add_argument("--alpha", type=float, default=0.05,
                   help="a loss in held or task alignment at McNemar p below this disqualifies")
    p.add_argument("--min-ta", type=float, default=0.90, help="the task-alignment target")
    p.add_argument("--views-per-object", type=int, default=3)
    p.add_argument("--workers", type=int, default=2, help="settings evaluated at once")
    p.add_argument("--out", type=Path, default=Path(__file__).with_name("planner_contact"))
    a = p.parse_args(argv)
    card = check_weights(a.weights)
    grid = [BASE] + [s for s in parse_grid(a.grid) if s != BASE]
    keys = [f"{lam:g}:{gamma:g}" for lam, gamma in grid]
    val: dict[str, dict] = {}
    with ProcessPoolExecutor(max_workers=max(1, a.workers)) as pool:
        futs = {k: pool.submit(run, str(a.weights), str(a.val), lam, gamma, a.views_per_object)
                for k, (lam, gamma) in zip(keys, grid, strict=True)}
        for k in keys:
            val[k] = r = futs[k].result()
            print(f"val  λ:γ {k:>9}: precision {r['top1_precision']:.3f}, held "
                  f"{r['top1_held']:.3f}, task alignment {r['top1_task_alignment_mean']:.3f} "
                  f"({r['seconds']:.0f} s)", flush=True)
        base = val[keys[0]]
        ok = [k for k in keys if qualifies(base, val[k], a.alpha, a.min_ta)]
        chosen = (max(ok, key=lambda k: (val[k]["top1_precision"], -keys.index(k))) if ok
                  else keys[0])
        test_keys = list(dict.fromkeys([keys[0], chosen]))
        futs = {k: pool.submit(run, str(a.weights), str(a.test), *grid[keys.index(k)], 1)
                for k in test_keys}
        test = {k: futs[k].result() for k in test_keys}
    confirmed = qualifies(test[keys[0]], test[chosen], a.alpha, a.min_ta)
    worse = losses(test[keys[0]], test[chosen], a.alpha)
    for k, r in test.items():
        print(f"test λ:γ {k:>9}: precision {r['top1_precision']:.3f}, held "
              f"{r['top1_held']:.3f}, task alignment {r['top1_task_alignment_mean']:.3f}")
    n_val = len({row["object"] for row in base["rows"]})
    n_test = len({row["object"] for row in test[keys[0]]["rows"]})
    result = {"weights": str(a.weights), "sha256": card["sha256"],
              "alpha": a.alpha, "min_ta": a.min_ta, "qualified": ok,
              "confirmed_on_test": confirmed,
              "chosen": chosen,
              "val": {"objects": n_val, "views_per_object": a.views_per_object,
                      "settings": {k: {x: v for x, v in r.items() if x != "rows"}
                                   for k, r in val.items()}},
              "test": {"objects": n_test, "views_per_object": 1,
                       "settings": {k: {x: v for x, v in r.items() if x != "rows"}
                                    for k, r in test.items()}}}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [f"# The ranking S + λA − γθ ({a.weights.name})", "",
             "θ: degrees between the closing axis and the observed surface at the finger "
             "contacts (`model/contacts.py`). Every setting is paired plan by plan with the "
             "paper's ranking (λ = 1, γ = 0); p is the exact McNemar test of its "
             "discordant plans.", "",
             f"Chosen on {n_val} validation objects (`{a.val}`, {a.views_per_object} view(s) "
             f"each, 5 tasks, {base['plans']} plans): **λ:γ = {chosen}**, the highest top-1 "
             f"precision among the settings that are not significantly worse (McNemar p < "
             f"{a.alpha}) than the paper's ranking in task alignment or in the hold rate "
             f"(top-1 held, the label physics) and keep task alignment at {a.min_ta} or "
             f"more: {', '.join(ok)}.", "",
             "Validation:", "", *table(val, keys[0]), "",
             f"Test ({n_test} objects, 1 view each; only the paper's ranking and the choice "
             "are run):", "", *table(test, keys[0]), "",
             ("On the test objects the choice holds up: not significantly worse than the "
              "paper's ranking in held or task alignment." if confirmed else
              "On the test objects the choice is significantly worse than the paper's "
              "ranking in " + ", ".join(f"{OUTCOME[k]} (p = {p:.2g})" for k, p in worse.items())
              + "."), "",
             "`python experiments/2026-12-17_contact_term/planner_contact.py` regenerates "
             "this (about "
             f"{sum(r['seconds'] for r in [*val.values(), *test.values()]) / 60:.0f} "
             f"CPU-minutes, {a.workers} settings at a time)."]
    a.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
