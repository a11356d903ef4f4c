"""The joints' looks: window features, the learnt models, their votes, and the consensus
weighing each member joint by joint."""

from __future__ import annotations

import numpy as np
import pytest

from gbdb.errors import InputError
from gbdb.matching import joint_looks as jl
from gbdb.matching.consensus import combine
from gbdb.matching.match import MatchResult
from gbdb.skeleton import load_template

SKELETON = load_template("parse14")
J = len(SKELETON.joints)
WRIST = SKELETON.joints.index("right_wrist")


def test_window_features_have_the_documented_size_and_see_orientation():
    grey = np.zeros((120, 120), np.float32)
    grey[:, 60:] = 255.0  # one vertical edge at x = 60
    feats = jl.window_features(grey, np.array([[60.0, 60.0], [20.0, 60.0], [np.nan, 1.0]]), 100)
    assert feats.shape == (3, jl.feature_size()) and feats.dtype == np.float32
    assert feats[0].sum() > 0
    # Far from the edge, and a point not placed: nothing.
    assert feats[1].sum() == 0 and feats[2].sum() == 0
    # Turned a quarter, the edge fills other bins.
    turned = jl.window_features(np.ascontiguousarray(grey.T), np.array([[60.0, 60.0]]), 100)
    assert not np.allclose(turned[0], feats[0])


def marked_photo(rng, wrist_xy, size=(100, 80)):
    """A cluttered photo with a bright ring where the right wrist is: the one thing that
    tells a wrist from anywhere else."""
    h, w = size
    image = rng.integers(60, 120, (h, w, 3)).astype(np.uint8)
    yy, xx = np.mgrid[:h, :w]
    r = np.hypot(xx + 0.5 - wrist_xy[0], yy + 0.5 - wrist_xy[1])
    image[(r > 3) & (r < 6)] = 250
    return image


def random_pose(rng, box):
    x, y, bw, bh = box
    return np.stack([rng.uniform(x, x + bw, J), rng.uniform(y, y + bh, J)], axis=1)


def ring_models(rng, box, n=30):
    """Models learnt from ``n`` cluttered photos, each with a ring at its right wrist."""
    images, poses = [], []
    for _ in range(n):
        pose = random_pose(rng, box)
        images.append(marked_photo(rng, pose[WRIST]))
        poses.append(pose)
    return jl.learn_joint_looks(images, poses, [box] * n, SKELETON)


def test_a_learnt_model_scores_the_labelled_joint_above_wrong_places():
    rng = np.random.default_rng(0)
    box = (10.0, 10.0, 60.0, 80.0)
    looks = ring_models(rng, box)
    assert looks.weights.shape == (J, jl.feature_size())
    # A new photo: the member whose wrist is on the ring scores best there.
    truth = random_pose(rng, box)
    photo = marked_photo(rng, truth[WRIST])
    members = np.stack([truth] + [random_pose(rng, box) for _ in range(5)])
    members[1:, WRIST] = truth[WRIST] + rng.uniform(15, 25, (5, 2)) * rng.choice([-1, 1], (5, 2))
    scores = looks.scores(photo, members, box[3])
    assert scores.shape == (6, J)
    assert np.argmax(scores[:, WRIST]) == 0
    votes = jl.look_votes(scores, scale=2.0)
    assert votes[0, WRIST] == 1.0 and (votes[1:, WRIST] < 0.5).all()


def test_a_small_librarys_models_tolerate_a_joint_placed_a_little_off(monkeypatch):
    box = (10.0, 10.0, 60.0, 80.0)
    rng = np.random.default_rng(3)
    truth = random_pose(rng, box)
    photo = marked_photo(rng, truth[WRIST])
    near = truth.copy()
    near[WRIST, 0] += jl.SHIFT * box[3]  # 1.6 px right of the ring's centre
    far = truth.copy()
    far[WRIST] += 20.0
    members = np.stack([truth, near, far])

    def losses(augment_below):
        monkeypatch.setattr(jl, "AUGMENT_BELOW", augment_below)
        scores = ring_models(np.random.default_rng(0), box).scores(photo, members, box[3])
        s = scores[:, WRIST]
        return s[0] - s[1], s[0] - s[2]

    near_plain, _ = losses(0)
    near_augmented, far_augmented = losses(1000)
    # Taught with shifted windows, a member a pixel or two off loses far less of its score...
    assert near_augmented < 0.5 * near_plain
    # ... and still much less than one on the wrong place, which loses most of its vote.
    assert near_augmented < 0.5 * far_augmented and far_augmented > 2.0


