"""benchmarks/label_density.py on two labellings of the tiny generated objects."""
import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
pytest.importorskip("pybullet")


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("label_density",
                                                  ROOT / "benchmarks" / "label_density.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_same_plans_judged_by_two_labellings(bench, tiny_data, tmp_path):
    from model.data.acronym import read_acronym_h5, write_acronym_h5

    # "Dense": the same objects, every labelled candidate made stable.
    dense = tmp_path / "dense"
    shutil.copytree(tiny_data, dense)
    for f in sorted(p for p in dense.iterdir() if (p / "grasps.h5").is_file()):
        gs = read_acronym_h5(f / "grasps.h5")
        write_acronym_h5(f / "grasps.h5", gs.transforms_base, np.ones(len(gs), np.int64),
                         object_file=gs.object_file, scale=gs.scale, mass=gs.mass,
                         friction=gs.friction, extras=gs.extras)
    out = tmp_path / "res"
    argv = ["--sparse", str(tiny_data), "--dense", str(dense), "--settings", "1:0",
            "--out", str(out), "--no-progress"]
    assert bench.main(argv) == 0
    res = json.loads(out.with_suffix(".json").read_text())
    run = res["runs"]["1:0"]
    sp, de = run["sparse"], run["dense"]
    assert sp["plans"] == de["plans"] == 2 * 5  # two objects, one view, five tasks
    # Every candidate stable: each labelled top grasp is now a hit, nothing else moves.
    assert de["top1_unlabelled_share"] == sp["top1_unlabelled_share"]
    assert sp["top1_unlabelled_share"] < 1.0  # some top grasps are judged
    assert de["top1_precision_labelled"] == 1.0
    assert de["top1_precision"] >= sp["top1_precision"]
    assert run["sparse_vs_dense"]["hit"]["a_only"] == 0
    assert res["dense"]["stable"] == res["dense"]["grasps"] == res["sparse"]["grasps"]
    md = out.with_suffix(".md").read_text()
    assert "| 1:0 | 10 |" in md and "Per category" in md
    # Plans made before (igsf-eval --plans-out rows) are judged the same way.
    rows = tmp_path / "plans.jsonl"
    from model.data.dataset import object_folders
    from model.evaluate import evaluate_planner
    from model.planner import Planner

    planner = Planner.from_weights(ROOT / "model/weights/igsf_compact.safetensors")
    plans: list[dict] = []
    evaluate_planner(planner, object_folders(tiny_data), views_per_object=1, plans=plans,
                     progress=False)
    rows.write_text("".join(json.dumps(r) + "\n" for r in plans))
    assert bench.main(argv + ["--plans", str(rows), "--out", str(tmp_path / "res2")]) == 0
    res2 = json.loads((tmp_path / "res2.json").read_text())
    assert res2["runs"][str(rows)]["dense"] == run["dense"]


def test_missing_folders_are_a_usage_error(bench, tmp_path):
    with pytest.raises(SystemExit) as e:
        bench.main(["--sparse", str(tmp_path / "no"), "--dense", str(tmp_path)])
    assert e.value.code == 2
