"""Partial views: single-view depth renders of a labelled object on a table, back-projected
to clouds with per-point region labels and sensor noise (docs/design.md §6).

Camera convention (OpenCV): ``camera_T`` is camera-to-world, the camera looks along its
``+z``, ``+x`` points right in the image and ``+y`` down. Pixel ``(u, v)`` (column, row)
has its centre at integer coordinates, so a camera-frame point ``(x, y, z)`` lands on
pixel ``(round(fx·x/z + cx), round(fy·y/z + cy))``.

The world frame is the object frame: the object rests on the table plane ``z = 0``.

Rendering casts one ray through every pixel centre and keeps the first hit. The rays are
intersected exactly (Möller–Trumbore), but instead of trimesh's ray module, whose
per-ray R-tree queries cost seconds for a 20k-face mesh on this CPU, every triangle is
paired with the pixel centres inside its projected bounding box (a screen-space
acceleration structure, i.e. a z-buffer rasteriser) and the nearest hit per pixel wins.
The result is the same set of first hits; the tests cross-check it against
``mesh.ray.intersects_first``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .mesh import LabelledObject

VIEWS_FILE = "views.npz"
_FORMAT_VERSION = 1
#: Rays meeting the object less than this far above the table plane (m) count as seeing
#: the table: the contact line is where a depth sensor cannot separate the two anyway,
#: and it also drops the downward-facing base faces that a grazing ray can touch.
TABLE_EPS = 1e-4
#: Near clipping distance along the camera's z axis (m).
NEAR = 1e-3
#: Upper bound on (triangle, pixel) candidate pairs tested at once (memory guard).
_CHUNK_PAIRS = 1 << 20


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels; ``width`` x ``height`` image."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be > 0, got fx={self.fx}, fy={self.fy}")
        if not (int(self.width) >= 1 and int(self.height) >= 1):
            raise ValueError(f"image size must be >= 1x1, got {self.width}x{self.height}")

    def as_array(self) -> np.ndarray:
        """``(6,) float64`` ``[fx, fy, cx, cy, width, height]``."""
        return np.array([self.fx, self.fy, self.cx, self.cy, self.width, self.height], float)

    @classmethod
    def from_array(cls, a) -> "Intrinsics":
        a = [float(x) for x in np.asarray(a, dtype=float).ravel()]
        return cls(a[0], a[1], a[2], a[3], int(round(a[4])), int(round(a[5])))

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Camera-frame points ``(P, 3)`` to continuous pixel coordinates ``(P, 2)`` (u, v)."""
        p = np.asarray(points_cam, dtype=np.float64)
        return np.stack([self.fx * p[:, 0] / p[:, 2] + self.cx,
                         self.fy * p[:, 1] / p[:, 2] + self.cy], axis=1)


#: 320x240 with a ~59° horizontal field of view (a 640x480 depth camera at half
#: resolution). A mug-sized object 0.4-0.8 m away covers ~1-4k pixels.
DEFAULT_INTRINSICS = Intrinsics(fx=280.0, fy=280.0, cx=159.5, cy=119.5, width=320, height=240)


@dataclass
class View:
    """One partial view of an object.

    Attributes
    ----------
    points : (P, 3) float32, world (= object) frame, metres, with sensor noise
    regions : (P,) int8, region index (``REGIONS``) of the face each pixel ray hit
    normals : (P, 3) float32, world frame, outward unit normal of that face
    pixels : (P, 2) int32, (u, v) pixel of each point
    camera_T : (4, 4) float64, camera-to-world, OpenCV axes
    intrinsics : the camera's ``Intrinsics``
    """

    points: np.ndarray
    regions: np.ndarray
    normals: np.ndarray
    pixels: np.ndarray
    camera_T: np.ndarray
    intrinsics: Intrinsics

    def __len__(self) -> int:
        return len(self.points)

    def points_camera(self) -> np.ndarray:
        """``(P, 3) float64`` the points in the camera frame."""
        r, t = self.camera_T[:3, :3], self.camera_T[:3, 3]
        return (np.asarray(self.points, np.float64) - t) @ r


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world ``(4, 4)`` (OpenCV axes) of a camera at ``eye`` looking at
    ``target``, with image "up" (``-y``) as close to ``up`` as possible."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    if np.linalg.norm(z) < 1e-12:
        raise ValueError("eye and target coincide")
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking straight along `up`: any right vector will do
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, z, eye
    return t


