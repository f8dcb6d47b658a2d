import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from model import geometry as g


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def test_quat_matrix_round_trip_scalar_first(rng):
    r = g.random_rotations(50, rng)
    q = g.matrix_to_quat(r)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(g.quat_to_matrix(q), r, atol=1e-10)
    # scipy is scalar-last: our wxyz must equal its xyzw rolled.
    xyzw = Rotation.from_matrix(r).as_quat()
    ours_as_xyzw = np.concatenate([q[:, 1:], q[:, :1]], axis=1)
    same = np.minimum(np.abs(xyzw - ours_as_xyzw).max(1), np.abs(xyzw + ours_as_xyzw).max(1))
    assert same.max() < 1e-10


def test_centre_base_conversion(rng):
    pose = np.concatenate([rng.normal(size=3), g.canonical_quat(rng.normal(size=4))])
    t = g.pose_to_matrix(pose)
    base = g.centre_to_base(t)
    np.testing.assert_allclose(base[:3, 3], t[:3, 3] - g.HAND_DEPTH * t[:3, 2])
    np.testing.assert_allclose(g.base_to_centre(base), t, atol=1e-12)
    np.testing.assert_allclose(g.matrix_to_pose(t), pose, atol=1e-12)


def test_grasp_frame_axes():
    r = g.grasp_frame(np.array([0, 0, -1.0]), np.array([1.0, 0, 0.3]))
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(r), 1)
    np.testing.assert_allclose(r[:, 2], [0, 0, -1])
    np.testing.assert_allclose(r[:, 0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(r[:, 1], np.cross(r[:, 2], r[:, 0]))


def test_symmetric_angle_ignores_gripper_flip(rng):
    r = g.random_rotations(10, rng)
    flipped = g.flip_about_approach(r)
    assert np.allclose(g.rotation_angle_between(r, flipped), 0, atol=1e-6)
    assert np.allclose(g.rotation_angle_between(r, flipped, symmetric=False), np.pi, atol=1e-6)


def test_project_to_so3_recovers_rotation(rng):
    r = g.random_rotations(5, rng)
    noisy = r + 0.01 * rng.normal(size=r.shape)
    p = g.project_to_so3(noisy)
    np.testing.assert_allclose(np.linalg.det(p), 1, atol=1e-10)
    assert g.rotation_angle_between(p, r, symmetric=False).max() < 0.05


def test_cross3_is_numpy_s_cross_exactly():
    from model.geometry import cross3

    rng = np.random.default_rng(3)
    for _ in range(2000):
        a, b = rng.normal(size=3), rng.normal(size=3) * 1e-3
        np.testing.assert_array_equal(cross3(a, b), np.cross(a, b))
    np.testing.assert_array_equal(cross3([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]), [0.0, 0.0, 1.0])


def test_norms_is_numpy_s_norm_exactly():
    from model.geometry import norms

    rng = np.random.default_rng(4)
    for shape in ((500, 3), (64, 200, 2), (3,), (0, 3)):
        v = rng.normal(size=shape) * 0.05
        np.testing.assert_array_equal(norms(v), np.linalg.norm(v, axis=-1))
    np.testing.assert_array_equal(norms([[3.0, 4.0], [0.0, 0.0]]), [5.0, 0.0])
