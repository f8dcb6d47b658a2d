"""Procedural household objects in the paper's ten categories (docs/design.md §6).

Every object is one watertight mesh in metres, z up, resting on ``z = 0`` with its body
axis on ``x = y = 0``, and every face carries an affordance region (docs/design.md §4):

- Bodies are revolved profiles (a lathe) with real wall thickness: the outer wall, a
  rounded lip, the inner wall offset inwards by the wall thickness, and an inner floor.
  Closed objects (bottle, teapot) are solid.
- Handles, container grips and teapot spouts are tubes swept along planar curves and
  fused onto the body with manifold3d. Every input face gets a unique manifold face id,
  so each output face is labelled by the part face it came from: exact, no guessing.
- A pitcher's spout is a pulled-out lip (the rim bent outwards on the side opposite the
  handle); bottle and vase necks are labelled ``spout``.
- Regions on revolved parts follow the profile: ``base`` is the outside bottom and the
  lowest ``BASE_BAND`` of the outer wall, ``rim`` the lip and the top ``RIM_BAND`` of the
  wall (inside and outside), ``body`` the rest of the wall and the inner floor.

The handle side is ``+x``; spouts point to ``-x``.

A seed picks the instance: ``make_object(category, seed)`` is a pure function of its
arguments (the category is mixed into the seed with CRC-32, never Python's ``hash``).
Train and test seeds are disjoint ranges; the test set is 50 fixed objects.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import trimesh

from .mesh import LabelledObject
from .regions import CATEGORIES, REGION_INDEX

#: Height of the lip band labelled ``rim`` (m), inside and outside of the wall.
RIM_BAND = 0.01
#: Height of the lowest band of the outer wall labelled ``base`` (m).
BASE_BAND = 0.005
#: Polygon sides of a revolved body.
SECTIONS = 64
#: Target profile segment length (m).
SPACING = 0.004
#: Lifting limit for generated objects (kg); a Panda's payload is 3 kg.
MAX_MASS = 1.5
MIN_MASS = 0.01
FRICTION_RANGE = (0.4, 1.0)

#: Train seeds are ``0 .. TRAIN_SEEDS - 1`` per category; test seeds start above them,
#: validation seeds (for tuning the planner's settings, never for training) above those.
TRAIN_SEEDS = 1_000_000
TEST_SEED_START = 1_000_000
TEST_PER_CATEGORY = 5
VAL_SEED_START = 2_000_000
VAL_PER_CATEGORY = 5

#: The regions each category's objects carry, in vocabulary order.
EXPECTED_REGIONS: dict[str, tuple[str, ...]] = {
    "mug": ("handle", "rim", "body", "base"),
    "bottle": ("spout", "body", "base"),
    "cup": ("rim", "body", "base"),
    "bowl": ("rim", "body", "base"),
    "pitcher": ("handle", "rim", "spout", "body", "base"),
    "teapot": ("handle", "spout", "body", "base"),
    "glass": ("handle", "rim", "body", "base"),
    "jar": ("rim", "body", "base"),
    "vase": ("rim", "spout", "body", "base"),
    "container": ("handle", "rim", "body", "base"),
}

#: Densities (kg/m³) of the materials objects are made of.
DENSITY = {
    "ceramic": 2300.0,
    "glass": 2500.0,
    "plastic": 1000.0,
    "paper": 800.0,
    "polypropylene": 950.0,
}

_HANDLE, _RIM, _SPOUT, _BODY, _BASE = (
    REGION_INDEX[r] for r in ("handle", "rim", "spout", "body", "base")
)


# --------------------------------------------------------------------------- specs, splits


@dataclass(frozen=True)
class ObjectSpec:
    """Which object to build: ``build(spec)`` gives the same object every time."""

    name: str
    category: str
    seed: int


def object_name(category: str, seed: int) -> str:
    return f"{category}_{seed:06d}"


def _spec(category: str, seed: int) -> ObjectSpec:
    return ObjectSpec(object_name(category, seed), category, seed)


#: The 50 unseen objects of the simulation protocol (docs/design.md §7), fixed forever. Ordered
#: round-robin over the categories so that any prefix is balanced.
TEST_SET: tuple[ObjectSpec, ...] = tuple(
    _spec(c, TEST_SEED_START + i) for i in range(TEST_PER_CATEGORY) for c in CATEGORIES
)

#: 50 validation objects, disjoint from both: the planner's inference settings are chosen
#: on these so that the test objects stay a clean measurement. Round-robin like TEST_SET.
VAL_SET: tuple[ObjectSpec, ...] = tuple(
    _spec(c, VAL_SEED_START + i) for i in range(VAL_PER_CATEGORY) for c in CATEGORIES
)

SPLITS = ("train", "val", "test")


def split_specs(split: str, count: int | None = None,
                categories: Sequence[str] | None = None, start: int = 0) -> list[ObjectSpec]:
    """Object specs of a split.

    ``"test"``: the fixed ``TEST_SET`` (or its first ``count``, ``count <= 50``).
    ``"val"``: the fixed ``VAL_SET``, the same way.
    ``"train"``: ``count`` specs cycling through the categories, seeds ``0, 1, 2, ...``
    per category (never overlapping the test or validation seeds).

    ``categories`` keeps only those categories' specs of that list, so a folder made
    with it (denser labels for the hard categories, say) holds the very objects of the
    full split, under the same names.

    ``start`` drops the split's first ``start`` specs (before the category filter): with
    ``count`` it is the objects ``start .. count - 1``, so a larger training set can be
    made in parts, or only its new objects added, each under its full-split name.
    """
    specs = _split_specs(split, count)
    if not 0 <= start <= len(specs):
        raise ValueError(f"start must be in [0, {len(specs)}] (the split's count), got {start}")
    specs = specs[start:]
    if categories is None:
        return specs
    keep = set(categories)
    unknown = sorted(keep - set(CATEGORIES))
    if unknown or not keep:
        raise ValueError(f"unknown categories {unknown or list(categories)}; known "
                         f"categories: {', '.join(CATEGORIES)}")
    return [s for s in specs if s.category in keep]


def _split_specs(split: str, count: int | None) -> list[ObjectSpec]:
    if split in ("test", "val"):
        fixed = TEST_SET if split == "test" else VAL_SET
        if count is not None and not 0 <= count <= len(fixed):
            raise ValueError(
                f"count for the {split} split must be None or in [0, {len(fixed)}], got {count}"
            )
        return list(fixed if count is None else fixed[:count])
    if split == "train":
        limit = TRAIN_SEEDS * len(CATEGORIES)
        if count is None or not 0 <= count <= limit:
            raise ValueError(f"the train split needs a count in [0, {limit}], got {count}")
        n = len(CATEGORIES)
        return [_spec(CATEGORIES[k % n], k // n) for k in range(count)]
    raise ValueError(f"unknown split {split!r}; known splits: {', '.join(SPLITS)}")


def build(spec: ObjectSpec) -> LabelledObject:
    """The object a spec names."""
    obj = make_object(spec.category, spec.seed)
    if obj.name != spec.name:
        raise ValueError(
            f"spec name {spec.name!r} does not match {obj.name!r} for its category and seed"
        )
    return obj


def make_object(category: str, seed: int) -> LabelledObject:
    """A labelled procedural object of ``category``; the seed picks the instance."""
    if category not in _BUILDERS:
        raise ValueError(
            f"unknown category {category!r}; known categories: {', '.join(CATEGORIES)}"
        )
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    rng = _rng(category, seed)
    made = _BUILDERS[category](rng)
    mesh, labels = _finish(_fuse(made.parts))
    volume = float(mesh.volume)
    if made.shell is not None:  # a closed object standing for a hollow one
        volume = min(volume, float(mesh.area) * made.shell)
    mass = float(np.clip(made.density * volume, MIN_MASS, MAX_MASS))
    friction = float(rng.uniform(*FRICTION_RANGE))
    return LabelledObject(
        name=object_name(category, seed),
        category=category,
        seed=seed,
        mesh=mesh,
        face_regions=labels,
        mass=mass,
        friction=friction,
        extra={"material": made.material},
    )


def _rng(category: str, seed: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([zlib.crc32(category.encode()), seed]))


# --------------------------------------------------------------------------- mesh parts


@dataclass
class _Part:
    """A closed mesh piece. vertices (V, 3) m, faces (F, 3), labels (F,) region index."""

    vertices: np.ndarray
    faces: np.ndarray
    labels: np.ndarray


@dataclass
class _Made:
    parts: list[_Part]
    material: str
    density: float
    #: wall thickness (m) of a solid mesh that stands for a hollow object, else None
    shell: float | None = None


def _outward(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces flipped if needed so that the closed mesh has positive volume."""
    v = vertices[faces]
    signed = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum()
    return faces if signed > 0 else faces[:, ::-1].copy()


