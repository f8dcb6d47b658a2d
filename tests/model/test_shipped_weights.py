"""The shipped default model: it loads with its card, on a generated test mug the top
handover grasp lies on the handle and the top drink grasp on the rim, and on generated
test bottles the top lift grasp holds the body from the side."""
import numpy as np
import pytest

from model.data.objects import build, split_specs
from model.data.regions import REGION_INDEX
from model.geometry import pose_to_matrix
from model.planner import Planner
from model.weights import read_card
from service.settings import DEFAULT_WEIGHTS

pytestmark = pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(),
                                reason=f"no shipped weights at {DEFAULT_WEIGHTS}")


@pytest.fixture(scope="module")
def planner():
    return Planner.from_weights(DEFAULT_WEIGHTS)


@pytest.fixture(scope="module")
def mug():
    from client.io import read_cloud

    obj = build(split_specs("test")[0])  # mug_1000000, the bundled examples/mug.ply
    pts = read_cloud(DEFAULT_WEIGHTS.parents[2] / "examples" / "mug.ply")
    return obj, pts, obj.point_regions(pts)


def majority_region(planner, out, pts, regions, k=0):
    between = planner.hand.points_between_fingers(pose_to_matrix(out.poses[k]), pts,
                                                  width=max(out.widths[k], 0.01))
    assert between.any(), "no cloud point between the finger pads of the top grasp"
    return int(np.bincount(regions[between], minlength=5).argmax())


def test_card_matches_the_file(planner):
    card = read_card(DEFAULT_WEIGHTS)
    assert planner.info["sha256"] == card["sha256"]
    assert card["config_name"] == "compact-held" and card["steps"] > 0
    assert card["planner"]["contact_head_weight"] > 0  # it ranks by its contact stream
    assert card["planner"]["held_weight"] > 0  # and by its held judgement
    assert "region_miou" in card["metrics"]


def test_top_handover_grasp_on_the_handle(planner, mug):
    _, pts, regions = mug
    out = planner.plan(pts, "handover", num_grasps=5)
    assert len(out) > 0, out.reason
    assert majority_region(planner, out, pts, regions) == REGION_INDEX["handle"]


def test_top_drink_grasp_on_the_rim(planner, mug):
    _, pts, regions = mug
    out = planner.plan(pts, "drink", num_grasps=5)
    assert len(out) > 0, out.reason
    assert majority_region(planner, out, pts, regions) == REGION_INDEX["rim"]


@pytest.mark.parametrize("index", [1, 21])  # bottle_1000000, bottle_1000002
def test_top_lift_grasp_holds_a_bottle_body_from_the_side(planner, index):
    # A bottle's body is taller than the fingers are long: a hand from above reaches only
    # the neck. The first shipped network approached every point from above.
    from model.data.views import render_views

    obj = build(split_specs("test")[index])
    view = render_views(obj, 1, seed=7)[0]
    out = planner.plan(view.points, "lift", num_grasps=5)
    assert len(out) > 0, out.reason
    assert majority_region(planner, out, view.points, view.regions) == REGION_INDEX["body"]
    approach = pose_to_matrix(out.poses[0])[:3, 2]
    assert abs(approach[2]) < 0.5, f"approach {approach} is not from the side"


def test_igsf_ranks_by_stability_affordance_and_the_contact_angle(planner, mug):
    """``score = S + λA − γθ`` in the igsf mode, with θ the reported contact angle; γ = 0
    is the paper's ``S + λA`` and the default; the baseline's scores carry no contact term.
    A larger γ buys squarer contacts for the top grasps."""
    _, pts, _ = mug
    top_theta = {}
    for gamma in (0.0, 0.01, 0.05):
        pl = Planner(planner.net, antipodal_weight=gamma, info=planner.info)
        for refine in (True, False):
            out = pl.plan(pts, "grasp", num_grasps=8, refine=refine)
            assert len(out) == 8
            np.testing.assert_allclose(
                out.scores, out.stability + pl.lam * out.affordance - gamma * out.contact_angles,
                atol=1e-6)
            assert (np.diff(out.scores) <= 1e-9).all()
        top_theta[gamma] = out.contact_angles[:3].mean()
    assert top_theta[0.05] <= top_theta[0.01] < top_theta[0.0]
    out = planner.plan(pts, "grasp", num_grasps=8, mode="stability_only")
    np.testing.assert_allclose(out.scores, out.stability, atol=1e-6)


def test_returned_grasps_are_feasible_and_unit(planner, mug):
    obj, pts, _ = mug
    out = planner.plan(pts, "lift", num_grasps=10)
    assert out.collision_free.all() and out.inside.all()
    np.testing.assert_allclose(np.linalg.norm(out.poses[:, 3:], axis=1), 1.0, atol=1e-9)
    assert (out.poses[:, 3] >= 0).all()
    assert (out.widths <= 0.08 + 1e-9).all()


def test_same_input_same_output(planner, mug):
    _, pts, _ = mug
    a, b = planner.plan(pts, "pour"), planner.plan(pts, "pour")
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.task_map, b.task_map)


def test_feasible_grasps_further_down_the_ranking_are_still_found(planner, mug):
    """Candidates are refined and checked best first, a chunk at a time: with a chunk of
    one the planner keeps going down the list until it has the grasps asked for."""
    _, pts, _ = mug
    tiny = Planner(planner.net, ontology=planner.ontology, candidates_per_request=1,
                   hand=planner.hand)
    out = tiny.plan(pts, "lift", num_grasps=5)
    assert len(out) == 5
    assert (out.collision_free & out.inside).all()
    assert (np.diff(out.scores) <= 1e-12).all()
    # It stops only once it has enough *distinct* feasible grasps (the non-maximum
    # suppression removes near-duplicates): as many as seeing every candidate at once.
    whole = Planner(planner.net, ontology=planner.ontology, candidates_per_request=10_000,
                    hand=planner.hand)
    for task in ("lift", "handover", "drink"):
        assert len(tiny.plan(pts, task, num_grasps=10)) == len(whole.plan(pts, task,
                                                                          num_grasps=10))


#: The shipped networks (the crop judgement beside them is not one: tested below; nor are
#: the robots' reach models, tests/model/test_reach.py).
NETWORK_FILES = sorted(p for p in DEFAULT_WEIGHTS.parent.glob("igsf_compact*.safetensors"))


def test_the_default_card_names_a_crop_judgement_that_loads(planner):
    """The shipped card re-ranks by the crop judgement of the file beside the weights;
    its card records the sha256 it loads with and how it was made."""
    from model.crop_judge import CropJudge
    from model.weights import read_card

    card = read_card(DEFAULT_WEIGHTS)["planner"]
    assert card["crop_weight"] > 0 and planner.crop_weight == card["crop_weight"]
    assert isinstance(planner.crop_judge, CropJudge)
    judge = read_card(DEFAULT_WEIGHTS.parent / card["crop_judge"])
    assert judge["train_command"] and judge["data_command"] and judge["rows"] > 0


@pytest.mark.parametrize("path", NETWORK_FILES, ids=lambda p: p.stem)
def test_every_shipped_weights_file_loads_with_its_card(path):
    """Each shipped file (the default and the ablation variants) has a card whose sha256
    matches, the config it names, and the validation metrics it was shipped with."""
    from model.weights import load_checked

    net, card = load_checked(path)
    assert card["file"] == path.name
    assert net.cfg.variant == card["config_name"]
    for key in ("stability_ap", "top1_precision", "top1_task_alignment_mean", "feasible_share"):
        assert key in card["metrics"], key
    assert card["train_command"] and card["data_command"] and card["notes"]