def random_camera(
    rng: np.random.Generator,
    target=(0.0, 0.0, 0.05),
    distance: tuple[float, float] = (0.4, 0.8),
    elevation_deg: tuple[float, float] = (15.0, 75.0),
    azimuth_deg: tuple[float, float] = (0.0, 360.0),
) -> np.ndarray:
    """A camera-to-world ``(4, 4)`` on the upper hemisphere around ``target``, looking at
    it: distance, elevation (above the horizontal) and azimuth drawn uniformly."""
    d = rng.uniform(*distance)
    el = np.deg2rad(rng.uniform(*elevation_deg))
    az = np.deg2rad(rng.uniform(*azimuth_deg))
    target = np.asarray(target, dtype=np.float64)
    eye = target + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return look_at(eye, target)


def object_target(obj: LabelledObject) -> np.ndarray:
    """The point cameras look at: the bounding-box centre in x, y at half the height."""
    lo, hi = obj.mesh.bounds
    return np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] / 2])


def _first_hits(tri_cam: np.ndarray, intr: Intrinsics):
    """First hit of every pixel ray against camera-frame triangles ``(F, 3, 3)``.

    Returns ``(pixel (H,) int64 flat index v*W+u, depth (H,) float64 camera z, face (H,))``
    for the pixels whose ray hits something.
    """
    w, h = int(intr.width), int(intr.height)
    z = tri_cam[:, :, 2]
    front = z > NEAR
    keep = front.any(axis=1)
    faces = np.nonzero(keep)[0]
    tri = tri_cam[faces]
    zf = np.where(front[faces], tri[:, :, 2], 1.0)
    u = intr.fx * tri[:, :, 0] / zf + intr.cx
    v = intr.fy * tri[:, :, 1] / zf + intr.cy
    eps = 1e-7
    u0 = np.ceil(u.min(axis=1) - eps)
    u1 = np.floor(u.max(axis=1) + eps)
    v0 = np.ceil(v.min(axis=1) - eps)
    v1 = np.floor(v.max(axis=1) + eps)
    # A triangle crossing the near plane projects unboundedly: test it against every pixel.
    straddle = ~front[faces].all(axis=1)
    u0[straddle], v0[straddle], u1[straddle], v1[straddle] = 0, 0, w - 1, h - 1
    u0, v0 = np.maximum(u0, 0).astype(np.int64), np.maximum(v0, 0).astype(np.int64)
    u1, v1 = np.minimum(u1, w - 1).astype(np.int64), np.minimum(v1, h - 1).astype(np.int64)
    bw, bh = u1 - u0 + 1, v1 - v0 + 1
    ok = (bw > 0) & (bh > 0)
    faces, tri, u0, v0, bw, bh = faces[ok], tri[ok], u0[ok], v0[ok], bw[ok], bh[ok]
    counts = bw * bh

    v_0 = tri[:, 0]
    e1 = tri[:, 1] - v_0
    e2 = tri[:, 2] - v_0
    best_depth = np.full(w * h, np.inf)
    best_face = np.full(w * h, -1, dtype=np.int64)
    # Chunks of whole triangles whose candidate pairs stay under the memory bound.
    ends = np.cumsum(counts)
    start = 0
    while start < len(counts):
        base = ends[start - 1] if start else 0
        stop = max(int(np.searchsorted(ends, base + _CHUNK_PAIRS, side="right")), start + 1)
        sl = slice(start, stop)
        c = counts[sl]
        ti = np.repeat(np.arange(start, stop), c)
        k = np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c)
        pu = u0[ti] + k % bw[ti]
        pv = v0[ti] + k // bw[ti]
        d = np.stack([(pu - intr.cx) / intr.fx, (pv - intr.cy) / intr.fy,
                      np.ones(len(pu))], axis=1)
        # Möller–Trumbore with the ray origin at the camera centre.
        a, b = e1[ti], e2[ti]
        pvec = np.cross(d, b)
        det = np.einsum("ij,ij->i", a, pvec)
        good = np.abs(det) > 1e-15
        inv = np.where(good, 1.0 / np.where(good, det, 1.0), 0.0)
        tvec = -v_0[ti]
        bu = np.einsum("ij,ij->i", tvec, pvec) * inv
        qvec = np.cross(tvec, a)
        bv = np.einsum("ij,ij->i", d, qvec) * inv
        t = np.einsum("ij,ij->i", b, qvec) * inv
        tol = 1e-9  # closes cracks between neighbouring triangles
        hit = good & (bu >= -tol) & (bv >= -tol) & (bu + bv <= 1 + tol) & (t > NEAR)
        pix = (pv * w + pu)[hit]
        t, fi = t[hit], faces[ti[hit]]
        order = np.lexsort((t, pix))
        pix, t, fi = pix[order], t[order], fi[order]
        first = np.ones(len(pix), dtype=bool)
        first[1:] = pix[1:] != pix[:-1]
        pix, t, fi = pix[first], t[first], fi[first]
        better = t < best_depth[pix]
        best_depth[pix[better]] = t[better]
        best_face[pix[better]] = fi[better]
        start = stop
    pix = np.nonzero(best_face >= 0)[0]
    return pix, best_depth[pix], best_face[pix]


