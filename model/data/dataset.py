"""Training data: (object, view) pairs with per-point region, stability and pose targets.

Targets follow Contact-GraspNet's contact-based assignment (docs/design.md §6): every stable
grasp (``object_in_gripper = 1``) has two finger contacts; an observed point with a
stable contact within ``contact_radius`` is a positive query and takes the grasp of
the nearest such contact (either finger: the frame is the same grasp, the 180° flip
is the loss's business). A point with only failed-grasp contacts within the radius is a
verified negative. Points with neither carry no stability label (``grasp_mask = 0``).

A point usually touches several stable grasps, and their rotations need not agree: a
contact on a bottle's side is held by a hand coming from its left and by one coming from
its right. Regressing the one nearest grasp per point averages such modes (the mean of
"from the left" and "from the right" is "from above"), so every positive also carries the
set of up to ``TARGET_SET`` stable grasps with a contact within ``SET_RADIUS`` (wider than
the contact radius: 600 labelled grasps rarely put both hands on one 5 mm patch, and at
1.5 cm 96 % of a test bottle's positives see both), nearest first (``grasp_set_*``), each
moved so that its own contact nearest the point lands on the point (a member whose contact
lies 1 cm down a wall must not teach a deeper grasp); the loss takes the member nearest to
the prediction.

For the grasp field's contact stream, each positive also carries where the fingers of
its grasp (the nearest one, slot 0 of the set) touched: ``grasp_touched``, the labels'
``grasps/igsf/touched_regions`` (finger 0 on the grasp's ``+x``, ``NO_REGION`` for a
finger that touched nothing), and ``grasp_touched_valid``, 0 where the label file does not
record them (files labelled before the shared success rule, real ACRONYM files).

The assignment depends only on the data, so it is computed once per object and cached
in ``<object folder>/targets.npz`` (rebuilt when ``views.npz`` or ``grasps.h5``
change, or for another radius: one radius per folder at a time, so datasets with
different radii over the same folders rebuild each other's caches).

Each item is one view, downsampled to ``num_points``:

- without augmentation, by farthest point sampling from the view's first point
  (deterministic, as the planner does at inference);
- with augmentation, by uniform random sampling after point dropout: cheaper than FPS
  per item, and the random density is part of the augmentation.

Both pad by repetition when a view has fewer points. Then the cloud is centred on its
centroid (the model's input convention, docs/design.md §2) and, when augmenting, turned by a
random rotation about the vertical axis plus a small tilt; every pose target is turned
with it.
"""
from __future__ import annotations

import json
import logging
import os
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation
from torch.utils.data import Dataset

from ..geometry import MAX_OPENING, matrix_to_quat, quat_to_matrix
from .acronym import GRASPS_FILE, read_acronym_h5
from .mesh import LabelledObject, is_object_folder
from .regions import NO_REGION
from .sampling import farthest_point_sampling, random_sampling
from .views import VIEWS_FILE

log = logging.getLogger(__name__)

TARGETS_FILE = "targets.npz"
_TARGETS_VERSION = 4
#: Default neighbourhood (m) in which a finger contact labels a point.
CONTACT_RADIUS = 0.005
#: Stable grasps kept per positive point (``grasp_set_*``), nearest contact first, and
#: the neighbourhood (m) their contacts come from.
TARGET_SET = 24
SET_RADIUS = 0.015
#: A labelled grasp is judged on a view (``held_*`` items) when one of its finger contacts
#: lies within this distance (m) of the view's points: the camera saw where it presses.
HELD_VISIBLE_RADIUS = 0.01
#: Colliding poses for the held judgement (``held_colliding``): a labelled grasp pushed
#: this far (m, uniform) along its approach, and this far (m, uniform, either way) along
#: its closing axis, with the hand fully open as the arm approaches.
COLLIDING_PUSH = (0.005, 0.025)
COLLIDING_SHIFT = 0.006
#: Surface samples of the true mesh the colliding poses are tested against.
COLLIDING_SURFACE_SAMPLES = 4096


