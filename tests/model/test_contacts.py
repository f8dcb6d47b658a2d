"""The contact angle of the antipodal ranking term, on clouds where it is known: flat
faces (the angle is the closing axis' tilt) and a cylinder (a chord further from the
axis meets the wall more obliquely)."""
import numpy as np
import pytest

from model.contacts import NO_CONTACT_DEG, contact_angles, estimate_normals
from model.geometry import grasp_frame
from model.gripper import PandaHand

RADIUS = 0.03


def cylinder(arc_deg=360.0, n_around=240, n_up=40, radius=RADIUS, height=0.08):
    """Wall points of an upright cylinder centred on the origin; ``arc_deg < 360`` keeps
    only the part a camera on +y sees (a partial view)."""
    a = np.deg2rad(np.linspace(-arc_deg / 2, arc_deg / 2, n_around, endpoint=arc_deg < 360))
    a = a + np.pi / 2  # the arc faces +y
    z = np.linspace(-height / 2, height / 2, n_up)
    aa, zz = np.meshgrid(a, z)
    return np.stack([radius * np.cos(aa), radius * np.sin(aa), zz], -1).reshape(-1, 3)


def side_grasp(offset=0.0):
    """Approach along -y (from the camera side), closing along x, shifted by ``offset``
    along y: the closing line is a chord ``offset`` from the axis."""
    t = np.eye(4)
    t[:3, :3] = grasp_frame(np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    t[:3, 3] = [0.0, offset, 0.0]
    return t


def test_normals_of_a_cylinder_point_radially():
    pts = cylinder()
    n = estimate_normals(pts)
    radial = pts.copy()
    radial[:, 2] = 0
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    cos = np.abs(np.einsum("ij,ij->i", n, radial))
    assert n.shape == pts.shape
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-9)
    assert np.median(cos) > 0.999


def slab(faces=(-1, 1), half_width=0.02, half_extent=0.05, step=0.002):
    """Points on the faces ``x = ±half_width`` of a thick plate (the faces in ``faces``;
    one face is the view of a camera on that side)."""
    u = np.arange(-half_extent, half_extent + 1e-9, step)
    yy, zz = np.meshgrid(u, u)
    return np.concatenate([np.stack([np.full(yy.size, f * half_width), yy.ravel(), zz.ravel()], -1)
                           for f in faces])


def tilted_grasp(alpha_deg):
    """Approach along -y, the closing axis turned by ``alpha`` from x toward z."""
    a = np.deg2rad(alpha_deg)
    t = np.eye(4)
    t[:3, :3] = grasp_frame(np.array([0.0, -1.0, 0.0]), np.array([np.cos(a), 0.0, np.sin(a)]))
    return t


@pytest.mark.parametrize("alpha", [0.0, 10.0, 25.0, 40.0])
@pytest.mark.parametrize("faces", [(-1, 1), (1,)])
def test_on_flat_faces_the_angle_is_the_tilt_of_the_closing_axis(alpha, faces):
    """Both faces, or only the one a camera on +x sees: the contacts lie on flat faces
    whose normal is x, so the angle is the closing axis' tilt from x."""
    pts = slab(faces)
    theta = contact_angles(PandaHand(), tilted_grasp(alpha), pts, estimate_normals(pts))
    assert theta.shape == (1,)
    assert theta[0] == pytest.approx(alpha, abs=1.0)


def test_on_a_cylinder_the_angle_grows_with_the_chord_offset_and_not_with_the_batch():
    """A chord further from the axis meets the wall more obliquely (asin(offset / r) at
    its ends); the finger pads' 2 cm depth blurs it, the ordering stays."""
    pts = cylinder()
    nrm = estimate_normals(pts)
    poses = np.stack([side_grasp(o) for o in (0.0, 0.01, 0.02, 0.025)])
    batch = contact_angles(PandaHand(), poses, pts, nrm)
    assert (np.diff(batch) > 3.0).all()
    assert batch[0] < 15.0 and batch[-1] > 30.0
    one_by_one = np.concatenate([contact_angles(PandaHand(), p, pts, nrm) for p in poses])
    np.testing.assert_allclose(batch, one_by_one)


def test_nothing_between_the_fingers_and_bad_input():
    pts = cylinder()
    nrm = estimate_normals(pts)
    far = side_grasp()
    far[:3, 3] = [1.0, 1.0, 1.0]
    assert contact_angles(PandaHand(), far, pts, nrm)[0] == NO_CONTACT_DEG
    assert contact_angles(PandaHand(), np.zeros((0, 4, 4)), pts, nrm).shape == (0,)
    with pytest.raises(ValueError, match="do not match"):
        contact_angles(PandaHand(), far, pts, nrm[:-1])
    with pytest.raises(ValueError, match="at least 3 points"):
        estimate_normals(pts[:2])