def render_view(
    obj: LabelledObject,
    camera_T: np.ndarray,
    intrinsics: Intrinsics | tuple = DEFAULT_INTRINSICS,
    *,
    rng: np.random.Generator,
    depth_noise: float = 0.001,
    dropout: float = 0.0,
    table: bool = True,
) -> View:
    """Render one partial view of ``obj`` seen from ``camera_T``.

    Every pixel's ray keeps its first hit on the mesh; with ``table`` the plane ``z = 0``
    is opaque, so hits below ``TABLE_EPS`` and everything seen from below the table are
    dropped. Each surviving depth gets Gaussian noise (std ``depth_noise`` m, along the
    ray, so the point stays on its pixel) and each point is dropped with probability
    ``dropout``.
    """
    intr = intrinsics if isinstance(intrinsics, Intrinsics) else Intrinsics(*intrinsics)
    if not 0.0 <= dropout < 1.0:
        raise ValueError(f"dropout must lie in [0, 1), got {dropout}")
    if depth_noise < 0:
        raise ValueError(f"depth_noise must be >= 0, got {depth_noise}")
    cam = np.asarray(camera_T, dtype=np.float64)
    if cam.shape != (4, 4):
        raise ValueError(f"camera_T must be (4, 4), got {cam.shape}")
    r, c = cam[:3, :3], cam[:3, 3]
    verts = (np.asarray(obj.mesh.vertices, dtype=np.float64) - c) @ r
    tri = verts[np.asarray(obj.mesh.faces)]
    pix, depth, face = _first_hits(tri, intr)
    w = int(intr.width)
    pu, pv = pix % w, pix // w
    d = np.stack([(pu - intr.cx) / intr.fx, (pv - intr.cy) / intr.fy, np.ones(len(pix))], 1)
    world = (d * depth[:, None]) @ r.T + c
    keep = np.ones(len(pix), dtype=bool)
    if table:
        # A camera above the table sees the object before the plane along every ray
        # (z falls monotonically), so only hits at the plane itself are occluded; a
        # camera at or below the table sees nothing of the object.
        keep &= (world[:, 2] >= TABLE_EPS) & (c[2] > 0)
    if dropout > 0:
        keep &= rng.random(len(pix)) >= dropout
    pu, pv, d, depth, face = pu[keep], pv[keep], d[keep], depth[keep], face[keep]
    if depth_noise > 0:
        depth = depth + rng.normal(0.0, depth_noise, size=len(depth))
    points = (d * depth[:, None]) @ r.T + c
    return View(
        points=points.astype(np.float32),
        regions=obj.face_regions[face].astype(np.int8),
        normals=np.asarray(obj.mesh.face_normals)[face].astype(np.float32),
        pixels=np.stack([pu, pv], axis=1).astype(np.int32),
        camera_T=cam.copy(),
        intrinsics=intr,
    )


