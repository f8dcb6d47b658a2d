"""Objects the harness runs on: object folders (docs/design.md §3) plus everything a trial needs
from them, loaded once per worker.

``HarnessObject`` bundles the labelled mesh, its convex pieces (``collision.obj``, made
by ``model.data.physics.convex_pieces`` and cached in the folder), the convex hull for
INSIDE, the region centroids for spatial precision and, when the folder has a
``grasps.h5``, the ground-truth grasp centres for pose MSE. All in the object frame:
metres, z up, the object resting on ``z = 0``.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from model.data.mesh import OBJECT_JSON, LabelledObject, is_object_folder
from model.data.regions import REGIONS

GRASPS_FILE = "grasps.h5"


@dataclass
class GroundTruth:
    """Stable ground-truth grasps of one object (``object_in_gripper`` = 1 only).

    centres : (M, 3) float64, grasp centres, object frame
    regions : (M, 2) int64, region index each finger touched (-1 none)
    """

    centres: np.ndarray
    regions: np.ndarray


@dataclass
class HarnessObject:
    """One object as the harness uses it.

    hull : (F, 4) float64 half-spaces ``n · p + d <= 0`` of the mesh's convex hull
    region_centroids : region name -> (3,) area-weighted surface centroid, object frame
    com : (3,) centre of mass, object frame
    inertia : (3,) principal-axis inertia diagonal (kg m²) about the centre of mass
    """

    folder: Path
    obj: LabelledObject
    pieces: Path
    hull: np.ndarray
    region_centroids: dict[str, np.ndarray]
    com: np.ndarray
    inertia: np.ndarray
    gt: GroundTruth | None

    @property
    def name(self) -> str:
        return self.obj.name

    @property
    def category(self) -> str:
        return self.obj.category

    @property
    def regions(self) -> list[str]:
        return self.obj.regions

    @classmethod
    def load(cls, folder: str | Path) -> "HarnessObject":
        from model.data.physics import convex_pieces

        folder = Path(folder)
        obj = LabelledObject.load(folder)
        pieces = convex_pieces(obj, folder)
        mesh = obj.mesh
        from scipy.spatial import ConvexHull

        hull = ConvexHull(np.asarray(mesh.vertices, dtype=np.float64)).equations
        centroids = {}
        tri_c = np.asarray(mesh.triangles_center)
        area = np.asarray(mesh.area_faces)
        for i, r in enumerate(REGIONS):
            sel = obj.face_regions == i
            if sel.any() and area[sel].sum() > 0:
                centroids[r] = (tri_c[sel] * area[sel, None]).sum(0) / area[sel].sum()
        com = np.asarray(mesh.center_mass if mesh.is_volume else mesh.centroid, dtype=np.float64)
        return cls(
            folder=folder,
            obj=obj,
            pieces=pieces,
            hull=hull,
            region_centroids=centroids,
            com=com,
            inertia=_inertia_diagonal(mesh, obj.mass),
            gt=_ground_truth(folder, obj),
        )


def _inertia_diagonal(mesh, mass: float) -> np.ndarray:
    """Inertia diagonal about the centre of mass; the bounding box's for non-volumes."""
    try:
        if not mesh.is_volume:
            raise ValueError("not a volume")
        diag = np.diag(np.asarray(mesh.moment_inertia) * (mass / mesh.mass))
        return np.clip(diag, 1e-7, None)
    except ValueError:
        e = np.asarray(mesh.extents)
        return (
            mass
            / 12.0
            * np.array([e[1] ** 2 + e[2] ** 2, e[0] ** 2 + e[2] ** 2, e[0] ** 2 + e[1] ** 2])
        )


