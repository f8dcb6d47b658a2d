"""``igsf-data --ray``: a local Ray instance labels and renders what the process pool does,
byte for byte, resumes like it, and loses no unit whose worker dies."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from model.data import ray_backend
from model.data.cli import _run_pool, main

try:
    import ray
except ImportError:
    ray = None
needs_ray = pytest.mark.skipif(
    ray is None, reason="Ray is an optional extra (pip install -c constraints.txt -e '.[ray]')")

ARGS = ["all", "--split", "train", "--count", "2", "--candidates", "40", "--views", "2"]


@pytest.fixture(scope="module")
def local_ray():
    """One small local instance for the module (``ray_backend.connected`` uses it)."""
    ray.init(num_cpus=2, include_dashboard=False, logging_level="warning")
    yield ray
    ray.shutdown()


def _object_files(root: Path) -> dict[str, bytes]:
    """Every file of every object folder (the run's logs, which carry timings, left out)."""
    return {str(p.relative_to(root)): p.read_bytes()
            for p in sorted(root.glob("*/*")) if p.is_file()}


def _dies_once(marker: str, x: int) -> int:
    """Kills its worker the first time it runs (the marker records that it did)."""
    if not os.path.exists(marker):
        Path(marker).touch()
        os._exit(1)
    return 2 * x


def _always_dies(x: int) -> int:
    os._exit(1)


@needs_ray
def test_ray_writes_the_pools_object_folders_byte_for_byte(tmp_path, local_ray):
    assert main(ARGS + ["--out", str(tmp_path / "pool"), "--workers", "2"]) == 0
    assert main(ARGS + ["--out", str(tmp_path / "ray"), "--workers", "2", "--ray"]) == 0
    pool, on_ray = _object_files(tmp_path / "pool"), _object_files(tmp_path / "ray")
    assert sorted({Path(k).parent.name for k in pool}) == ["bottle_000000", "mug_000000"]
    assert {"mug_000000/grasps.h5", "mug_000000/views.npz"} <= set(pool)
    assert list(on_ray) == list(pool)
    assert [k for k in pool if on_ray[k] != pool[k]] == []
    rows = [json.loads(x) for x in (tmp_path / "ray" / "data_log.jsonl").read_text().splitlines()]
    assert sorted(r["object"] for r in rows) == ["bottle_000000", "mug_000000"]
    assert all(r["n_verified"] > 0 and r["views_s"] > 0 for r in rows)

    # The same command again finds the work done: no views rendered, no file rewritten.
    mtimes = {p: p.stat().st_mtime_ns for p in (tmp_path / "ray").glob("*/*")}
    assert main(ARGS + ["--out", str(tmp_path / "ray"), "--workers", "2", "--ray"]) == 0
    rows = [json.loads(x) for x in (tmp_path / "ray" / "data_log.jsonl").read_text().splitlines()]
    assert len(rows) == 4 and all(r["views_s"] == 0.0 for r in rows[2:])
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes


@needs_ray
def test_a_unit_whose_worker_is_killed_is_retried(tmp_path, local_ray):
    items = [(str(tmp_path / f"died_{x}"), x) for x in range(3)]
    with ray_backend.submitted(local_ray, _dies_once, items, max_retries=1) as finished:
        results = sorted(r for _, r in finished)
    assert results == [0, 2, 4]  # every unit, each after one killed worker
    assert all(Path(m).exists() for m, _ in items)
    # igsf-data's own path (three retries) finishes the same way.
    items = [(str(tmp_path / "again"), 5)]
    assert _run_pool(_dies_once, items, 1, "x", ray=ray_backend.LOCAL) == [10]


@needs_ray
def test_a_unit_that_dies_on_every_attempt_is_reported(tmp_path, local_ray):
    with ray_backend.submitted(local_ray, _always_dies, [(1,)], max_retries=1) as finished:
        [(item, result)] = list(finished)
    assert item == (1,) and isinstance(result, ray_backend.Failure)
    assert "WorkerCrashedError" in result.error or "died" in result.error.lower()
    # igsf-data names it and fails the command (exit 1 with a message, not a traceback).
    with pytest.raises(SystemExit, match="1 of 1 units failed"):
        _run_pool(_always_dies, [(1,)], 1, "x", ray=ray_backend.LOCAL)


def test_ray_without_the_extra_is_one_readable_line(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(SystemExit, match=r"--ray needs Ray, an optional extra: pip install"):
        main(["labels", "--root", "nowhere", "--ray"])