def render_views(
    obj: LabelledObject,
    n: int,
    seed: int,
    *,
    intrinsics: Intrinsics = DEFAULT_INTRINSICS,
    depth_noise: float = 0.001,
    dropout: float = 0.0,
    distance: tuple[float, float] = (0.4, 0.8),
    elevation_deg: tuple[float, float] = (15.0, 75.0),
) -> list[View]:
    """``n`` views from random cameras around the object (``random_camera`` aimed at
    ``object_target``); the same ``seed`` gives the same views."""
    rng = np.random.default_rng(seed)
    target = object_target(obj)
    views = []
    for _ in range(n):
        cam = random_camera(rng, target, distance=distance, elevation_deg=elevation_deg)
        views.append(render_view(obj, cam, intrinsics, rng=rng,
                                 depth_noise=depth_noise, dropout=dropout))
    return views


def views_path(folder: str | Path) -> Path:
    """Where an object folder keeps its views: ``<folder>/views.npz``."""
    return Path(folder) / VIEWS_FILE


def save_views(folder: str | Path, views: list[View]) -> Path:
    """Write ``<folder>/views.npz``: the views' arrays concatenated, ``offsets (V+1,)``
    marking where each view starts, plus ``camera_T (V, 4, 4)`` and
    ``intrinsics (V, 6)``. Written to a temporary name and renamed, so a reader never
    sees half a file."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    sizes = [len(v) for v in views]
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)

    def cat(name, shape, dtype):
        parts = [np.asarray(getattr(v, name), dtype=dtype) for v in views]
        return np.concatenate(parts) if parts else np.zeros((0,) + shape, dtype)

    arrays = dict(
        format_version=np.int64(_FORMAT_VERSION),
        offsets=offsets,
        points=cat("points", (3,), np.float32),
        regions=cat("regions", (), np.int8),
        normals=cat("normals", (3,), np.float32),
        pixels=cat("pixels", (2,), np.int32),
        camera_T=np.array([v.camera_T for v in views], dtype=np.float64).reshape(-1, 4, 4),
        intrinsics=np.array([v.intrinsics.as_array() for v in views]).reshape(-1, 6),
    )
    path = folder / VIEWS_FILE
    tmp = folder / (VIEWS_FILE + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
    tmp.replace(path)
    return path


def load_views(folder: str | Path) -> list[View]:
    """Read the views that ``save_views`` wrote to ``<folder>/views.npz``."""
    path = Path(folder) / VIEWS_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no {VIEWS_FILE} in {folder}; render views first")
    with np.load(path) as z:
        a = {k: z[k] for k in z.files}
    off = a["offsets"]
    views = []
    for i in range(len(off) - 1):
        s = slice(int(off[i]), int(off[i + 1]))
        views.append(View(
            points=a["points"][s], regions=a["regions"][s], normals=a["normals"][s],
            pixels=a["pixels"][s], camera_T=a["camera_T"][i],
            intrinsics=Intrinsics.from_array(a["intrinsics"][i]),
        ))
    return views
