"""Every answer of a protocol trial, executed by the harness's arm.

For each trial of a protocol run (its ``trials.jsonl``; by default trial index 0 of each
object-task pair), each of the up to 10 grasps the service returned is executed on its
own by the Panda arm of the protocol (sim_harness.trial.TrialRunner, default
TrialConfig), with the object placed as in that trial (its seed) and the hand opened to
the grasp's ``opening``. The trials run in a fixed random order. One JSON line per
trial: per answer whether the arm could execute it, then the shared success rule's
outcome and each finger's touched region; ``protocol_rank`` is the answer the trial
executed. A second run with the same OUT resumes it.

    python experiments/2026-12-25_answers_in_harness/answers.py TRIALS.jsonl OUT.jsonl \\
        [--index 0] [--workers 2]
    python experiments/2026-12-25_answers_in_harness/answers.py --table OUT.jsonl
"""
from __future__ import annotations

import argparse
import collections
import json
import os
from multiprocessing import Pool

import numpy as np

_RUNNER = None


def _init() -> None:
    global _RUNNER
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from sim_harness.trial import TrialConfig, TrialRunner

    _RUNNER = TrialRunner(TrialConfig())


def _trial(d: dict) -> dict:
    from sim_harness.answers import replay_trial

    return replay_trial(_RUNNER, d)


def run(trials: str, out: str, index: int, workers: int) -> None:
    rows = [json.loads(line) for line in open(trials)]
    rows = [d for d in rows if d.get("status") == "ok" and d["trial"] == index
            and d.get("returned")]
    # in a fixed random order, so that a run stopped early is still a fair sample
    rows = [rows[i] for i in np.random.default_rng(0).permutation(len(rows))]
    done = set()
    if os.path.isfile(out):  # resume: the trials already in OUT are skipped
        done = {json.loads(line)["key"] for line in open(out) if line.strip()}
    rows = [d for d in rows if d["key"] not in done]
    with Pool(workers, initializer=_init) as pool, open(out, "a") as fh:
        for rec in pool.imap_unordered(_trial, rows):
            fh.write(json.dumps(rec) + "\n")
            fh.flush()


def table(path: str) -> None:
    rows = [json.loads(line) for line in open(path)]

    def ok(a, aligned):
        return bool(a.get("success")) and (not aligned or bool(a.get("aligned")))

    same = [r for r in rows if r["protocol_rank"] is not None
            and r["protocol_rank"] < len(r["answers"])]
    agree = sum(ok(r["answers"][r["protocol_rank"]], False) == r["protocol_success"]
                for r in same)
    print(f"{len(rows)} trials; the executed answer replayed agrees with the trial's GSR "
          f"outcome in {agree} of {len(same)}")
    by = collections.defaultdict(list)
    for r in rows:
        by[r["task"]].append(r)
    by["all"] = rows
    print("| tasks | trials | protocol GSR | best of the answers: GSR | protocol held and "
          "aligned | best of the answers: held and aligned | first 3: held and aligned |")
    print("|---|---|---|---|---|---|---|")
    for t, rs in sorted(by.items(), key=lambda kv: (kv[0] == "all", kv[0])):
        n = len(rs)
        pg = sum(r["protocol_success"] for r in rs)
        pa = sum(r["protocol_success"] and r["protocol_aligned"] for r in rs)
        bg = sum(any(ok(a, False) for a in r["answers"]) for r in rs)
        ba = sum(any(ok(a, True) for a in r["answers"]) for r in rs)
        b3 = sum(any(ok(a, True) for a in r["answers"][:3]) for r in rs)
        cells = " | ".join(f"{100 * k / n:.1f} %" for k in (pg, bg, pa, ba, b3))
        print(f"| {t} | {n} | {cells} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("args", nargs="+")
    ap.add_argument("--table", action="store_true")
    ap.add_argument("--index", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    if a.table:
        table(a.args[0])
    else:
        run(a.args[0], a.args[1], a.index, a.workers)


if __name__ == "__main__":
    main()
