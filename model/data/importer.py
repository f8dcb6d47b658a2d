"""Real ACRONYM grasp files (with their ShapeNetSem meshes) -> object folders (docs/design.md §3).

An ACRONYM file holds the grasps of one mesh: ``object/file`` names the mesh (a
ShapeNetSem model, ``meshes/<Class>/<id>.obj``), ``object/scale`` scales it, and
``grasps/transforms`` are hand-base poses in the frame of the *scaled* mesh. That
frame is the ShapeNetSem model's own: ACRONYM neither centres nor re-orients it, and
the model sits wherever its author left it. Our objects are z up, resting on ``z = 0``
(docs/design.md §3), so each import applies one rigid placement ``T`` to the mesh *and* to every
grasp (``G' = T @ G``):

1. turn the model's up axis (``up``, +z for most ShapeNetSem models) onto +z;
2. shift it so its bounding box is centred on ``x = y = 0`` with its lowest point on
   ``z = 0``.

ACRONYM's transforms already follow our hand-base convention (docs/design.md §2: the Panda
hand base, ``+z`` approach, ``+x`` closing; the grasp centre ``HAND_DEPTH`` along
``+z``), so nothing else changes. ``T`` is kept in ``object.json`` (``source``) and in
the grasp file's attributes, so a result can be mapped back to the ACRONYM frame with
``inv(T)``.

Every face gets a region (``REGIONS``):

- from a ``.npy`` of per-face region names or indices (one per triangle of the mesh as
  ``trimesh.load(path, force="mesh")`` reads it),
- or transferred from a 3D AffordanceNet shape (``transfer_regions``): both are
  normalised to their bounding sphere, AffordanceNet's y-up points are turned z up,
  the yaw that best overlays them is searched, and each face takes the region of the
  nearest AffordanceNet point. This is only meaningful when both come from the same
  ShapeNet model, and even then it is approximate;
- otherwise every face is ``body``.

The folder gets ``object.json`` (mass and friction from the file when it has them), one
OBJ per region and ``grasps.h5`` in our layout (``write_acronym_h5``): the transformed
grasps, ACRONYM's ``object_in_gripper`` labels, and the finger contacts, widths and
contact regions recovered on the mesh (``contacts_from_mesh``). ``touched_regions``
(ours come from the physics check) are not written. Views (``igsf-data views``) and the
training dataset then work on it as on a generated object.

Folders are written under a temporary name and renamed when complete; an existing
folder is skipped, so an interrupted import resumes.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import trimesh
from scipy.spatial import cKDTree

from ..geometry import MAX_OPENING
from .acronym import GRASPS_FILE, contacts_from_mesh, load_acronym_object, read_acronym_h5, \
    write_acronym_h5
from .mesh import OBJECT_JSON, LabelledObject, is_object_folder
from .regions import NO_REGION, REGION_INDEX, REGIONS

IMPORT_LOG = "import_log.jsonl"
#: Used when a grasp file has no ``object/mass`` (kg) / ``object/friction``.
DEFAULT_MASS = 0.3
DEFAULT_FRICTION = 1.0
#: ShapeNetSem class names that are one of our categories under another name; other
#: classes are lower-cased (``Mug`` -> ``mug``).
CLASS_TO_CATEGORY: dict[str, str] = {"WineGlass": "glass", "WineBottle": "bottle"}
#: Up axes a model may have, as ``--up`` spells them.
UP_AXES: dict[str, tuple[float, float, float]] = {
    "x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1),
    "-x": (-1, 0, 0), "-y": (0, -1, 0), "-z": (0, 0, -1),
}
#: Yaw candidates (every 360/YAW_STEPS degrees) tried when overlaying an AffordanceNet
#: shape on a mesh.
YAW_STEPS = 24
#: Mean nearest-neighbour distance (bounding-sphere radii) above which the overlay is
#: reported as doubtful: the two are probably not the same model.
OVERLAY_WARN = 0.05
_GRIPPERS = {"franka_panda", "panda"}


class ImportFailure(Exception):
    """A grasp file that cannot be imported; the message says which file and why."""


@dataclass
class ImportConfig:
    """What ``import_acronym_file`` does to each grasp file.

    mesh_root : folder the meshes' ``object/file`` paths are looked up under
    out : folder the object folders are written to
    regions : None (every face ``body``), a ``.npy`` of per-face regions, a folder of
        them (``<grasp file stem>.npy`` or ``<mesh stem>.npy``; files with none get
        ``body``), or a 3D AffordanceNet pickle (with ``shape_id``)
    shape_id : the AffordanceNet shape whose labels are transferred
    category : category written to object.json; default: from the ACRONYM class
    up : the models' up axis (a key of ``UP_AXES``)
    """

    mesh_root: Path
    out: Path
    regions: Path | None = None
    shape_id: str | None = None
    category: str | None = None
    up: str = "z"

    def __post_init__(self) -> None:
        self.mesh_root, self.out = Path(self.mesh_root), Path(self.out)
        if not self.mesh_root.is_dir():
            raise ImportFailure(f"--mesh-root {self.mesh_root} is not a folder")
        if self.up not in UP_AXES:
            raise ImportFailure(f"--up {self.up!r} is not an axis; use one of "
                                f"{', '.join(UP_AXES)}")
        if self.category is not None and not re.fullmatch(r"[a-z0-9_]+", self.category):
            raise ImportFailure(f"--category {self.category!r} must be lower-case letters, "
                                "digits and _ (like mug)")
        if self.regions is not None:
            self.regions = Path(self.regions)
            if not self.regions.exists():
                raise ImportFailure(f"--regions {self.regions} does not exist")
        if self.shape_id is not None and self.regions_kind != "affordancenet":
            raise ImportFailure("--shape-id names a 3D AffordanceNet shape: pass the "
                                "AffordanceNet pickle as --regions")
        if self.regions_kind == "affordancenet" and self.shape_id is None:
            raise ImportFailure(f"--regions {self.regions} is a 3D AffordanceNet pickle: "
                                "say which shape with --shape-id")

    @property
    def regions_kind(self) -> str:
        """``body``, ``npy``, ``folder`` or ``affordancenet``."""
        if self.regions is None:
            return "body"
        if self.regions.is_dir():
            return "folder"
        return "npy" if self.regions.suffix == ".npy" else "affordancenet"

    def check_files(self, files: list[Path]) -> None:
        """One ``.npy`` or one AffordanceNet shape labels one mesh, not several."""
        if self.regions_kind in ("npy", "affordancenet") and len(files) > 1:
            raise ImportFailure(
                f"--regions {self.regions} labels one mesh but {len(files)} grasp files were "
                "given; import them one at a time, or pass a folder of <name>.npy files")


# ------------------------------------------------------------------------- inputs


def acronym_class(h5: str | Path) -> str:
    """ACRONYM class of a grasp file from its name (``Mug_<id>_<scale>.h5`` -> ``Mug``)."""
    return Path(h5).stem.split("_")[0]


def find_grasp_files(path: str | Path, classes: list[str] | None = None,
                     limit: int | None = None) -> list[Path]:
    """Grasp files: ``path`` itself, or the ``*.h5`` in the folder ``path`` (sorted),
    keeping only ``classes`` (ACRONYM class names, any case) and the first ``limit``."""
    path = Path(path)
    if path.is_file():
        files = [path]
    elif path.is_dir():
        files = sorted(path.glob("*.h5"))
        if not files:
            raise ImportFailure(f"--grasps {path}: no .h5 files in this folder")
    else:
        raise ImportFailure(f"--grasps {path} does not exist")
    if classes:
        keep = {c.lower() for c in classes}
        files = [f for f in files if acronym_class(f).lower() in keep]
        if not files:
            raise ImportFailure(f"--grasps {path}: no file of class {', '.join(classes)}")
    if limit is not None:
        if limit < 1:
            raise ImportFailure(f"--limit must be >= 1, got {limit}")
        files = files[:limit]
    return files


def folder_name(h5: str | Path) -> str:
    """Object folder name of a grasp file: its stem, with anything unusual replaced."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", Path(h5).stem)


