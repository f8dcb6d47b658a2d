"""The research baselines (``model/baselines.py``), the affordance-only one above all: its
grasps come from the affordance map alone, lie on the observed surface of the task
region (a mug's handle, a cup's rim), inside the object, pass the feasibility filter and
are deterministic. Most tests inject the ground-truth region map as the network's
output, so they test the recipe and not a network; one uses the shipped model."""
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from model.baselines import NO_AFFORDANCE_REASON, affordance_candidates
from model.data.objects import build, split_specs
from model.data.regions import REGION_INDEX, REGIONS
from model.data.views import DEFAULT_INTRINSICS, object_target, random_camera, render_view
from model.geometry import pose_to_matrix
from model.pipeline.candidates import make_scene
from model.pipeline.preprocess import finite_rows, prepare
from model.pipeline.types import NetworkOutput
from model.planner import PlanItem, Planner


@pytest.fixture(scope="module")
def planner():
    return Planner.random_init("compact", seed=0)


def _spec(category, k=0):
    return [s for s in split_specs("test") if s.category == category][k]


def _view(obj, seed):
    rng = np.random.default_rng(seed)
    cam = random_camera(rng, target=object_target(obj), distance=(0.5, 0.8),
                        elevation_deg=(25, 65))
    return render_view(obj, cam, DEFAULT_INTRINSICS, rng=rng).points


def _truth(planner, obj, pts, scale=1.0):
    """The cloud prepared for the network, and a network output whose region map is the
    object's ground truth (one-hot, times ``scale``)."""
    prep = prepare(finite_rows(pts), planner.num_points)
    regions = obj.point_regions(prep.points + prep.centroid)
    probs = np.eye(len(REGIONS), dtype=np.float32)[regions] * scale
    net = NetworkOutput(centres=np.zeros((0, 3)), quats=np.zeros((0, 4)),
                        stability=np.zeros(0), widths=None, region_probs=probs)
    return prep, net, regions


def _plan(planner, obj, pts, task, scale=1.0, num_grasps=5):
    prep, net, regions = _truth(planner, obj, pts, scale)
    item = PlanItem(points=pts, task=task, num_grasps=num_grasps, mode="affordance_only")
    return planner.plan_stages(item, prep, net), prep, regions


def _held_regions(planner, out, prep, regions):
    """The majority ground-truth region between the pads of each returned grasp."""
    pts = prep.points + prep.centroid
    held = []
    for k in range(len(out)):
        between = planner.hand.points_between_fingers(pose_to_matrix(out.poses[k]), pts,
                                                      width=max(out.widths[k], 0.01))
        assert between.any(), f"grasp {k} holds no cloud point"
        held.append(int(np.bincount(regions[between], minlength=len(REGIONS)).argmax()))
    return held


def _inside_hull(obj, centres, tol=0.002):
    eq = ConvexHull(obj.mesh.vertices).equations
    return np.all(centres @ eq[:, :3].T + eq[:, 3] <= tol, axis=1)


def _check_answer(out):
    """Shape, unit canonical quaternions, every grasp flagged feasible."""
    k = len(out)
    assert out.poses.shape == (k, 7) and out.scores.shape == (k,)
    np.testing.assert_allclose(np.linalg.norm(out.poses[:, 3:], axis=1), 1, atol=1e-9)
    assert (out.poses[:, 3] >= 0).all()
    assert out.collision_free.all() and out.inside.all()
    assert not out.refined.any() and (out.stability == 0).all()  # no stability, no refinement
    assert (np.diff(out.scores) <= 1e-12).all()  # best first
    # the score is A(G), less 2 for the unsure tier (through or at a slant on a body)
    assert np.isin(out.affordance - out.scores, (0.0, 2.0)).all()


def test_affordance_only_handover_grasps_hold_the_mug_by_its_handle(planner):
    obj = build(_spec("mug"))
    pts = _view(obj, 3)
    out, prep, regions = _plan(planner, obj, pts, "handover")
    assert len(out) > 0, out.reason
    _check_answer(out)
    assert _held_regions(planner, out, prep, regions)[0] == REGION_INDEX["handle"]
    assert _inside_hull(obj, out.poses[:, :3]).all()


def test_affordance_only_drink_grasps_hold_the_cup_by_its_rim(planner):
    obj = build(_spec("cup"))
    pts = _view(obj, 5)
    out, prep, regions = _plan(planner, obj, pts, "drink")
    assert len(out) > 0, out.reason
    _check_answer(out)
    held = _held_regions(planner, out, prep, regions)
    assert held[0] == REGION_INDEX["rim"]
    assert _inside_hull(obj, out.poses[:, :3]).all()


@pytest.mark.parametrize("category", ["mug", "bowl", "bottle", "pitcher", "teapot", "glass"])
def test_affordance_only_answers_inside_the_object_on_generated_objects(planner, category):
    obj = build(_spec(category, 1))
    for seed in (0, 1):
        pts = _view(obj, seed)
        for task in ("handover", "lift", "pour"):
            out, _, _ = _plan(planner, obj, pts, task)
            assert len(out) > 0, f"{category} {task}: {out.reason}"
            _check_answer(out)
            assert _inside_hull(obj, out.poses[:, :3]).all(), f"{category} {task}"


def test_affordance_only_is_deterministic(planner):
    obj = build(_spec("mug"))
    pts = _view(obj, 3)
    a, _, _ = _plan(planner, obj, pts, "grasp")
    b, _, _ = _plan(planner, obj, pts, "grasp")
    for name in ("poses", "widths", "affordance", "scores", "contact_angles"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_a_map_below_the_threshold_still_gives_grasps_on_its_most_affording_part(planner):
    """No point reaches the task's threshold (0.5): the top decile of the map is the region,
    so the grasps still hold the handle."""
    obj = build(_spec("mug"))
    pts = _view(obj, 3)
    out, prep, regions = _plan(planner, obj, pts, "handover", scale=0.3)
    assert len(out) > 0, out.reason
    assert _held_regions(planner, out, prep, regions)[0] == REGION_INDEX["handle"]


def test_without_a_task_map_there_are_no_candidates_and_a_reason(planner):
    obj = build(_spec("mug"))
    prep, net, _ = _truth(planner, obj, _view(obj, 3))
    net.region_probs = None
    scene = make_scene(prep, net, "handover", ontology=planner.ontology, hand=planner.hand)
    cands = affordance_candidates(scene, PlanItem(points=prep.points, task="handover"))
    assert len(cands) == 0 and cands.reason == NO_AFFORDANCE_REASON


def test_shipped_model_affordance_only_handover_grasp_lies_on_the_handle():
    from service.settings import DEFAULT_WEIGHTS

    if not DEFAULT_WEIGHTS.is_file():
        pytest.skip(f"no shipped weights at {DEFAULT_WEIGHTS}")
    from client.io import read_cloud

    shipped = Planner.from_weights(DEFAULT_WEIGHTS)
    obj = build(split_specs("test")[0])  # mug_1000000, the bundled examples/mug.ply
    pts = read_cloud(DEFAULT_WEIGHTS.parents[2] / "examples" / "mug.ply")
    out = shipped.plan(pts, "handover", num_grasps=5, mode="affordance_only")
    assert len(out) > 0, out.reason
    _check_answer(out)
    regions = obj.point_regions(out.points)
    between = shipped.hand.points_between_fingers(pose_to_matrix(out.poses[0]), out.points,
                                                  width=max(out.widths[0], 0.01))
    assert np.bincount(regions[between], minlength=5).argmax() == REGION_INDEX["handle"]
    assert _inside_hull(obj, out.poses[:, :3]).all()
