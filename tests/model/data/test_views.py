import numpy as np
import pytest
import trimesh

from model.data.mesh import LabelledObject
from model.data.regions import REGION_INDEX
from model.data.views import (
    DEFAULT_INTRINSICS,
    TABLE_EPS,
    Intrinsics,
    load_views,
    look_at,
    object_target,
    random_camera,
    render_view,
    render_views,
    save_views,
)

BODY, BASE, RIM = REGION_INDEX["body"], REGION_INDEX["base"], REGION_INDEX["rim"]


def labelled(mesh: trimesh.Trimesh) -> LabelledObject:
    """Sides are body, downward faces base, upward faces rim."""
    n = mesh.face_normals
    lab = np.full(len(mesh.faces), BODY)
    lab[n[:, 2] < -0.9] = BASE
    lab[n[:, 2] > 0.9] = RIM
    return LabelledObject("t", "cup", 0, mesh, lab, mass=0.2, friction=0.5)


def box_object(size=0.1, z0=0.0) -> LabelledObject:
    m = trimesh.creation.box([size] * 3)
    m.apply_translation([0, 0, size / 2 + z0])
    return labelled(m)


def cylinder_object(radius=0.035, height=0.1, sections=48) -> LabelledObject:
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    m.apply_translation([0, 0, height / 2])
    return labelled(m)


def first_hit_distance(mesh, origin, points):
    """Distance from ``origin`` to the first hit along the ray towards each point."""
    dirs = points - origin
    dist = np.linalg.norm(dirs, axis=1)
    dirs = dirs / dist[:, None]
    org = np.tile(origin, (len(points), 1))
    loc, ray, _ = mesh.ray.intersects_location(org, dirs, multiple_hits=False)
    out = np.full(len(points), np.inf)
    out[ray] = np.linalg.norm(loc - org[ray], axis=1)
    return out, dist


def test_box_view_holds_only_first_hits():
    obj = box_object()
    cam = look_at([0.5, 0.1, 0.35], [0, 0, 0.05])
    view = render_view(obj, cam, rng=np.random.default_rng(0), depth_noise=0.0)
    assert len(view) > 500
    hit, dist = first_hit_distance(obj.mesh, cam[:3, 3], view.points.astype(float))
    np.testing.assert_allclose(hit, dist, atol=1e-5)
    # no points on the faces turned away from the camera (-x, -y, bottom)
    to_cam = cam[:3, 3] - view.points
    assert np.all(np.einsum("ij,ij->i", view.normals, to_cam) > 0)
    assert not np.any(np.isclose(view.points[:, 0], -0.05, atol=1e-6))
    assert view.points.dtype == np.float32 and view.regions.dtype == np.int8


