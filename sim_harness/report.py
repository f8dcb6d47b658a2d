"""The benchmark report: from one or more result folders (``trials.jsonl``), the paper's
Tables 3-6 with our numbers beside the paper's (docs/design.md §7), paired t-tests with
Holm-Bonferroni, a failure breakdown, Markdown + PNG plots + ``summary.json``.

``summary.json`` maps every method name to at least ``trials``, ``gsr``, ``ta``,
``inside``, ``kinematic_validity`` (percent, 0-100, mean over object-task pairs) and
``pose_mse`` (m²), plus their ``*_std`` over pairs, the spatial precision, per-task
numbers and the run's wall time; a clutter run (``METHOD+clutter``) adds ``clutter``
(``metrics.clutter_summary``: neighbours disturbed, the plane estimate's error). NaN
(undefined, e.g. no ground truth) is written as null.
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from .clutter import CLUTTER_TAG
from .methods import ABLATION_REFERENCE, MAIN_METHODS, NETWORK_ABLATIONS, label
from .metrics import (
    PRECISION_THRESHOLDS,
    UP_TOLERANCE_DEG,
    clutter_summary,
    metric_values,
    pair_key,
    pair_table,
    summarize,
)
from .runner import RUNS_FILE, latest_rows, read_rows
from .stats import format_p, paired_tests

#: The paper's numbers (docs/design.md §7). Missing entries are printed as "—".
PAPER = {
    "igsf": {"gsr": 95.1, "pose_mse": 0.018, "ta": 91.2, "inside": 100.0},
    "task_agnostic": {"gsr": 92.4, "pose_mse": 0.045, "ta": 12.0, "inside": 100.0},
}
PAPER_PRECISION = {"igsf": {0.01: 14.5, 0.03: 44.2, 0.05: 71.3, 0.10: 94.2}}

DEFINITIONS = [
    (
        "GSR",
        "% of trials where the object ends >= 0.1 m above its start (less the 5 mm IK "
        "tolerance) and still touches both fingers after the 5 s hold",
    ),
    (
        "TA",
        "% of trials whose finger-object contacts at closing fall in the task's target "
        "region: both fingers touch and the region of each finger (largest total normal "
        "force, ground-truth face labels) is a target region of the task on this object",
    ),
    (
        "INSIDE",
        "% of trials whose grasp centre (executed grasp, else the top returned one) "
        "lies inside the object's convex hull (to within 2 mm, twice the depth noise)",
    ),
    (
        "Kin. validity",
        "% of trials whose top returned grasp (or its 180° twin) is reachable by "
        "IK within the joint limits and 5 mm / 3° and collision-free at the "
        "pre-grasp and along the approach, the hand opened as the run opens it (the "
        "answer's `opening`, or fully with `--pregrasp full`)",
    ),
    (
        "Pose MSE (m²)",
        "over successful trials: squared distance from the executed grasp centre "
        "to the nearest ground-truth stable, task-aligned grasp centre (grasps.h5)",
    ),
    (
        "Precision @d",
        "% of successful trials whose grasp centre is within d of the target "
        "region's centroid (object frame)",
    ),
]


def _nan_to_none(x):
    if isinstance(x, dict):
        return {str(k): _nan_to_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_nan_to_none(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    return x


def _fmt(mu: float, sd: Optional[float] = None, digits: int = 1, sci: bool = False) -> str:
    if mu is None or not math.isfinite(mu):
        return "n/a"
    f = (lambda v: f"{v:.2e}") if sci else (lambda v: f"{v:.{digits}f}")
    if sd is None or not math.isfinite(sd):
        return f(mu)
    return f"{f(mu)} ± {f(sd)}"


def _paper(method: str, metric: str) -> str:
    v = PAPER.get(_base(method), {}).get(metric)
    if v is None:
        return "—"
    return f"{v:.3f}" if metric == "pose_mse" else f"{v:.1f}"


# ------------------------------------------------------------------ loading
def load_results(folders: Sequence[str | Path]) -> tuple[dict[str, list[dict]], list[dict]]:
    """Rows by method (latest row per trial key) and every run record of the folders.

    A folder given as ``NAME=FOLDER`` reports its rows and run records under ``NAME``
    (e.g. ``igsf_v3=runs/old/igsf`` beside a new ``igsf`` run: the same seeds, so paired).
    """
    rows: list[dict] = []
    runs: list[dict] = []
    for spec in folders:
        name, f = _named_folder(spec)
        if not (f / "trials.jsonl").is_file():
            raise FileNotFoundError(f"{f} has no trials.jsonl (is it a result folder?)")
        for r in read_rows(f):
            r["_folder"] = str(f)
            if name is not None:
                r["run"] = name
            rows.append(r)
        if (f / RUNS_FILE).is_file():
            for line in (f / RUNS_FILE).read_text().splitlines():
                if line.strip():
                    rec = json.loads(line)
                    if name is not None:
                        rec["run"] = name
                    runs.append(rec)
    by: dict[str, list[dict]] = {}
    for r in latest_rows(rows, key=lambda r: (_run_of(r), r.get("key"))):
        by.setdefault(_run_of(r), []).append(r)
    return by, runs


def _named_folder(spec: str | Path) -> tuple[str | None, Path]:
    """``NAME=FOLDER`` → (NAME, FOLDER); a plain folder → (None, FOLDER)."""
    text = str(spec)
    name, sep, rest = text.partition("=")
    if sep and name and "/" not in name and not Path(text).exists():
        return name, Path(rest)
    return None, Path(text)


def _run_of(row: dict) -> str:
    """The group a row reports under: its method, tagged ``@floating`` for the hand."""
    if "run" in row:
        return row["run"]
    robot = row.get("robot", "arm")
    return row.get("method", "?") if robot == "arm" else f"{row.get('method', '?')}@{robot}"


def _base(name: str) -> str:
    """The method of a run name: ``igsf@floating``, ``igsf+clutter`` -> ``igsf``."""
    return name.split("@", 1)[0].removesuffix(CLUTTER_TAG)


def _order(methods: Sequence[str]) -> list[str]:
    main = [m for b in MAIN_METHODS for m in sorted(methods) if _base(m) == b]
    return main + sorted(m for m in methods if _base(m) not in MAIN_METHODS)


# ------------------------------------------------------------------ report
def build_report(folders: Sequence[str | Path], out: str | Path, *, figures: bool = True,
                 ceiling: str | Path | None = None) -> dict:
    """Write ``report.md``, ``summary.json`` and the PNGs into ``out``; returns the summary.
    With ``ceiling`` (the JSON of ``igsf-data ceiling`` for the trials' objects) every
    method's summary also has ``label_allowed``: the same metrics over the object-task
    pairs whose labels hold a level, aligned grasp (those
    :attr:`model.data.ceiling.PairCeiling.ruled_out` left out), and the report a section
    on them."""
    out = Path(out)
    impossible = None
    if ceiling is not None:
        from model.data.ceiling import read_ceiling

        impossible = {(p.object, p.task) for p in read_ceiling(ceiling) if p.ruled_out}
    out.mkdir(parents=True, exist_ok=True)
    by, runs = load_results(folders)
    if not by:
        raise ValueError(f"no trials in {', '.join(map(str, folders))}")
    methods = _order(list(by))
    tasks = sorted({r["task"] for rs in by.values() for r in rs if r.get("status") == "ok"})
    summaries = {m: summarize(by[m], tasks) for m in methods}
    tables = {m: pair_table(by[m]) for m in methods}
    for m in methods:
        summaries[m].update(_run_info(m, by[m], runs))
        if m.endswith(CLUTTER_TAG):
            summaries[m]["clutter"] = clutter_summary(by[m])
        if impossible is not None:
            summaries[m]["label_allowed"] = _label_allowed(by[m], tasks, impossible)
    summary = {m: summaries[m] for m in methods}
    (out / "summary.json").write_text(json.dumps(_nan_to_none(summary), indent=2) + "\n")

    ref = "igsf" if "igsf" in methods else methods[0]
    tests = {}
    if len(methods) > 1:
        comparisons = _comparisons(methods, ref)
        for metric in ("gsr", "ta", "inside", "kinematic_validity", "pose_mse"):
            vals = {m: metric_values(tables[m], metric) for m in methods}
            tests[metric] = paired_tests(vals, metric, comparisons=comparisons)
    md = _markdown(folders, methods, summaries, tables, tests, ref, by, runs, tasks)
    figs = {}
    if figures:
        figs = make_figures(out, methods, summaries, by, tasks)
        md += "\n## Figures\n\n" + "".join(f"![{k}]({v})\n\n" for k, v in figs.items())
    (out / "report.md").write_text(md)
    return summary


def _label_allowed(rows: list[dict], tasks: Sequence[str],
                   impossible: set[tuple[str, str]]) -> dict:
    """The headline metrics (overall and GSR / TA per task) over ``rows`` without the
    ``impossible`` pairs, and which pairs were left out."""
    kept = [r for r in rows if pair_key(r) not in impossible]
    left_out = sorted({pair_key(r) for r in rows if pair_key(r) in impossible})
    full = summarize(kept, tasks) if kept else {"trials": 0, "pairs": 0, "per_task": {}}
    out = {k: full[k] for k in ("trials", "pairs", *_ALLOWED_METRICS) if k in full}
    out["per_task"] = {t: {k: v[k] for k in ("pairs", "gsr", "ta")}
                       for t, v in full["per_task"].items()}
    out["left_out"] = [f"{o} {t}" for o, t in left_out]
    return out


_ALLOWED_METRICS = ("gsr", "gsr_std", "ta", "ta_std", "ta_paper", "inside",
                    "kinematic_validity")


def _label_allowed_section(methods: Sequence[str], S: dict, tasks: Sequence[str]) -> list[str]:
    """GSR and TA over the pairs the labels allow, beside every pair; nothing without a
    label ceiling."""
    shown = [m for m in methods if "label_allowed" in S[m]]
    if not shown:
        return []
    L = ["## On the pairs the labels allow\n"]
    left = sorted({p for m in shown for p in S[m]["label_allowed"]["left_out"]})
    L.append(
        "The same metrics without the object-task pairs whose labels (the label ceiling, "
        "`igsf-data ceiling`) hold no grasp that lifts the object level with both fingers "
        "on the task's targets"
        + (f" ({len(left)} left out: " + ", ".join(f"`{p}`" for p in left) + ")" if left
           else " (none left out)")
        + ". The headline tables above count every pair.\n"
    )
    L.append("| method | pairs | GSR (%) | TA (%) | "
             + " | ".join(f"TA {t} (%)" for t in tasks) + " |")
    L.append("|---|---|---|---|" + "---|" * len(tasks))
    for m in shown:
        for name, s in ((label(m), S[m]), ("  on the allowed pairs", S[m]["label_allowed"])):
            per = s.get("per_task", {})
            cells = [_fmt(per[t]["ta"]) if t in per else "—" for t in tasks]
            L.append(f"| {name} | {s['pairs']} | {_fmt(s.get('gsr', math.nan))} | "
                     f"{_fmt(s.get('ta', math.nan))} | " + " | ".join(cells) + " |")
    L.append("")
    return L


def _comparisons(methods: Sequence[str], ref: str) -> list[tuple[str, str]]:
    """Every method against ``ref``; the network ablations (short training budget)
    against the full model of that same budget when it was run, not the longer-trained
    default. The Holm correction of each metric covers all of them."""
    abl_ref = next((m for m in methods if _base(m) == ABLATION_REFERENCE), None)
    out = []
    for m in methods:
        if m == ref:
            continue
        if abl_ref is not None and m != abl_ref and _base(m) in NETWORK_ABLATIONS:
            out.append((abl_ref, m))
        else:
            out.append((ref, m))
    return out


def _run_info(method: str, rows: list[dict], runs: list[dict]) -> dict:
    mine = [r for r in runs if _run_of(r) == method]
    wall = sum(r.get("wall_s", 0.0) for r in mine)
    ran = sum(r.get("ran", 0) + r.get("errors", 0) for r in mine)
    totals = [r["timings"]["total"] for r in rows if r.get("status") == "ok" and "timings" in r]
    robots = sorted({r.get("robot", "?") for r in rows if r.get("status") == "ok"})
    models = sorted(
        {
            json.dumps(r["plan"].get("model"), sort_keys=True)
            for r in rows
            if r.get("status") == "ok" and r.get("plan", {}).get("model")
        }
    )
    return {
        "robot": ",".join(robots),
        "wall_s": round(wall, 1) if mine else None,
        "trials_per_min": round(60 * ran / wall, 2) if wall > 0 else None,
        "median_trial_s": round(float(np.median(totals)), 3) if totals else None,
        "service_models": [json.loads(m) for m in models],
    }


def _markdown(folders, methods, S, tables, tests, ref, by, runs, tasks) -> str:
    L = []
    L.append("# IGSF simulation benchmark\n")
    L.append(
        f"Generated {time.strftime('%Y-%m-%d %H:%M')} from "
        + ", ".join(f"`{f}`" for f in folders)
        + ".\n"
    )
    L.append(
        "All numbers are means ± std over object-task pairs (each pair's value is the "
        "percent over its trials, or over its successful trials for pose MSE and "
        "precision). The paper's figures are in parentheses where it reports them "
        '(docs/design.md §7); "—" = not reported.\n'
    )
    L.append(
        "| method | robot | trials | pairs | errors | wall (s) | trials/min | median trial (s) |"
    )
    L.append("|---|---|---|---|---|---|---|---|")
    for m in methods:
        s = S[m]
        L.append(
            f"| {label(m)} | {s['robot']} | {s['trials']} | {s['pairs']} | {s['errors']} | "
            f"{s['wall_s'] if s['wall_s'] is not None else 'n/a'} | "
            f"{s['trials_per_min'] if s['trials_per_min'] is not None else 'n/a'} | "
            f"{s['median_trial_s']} |"
        )
    L.append("")
    models = {m: S[m]["service_models"] for m in methods}
    L.append(
        "Service models: "
        + "; ".join(
            f"{label(m)}: "
            + ", ".join(f"{d.get('name')} (sha256 {str(d.get('sha256'))[:12]})" for d in v)
            for m, v in models.items()
            if v
        )
        + "\n"
    )

    from .methods import resolve

    recipes = [(m, resolve(_base(m)).recipe) for m in methods]
    if any(r for _, r in recipes):
        L.append("## Methods\n")
        L.append("| method | how its grasps are made |")
        L.append("|---|---|")
        for m, r in recipes:
            L.append(f"| {label(m)} | {r or '—'} |")
        L.append("")

    L.append("## Metric definitions\n")
    L.append("| metric | definition |")
    L.append("|---|---|")
    for k, v in DEFINITIONS:
        L.append(f"| {k} | {v} |")
    L.append("")

    if any(S[m]["robot"] == "floating" for m in methods):
        L.append(
            "Runs marked *floating hand* use the Panda hand alone (no arm): nothing is out "
            "of reach there, so their kinematic validity is collision-freedom only, and their "
            "numbers are not the protocol's (which uses the arm).\n"
        )
    main = [m for m in methods if _base(m) in MAIN_METHODS] or methods
    L.append("## Table 3: baselines\n")
    L.append(
        "| method | trials | GSR (%) | pose MSE (m²) | TA (%) | TA, paper's def. (%) "
        "| INSIDE (%) | kin. validity (%) |"
    )
    L.append("|---|---|---|---|---|---|---|---|")
    for m in main:
        s = S[m]
        L.append(
            f"| {label(m)} | {s['trials']} "
            f"| {_fmt(s['gsr'], s['gsr_std'])} ({_paper(m, 'gsr')}) "
            f"| {_fmt(s['pose_mse'], s['pose_mse_std'], sci=True)} ({_paper(m, 'pose_mse')}) "
            f"| {_fmt(s['ta'], s['ta_std'])} "
            f"| {_fmt(s.get('ta_paper', math.nan), s.get('ta_paper_std', math.nan))} "
            f"({_paper(m, 'ta')}) "
            f"| {_fmt(s['inside'], s['inside_std'])} ({_paper(m, 'inside')}) "
            f"| {_fmt(s['kinematic_validity'], s['kinematic_validity_std'])} |"
        )
    L.append("")
    L.append(
        "TA is ours (both fingers' dominant contact regions are targets); *TA, paper's def.* "
        "is the paper's (the gripper mesh at the executed grasp intersects a target face), "
        "so the paper's figures in parentheses sit beside the column they were measured "
        "by.\n"
    )
    if any(not math.isfinite(S[m]["pose_mse"]) for m in main):
        L.append(
            "Pose MSE is n/a for a method without successful trials that have a ground "
            "truth to compare with (a `grasps.h5` in the object folder with stable grasps "
            "touching the task's target region; `igsf-data labels` writes them).\n"
        )

    if tests:
        L.append(
            f"## Significance: paired t-tests over object-task pairs, {label(ref)} vs each "
            f"other method (the network ablations vs {label(ABLATION_REFERENCE)} when it ran), "
            "Holm-Bonferroni per metric\n"
        )
        L.append("| metric | comparison | pairs | mean A | mean B | mean diff | t | p | p (Holm) |")
        L.append("|---|---|---|---|---|---|---|---|---|")
        for metric, rs in tests.items():
            for r in rs:
                sci = metric == "pose_mse"
                L.append(
                    f"| {metric} | {label(r.a)} vs {label(r.b)} | {r.n} "
                    f"| {_fmt(r.mean_a, sci=sci, digits=2)} | {_fmt(r.mean_b, sci=sci, digits=2)} "
                    f"| {_fmt(r.mean_diff, sci=sci, digits=2)} | {_fmt(r.t, digits=2)} "
                    f"| {format_p(r.p)} | {format_p(r.p_holm)} |"
                )
        L.append("")

    L.extend(_clutter_section(methods, S, tables))
    L.extend(_label_allowed_section(methods, S, tasks))

    L.append(
        "## Table 4: spatial precision (% of successful trials within d of the target "
        "region's centroid)\n"
    )
    L.append("| method | " + " | ".join(f"@{d:.2f} m" for d in PRECISION_THRESHOLDS) + " |")
    L.append("|---|" + "---|" * len(PRECISION_THRESHOLDS))
    for m in methods:
        s = S[m]
        cells = []
        for d in PRECISION_THRESHOLDS:
            k = f"{d:.2f}"
            paper = PAPER_PRECISION.get(_base(m), {}).get(d)
            cells.append(
                _fmt(s["precision"][k], s["precision_std"][k])
                + (f" ({paper:.1f})" if paper is not None else "")
            )
        L.append(f"| {label(m)} | " + " | ".join(cells) + " |")
    L.append("")

    L.append("## Table 5: per task\n")
    L.append("| task | method | pairs | GSR (%) | TA (%) | INSIDE (%) | kin. validity (%) |")
    L.append("|---|---|---|---|---|---|---|")
    for t in tasks:
        for m in methods:
            pt = S[m]["per_task"].get(t)
            if not pt:
                continue
            L.append(
                f"| {t} | {label(m)} | {pt['pairs']} | {_fmt(pt['gsr'], pt['gsr_std'])} "
                f"| {_fmt(pt['ta'], pt['ta_std'])} | {_fmt(pt['inside'], pt['inside_std'])} "
                f"| {_fmt(pt['kinematic_validity'], pt['kinematic_validity_std'])} |"
            )
    L.append("")

    abl = [m for m in methods if _base(m) not in MAIN_METHODS]
    L.append("## Table 6: ablations\n")
    if not abl:
        L.append("No ablation results in these folders.\n")
    else:
        pmap = {(r.b, r.metric): r for rs in tests.values() for r in rs} if tests else {}
        if any(_base(m) == ABLATION_REFERENCE for m in abl):
            L.append(
                f"The network ablations ({', '.join(NETWORK_ABLATIONS)}) were trained with a "
                f"shorter budget than the shipped default, so they are compared with "
                f"{label(ABLATION_REFERENCE)} (the full model trained with that same budget); "
                f"the refinement ablation uses the shipped weights and is compared with "
                f"{label(ref)}.\n"
            )
        L.append(
            "| method | trials | GSR (%) | TA (%) | INSIDE (%) | kin. validity (%) "
            "| pose MSE (m²) | compared with | p GSR (Holm) | p TA (Holm) |"
        )
        L.append("|---|---|---|---|---|---|---|---|---|---|")
        for m in ([ref] if ref in methods else []) + abl:
            s = S[m]
            pg, pta = pmap.get((m, "gsr")), pmap.get((m, "ta"))
            vs = label(pg.a) if pg else "—"
            L.append(
                f"| {label(m)} | {s['trials']} | {_fmt(s['gsr'], s['gsr_std'])} "
                f"| {_fmt(s['ta'], s['ta_std'])} | {_fmt(s['inside'], s['inside_std'])} "
                f"| {_fmt(s['kinematic_validity'], s['kinematic_validity_std'])} "
                f"| {_fmt(s['pose_mse'], s['pose_mse_std'], sci=True)} "
                f"| {vs} | {format_p(pg.p_holm) if pg else '—'} "
                f"| {format_p(pta.p_holm) if pta else '—'} |"
            )
        L.append("")

    L.append("## Where trials fail\n")
    L.append(
        "Every trial ends in exactly one of these outcomes (percent of the method's trials).\n"
    )
    outcomes = {m: failure_breakdown(by[m]) for m in methods}
    names = list(dict.fromkeys(k for o in outcomes.values() for k in o["outcomes"]))
    L.append("| method | " + " | ".join(names) + " |")
    L.append("|---|" + "---|" * len(names))
    for m in methods:
        o = outcomes[m]
        n = max(o["n"], 1)
        L.append(
            f"| {label(m)} | "
            + " | ".join(f"{100 * o['outcomes'].get(k, 0) / n:.1f}" for k in names)
            + " |"
        )
    L.append("")
    L.append("Why the top returned grasp was not kinematically valid (most common reasons):\n")
    for m in methods:
        reasons = outcomes[m]["top_reasons"].most_common(4)
        if reasons:
            L.append(f"- {label(m)}: " + "; ".join(f"{r} ({c})" for r, c in reasons))
    L.append("")
    L.append(
        "Regions the fingers touched at closing, in successful trials that were not "
        "task-aligned (task: touched → count):\n"
    )
    for m in methods:
        wrong = outcomes[m]["wrong_regions"].most_common(5)
        if wrong:
            L.append(f"- {label(m)}: " + "; ".join(f"{k} ({c})" for k, c in wrong))
    L.append("")
    L.append("## Timing (median seconds per trial)\n")
    keys = ["setup", "render", "plan", "choose", "execute", "total"]
    L.append("| method | " + " | ".join(keys) + " |")
    L.append("|---|" + "---|" * len(keys))
    for m in methods:
        ts = [r["timings"] for r in by[m] if r.get("status") == "ok" and "timings" in r]
        L.append(
            f"| {label(m)} | "
            + " | ".join(
                f"{np.median([t.get(k, 0.0) for t in ts]):.3f}" if ts else "n/a" for k in keys
            )
            + " |"
        )
    L.append("")
    return "\n".join(L) + "\n"


def _clutter_section(methods: Sequence[str], S: dict, tables: dict) -> list[str]:
    """Single object and clutter side by side, with what clutter adds; nothing without
    clutter runs."""
    clutter = [m for m in methods if m.endswith(CLUTTER_TAG)]
    if not clutter:
        return []
    L = ["## Single object and clutter\n"]
    L.append(
        "Clutter trials (`--clutter`) put the trial's object among neighbours drawn from the "
        "other test objects, send the whole scene in the camera's optical frame with the "
        "target's mask, and map the poses back to the world frame (docs/design.md §7). "
        "The target's pose and the camera are the single-object trial's (same seeds). "
        "*Δ paired* is the mean over the object-task pairs both runs have of clutter minus "
        "single object.\n"
    )
    L.append("| run | trials | objects / scene | GSR (%) | TA (%) | TA, paper's def. (%) "
             "| INSIDE (%) | kin. validity (%) | neighbour disturbed > 2 cm (%) "
             "| neighbour moved, median / max (mm) |")
    L.append("|---|---|---|---|---|---|---|---|---|---|")
    metrics = ("gsr", "ta", "ta_paper", "inside", "kinematic_validity")
    for c in clutter:
        single = c.removesuffix(CLUTTER_TAG)
        for m in ([single] if single in S else []) + [c]:
            s = S[m]
            cs = s.get("clutter")
            cells = [_fmt(s.get(k, math.nan), s.get(k + "_std", math.nan)) for k in metrics]
            L.append(
                f"| {label(m)} | {s['trials']} | "
                + (f"{cs['objects_mean']:.2f}" if cs else "1")
                + " | " + " | ".join(cells) + " | "
                + (f"{_fmt(cs['disturbed'])} | {_fmt(1000 * cs['moved_median_m'])} / "
                   f"{_fmt(1000 * cs['moved_max_m'])}" if cs else "— | —")
                + " |"
            )
        if single in S:
            common = sorted(set(tables[single]) & set(tables[c]))
            diffs = []
            for k in metrics:
                d = [tables[c][p][k] - tables[single][p][k] for p in common]
                d = [v for v in d if math.isfinite(v)]
                diffs.append(f"{np.mean(d):+.1f}" if d else "n/a")
            L.append(f"| Δ paired ({len(common)} pairs) | | | " + " | ".join(diffs) + " | | |")
    L.append("")
    L.append("The service's plane estimate (views sent without `up`; the angle between the "
             "`frame.up` it used and the true up, camera frame):\n")
    L.append(f"| run | views | within {UP_TOLERANCE_DEG:g}° (%) | median error (°) "
             "| max error (°) |")
    L.append("|---|---|---|---|---|")
    for c in clutter:
        cs = S[c]["clutter"]
        L.append(f"| {label(c)} | {cs['up_views']} | {_fmt(cs['up_within'])} "
                 f"| {_fmt(cs['up_error_median_deg'], digits=3)} "
                 f"| {_fmt(cs['up_error_max_deg'], digits=3)} |")
    L.append("")
    return L


def _reason_class(reason: str) -> str:
    if not reason:
        return "ok"
    if reason.startswith("collision"):
        what = "table" if "table" in reason else "neighbour" if "neighbour" in reason else "object"
        return "collision with " + what
    if "joint limits" in reason:
        return "IK: joint limits"
    if "residual" in reason:
        return "IK: no solution within 5 mm / 3°"
    if "jump" in reason:
        return "IK: no straight-line motion"
    return reason.split(":")[0]


def _turned(ex: dict) -> bool:
    """Whether a held trial failed only by turning in the hand: it rose with the hand
    (the success rule's rise part) but turned beyond the rule's bound. Rows without
    ``turn_in_hand_deg`` (older runs) never did."""
    if "turn_in_hand_deg" not in ex:
        return False
    from model.data.success import DEFAULT_RULE

    hand = ex.get("hand_rise") or 0.0
    return (hand > 0 and ex["rise"] >= DEFAULT_RULE.level_fraction * hand
            and ex["turn_in_hand_deg"] > DEFAULT_RULE.max_turn_deg)


def failure_breakdown(rows: Sequence[dict]) -> dict:
    """Outcome counts of a method's trials, the top-grasp rejection reasons and the
    regions touched in successful trials that missed the task's target."""
    c: Counter = Counter()
    top_reasons: Counter = Counter()
    wrong: Counter = Counter()
    n = 0
    for r in rows:
        if r.get("status") != "ok":
            continue
        n += 1
        top = r.get("top")
        if top and not top.get("valid"):
            top_reasons[_reason_class(top.get("reason", ""))] += 1
        f = r["flags"]
        ex = r.get("execution")
        if r["plan"].get("error") or r["plan"]["n_grasps"] == 0:
            c["no grasp returned"] += 1
        elif ex is None:
            c["no returned grasp executable"] += 1
        elif sum(ex["closing"]["n_points"]) == 0:
            c["closed on air"] += 1
        elif min(ex["closing"]["n_points"]) == 0:
            c["one finger touched"] += 1
        elif not f["success"] and ex.get("touching_both") and _turned(ex):
            # Rose with the hand but turned in it beyond the success rule's bound.
            c["held, turned in the hand"] += 1
        elif not f["success"] and ex.get("touching_both"):
            # Still in both fingers after the hold but short of the rise: the object
            # pivoted or slid down in the grasp (a bowl held by its rim tips over).
            c["held, sagged below 0.1 m"] += 1
        elif not f["success"]:
            c["dropped / slipped"] += 1
        elif f["targets"] and not f["task_aligned"]:
            c["held, wrong region"] += 1
            wrong[f"{r['task']}: {'/'.join(str(x) for x in ex['closing']['touched'])}"] += 1
        else:
            c["held" + (", task-aligned" if f["targets"] else "")] += 1
    order = [
        "no grasp returned",
        "no returned grasp executable",
        "closed on air",
        "one finger touched",
        "dropped / slipped",
        "held, sagged below 0.1 m",
        "held, turned in the hand",
        "held, wrong region",
        "held, task-aligned",
        "held",
    ]
    return {
        "n": n,
        "outcomes": {k: c[k] for k in order if c[k]},
        "top_reasons": top_reasons,
        "wrong_regions": wrong,
    }


# ------------------------------------------------------------------ figures
def make_figures(out: Path, methods: list[str], S: dict, by: dict, tasks: list[str]) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs = {}
    # Bars: the four percent metrics per method, std over pairs as error bars.
    metrics = [
        ("gsr", "GSR"),
        ("ta", "TA"),
        ("inside", "INSIDE"),
        ("kinematic_validity", "Kin. valid"),
    ]
    fig, ax = plt.subplots(figsize=(max(6, 1.6 * len(methods) + 3), 4))
    w = 0.8 / len(metrics)
    x = np.arange(len(methods))
    for i, (k, name) in enumerate(metrics):
        mu = [S[m][k] for m in methods]
        sd = [S[m][k + "_std"] for m in methods]
        ax.bar(
            x + (i - (len(metrics) - 1) / 2) * w,
            np.nan_to_num(mu),
            w,
            yerr=np.nan_to_num(sd),
            capsize=2,
            label=name,
        )
    for m, marks in PAPER.items():
        if m in methods:
            j = methods.index(m)
            for i, (k, _) in enumerate(metrics):
                if k in marks:
                    ax.plot(j + (i - (len(metrics) - 1) / 2) * w, marks[k], "k_", ms=12, mew=2)
    ax.set_xticks(x, [label(m) for m in methods], rotation=20, ha="right")
    ax.set_ylabel("% (mean ± std over object-task pairs)")
    ax.set_ylim(0, 105)
    ax.set_title("Simulation metrics (black ticks: the paper)")
    ax.legend(ncol=4, fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(out / "metrics.png", dpi=120)
    plt.close(fig)
    figs["metrics"] = "metrics.png"

    # Precision curves.
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ds = np.array(PRECISION_THRESHOLDS)
    for m in methods:
        ax.plot(ds, [S[m]["precision"][f"{d:.2f}"] for d in ds], "o-", label=label(m))
    for m, pr in PAPER_PRECISION.items():
        ax.plot(ds, [pr[d] for d in ds], "k--", label=f"{label(m)} (paper)")
    ax.set_xlabel("distance to the target region's centroid d (m)")
    ax.set_ylabel("% of successful trials within d")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8)
    ax.set_title("Spatial precision")
    fig.tight_layout()
    fig.savefig(out / "precision.png", dpi=120)
    plt.close(fig)
    figs["precision"] = "precision.png"

    # Per task GSR and TA.
    if tasks:
        fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
        w = 0.8 / len(methods)
        x = np.arange(len(tasks))
        for ax, (k, name) in zip(axes, [("gsr", "GSR"), ("ta", "TA")], strict=True):
            for i, m in enumerate(methods):
                vals = [S[m]["per_task"].get(t, {}).get(k, np.nan) for t in tasks]
                ax.bar(x + (i - (len(methods) - 1) / 2) * w, np.nan_to_num(vals), w, label=label(m))
            ax.set_xticks(x, tasks)
            ax.set_title(f"{name} per task")
            ax.set_ylim(0, 105)
        axes[0].set_ylabel("%")
        axes[1].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "per_task.png", dpi=120)
        plt.close(fig)
        figs["per task"] = "per_task.png"

    f3 = figure3(out, by)
    if f3:
        figs["Figure 3"] = f3
    return figs


def _grasp_lines(pose: Sequence[float], width: float = 0.08) -> list[np.ndarray]:
    """Polylines (world frame) of a parallel-jaw gripper skeleton at grasp-centre pose."""
    from model.geometry import pose_to_matrix

    t = pose_to_matrix(np.asarray(pose, dtype=np.float64))
    c, x, z = t[:3, 3], t[:3, 0], t[:3, 2]
    h = width / 2
    knuckle = c - 0.045 * z
    return [
        np.array([knuckle + h * x, c + h * x + 0.01 * z]),
        np.array([knuckle - h * x, c - h * x + 0.01 * z]),
        np.array([knuckle + h * x, knuckle - h * x]),
        np.array([knuckle, c - 0.1034 * z]),
    ]


def figure3(out: Path, by: dict) -> Optional[str]:
    """A cloud with the task-agnostic and the IGSF grasp of the same trial (same seed,
    same cloud), in the spirit of the paper's Figure 3. Falls back to the two first
    methods present; needs the trial's saved cloud."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pair = [m for b in ("task_agnostic", "igsf") for m in sorted(by) if _base(m) == b][:2]
    if len(pair) < 2:
        pair = _order(list(by))[:2]
    idx = {
        m: {(r["object"], r["task"], r["trial"]): r for r in by[m] if r.get("status") == "ok"}
        for m in pair
    }
    common = set.intersection(*(set(v) for v in idx.values())) if idx else set()

    def cloud_path(r):
        cf = r.get("cloud_file")
        return Path(r["_folder"]) / cf if cf else None

    def score(k):
        rs = [idx[m][k] for m in pair]
        s = 0
        if len(pair) == 2:
            a, b = rs  # a: baseline, b: ours
            s += 4 * (b["flags"]["task_aligned"] and not a["flags"]["task_aligned"])
            s += 2 * b["flags"]["success"]
        return (s, str(k))

    usable = [
        k
        for k in common
        if all(cloud_path(idx[m][k]) and cloud_path(idx[m][k]).is_file() for m in pair)
    ]
    if not usable:
        return None
    key = max(usable, key=score)
    rows = [idx[m][key] for m in pair]
    cloud = np.load(cloud_path(rows[0]))
    fig = plt.figure(figsize=(6.5, 6))
    ax = fig.add_subplot(projection="3d")
    ax.scatter(cloud[:, 0], cloud[:, 1], cloud[:, 2], s=1.5, c="0.55", depthshade=False)
    colours = ["tab:red", "tab:green", "tab:blue", "tab:orange"]
    for m, r, col in zip(pair, rows, colours[: len(pair)], strict=True):
        pose = (r["chosen"] or {}).get("pose_world") or (
            r["returned"][0]["pose"] if r["returned"] else None
        )
        if pose is None:
            continue
        for i, line in enumerate(_grasp_lines(pose)):
            ax.plot(
                *line.T,
                color=col,
                lw=2.5,
                label=None
                if i
                else f"{label(m)}: {'held' if r['flags']['success'] else 'not held'}, "
                f"{'task-aligned' if r['flags']['task_aligned'] else 'not task-aligned'}",
            )
    lo, hi = cloud.min(0) - 0.06, cloud.max(0) + 0.06
    span = (hi - lo).max()
    mid = (hi + lo) / 2
    ax.set_xlim(mid[0] - span / 2, mid[0] + span / 2)
    ax.set_ylim(mid[1] - span / 2, mid[1] + span / 2)
    ax.set_zlim(mid[2] - span / 2, mid[2] + span / 2)
    ax.set_box_aspect((1, 1, 1))
    ax.set_title(f"{key[0]}, task '{key[1]}', trial {key[2]}")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "figure3.png", dpi=120)
    plt.close(fig)
    return "figure3.png"
