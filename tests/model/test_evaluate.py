"""Planner and network validation metrics on a tiny generated set."""
import numpy as np
import pytest

from model.data.acronym import read_acronym_h5
from model.data.dataset import GraspViewDataset, object_folders
from model.data.mesh import LabelledObject
from model.data.regions import REGIONS
from model.evaluate import evaluate_network, evaluate_planner
from model.planner import Planner


@pytest.fixture(scope="module")
def planner():
    return Planner.random_init("compact", seed=0)


def test_planner_metrics_are_shares_and_the_ceiling_follows_the_labels(planner, tiny_data):
    folders = object_folders(tiny_data)
    r = evaluate_planner(planner, folders, views_per_object=1, tasks=["lift", "drink"],
                         progress=False)
    assert r["plans"] == 2 * len(folders)
    for key in ("top1_precision", "top1_task_alignment_mean",
                "top1_task_alignment_visible_mean"):
        assert 0.0 <= r[key] <= 1.0, key
    # The ceiling, by hand: an object counts when one stable grasp touches only targets.
    for task in ("lift", "drink"):
        want = []
        for f in folders:
            gs = read_acronym_h5(f / "grasps.h5")
            targets = planner.ontology.select_targets(task, LabelledObject.load(f).regions)
            idx = [REGIONS.index(t) for t in targets]
            touched = gs.touched_regions[gs.success]
            want.append(bool(idx) and bool(np.isin(touched, idx).all(1).any()))
        assert r["top1_task_alignment_ceiling"][task] == pytest.approx(np.mean(want))


def test_network_metrics(planner, tiny_data):
    ds = GraspViewDataset(tiny_data, planner.num_points, augment=False)
    r = evaluate_network(planner.net, ds, max_views=4, batch_size=2)
    assert r["views"] == 4
    assert 0.0 <= r["region_miou"] <= 1.0 and 0.0 <= r["grasp_coverage"] <= 1.0
    assert 0.0 < r["stability_positive_share"] < 1.0


class _FixedPlanner:
    """Answers every view with one given grasp per object (object frame), through the
    real planner's ontology and hand."""

    def __init__(self, base, grasp_of):
        self.tasks, self.ontology, self.hand = ["lift"], base.ontology, base.hand
        self._grasp_of, self._calls = grasp_of, 0

    def plan(self, points, task, num_grasps=5):
        from model.geometry import matrix_to_pose
        from model.plan_types import empty_output

        t = self._grasp_of[self._calls]
        self._calls += 1
        out = empty_output("fixed")
        out.poses = matrix_to_pose(t[None]).reshape(1, 7)
        out.widths = np.array([0.08])
        out.collision_free = out.inside = np.array([True])
        return out


def test_top1_held_judges_the_grasp_itself_in_the_label_physics(planner, tiny_data):
    folders = object_folders(tiny_data)
    stable, air = [], []
    for f in folders:
        gs = read_acronym_h5(f / "grasps.h5")
        good = gs.centres[gs.success]
        assert len(good), f"{f.name} has no stable label to replay"
        stable.append(good[0])
        lifted = good[0].copy()
        lifted[2, 3] += 0.3  # the same grasp 30 cm above the object: it closes on nothing
        air.append(lifted)
    r_ok = evaluate_planner(_FixedPlanner(planner, stable), folders, views_per_object=1,
                            progress=False, verify=True)
    r_air = evaluate_planner(_FixedPlanner(planner, air), folders, views_per_object=1,
                             progress=False, verify=True)
    assert r_ok["top1_precision"] == 1.0 and r_air["top1_precision"] == 0.0
    assert r_ok["top1_held"] >= 0.5
    assert r_air["top1_held"] == 0.0 and r_air["top1_held_per_task"] == {"lift": 0.0}
    assert "top1_held" not in evaluate_planner(_FixedPlanner(planner, stable), folders,
                                               views_per_object=1, progress=False)


def test_precision_per_category_splits_the_hits_by_object_category(planner, tiny_data):
    folders = object_folders(tiny_data)
    grasps, want = [], {}
    for i, f in enumerate(folders):
        good = read_acronym_h5(f / "grasps.h5")
        good = good.centres[good.success][0].copy()
        if i > 0:  # only the first object gets a labelled grasp; the rest miss by 30 cm
            good[2, 3] += 0.3
        grasps.append(good)
        want.setdefault(LabelledObject.load(f).category, []).append(float(i == 0))
    r = evaluate_planner(_FixedPlanner(planner, grasps), folders, views_per_object=1,
                         progress=False)
    assert len(want) > 1
    assert r["top1_precision_per_category"] == {c: pytest.approx(np.mean(v))
                                                for c, v in want.items()}
    assert r["top1_precision"] == pytest.approx(1 / len(folders))
    assert r["top1_precision_ceiling"] == 1.0  # every tiny object has a stable label