def test_the_models_survive_a_round_trip_and_refuse_another_format():
    rng = np.random.default_rng(1)
    looks = jl.JointLooks(
        rng.normal(size=(J, jl.feature_size())).astype(np.float32),
        rng.normal(size=J).astype(np.float32),
    )
    back = jl.JointLooks.from_bytes(looks.to_bytes())
    np.testing.assert_array_equal(back.weights, looks.weights)
    np.testing.assert_array_equal(back.biases, looks.biases)
    assert jl.JointLooks.from_bytes(b"not a model") is None
    data = looks.to_bytes()
    # A file cut short or emptied (a full disk, a killed copy) is no models, not a crash.
    assert jl.JointLooks.from_bytes(data[: len(data) // 2]) is None
    assert jl.JointLooks.from_bytes(b"") is None
    other = jl.JointLooks(looks.weights[:, :10], looks.biases)
    assert jl.JointLooks.from_bytes(other.to_bytes()) is None


def test_scores_refuse_poses_of_another_template_and_leave_unplaced_joints_out():
    looks = jl.JointLooks(np.zeros((J, jl.feature_size()), np.float32), np.zeros(J, np.float32))
    image = np.zeros((50, 50, 3), np.uint8)
    with pytest.raises(InputError):
        looks.scores(image, np.zeros((2, J - 1, 2)), 40.0)
    poses = np.full((2, J, 2), 20.0)
    poses[1, 3] = np.nan
    scores = looks.scores(image, poses, 40.0)
    assert np.isnan(scores[1, 3]) and np.isfinite(scores[0]).all()
    assert jl.look_votes(scores, 2.0)[1, 3] == 1.0


def test_fewer_than_two_exemplars_teach_nothing():
    with pytest.raises(InputError):
        jl.learn_joint_looks(
            [np.zeros((20, 20, 3), np.uint8)], [np.zeros((J, 2))], [(0, 0, 10, 10)], SKELETON
        )


def result(joints, eid):
    return MatchResult(
        exemplar_id=eid, ok=True, joints=np.asarray(joints, float), confidence=np.full(J, 0.5)
    )


def test_joint_votes_choose_members_joint_by_joint():
    base = np.stack([np.arange(J, dtype=float) * 10, np.full(J, 50.0)], axis=1)
    # Three members agree at (base); one is off by 30 px at every joint.
    members = [base, base + [0.0, 1.0], base + [0.0, 2.0], base + [30.0, 0.0]]
    results = [result(m, i) for i, m in enumerate(members)]
    plain = combine(results, SKELETON, k=4, height=100)
    np.testing.assert_allclose(plain.joints[WRIST], base[WRIST] + [0, 1], atol=0.5)

    def votes(raw):
        v = np.full(raw.shape[:2], 1.0)
        v[:3, WRIST] = 0.01  # the photo says the lone member has the wrist right
        return v

    judged = combine(results, SKELETON, k=4, height=100, joint_votes=votes)
    np.testing.assert_allclose(judged.joints[WRIST], members[3][WRIST], atol=0.5)
    others = [j for j in range(J) if j != WRIST]
    np.testing.assert_allclose(judged.joints[others], plain.joints[others])
    assert judged.look_votes.shape == (4, J) and plain.look_votes is None


def test_a_members_joint_votes_follow_its_sides_when_they_are_swapped():
    perm = SKELETON.mirror_permutation()
    left = SKELETON.joints.index("left_wrist")
    rng = np.random.default_rng(2)
    base = rng.uniform(0, 100, (J, 2))
    near = base.copy()
    near[WRIST] = base[WRIST] + [40.0, 0.0]
    results = [result(base, 0), result(base + 0.5, 1), result(near[perm], 2)]

    def votes(raw):
        # In member 2's own labels its right wrist is what aligns with the others' left one,
        # so the vote on member 2's *left* wrist is the one that must move the right wrist.
        v = np.ones(raw.shape[:2])
        v[:2, WRIST] = 0.01
        v[2] = 0.01
        v[2, left] = 1.0
        return v

    got = combine(results, SKELETON, k=3, height=100, joint_votes=votes)
    np.testing.assert_allclose(got.joints[WRIST], near[WRIST], atol=1e-6)


def test_the_mirror_images_teach_the_other_sides_joint():
    # Rings only ever at the right wrist; the mirror images put them at the left one.
    rng = np.random.default_rng(3)
    left = SKELETON.joints.index("left_wrist")
    box = (10.0, 10.0, 60.0, 80.0)
    looks = ring_models(rng, box)
    ring = np.array([35.0, 50.0])
    photo = marked_photo(rng, ring)
    members = np.stack([random_pose(rng, box) for _ in range(6)])
    members[:, left] = ring + rng.uniform(15, 25, (6, 2)) * rng.choice([-1, 1], (6, 2))
    members[0, left] = ring
    assert np.argmax(looks.scores(photo, members, box[3])[:, left]) == 0