def _circle(sections: int = SECTIONS) -> np.ndarray:
    t = 2 * np.pi * np.arange(sections) / sections
    return np.column_stack([np.cos(t), np.sin(t)])


def _superellipse(ax: float, ay: float, n: float, sections: int = SECTIONS) -> np.ndarray:
    """``sections`` points (S, 2) evenly spaced by arc length on ``|x/ax|^n + |y/ay|^n = 1``,
    the first on ``+x``."""
    t = np.linspace(0, 2 * np.pi, 4001)
    c, s = np.cos(t), np.sin(t)
    pts = np.column_stack(
        [ax * np.sign(c) * np.abs(c) ** (2 / n), ay * np.sign(s) * np.abs(s) ** (2 / n)]
    )
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    at = np.arange(sections) * arc[-1] / sections
    return np.column_stack([np.interp(at, arc, pts[:, 0]), np.interp(at, arc, pts[:, 1])])


def _lathe(profile: np.ndarray, seg_labels: np.ndarray, shape: np.ndarray) -> _Part:
    """Revolve a profile (N, 2) of ``(r, z)`` that starts and ends on the axis.

    A profile point becomes the ring ``shape * r`` at height ``z`` (``shape`` (S, 2): the
    unit circle, or any star-shaped section); points on the axis become single poles.
    Segment ``i`` (points ``i -> i+1``) gives its faces label ``seg_labels[i]``.
    """
    r = profile[:, 0]
    on_axis = r <= 1e-12
    if not (on_axis[0] and on_axis[-1]) or on_axis[1:-1].any():
        raise ValueError("a lathe profile must start and end on the axis and nowhere else")
    s = len(shape)
    verts, ids, count = [], [], 0
    for (ri, zi), pole in zip(profile, on_axis, strict=True):
        if pole:
            verts.append([[0.0, 0.0, zi]])
            ids.append(np.full(s, count))
            count += 1
        else:
            verts.append(np.column_stack([shape * ri, np.full(s, zi)]))
            ids.append(count + np.arange(s))
            count += s
    faces, labels = [], []
    for i in range(len(profile) - 1):
        a, b = ids[i], ids[i + 1]
        a1, b1 = np.roll(a, -1), np.roll(b, -1)
        if on_axis[i]:
            tri = [np.column_stack([a, b1, b])]
        elif on_axis[i + 1]:
            tri = [np.column_stack([a, a1, b])]
        else:
            tri = [np.column_stack([a, a1, b1]), np.column_stack([a, b1, b])]
        for t in tri:
            faces.append(t)
            labels.append(np.full(len(t), seg_labels[i]))
    vertices = np.concatenate(verts)
    faces = _outward(vertices, np.concatenate(faces))
    return _Part(vertices, faces, np.concatenate(labels))