def test_raster_matches_trimesh_ray_casting():
    # Every pixel ray that trimesh says hits the mesh is in the view, at the same depth.
    obj = cylinder_object(sections=24)
    intr = Intrinsics(fx=60, fy=60, cx=31.5, cy=23.5, width=64, height=48)
    cam = look_at([0.3, -0.2, 0.25], [0, 0, 0.05])
    view = render_view(obj, cam, intr, rng=np.random.default_rng(0), depth_noise=0.0)
    u, v = np.meshgrid(np.arange(64), np.arange(48))
    d = np.stack([(u.ravel() - intr.cx) / intr.fx, (v.ravel() - intr.cy) / intr.fy,
                  np.ones(u.size)], 1) @ cam[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tri = obj.mesh.ray.intersects_first(np.tile(cam[:3, 3], (len(d), 1)), d)
    hit_pixels = set(np.nonzero(tri >= 0)[0].tolist())
    ours = set((view.pixels[:, 1] * 64 + view.pixels[:, 0]).tolist())
    # only grazing rays at silhouette edges may disagree
    assert len(hit_pixels ^ ours) <= 0.02 * len(hit_pixels)


def test_top_face_keeps_its_label_and_base_is_hidden():
    obj = cylinder_object()
    cam = look_at([0.2, 0.0, 0.6], [0, 0, 0.05])  # steeply from above
    view = render_view(obj, cam, rng=np.random.default_rng(1), depth_noise=0.0)
    top = np.isclose(view.points[:, 2], 0.1, atol=1e-5) & (view.normals[:, 2] > 0.9)
    assert top.sum() > 200
    assert np.all(view.regions[top] == RIM)
    assert np.all(view.regions[~top] == BODY)
    np.testing.assert_array_equal(view.regions, obj.point_regions(view.points))
    assert not np.any(view.regions == BASE)


def test_table_occludes():
    sunk = box_object(z0=-0.03)  # pokes 3 cm below the table
    cam = look_at([0.4, 0.3, 0.3], [0, 0, 0.02])
    view = render_view(sunk, cam, rng=np.random.default_rng(0), depth_noise=0.0)
    assert len(view) > 100 and view.points[:, 2].min() >= TABLE_EPS
    no_table = render_view(sunk, cam, rng=np.random.default_rng(0), depth_noise=0.0,
                           table=False)
    assert no_table.points[:, 2].min() < -0.01
    below = look_at([0.1, 0.1, -0.4], [0, 0, 0.05])
    assert len(render_view(box_object(), below, rng=np.random.default_rng(0))) == 0
    seen = render_view(box_object(), below, rng=np.random.default_rng(0), table=False)
    assert np.any(seen.regions == BASE)


def test_points_project_to_their_pixels_and_noise_stays_on_the_ray():
    obj = cylinder_object()
    cam = random_camera(np.random.default_rng(3), object_target(obj))
    view = render_view(obj, cam, rng=np.random.default_rng(4), depth_noise=0.002)
    uv = view.intrinsics.project(view.points_camera())
    np.testing.assert_allclose(uv, view.pixels, atol=1e-3)
    flat = view.pixels[:, 1] * view.intrinsics.width + view.pixels[:, 0]
    assert len(np.unique(flat)) == len(flat)  # one point per pixel


def test_dropout_removes_points():
    obj = cylinder_object()
    cam = look_at([0.4, 0, 0.3], [0, 0, 0.05])
    full = render_view(obj, cam, rng=np.random.default_rng(0))
    half = render_view(obj, cam, rng=np.random.default_rng(0), dropout=0.5)
    assert 0.4 * len(full) < len(half) < 0.6 * len(full)


def test_random_camera_looks_at_the_target_from_above():
    rng = np.random.default_rng(0)
    target = np.array([0.01, -0.02, 0.05])
    for _ in range(20):
        cam = random_camera(rng, target)
        r, eye = cam[:3, :3], cam[:3, 3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-9)
        assert np.isclose(np.linalg.det(r), 1.0)
        to_target = target - eye
        dist = np.linalg.norm(to_target)
        assert 0.4 <= dist <= 0.8
        np.testing.assert_allclose(r[:, 2], to_target / dist, atol=1e-9)
        elev = np.degrees(np.arcsin((eye[2] - target[2]) / dist))
        assert 15 - 1e-6 <= elev <= 75 + 1e-6
        assert r[2, 1] < 0  # image y (down) points downwards in the world
        assert abs(r[2, 0]) < 1e-9  # no roll


def test_views_round_trip_and_are_deterministic(tmp_path):
    obj = cylinder_object()
    views = render_views(obj, 3, seed=7)
    assert all(300 < len(v) < 6000 for v in views)
    save_views(tmp_path, views)
    back = load_views(tmp_path)
    assert len(back) == 3
    for a, b in zip(views, back, strict=True):
        for name in ("points", "regions", "normals", "pixels", "camera_T"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert a.intrinsics == b.intrinsics
    again = render_views(obj, 3, seed=7)
    np.testing.assert_array_equal(again[2].points, views[2].points)


def test_intrinsics_validate():
    with pytest.raises(ValueError, match="focal"):
        Intrinsics(0, 1, 0, 0, 10, 10)
    assert Intrinsics.from_array(DEFAULT_INTRINSICS.as_array()) == DEFAULT_INTRINSICS
