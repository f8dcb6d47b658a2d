"""igsf-data end to end on a tiny set: deterministic, resumable, readable outputs."""
import json

import numpy as np
import pytest

from model.data.acronym import read_acronym_h5
from model.data.cli import main
from model.data.objects import split_specs
from model.data.views import load_views


def test_list_test_prints_the_fixed_fifty(capsys):
    assert main(["list-test"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 50
    assert lines[0].split("\t") == ["mug_1000000", "mug", "1000000"]


def test_objects_split_writes_folders_and_resumes(tmp_path, capsys):
    out = tmp_path / "test"
    assert main(["objects", "--split", "test", "--out", str(out)]) == 0
    folders = sorted(p.name for p in out.iterdir() if (p / "object.json").is_file())
    assert folders == sorted(s.name for s in split_specs("test"))
    first = (out / "mug_1000000" / "body.obj").stat().st_mtime_ns
    capsys.readouterr()
    assert main(["objects", "--split", "test", "--out", str(out)]) == 0
    assert "0 built, 50 kept" in capsys.readouterr().out
    assert (out / "mug_1000000" / "body.obj").stat().st_mtime_ns == first


def test_a_category_filter_writes_only_those_objects(tmp_path, capsys):
    out = tmp_path / "mugs"
    assert main(["objects", "--split", "test", "--categories", "mug", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == [f"mug_100000{i}" for i in range(5)]
    assert main(["objects", "--split", "test", "--categories", "mug,spoon",
                 "--out", str(tmp_path / "never")]) == 2
    assert "unknown categories ['spoon']" in capsys.readouterr().err
    assert not (tmp_path / "never").exists()


def test_start_writes_only_the_later_objects(tmp_path, capsys):
    out = tmp_path / "later"
    assert main(["objects", "--split", "test", "--start", "48", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["container_1000004", "vase_1000004"]
    assert main(["objects", "--split", "train", "--count", "5", "--start", "6",
                 "--out", str(tmp_path / "never")]) == 2
    assert "start must be in [0, 5]" in capsys.readouterr().err
    assert not (tmp_path / "never").exists()


def test_train_split_needs_a_count(capsys):
    assert main(["objects", "--split", "train", "--out", "/tmp/never"]) == 2
    assert "--count" in capsys.readouterr().err


def test_all_labels_and_renders_deterministically(tmp_path):
    args = ["all", "--split", "train", "--count", "2", "--candidates", "30", "--views", "2"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert main(args + ["--out", str(tmp_path / "b")]) == 0
    for name in ("mug_000000", "bottle_000000"):
        ga = read_acronym_h5(tmp_path / "a" / name / "grasps.h5")
        gb = read_acronym_h5(tmp_path / "b" / name / "grasps.h5")
        assert len(ga.success) > 10
        np.testing.assert_array_equal(ga.transforms_base, gb.transforms_base)
        np.testing.assert_array_equal(ga.success, gb.success)
        va, vb = load_views(tmp_path / "a" / name), load_views(tmp_path / "b" / name)
        assert len(va) == 2
        np.testing.assert_array_equal(va[1].points, vb[1].points)
    rows = [json.loads(x) for x in (tmp_path / "a" / "data_log.jsonl").read_text().splitlines()]
    assert {r["object"] for r in rows} == {"mug_000000", "bottle_000000"}
    assert all(r["n_verified"] > 0 for r in rows)


@pytest.mark.slow
def test_preview_draws_objects_and_grasps(tmp_path):
    out = tmp_path / "d"
    assert main(["demo", "--out", str(out), "--count", "2", "--candidates", "20"]) == 0
    png = out / "preview.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_work_is_done_round_robin_over_categories(tmp_path):
    """A run stopped part-way leaves every category's first objects, not one category's."""
    from model.data.cli import _round_robin

    names = [f"{c}_{i:06d}" for c in ("bottle", "bowl", "cup") for i in range(3)] + ["vase_000000"]
    order = [p.name for p in _round_robin([tmp_path / n for n in names])]
    assert sorted(order) == sorted(names)
    assert order[:4] == ["bottle_000000", "bowl_000000", "cup_000000", "vase_000000"]
    assert order[4:7] == ["bottle_000001", "bowl_000001", "cup_000001"]