def _tube(
    path: np.ndarray,
    a: np.ndarray | float,
    b: np.ndarray | float,
    plane_normal,
    label: int,
    around: int = 16,
) -> _Part:
    """A capped tube along a planar path (M, 3) with an elliptic section: semi-axis ``a``
    in the path's plane, ``b`` along ``plane_normal`` (scalars or per point (M,))."""
    path = np.asarray(path, float)
    m = len(path)
    a = np.broadcast_to(np.asarray(a, float), (m,))
    b = np.broadcast_to(np.asarray(b, float), (m,))
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    u = np.broadcast_to(np.asarray(plane_normal, float) / np.linalg.norm(plane_normal), (m, 3))
    v = np.cross(tangent, u)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    phi = 2 * np.pi * np.arange(around) / around
    rings = (
        path[:, None, :]
        + (a[:, None] * np.cos(phi))[..., None] * v[:, None, :]
        + (b[:, None] * np.sin(phi))[..., None] * u[:, None, :]
    )
    vertices = np.concatenate([rings.reshape(-1, 3), path[[0, -1]]])
    idx = np.arange(m * around).reshape(m, around)
    i0, i1 = idx[:-1], idx[1:]
    j0, j1 = i0, np.roll(i0, -1, axis=1)
    k0, k1 = i1, np.roll(i1, -1, axis=1)
    sides = np.concatenate(
        [np.stack([j0, j1, k1], -1).reshape(-1, 3), np.stack([j0, k1, k0], -1).reshape(-1, 3)]
    )
    c0, c1 = m * around, m * around + 1
    first, last = idx[0], idx[-1]
    cap0 = np.column_stack([np.full(around, c0), np.roll(first, -1), first])
    cap1 = np.column_stack([np.full(around, c1), last, np.roll(last, -1)])
    faces = _outward(vertices, np.concatenate([sides, cap0, cap1]))
    return _Part(vertices, faces, np.full(len(faces), label))


