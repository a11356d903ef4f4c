"""The estimate combined from the best matches, and the silhouette bound on it."""

from __future__ import annotations

import numpy as np
import pytest

from gbdb.matching.consensus import (
    combine,
    keep_inside,
    weighted_geometric_median,
    weighted_median,
)
from gbdb.matching.match import MatchResult
from gbdb.skeleton import load_template

SKELETON = load_template("default14")
N_JOINTS = len(SKELETON.joints)


def result(joints: np.ndarray, exemplar_id: int, ok: bool = True) -> MatchResult:
    return MatchResult(
        exemplar_id=exemplar_id,
        ok=ok,
        joints=np.asarray(joints, float),
        confidence=np.full(N_JOINTS, 0.5),
    )


def pose(x: float, y: float = 0.0) -> np.ndarray:
    """Every joint at (x + joint index, y): members differ by a shift only."""
    return np.stack([x + np.arange(N_JOINTS, dtype=float), np.full(N_JOINTS, y)], axis=1)


def test_weighted_median_is_a_proposed_value():
    assert weighted_median(np.array([3.0, 1.0, 2.0]), np.ones(3)) == 2.0
    # an even count with equal weights takes the lower middle value, not an average
    assert weighted_median(np.array([4.0, 1.0, 3.0, 2.0]), np.ones(4)) == 2.0
    # one heavy vote outweighs the others together
    assert weighted_median(np.array([10.0, 0.0, 1.0, 2.0]), np.array([4.0, 1, 1, 1])) == 10.0


def test_the_geometric_median_turns_with_the_members():
    """Unlike the median of each coordinate, the estimate does not depend on the image's axes:
    turn the members and it turns with them."""
    pts = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [7.0, 9.0]])
    w = np.array([1.0, 1.0, 1.0, 0.5])
    turn = np.radians(30.0)
    rot = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    est = weighted_geometric_median(pts, w)
    np.testing.assert_allclose(weighted_geometric_median(pts @ rot.T, w), rot @ est, atol=0.05)

    def per_axis(p):
        return np.array([weighted_median(p[:, 0], w), weighted_median(p[:, 1], w)])

    assert np.linalg.norm(per_axis(pts @ rot.T) - rot @ per_axis(pts)) > 1.0

    # it is the point of least summed distance
    def cost(x):
        return (w * np.linalg.norm(pts - x, axis=1)).sum()

    for step in ([0.3, 0.0], [0.0, 0.3], [-0.3, 0.0], [0.0, -0.3]):
        assert cost(est) <= cost(est + np.array(step))


def test_a_member_outweighing_the_others_is_the_estimate_exactly():
    pts = np.array([[5.0, 5.0], [0.0, 0.0], [10.0, 1.0]])
    np.testing.assert_array_equal(weighted_geometric_median(pts, np.array([3.0, 1, 1])), [5, 5])


def test_combine_takes_the_geometric_median_of_each_joint():
    offsets = [np.array([0.0, 0.0]), np.array([10.0, 0.0]), np.array([0.0, 10.0])]
    members = [result(pose(0) + d, i + 1) for i, d in enumerate(offsets)]
    est = combine(members, SKELETON, k=3, height=200.0)
    corner = np.array([0.0, 0.0])
    fermat = weighted_geometric_median(np.stack(offsets), np.ones(3))
    # each coordinate's median would be the corner; the least summed distance is inside
    assert np.linalg.norm(fermat - corner) > 2.0
    np.testing.assert_allclose(est.joints - pose(0), np.tile(fermat, (N_JOINTS, 1)), atol=1e-6)


def test_plain_median_drops_one_wrong_member():
    members = [result(pose(0), 1), result(pose(100), 2), result(pose(1), 3)]
    est = combine(members, SKELETON, k=3, height=200.0)
    np.testing.assert_allclose(est.joints, pose(1))
    assert est.members == [(1, False), (2, False), (3, False)]