@dataclass
class Augmentation:
    """Per-item augmentation (docs/design.md §5).

    dropout : each item drops a fraction of its view's points drawn from [0, dropout]
    noise_std : Gaussian noise on every coordinate (m)
    rotate_z : random rotation about the vertical axis, uniform in [0, 2π)
    tilt_deg : then a tilt about a random horizontal axis, uniform in [0, tilt_deg]
    """

    dropout: float = 0.2
    noise_std: float = 0.002
    rotate_z: bool = True
    tilt_deg: float = 5.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must lie in [0, 1), got {self.dropout}")
        if self.noise_std < 0:
            raise ValueError(f"noise_std must be >= 0 m, got {self.noise_std}")
        if not 0.0 <= self.tilt_deg <= 180.0:
            raise ValueError(f"tilt_deg must lie in [0, 180], got {self.tilt_deg}")

    def rotation(self, rng: np.random.Generator) -> np.ndarray:
        """A random ``(3, 3)`` rotation: tilt after yaw, ``R = tilt @ Rz``."""
        r = np.eye(3)
        if self.rotate_z:
            r = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi)).as_matrix()
        if self.tilt_deg > 0:
            phi = rng.uniform(0, 2 * np.pi)
            axis = np.array([np.cos(phi), np.sin(phi), 0.0])
            angle = np.deg2rad(rng.uniform(0, self.tilt_deg))
            r = Rotation.from_rotvec(axis * angle).as_matrix() @ r
        return r


# ---------------------------------------------------------------------------- targets


def assign_targets(
    points: np.ndarray,
    contacts: np.ndarray,
    success: np.ndarray,
    radius: float = CONTACT_RADIUS,
    set_size: int = TARGET_SET,
    set_radius: float = SET_RADIUS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Contact-based assignment for one cloud.

    Shapes:
        points : (P, 3) object frame
        contacts : (M, 2, 3) finger contacts, object frame (NaN rows are ignored)
        success : (M,) bool
        returns : grasp (P,) int64, index into the M grasps of the stable grasp whose
                  contact is nearest within ``radius``, -1 for none;
                  negative (P,) bool, no stable but some failed contact within radius;
                  grasp_set (P, set_size) int64, for the positives the distinct stable
                  grasps with a contact within ``max(radius, set_radius)``, nearest
                  first, -1 padded (column 0 is ``grasp``); -1 rows elsewhere;
                  set_finger (P, set_size) int64, which finger's contact (0/1) of each
                  member is the one nearest the point
    """
    pts = np.asarray(points, dtype=np.float64)
    c = np.asarray(contacts, dtype=np.float64)
    ok = np.asarray(success, dtype=bool)
    grasp_of = np.repeat(np.arange(len(c)), 2)
    finger_of = np.tile([0, 1], len(c))
    flat = c.reshape(-1, 3)
    finite = np.all(np.isfinite(flat), axis=1)
    stable = finite & np.repeat(ok, 2)
    failed = finite & ~np.repeat(ok, 2)

    grasp = np.full(len(pts), -1, dtype=np.int64)
    grasp_set = np.full((len(pts), set_size), -1, dtype=np.int64)
    set_finger = np.zeros((len(pts), set_size), dtype=np.int64)
    n_stable = int(stable.sum())
    if n_stable and len(pts):
        k = min(2 * set_size, n_stable)  # a grasp's two contacts may both lie near
        d, j = cKDTree(flat[stable]).query(pts, k=k,
                                           distance_upper_bound=max(radius, set_radius))
        d, j = d.reshape(len(pts), k), j.reshape(len(pts), k)
        hit = np.isfinite(d)
        jj = np.minimum(j, n_stable - 1)
        ids = np.where(hit, grasp_of[stable][jj], -1)
        fing = finger_of[stable][jj]
        earlier = np.tril(np.ones((k, k), dtype=bool), -1)  # [a, b]: b comes before a
        dup = ((ids[:, :, None] == ids[:, None, :]) & earlier).any(2)
        ids[dup] = -1
        order = np.argsort(ids < 0, axis=1, kind="stable")
        ids = np.take_along_axis(ids, order, axis=1)
        fing = np.take_along_axis(fing, order, axis=1)
        grasp_set[:, :min(set_size, k)] = ids[:, :set_size]
        set_finger[:, :min(set_size, k)] = fing[:, :set_size]
        grasp_set[d[:, 0] > radius] = -1  # no stable contact within radius: not positive
        grasp = grasp_set[:, 0].copy()
    negative = np.zeros(len(pts), dtype=bool)
    if failed.any() and len(pts):
        d, _ = cKDTree(flat[failed]).query(pts, k=1, distance_upper_bound=radius)
        negative = np.isfinite(d) & (grasp < 0)
    return grasp, negative, grasp_set, np.where(grasp_set >= 0, set_finger, 0)


def _stable_touched(folder: Path, n_stable: int) -> tuple[np.ndarray, bool]:
    """The labels' per-finger touched regions of the stable-grasp table (the stable
    grasps in file order, as :func:`build_targets` keeps them): ``(S, 2) int64`` and
    whether the file records them (else all ``NO_REGION``)."""
    gs = read_acronym_h5(folder / GRASPS_FILE)
    none = np.full((n_stable, 2), NO_REGION, dtype=np.int64)
    if gs.touched_regions is None:
        return none, False
    touched = np.asarray(gs.touched_regions, dtype=np.int64)[np.nonzero(gs.success)[0]]
    if touched.shape != (n_stable, 2):
        raise ValueError(f"{folder / GRASPS_FILE}: touched_regions of {len(touched)} stable "
                         f"grasps, the cached targets hold {n_stable}; rebuild {TARGETS_FILE}")
    return touched, True


def labelled_grasps(folder: Path) -> dict[str, np.ndarray]:
    """Every labelled grasp of an object folder, for the held judgement: ``all_rot (M, 3,
    3)``, ``all_centre (M, 3)``, ``all_width (M,)``, ``all_label (M,)`` bool, ``all_touched
    (M, 2)`` and ``all_contact (M, 2, 3)`` (NaN for a finger that touched nothing)."""
    gs = read_acronym_h5(folder / GRASPS_FILE)
    c = gs.centres
    m = len(gs)
    width = (np.asarray(gs.widths, np.float64) if gs.widths is not None
             else np.full(m, MAX_OPENING))
    touched = (np.asarray(gs.touched_regions, np.int64) if gs.touched_regions is not None
               else np.full((m, 2), NO_REGION, np.int64))
    contact = (np.asarray(gs.contacts, np.float64) if gs.contacts is not None
               else np.full((m, 2, 3), np.nan))
    return {"all_rot": c[:, :3, :3], "all_centre": c[:, :3, 3],
            "all_width": np.where(np.isfinite(width), width, MAX_OPENING),
            "all_label": np.asarray(gs.success, bool), "all_touched": touched,
            "all_contact": contact}


def seen_by_view(contacts: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``(M,)`` bool: the grasps with a finger contact (``contacts (M, 2, 3)``, NaN for
    none) within ``HELD_VISIBLE_RADIUS`` of the view's ``points``: grasps the camera saw."""
    ok = np.isfinite(contacts).all(-1)  # (M, 2)
    dist, _ = cKDTree(points).query(np.where(ok[..., None], contacts, 1e6).reshape(-1, 3),
                                    k=1, distance_upper_bound=HELD_VISIBLE_RADIUS)
    return np.isfinite(dist).reshape(-1, 2).any(1)


