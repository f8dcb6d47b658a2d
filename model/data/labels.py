"""Grasp labels for one object folder (docs/design.md §6): antipodal candidates, the
PyBullet physics check judged by the shared success rule (``success.py``), and
``grasps.h5`` in ACRONYM's layout next to the object's meshes.

``label_object`` is resumable: a folder whose ``grasps.h5`` says ``complete`` is skipped.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import h5py
import numpy as np

from ..geometry import MAX_OPENING, centre_to_base, project_to_so3
from ..gripper import PandaHand
from .acronym import GRASPS_FILE, contacts_from_mesh, write_acronym_h5
from .antipodal import GraspCandidates, sample_antipodal
from .mesh import OBJECT_JSON, LabelledObject
from .physics import SimConfig, convex_pieces, sources_mtime, verify_grasps
from .success import DEFAULT_RULE, SuccessRule

#: Where tasks live: the first contact of an antipodal candidate is drawn this many
#: times more often per unit area on these regions.
TASK_REGION_BOOST = {"handle": 3.0, "rim": 3.0, "spout": 3.0}
#: Label files written under an older rule are labelled again (``is_complete``).
LABEL_VERSION = 5

_SUCCESS = "grasps/qualities/flex/object_in_gripper"


@dataclass
class LabelSummary:
    """What one labelling run did (or found, when ``skipped``)."""

    name: str
    path: Path
    n_candidates: int
    n_verified: int
    n_positive: int
    skipped: bool = False
    seconds_pieces: float = 0.0
    seconds_sample: float = 0.0
    seconds_verify: float = 0.0

    @property
    def positive_rate(self) -> float:
        return self.n_positive / self.n_verified if self.n_verified else 0.0


def is_complete(path: str | Path) -> bool:
    """Whether ``path`` is a grasp file that a finished run wrote, and not older than the
    object files next to it (a regenerated object is labelled again)."""
    path = Path(path)
    if not path.is_file():
        return False
    if (path.parent / OBJECT_JSON).is_file() and path.stat().st_mtime < sources_mtime(path.parent):
        return False
    try:
        with h5py.File(path, "r") as f:
            return (bool(f.attrs.get("complete", False)) and _SUCCESS in f
                    and int(f.attrs.get("igsf_label_version", 1)) >= LABEL_VERSION)
    except OSError:  # truncated or not HDF5: label again
        return False


def _summary_from_file(name: str, path: Path) -> LabelSummary:
    with h5py.File(path, "r") as f:
        ok = np.asarray(f[_SUCCESS][()])
        n_cand = int(f.attrs.get("igsf_n_candidates", len(ok)))
    return LabelSummary(name, path, n_cand, len(ok), int((ok > 0).sum()), skipped=True)


def perturbed_candidates(obj: LabelledObject, source: GraspCandidates, n: int,
                         rng: np.random.Generator, hand: PandaHand,
                         max_angle_deg: float = 45.0, sigma_t: float = 0.015) -> GraspCandidates:
    """Near misses for the stability stream: copies of antipodal grasps turned by up to
    ``max_angle_deg`` about a random axis through the centre and shifted by Gaussian
    noise (``sigma_t`` m), kept when the open hand is collision-free. ACRONYM's negatives
    are of this kind; without them nearly every antipodal candidate holds. Contacts are
    found again on the mesh by closing the fingers along the new x axis."""
    if n <= 0 or len(source) == 0:
        return GraspCandidates.empty()
    parts, total = [], 0
    # A perturbed copy that collides is replaced by another draw, not dropped.
    for _ in range(8):
        part = _perturb_once(obj, source, 2 * n, n - total, rng, hand, max_angle_deg,
                             sigma_t)
        parts.append(part)
        total += len(part)
        if total >= n:
            break
    return GraspCandidates.concatenate(parts)


def _perturb_once(obj: LabelledObject, source: GraspCandidates, draws: int, keep: int,
                  rng: np.random.Generator, hand: PandaHand, max_angle_deg: float,
                  sigma_t: float) -> GraspCandidates:
    """``draws`` perturbed copies of ``source``, the first ``keep`` collision-free ones
    kept (their contacts are found on the mesh only for those)."""
    pick = rng.integers(0, len(source), size=draws)
    t = source.transforms[pick].copy()
    axis = rng.normal(size=(len(pick), 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = np.deg2rad(rng.uniform(5.0, max_angle_deg, size=len(pick)))
    k = np.zeros((len(pick), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k = k - np.swapaxes(k, 1, 2)
    rot = np.eye(3) + np.sin(ang)[:, None, None] * k + (1 - np.cos(ang))[:, None, None] * (k @ k)
    t[:, :3, :3] = project_to_so3(rot @ t[:, :3, :3])
    t[:, :3, 3] += rng.normal(scale=sigma_t, size=(len(pick), 3))
    ok = ~hand.collides_with_mesh(t, obj.mesh, width=MAX_OPENING)
    ok &= hand.lowest_z(t, width=MAX_OPENING) >= 0.0
    t = t[ok][:keep]
    contacts = contacts_from_mesh(t, None, obj.mesh)
    regions = np.full((len(t), 2), -1, dtype=np.int64)
    hit = np.isfinite(contacts).all(axis=2)
    if hit.any():
        regions[hit] = obj.point_regions(contacts[hit])
    widths = np.where(hit.all(axis=1), np.linalg.norm(contacts[:, 0] - contacts[:, 1], axis=1),
                      MAX_OPENING)
    return GraspCandidates(t, np.nan_to_num(widths, nan=MAX_OPENING), contacts, regions)


def label_object(
    folder: str | Path,
    n_candidates: int = 1000,
    seed: int = 0,
    max_verify: int | None = None,
    progress: bool = False,
    *,
    hand: PandaHand | None = None,
    sim: SimConfig | None = None,
    force: bool = False,
    perturb_fraction: float = 0.4,
    rule: SuccessRule = DEFAULT_RULE,
    region_boost: dict[str, float] | None = TASK_REGION_BOOST,
) -> LabelSummary:
    """Label one object folder and write ``folder/grasps.h5``.

    Samples up to ``n_candidates`` collision-free antipodal grasps (rng seeded with
    ``seed``), verifies the first ``max_verify`` of them (all when None) in PyBullet, and
    writes the verified ones: ``grasps/transforms`` in the hand-base convention,
    ``object_in_gripper`` (the shared rule's ``lifted_level``), and our
    ``grasps/igsf/{widths, contacts, contact_regions, touched_regions, held, rise,
    hand_rise, turn_deg}``. A ``perturb_fraction`` of the candidates are near misses
    (``perturbed_candidates``), so that the labels hold failures as well as successes;
    ``region_boost`` samples the task regions more densely (``TASK_REGION_BOOST``).
    Skips a folder whose file is already complete unless ``force``.
    """
    folder = Path(folder)
    out = folder / GRASPS_FILE
    obj = LabelledObject.load(folder)
    if not force and is_complete(out):
        return _summary_from_file(obj.name, out)
    sim = sim or SimConfig()

    t0 = time.perf_counter()
    pieces = convex_pieces(obj, folder)
    t1 = time.perf_counter()
    rng = np.random.default_rng(seed)
    hand = hand or PandaHand()
    n_near = int(round(n_candidates * perturb_fraction))
    cands = sample_antipodal(obj, n_candidates - n_near, rng, hand=hand,
                             region_boost=region_boost)
    cands = GraspCandidates.concatenate(
        [cands, perturbed_candidates(obj, cands, n_near, rng, hand)])
    n_found = len(cands)
    if max_verify is not None:
        cands = cands.subset(slice(0, max(0, int(max_verify))))
    t2 = time.perf_counter()
    res = verify_grasps(obj, pieces, cands.transforms, seed=seed, config=sim, progress=progress,
                        rule=rule)
    t3 = time.perf_counter()

    write_acronym_h5(
        out,
        centre_to_base(cands.transforms),
        res.object_in_gripper.astype(np.int64),
        object_file=f"{folder.name}/{OBJECT_JSON}",
        scale=1.0,
        mass=obj.mass,
        friction=obj.friction,
        extras={
            "widths": cands.widths,
            "contacts": cands.contacts,
            "contact_regions": cands.contact_regions.astype(np.int8),
            "touched_regions": res.touched_regions.astype(np.int8),
            "held": res.held.astype(np.int8),
            "rise": res.rise.astype(np.float32),
            "hand_rise": res.hand_rise.astype(np.float32),
            "turn_deg": res.turn_deg.astype(np.float32),
        },
        complete=False,
    )
    # Provenance, then mark the file complete (a crash before this leaves it incomplete).
    with h5py.File(out, "a") as f:
        f.attrs["igsf_seed"] = int(seed)
        f.attrs["igsf_n_candidates"] = int(n_found)
        f.attrs["igsf_sim_config"] = json.dumps(asdict(sim))
        f.attrs["igsf_success_rule"] = json.dumps(asdict(rule))
        f.attrs["igsf_region_boost"] = json.dumps(region_boost or {})
        f.attrs["igsf_label_version"] = LABEL_VERSION
        f.attrs["complete"] = True
    return LabelSummary(
        name=obj.name,
        path=out,
        n_candidates=n_found,
        n_verified=len(cands),
        n_positive=int(res.object_in_gripper.sum()),
        seconds_pieces=t1 - t0,
        seconds_sample=t2 - t1,
        seconds_verify=t3 - t2,
    )
