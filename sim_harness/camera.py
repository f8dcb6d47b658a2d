"""The depth camera: pinhole intrinsics, OpenGL matrices for PyBullet's renderer, and the
back-projection of a depth + segmentation image to a world-frame cloud.

Frames. ``camera_T`` is camera-to-world with OpenCV axes (``+z`` forward, ``+x`` right,
``+y`` down), as in ``model.data.views``. PyBullet wants an OpenGL view matrix (eye frame
``+x`` right, ``+y`` up, looking along ``-z``) and an OpenGL projection matrix, both as
16 floats in column-major order. Pixel ``(u, v)`` (column, row; row 0 at the top) has its
centre at integer coordinates, so the principal point of a centred 640x480 camera is
``(319.5, 239.5)``.

Back-projection is the exact inverse of what the renderer did: pixel centre and depth
buffer value to normalised device coordinates, then ``inv(proj @ view)`` (docs/design.md §10).

Only numpy here; pybullet is used by ``scene.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from model.data.views import Intrinsics, look_at

#: OpenCV camera axes -> OpenGL eye axes (flip y and z).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def realsense_intrinsics(width: int = 640, height: int = 480, hfov_deg: float = 60.0) -> Intrinsics:
    """Square-pixel intrinsics of a ``width`` x ``height`` depth camera with a horizontal
    field of view ``hfov_deg`` and a centred principal point (a RealSense D435 at 640x480
    is about 60-70° wide)."""
    if not 1.0 < hfov_deg < 179.0:
        raise ValueError(f"hfov_deg must lie in (1, 179), got {hfov_deg}")
    f = (width / 2.0) / np.tan(np.deg2rad(hfov_deg) / 2.0)
    return Intrinsics(
        fx=f,
        fy=f,
        cx=(width - 1) / 2.0,
        cy=(height - 1) / 2.0,
        width=int(width),
        height=int(height),
    )


@dataclass(frozen=True)
class CameraConfig:
    """The camera and where it may stand.

    Viewpoints are drawn around the object: ``distance`` (m) from the look-at point,
    ``elevation_deg`` above the table, ``azimuth_deg`` measured about the vertical from
    the direction pointing from the object to the robot base (0 = the camera on the
    robot's side). ``depth_noise`` is the std (m) of Gaussian noise along each pixel ray.
    """

    width: int = 640
    height: int = 480
    hfov_deg: float = 60.0
    near: float = 0.05
    far: float = 3.0
    distance: tuple[float, float] = (0.5, 0.8)
    elevation_deg: tuple[float, float] = (25.0, 65.0)
    azimuth_deg: tuple[float, float] = (-120.0, 120.0)
    target_jitter: float = 0.01
    depth_noise: float = 0.001
    intrinsics: Intrinsics = field(init=False)

    def __post_init__(self) -> None:
        if not (int(self.width) >= 8 and int(self.height) >= 8):
            raise ValueError(
                f"CameraConfig image must be at least 8x8, got {self.width}x{self.height}"
            )
        if not 0 < self.near < self.far:
            raise ValueError(
                f"CameraConfig needs 0 < near < far, got near={self.near}, far={self.far}"
            )
        if self.depth_noise < 0:
            raise ValueError(f"CameraConfig.depth_noise must be >= 0, got {self.depth_noise}")
        for name in ("distance", "elevation_deg", "azimuth_deg"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(
                    f"CameraConfig.{name} must be (low, high) with low <= high, got {(lo, hi)}"
                )
        if not 0 < self.distance[0]:
            raise ValueError(f"CameraConfig.distance must be > 0, got {self.distance}")
        object.__setattr__(
            self, "intrinsics", realsense_intrinsics(self.width, self.height, self.hfov_deg)
        )


def view_matrix(camera_T: np.ndarray) -> np.ndarray:
    """OpenGL view matrix ``(4, 4)`` (world -> eye, row-major) of an OpenCV camera-to-world
    transform ``camera_T (4, 4)``."""
    return _CV_TO_GL @ np.linalg.inv(np.asarray(camera_T, dtype=np.float64))


def projection_matrix(intr: Intrinsics, near: float, far: float) -> np.ndarray:
    """OpenGL projection matrix ``(4, 4)`` (row-major) that puts camera-frame point
    ``(X, Y, Z)`` on pixel ``(fx X/Z + cx, fy Y/Z + cy)`` (pixel centres at integers)."""
    w, h = float(intr.width), float(intr.height)
    p = np.zeros((4, 4))
    p[0, 0] = 2.0 * intr.fx / w
    p[0, 2] = 1.0 - 2.0 * (intr.cx + 0.5) / w
    p[1, 1] = 2.0 * intr.fy / h
    p[1, 2] = 2.0 * (intr.cy + 0.5) / h - 1.0
    p[2, 2] = -(far + near) / (far - near)
    p[2, 3] = -2.0 * far * near / (far - near)
    p[3, 2] = -1.0
    return p


def column_major(m: np.ndarray) -> list[float]:
    """A row-major ``(4, 4)`` matrix as the 16 column-major floats PyBullet takes."""
    return np.asarray(m, dtype=np.float64).T.reshape(-1).tolist()


def from_column_major(values) -> np.ndarray:
    """16 column-major floats (as PyBullet returns them) to a row-major ``(4, 4)``."""
    return np.asarray(values, dtype=np.float64).reshape(4, 4).T


def backproject(
    depth: np.ndarray,
    mask: np.ndarray,
    view: np.ndarray,
    proj: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """World points of the masked pixels of a depth-buffer image.

    Shapes:
        depth : (H, W) float, the renderer's depth buffer in [0, 1] (non-linear)
        mask : (H, W) bool, pixels to keep
        view, proj : (4, 4) row-major OpenGL matrices the image was rendered with
        returns : points (P, 3) float64 world frame, pixels (P, 2) int64 (u, v)
    """
    depth = np.asarray(depth, dtype=np.float64)
    h, w = depth.shape
    keep = np.asarray(mask, dtype=bool) & (depth < 1.0)
    v, u = np.nonzero(keep)
    ndc = np.stack(
        [
            2.0 * (u + 0.5) / w - 1.0,
            1.0 - 2.0 * (v + 0.5) / h,
            2.0 * depth[v, u] - 1.0,
            np.ones(len(u)),
        ],
        axis=1,
    )
    world = ndc @ np.linalg.inv(proj @ view).T
    pts = world[:, :3] / world[:, 3:4]
    return pts, np.stack([u, v], axis=1).astype(np.int64)


def add_depth_noise(
    points: np.ndarray, camera_T: np.ndarray, std: float, rng: np.random.Generator
) -> np.ndarray:
    """Gaussian noise of ``std`` (m) on the camera-frame depth of every point, applied
    along its pixel ray so each point stays on its pixel. ``points (P, 3)`` world frame."""
    pts = np.asarray(points, dtype=np.float64)
    if std <= 0 or len(pts) == 0:
        return pts.copy()
    cam = np.asarray(camera_T, dtype=np.float64)
    c, zaxis = cam[:3, 3], cam[:3, 2]
    rel = pts - c
    z = rel @ zaxis
    scale = (z + rng.normal(0.0, std, size=len(pts))) / z
    return c + rel * scale[:, None]


def random_viewpoint(
    rng: np.random.Generator,
    target: np.ndarray,
    robot_xy: np.ndarray,
    cfg: CameraConfig,
    clear=None,
    tries: int = 20,
) -> np.ndarray:
    """A camera-to-world ``(4, 4)`` looking at ``target (3,)`` (jittered by
    ``cfg.target_jitter``) from a seeded random viewpoint; the azimuth is measured from
    the object -> robot direction in the table plane. ``clear(eye, target) -> bool``
    rejects viewpoints (e.g. inside the robot, or with the robot in the line of sight);
    after ``tries`` rejections the last one is kept."""
    target = np.asarray(target, dtype=np.float64) + rng.uniform(-1, 1, 3) * cfg.target_jitter
    towards_robot = np.asarray(robot_xy, float)[:2] - target[:2]
    base = np.arctan2(towards_robot[1], towards_robot[0])
    for _ in range(max(1, tries)):
        d = rng.uniform(*cfg.distance)
        el = np.deg2rad(rng.uniform(*cfg.elevation_deg))
        az = base + np.deg2rad(rng.uniform(*cfg.azimuth_deg))
        eye = target + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        if clear is None or clear(eye, target):
            break
    return look_at(eye, target)
