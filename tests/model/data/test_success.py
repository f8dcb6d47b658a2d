"""The shared success rule on hand-made cases: a level lift succeeds, a swung or sagged
object is held but fails, one finger on the object is not held, and each finger's region
is its own (a grasp straddling handle and body says so)."""

from __future__ import annotations

import numpy as np
import pytest

from model.data.regions import REGION_INDEX
from model.data.success import (
    DEFAULT_RULE,
    SuccessRule,
    judge_grasp,
    touched_regions_from_contacts,
    turn_in_hand,
    turn_in_hand_deg,
)

H, B, R = REGION_INDEX["handle"], REGION_INDEX["body"], REGION_INDEX["rim"]
IDENTITY = (0.0, 0.0, 0.0, 1.0)


def _about_x(deg: float) -> tuple:
    a = np.radians(deg) / 2
    return (np.sin(a), 0.0, 0.0, np.cos(a))


def _judge(**kw):
    base = dict(touching_both=True, object_rise=0.1, hand_rise=0.1, turn_deg=1.0,
                finger=np.array([0, 0, 1, 1]), regions=np.array([B, B, B, B]),
                normal_force=np.ones(4))
    base.update(kw)
    return judge_grasp(**base)


def test_level_lift_succeeds():
    out = _judge()
    assert out.held and out.lifted_level and out.success
    assert out.touched == (B, B)
    assert out.as_dict()["touched"] == [B, B]


def test_swung_object_is_held_but_not_level():
    out = _judge(turn_deg=DEFAULT_RULE.max_turn_deg + 5.0)
    assert out.held and not out.lifted_level


def test_sagged_object_is_held_but_not_lifted():
    out = _judge(object_rise=0.08)  # 80 % of the hand's rise
    assert out.held and not out.lifted_level
    assert _judge(object_rise=0.0951).lifted_level  # 95.1 %


def test_min_rise_applies_when_given():
    rule = SuccessRule(min_rise=0.095)
    # Rose with the hand, but the hand itself fell short of the lift.
    assert not _judge(object_rise=0.09, hand_rise=0.09, rule=rule).lifted_level
    assert _judge(object_rise=0.09, hand_rise=0.09).lifted_level


def test_one_finger_contact_is_not_held():
    out = _judge(touching_both=False, finger=np.array([0, 0]), regions=np.array([B, B]),
                 normal_force=np.ones(2))
    assert not out.held and not out.lifted_level
    assert out.touched == (B, -1)


def test_straddled_regions_are_per_finger():
    # Finger 0 presses mostly on the handle (a light brush on the body), finger 1 on the body.
    out = _judge(finger=np.array([0, 0, 0, 1, 1]), regions=np.array([H, H, B, B, B]),
                 normal_force=np.array([3.0, 2.0, 0.5, 2.0, 2.0]))
    assert out.touched == (H, B)
    # By force, not by count: one hard contact on the rim beats two soft ones on the body.
    assert tuple(touched_regions_from_contacts(
        [0, 0, 0, 1], [R, B, B, B], [5.0, 1.0, 1.0, 1.0])) == (R, B)


def test_turn_in_hand_is_relative_to_the_hand():
    # Hand and object turned together by 40 degrees: no turn in the hand.
    assert turn_in_hand_deg(IDENTITY, IDENTITY, _about_x(40), _about_x(40)) == pytest.approx(
        0.0, abs=1e-6)
    # The object alone turned by 30 degrees.
    assert turn_in_hand_deg(IDENTITY, IDENTITY, IDENTITY, _about_x(30)) == pytest.approx(30.0)
    # The hand turned 10 and the object 45: 35 in the hand.
    assert turn_in_hand_deg(IDENTITY, IDENTITY, _about_x(10), _about_x(45)) == pytest.approx(35.0)


def _about(axis, deg: float) -> tuple:
    a = np.radians(deg) / 2
    v = np.asarray(axis, float) / np.linalg.norm(axis) * np.sin(a)
    return (*v, np.cos(a))


def _mul(q1, q2) -> tuple:  # xyzw, q1 then q2 in q1's frame
    x1, y1, z1, w1 = q1
    x2, y2, z2, w2 = q2
    return (w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2)


def test_the_turn_axis_is_in_the_hands_frame():
    deg, axis = turn_in_hand(IDENTITY, IDENTITY, IDENTITY, _about((0, 1, 0), 30))
    assert deg == pytest.approx(30.0) and axis == pytest.approx([0.0, 1.0, 0.0])
    # The hand faces along the world's y (turned 90 degrees about z); the object turns
    # about the hand's x, which is the world's y: the axis is the hand's x.
    hand = _about((0, 0, 1), 90)
    deg, axis = turn_in_hand(hand, hand, hand, _mul(hand, _about((1, 0, 0), 25)))
    assert deg == pytest.approx(25.0) and axis == pytest.approx([1.0, 0.0, 0.0], abs=1e-9)
    # Turned together: no turn, no axis; a half turn still has one.
    assert turn_in_hand(IDENTITY, IDENTITY, _about_x(40), _about_x(40))[1] == pytest.approx(
        [0.0, 0.0, 0.0], abs=1e-6)
    deg, axis = turn_in_hand(IDENTITY, IDENTITY, IDENTITY, _about((0, 0, 1), 180))
    assert deg == pytest.approx(180.0) and np.abs(axis) == pytest.approx([0.0, 0.0, 1.0])


@pytest.mark.parametrize("kw", [dict(level_fraction=0.0), dict(level_fraction=1.5),
                                dict(max_turn_deg=0.0), dict(max_turn_deg=200.0),
                                dict(min_rise=-0.1)])
def test_rule_refuses_bad_thresholds(kw):
    with pytest.raises(ValueError, match="SuccessRule"):
        SuccessRule(**kw)
