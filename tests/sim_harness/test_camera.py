"""The camera: OpenGL matrices agree with the pinhole model, and back-projecting a
rendered box puts its points where the box is."""

from __future__ import annotations

import numpy as np
import pytest

from model.data.views import look_at
from sim_harness.camera import (
    CameraConfig,
    add_depth_noise,
    projection_matrix,
    realsense_intrinsics,
    view_matrix,
)

pytest.importorskip("pybullet")


def test_projection_matches_pinhole():
    intr = realsense_intrinsics(640, 480, 60.0)
    assert intr.fx == pytest.approx(320 / np.tan(np.deg2rad(30)))
    cam = look_at([0.3, -0.4, 0.8], [0.5, 0.0, 0.45])
    pts = np.array([[0.5, 0.0, 0.45], [0.55, 0.05, 0.5], [0.45, -0.02, 0.42]])
    cam_pts = (pts - cam[:3, 3]) @ cam[:3, :3]
    uv = intr.project(cam_pts)
    clip = np.c_[pts, np.ones(3)] @ (projection_matrix(intr, 0.05, 3.0) @ view_matrix(cam)).T
    ndc = clip[:, :3] / clip[:, 3:]
    u = (ndc[:, 0] + 1) / 2 * intr.width - 0.5
    v = (1 - ndc[:, 1]) / 2 * intr.height - 0.5
    np.testing.assert_allclose(np.c_[u, v], uv, atol=1e-6)


def _box_scene():
    from sim_harness.scene import Scene, SceneConfig

    sc = Scene(SceneConfig(camera=CameraConfig(depth_noise=0.0)))
    sc.reset()
    p = sc.p
    half = np.array([0.02, 0.03, 0.015])
    centre = np.array([0.55, 0.1, 0.4 + 0.015])
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half.tolist(), **sc.kw)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half.tolist(), **sc.kw)
    body = p.createMultiBody(0, col, vis, basePosition=centre.tolist(), **sc.kw)
    return sc, body, centre, half


def test_backprojection_puts_a_box_where_it_is():
    sc, body, centre, half = _box_scene()
    try:
        # Straight down: only the top face is seen; its centroid is the box's x, y.
        cap = sc.capture(look_at([0.55, 0.1, 1.0], centre), np.random.default_rng(0), body=body)
        pts = cap.points.astype(float)
        assert len(pts) > 1000
        np.testing.assert_allclose(pts.mean(0)[:2], centre[:2], atol=1.5e-3)
        np.testing.assert_allclose(pts[:, 2], centre[2] + half[2], atol=1e-3)
        np.testing.assert_allclose(pts.min(0)[:2], (centre - half)[:2], atol=2e-3)
        np.testing.assert_allclose(pts.max(0)[:2], (centre + half)[:2], atol=2e-3)
        # From a corner: every point lies on the box surface (so none is the table the
        # camera also sees), and the cloud spans the box.
        cap = sc.capture(look_at([0.2, -0.2, 0.9], centre), np.random.default_rng(0), body=body)
        pts = cap.points.astype(float)
        surface = np.abs(np.abs(pts - centre) - half).min(axis=1)
        inside = (np.abs(pts - centre) <= half + 1.5e-3).all(axis=1)
        assert inside.all() and surface.max() < 1.5e-3
        np.testing.assert_allclose(pts.min(0), centre - half, atol=2e-3)
    finally:
        sc.close()


def test_depth_noise_moves_points_along_their_rays():
    cam = look_at([0.0, 0.0, 1.0], [0.5, 0.0, 0.4])
    pts = np.random.default_rng(1).uniform([0.45, -0.05, 0.4], [0.55, 0.05, 0.5], (200, 3))
    noisy = add_depth_noise(pts, cam, 0.002, np.random.default_rng(2))
    intr = realsense_intrinsics()
    to_cam = lambda p: (p - cam[:3, 3]) @ cam[:3, :3]  # noqa: E731
    np.testing.assert_allclose(intr.project(to_cam(noisy)), intr.project(to_cam(pts)), atol=1e-6)
    dz = to_cam(noisy)[:, 2] - to_cam(pts)[:, 2]
    assert 0.0015 < dz.std() < 0.0025


def test_the_object_window_gives_the_full_image_pixels():
    """Rendering only the object's window (the default) sees the same pixels at the same
    depths as rendering the whole image."""
    sc, body, centre, half = _box_scene()
    try:
        for eye in ([0.2, -0.2, 0.9], [0.9, 0.4, 0.7], [0.55, 0.1, 1.0]):
            cam = look_at(eye, centre)
            roi = sc.object_roi(cam, body)
            assert roi is not None and (roi[2] - roi[0] + 1) * (roi[3] - roi[1] + 1) < 640 * 480 / 4
            full = sc.capture(cam, np.random.default_rng(0), body=body, crop=False)
            crop = sc.capture(cam, np.random.default_rng(0), body=body)
            a = {tuple(px): pt for px, pt in zip(full.pixels, full.points, strict=True)}
            b = {tuple(px): pt for px, pt in zip(crop.pixels, crop.points, strict=True)}
            common = set(a) & set(b)
            assert len(common) >= 0.99 * max(len(a), len(b))
            diff = np.array([np.abs(a[k] - b[k]).max() for k in common])
            assert np.quantile(diff, 0.99) < 1e-4
    finally:
        sc.close()
