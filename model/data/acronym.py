"""Grasp-label files in ACRONYM's HDF5 layout (docs/design.md §6), so that our labels and the
real ACRONYM files load through one reader.

Layout (the ACRONYM fields first, then ours)::

    object/file       str      mesh path; ACRONYM: "meshes/Mug/10f6e0...c347.obj"
    object/scale      float    the mesh is scaled by this; grasps are in the scaled frame
    object/mass       float    kg
    object/friction   float
    gripper/type      str      "panda" (ACRONYM writes "franka_panda")
    grasps/transforms                         (M, 4, 4) float64, HAND-BASE convention
    grasps/qualities/flex/object_in_gripper   (M,) int, 1 = the object stayed in the hand
    grasps/qualities/flex/...                 other ACRONYM qualities, read as-is
    grasps/igsf/widths                        (M,) float64, closing width (m)       [ours]
    grasps/igsf/contacts                      (M, 2, 3) finger contacts, object frame
    grasps/igsf/contact_regions               (M, 2) int8 region of each contact
    grasps/igsf/touched_regions               (M, 2) int8
    attrs: region_names (our ``REGIONS``, so indices survive a vocabulary change),
           complete (False while a labelling run is still writing)

``grasps/transforms`` place the hand base; the grasp centre (docs/design.md §2) is
``HAND_DEPTH`` further along the approach axis (``geometry.base_to_centre``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import trimesh

from ..geometry import MAX_OPENING, base_to_centre
from .regions import NO_REGION, REGION_INDEX, REGIONS

GRASPS_FILE = "grasps.h5"
_SUCCESS = "grasps/qualities/flex/object_in_gripper"
_EXTRAS = "grasps/igsf"


@dataclass
class GraspSet:
    """The grasps of one object, in the object's (scaled) mesh frame.

    Attributes
    ----------
    transforms_base : (M, 4, 4) float64, hand-base poses (ACRONYM convention)
    success : (M,) bool, ``object_in_gripper``
    object_file, scale, mass, friction : the ``object/*`` fields (mass and friction are
        ``None`` when a file lacks them)
    widths : (M,) float64 closing widths (m), or None
    contacts : (M, 2, 3) float64 finger contacts (object frame; NaN where a finger
        touches nothing), or None
    contact_regions, touched_regions : (M, 2) int8 region indices, or None
    qualities : every ``grasps/qualities/flex/*`` dataset, by name
    extras : every ``grasps/igsf/*`` dataset, by name
    complete : the file's ``complete`` attribute (None for files that do not say)
    """

    transforms_base: np.ndarray
    success: np.ndarray
    object_file: str
    scale: float = 1.0
    mass: float | None = None
    friction: float | None = None
    widths: np.ndarray | None = None
    contacts: np.ndarray | None = None
    contact_regions: np.ndarray | None = None
    touched_regions: np.ndarray | None = None
    qualities: dict[str, np.ndarray] = field(default_factory=dict)
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    complete: bool | None = None
    gripper: str | None = None

    def __len__(self) -> int:
        return len(self.transforms_base)

    @property
    def centres(self) -> np.ndarray:
        """``(M, 4, 4) float64`` grasp-centre poses (docs/design.md §2 convention)."""
        return base_to_centre(self.transforms_base)


def _check_transforms(t: np.ndarray, name: str) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 3 or t.shape[1:] != (4, 4):
        raise ValueError(f"{name} must have shape (M, 4, 4), got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{name} holds NaN or Inf")
    if len(t) and not np.allclose(t[:, 3], [0, 0, 0, 1], atol=1e-6):
        raise ValueError(f"{name}: the last row of every transform must be [0, 0, 0, 1]")
    r = t[:, :3, :3]
    err = np.abs(np.swapaxes(r, 1, 2) @ r - np.eye(3)).max() if len(t) else 0.0
    if err > 1e-4 or (len(t) and np.any(np.linalg.det(r) < 0)):
        raise ValueError(f"{name}: rotation parts must be proper rotations (error {err:.2g})")
    return t


def write_acronym_h5(
    path: str | Path,
    transforms_base: np.ndarray,
    object_in_gripper: np.ndarray,
    *,
    object_file: str,
    scale: float = 1.0,
    mass: float,
    friction: float,
    extras: dict[str, np.ndarray] | None = None,
    complete: bool = True,
) -> Path:
    """Write one object's grasps in ACRONYM's layout (see the module docstring).

    ``transforms_base (M, 4, 4)`` are hand-base poses in the object frame,
    ``object_in_gripper (M,)`` is 0/1. ``extras`` go under ``grasps/igsf/<name>``; each
    must have ``M`` rows (our fields: ``widths``, ``contacts``, ``contact_regions``,
    ``touched_regions``). The file is written under a temporary name and renamed.
    """
    path = Path(path)
    t = _check_transforms(transforms_base, "transforms_base")
    m = len(t)
    ok = np.asarray(object_in_gripper)
    if ok.shape != (m,):
        raise ValueError(f"object_in_gripper must have shape ({m},), got {ok.shape}")
    if not np.all(np.isin(ok, (0, 1))):
        raise ValueError("object_in_gripper must hold only 0 and 1")
    for name, value in (("scale", scale), ("mass", mass), ("friction", friction)):
        if not float(value) > 0:
            raise ValueError(f"{name} must be > 0, got {value}")
    extras = dict(extras or {})
    for name, arr in extras.items():
        if not name or "/" in name:
            raise ValueError(f"extras name {name!r} must be a plain, non-empty name")
        if np.shape(arr)[:1] != (m,):
            raise ValueError(f"extras[{name!r}] must have {m} rows, got shape {np.shape(arr)}")

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        f.attrs["region_names"] = np.array(REGIONS, dtype=h5py.string_dtype())
        f.attrs["complete"] = bool(complete)
        f["object/file"] = str(object_file)
        f["object/scale"] = float(scale)
        f["object/mass"] = float(mass)
        f["object/friction"] = float(friction)
        f["gripper/type"] = "panda"
        f.create_dataset("grasps/transforms", data=t, dtype=np.float64)
        f.create_dataset(_SUCCESS, data=ok.astype(np.int64))
        for name, arr in extras.items():
            arr = np.asarray(arr)
            if name in ("contact_regions", "touched_regions"):
                arr = arr.astype(np.int8)
            f.create_dataset(f"{_EXTRAS}/{name}", data=arr)
    os.replace(tmp, path)
    return path


def _text(value) -> str:
    if isinstance(value, np.ndarray):
        value = value.item() if value.shape == () else value.ravel()[0]
    if isinstance(value, (bytes, np.bytes_)):
        return bytes(value).decode("utf-8")
    return str(value)


def _scalar(f: h5py.File, key: str) -> float | None:
    if key not in f:
        return None
    return float(np.asarray(f[key][()]).ravel()[0])


def _remap_regions(arr: np.ndarray, names) -> np.ndarray:
    """Region indices written under another vocabulary ``names`` -> our ``REGIONS``."""
    names = [_text(n) for n in names]
    if tuple(names) == REGIONS:
        return arr.astype(np.int8)
    lut = np.array([REGION_INDEX.get(n, NO_REGION) for n in names] + [NO_REGION], np.int8)
    a = np.asarray(arr, dtype=np.int64)
    a = np.where((a >= 0) & (a < len(names)), a, len(names))
    return lut[a]


def read_acronym_h5(path: str | Path, mesh: trimesh.Trimesh | None = None) -> GraspSet:
    """Read a grasp file: ours or a real ACRONYM one.

    Real ACRONYM files have no ``grasps/igsf`` group: their ``widths``, ``contacts`` and
    region fields are None, unless ``mesh`` (the object's mesh, already scaled, see
    ``load_acronym_object``) is given, in which case the finger contacts are recovered
    by ``contacts_from_mesh``.
    """
    path = Path(path)
    with h5py.File(path, "r") as f:
        if "grasps/transforms" not in f:
            raise ValueError(f"{path} is not an ACRONYM grasp file: no grasps/transforms")
        t = np.asarray(f["grasps/transforms"][()], dtype=np.float64)
        if t.ndim != 3 or t.shape[1:] != (4, 4):
            raise ValueError(f"{path}: grasps/transforms has shape {t.shape}, not (M, 4, 4)")
        if _SUCCESS not in f:
            raise ValueError(f"{path}: no {_SUCCESS}")
        qualities = {k: np.asarray(v[()]) for k, v in f["grasps/qualities/flex"].items()
                     if isinstance(v, h5py.Dataset)}
        success = np.asarray(qualities["object_in_gripper"]).astype(np.float64) > 0.5
        extras = {}
        if _EXTRAS in f:
            extras = {k: np.asarray(v[()]) for k, v in f[_EXTRAS].items()
                      if isinstance(v, h5py.Dataset)}
        names = f.attrs.get("region_names")
        complete = bool(f.attrs["complete"]) if "complete" in f.attrs else None
        gs = GraspSet(
            transforms_base=t,
            success=success,
            object_file=_text(f["object/file"][()]) if "object/file" in f else "",
            scale=_scalar(f, "object/scale") or 1.0,
            mass=_scalar(f, "object/mass"),
            friction=_scalar(f, "object/friction"),
            qualities=qualities,
            extras=extras,
            complete=complete,
            gripper=_text(f["gripper/type"][()]) if "gripper/type" in f else None,
        )
    if "widths" in extras:
        gs.widths = np.asarray(extras["widths"], dtype=np.float64)
    if "contacts" in extras:
        gs.contacts = np.asarray(extras["contacts"], dtype=np.float64)
    for key in ("contact_regions", "touched_regions"):
        if key in extras:
            arr = extras[key]
            arr = _remap_regions(arr, names) if names is not None else arr.astype(np.int8)
            setattr(gs, key, arr)
    if gs.contacts is None and mesh is not None:
        gs.contacts = contacts_from_mesh(gs.centres, gs.widths, mesh)
    return gs


def contacts_from_mesh(
    centres: np.ndarray,
    widths: np.ndarray | None,
    mesh: trimesh.Trimesh,
    margin: float = 0.005,
) -> np.ndarray:
    """Recover finger contacts ``(M, 2, 3)`` (object frame) of grasp-centre poses
    ``(M, 4, 4)`` on ``mesh``.

    Each finger starts open at ``±(width/2 + margin)`` along the closing axis ``x``
    (``MAX_OPENING/2`` when ``widths`` is None) and moves towards the other; its contact
    is the first mesh hit on that path (at most the full opening long). Closing inwards,
    rather than casting outwards from the centre, also finds the right faces when the
    centre lies in air (a grasp across a handle's hole) or inside a thin wall.
    Index 0 is the finger on the ``+x`` side. NaN where a finger meets nothing.

    Uses trimesh's ray module; expect about a second per 2k grasps on a 20k-face mesh.
    """
    c = np.asarray(centres, dtype=np.float64)
    m = len(c)
    out = np.full((m, 2, 3), np.nan)
    if m == 0:
        return out
    half = np.full(m, MAX_OPENING / 2) if widths is None else np.asarray(widths, float) / 2
    half = half + margin
    x = c[:, :3, 0]
    centre = c[:, :3, 3]
    origins = np.concatenate([centre + half[:, None] * x, centre - half[:, None] * x])
    dirs = np.concatenate([-x, x])
    reach = np.concatenate([2 * half, 2 * half])
    locs, ray_idx, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
    if len(ray_idx):
        dist = np.einsum("ij,ij->i", locs - origins[ray_idx], dirs[ray_idx])
        ok = dist <= reach[ray_idx]
        ray_idx, locs = ray_idx[ok], locs[ok]
        out[ray_idx % m, ray_idx // m] = locs
    return out


def load_acronym_object(h5_path: str | Path, mesh_root: str | Path) -> trimesh.Trimesh:
    """The mesh of a real ACRONYM grasp file, scaled by its ``object/scale`` (the frame
    its grasps live in). ``object/file`` is looked up under ``mesh_root`` as written
    (``meshes/Mug/<id>.obj``), without the leading ``meshes/``, and by file name."""
    with h5py.File(h5_path, "r") as f:
        rel = _text(f["object/file"][()])
        scale = _scalar(f, "object/scale") or 1.0
    root = Path(mesh_root)
    relp = Path(rel)
    candidates = [root / relp, root / Path(*relp.parts[1:]) if len(relp.parts) > 1 else None,
                  root / relp.name]
    tried = []
    for cand in candidates:
        if cand is None:
            continue
        tried.append(str(cand))
        if cand.is_file():
            mesh = trimesh.load(cand, force="mesh")
            mesh.apply_scale(scale)
            return mesh
    raise FileNotFoundError(f"mesh {rel!r} of {h5_path} not found; tried: {', '.join(tried)}")
