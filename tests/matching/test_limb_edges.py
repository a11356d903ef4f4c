"""The photo's edges along a pose's limbs, and the consensus votes they give."""

from __future__ import annotations

import cv2
import numpy as np

from gbdb.matching.consensus import combine
from gbdb.matching.limb_edges import edge_map, edge_votes, limb_bones, limb_support
from gbdb.matching.match import MatchResult
from gbdb.skeleton import load_template

SKELETON = load_template("default14")
INDEX = {name: i for i, name in enumerate(SKELETON.joints)}
HEIGHT = 150.0


def standing(arm_angle: float) -> np.ndarray:
    """A person 150 px tall in a 200 x 200 photo, the left arm at ``arm_angle`` degrees from
    hanging down (positive: raised towards the image's right)."""
    j = {
        "head": (100, 25),
        "neck": (100, 45),
        "left_shoulder": (115, 50),
        "right_shoulder": (85, 50),
        "left_hip": (110, 105),
        "right_hip": (90, 105),
        "left_knee": (112, 140),
        "right_knee": (88, 140),
        "left_ankle": (113, 175),
        "right_ankle": (87, 175),
        "right_elbow": (82, 80),
        "right_wrist": (80, 105),
    }
    turn = np.radians(arm_angle)
    down = np.array([np.sin(turn), np.cos(turn)])
    shoulder = np.array(j["left_shoulder"], float)
    j["left_elbow"] = tuple(shoulder + 30 * down)
    j["left_wrist"] = tuple(shoulder + 58 * down)
    return np.array([j[name] for name in SKELETON.joints], float)


def drawn(pose: np.ndarray) -> np.ndarray:
    """A photo of the pose: each limb a filled bar of its half width, light on a dark ground."""
    img = np.full((200, 200, 3), 40, np.uint8)
    bones, half_widths = limb_bones(SKELETON)
    for (a, b), hw in zip(bones, half_widths, strict=True):
        p, q = pose[a].round().astype(int), pose[b].round().astype(int)
        cv2.line(img, tuple(p), tuple(q), (200, 190, 180), int(round(2 * hw * HEIGHT)))
    return img


def test_the_limbs_are_the_arms_and_legs_and_the_arms_are_narrower():
    bones, half_widths = limb_bones(SKELETON)
    names = {tuple(SKELETON.joints[i] for i in bone) for bone in bones}
    assert ("left_elbow", "left_wrist") in names and ("right_knee", "right_ankle") in names
    assert len(bones) == 8  # upper and lower arms, thighs and shins
    width = dict(zip(map(tuple, bones), half_widths, strict=True))
    forearm = width[(INDEX["left_elbow"], INDEX["left_wrist"])]
    thigh = width[(INDEX["left_hip"], INDEX["left_knee"])]
    assert forearm < thigh


def test_the_pose_in_the_photo_has_the_most_support():
    truth = standing(60.0)
    edges = edge_map(drawn(truth), (70.0, 20.0, 60.0, 160.0))
    bones, half_widths = limb_bones(SKELETON)
    poses = np.stack([truth, standing(0.0), standing(120.0), truth + [12.0, 0.0]])
    support = limb_support(edges, poses, bones, half_widths, HEIGHT)
    assert support.argmax() == 0
    assert support[0] - support[1:].max() > 0.05


def test_a_member_with_no_limb_placed_gets_the_lowest_support():
    truth = standing(30.0)
    edges = edge_map(drawn(truth), None)
    bones, half_widths = limb_bones(SKELETON)
    nothing = np.full_like(truth, np.nan)
    support = limb_support(
        edges, np.stack([truth, standing(90.0), nothing]), bones, half_widths, HEIGHT
    )
    assert np.isfinite(support).all()
    assert support[2] == support[:2].min()


def test_votes_are_one_for_the_best_and_fall_by_e_per_scale():
    votes = edge_votes(np.array([-1.0, -1.3, -1.0 - 0.12]), 0.12)
    np.testing.assert_allclose(votes, [1.0, np.exp(-2.5), np.exp(-1.0)])


def test_the_consensus_follows_the_member_the_photo_supports():
    """Two members against one: by rank the two win; with the photo's votes the one whose arm
    lies along the photo's edges does."""
    truth, wrong = standing(70.0), standing(0.0)
    edges = edge_map(drawn(truth), (70.0, 20.0, 60.0, 160.0))
    bones, half_widths = limb_bones(SKELETON)

    def member(joints, eid):
        return MatchResult(exemplar_id=eid, ok=True, joints=joints, confidence=np.full(14, 0.5))

    results = [member(wrong, 1), member(wrong + 0.5, 2), member(truth, 3)]
    wrist = INDEX["left_wrist"]
    plain = combine(results, SKELETON, 3, HEIGHT, decay=0.85)
    assert np.linalg.norm(plain.joints[wrist] - wrong[wrist]) < 1.0

    def votes(stack):
        return edge_votes(limb_support(edges, stack, bones, half_widths, HEIGHT), 0.12)

    voted = combine(results, SKELETON, 3, HEIGHT, decay=0.85, votes=votes)
    assert np.linalg.norm(voted.joints[wrist] - truth[wrist]) < 1.0
    assert voted.weights[2] > voted.weights[0]


def test_only_box_queries_of_templates_with_arms_and_legs_get_votes():
    from types import SimpleNamespace

    from gbdb.matching.retrieve import edge_votes_for

    truth = standing(60.0)
    query = SimpleNamespace(
        foreground="box", image=drawn(truth), bbox=(70.0, 20.0, 60.0, 160.0), height=HEIGHT
    )
    votes = edge_votes_for(query, SKELETON, 0.2)
    factors = votes(np.stack([truth, standing(0.0)]))
    assert factors[0] == 1.0 and 0.0 < factors[1] < 1.0
    assert edge_votes_for(query, SKELETON, 0.0) is None
    assert (
        edge_votes_for(SimpleNamespace(**{**vars(query), "foreground": "mask"}), SKELETON, 0.2)
        is None
    )
    # A side view's thighs alone (tud11) say too little.
    assert edge_votes_for(query, load_template("tud11"), 0.2) is None
