"""Every answer of a protocol trial, executed by the trial's own robot.

A protocol trial executes one grasp: the first of the service's answers the arm can
reach. To learn which answers work in the harness's physics (and to measure how much a
better ordering could gain), :func:`run_answers` takes the trials of a run folder and
executes each of their returned grasps on its own: the object placed again from the
trial's seed, the hand opened to the grasp's ``opening``, the same success rule
(:mod:`model.data.success`) and contact regions as the trial. One JSON line per trial
goes to ``answers.jsonl``:

- ``key``, ``object``, ``category``, ``task``, ``trial``, ``targets`` (the task's target
  regions on the object), ``protocol_rank`` (the answer the trial executed; None when it
  reached none), ``protocol_success`` and ``protocol_aligned``;
- ``answers``: per returned grasp, ``reachable``, then (when reachable) ``success``
  (held and lifted level), ``held``, ``rise`` (m), ``touched`` (each finger's region) and
  ``aligned`` (both fingers on target regions).

Deterministic for a run folder: a trial's placement is its seed's. The trials go in a
fixed random order, so a run stopped early holds a fair sample, and a second call with
the same output resumes it. ``igsf-harness answers RUN`` is the command;
``model.crop_training train --harness RUN/answers.jsonl`` learns from the rows.
"""
from __future__ import annotations

import collections
import json
import os
from pathlib import Path
from typing import Iterable, Optional

import numpy as np

__all__ = ["ANSWERS_FILE", "answer_table", "load_answers", "replay_trial",
           "run_answers", "trial_config_from_dict"]

#: The default output of a run folder's answers.
ANSWERS_FILE = "answers.jsonl"

_RUNNER = None  # the worker's TrialRunner (one PyBullet client per process)


def trial_config_from_dict(d: dict):
    """The :class:`~sim_harness.trial.TrialConfig` of a run's ``config.json`` ``trial``
    section. ValueError for a run :func:`run_answers` cannot replay: clutter trials and
    clouds sent in the camera's frame (their answers are not in the world's frame)."""
    from .camera import CameraConfig
    from .panda import ControlConfig
    from .scene import SceneConfig
    from .trial import TrialConfig

    if d.get("clutter") is not None:
        raise ValueError("answers replays single-object trials; this run is a clutter run")
    if d.get("cloud_frame", "world") != "world":
        raise ValueError(f"answers replays trials whose cloud is in the world frame; this "
                         f"run sent it in the {d['cloud_frame']!r} frame")
    scene = dict(d.get("scene") or {})
    cam = {k: (tuple(v) if isinstance(v, list) else v)
           for k, v in (scene.pop("camera", None) or {}).items() if k != "intrinsics"}
    scene = {k: (tuple(v) if isinstance(v, list) else v) for k, v in scene.items()}
    return TrialConfig(
        robot=d.get("robot", "arm"), num_grasps=int(d.get("num_grasps", 10)),
        scene=SceneConfig(**scene, camera=CameraConfig(**cam)),
        control=ControlConfig(**(d.get("control") or {})),
        cloud_points=int(d.get("cloud_points", 2048)), ontology=d.get("ontology"),
        gripper=d.get("gripper", "panda"), gripper_file=d.get("gripper_file"),
        pregrasp=d.get("pregrasp", "service"))


def replay_trial(runner, row: dict) -> dict:
    """The ``answers.jsonl`` line of one trial ``row`` (of ``trials.jsonl``), each of its
    returned grasps executed by ``runner`` (a :class:`~sim_harness.trial.TrialRunner` of
    the run's config)."""
    from .metrics import task_aligned

    hobj = runner.object(row["object_folder"])
    targets = list((row.get("flags") or {}).get("targets") or [])
    service = runner.cfg.pregrasp == "service"
    answers = []
    for g in row.get("returned") or []:
        runner.setup(hobj, np.random.default_rng(row["seed"]))
        pose = np.asarray(g["pose"], np.float64)[None]
        chosen, _ = runner.choose(pose, [g.get("opening")] if service else None)
        rec: dict = {"reachable": chosen is not None}
        if chosen is not None:
            ex = runner.execute(chosen[1], hobj)
            hit = list(ex["closing"]["touched"])
            rec.update(success=bool(ex["success"]), held=bool(ex["held"]),
                       rise=ex["rise"], touched=hit, aligned=task_aligned(hit, targets))
        answers.append(rec)
    chosen = row.get("chosen") or {}
    flags = row.get("flags") or {}
    return {"key": row["key"], "object": row["object"], "category": row.get("category"),
            "task": row["task"], "trial": row["trial"], "targets": targets,
            "protocol_rank": chosen.get("rank"),
            "protocol_success": bool(flags.get("success")),
            "protocol_aligned": bool(flags.get("task_aligned")), "answers": answers}