def test_precision_ceiling_counts_the_objects_without_a_stable_label(planner, tiny_data,
                                                                     tmp_path):
    import shutil

    from model.data.acronym import write_acronym_h5

    folders = []
    for i, f in enumerate(object_folders(tiny_data)):
        dst = tmp_path / f.name
        shutil.copytree(f, dst)
        if i == 0:  # the same object, but no candidate held: nothing a plan could match
            gs = read_acronym_h5(dst / "grasps.h5")
            write_acronym_h5(dst / "grasps.h5", gs.transforms_base,
                             np.zeros(len(gs), np.int64), object_file=gs.object_file,
                             scale=gs.scale, mass=gs.mass, friction=gs.friction,
                             extras=gs.extras)
        folders.append(dst)
    grasps = []
    for f in folders:
        gs = read_acronym_h5(f / "grasps.h5")
        grasps.append(gs.centres[gs.success][0] if gs.success.any() else gs.centres[0])
    r = evaluate_planner(_FixedPlanner(planner, grasps), folders, views_per_object=1,
                         progress=False)
    assert r["top1_precision_ceiling"] == pytest.approx(1 - 1 / len(folders))
    assert r["top1_precision"] == pytest.approx(1 - 1 / len(folders))  # the rest still hit
    assert r["top1_precision_per_category"][LabelledObject.load(folders[0]).category] == 0.0


def test_plan_rows_agree_with_the_aggregates_and_pair_across_evaluations(planner, tiny_data):
    from model.evaluate import paired_comparison

    folders = object_folders(tiny_data)
    stable, air = [], []
    for f in folders:
        gs = read_acronym_h5(f / "grasps.h5")
        stable.append(gs.centres[gs.success][0])
        air.append(stable[-1].copy())
        air[-1][2, 3] += 0.3
    rows_ok, rows_air = [], []
    r_ok = evaluate_planner(_FixedPlanner(planner, stable), folders, views_per_object=1,
                            progress=False, plans=rows_ok)
    evaluate_planner(_FixedPlanner(planner, air), folders, views_per_object=1,
                     progress=False, plans=rows_air)
    assert len(rows_ok) == r_ok["plans"] == len(folders)
    assert np.mean([r["hit"] for r in rows_ok]) == r_ok["top1_precision"]
    assert np.mean([r["aligned"] for r in rows_ok]) == r_ok["top1_task_alignment_mean"]
    assert all(r["held"] is None for r in rows_ok)  # no --verify: no hold outcome
    assert {r["object"] for r in rows_ok} == {f.name for f in folders}
    cmp = paired_comparison(rows_ok, rows_air)
    n = len(folders)
    assert cmp["plans"] == n and "held" not in cmp
    assert cmp["hit"] == {"a": 1.0, "b": 0.0, "a_only": n, "b_only": 0,
                          "p_value": pytest.approx(2 * 0.5 ** n)}
    same = paired_comparison(rows_ok, rows_ok)
    assert same["hit"]["a_only"] == same["hit"]["b_only"] == 0
    assert same["hit"]["p_value"] == 1.0
    with pytest.raises(ValueError, match="planned different views"):
        paired_comparison(rows_ok, rows_air[1:])


def test_igsf_eval_compare_reads_plan_files_and_refuses_mismatches(tmp_path, capsys):
    import json

    from model.evaluate import main

    def write(name, hits):
        path = tmp_path / name
        path.write_text("".join(json.dumps({"object": f"o{i}", "view": 0, "task": "lift",
                                            "hit": h, "aligned": 1.0, "held": None}) + "\n"
                                for i, h in enumerate(hits)))
        return path

    a, b = write("a.jsonl", [1, 1, 1, 0]), write("b.jsonl", [0, 0, 1, 0])
    assert main(["--compare", str(a), str(b)]) == 0
    out = capsys.readouterr().out
    assert "4 paired plans" in out
    assert "| hit | 0.750 | 0.250 | 2 | 0 | 0.5 |" in out
    short = write("c.jsonl", [1, 1])
    assert main(["--compare", str(a), str(short)]) == 2
    assert "planned different views" in capsys.readouterr().out
    assert main(["--compare", str(a), str(tmp_path / "missing.jsonl")]) == 2
    with pytest.raises(SystemExit):  # neither --weights nor --compare
        main(["--data", str(tmp_path)])


def test_igsf_eval_cli_writes_plan_rows_and_refuses_bad_planner_settings(tiny_data, tmp_path,
                                                                         capsys):
    import json

    from model.config import get_config
    from model.evaluate import main
    from model.igsf import IGSF
    from model.weights import write_card

    torch = pytest.importorskip("torch")
    torch.manual_seed(0)
    weights = tmp_path / "w" / "igsf_compact.safetensors"
    IGSF(get_config("compact")).save_weights(weights)
    write_card(weights, {"name": "igsf_compact", "version": "test", "config_name": "compact"})
    rows_path, report_path = tmp_path / "plans.jsonl", tmp_path / "report.json"
    assert main(["--weights", str(weights), "--data", str(tiny_data), "--views", "2",
                 "--views-per-object", "1", "--lam", "2.5", "--num-queries", "128",
                 "--antipodal-weight", "0.02",
                 "--plans-out", str(rows_path), "--out", str(report_path)]) == 0
    capsys.readouterr()
    report = json.loads(report_path.read_text())
    rows = [json.loads(line) for line in rows_path.read_text().splitlines()]
    assert len(rows) == report["plans"] == 5 * len(object_folders(tiny_data))
    assert report["planner"] == {"lam": 2.5, "antipodal_weight": 0.02, "num_queries": 128}
    assert np.mean([r["hit"] for r in rows]) == pytest.approx(report["top1_precision"])
    for bad, msg in ((["--lam", "-1"], "finite number >= 0"),
                     (["--lam", "nan"], "finite number >= 0"),
                     (["--antipodal-weight", "-0.5"], "antipodal_weight"),
                     (["--num-queries", "0"], "--num-queries must be >= 1"),
                     (["--num-queries", "5000"], "num_queries must lie in 1..1024")):
        assert main(["--weights", str(weights), "--data", str(tiny_data), *bad]) == 2, bad
        assert msg in capsys.readouterr().out


