"""Rotations, poses and grasp-frame conventions shared by every part of the project.

Conventions (docs/design.md §2):
- A pose is ``[x, y, z, qw, qx, qy, qz]``: scalar-first unit quaternion with ``qw >= 0``.
  scipy's ``Rotation.as_quat()`` is scalar-LAST; always go through these helpers.
- Grasp frame: ``+z`` approach (palm towards object), ``+x`` closing direction,
  ``y = z × x``. The translation is the grasp centre (midpoint of the open finger pads).
- The hand base (flange side) sits at ``t - HAND_DEPTH · z``.
"""
from __future__ import annotations

import numpy as np

#: Distance from the Panda hand base to the centre of the finger pads along +z (m).
HAND_DEPTH = 0.1034
#: Maximum opening of the Panda hand (m).
MAX_OPENING = 0.08
#: Finger pad length along the approach direction (m).
PAD_LENGTH = 0.02


def normalize(v: np.ndarray, axis: int = -1, eps: float = 1e-12) -> np.ndarray:
    """Unit vectors along ``axis``; zero vectors stay zero."""
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.maximum(n, eps)


def norms(v: np.ndarray) -> np.ndarray:
    """Lengths ``(...)`` of the vectors ``v (..., D)``: ``np.linalg.norm(v, axis=-1)``, the
    same arithmetic (the squares summed in order), without a reduction over the short
    last axis, which for 2- and 3-vectors costs several times the products."""
    v = np.asarray(v, dtype=np.float64)
    total = v[..., 0] * v[..., 0]
    for k in range(1, v.shape[-1]):
        total = total + v[..., k] * v[..., k]
    return np.sqrt(total)


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of two 3-vectors ``(3,)``, the same arithmetic, without its axis
    handling (which costs more than the product for one pair; the pooled proposals take
    a few dozen per plan)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def canonical_quat(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` wxyz with ``qw >= 0``."""
    q = normalize(q)
    sign = np.where(q[..., :1] < 0, -1.0, 1.0)
    return q * sign


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """wxyz quaternions ``(..., 4)`` to rotation matrices ``(..., 3, 3)``."""
    q = normalize(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty(q.shape[:-1] + (3, 3), dtype=np.float64)
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - z * w)
    r[..., 0, 2] = 2 * (x * z + y * w)
    r[..., 1, 0] = 2 * (x * y + z * w)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - x * w)
    r[..., 2, 0] = 2 * (x * z - y * w)
    r[..., 2, 1] = 2 * (y * z + x * w)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` to canonical wxyz quaternions ``(..., 4)``."""
    from scipy.spatial.transform import Rotation

    r = np.asarray(r, dtype=np.float64)
    flat = r.reshape(-1, 3, 3)
    xyzw = Rotation.from_matrix(flat).as_quat()  # scalar-last
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    return canonical_quat(wxyz).reshape(r.shape[:-2] + (4,))


def project_to_so3(m: np.ndarray) -> np.ndarray:
    """Nearest rotation ``(..., 3, 3)`` to ``m`` in the Frobenius norm (SVD, det = +1)."""
    u, _, vt = np.linalg.svd(np.asarray(m, dtype=np.float64))
    d = np.sign(np.linalg.det(u @ vt))
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    return u @ vt


def pose_to_matrix(pose: np.ndarray) -> np.ndarray:
    """Poses ``(..., 7)`` ``[x, y, z, qw, qx, qy, qz]`` to 4x4 transforms ``(..., 4, 4)``."""
    pose = np.asarray(pose, dtype=np.float64)
    t = np.zeros(pose.shape[:-1] + (4, 4))
    t[..., :3, :3] = quat_to_matrix(pose[..., 3:7])
    t[..., :3, 3] = pose[..., :3]
    t[..., 3, 3] = 1.0
    return t


def matrix_to_pose(t: np.ndarray) -> np.ndarray:
    """4x4 transforms ``(..., 4, 4)`` to poses ``(..., 7)`` with canonical quaternions."""
    t = np.asarray(t, dtype=np.float64)
    return np.concatenate([t[..., :3, 3], matrix_to_quat(t[..., :3, :3])], axis=-1)


def centre_to_base(t_centre: np.ndarray, depth: float = HAND_DEPTH) -> np.ndarray:
    """Grasp-centre transforms ``(..., 4, 4)`` to hand-base (ACRONYM) transforms; ``depth``
    the gripper's base-to-centre offset (the Panda's by default)."""
    t = np.array(t_centre, dtype=np.float64, copy=True)
    t[..., :3, 3] -= depth * t[..., :3, 2]
    return t


def base_to_centre(t_base: np.ndarray) -> np.ndarray:
    """Hand-base (ACRONYM) transforms ``(..., 4, 4)`` to grasp-centre transforms."""
    t = np.array(t_base, dtype=np.float64, copy=True)
    t[..., :3, 3] += HAND_DEPTH * t[..., :3, 2]
    return t


def grasp_frame(approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
    """Rotation ``(..., 3, 3)`` whose columns are ``x = closing`` (made orthogonal to the
    approach), ``y = z × x`` and ``z = approach``."""
    z = normalize(approach)
    x = np.asarray(closing, dtype=np.float64)
    x = normalize(x - np.sum(x * z, axis=-1, keepdims=True) * z)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def flip_about_approach(r: np.ndarray) -> np.ndarray:
    """The symmetric twin of a parallel-jaw grasp: rotate 180° about its approach axis."""
    r = np.array(r, dtype=np.float64, copy=True)
    r[..., :, 0] *= -1
    r[..., :, 1] *= -1
    return r


def rotation_angle_between(r1: np.ndarray, r2: np.ndarray, symmetric: bool = True) -> np.ndarray:
    """Geodesic angle (rad) between rotations ``(..., 3, 3)``; with ``symmetric`` the
    minimum over the 180° gripper flip of ``r2``."""
    def ang(a, b):
        c = (np.trace(np.swapaxes(a, -1, -2) @ b, axis1=-2, axis2=-1) - 1.0) / 2.0
        return np.arccos(np.clip(c, -1.0, 1.0))

    d = ang(r1, r2)
    if symmetric:
        d = np.minimum(d, ang(r1, flip_about_approach(r2)))
    return d


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` uniformly random rotations ``(n, 3, 3)`` from ``rng``."""
    q = canonical_quat(rng.normal(size=(n, 4)))
    return quat_to_matrix(q)