def _init(cfg_dict: dict) -> None:
    global _RUNNER
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from .trial import TrialRunner

    _RUNNER = TrialRunner(trial_config_from_dict(cfg_dict))


def _replay(row: dict) -> dict:
    return replay_trial(_RUNNER, row)


def _trial_rows(run: Path, trials: Optional[Iterable[int]]) -> list[dict]:
    path = run / "trials.jsonl"
    if not path.is_file():
        raise ValueError(f"{run}: no trials.jsonl (a folder of igsf-harness run)")
    want = None if trials is None else set(trials)
    rows = []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        d = json.loads(line)
        if (d.get("status") == "ok" and d.get("returned")
                and (want is None or d["trial"] in want)):
            rows.append(d)
    return rows


def run_answers(run: str | Path, out: Optional[str | Path] = None, *,
                trials: Optional[Iterable[int]] = (0,), workers: int = 1,
                limit: Optional[int] = None, progress: bool = True) -> Path:
    """Execute every answer of the trials of run folder ``run`` whose index is in
    ``trials`` (None: all), on ``workers`` processes, appending to ``out`` (default
    ``RUN/answers.jsonl``; the trials already there are skipped); at most ``limit`` new
    trials. Returns ``out``."""
    from multiprocessing import get_context

    from tqdm import tqdm

    run = Path(run)
    out = Path(out) if out is not None else run / ANSWERS_FILE
    cfg_path = run / "config.json"
    if not cfg_path.is_file():
        raise ValueError(f"{run}: no config.json (a folder of igsf-harness run)")
    cfg_dict = json.loads(cfg_path.read_text()).get("trial") or {}
    trial_config_from_dict(cfg_dict)  # refuse what cannot be replayed before starting
    rows = _trial_rows(run, trials)
    rows = [rows[i] for i in np.random.default_rng(0).permutation(len(rows))]
    done = {r["key"] for r in load_answers(out)} if out.is_file() else set()
    rows = [d for d in rows if d["key"] not in done]
    if limit is not None:
        rows = rows[:max(int(limit), 0)]
    out.parent.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=len(rows), desc="answers", unit="trial", disable=not progress)
    with open(out, "a") as fh:
        if workers <= 1:
            _init(cfg_dict)
            try:
                for d in rows:
                    fh.write(json.dumps(_replay(d)) + "\n")
                    fh.flush()
                    bar.update()
            finally:
                _RUNNER.close()
        else:
            with get_context("fork").Pool(workers, initializer=_init,
                                          initargs=(cfg_dict,)) as pool:
                for rec in pool.imap_unordered(_replay, rows):
                    fh.write(json.dumps(rec) + "\n")
                    fh.flush()
                    bar.update()
    bar.close()
    return out


def load_answers(path: str | Path) -> list[dict]:
    """The lines of an ``answers.jsonl`` (a partly written last line is skipped)."""
    rows = []
    for line in Path(path).read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def answer_table(rows: list[dict]) -> str:
    """Markdown: per task, the protocol's GSR and held-and-aligned share against the best
    of the answers (what a perfect ordering of the same answers would reach)."""
    def ok(a, aligned):
        return bool(a.get("success")) and (not aligned or bool(a.get("aligned")))

    by = collections.defaultdict(list)
    for r in rows:
        by[r["task"]].append(r)
    by["all"] = list(rows)
    lines = ["| tasks | trials | protocol GSR | best of the answers: GSR | protocol held and "
             "aligned | best of the answers: held and aligned | executable answers "
             "lifted level |", "|---|---|---|---|---|---|---|"]
    for t, rs in sorted(by.items(), key=lambda kv: (kv[0] == "all", kv[0])):
        n = max(len(rs), 1)
        ex = [a for r in rs for a in r["answers"] if a.get("reachable")]
        cells = [sum(r["protocol_success"] for r in rs),
                 sum(any(ok(a, False) for a in r["answers"]) for r in rs),
                 sum(r["protocol_success"] and r["protocol_aligned"] for r in rs),
                 sum(any(ok(a, True) for a in r["answers"]) for r in rs)]
        level = 100 * sum(bool(a.get("success")) for a in ex) / max(len(ex), 1)
        lines.append(f"| {t} | {len(rs)} | "
                     + " | ".join(f"{100 * k / n:.1f} %" for k in cells)
                     + f" | {level:.1f} % |")
    return "\n".join(lines)