def test_igsf_eval_refuses_a_missing_data_folder(tmp_path, capsys):
    from model.evaluate import main
    from model.weights import DEFAULT_DIR

    assert main(["--weights", str(DEFAULT_DIR / "igsf_compact.safetensors"),
                 "--data", str(tmp_path / "nowhere")]) == 2
    out = capsys.readouterr().out
    assert "is neither an object folder" in out and "make data-test" in out


def test_unlabelled_top_grasps_are_counted_apart_from_judged_misses(planner, tiny_data):
    """A top grasp far from every labelled candidate is a miss the labels never judged;
    one on a labelled unstable candidate is a judged miss; the rows carry the pose."""
    from model.geometry import pose_to_matrix
    from model.metrics import pose_match

    folders = object_folders(tiny_data)
    grasps, kinds = [], []
    for f in folders:  # three plans per object (three tasks): one grasp of each kind
        gs = read_acronym_h5(f / "grasps.h5")
        stable, unstable = gs.centres[gs.success], gs.centres[~gs.success]
        lonely = unstable[~pose_match(unstable, stable).any(1)]  # no stable label near
        assert len(stable) and len(lonely)
        air = gs.centres[0].copy()
        air[2, 3] += 0.3
        grasps += [stable[0], lonely[0], air]
        kinds += ["stable", "unstable", "air"]
    fixed = _FixedPlanner(planner, grasps)
    fixed.tasks = ["lift", "pour", "grasp"]
    rows = []
    r = evaluate_planner(fixed, folders, views_per_object=1, progress=False, plans=rows)
    kinds = np.array(kinds)
    labelled = np.array([row["labelled"] for row in rows])
    hit = np.array([row["hit"] for row in rows])
    assert (labelled[kinds == "air"] == 0).all() and (labelled[kinds != "air"] == 1).all()
    assert (hit[kinds == "stable"] == 1).all() and (hit[kinds != "stable"] == 0).all()
    assert r["top1_unlabelled_share"] == pytest.approx(np.mean(kinds == "air"))
    judged = kinds != "air"
    assert r["top1_precision_labelled"] == pytest.approx(np.mean(kinds[judged] == "stable"))
    for row, g in zip(rows, grasps, strict=True):
        np.testing.assert_allclose(pose_to_matrix(np.array(row["pose"])), g, atol=1e-5)



def test_plan_rows_are_judged_again_against_other_labels_of_the_same_objects(
        planner, tiny_data, tmp_path):
    import json
    import shutil

    from model.data.acronym import write_acronym_h5
    from model.evaluate import rejudge_plans

    folders = object_folders(tiny_data)
    grasps = []
    for f in folders:
        gs = read_acronym_h5(f / "grasps.h5")
        grasps.append(gs.centres[gs.success][0])
    rows = []
    evaluate_planner(_FixedPlanner(planner, grasps), folders, views_per_object=1,
                     progress=False, plans=rows)
    assert all(r["hit"] == 1.0 and r["labelled"] == 1.0 for r in rows)
    assert rejudge_plans(rows, folders) == rows  # the same labels: the same judgement
    # The same objects with every candidate relabelled unstable: labelled, not hit.
    relabelled = []
    for f in folders:
        dst = tmp_path / "relabelled" / f.name
        shutil.copytree(f, dst)
        gs = read_acronym_h5(dst / "grasps.h5")
        write_acronym_h5(dst / "grasps.h5", gs.transforms_base, np.zeros(len(gs), np.int64),
                         object_file=gs.object_file, scale=gs.scale, mass=gs.mass,
                         friction=gs.friction, extras=gs.extras)
        relabelled.append(dst)
    again = rejudge_plans(rows, relabelled)
    assert [r["hit"] for r in again] == [0.0] * len(rows)
    assert [r["labelled"] for r in again] == [1.0] * len(rows)
    assert [r["task"] for r in again] == [r["task"] for r in rows]
    with pytest.raises(ValueError, match="no object folder"):
        rejudge_plans(rows, relabelled[:1])
    meta = json.loads((relabelled[0] / "object.json").read_text())
    meta["seed"] += 1
    (relabelled[0] / "object.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="another"):
        rejudge_plans(rows, relabelled)
