"""What the labels allow: per object and task, how many labelled grasps both lift the
object level and touch the task's target region with both fingers.

A labelled file (``grasps.h5``, label version 5 or later) records per candidate the
shared success rule's verdict (``object_in_gripper``: held and lifted level,
:mod:`model.data.success`) and the region each finger touched at closing
(``touched_regions``), the two things the harness asks of a trial. So for each object
and task the labels say how often a grasp that serves the task also holds level
(``P(level | aligned)``), and whether any does: where none does among a thousand
verified candidates, no planner is likely to both hold that object level and serve the
task, whatever its network (a wide bowl pinched in its 1 cm rim band pivots on the pads).

``aligned`` follows the harness's task alignment: both fingers touch, and each finger's
region is a target of the task *on this object* (:meth:`model.ontology.Ontology.
select_targets`, "first present region wins"). An object with none of the task's
targets (a bottle has no rim to drink from) is not asked for alignment, as the harness
does not count its task alignment: there ``level_aligned`` is ``level``.

``igsf-data ceiling --root data/test --out reports/label_ceiling`` writes the table.
"""
from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable, Optional

import numpy as np

from .regions import REGION_INDEX

TASKS_ORDER = ("pour", "handover", "drink", "lift", "grasp")


@dataclass(frozen=True)
class PairCeiling:
    """One object and task: ``candidates`` labelled, ``level`` of them held and lifted
    level, ``aligned`` with both fingers on the task's targets, ``level_aligned`` both;
    ``has_targets`` whether the object has any of the task's targets."""

    object: str
    category: str
    task: str
    targets: tuple[str, ...]
    has_targets: bool
    candidates: int
    level: int
    aligned: int
    level_aligned: int

    @property
    def ruled_out(self) -> bool:
        """The object has the task's targets and no labelled grasp both lifts it level and
        touches only them: no planner can succeed *and* align here in the label physics."""
        return self.has_targets and self.level_aligned == 0

    @property
    def level_given_aligned(self) -> Optional[float]:
        """``P(level | aligned)``; None without an aligned candidate or targets."""
        if not self.has_targets or self.aligned == 0:
            return None
        return self.level_aligned / self.aligned


def object_ceilings(folder: str | Path, ontology, tasks: Iterable[str] = TASKS_ORDER
                    ) -> list[PairCeiling]:
    """The :class:`PairCeiling` of each task for the labelled object in ``folder``.
    Raises ``ValueError`` for a file without the per-finger regions (labelled before
    label version 5)."""
    from .acronym import read_acronym_h5

    folder = Path(folder)
    meta = json.loads((folder / "object.json").read_text())
    gs = read_acronym_h5(folder / "grasps.h5")
    if gs.touched_regions is None:
        raise ValueError(f"{folder / 'grasps.h5'} has no touched_regions: relabel it "
                         "(igsf-data labels) to judge task alignment")
    present = list(meta["regions"])
    level = np.asarray(gs.success, dtype=bool)
    touched = np.asarray(gs.touched_regions, dtype=np.int64)
    out = []
    for task in tasks:
        targets = tuple(ontology.select_targets(task, present))
        has = any(t in present for t in ontology.targets(task))
        idx = [REGION_INDEX[t] for t in targets]
        aligned = np.isin(touched, idx).all(axis=1)
        both = level & aligned if has else level
        out.append(PairCeiling(meta["name"], meta["category"], task, targets, has, len(gs),
                               int(level.sum()), int(aligned.sum()) if has else 0,
                               int(both.sum())))
    return out


def labelled_folders(root: str | Path) -> list[Path]:
    """The object folders under ``root`` that hold a ``grasps.h5``, in name order."""
    return sorted(p for p in Path(root).iterdir() if (p / "grasps.h5").is_file())