def _surface_samples(folder: Path, count: int) -> np.ndarray:
    """``count`` area-weighted points on the object's true mesh (object frame), the same
    for every call (seeded)."""
    import trimesh

    mesh = LabelledObject.load(folder).mesh
    pts, _ = trimesh.sample.sample_surface(mesh, count, seed=0)
    return np.asarray(pts, np.float64)


_HAND = None


def _hand():
    global _HAND
    if _HAND is None:
        from ..gripper import PandaHand

        _HAND = PandaHand()
    return _HAND


def _colliding_poses(d: dict, p: np.ndarray, seen: np.ndarray, count: int,
                     rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Up to ``count`` poses (rotations ``(C, 3, 3)``, centres ``(C, 3)``, object frame):
    seen labelled grasps pushed along their approach and closing axes
    (``COLLIDING_PUSH``, ``COLLIDING_SHIFT``) where the fully open hand meets the true
    mesh (``d["surface"]``); first those that clear the view's points ``p`` by the
    planner's margin (a collision test on the view passes them, the arm's approach does
    not), then the others."""
    from ..refine import COLLISION_MARGIN

    pool = np.nonzero(seen)[0]
    if len(pool) == 0 or count <= 0:  # (count 0: no draw from rng)
        return np.zeros((0, 3, 3)), np.zeros((0, 3))
    tries = pool[rng.integers(0, len(pool), size=4 * count)]
    rot = d["all_rot"][tries]
    push = rng.uniform(*COLLIDING_PUSH, size=len(tries))
    shift = rng.uniform(-COLLIDING_SHIFT, COLLIDING_SHIFT, size=len(tries))
    centre = d["all_centre"][tries] + push[:, None] * rot[:, :, 2] + shift[:, None] * rot[:, :, 0]
    poses = np.tile(np.eye(4), (len(tries), 1, 1))
    poses[:, :3, :3], poses[:, :3, 3] = rot, centre
    hand = _hand()
    hits = np.nonzero(hand.collides_with_points(poses, d["surface"], width=MAX_OPENING,
                                                margin=0.0))[0]
    clear = ~hand.collides_with_points(poses[hits], p, width=MAX_OPENING,
                                       margin=COLLISION_MARGIN)
    keep = np.concatenate([hits[clear], hits[~clear]])[:count]
    return rot[keep], centre[keep]


def _fingerprint(folder: Path) -> str:
    parts = {}
    for name in (VIEWS_FILE, GRASPS_FILE):
        st = (folder / name).stat()
        parts[name] = [st.st_size, st.st_mtime_ns]
    return json.dumps(parts, sort_keys=True)


def build_targets(folder: str | Path, contact_radius: float = CONTACT_RADIUS) -> Path:
    """Compute and cache ``<folder>/targets.npz`` for every view of one object.

    Cached arrays: ``offsets (V+1,)`` (as in views.npz), ``grasp (sum P,) int32`` (index
    into the stable-grasp table, -1 for none), ``grasp_set (sum P, TARGET_SET) int16``
    (every stable grasp with a contact within ``SET_RADIUS``, nearest first, for the
    positives; -1 elsewhere), ``grasp_set_finger`` int8 (which
    of each member's contacts is the nearest), ``negative (sum P,) bool``, the stable
    grasps' ``contact (S, 2, 3)``, and the
    stable-grasp table ``centre (S, 3)``, ``quat (S, 4)`` wxyz canonical, ``width (S,)``,
    all in the object frame. Contacts come from ``grasps/igsf/contacts``, or are recovered
    from the object's mesh for files without them (real ACRONYM files).
    """
    folder = Path(folder)
    fingerprint = _fingerprint(folder)
    gs = read_acronym_h5(folder / GRASPS_FILE)
    if gs.contacts is None:
        from .acronym import contacts_from_mesh

        mesh = LabelledObject.load(folder).mesh
        gs.contacts = contacts_from_mesh(gs.centres, gs.widths, mesh)
    with np.load(folder / VIEWS_FILE) as z:
        points, offsets = z["points"], z["offsets"]
    grasp, negative, grasp_set, set_finger = assign_targets(points, gs.contacts, gs.success,
                                                            contact_radius)

    stable = np.nonzero(gs.success)[0]
    remap = np.full(len(gs) + 1, -1, dtype=np.int64)
    remap[stable] = np.arange(len(stable))
    grasp = remap[grasp]  # -1 stays -1 through the extra slot
    grasp_set = remap[grasp_set]
    centres = gs.centres[stable]
    if gs.widths is not None:
        width = gs.widths[stable]
    else:
        c = gs.contacts[stable]
        width = np.linalg.norm(c[:, 0] - c[:, 1], axis=1)
    width = np.where(np.isfinite(width), width, MAX_OPENING)

    path = folder / TARGETS_FILE
    # A file of its own per writer: two processes building the same folder's targets
    # (two evaluations started together) each replace the cache with a whole file.
    fd, tmp = tempfile.mkstemp(prefix=TARGETS_FILE + ".", suffix=".tmp", dir=folder)
    with os.fdopen(fd, "wb") as f:
        np.savez(
            f,
            version=np.int64(_TARGETS_VERSION),
            contact_radius=np.float64(contact_radius),
            source=np.array(fingerprint),
            offsets=offsets.astype(np.int64),
            grasp=grasp.astype(np.int32),
            grasp_set=grasp_set.astype(np.int16),
            grasp_set_finger=set_finger.astype(np.int8),
            contact=gs.contacts[stable].astype(np.float64),
            negative=negative,
            centre=centres[:, :3, 3].astype(np.float64),
            quat=(matrix_to_quat(centres[:, :3, :3]) if len(stable) else np.zeros((0, 4))),
            width=width.astype(np.float64),
        )
    os.chmod(tmp, 0o644)  # as a plain open() would have made it
    os.replace(tmp, path)
    return path


def targets_are_fresh(folder: str | Path, contact_radius: float = CONTACT_RADIUS) -> bool:
    """Whether ``targets.npz`` exists and matches the current views, grasps and radius."""
    path = Path(folder) / TARGETS_FILE
    if not path.is_file():
        return False
    try:
        with np.load(path) as z:
            return (
                int(z["version"]) == _TARGETS_VERSION
                and abs(float(z["contact_radius"]) - contact_radius) < 1e-12
                and str(z["source"]) == _fingerprint(Path(folder))
            )
    except (OSError, KeyError, ValueError):
        return False


# ---------------------------------------------------------------------------- dataset


def object_folders(root: str | Path | Sequence[str | Path],
                   names: Iterable[str] | None = None) -> list[Path]:
    """Object folders under ``root`` (a folder of object folders, one object folder, or
    a list of either), optionally only those whose folder name is in ``names``."""
    if isinstance(root, (str, Path)):
        root = Path(root)
        if is_object_folder(root):
            folders = [root]
        elif root.is_dir():
            folders = sorted(p for p in root.iterdir() if is_object_folder(p))
        else:
            raise FileNotFoundError(f"{root} is neither an object folder nor a folder of them")
    else:
        folders = [f for r in root for f in object_folders(r)]
    if names is not None:
        keep = set(names)
        folders = [p for p in folders if p.name in keep]
    return folders


def is_labelled(folder: Path) -> bool:
    """The object folder carries both its partial views and its grasp labels."""
    return (folder / VIEWS_FILE).is_file() and (folder / GRASPS_FILE).is_file()


def labelled_folders(root: str | Path | Sequence[str | Path]) -> list[Path]:
    """The object folders under ``root`` (as :func:`object_folders`) that carry both
    partial views and grasp labels: what training and evaluation read.

    Raises ``ValueError`` naming the folder and the command that fills it when a root is
    missing or none of its objects is labelled and rendered yet."""
    roots = [root] if isinstance(root, (str, Path)) else list(root)
    out: list[Path] = []
    for r in roots:
        try:
            found = object_folders(r)
        except FileNotFoundError as exc:
            raise ValueError(f"{exc}; make it with `igsf-data all --split test|val|train "
                             f"--out {r}` (or `make data-test`)") from None
        ok = [p for p in found if is_labelled(p)]
        if not found:
            raise ValueError(f"{r} holds no object folders (an object.json and region "
                             f"meshes each); make them with `igsf-data all --split "
                             f"test|val|train --out {r}`")
        if not ok:
            raise ValueError(
                f"no object folder under {r} has both {VIEWS_FILE} and {GRASPS_FILE} "
                f"({len(found)} object folders there); add them with `igsf-data labels "
                f"--root {r}` and `igsf-data views --root {r}`")
        out.extend(ok)
    return out


class GraspViewDataset(Dataset):
    """All (object, view) pairs of object folders that hold ``views.npz`` and
    ``grasps.h5`` (the latter marked complete, unless ``require_complete=False``).

    Parameters
    ----------
    root : folder of object folders, one object folder, or a list of object folders
    num_points : points per item (N)
    names : keep only object folders with these names (a split)
    augment : False, True (default ``Augmentation()``) or an ``Augmentation``
    seed : with ``set_epoch``, fixes every item's randomness: item ``i`` of epoch ``e``
        draws from ``default_rng([seed, e, i])``, whatever worker loads it
    contact_radius : the assignment radius (m)
    min_view_points : views with fewer points are skipped

    Each item is a dict of tensors (N = ``num_points``; frame: the centred, augmented
    cloud unless stated):

    ``points (N, 3) float32`` centred on ``centroid``;
    ``centroid (3,) float32`` in the object frame, so ``object = rotation.T @ p + centroid``;
    ``rotation (3, 3) float32`` the augmentation rotation (identity without);
    ``regions (N,) int64``;
    ``grasp_pos (N,) float32`` 1 for positives; ``grasp_neg (N,) float32`` 1 for verified
    negatives; ``grasp_mask (N,) float32`` = pos or neg (where the stability loss applies);
    ``grasp_offset (N, 3) float32`` grasp centre minus point (0 unless positive);
    ``grasp_quat (N, 4) float32`` wxyz, qw >= 0 (identity unless positive);
    ``grasp_width (N,) float32`` (0 unless positive);
    ``grasp_set_valid (N, K)``, ``grasp_set_offset (N, K, 3)``, ``grasp_set_quat (N, K, 4)``,
    ``grasp_set_width (N, K)`` float32: the same targets for every stable grasp with a
    contact within ``SET_RADIUS`` (``K = TARGET_SET``, nearest first; slot 0 is the grasp
    above), each offset taken from that member's contact (the member moved to the point);
    ``grasp_touched (N, 2) int64`` the region each finger of the positive's grasp
    (the one above) touched, finger 0 on the grasp's ``+x``, ``NO_REGION`` (-1) for none
    and everywhere else; ``grasp_touched_valid (N,) float32`` 1 for the positives whose
    label file records touched regions;
    ``indices (N,) int64`` the view's points the item holds; ``object_index``,
    ``view_index`` () int64.

    With ``held_grasps = E > 0``, also ``E`` labelled grasps (stable and failed, half and
    half where the view has both) whose finger contacts the view saw (one within
    ``HELD_VISIBLE_RADIUS`` of its points), for the contact stream's held judgement:
    ``held_centre (E, 3)``, ``held_quat (E, 4)`` wxyz, ``held_width (E,)``,
    ``held_label (E,)`` 1 = held and lifted level, ``held_touched (E, 2) int64`` the
    regions the fingers touched, ``held_valid (E,)`` 0 for padding rows (a view that saw
    fewer than ``E`` labelled grasps), all float32 but ``held_touched``, item frame.

    With ``held_colliding = C > 0`` as well, up to ``C`` of the failed rows are instead
    *colliding poses*: seen labelled grasps pushed deeper along their approach (and a few
    millimetres along the closing axis, ``COLLIDING_PUSH``, ``COLLIDING_SHIFT``) where the
    open hand runs into the object's true mesh, those that still clear the view's points
    by the planner's collision margin first (they hit a side the camera missed), labelled
    not held. The labels hold only poses that clear the object, so without them the
    judgement never sees a hand that runs into the object, and it can favour such poses
    where the view does not show the side they hit. Their fingers' regions are
    unknown: ``held_contact_valid (E,)`` is 0 there (1 on every other real row), and the
    contact loss skips them.

    With ``held_planned = P > 0``, the first rows of a view that has *planner rows*
    (``planned.npz``, :mod:`model.data.planned`: a planner's best grasps on that view,
    verified in the label physics) are up to ``P`` of them, half held and half not where
    it has both, with the planner's width; the labelled and colliding rows fill the rest.
    """

    def __init__(
        self,
        root: str | Path | Sequence[str | Path],
        num_points: int = 2048,
        *,
        names: Iterable[str] | None = None,
        augment: bool | Augmentation = False,
        seed: int = 0,
        contact_radius: float = CONTACT_RADIUS,
        min_view_points: int = 64,
        require_complete: bool = True,
        progress: bool = True,
        held_grasps: int = 0,
        held_colliding: int = 0,
        held_planned: int = 0,
    ) -> None:
        if num_points < 1:
            raise ValueError(f"num_points must be >= 1, got {num_points}")
        if not contact_radius > 0:
            raise ValueError(f"contact_radius must be > 0 m, got {contact_radius}")
        if held_grasps < 0:
            raise ValueError(f"held_grasps must be >= 0, got {held_grasps}")
        self.num_points = int(num_points)
        self.held_grasps = int(held_grasps)
        if not 0 <= held_colliding <= held_grasps - held_grasps // 2:
            raise ValueError(f"held_colliding must lie in 0..{held_grasps - held_grasps // 2} "
                             f"(the failed half of held_grasps), got {held_colliding}")
        self.held_colliding = int(held_colliding)
        rest = held_grasps - held_planned
        if not 0 <= held_planned <= held_grasps or held_colliding > rest - rest // 2:
            raise ValueError(f"held_planned must lie in 0..{held_grasps} (the held rows) and "
                             f"leave room for the {held_colliding} colliding rows in the "
                             f"failed half of the rest, got {held_planned}")
        self.held_planned = int(held_planned)
        self.augmentation = Augmentation() if augment is True else (augment or None)
        self.seed = int(seed)
        self.epoch = 0
        self.contact_radius = float(contact_radius)

        folders = []
        for p in object_folders(root, names):
            if not is_labelled(p):
                continue
            if require_complete:
                import h5py

                with h5py.File(p / GRASPS_FILE, "r") as f:
                    if not bool(f.attrs.get("complete", True)):
                        log.warning("skipping %s: its grasps.h5 is marked incomplete", p)
                        continue
            folders.append(p)
        if not folders:
            raise ValueError(
                f"no object folder under {root} has both {VIEWS_FILE} and {GRASPS_FILE}"
            )
        self.folders = folders
        stale = [p for p in folders if not targets_are_fresh(p, self.contact_radius)]
        if stale:
            from tqdm import tqdm

            for p in tqdm(stale, desc="grasp targets", disable=not progress):
                build_targets(p, self.contact_radius)

        self.items: list[tuple[int, int]] = []
        for k, p in enumerate(folders):
            with np.load(p / VIEWS_FILE) as z:
                sizes = np.diff(z["offsets"])
            self.items += [(k, v) for v in np.nonzero(sizes >= min_view_points)[0].tolist()]
        self._cache: dict[int, dict[str, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self.items)

    def set_epoch(self, epoch: int) -> None:
        """Draw fresh augmentations for a new epoch (still deterministic per seed).
        DataLoader workers hold copies of the dataset: call this before iterating, and
        do not use ``persistent_workers`` if the epoch is to reach them."""
        self.epoch = int(epoch)

    def _object(self, k: int) -> dict[str, np.ndarray]:
        data = self._cache.get(k)
        if data is None:
            folder = self.folders[k]
            # Another dataset over the same folders (another radius) may have rewritten
            # the cache since __init__.
            if not targets_are_fresh(folder, self.contact_radius):
                build_targets(folder, self.contact_radius)
            with np.load(folder / VIEWS_FILE) as z:
                data = {"points": z["points"], "regions": z["regions"], "offsets": z["offsets"]}
            with np.load(folder / TARGETS_FILE) as z:
                data.update({key: z[key] for key in ("grasp", "grasp_set", "grasp_set_finger",
                                                      "negative", "centre", "quat", "width",
                                                      "contact")})
            data["rot"] = quat_to_matrix(data["quat"]).reshape(-1, 3, 3)
            data["touched"], data["touched_known"] = _stable_touched(folder,
                                                                     len(data["centre"]))
            if self.held_grasps:
                data.update(labelled_grasps(folder))
            if self.held_colliding:
                data["surface"] = _surface_samples(folder, COLLIDING_SURFACE_SAMPLES)
            if self.held_planned:
                from .planned import load_planned

                data["planned"] = load_planned(folder)
            self._cache[k] = data
        return data

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        k, v = self.items[i]
        d = self._object(k)
        s = slice(int(d["offsets"][v]), int(d["offsets"][v + 1]))
        pts = np.asarray(d["points"][s], dtype=np.float64)
        n = self.num_points
        aug = self.augmentation
        rot = np.eye(3)
        if aug is None:
            idx = farthest_point_sampling(pts, n, start=0)
            p = pts[idx]
        else:
            rng = np.random.default_rng([self.seed, self.epoch, i])
            pool = np.arange(len(pts))
            if aug.dropout > 0:
                keep = rng.random(len(pts)) >= rng.uniform(0, aug.dropout)
                if keep.any():
                    pool = pool[keep]
            idx = pool[random_sampling(len(pool), n, rng)]
            p = pts[idx]
            if aug.noise_std > 0:
                p = p + rng.normal(0.0, aug.noise_std, size=p.shape)
            rot = aug.rotation(rng)

        grasp = d["grasp"][s][idx].astype(np.int64)
        pos = grasp >= 0
        neg = d["negative"][s][idx]
        g = grasp[pos]
        offset = np.zeros((n, 3))
        offset[pos] = d["centre"][g] - p[pos]  # object frame, from the (noisy) point
        quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        if pos.any():
            quat[pos] = matrix_to_quat(rot @ d["rot"][g])
        width = np.zeros(n)
        width[pos] = d["width"][g]
        # the set of stable grasps per point (slot 0 is the one above), same frames
        gset = d["grasp_set"][s][idx].astype(np.int64)
        gset[~pos] = -1
        sv = gset >= 0
        set_offset = np.zeros((n, gset.shape[1], 3))
        set_quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, gset.shape[1], 1))
        set_width = np.zeros(gset.shape)
        if sv.any():
            gs_ = gset[sv]
            # each member moved so that its contact nearest the point lands on the point: a
            # member whose contact lies 1 cm down the wall must not teach a deeper grasp
            fing = d["grasp_set_finger"][s][idx].astype(np.int64)[sv]
            set_offset[sv] = (d["centre"][gs_] - d["contact"][gs_, fing]) @ rot.T
            set_quat[sv] = matrix_to_quat(rot @ d["rot"][gs_])
            set_width[sv] = d["width"][gs_]

        touched = np.full((n, 2), NO_REGION, dtype=np.int64)
        touched[pos] = d["touched"][g]
        touched_valid = pos & d["touched_known"]

        centroid = p.mean(axis=0)
        points = (p - centroid) @ rot.T
        offset = offset @ rot.T

        f32 = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
        held = {}
        if self.held_grasps:
            held = self._held_items(d, p, centroid, rot, np.random.default_rng(
                [self.seed, self.epoch, i, 1]), view=v)
            held = {k: (torch.from_numpy(v) if k == "held_touched" else f32(v))
                    for k, v in held.items()}
        return {**held,
            "points": f32(points),
            "centroid": f32(centroid),
            "rotation": f32(rot),
            "regions": torch.from_numpy(d["regions"][s][idx].astype(np.int64)),
            "grasp_pos": f32(pos),
            "grasp_neg": f32(neg),
            "grasp_mask": f32(pos | neg),
            "grasp_offset": f32(offset),
            "grasp_quat": f32(quat),
            "grasp_width": f32(width),
            "grasp_set_valid": f32(sv),
            "grasp_set_offset": f32(set_offset),
            "grasp_set_quat": f32(set_quat),
            "grasp_set_width": f32(set_width),
            "grasp_touched": torch.from_numpy(touched),
            "grasp_touched_valid": f32(touched_valid),
            "indices": torch.from_numpy(idx.astype(np.int64)),
            "object_index": torch.tensor(k, dtype=torch.int64),
            "view_index": torch.tensor(v, dtype=torch.int64),
        }

    def _held_items(self, d: dict, p: np.ndarray, centroid: np.ndarray, rot: np.ndarray,
                    rng: np.random.Generator, view: int = -1) -> dict[str, np.ndarray]:
        """``held_grasps`` rows (class docstring), moved into the item's frame: the view's
        planner rows first (``held_planned``), then labelled grasps whose contacts this
        view saw, then colliding poses."""
        e = self.held_grasps
        pl_rot, pl_centre, pl_width, pl_label, pl_touched = self._planned_rows(d, view, rng)
        n_pl = len(pl_rot)
        out = self._labelled_held_items(d, p, centroid, rot, rng, e - n_pl)
        if not self.held_colliding:
            out.pop("held_contact_valid")
        if n_pl == 0:
            return out
        planned = {"held_centre": (pl_centre - centroid) @ rot.T,
                   "held_quat": matrix_to_quat(rot @ pl_rot),
                   "held_width": pl_width, "held_label": pl_label.astype(np.float64),
                   "held_touched": pl_touched, "held_valid": np.ones(n_pl),
                   "held_contact_valid": np.ones(n_pl)}
        return {k: np.concatenate([planned[k], v]) for k, v in out.items()}

    def _planned_rows(self, d: dict, view: int, rng: np.random.Generator):
        """Up to ``held_planned`` of the view's planner rows, half held and half not
        where the view has both: rotations, centres (object frame), widths, labels,
        touched regions."""
        h = self.held_planned
        pl = d.get("planned") if h else None
        if pl is None or view < 0:
            return (np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool),
                    np.zeros((0, 2), np.int64))
        mine = np.nonzero(pl["view"] == view)[0]
        good, bad = mine[pl["label"][mine]], mine[~pl["label"][mine]]
        good, bad = good[rng.permutation(len(good))], bad[rng.permutation(len(bad))]
        n_bad = min(len(bad), max(h // 2, h - len(good)))
        idx = np.concatenate([bad[:n_bad], good[:h - n_bad]])
        return (pl["rot"][idx], pl["centre"][idx], pl["width"][idx], pl["label"][idx],
                pl["touched"][idx])

    def _labelled_held_items(self, d: dict, p: np.ndarray, centroid: np.ndarray,
                             rot: np.ndarray, rng: np.random.Generator,
                             e: int) -> dict[str, np.ndarray]:
        """``e`` rows of labelled grasps whose contacts this view saw and colliding poses
        (class docstring), item frame."""
        seen = seen_by_view(d["all_contact"], p)
        label = d["all_label"]
        crash_rot, crash_centre = _colliding_poses(d, p, seen,
                                                   min(self.held_colliding, e - e // 2), rng)
        chosen = []
        for pool, share in ((np.nonzero(seen & label)[0], e // 2),
                            (np.nonzero(seen & ~label)[0], e - e // 2 - len(crash_rot))):
            chosen.append(pool[rng.permutation(len(pool))[:share]])
        idx = np.concatenate(chosen)
        if len(idx) + len(crash_rot) < e:  # one class short: fill from the other's rest
            rest = np.setdiff1d(np.nonzero(seen)[0], idx)
            idx = np.concatenate([idx, rest[rng.permutation(len(rest))[
                :e - len(idx) - len(crash_rot)]]])
        k, c = len(idx), len(crash_rot)
        centre = np.zeros((e, 3))
        quat = np.tile([1.0, 0.0, 0.0, 0.0], (e, 1))
        width = np.full(e, MAX_OPENING)
        lab = np.zeros(e)
        touched = np.full((e, 2), NO_REGION, np.int64)
        valid = np.zeros(e)
        contact_valid = np.zeros(e)
        if k:
            centre[:k] = (d["all_centre"][idx] - centroid) @ rot.T
            quat[:k] = matrix_to_quat(rot @ d["all_rot"][idx])
            width[:k] = d["all_width"][idx]
            lab[:k] = label[idx]
            touched[:k] = d["all_touched"][idx]
            valid[:k] = 1.0
            contact_valid[:k] = 1.0
        if c:  # not held; width the full opening the hand approaches with
            centre[k:k + c] = (crash_centre - centroid) @ rot.T
            quat[k:k + c] = matrix_to_quat(rot @ crash_rot)
            valid[k:k + c] = 1.0
        return {"held_centre": centre, "held_quat": quat, "held_width": width,
                "held_label": lab, "held_touched": touched, "held_valid": valid,
                "held_contact_valid": contact_valid}