def category_of(object_file: str, h5: str | Path) -> str:
    """Our category for an ACRONYM mesh: its ShapeNetSem class (the folder in
    ``object/file``, else the grasp file's prefix), mapped by ``CLASS_TO_CATEGORY``."""
    parts = Path(object_file).parts
    cls = parts[-2] if len(parts) >= 2 and parts[-2] != "meshes" else acronym_class(h5)
    return CLASS_TO_CATEGORY.get(cls, re.sub(r"[^a-z0-9_]", "_", cls.lower()))


def _read_grasp_file(h5: Path):
    try:
        gs = read_acronym_h5(h5)
    except OSError as exc:
        raise ImportFailure(f"{h5}: not an HDF5 file ({exc})") from None
    except (ValueError, KeyError) as exc:
        raise ImportFailure(f"{h5}: not in ACRONYM layout: {exc}") from None
    if not gs.object_file:
        raise ImportFailure(f"{h5}: not in ACRONYM layout: no object/file (the mesh path)")
    if gs.gripper is not None and gs.gripper not in _GRIPPERS:
        raise ImportFailure(f"{h5}: grasps are for gripper {gs.gripper!r}; only the Franka "
                            "Panda (franka_panda) matches our hand")
    if not gs.scale > 0:
        raise ImportFailure(f"{h5}: object/scale must be > 0, got {gs.scale}")
    return gs