def summarize(rows: list[PairCeiling]) -> list[dict]:
    """Per category and task (in :data:`TASKS_ORDER`): ``objects``; ``with_both``, the
    share of objects with at least one level and aligned grasp; ``level_given_aligned``,
    the mean ``P(level | aligned)`` over the objects that have targets and aligned
    grasps (None if none do); ``level_share``, the mean share of candidates lifted
    level; ``aligned_mean`` and ``level_aligned_mean``, the mean counts per object."""
    groups: dict[tuple[str, str], list[PairCeiling]] = defaultdict(list)
    for r in rows:
        groups[(r.category, r.task)].append(r)
    order = {t: i for i, t in enumerate(TASKS_ORDER)}
    out = []
    for (cat, task), rs in sorted(groups.items(), key=lambda kv: (kv[0][0],
                                                                   order.get(kv[0][1], 99))):
        cond = [r.level_given_aligned for r in rs if r.level_given_aligned is not None]
        out.append({
            "category": cat, "task": task, "objects": len(rs),
            "has_targets": sum(r.has_targets for r in rs),
            "with_both": float(np.mean([r.level_aligned > 0 for r in rs])),
            "level_given_aligned": float(np.mean(cond)) if cond else None,
            "level_share": float(np.mean([r.level / max(r.candidates, 1) for r in rs])),
            "aligned_mean": float(np.mean([r.aligned for r in rs])),
            "level_aligned_mean": float(np.mean([r.level_aligned for r in rs])),
        })
    return out


def to_markdown(rows: list[PairCeiling], summary: list[dict], root: str) -> str:
    """The table of :func:`summarize` and the object-task pairs without a level and
    aligned grasp."""
    def pct(v):
        return "—" if v is None else f"{100 * v:.1f}"

    candidates = {r.object: r.candidates for r in rows}
    lines = [
        "# What the labels allow",
        "",
        f"From the labelled objects under `{root}` ({len(candidates)} objects, "
        f"{sum(candidates.values())} candidates): "
        "per category and task, how many labelled grasps lift the object level (the shared "
        "success rule) and touch the task's target region with both fingers (the harness's "
        "task alignment). `model/data/ceiling.py` says how each column is counted.",
        "",
        "| category | task | objects | with a level, aligned grasp (%) | P(level \\| aligned) (%) "
        "| lifted level (% of candidates) | aligned per object | level and aligned per object |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        lines.append(f"| {s['category']} | {s['task']} | {s['objects']} | {pct(s['with_both'])} | "
                     f"{pct(s['level_given_aligned'])} | {pct(s['level_share'])} | "
                     f"{s['aligned_mean']:.1f} | {s['level_aligned_mean']:.1f} |")
    lines += ["", "Object-task pairs whose object has the task's targets and whose labels hold "
              "no level, aligned grasp:", ""]
    none = [r for r in rows if r.ruled_out]
    lines += [f"- `{r.object}` {r.task}: {r.aligned} aligned, {r.level} level of "
              f"{r.candidates}" for r in none] or ["- none"]
    lines += ["", f"({len(none)} of {sum(r.has_targets for r in rows)} pairs with targets; "
              f"{len(candidates)} objects.)", ""]
    return "\n".join(lines)


def read_ceiling(path: str | Path) -> list[PairCeiling]:
    """The pairs of a ceiling's JSON (:func:`write_ceiling`). Raises ``ValueError`` for a
    file that is not JSON or holds no ``pairs`` list of them."""
    try:
        data = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not JSON: {e}") from None
    pairs = data.get("pairs") if isinstance(data, dict) else None
    if not isinstance(pairs, list):
        raise ValueError(f"{path}: a label ceiling (igsf-data ceiling --out NAME: NAME.json) "
                         f"has a \"pairs\" list")
    try:
        return [PairCeiling(**{**p, "targets": tuple(p["targets"])}) for p in pairs]
    except (TypeError, KeyError) as e:
        raise ValueError(f"{path}: a pair of the label ceiling is malformed ({e})") from None


def write_ceiling(root: str | Path, out: str | Path, ontology=None) -> tuple[Path, Path]:
    """``out.json`` (every pair and the summary) and ``out.md`` for the labelled objects
    under ``root``. Raises ``ValueError`` when none is labelled."""
    from ..ontology import Ontology

    ontology = ontology or Ontology.load(None)
    folders = labelled_folders(root)
    if not folders:
        raise ValueError(f"no labelled object (a folder with grasps.h5) under {root}")
    rows = [row for f in folders for row in object_ceilings(f, ontology)]
    summary = summarize(rows)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    js, md = out.with_suffix(".json"), out.with_suffix(".md")
    js.write_text(json.dumps({"root": str(root), "pairs": [asdict(r) for r in rows],
                              "summary": summary}, indent=1))
    md.write_text(to_markdown(rows, summary, str(root)))
    return js, md