def test_lazy_normals_give_the_same_angles_as_the_whole_cloud_s():
    """Without ``normals`` only the points between some grasp's fingers get one."""
    pts = np.concatenate([cylinder(), slab() + [0.2, 0.0, 0.0]])
    nrm = estimate_normals(pts)
    poses = np.stack([side_grasp(o) for o in (0.0, 0.012, 0.024)] + [tilted_grasp(20.0)])
    poses[3, :3, 3] = [0.2, 0.0, 0.0]
    np.testing.assert_allclose(contact_angles(PandaHand(), poses, pts),
                               contact_angles(PandaHand(), poses, pts, nrm), atol=1e-9)
    np.testing.assert_allclose(estimate_normals(pts, at=[3, 700]), nrm[[3, 700]])


def test_cloud_normals_are_the_whole_cloud_s_whatever_is_asked_first():
    """``CloudNormals`` keeps each normal it finds; asked in pieces, in any order and
    with repeats, it gives exactly the normals of the whole cloud, and the contact angles
    with it are the angles of the whole cloud's normals."""
    from model.contacts import CloudNormals

    pts = cylinder(arc_deg=200.0)
    whole = estimate_normals(pts)
    lazy = CloudNormals(pts)
    rng = np.random.default_rng(0)
    for _ in range(4):
        idx = rng.integers(0, len(pts), size=300)
        np.testing.assert_array_equal(lazy.at(idx), whole[idx])
    assert lazy.at(np.zeros(0, dtype=int)).shape == (0, 3)
    poses = np.stack([side_grasp(o) for o in (0.0, 0.01, 0.02)])
    fresh = CloudNormals(pts)
    np.testing.assert_array_equal(contact_angles(PandaHand(), poses, pts, fresh),
                                  contact_angles(PandaHand(), poses, pts, whole))
    with pytest.raises(ValueError, match="do not match"):
        contact_angles(PandaHand(), poses, pts[:-1], fresh)


def test_a_scene_s_normals_are_its_own_or_estimated_once():
    """``Scene.normals_at``: the scene's ``normals`` rows when it has them; otherwise the
    cloud's estimated normals, kept for the next stage that asks."""
    from model.pipeline.types import Scene

    pts = cylinder(arc_deg=180.0)
    idx = np.array([5, 9, 5, 400])
    given = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    kw = dict(centroid=pts.mean(0), task="grasp", task_map=None, region_probs=None,
              refine_params=None, constraints=None)
    np.testing.assert_array_equal(Scene(points=pts, normals=given, **kw).normals_at(idx),
                                  given[idx])
    lazy = Scene(points=pts, **kw)
    np.testing.assert_array_equal(lazy.normals_at(idx), estimate_normals(pts)[idx])
    assert lazy._cloud_normals._known.sum() == 3  # 5, 9 and 400, once each
    np.testing.assert_array_equal(lazy.normals_at([400]), estimate_normals(pts)[[400]])


def frustum(slope, n_around=240, n_up=40, radius=RADIUS, height=0.04):
    """Wall points of an upright cone frustum about the origin whose radius changes by
    ``-slope`` per metre up (``slope > 0``: it narrows upward, a shoulder)."""
    a = np.deg2rad(np.linspace(0.0, 360.0, n_around, endpoint=False))
    z = np.linspace(-height / 2, height / 2, n_up)
    aa, zz = np.meshgrid(a, z)
    r = radius - slope * zz
    return np.stack([r * np.cos(aa), r * np.sin(aa), zz], -1).reshape(-1, 3)


@pytest.mark.parametrize("slope", [-0.5, -0.2, 0.0, 0.2, 0.5])
def test_contact_slope_is_how_much_the_touched_wall_faces_up(slope):
    """A side grasp across an upright frustum: the pads first touch the wall at both ends
    of the closing chord, whose outward normal has the up component
    ``slope / sqrt(1 + slope**2)`` (positive where the wall narrows upward, the surface
    facing up), with the cloud's own normals and with given ones, for either sign of
    the closing axis."""
    from model.contacts import contact_slope

    pts = frustum(slope)
    want = slope / np.sqrt(1.0 + slope ** 2)
    up = np.array([0.0, 0.0, 1.0])
    hand = PandaHand()
    flipped = side_grasp()
    flipped[:3, :2] *= -1.0  # closing along -x (the same grasp turned about its approach)
    poses = np.stack([side_grasp(), flipped])
    for normals in (None, estimate_normals(pts), -estimate_normals(pts)):
        s = contact_slope(hand, poses, pts, normals, up)
        assert s.shape == (2,)
        np.testing.assert_allclose(s, want, atol=0.03)
    # one side seen (a camera on +x): that side's wall alone
    half = pts[pts[:, 0] > 0]
    assert contact_slope(hand, side_grasp(), half, None, up)[0] == pytest.approx(want, abs=0.03)
    # nothing between the fingers, and no grasps
    far = side_grasp()
    far[:3, 3] = [0.0, 0.0, 1.0]
    assert contact_slope(hand, far, pts, None, up).tolist() == [0.0]
    assert contact_slope(hand, np.zeros((0, 4, 4)), pts, None, up).shape == (0,)