def _load_mesh(h5: Path, mesh_root: Path) -> trimesh.Trimesh:
    try:
        mesh = load_acronym_object(h5, mesh_root)
    except FileNotFoundError as exc:
        raise ImportFailure(f"missing mesh: {exc}") from None
    except (ValueError, IndexError, OSError) as exc:
        raise ImportFailure(f"{h5}: its mesh could not be read: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ImportFailure(f"{h5}: its mesh holds no triangles")
    return mesh


# ---------------------------------------------------------------------- placement


def up_rotation(up: str) -> np.ndarray:
    """``(3, 3)`` rotation that turns the axis ``up`` (a key of ``UP_AXES``) onto +z,
    by the shortest turn (a half turn about x for ``-z``)."""
    u = np.asarray(UP_AXES[up], dtype=np.float64)
    z = np.array([0.0, 0.0, 1.0])
    if u @ z > 0.5:
        return np.eye(3)
    if u @ z < -0.5:
        return np.diag([1.0, -1.0, -1.0])
    k = np.cross(u, z)  # unit: u is perpendicular to z
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + kx + kx @ kx  # Rodrigues at 90 degrees


def placement(vertices: np.ndarray, up: str = "z") -> np.ndarray:
    """``(4, 4)`` rigid transform that stands a model (vertices ``(V, 3)``, its own
    frame) up along +z, its bounding box centred on ``x = y = 0``, lowest point on
    ``z = 0``."""
    r = up_rotation(up)
    v = np.asarray(vertices, dtype=np.float64) @ r.T
    lo, hi = v.min(axis=0), v.max(axis=0)
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = [-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]]
    return t


# ------------------------------------------------------------------------ regions


