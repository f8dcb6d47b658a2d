"""A labelled object: one rigid mesh whose faces carry affordance regions, and its folder
format on disk (docs/design.md §3)::

    mug_0007/
      object.json   {"name", "category", "seed", "mass", "friction", "regions": {...}}
      handle.obj body.obj rim.obj base.obj ...   # one mesh per region, metres, z up, on z = 0
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from .regions import REGIONS, region_index

OBJECT_JSON = "object.json"


@dataclass
class LabelledObject:
    """One object. ``mesh`` is in metres, z up, resting on ``z = 0``.

    Attributes
    ----------
    mesh : trimesh.Trimesh, watertight, the whole object
    face_regions : (F,) int64, index into ``REGIONS`` for every face of ``mesh``
    """

    name: str
    category: str
    seed: int
    mesh: trimesh.Trimesh
    face_regions: np.ndarray
    mass: float
    friction: float
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.face_regions = np.asarray(self.face_regions, dtype=np.int64)
        if self.face_regions.shape != (len(self.mesh.faces),):
            raise ValueError(
                f"face_regions has shape {self.face_regions.shape}, "
                f"expected ({len(self.mesh.faces)},) (one region per face)"
            )
        if len(self.face_regions) and (
            self.face_regions.min() < 0 or self.face_regions.max() >= len(REGIONS)
        ):
            raise ValueError(f"face_regions must lie in [0, {len(REGIONS)})")
        if not self.mass > 0:
            raise ValueError(f"mass must be > 0 kg, got {self.mass}")
        if not self.friction > 0:
            raise ValueError(f"friction must be > 0, got {self.friction}")

    @property
    def regions(self) -> list[str]:
        """Names of the regions present, in vocabulary order."""
        present = set(np.unique(self.face_regions).tolist())
        return [r for i, r in enumerate(REGIONS) if i in present]

    def region_mesh(self, region: str) -> trimesh.Trimesh:
        """The faces of one region as their own (open) mesh."""
        idx = np.nonzero(self.face_regions == region_index(region))[0]
        return self.mesh.submesh([idx], append=True, repair=False)

    def point_regions(self, points: np.ndarray) -> np.ndarray:
        """Region index ``(P,)`` of the nearest face for points ``(P, 3)`` near the surface."""
        _, _, tri = trimesh.proximity.closest_point(self.mesh, np.asarray(points, float))
        return self.face_regions[tri]

    def save(self, folder: str | Path) -> Path:
        """Write the object folder; returns its path."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        files = {}
        for region in self.regions:
            fname = f"{region}.obj"
            sub = self.region_mesh(region)
            sub.export(folder / fname, file_type="obj", include_normals=False, digits=7)
            files[region] = fname
        meta = {
            "name": self.name,
            "category": self.category,
            "seed": int(self.seed),
            "mass": float(self.mass),
            "friction": float(self.friction),
            "regions": files,
            **self.extra,
        }
        (folder / OBJECT_JSON).write_text(json.dumps(meta, indent=2) + "\n")
        return folder

    @classmethod
    def load(cls, folder: str | Path) -> "LabelledObject":
        """Read an object folder back into one labelled mesh (region meshes are merged at
        shared vertices, so a watertight object stays watertight)."""
        folder = Path(folder)
        meta_path = folder / OBJECT_JSON
        if not meta_path.is_file():
            raise FileNotFoundError(f"{folder} is not an object folder: no {OBJECT_JSON}")
        meta = json.loads(meta_path.read_text())
        verts, faces, labels, offset = [], [], [], 0
        for region, fname in meta["regions"].items():
            part = trimesh.load(folder / fname, file_type="obj", force="mesh", process=False)
            verts.append(np.asarray(part.vertices))
            faces.append(np.asarray(part.faces) + offset)
            labels.append(np.full(len(part.faces), region_index(region)))
            offset += len(part.vertices)
        mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)
        # Merge coincident vertices across region files; keep face order (and labels).
        mesh.merge_vertices(digits_vertex=6)
        known = {"name", "category", "seed", "mass", "friction", "regions"}
        return cls(
            name=meta["name"],
            category=meta["category"],
            seed=int(meta["seed"]),
            mesh=mesh,
            face_regions=np.concatenate(labels),
            mass=float(meta["mass"]),
            friction=float(meta["friction"]),
            extra={k: v for k, v in meta.items() if k not in known},
        )


def is_object_folder(path: str | Path) -> bool:
    return (Path(path) / OBJECT_JSON).is_file()