def _ground_truth(folder: Path, obj: LabelledObject) -> GroundTruth | None:
    """Stable grasps of ``folder/grasps.h5``; None without the file. Files without region
    fields (real ACRONYM ones) get their finger contacts recovered on the mesh and
    labelled by the nearest face."""
    path = folder / GRASPS_FILE
    if not path.is_file():
        return None
    from model.data.acronym import read_acronym_h5

    gs = read_acronym_h5(path, mesh=obj.mesh)
    ok = np.asarray(gs.success, dtype=bool)
    regions = gs.touched_regions if gs.touched_regions is not None else gs.contact_regions
    if regions is None:
        regions = np.full((len(gs), 2), -1, dtype=np.int64)
        if gs.contacts is not None:
            c = np.asarray(gs.contacts, float).reshape(-1, 3)
            good = np.isfinite(c).all(axis=1)
            flat = regions.reshape(-1)
            if good.any():
                flat[good] = obj.point_regions(c[good])
            regions = flat.reshape(-1, 2)
    return GroundTruth(centres=gs.centres[ok, :3, 3], regions=np.asarray(regions, np.int64)[ok])


# ------------------------------------------------------------------ object sets
def default_cache() -> Path:
    """Where the 50 test objects live when no folders are given: ``$IGSF_TEST_OBJECTS``,
    else ``data/test`` under the working directory (where ``make data-test`` /
    ``igsf-data all --split test --out data/test`` puts them, with their ``grasps.h5``)."""
    import os

    return Path(os.environ.get("IGSF_TEST_OBJECTS", "data/test"))


def test_object_folders(
    cache: str | Path | None = None, count: int | None = None, progress: bool = True
) -> list[Path]:
    """The fixed test objects (``model.data.objects.split_specs("test")``) as folders under
    ``cache``, generated (and decomposed into convex pieces) where missing."""
    from model.data.objects import build, split_specs

    cache = Path(cache) if cache is not None else default_cache()
    specs = split_specs("test", count)
    folders = []
    todo = [s for s in specs if not _is_current(cache / s.name, s.seed)]
    it: Iterable = todo
    if progress and todo:
        from tqdm import tqdm

        it = tqdm(todo, desc="generating test objects", unit="obj")
    for spec in it:
        build(spec).save(cache / spec.name)
    for spec in specs:
        folders.append(cache / spec.name)
    return folders


def _is_current(folder: Path, seed: int) -> bool:
    meta = folder / OBJECT_JSON
    if not meta.is_file():
        return False
    try:
        return json.loads(meta.read_text()).get("seed") == seed
    except ValueError:
        return False


def resolve_object_folders(paths: Sequence[str | Path]) -> list[Path]:
    """Object folders from user paths: each path is an object folder or a folder of them."""
    out: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if is_object_folder(p):
            out.append(p)
        elif p.is_dir():
            found = sorted(c for c in p.iterdir() if is_object_folder(c))
            if not found:
                raise ValueError(f"{p} holds no object folders (folders with {OBJECT_JSON})")
            out.extend(found)
        else:
            raise ValueError(f"{p} is neither an object folder nor a folder of object folders")
    names = [f.name for f in out]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ValueError(f"object folder names must be unique; repeated: {', '.join(sorted(dup))}")
    return out


def prepare(folders: Sequence[Path], workers: int = 1, progress: bool = True) -> float:
    """Make sure every folder has its cached convex pieces (coacd can take a minute for a
    big mesh, so do it once, up front, in parallel). Returns the seconds spent."""
    from model.data.physics import COLLISION_FILE

    t0 = time.perf_counter()
    todo = [f for f in folders if not (Path(f) / COLLISION_FILE).is_file()]
    if not todo:
        return 0.0
    if workers <= 1:
        it: Iterable = todo
        if progress:
            from tqdm import tqdm

            it = tqdm(todo, desc="convex pieces", unit="obj")
        for f in it:
            _decompose(f)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        from model.data.lifetime import die_with_parent

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"),
                                 initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
            futures = [pool.submit(_decompose, f) for f in todo]
            if progress:
                from tqdm import tqdm

                futures = tqdm(futures, desc="convex pieces", unit="obj")
            for fut in futures:
                fut.result()
    return time.perf_counter() - t0


def _decompose(folder: Path) -> None:
    from model.data.physics import convex_pieces

    convex_pieces(LabelledObject.load(folder), folder)