def read_face_regions(path: str | Path, n_faces: int) -> np.ndarray:
    """Per-face regions ``(F,) int64`` from a ``.npy`` of region names (``"handle"``)
    or indices into ``REGIONS``; it must hold exactly ``n_faces`` entries."""
    path = Path(path)
    try:
        a = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ImportFailure(f"--regions {path}: not a readable .npy file ({exc})") from None
    a = a.reshape(-1)
    if len(a) != n_faces:
        raise ImportFailure(f"--regions {path} has {len(a)} entries but the mesh has "
                            f"{n_faces} faces (one region per triangle, in the order "
                            "trimesh.load(path, force='mesh') reads them)")
    if a.dtype.kind in "US":
        names = [x.decode() if isinstance(x, bytes) else str(x) for x in a]
        bad = sorted({n for n in names if n not in REGION_INDEX})
        if bad:
            raise ImportFailure(f"--regions {path}: unknown region name(s) {', '.join(bad)}; "
                                f"known: {', '.join(REGIONS)}")
        return np.array([REGION_INDEX[n] for n in names], dtype=np.int64)
    if a.dtype.kind in "iu" or (a.dtype.kind == "f" and np.all(a == np.round(a))):
        idx = a.astype(np.int64)
        if len(idx) and (idx.min() < 0 or idx.max() >= len(REGIONS)):
            raise ImportFailure(f"--regions {path}: indices must lie in [0, {len(REGIONS)}) "
                                f"({', '.join(REGIONS)}), got {idx.min()}..{idx.max()}")
        return idx
    raise ImportFailure(f"--regions {path}: expected region names or integer indices, got "
                        f"dtype {a.dtype}")


def affordancenet_shape(path: str | Path, shape_id: str):
    """The points ``(N, 3)`` (PartNet frame, y up) and regions ``(N,)`` of one 3D
    AffordanceNet shape: its full shape, or all its partial views together."""
    from .affordancenet import load_affordancenet

    try:
        shapes = load_affordancenet(path)
    except Exception as exc:  # noqa: BLE001 - unpickling fails in many ways; say which file
        raise ImportFailure(f"--regions {path}: not a 3D AffordanceNet pickle ({exc})") from None
    mine = [s for s in shapes if s.shape_id == str(shape_id)]
    if not mine:
        ids = sorted({s.shape_id for s in shapes})
        some = ", ".join(ids[:5]) + (", ..." if len(ids) > 5 else "")
        raise ImportFailure(f"--shape-id {shape_id!r} is not in {path} ({len(ids)} shapes: "
                            f"{some})")
    full = [s for s in mine if s.view_id is None]
    use = full[:1] or mine
    return (np.concatenate([s.points for s in use]).astype(np.float64),
            np.concatenate([s.regions for s in use]).astype(np.int64))


def _unit_sphere(points: np.ndarray) -> np.ndarray:
    """Points centred on their bounding-box centre, scaled to a unit bounding sphere
    about it."""
    p = np.asarray(points, dtype=np.float64)
    c = (p.min(axis=0) + p.max(axis=0)) / 2
    r = np.linalg.norm(p - c, axis=1).max()
    return (p - c) / max(r, 1e-12)


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def transfer_regions(mesh: trimesh.Trimesh, points_zup: np.ndarray, point_regions: np.ndarray,
                     yaw_steps: int = YAW_STEPS, seed: int = 0) -> tuple[np.ndarray, dict]:
    """Face regions ``(F,)`` of ``mesh`` (placed z up) from a labelled cloud
    ``points_zup (N, 3)``, ``point_regions (N,)`` of the same object in another frame
    that shares the up axis but not the scale, position or yaw.

    Both are normalised to a unit bounding sphere; the yaw (about +z, ``yaw_steps``
    candidates) with the smallest symmetric mean nearest-neighbour distance between the
    cloud and points sampled on the mesh is kept; each face takes the region of the
    cloud point nearest its centroid. Points without a region (``NO_REGION``) are left
    out. Returns the regions and ``{"yaw_deg", "overlay"}``: ``overlay`` is that mean
    distance in bounding-sphere radii (about 0.001 for an exact copy; above
    ``OVERLAY_WARN`` the two are probably not the same model).
    """
    keep = np.asarray(point_regions) != NO_REGION
    pts = np.asarray(points_zup, dtype=np.float64)[keep]
    labels = np.asarray(point_regions, dtype=np.int64)[keep]
    if len(pts) < 4:
        raise ImportFailure("the AffordanceNet shape has fewer than 4 labelled points")
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    centre = (lo + hi) / 2
    radius = max(np.linalg.norm(verts - centre, axis=1).max(), 1e-12)
    samples, _ = trimesh.sample.sample_surface(mesh, max(2048, len(pts)), seed=seed)
    samples = (np.asarray(samples) - centre) / radius
    sample_tree = cKDTree(samples)
    cloud = _unit_sphere(pts)
    best = None
    for k in range(int(yaw_steps)):
        yaw = 2 * np.pi * k / int(yaw_steps)
        c = cloud @ _rot_z(yaw).T
        d1, _ = sample_tree.query(c)
        d2, _ = cKDTree(c).query(samples)
        score = 0.5 * (d1.mean() + d2.mean())
        if best is None or score < best[0]:
            best = (score, yaw, c)
    score, yaw, c = best
    centroids = (np.asarray(mesh.triangles_center) - centre) / radius
    _, nearest = cKDTree(c).query(centroids)
    return labels[nearest], {"yaw_deg": round(float(np.degrees(yaw)), 1),
                             "overlay": round(float(score), 4)}


