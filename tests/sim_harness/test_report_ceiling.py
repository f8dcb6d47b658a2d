"""The report's "pairs the labels allow": a label ceiling's impossible pairs are left out
of a second set of GSR / TA numbers; the headline numbers keep every pair."""
import json

import pytest

from model.data.ceiling import read_ceiling
from sim_harness.report import build_report


def _row(obj, task, trial, success, aligned, targets=("body",)):
    return {"key": f"igsf|{obj}|{task}|{trial}", "status": "ok", "run": "igsf",
            "method": "igsf", "object": obj, "category": obj.split("_")[0], "task": task,
            "trial": trial, "seed": trial, "plan": {"n_grasps": 10, "error": None},
            "flags": {"targets": list(targets), "executed": True, "success": success,
                      "task_aligned": aligned, "task_aligned_paper": aligned,
                      "inside": True, "kinematic_valid": True}}


def _ceiling(tmp_path):
    def pair(obj, task, targets, level_aligned):
        return {"object": obj, "category": obj.split("_")[0], "task": task,
                "targets": list(targets), "has_targets": bool(targets), "candidates": 100,
                "level": 40, "aligned": 20, "level_aligned": level_aligned}

    pairs = [pair("cup_1", "lift", ["body"], 12), pair("box_1", "handover", ["handle"], 0),
             pair("box_1", "drink", [], 0)]
    path = tmp_path / "label_ceiling.json"
    path.write_text(json.dumps({"root": "data/test", "pairs": pairs, "summary": []}))
    return path


def test_only_pairs_with_targets_and_no_level_aligned_label_are_impossible(tmp_path):
    ceiling = read_ceiling(_ceiling(tmp_path))
    assert {(p.object, p.task) for p in ceiling if p.ruled_out} == {("box_1", "handover")}
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps({"summary": []}))
    with pytest.raises(ValueError, match="pairs"):
        read_ceiling(bare)


def test_the_report_leaves_the_impossible_pairs_out_of_a_second_table(tmp_path):
    run = tmp_path / "igsf"
    run.mkdir()
    rows = ([_row("cup_1", "lift", k, True, k < 3) for k in range(4)]        # TA 75 %
            + [_row("box_1", "handover", k, k < 2, False) for k in range(4)]  # GSR 50, TA 0
            + [_row("box_1", "drink", k, True, False, targets=()) for k in range(4)])
    (run / "trials.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    summary = build_report([run], tmp_path / "rep", figures=False,
                           ceiling=_ceiling(tmp_path))["igsf"]
    # every pair: GSR (100 + 50 + 100) / 3, TA (75 + 0) / 2 (drink has no targets)
    assert summary["gsr"] == pytest.approx(250 / 3) and summary["ta"] == pytest.approx(37.5)
    allowed = summary["label_allowed"]
    assert allowed["pairs"] == 2 and allowed["left_out"] == ["box_1 handover"]
    assert allowed["gsr"] == pytest.approx(100.0) and allowed["ta"] == pytest.approx(75.0)
    assert allowed["per_task"]["lift"]["ta"] == pytest.approx(75.0)
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "## On the pairs the labels allow" in md and "`box_1 handover`" in md
    # without a ceiling neither the field nor the section
    plain = build_report([run], tmp_path / "plain", figures=False)["igsf"]
    assert "label_allowed" not in plain
    assert "labels allow" not in (tmp_path / "plain" / "report.md").read_text()


def test_a_ceiling_that_is_not_json_is_refused_by_name(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json is not JSON"):
        build_report([tmp_path], tmp_path / "rep", figures=False, ceiling=bad)