def test_decay_gives_the_best_ranked_members_more_say():
    # ranks 0 and 1 agree at x = 0; ranks 2-4 agree at x = 50
    members = [result(pose(0), 1), result(pose(0), 2)] + [result(pose(50), i) for i in range(3, 6)]
    plain = combine(members, SKELETON, k=5, height=200.0, decay=1.0)
    np.testing.assert_allclose(plain.joints, pose(50))
    weighted = combine(members, SKELETON, k=5, height=200.0, decay=0.5)
    # weights 1, 0.5 against 0.25 + 0.125 + 0.0625
    np.testing.assert_allclose(weighted.joints, pose(0))
    np.testing.assert_allclose(weighted.weights, 0.5 ** np.arange(5))


def test_only_the_first_k_successful_results_vote():
    members = [result(pose(0), 1), result(pose(0), 2, ok=False), result(pose(9), 3)]
    members += [result(pose(9), 4)]
    est = combine(members, SKELETON, k=2, height=200.0)
    # the failed match is skipped; of (0, 9) the lower middle value is the best match's
    assert est.members == [(1, False), (3, False)]
    np.testing.assert_allclose(est.joints, pose(0))
    assert combine([result(pose(0), 1, ok=False)], SKELETON, k=3, height=200.0) is None


def test_agreement_lowers_the_confidence():
    tight = combine([result(pose(0), i) for i in range(3)], SKELETON, k=3, height=200.0)
    loose = combine(
        [result(pose(0), 1), result(pose(30), 2), result(pose(-30), 3)],
        SKELETON,
        k=3,
        height=200.0,
    )
    np.testing.assert_allclose(tight.confidence, 0.5)
    assert np.all(loose.confidence < 0.3)


def test_a_joint_no_member_placed_stays_missing():
    a, b = pose(0), pose(2)
    a[4] = b[4] = np.nan
    est = combine([result(a, 1), result(b, 2)], SKELETON, k=2, height=200.0)
    assert np.isnan(est.joints[4]).all() and est.confidence[4] == 0
    assert np.isfinite(np.delete(est.joints, 4, axis=0)).all()


def test_keep_inside_moves_only_joints_off_the_silhouette():
    mask = np.zeros((40, 30), bool)
    mask[10:30, 5:15] = True  # pixels x 5..14, y 10..29
    joints = np.array(
        [
            [8.2, 12.7],  # inside: untouched
            [20.0, 20.2],  # right of the silhouette: to the nearest pixel's centre
            [-3.0, 2.0],  # outside the image, above-left
            [np.nan, np.nan],  # missing stays missing
            [14.99, 29.99],  # inside the last pixel
        ]
    )
    out, moved = keep_inside(joints, mask)
    assert moved.tolist() == [False, True, True, False, False]
    np.testing.assert_allclose(out[0], joints[0])
    np.testing.assert_allclose(out[1], [14.5, 20.5])
    np.testing.assert_allclose(out[2], [5.5, 10.5])
    assert np.isnan(out[3]).all()
    np.testing.assert_allclose(out[4], joints[4])
    # the input is not changed in place
    assert joints[1, 0] == 20.0


@pytest.mark.parametrize("empty", [True, False])
def test_keep_inside_with_a_full_or_empty_mask_moves_nothing(empty):
    mask = np.zeros((5, 5), bool) if empty else np.ones((5, 5), bool)
    out, moved = keep_inside(np.array([[2.0, 2.0]]), mask)
    assert not moved.any() and out.tolist() == [[2.0, 2.0]]