def _face_regions(cfg: ImportConfig, h5: Path, object_file: str,
                  mesh_placed: trimesh.Trimesh) -> tuple[np.ndarray, dict]:
    """Regions ``(F,)`` of the placed mesh's faces and a note on where they came from."""
    n = len(mesh_placed.faces)
    kind = cfg.regions_kind
    if kind == "folder":
        for cand in (cfg.regions / f"{h5.stem}.npy",
                     cfg.regions / f"{Path(object_file).stem}.npy"):
            if cand.is_file():
                return read_face_regions(cand, n), {"kind": "npy", "file": str(cand)}
        kind = "body"
    if kind == "npy":
        return read_face_regions(cfg.regions, n), {"kind": "npy", "file": str(cfg.regions)}
    if kind == "affordancenet":
        from .affordancenet import y_up_to_z_up

        pts, regs = affordancenet_shape(cfg.regions, cfg.shape_id)
        regions, info = transfer_regions(mesh_placed, y_up_to_z_up(pts), regs)
        return regions, {"kind": "affordancenet", "file": str(cfg.regions),
                         "shape_id": str(cfg.shape_id), **info}
    return np.full(n, REGION_INDEX["body"], dtype=np.int64), {"kind": "body"}


# ------------------------------------------------------------------------- import


def _is_done(folder: Path) -> bool:
    h5 = folder / GRASPS_FILE
    if not (is_object_folder(folder) and h5.is_file()):
        return False
    try:
        with h5py.File(h5, "r") as f:
            return bool(f.attrs.get("complete", False))
    except OSError:
        return False


