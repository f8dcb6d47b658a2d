"""The contact term of the ranking in the simulation protocol: the same PyBullet trials
(Franka Panda, docs/design.md §7) with the paper's ranking and with ``S + λA − γθ``, paired.

    make data-val data-test
    .venv/bin/python experiments/2026-12-17_contact_term/sim_contact.py \
        --objects data/val --trials 6
    .venv/bin/python experiments/2026-12-17_contact_term/sim_contact.py \
        --objects data/test --trials 3

Each arm is one ``igsf-harness run --spawn-server`` with ``IGSF_LAM`` and
``IGSF_ANTIPODAL_WEIGHT`` set for its service, so both plan the same trials (the seeds
come from object, task and trial index); runs resume. The trials are paired by object,
task and trial; p is the exact McNemar test of the discordant trials. Writes JSON +
Markdown to ``--out``.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ARMS = {"paper": (1.0, 0.0)}
OUTCOMES = {"success": "grasp success (GSR)", "task_aligned": "task alignment (TA)"}


def run_arm(name: str, lam: float, gamma: float, a: argparse.Namespace) -> Path:
    out = a.runs / name
    cmd = [str(Path(sys.executable).with_name("igsf-harness")), "run", "--spawn-server",
           "--server-env", "IGSF_TORCH_THREADS=1", "--server-env", f"IGSF_LAM={lam:g}",
           "--server-env", f"IGSF_ANTIPODAL_WEIGHT={gamma:g}", "--method", "igsf",
           "--trials", str(a.trials), "--workers", str(a.workers), "--objects", str(a.objects),
           "--out", str(out), "--no-progress"]
    print("$", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)
    return out / "trials.jsonl"


def load(path: Path) -> dict:
    rows = (json.loads(line) for line in path.read_text().splitlines() if line.strip())
    return {(r["object"], r["task"], r["trial"]): r["flags"] for r in rows
            if r.get("status") == "ok"}


def pair(a: dict, b: dict) -> dict:
    """The trials both arms ran, paired as ``igsf-eval --compare`` pairs plans (a trial
    stands in for the view)."""
    from model.evaluate import paired_comparison

    keys = sorted(set(a) & set(b))

    def rows(flags: dict) -> list[dict]:
        return [{"object": o, "view": t, "task": task,
                 **{k: float(flags[o, task, t][k]) for k in OUTCOMES}} for o, task, t in keys]

    cmp = paired_comparison(rows(a), rows(b), keys=tuple(OUTCOMES))
    return {"trials": cmp.pop("plans"), **cmp}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--objects", type=Path, default=Path("data/val"))
    p.add_argument("--trials", type=int, default=2, help="trials per object-task pair")
    p.add_argument("--lam", type=float, default=1.5)
    p.add_argument("--gamma", type=float, default=0.01)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--runs", type=Path, default=None,
                   help="trial folders (default: runs/sim_contact_<objects folder>)")
    p.add_argument("--out", type=Path, default=None,
                   help="report stem (default: sim_contact_<objects> beside this file)")
    a = p.parse_args(argv)
    tag = a.objects.name
    a.runs = a.runs or Path("runs") / f"sim_contact_{tag}"
    a.out = a.out or Path(__file__).with_name(f"sim_contact_{tag}")
    arm = f"lam{a.lam:g}_gamma{a.gamma:g}"
    base = load(run_arm("paper", *ARMS["paper"], a))
    cand = load(run_arm(arm, a.lam, a.gamma, a))
    res = {"objects": str(a.objects), "trials_per_pair": a.trials,
           "a": "paper (λ = 1, γ = 0)", "b": f"λ = {a.lam:g}, γ = {a.gamma:g}", **pair(base, cand)}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.with_suffix(".json").write_text(json.dumps(res, indent=2) + "\n")
    lines = [f"# The contact term in the simulation protocol ({a.objects})", "",
             f"{res['trials']} paired Panda trials ({a.trials} per object-task pair, the "
             f"harness's default scene and camera): A = {res['a']}, B = {res['b']}. p: exact "
             "McNemar test of the discordant trials.", "",
             "| outcome | A | B | A only | B only | p |", "|---|---|---|---|---|---|"]
    for k, name in OUTCOMES.items():
        r = res[k]
        lines.append(f"| {name} | {100 * r['a']:.1f} % | {100 * r['b']:.1f} % | "
                     f"{r['a_only']} | {r['b_only']} | {r['p_value']:.2g} |")
    lines += ["", "`python experiments/2026-12-17_contact_term/sim_contact.py "
              f"--objects {a.objects} --trials "
              f"{a.trials}` regenerates this (trials resume from `{a.runs}`)."]
    a.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