def test_a_ranking_keeps_its_estimate_inside_a_given_silhouette(tmp_path):
    import cv2

    from gbdb.demo import build_demo_database
    from gbdb.params import DEFAULT, override
    from gbdb.pipeline import Matcher, prepare_query

    lib, _, held_out = build_demo_database(tmp_path / "db", n=4)
    # A silhouette thinned so that the limbs' ends fall outside it.
    thin = cv2.erode(held_out.mask.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    params = override(DEFAULT, match__ranking__prefilter_top_k=4)
    query = prepare_query(held_out.image, mask=thin, params=params, rng=0)
    ids = [i.id for i in lib.list()]
    with Matcher(lib, params, workers=1) as matcher:
        ranking = matcher.rank(query, ids, lib.skeleton(lib.list()[0].template), seed=0)
    est = ranking.estimate
    mp = matcher.params.match
    free = combine(ranking.results, SKELETON, mp.consensus.k, query.height, mp.consensus.decay)
    cols, rows = np.floor(est.joints).astype(int).T
    assert thin[rows, cols].all()
    outside = ~thin[
        np.floor(free.joints[:, 1]).astype(int), np.floor(free.joints[:, 0]).astype(int)
    ]
    assert outside.any(), "the thinned silhouette should cut off some joint"
    assert est.moved_inside.tolist() == outside.tolist()
    np.testing.assert_allclose(est.joints[~outside], free.joints[~outside])
    lib.db.dispose()


def test_members_are_turned_to_agree_on_the_sides_before_the_median():
    """A member that took the person's left wrist for the right (a silhouette looks the same
    from the front and the back) is turned, so each median is taken over one side's joints."""
    perm = SKELETON.mirror_permutation()
    assert SKELETON.true_sides
    rng = np.random.default_rng(3)
    truth = rng.uniform(0, 100, (N_JOINTS, 2))
    swapped = truth[perm]
    # Real sides: the members' own majority decides, even against the best match.
    members = [result(swapped, 1), result(truth, 2), result(truth + 0.5, 3), result(swapped, 4)]
    members.append(result(truth - 0.5, 5))
    est = combine(members, SKELETON, 5, 100.0)
    assert np.abs(est.joints - truth).max() <= 0.75
    # Without the turn, the median of a joint would mix both sides' positions.
    tud = load_template("tud13")
    assert not tud.true_sides
    n = len(tud.joints)
    base = rng.uniform(0, 100, (n, 2))
    other = base[tud.mirror_permutation()]

    def tud_result(j, eid):
        return MatchResult(exemplar_id=eid, ok=True, joints=j, confidence=np.full(n, 0.5))

    # A data set's convention: the best match's sides stand.
    est = combine([tud_result(base, 1), tud_result(other, 2), tud_result(other, 3)], tud, 3, 100.0)
    np.testing.assert_allclose(est.joints, base, atol=1e-6)


def test_extra_members_vote_beside_the_matches_with_their_share():
    matches = [result(pose(0.0), 1), result(pose(0.0), 2)]
    far = np.stack([pose(40.0)] * 4)
    extra = ([(7, False), (8, True), (9, False), (10, False)], far, 1.0)
    est = combine(matches, SKELETON, 2, 100.0, decay=1.0, extra=extra)
    assert est.sources == ["match", "match"] + ["appearance"] * 4
    assert est.members[2:] == extra[0]
    # Together the extra members weigh what the matches weigh, shared equally.
    np.testing.assert_allclose(est.weights, [1.0, 1.0, 0.5, 0.5, 0.5, 0.5])
    # Half the vote at each place: the estimate lies at one of them or between, not beyond.
    assert np.all((est.joints[:, 0] >= -1e-6) & (est.joints[:, 0] <= pose(40.0)[:, 0] + 1e-6))
    heavier = combine(matches, SKELETON, 2, 100.0, decay=1.0, extra=(extra[0], far, 3.0))
    np.testing.assert_allclose(heavier.joints, pose(40.0), atol=1e-3)
    none = combine(matches, SKELETON, 2, 100.0, decay=1.0, extra=(extra[0], far, 0.0))
    np.testing.assert_allclose(none.joints, pose(0.0))
    assert none.sources == ["match", "match"]