def import_acronym_file(h5: str | Path, cfg: ImportConfig) -> dict:
    """Import one ACRONYM grasp file into ``cfg.out/<folder_name(h5)>``; returns a log
    row (``status``: ``imported`` or ``kept`` for a folder already there). Raises
    ``ImportFailure`` with a readable message for a file that cannot be imported."""
    t0 = time.perf_counter()
    h5 = Path(h5)
    name = folder_name(h5)
    folder = cfg.out / name
    row: dict = {"object": name, "grasps_file": str(h5)}
    if _is_done(folder):
        return {**row, "status": "kept"}
    if folder.exists():
        raise ImportFailure(f"{folder} exists but is not a complete imported object folder "
                            "(no object.json or no complete grasps.h5); remove it and run again")

    gs = _read_grasp_file(h5)
    mesh = _load_mesh(h5, cfg.mesh_root)  # scaled: the frame the grasps live in
    t = placement(mesh.vertices, cfg.up)
    mesh.apply_transform(t)
    regions, regions_note = _face_regions(cfg, h5, gs.object_file, mesh)

    def positive(value, default):
        return (float(value), "file") if value is not None and value > 0 else (default, "default")

    mass, mass_src = positive(gs.mass, DEFAULT_MASS)
    friction, friction_src = positive(gs.friction, DEFAULT_FRICTION)
    source = {
        "format": "acronym",
        "grasp_file": str(h5),
        "object_file": gs.object_file,
        "scale": float(gs.scale),
        "up": cfg.up,
        "transform": np.round(t, 12).tolist(),
        "mass_from": mass_src,
        "friction_from": friction_src,
        "regions": regions_note,
    }
    obj = LabelledObject(
        name=name,
        category=cfg.category or category_of(gs.object_file, h5),
        seed=zlib.crc32(name.encode()) & 0x7FFFFFFF,  # views are seeded from it
        mesh=mesh,
        face_regions=regions,
        mass=mass,
        friction=friction,
        extra={"source": source},
    )

    base = t[None] @ gs.transforms_base
    centres = t[None] @ gs.centres
    contacts = contacts_from_mesh(centres, None, mesh)
    hit = np.isfinite(contacts).all(axis=2)
    contact_regions = np.full((len(base), 2), NO_REGION, dtype=np.int8)
    if hit.any():
        contact_regions[hit] = obj.point_regions(contacts[hit])
    widths = np.where(hit.all(axis=1), np.linalg.norm(contacts[:, 0] - contacts[:, 1], axis=1),
                      MAX_OPENING)

    cfg.out.mkdir(parents=True, exist_ok=True)
    tmp = cfg.out / f".{name}.partial"
    if tmp.exists():  # left by an import that was stopped
        shutil.rmtree(tmp)
    obj.save(tmp)
    write_acronym_h5(
        tmp / GRASPS_FILE,
        base,
        gs.success.astype(np.int64),
        object_file=f"{name}/{OBJECT_JSON}",
        scale=1.0,
        mass=mass,
        friction=friction,
        extras={"widths": np.nan_to_num(widths, nan=MAX_OPENING), "contacts": contacts,
                "contact_regions": contact_regions},
        complete=False,
    )
    with h5py.File(tmp / GRASPS_FILE, "a") as f:
        f.attrs["igsf_source"] = json.dumps(source)
        f.attrs["complete"] = True
    os.replace(tmp, folder)

    counts = np.bincount(regions, minlength=len(REGIONS))
    row.update(
        status="imported",
        category=obj.category,
        faces=int(len(mesh.faces)),
        n_grasps=int(len(base)),
        n_stable=int(gs.success.sum()),
        contacts_found=int(hit.all(axis=1).sum()),
        regions={REGIONS[i]: int(c) for i, c in enumerate(counts) if c},
        regions_from=regions_note["kind"],
        seconds=round(time.perf_counter() - t0, 3),
    )
    for key in ("yaw_deg", "overlay"):
        if key in regions_note:
            row[key] = regions_note[key]
    return row


def run_import(files: list[Path], cfg: ImportConfig, progress: bool = True,
               on_row=None) -> list[dict]:
    """Import every grasp file with a progress bar; a file that fails gets a row with
    ``status: failed`` and its ``error`` and the others go on. ``on_row`` sees each row
    as soon as it is done. Rows are also appended to ``cfg.out/import_log.jsonl``."""
    from tqdm import tqdm

    cfg.check_files(files)
    cfg.out.mkdir(parents=True, exist_ok=True)
    rows = []
    with (cfg.out / IMPORT_LOG).open("a") as log:
        for h5 in tqdm(files, desc="import-acronym", unit="file", disable=not progress):
            try:
                row = import_acronym_file(h5, cfg)
            except ImportFailure as exc:
                row = {"object": folder_name(h5), "grasps_file": str(h5), "status": "failed",
                       "error": str(exc)}
            rows.append(row)
            log.write(json.dumps(row) + "\n")
            log.flush()
            if on_row is not None:
                on_row(row)
    return rows
