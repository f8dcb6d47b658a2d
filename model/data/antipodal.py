"""Antipodal grasp candidates on a labelled mesh, the ACRONYM way (docs/design.md §6).

A surface point ``p1`` is drawn (area-weighted) with its outward normal ``n1``; a ray
cast inwards along ``-n1`` finds where it leaves the material, ``p2``. The pair is a
candidate when the gap fits the open hand (``|p2 - p1| <= 0.08``) and the exit normal
lies in the friction cone of the closing line (``n2 . d >= cos(atan(mu))``). The grasp
centre is the midpoint, the closing axis ``x`` points from ``p1`` to ``p2``, and the
approach ``z`` is the closing axis' perpendicular turned by several rolls about ``x``.
Poses whose fully open hand touches the object, or reaches below the support plane
``z = 0`` (the object stands on a table), are dropped.

A ray only ever spans material, so a part wider than the hand (a 12 cm body) yields no
pair across it; thin walls yield pinch grasps across the wall, which the collision test
keeps only where the hand fits (rims, handles).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import MAX_OPENING, centre_to_base, normalize
from ..gripper import PandaHand
from .mesh import LabelledObject


@dataclass
class GraspCandidates:
    """Collision-free antipodal grasps of one object, in the object frame.

    Attributes
    ----------
    transforms : (M, 4, 4) float64, grasp-centre poses (docs/design.md §2)
    widths : (M,) float64, distance between the two contacts (m)
    contacts : (M, 2, 3) float64, finger contacts; index 0 is the finger on the ``+x``
        side (URDF ``panda_leftfinger``), index 1 the one on ``-x``
    contact_regions : (M, 2) int64, region index (``REGIONS``) of the face at each contact
    """

    transforms: np.ndarray
    widths: np.ndarray
    contacts: np.ndarray
    contact_regions: np.ndarray

    def __len__(self) -> int:
        return len(self.transforms)

    @property
    def base_transforms(self) -> np.ndarray:
        """``(M, 4, 4)`` hand-base poses (ACRONYM convention)."""
        return centre_to_base(self.transforms)

    def subset(self, index) -> "GraspCandidates":
        return GraspCandidates(
            self.transforms[index], self.widths[index], self.contacts[index],
            self.contact_regions[index],
        )

    @classmethod
    def empty(cls) -> "GraspCandidates":
        return cls(np.zeros((0, 4, 4)), np.zeros(0), np.zeros((0, 2, 3)),
                   np.zeros((0, 2), dtype=np.int64))

    @classmethod
    def concatenate(cls, parts: list["GraspCandidates"]) -> "GraspCandidates":
        if not parts:
            return cls.empty()
        return cls(*(np.concatenate([getattr(p, k) for p in parts]) for k in
                     ("transforms", "widths", "contacts", "contact_regions")))


def _surface_samples(mesh, count: int, rng: np.random.Generator,
                     face_weights: np.ndarray | None = None):
    """Area-weighted points ``(count, 3)`` on ``mesh`` and the index of their faces;
    ``face_weights (F,)`` multiplies each face's area (more samples where it is > 1)."""
    area = mesh.area_faces
    if face_weights is not None:
        area = area * face_weights
    faces = rng.choice(len(area), size=count, p=area / area.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    tri = mesh.triangles[faces]
    pts = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    return pts, faces


def _perpendicular(x: np.ndarray) -> np.ndarray:
    """A unit vector ``(K, 3)`` perpendicular to each unit ``x (K, 3)`` (deterministic)."""
    ref = np.where(np.abs(x[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    return normalize(np.cross(x, ref))


def antipodal_pairs(
    mesh,
    count: int,
    rng: np.random.Generator,
    friction: float,
    max_width: float = MAX_OPENING,
    min_width: float = 0.001,
    max_cone_deg: float = 45.0,
    face_weights: np.ndarray | None = None,
):
    """Draw ``count`` surface points (area-weighted, times ``face_weights (F,)`` when
    given) and keep the antipodal pairs.

    Returns ``p1 (K, 3)``, ``p2 (K, 3)``, face indices ``f1 (K,)``, ``f2 (K,)``. The
    friction cone half-angle is ``atan(friction)``, capped at ``max_cone_deg``.
    """
    p1, f1 = _surface_samples(mesh, count, rng, face_weights)
    n1 = mesh.face_normals[f1]
    d = -n1
    # Start a hair inside the surface so the ray does not re-hit its own face.
    origins = p1 + 1e-5 * d
    tri, ray, loc = mesh.ray.intersects_id(origins, d, multiple_hits=False, return_locations=True)
    if len(ray) == 0:
        e = np.zeros((0, 3))
        return e, e, np.zeros(0, np.int64), np.zeros(0, np.int64)
    order = np.argsort(ray, kind="stable")  # keep the draw order: determinism
    tri, ray, loc = tri[order], ray[order], loc[order]
    width = np.linalg.norm(loc - p1[ray], axis=1)
    n2 = mesh.face_normals[tri]
    cos_cone = np.cos(min(np.arctan(friction), np.radians(max_cone_deg)))
    in_cone = np.einsum("ij,ij->i", n2, d[ray]) >= cos_cone
    ok = (width >= min_width) & (width <= max_width) & in_cone
    return p1[ray[ok]], loc[ok], f1[ray[ok]], tri[ok]


def grasps_from_pairs(
    p1: np.ndarray, p2: np.ndarray, rolls: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Grasp-centre poses ``(K * rolls, 4, 4)`` for contact pairs, ``rolls`` approach
    directions each (evenly spaced rolls about the closing axis from a random start),
    and the index ``(K * rolls,)`` of each pose's pair."""
    k = len(p1)
    x = normalize(p2 - p1)
    u = _perpendicular(x)
    v = np.cross(x, u)
    theta = rng.uniform(0.0, 2.0 * np.pi, size=(k, 1)) + 2.0 * np.pi * np.arange(rolls) / rolls
    c, s = np.cos(theta)[..., None], np.sin(theta)[..., None]
    z = c * u[:, None] + s * v[:, None]  # (K, rolls, 3)
    xx = np.broadcast_to(x[:, None], z.shape)
    y = np.cross(z, xx)
    t = np.zeros((k, rolls, 4, 4))
    t[..., :3, 0], t[..., :3, 1], t[..., :3, 2] = xx, y, z
    t[..., :3, 3] = ((p1 + p2) / 2.0)[:, None]
    t[..., 3, 3] = 1.0
    return t.reshape(-1, 4, 4), np.repeat(np.arange(k), rolls)


def sample_antipodal(
    obj: LabelledObject,
    n: int,
    rng: np.random.Generator,
    hand: PandaHand | None = None,
    approaches_per_pair: int = 4,
    *,
    max_width: float = MAX_OPENING,
    table_z: float | None = 0.0,
    max_draws: int | None = None,
    region_boost: dict[str, float] | None = None,
) -> GraspCandidates:
    """Up to ``n`` collision-free antipodal grasps of ``obj`` (object frame).

    ``region_boost`` (region name -> factor) draws the first contact that many times more
    often per unit area on those regions (e.g. ``{"handle": 3}``): the task regions are
    small, and a denser candidate set there teaches the network where tasks live.

    Surface points are drawn in rounds until ``n`` grasps are found or ``max_draws``
    points (default ``max(2000, 20 n)``) have been tried, so an object with few graspable
    parts returns fewer. The hand is tested fully open (0.08 m), not at the contact
    width, as it would approach. ``table_z``: every hand part must stay at or above it
    (None: no support plane). Deterministic for a given ``rng`` state.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if approaches_per_pair < 1:
        raise ValueError(f"approaches_per_pair must be >= 1, got {approaches_per_pair}")
    if not 0 < max_width <= MAX_OPENING:
        raise ValueError(f"max_width must lie in (0, {MAX_OPENING}], got {max_width}")
    hand = hand or PandaHand()
    mesh = obj.mesh
    weights = None
    if region_boost:
        from .regions import region_index

        weights = np.ones(len(mesh.faces))
        for name, factor in region_boost.items():
            if not factor > 0:
                raise ValueError(f"region_boost[{name!r}] must be > 0, got {factor}")
            weights[obj.face_regions == region_index(name)] = float(factor)
    max_draws = max(2000, 20 * n) if max_draws is None else max_draws
    found: list[GraspCandidates] = []
    total, drawn = 0, 0
    batch = int(np.clip(2 * n // approaches_per_pair, 64, 1024))
    while total < n and drawn < max_draws:
        count = min(batch, max_draws - drawn)
        drawn += count
        p1, p2, f1, f2 = antipodal_pairs(mesh, count, rng, obj.friction, max_width=max_width,
                                         face_weights=weights)
        if len(p1) == 0:
            continue
        poses, pair = grasps_from_pairs(p1, p2, approaches_per_pair, rng)
        keep = np.ones(len(poses), dtype=bool)
        if table_z is not None:
            keep &= hand.lowest_z(poses, MAX_OPENING) >= table_z
        idx = np.nonzero(keep)[0]
        if len(idx):
            hit = hand.collides_with_mesh(poses[idx], mesh, width=MAX_OPENING)
            idx = idx[~hit]
        if len(idx) == 0:
            continue
        pr = pair[idx]
        found.append(GraspCandidates(
            transforms=poses[idx],
            widths=np.linalg.norm(p2[pr] - p1[pr], axis=1),
            contacts=np.stack([p2[pr], p1[pr]], axis=1),  # +x finger first
            contact_regions=np.stack([obj.face_regions[f2[pr]], obj.face_regions[f1[pr]]], 1),
        ))
        total += len(idx)
    out = GraspCandidates.concatenate(found)
    return out.subset(slice(0, n))
