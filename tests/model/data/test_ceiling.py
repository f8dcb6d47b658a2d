"""What the labels allow (``model.data.ceiling``): counts on a hand-made labelled file
whose verdicts and finger regions are known, the harness's "targets on this object"
rule, and the CLI on the tiny generated set."""
import json

import numpy as np
import pytest

from model.data.acronym import write_acronym_h5
from model.data.ceiling import object_ceilings, summarize, write_ceiling
from model.data.cli import main
from model.ontology import Ontology
from model.data.regions import REGION_INDEX

H, R, B = REGION_INDEX["handle"], REGION_INDEX["rim"], REGION_INDEX["body"]


def labelled(folder, name, category, regions, touched, level):
    folder.mkdir(parents=True)
    (folder / "object.json").write_text(json.dumps({
        "name": name, "category": category, "regions": {r: f"{r}.obj" for r in regions}}))
    m = len(level)
    write_acronym_h5(folder / "grasps.h5", np.tile(np.eye(4), (m, 1, 1)), np.asarray(level),
                     object_file=f"{name}.obj", mass=0.3, friction=0.8,
                     extras={"touched_regions": np.asarray(touched, np.int8)})
    return folder


def test_counts_follow_the_verdicts_and_both_fingers_regions(tmp_path):
    """A mug: handover wants the handle (first present), drink and pour the rim, lift the
    body; a candidate counts as aligned only when both fingers touch a target."""
    touched = [(H, H), (H, B), (R, R), (R, R), (B, B), (B, -1)]
    level = [1, 1, 0, 1, 1, 1]
    f = labelled(tmp_path / "mug_0", "mug_0", "mug", ["handle", "rim", "body", "base"],
                 touched, level)
    rows = {r.task: r for r in object_ceilings(f, Ontology.load(None))}
    assert rows["handover"].targets == ("handle",)
    assert (rows["handover"].aligned, rows["handover"].level_aligned) == (1, 1)
    assert (rows["drink"].aligned, rows["drink"].level_aligned) == (2, 1)
    assert rows["drink"].level_given_aligned == pytest.approx(0.5)
    assert (rows["lift"].aligned, rows["lift"].level_aligned) == (1, 1)
    assert all(r.level == 5 and r.candidates == 6 for r in rows.values())


def test_an_object_without_the_tasks_targets_is_not_asked_for_alignment(tmp_path):
    """A bottle has no rim to drink from: the harness does not count its task alignment,
    so every level grasp counts, and no conditional share is given."""
    f = labelled(tmp_path / "bottle_0", "bottle_0", "bottle", ["spout", "body", "base"],
                 [(B, B), (B, B), (REGION_INDEX["spout"],) * 2], [1, 0, 1])
    drink = {r.task: r for r in object_ceilings(f, Ontology.load(None))}["drink"]
    assert not drink.has_targets and drink.level_aligned == 2 and drink.aligned == 0
    assert drink.level_given_aligned is None


def test_the_summary_and_the_files(tmp_path):
    root = tmp_path / "root"
    labelled(root / "bowl_0", "bowl_0", "bowl", ["rim", "body", "base"],
             [(R, R), (R, R), (B, B)], [0, 0, 1])
    labelled(root / "bowl_1", "bowl_1", "bowl", ["rim", "body", "base"],
             [(R, R), (R, B), (B, B)], [1, 1, 1])
    rows = [r for f in sorted(root.iterdir()) for r in object_ceilings(f, Ontology.load(None))]
    pour = {(s["category"], s["task"]): s for s in summarize(rows)}[("bowl", "pour")]
    assert pour["objects"] == 2 and pour["with_both"] == pytest.approx(0.5)
    assert pour["level_given_aligned"] == pytest.approx((0.0 + 1.0) / 2)
    js, md = write_ceiling(root, tmp_path / "out" / "ceiling")
    assert len(json.loads(js.read_text())["pairs"]) == 10
    text = md.read_text()
    assert "| bowl | pour | 2 | 50.0 | 50.0 |" in text and "`bowl_0` pour" in text


def test_the_cli_on_generated_labels_and_on_a_folder_without_any(tiny_data, tmp_path, capsys):
    assert main(["ceiling", "--root", str(tiny_data), "--out", str(tmp_path / "c")]) == 0
    data = json.loads((tmp_path / "c.json").read_text())
    assert data["pairs"] and all(0 <= p["level_aligned"] <= p["level"] <= p["candidates"]
                                 for p in data["pairs"])
    (tmp_path / "empty").mkdir()
    assert main(["ceiling", "--root", str(tmp_path / "empty"), "--out",
                 str(tmp_path / "d")]) == 2
    assert "no labelled object" in capsys.readouterr().err
