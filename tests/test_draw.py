"""The explain picture: the estimate on the query side, a legend, labels inside the canvas."""

from __future__ import annotations

import math

import numpy as np

from gbdb import draw
from gbdb.skeleton import load_template

SKELETON = load_template("default14")


def _picture(query_joints, rotations=None):
    rng = np.random.default_rng(0)
    ex = np.full((60, 40, 3), 255, np.uint8)
    q = np.full((50, 30, 3), 255, np.uint8)
    src = rng.uniform(5, 35, (8, 2))
    dst = rng.uniform(5, 25, (8, 2))
    joints = np.full((len(SKELETON.joints), 2), np.nan)
    joints[:2] = [[10, 10], [10, 30]]
    return draw.explain_picture(
        ex,
        q,
        src=src,
        dst=dst,
        inliers=np.arange(8) % 2 == 0,
        skeleton=SKELETON,
        exemplar_joints=joints,
        query_joints=query_joints,
        part_rotations=rotations,
        scale=2,
    )


def _skeleton_pixels(pic):
    c = np.array(draw.SKELETON_COLOUR)
    return np.all(np.abs(pic.astype(int) - c) < 30, axis=2)


def test_the_query_side_draws_the_given_estimate_and_a_legend_below():
    est = np.full((len(SKELETON.joints), 2), np.nan)
    est[:2] = [[5, 5], [5, 40]]  # head and neck, a limb the exemplar side does not share
    pic = _picture(est)
    assert pic.shape == (2 * 60 + 20 + draw.LEGEND_HEIGHT, 2 * (40 + 30) + 10, 3)
    offset_x, top = 2 * 40 + 10, 20
    on = _skeleton_pixels(pic)
    # the estimate's limb between (5, 5) and (5, 40), scaled by 2, on the query side
    column = on[top + 20 : top + 70, offset_x + 8 : offset_x + 13]
    assert column.any(axis=1).mean() > 0.9
    moved = est.copy()
    moved[:2, 0] += 10
    assert not np.array_equal(_picture(moved), pic), "the query side follows the estimate"
    legend = pic[-draw.LEGEND_HEIGHT :]
    assert (legend < 100).any(), "the legend has text"


def test_rotation_labels_stay_inside_the_canvas():
    est = np.full((len(SKELETON.joints), 2), np.nan)
    shin = SKELETON.part("left_shin")
    for name in shin.joints:
        est[SKELETON.joint_index(name)] = [29.5, 49.0]  # the query's bottom right corner
    plain = _picture(est)
    labelled = _picture(est, {"left_shin": math.radians(30)})
    changed = np.any(plain != labelled, axis=2)
    assert changed.any()
    ys, xs = np.nonzero(changed)
    assert xs.max() < plain.shape[1] and ys.max() < plain.shape[0] - draw.LEGEND_HEIGHT
    # the label was pulled in, not cut off: where the part is (x 149 + 96 of 150) it would not
    # start at all, yet all of its magenta strokes are on the canvas
    magenta = np.all(np.abs(labelled.astype(int) - (200, 0, 200)) < 60, axis=2)
    assert magenta.sum() > 40
    assert xs.min() < 2 * 29.5 + 2 * 40 + 10


def _member_pixels(pic, colour):
    return np.all(np.abs(pic.astype(int) - np.array(colour)) < 40, axis=2)


def test_the_votes_panel_draws_each_members_joint_as_large_as_its_vote():
    n = len(SKELETON.joints)
    members = np.full((2, n, 2), np.nan)
    members[0, 0] = [8, 10]  # a strong full match's head
    members[1, 0] = [22, 40]  # a weak appearance neighbour's head
    weights = np.zeros((2, n))
    weights[:, 0] = [1.0, 0.05]
    est = np.full((n, 2), np.nan)
    est[0] = [8, 10]
    canvas = np.full((100, 60, 3), 255, np.uint8)
    pic = draw.draw_votes(
        canvas,
        member_joints=members,
        joint_weights=weights,
        sources=["match", "appearance"],
        estimate=est,
        skeleton=SKELETON,
        scale=2,
    )
    strong = _member_pixels(pic, draw.MATCH_MEMBER_COLOUR)
    weak = _member_pixels(pic, draw.APPEARANCE_MEMBER_COLOUR)
    ys, xs = np.nonzero(strong)
    assert abs(xs.mean() - 16) < 1.5 and abs(ys.mean() - 20) < 1.5
    ys, xs = np.nonzero(weak)
    assert abs(xs.mean() - 44) < 1.5 and abs(ys.mean() - 80) < 1.5
    assert strong.sum() > 3 * weak.sum() > 0
    assert (canvas == 255).all(), "drawn on a copy"


def test_the_explain_picture_adds_the_votes_panel_and_its_legend():
    rng = np.random.default_rng(0)
    n = len(SKELETON.joints)
    est = np.full((n, 2), np.nan)
    est[:2] = [[5, 5], [5, 40]]
    members = np.stack([est, est + 3])
    kwargs = dict(
        src=rng.uniform(5, 35, (8, 2)),
        dst=rng.uniform(5, 25, (8, 2)),
        inliers=np.ones(8, bool),
        skeleton=SKELETON,
        exemplar_joints=est,
        query_joints=est,
        scale=2,
    )
    ex, q = np.full((60, 40, 3), 255, np.uint8), np.full((50, 30, 3), 255, np.uint8)
    plain = draw.explain_picture(ex, q, **kwargs)
    votes = {
        "member_joints": members,
        "joint_weights": np.ones((2, n)),
        "sources": ["match", "appearance"],
        "estimate": est,
    }
    pic = draw.explain_picture(ex, q, consensus=votes, **kwargs)
    assert pic.shape[1] == plain.shape[1] + 10 + 2 * 30
    panel = pic[: 2 * 60 + 20, plain.shape[1] :]
    assert _member_pixels(panel, draw.APPEARANCE_MEMBER_COLOUR).any()
    legend = pic[2 * 60 + 20 :]
    for colour in (draw.MATCH_MEMBER_COLOUR, draw.APPEARANCE_MEMBER_COLOUR):
        assert _member_pixels(legend, colour).any(), "the legend names the members' marks"


def test_each_joints_votes_are_scaled_to_its_own_strongest():
    n = len(SKELETON.joints)
    members = np.full((2, n, 2), np.nan)
    members[0, 0] = [10, 10]
    members[0, 1] = [40, 10]
    members[1, 0] = [10, 40]  # the second member placed only joint 0
    weights = np.zeros((2, n))
    weights[0] = 1e-3  # every vote at joint 1 is small, yet it is that joint's strongest
    weights[0, 0] = 1.0
    weights[1, 0] = 1.0
    pic = draw.draw_votes(
        np.full((60, 60, 3), 255, np.uint8),
        member_joints=members,
        joint_weights=weights,
        sources=["match", "match"],
        estimate=np.full((n, 2), np.nan),
        skeleton=SKELETON,
        scale=1,
    )
    dots = _member_pixels(pic, draw.MATCH_MEMBER_COLOUR)
    first, second = dots[5:16, 5:16].sum(), dots[5:16, 35:46].sum()
    assert first > 0 and abs(int(first) - int(second)) <= 2