def _fuse(parts: list[_Part]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Union of closed parts with manifold3d; returns vertices, faces, face labels. Every
    input face carries a unique face id, which manifold keeps on the faces it outputs."""
    if len(parts) == 1:
        p = parts[0]
        return p.vertices, p.faces, p.labels
    from manifold3d import Manifold, Mesh64, OpType

    solids, offset = [], 0
    for p in parts:
        mesh = Mesh64(
            vert_properties=np.ascontiguousarray(p.vertices, dtype=np.float64),
            tri_verts=np.ascontiguousarray(p.faces, dtype=np.uint64),
            face_id=np.arange(offset, offset + len(p.faces), dtype=np.uint32),
        )
        solid = Manifold(mesh)
        if solid.status().name != "NoError":
            raise RuntimeError(f"a part is not a valid manifold: {solid.status()}")
        solids.append(solid)
        offset += len(p.faces)
    out = Manifold.batch_boolean(solids, OpType.Add).to_mesh64()
    labels = np.concatenate([p.labels for p in parts])[np.asarray(out.face_id, dtype=np.int64)]
    return (
        np.asarray(out.vert_properties[:, :3], dtype=np.float64),
        np.asarray(out.tri_verts, dtype=np.int64),
        labels,
    )


def _finish(fused: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[trimesh.Trimesh, np.ndarray]:
    """Rest the mesh on z = 0, snap it to a 1 µm grid and check it.

    The object folder stores 7 decimals and merges vertices at 6 on load; on the grid,
    saving and loading give back exactly this mesh.
    """
    vertices, faces, labels = fused
    vertices = vertices.copy()
    vertices[:, 2] -= vertices[:, 2].min()
    vertices = np.round(vertices, 6) + 0.0  # + 0.0 turns -0.0 into 0.0
    uniq, inverse = np.unique(vertices, axis=0, return_inverse=True)
    faces = inverse.reshape(-1)[faces]
    keep = (
        (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    )
    faces, labels = faces[keep], labels[keep]
    mesh = trimesh.Trimesh(uniq, faces, process=False)
    mesh.remove_unreferenced_vertices()
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise RuntimeError("generated mesh is not a closed, consistently wound solid")
    return mesh, np.asarray(labels, dtype=np.int64)


# --------------------------------------------------------------------------- profiles


def _resample(curve: np.ndarray, spacing: float, min_segments: int = 1) -> np.ndarray:
    """A polyline (N, 2) resampled to even arc-length steps of at most ``spacing``."""
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=1))])
    n = max(min_segments, int(np.ceil(arc[-1] / spacing)))
    at = np.linspace(0, arc[-1], n + 1)
    return np.column_stack([np.interp(at, arc, curve[:, 0]), np.interp(at, arc, curve[:, 1])])


def _chain(pieces: list[np.ndarray], spacing: float) -> np.ndarray:
    """Pieces (dense polylines meeting end to start) resampled one by one, so the corners
    between pieces stay sharp."""
    out = [pieces[0][:1]]
    for p in pieces:
        out.append(_resample(p, spacing)[1:])
    return np.concatenate(out)


def _offset(curve: np.ndarray, distance: float) -> np.ndarray:
    """A dense polyline (N, 2) in ``(r, z)``, going up the wall, moved ``distance`` to its
    left (towards the inside of the vessel)."""
    t = np.gradient(curve, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return curve + distance * np.column_stack([-t[:, 1], t[:, 0]])


def _clip_above(curve: np.ndarray, z: float) -> np.ndarray:
    """The part of a polyline above its last upward crossing of height ``z``."""
    below = np.nonzero(curve[:, 1] < z)[0]
    if len(below) == 0:
        return curve
    k = below[-1]
    if k == len(curve) - 1:
        raise ValueError("curve never rises above the clip height")
    p, q = curve[k], curve[k + 1]
    s = (z - p[1]) / (q[1] - p[1])
    return np.concatenate([[p + s * (q - p)], curve[k + 1 :]])


def _line(p, q, n: int = 2) -> np.ndarray:
    return np.linspace(np.asarray(p, float), np.asarray(q, float), n)


def _arc(centre, radius: float, a0: float, a1: float, n: int = 8) -> np.ndarray:
    t = np.linspace(a0, a1, n)
    return np.column_stack([centre[0] + radius * np.cos(t), centre[1] + radius * np.sin(t)])


def _wall(radius_at, height: float, fillet: float, n: int = 300) -> list[np.ndarray]:
    """Outer wall pieces ``[fillet arc, wall]`` from the bottom disc's edge up to
    ``(radius_at(height), height)``."""
    z = np.linspace(fillet, height, n)
    wall = np.column_stack([radius_at(z), z])
    centre = (wall[0, 0] - fillet, fillet)
    return [_arc(centre, fillet, -np.pi / 2, 0, 6), wall]


def _split_levels(
    curve: np.ndarray, levels: list[tuple[float, int]]
) -> tuple[np.ndarray, np.ndarray]:
    """Insert points where the polyline crosses each level height and label every segment
    with the region of the highest level at or below its midpoint. ``levels``: ascending
    ``(z_from, region)``; the first applies from the bottom."""
    heights = [z for z, _ in levels[1:]]
    pts = [curve[0]]
    for p, q in zip(curve[:-1], curve[1:], strict=True):
        cuts = []
        for h in heights:
            if (p[1] - h) * (q[1] - h) < 0:
                cuts.append((h - p[1]) / (q[1] - p[1]))
        for s in sorted(cuts):
            pts.append(p + s * (q - p))
        pts.append(q)
    pts = np.asarray(pts)
    mid = 0.5 * (pts[:-1, 1] + pts[1:, 1])
    labels = np.full(len(mid), levels[0][1])
    for h, region in levels[1:]:
        labels[mid >= h] = region
    return pts, labels


def _disc(radius: float, z: float, spacing: float) -> np.ndarray:
    """Points from the axis out to ``radius`` at height ``z``."""
    n = max(2, int(np.ceil(radius / spacing)))
    return np.column_stack([np.linspace(0.0, radius, n + 1), np.full(n + 1, z)])


def _check_profile(profile: np.ndarray) -> None:
    from shapely.geometry import Polygon

    if not Polygon(profile).is_valid:
        raise RuntimeError("generated profile intersects itself (wall too thick for its curvature)")


def _open_profile(
    outer: np.ndarray, inner: np.ndarray, outer_levels, inner_levels, spacing: float = SPACING
) -> tuple[np.ndarray, np.ndarray]:
    """The profile of an open vessel: bottom disc, outer wall (from its bottom edge up),
    a round lip, the inner wall (given bottom-up, from the floor), the inner floor.
    ``outer`` is already resampled; ``inner`` is dense and resampled here."""
    inner = _resample(inner, spacing)
    top_out, top_in = outer[-1], inner[-1]
    centre = 0.5 * (top_out + top_in)
    half = 0.5 * np.linalg.norm(top_out - top_in)
    u = (top_out - centre) / half
    up = outer[-1] - outer[-2]
    up = up - np.dot(up, u) * u
    up /= np.linalg.norm(up)
    ang = np.linspace(0, np.pi, 9)
    lip = centre + half * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * up)
    o_pts, o_lab = _split_levels(outer, outer_levels)
    i_pts, i_lab = _split_levels(inner, inner_levels)
    disc = _disc(outer[0, 0], 0.0, 3 * spacing)
    floor = _disc(inner[0, 0], inner[0, 1], 3 * spacing)[::-1]
    profile = np.concatenate([disc, o_pts[1:], lip[1:], i_pts[::-1][1:], floor[1:]])
    labels = np.concatenate(
        [
            np.full(len(disc) - 1, _BASE),
            o_lab,
            np.full(len(lip) - 1, _RIM),
            i_lab[::-1],
            np.full(len(floor) - 1, _BODY),
        ]
    )
    _check_profile(profile)
    return profile, labels


def _solid_profile(outer: np.ndarray, levels) -> tuple[np.ndarray, np.ndarray]:
    """The profile of a closed solid: bottom disc and the outer surface (already resampled),
    which ends on the axis."""
    o_pts, o_lab = _split_levels(outer, levels)
    disc = _disc(outer[0, 0], 0.0, 3 * SPACING)
    profile = np.concatenate([disc, o_pts[1:]])
    labels = np.concatenate([np.full(len(disc) - 1, _BASE), o_lab])
    _check_profile(profile)
    return profile, labels


def _vessel_levels(top: float, neck: float | None = None) -> tuple[list, list]:
    """Outer and inner region levels of an open vessel whose wall ends at height ``top``;
    with ``neck``, the wall from that height to the rim band is a spout (neck)."""
    outer = [(-np.inf, _BASE), (BASE_BAND, _BODY)]
    inner = [(-np.inf, _BODY)]
    if neck is not None:
        outer.append((neck, _SPOUT))
        inner.append((neck, _SPOUT))
    outer.append((top - RIM_BAND, _RIM))
    inner.append((top - RIM_BAND, _RIM))
    return outer, inner


def _inner_wall(outer_dense: np.ndarray, wall: float, floor: float) -> np.ndarray:
    return _clip_above(_offset(outer_dense, wall), floor)


def _d_path(
    radius_at,
    z_low: float,
    z_high: float,
    reach: float,
    inset: float,
    roundness: float,
    n: int = 40,
) -> np.ndarray:
    """A D-shaped handle centreline (n, 3) in the ``y = 0`` plane on the ``+x`` side: it
    leaves the wall radially at ``z_low`` (starting ``inset`` inside the outer surface),
    stands ``reach`` off the wall at mid-height and comes back at ``z_high``."""
    s = np.linspace(0, 1, n)
    t = 0.5 * (1 - np.cos(np.pi * s))  # dense near the ends, where the curve turns
    z = 0.5 * (z_low + z_high) - 0.5 * (z_high - z_low) * np.cos(np.pi * t)
    x = radius_at(z) - inset + (reach + inset) * np.sin(np.pi * t) ** roundness
    return np.column_stack([x, np.zeros(n), z])


# --------------------------------------------------------------------------- categories


def _mug(rng: np.random.Generator) -> _Made:
    height = rng.uniform(0.08, 0.115)
    r_bottom = rng.uniform(0.035, 0.05)
    r_top = r_bottom * rng.uniform(0.95, 1.08)
    bulge = rng.uniform(0.0, 0.004)
    wall = rng.uniform(0.003, 0.005)
    fillet = 0.003
    floor = max(rng.uniform(0.006, 0.009), fillet + abs(fillet - wall) + 0.001)

    def radius(z):
        return r_bottom + (r_top - r_bottom) * z / height + bulge * np.sin(np.pi * z / height)

    pieces = _wall(radius, height, fillet)
    outer = _chain(pieces, SPACING)
    inner = _inner_wall(np.concatenate(pieces), wall, floor)
    profile, labels = _open_profile(outer, inner, *_vessel_levels(height))
    body = _lathe(profile, labels, _circle())

    a = rng.uniform(0.004, 0.006)  # handle half-thickness (in its plane)
    b = rng.uniform(0.005, 0.008)  # handle half-width
    reach = rng.uniform(0.022, 0.032)
    z_high = height - RIM_BAND - a - 0.003
    z_low = max(z_high - rng.uniform(0.55, 0.75) * height, BASE_BAND + a + 0.006)
    path = _d_path(radius, z_low, z_high, reach, 0.55 * wall, rng.uniform(0.5, 0.8))
    handle = _tube(path, a, b, (0, 1, 0), _HANDLE)
    return _Made([body, handle], "ceramic", DENSITY["ceramic"])


def _cup(rng: np.random.Generator) -> _Made:
    height = rng.uniform(0.08, 0.12)
    r_top = rng.uniform(0.0325, 0.045)
    r_bottom = r_top * rng.uniform(0.65, 0.8)
    wall = rng.uniform(0.0015, 0.0025)
    fillet = 0.003
    floor = max(rng.uniform(0.002, 0.004), fillet + abs(fillet - wall) + 0.001)
    material = "paper" if rng.uniform() < 0.5 else "plastic"

    def radius(z):
        return r_bottom + (r_top - r_bottom) * z / height

    pieces = _wall(radius, height, fillet)
    outer = _chain(pieces, SPACING)
    inner = _inner_wall(np.concatenate(pieces), wall, floor)
    profile, labels = _open_profile(outer, inner, *_vessel_levels(height))
    return _Made([_lathe(profile, labels, _circle())], material, DENSITY[material])


def _bowl(rng: np.random.Generator) -> _Made:
    r_top = rng.uniform(0.06, 0.10)
    height = r_top * 2 * rng.uniform(0.33, 0.48)
    r_bottom = r_top * rng.uniform(0.3, 0.45)
    wall = rng.uniform(0.004, 0.006)
    t_max = rng.uniform(0.75, 1.0) * np.pi / 2  # < pi/2: the wall flares at the top
    material = "ceramic" if rng.uniform() < 0.7 else "plastic"
    t = np.linspace(0, t_max, 300)
    r = r_bottom + (r_top - r_bottom) * np.sin(t) / np.sin(t_max)
    z = height * (1 - np.cos(t)) / (1 - np.cos(t_max))
    dense = np.column_stack([r, z])
    outer = _chain([dense], SPACING)
    inner = _inner_wall(dense, wall, 1.5 * wall)
    profile, labels = _open_profile(outer, inner, *_vessel_levels(height))
    return _Made([_lathe(profile, labels, _circle())], material, DENSITY[material])


def _pitcher(rng: np.random.Generator) -> _Made:
    height = rng.uniform(0.16, 0.25)
    r_bottom = rng.uniform(0.05, 0.07)
    r_top = r_bottom * rng.uniform(0.85, 1.0)
    bulge = rng.uniform(0.0, 0.01)
    wall = rng.uniform(0.003, 0.005)
    fillet = 0.004
    floor = max(rng.uniform(0.006, 0.01), fillet + abs(fillet - wall) + 0.001)
    material = ("plastic", "glass", "ceramic")[rng.integers(3)]

    def radius(z):
        return r_bottom + (r_top - r_bottom) * z / height + bulge * np.sin(np.pi * z / height)

    pieces = _wall(radius, height, fillet)
    outer = _chain(pieces, 1.5 * SPACING)
    inner = _inner_wall(np.concatenate(pieces), wall, floor)
    profile, labels = _open_profile(outer, inner, *_vessel_levels(height), spacing=1.5 * SPACING)
    body = _lathe(profile, labels, _circle(72))

    # The spout: bend the top of the wall outwards (and a little up) around -x.
    spout_height = rng.uniform(0.03, 0.045)
    spout_reach = rng.uniform(0.012, 0.025)
    half_width = np.deg2rad(rng.uniform(28, 40))
    v = body.vertices
    z0 = height - spout_height
    dphi = np.abs(np.angle(np.exp(1j * (np.arctan2(v[:, 1], v[:, 0]) - np.pi))))
    window = np.where(dphi < half_width, np.cos(0.5 * np.pi * dphi / half_width) ** 2, 0.0)
    rise = np.clip((v[:, 2] - z0) / spout_height, 0, None) ** 2
    push = spout_reach * window * rise
    rxy = np.linalg.norm(v[:, :2], axis=1)
    scale = np.where(rxy > 0, (rxy + push) / np.maximum(rxy, 1e-12), 1.0)
    centroid = v[body.faces].mean(axis=1)
    cphi = np.abs(np.angle(np.exp(1j * (np.arctan2(centroid[:, 1], centroid[:, 0]) - np.pi))))
    in_spout = (cphi < 0.8 * half_width) & (centroid[:, 2] > height - 0.6 * spout_height)
    body.labels = np.where(in_spout & np.isin(body.labels, [_RIM, _BODY]), _SPOUT, body.labels)
    body.vertices = np.column_stack([v[:, 0] * scale, v[:, 1] * scale, v[:, 2] + 0.3 * push])

    a = rng.uniform(0.005, 0.007)
    b = rng.uniform(0.007, 0.011)
    reach = rng.uniform(0.03, 0.045)
    z_high = height - RIM_BAND - a - 0.004
    z_low = max(z_high - rng.uniform(0.45, 0.65) * height, BASE_BAND + a + 0.01)
    path = _d_path(radius, z_low, z_high, reach, 0.55 * wall, rng.uniform(0.5, 0.8))
    handle = _tube(path, a, b, (0, 1, 0), _HANDLE)
    return _Made([body, handle], material, DENSITY[material])


def _teapot(rng: np.random.Generator) -> _Made:
    from scipy.interpolate import PchipInterpolator

    r_max = rng.uniform(0.06, 0.09)
    r_bottom = r_max * rng.uniform(0.6, 0.8)
    height = rng.uniform(0.09, 0.14)  # body, without the lid
    z_max = height * rng.uniform(0.38, 0.5)
    r_lid = r_max * rng.uniform(0.45, 0.6)
    radius = PchipInterpolator([0.0, z_max, height], [r_bottom, r_max, r_lid])
    fillet = 0.005
    pieces = _wall(radius, height, fillet)
    # The lid: a seam step, a dome and a knob on a short stem.
    dome = rng.uniform(0.01, 0.02)
    knob = rng.uniform(0.008, 0.012)
    stem_r = knob * rng.uniform(0.5, 0.7)
    r0 = r_lid - 0.0025
    s = np.linspace(0, 1, 60)
    dome_curve = np.column_stack([r0 + (stem_r - r0) * s, height + dome * np.sin(0.5 * np.pi * s)])
    z_stem = height + dome
    phi0 = np.arccos(stem_r / knob)
    z_knob = z_stem + 0.006 + knob * np.sin(phi0)
    pieces += [
        _line((r_lid, height), (r0, height)),
        dome_curve,
        _line((stem_r, z_stem), (stem_r, z_knob - knob * np.sin(phi0))),
        _arc((0.0, z_knob), knob, -phi0, np.pi / 2, 24),
    ]
    outer = _chain(pieces, SPACING)
    outer[-1, 0] = 0.0
    profile, labels = _solid_profile(outer, [(-np.inf, _BASE), (BASE_BAND, _BODY)])
    body = _lathe(profile, labels, _circle())

    # Spout: leaves the body near its widest point, out and up towards -x.
    z0 = z_max * rng.uniform(0.8, 1.1)
    length = rng.uniform(0.045, 0.07)
    z_tip = max(height * rng.uniform(0.9, 1.1), z0 + 0.035)
    angle = np.deg2rad(rng.uniform(25, 45))
    start = np.array([-float(radius(z0)), z0])
    direction = np.array([-np.cos(angle), np.sin(angle)])
    tip = np.array([start[0] - length, z_tip])
    ctrl = start + 0.5 * length * direction
    s = np.linspace(0, 1, 32)[:, None]
    bez = (1 - s) ** 2 * start + 2 * s * (1 - s) * ctrl + s**2 * tip
    xz = np.concatenate([[start - 0.02 * direction], bez])
    spout_path = np.column_stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]])
    a0, a1 = rng.uniform(0.011, 0.016), rng.uniform(0.005, 0.008)
    taper = np.linspace(0, 1, len(xz)) ** 0.8
    rad = a0 + (a1 - a0) * taper
    spout = _tube(spout_path, rad, rad, (0, 1, 0), _SPOUT)

    a = rng.uniform(0.005, 0.007)
    b = rng.uniform(0.007, 0.011)
    reach = rng.uniform(0.03, 0.045)
    z_high = height * rng.uniform(0.78, 0.88)
    z_low = height * rng.uniform(0.22, 0.32)
    path = _d_path(radius, z_low, z_high, reach, 0.008, rng.uniform(0.5, 0.8))
    handle = _tube(path, a, b, (0, 1, 0), _HANDLE)
    # Solid stand-in for a hollow teapot: mass from a 4 mm ceramic shell.
    return _Made([body, spout, handle], "ceramic", DENSITY["ceramic"], shell=0.004)


def _bottle(rng: np.random.Generator) -> _Made:
    height = rng.uniform(0.18, 0.30)
    r_body = rng.uniform(0.0275, 0.0425)
    r_neck = rng.uniform(0.01, 0.0175)
    neck = rng.uniform(0.02, 0.05)
    shoulder = rng.uniform(0.03, 0.06)
    cap = rng.uniform(0.012, 0.02)
    r_cap = r_neck + rng.uniform(0.001, 0.002)
    fill = rng.uniform(0.3, 1.0)
    z_shoulder = height - cap - neck - shoulder
    z_neck = z_shoulder + shoulder
    z_cap = z_neck + neck
    fillet, edge = 0.005, 0.0015
    s = np.linspace(0, 1, 80)
    pieces = _wall(lambda z: np.full_like(z, r_body), z_shoulder, fillet) + [
        np.column_stack(
            [r_neck + (r_body - r_neck) * 0.5 * (1 + np.cos(np.pi * s)), z_shoulder + shoulder * s]
        ),
        _line((r_neck, z_neck), (r_neck, z_cap)),
        _line((r_neck, z_cap), (r_cap, z_cap)),
        _line((r_cap, z_cap), (r_cap, height - edge)),
        _arc((r_cap - edge, height - edge), edge, 0, np.pi / 2, 4),
        _line((r_cap - edge, height), (0.0, height), 4),
    ]
    outer = _chain(pieces, 1.25 * SPACING)
    outer[-1, 0] = 0.0
    profile, labels = _solid_profile(
        outer, [(-np.inf, _BASE), (BASE_BAND, _BODY), (z_neck, _SPOUT)]
    )
    # A closed bottle with (some) liquid inside: the mass is that of the water.
    return _Made(
        [_lathe(profile, labels, _circle())],
        "plastic, part-filled with water",
        DENSITY["plastic"] * fill,
    )


def _glass(rng: np.random.Generator) -> _Made:
    r_foot = rng.uniform(0.03, 0.0425)
    t_foot = rng.uniform(0.003, 0.005)
    rise = rng.uniform(0.003, 0.008)
    r_stem = rng.uniform(0.0035, 0.006)
    stem = rng.uniform(0.04, 0.09)
    r_max = rng.uniform(0.0325, 0.045)
    r_rim = r_max * rng.uniform(0.8, 1.0)
    bowl = rng.uniform(0.07, 0.11)
    u_max = rng.uniform(0.35, 0.6)
    wall = rng.uniform(0.0015, 0.0025)
    z_stem0 = t_foot + rise
    z_bowl = z_stem0 + stem
    psi = np.linspace(0, np.pi / 2, 120)
    lower = np.column_stack(
        [r_stem + (r_max - r_stem) * np.sin(psi), z_bowl + bowl * u_max * (1 - np.cos(psi))]
    )
    u = np.linspace(u_max, 1, 120)[1:]
    upper = np.column_stack(
        [r_max - (r_max - r_rim) * ((u - u_max) / (1 - u_max)) ** 2, z_bowl + bowl * u]
    )
    cup = np.concatenate([lower, upper])
    top = z_bowl + bowl
    outer = _chain(
        [
            _line((r_foot, 0.0), (r_foot, t_foot)),
            _line((r_foot, t_foot), (r_stem, z_stem0), 20),
            _line((r_stem, z_stem0), (r_stem, z_bowl)),
            cup,
        ],
        SPACING,
    )
    inner = _inner_wall(cup, wall, z_bowl + wall + 0.004)
    outer_levels = [(-np.inf, _BASE), (z_stem0, _HANDLE), (z_bowl, _BODY), (top - RIM_BAND, _RIM)]
    inner_levels = [(-np.inf, _BODY), (top - RIM_BAND, _RIM)]
    profile, labels = _open_profile(outer, inner, outer_levels, inner_levels)
    return _Made([_lathe(profile, labels, _circle())], "glass", DENSITY["glass"])


def _jar(rng: np.random.Generator) -> _Made:
    height = rng.uniform(0.08, 0.16)
    r_body = rng.uniform(0.035, 0.055)
    r_mouth = r_body * rng.uniform(0.75, 0.92)
    neck = rng.uniform(0.012, 0.02)
    shoulder = rng.uniform(0.022, 0.035)
    wall = rng.uniform(0.003, 0.004)
    fillet = 0.004
    floor = max(rng.uniform(0.005, 0.008), fillet + abs(fillet - wall) + 0.001)
    material = "glass" if rng.uniform() < 0.7 else "plastic"
    z_shoulder = height - neck - shoulder

    def radius(z):
        s = np.clip((z - z_shoulder) / shoulder, 0, 1)
        return r_mouth + (r_body - r_mouth) * 0.5 * (1 + np.cos(np.pi * s))

    pieces = _wall(radius, height, fillet, n=400)
    outer = _chain(pieces, SPACING)
    inner = _inner_wall(np.concatenate(pieces), wall, floor)
    profile, labels = _open_profile(outer, inner, *_vessel_levels(height))
    return _Made([_lathe(profile, labels, _circle())], material, DENSITY[material])


def _vase(rng: np.random.Generator) -> _Made:
    from scipy.interpolate import PchipInterpolator

    height = rng.uniform(0.18, 0.30)
    r_base = rng.uniform(0.03, 0.05)
    r_max = max(rng.uniform(0.045, 0.07), r_base + 0.005)
    r_neck = rng.uniform(0.015, 0.025)
    r_lip = r_neck * rng.uniform(1.1, 1.6)
    wall = rng.uniform(0.003, 0.0045)
    fillet = 0.004
    floor = max(rng.uniform(0.006, 0.01), fillet + abs(fillet - wall) + 0.001)
    z_neck = height * rng.uniform(0.68, 0.78)
    z_neck_top = min(z_neck + height * rng.uniform(0.08, 0.14), height - 0.02)
    # Keep the shoulder's bulge gentler than the wall is thick (curvature radius >= 2 walls).
    z_max = min(
        height * rng.uniform(0.3, 0.45), z_neck - np.sqrt(12 * (r_max - r_neck) * wall) * 1.1
    )
    material = "ceramic" if rng.uniform() < 0.6 else "glass"
    radius = PchipInterpolator(
        [0.0, z_max, z_neck, z_neck_top, height], [r_base, r_max, r_neck, r_neck, r_lip]
    )
    pieces = _wall(radius, height, fillet, n=500)
    outer = _chain(pieces, 1.5 * SPACING)
    inner = _inner_wall(np.concatenate(pieces), wall, floor)
    profile, labels = _open_profile(
        outer, inner, *_vessel_levels(height, neck=z_neck), spacing=1.5 * SPACING
    )
    return _Made([_lathe(profile, labels, _circle())], material, DENSITY[material])


def _container(rng: np.random.Generator) -> _Made:
    half_x = rng.uniform(0.06, 0.10)
    half_y = half_x * rng.uniform(0.6, 1.0)
    exponent = 2.0 if rng.uniform() < 0.35 else rng.uniform(3.0, 5.0)
    height = rng.uniform(0.06, 0.12)
    taper = rng.uniform(0.0, 0.1)
    wall = rng.uniform(0.0025, 0.004)
    fillet = 0.004
    floor = max(rng.uniform(0.004, 0.006), fillet + abs(fillet - wall) + 0.001)
    # The profile runs in a nominal radius; the section maps it onto the superellipse.
    r0 = np.sqrt(half_x * half_y)
    shape = _superellipse(half_x / r0, half_y / r0, exponent)

    def radius(z):
        return r0 * (1 + taper * z / height)

    pieces = _wall(radius, height, fillet)
    outer = _chain(pieces, SPACING)
    inner = _inner_wall(np.concatenate(pieces), wall, floor)
    profile, labels = _open_profile(outer, inner, *_vessel_levels(height))
    body = _lathe(profile, labels, shape)

    # Two side grips: horizontal D loops on the +-x walls just below the rim band.
    a = rng.uniform(0.004, 0.006)
    b = rng.uniform(0.005, 0.007)
    reach = rng.uniform(0.018, 0.028)
    z_grip = height - RIM_BAND - b - 0.004
    big_x = half_x / r0 * radius(z_grip)
    big_y = half_y / r0 * radius(z_grip)
    half_span = min(0.025, 0.4 * big_y)
    inset = 0.55 * wall * half_x / r0  # the wall is this thick along x
    s = np.linspace(0, 1, 40)
    t = 0.5 * (1 - np.cos(np.pi * s))
    y = -half_span * np.cos(np.pi * t)
    wall_x = big_x * (1 - np.abs(y / big_y) ** exponent) ** (1 / exponent)
    x = wall_x - inset + (reach + inset) * np.sin(np.pi * t) ** rng.uniform(0.5, 0.8)
    path = np.column_stack([x, y, np.full_like(x, z_grip)])
    grips = [_tube(path * [sx, 1, 1], a, b, (0, 0, 1), _HANDLE) for sx in (1, -1)]
    return _Made([body, *grips], "polypropylene", DENSITY["polypropylene"])


_BUILDERS = {
    "mug": _mug,
    "bottle": _bottle,
    "cup": _cup,
    "bowl": _bowl,
    "pitcher": _pitcher,
    "teapot": _teapot,
    "glass": _glass,
    "jar": _jar,
    "vase": _vase,
    "container": _container,
}
assert set(_BUILDERS) == set(CATEGORIES) == set(EXPECTED_REGIONS)
