"""Per-part deformation: similarity fits, RANSAC with planted outliers, joints by part."""

import math

import numpy as np
import pytest

from gbdb import synth
from gbdb.errors import InputError
from gbdb.matching import deform
from gbdb.matching.deform import Similarity
from gbdb.params import RansacParams
from gbdb.skeleton import load_template

SKELETON = load_template("default14")
PART = {name: k for k, name in enumerate(SKELETON.part_names)}


def test_similarity_apply_matrix_inverse():
    t = Similarity(scale=2.0, rotation=math.pi / 2, translation=(1.0, -3.0))
    # +x turns towards +y: (1, 0) -> (0, 2) -> (1, -1).
    np.testing.assert_allclose(t.apply(np.array([[1.0, 0.0]])), [[1.0, -1.0]], atol=1e-12)
    m = t.matrix
    assert m.shape == (2, 3)
    pts = np.random.default_rng(0).normal(size=(5, 2))
    np.testing.assert_allclose(t.apply(pts), pts @ m[:, :2].T + m[:, 2])
    np.testing.assert_allclose(t.inverse().apply(t.apply(pts)), pts, atol=1e-12)
    np.testing.assert_array_equal(Similarity.identity().apply(pts), pts)


@pytest.mark.parametrize("seed", range(5))
def test_fit_recovers_an_exact_similarity(seed):
    rng = np.random.default_rng(seed)
    truth = Similarity(
        float(rng.uniform(0.5, 2)), float(rng.uniform(-3, 3)), tuple(rng.normal(0, 50, 2))
    )
    src = rng.uniform(0, 100, size=(12, 2))
    fit = deform.fit_similarity(src, truth.apply(src))
    assert fit.scale == pytest.approx(truth.scale, rel=1e-10)
    assert math.remainder(fit.rotation - truth.rotation, 2 * math.pi) == pytest.approx(0, abs=1e-10)
    np.testing.assert_allclose(fit.translation, truth.translation, atol=1e-8)


def test_fit_matches_umeyama_svd_form():
    # Umeyama's SVD form, written out, agrees with the complex closed form on noisy data.
    rng = np.random.default_rng(3)
    src = rng.normal(size=(30, 2)) * 20
    dst = Similarity(1.3, 0.4, (5.0, 2.0)).apply(src) + rng.normal(size=(30, 2))
    mu_s, mu_d = src.mean(0), dst.mean(0)
    cov = (dst - mu_d).T @ (src - mu_s) / len(src)
    u, sv, vt = np.linalg.svd(cov)
    sign = np.diag([1.0, np.sign(np.linalg.det(u @ vt))])
    rot = u @ sign @ vt
    c = np.trace(np.diag(sv) @ sign) / ((src - mu_s) ** 2).sum(1).mean()
    expected = c * src @ rot.T + (mu_d - c * rot @ mu_s)
    fit = deform.fit_similarity(src, dst)
    np.testing.assert_allclose(fit.apply(src), expected, atol=1e-9)


def test_weighted_fit_ignores_zero_weights():
    rng = np.random.default_rng(4)
    src = rng.uniform(0, 100, size=(10, 2))
    truth = Similarity(1.2, 0.3, (4.0, 5.0))
    dst = truth.apply(src)
    dst[:3] += 40.0
    w = np.r_[np.zeros(3), np.ones(7)]
    np.testing.assert_allclose(deform.fit_similarity(src, dst, w).apply(src), truth.apply(src))


def test_fit_of_coincident_points_is_a_translation():
    fit = deform.fit_similarity(np.ones((3, 2)), np.full((3, 2), 4.0))
    assert fit.scale == 1.0 and fit.rotation == 0.0
    np.testing.assert_allclose(fit.translation, [3.0, 3.0])


def planted_matches(n=40, n_out=10, *, rng=0, noise=0.5):
    rng = np.random.default_rng(rng)
    truth = Similarity(1.1, 0.25, (30.0, -12.0))
    src = rng.uniform(0, 100, size=(n, 2))
    dst = truth.apply(src) + rng.normal(0, noise, size=(n, 2))
    outliers = np.zeros(n, dtype=bool)
    outliers[rng.choice(n, n_out, replace=False)] = True
    # Outliers land at least 15 px from where they belong.
    angle = rng.uniform(0, 2 * np.pi, n_out)
    dst[outliers] += rng.uniform(15, 60, (n_out, 1)) * np.c_[np.cos(angle), np.sin(angle)]
    return src, dst, outliers, truth


@pytest.mark.parametrize("seed", range(5))
def test_ransac_rejects_exactly_the_planted_outliers(seed):
    src, dst, outliers, truth = planted_matches(rng=seed)
    result = deform.ransac_similarity(src, dst, inlier_tol=4.0, rng=seed)
    assert result.ok
    np.testing.assert_array_equal(result.inliers, ~outliers)
    assert result.transform.scale == pytest.approx(truth.scale, rel=0.01)
    assert result.transform.rotation == pytest.approx(truth.rotation, abs=0.01)
    assert result.required_fraction == pytest.approx(0.7)  # 75 % inliers fail 0.8, pass 0.7


def test_ransac_relaxes_to_the_floor_then_fails():
    params = RansacParams(start_inliers=0.8, min_inliers=0.3, step=0.1)
    src, dst, outliers, _ = planted_matches(n=40, n_out=26, rng=1)  # 35 % inliers
    result = deform.ransac_similarity(src, dst, inlier_tol=4.0, params=params, rng=0)
    assert result.ok and result.required_fraction == pytest.approx(0.3)
    np.testing.assert_array_equal(result.inliers, ~outliers)
    src, dst, _, _ = planted_matches(n=40, n_out=32, rng=1)  # 20 % inliers
    result = deform.ransac_similarity(src, dst, inlier_tol=4.0, params=params, rng=0)
    assert not result.ok and result.transform is None
    assert not result.inliers.any()
    assert result.required_fraction == pytest.approx(0.3)


def test_ransac_is_deterministic_given_rng():
    src, dst, _, _ = planted_matches(n=30, n_out=12, rng=2, noise=2.0)
    a = deform.ransac_similarity(src, dst, inlier_tol=3.0, rng=7)
    b = deform.ransac_similarity(src, dst, inlier_tol=3.0, rng=7)
    assert a.transform == b.transform
    np.testing.assert_array_equal(a.inliers, b.inliers)


def test_ransac_with_too_few_points_fails():
    result = deform.ransac_similarity(np.zeros((2, 2)), np.ones((2, 2)), inlier_tol=1.0, rng=0)
    assert not result.ok
    same = np.zeros((5, 2))
    assert not deform.ransac_similarity(same, same, inlier_tol=1.0, rng=0).ok


def test_ransac_bad_input():
    with pytest.raises(InputError):
        deform.ransac_similarity(np.zeros((4, 2)), np.zeros((5, 2)), inlier_tol=1.0)
    with pytest.raises(InputError):
        deform.ransac_similarity(np.zeros((4, 2)), np.zeros((4, 2)), inlier_tol=0.0)
    with pytest.raises(InputError):
        deform.ransac_similarity(
            np.zeros((4, 2)),
            np.zeros((4, 2)),
            inlier_tol=1.0,
            params=RansacParams(min_inliers=0.9, start_inliers=0.8),
        )


# -- deform_joints on a synthetic person -------------------------------------------------------
def person_matches(transforms, *, rng=0, per_part=25, drop=(), outliers=0):
    """Points inside each part's mask moved by that part's transform (ground truth by
    construction), with optional outliers per part and parts left without points."""
    rng = np.random.default_rng(rng)
    fig = synth.render_figure(synth.walking_pose(0.3), background="plain", rng=0)
    src, dst, part_of, bad = [], [], [], []
    for name, mask in fig.part_masks.items():
        if name in drop:
            continue
        ys, xs = np.nonzero(mask)
        pick = rng.choice(len(xs), per_part, replace=False)
        p = np.c_[xs[pick], ys[pick]] + 0.5
        q = transforms.get(name, Similarity()).apply(p)
        wrong = np.zeros(per_part, dtype=bool)
        wrong[:outliers] = True
        q[wrong] += rng.uniform(20, 40, (outliers, 2)) * rng.choice([-1, 1], (outliers, 2))
        src.append(p)
        dst.append(q)
        part_of.append(np.full(per_part, PART[name]))
        bad.append(wrong)
    return fig, np.vstack(src), np.vstack(dst), np.concatenate(part_of), np.concatenate(bad)


def test_deform_moves_each_part_by_its_transform():
    shift = Similarity(1.0, 0.0, (8.0, -5.0))
    # Turn the left shin about the knee, so the knee stays where the thigh puts it.
    fig0 = synth.render_figure(synth.walking_pose(0.3), background="plain", rng=0)
    kz = complex(*fig0.joints[SKELETON.joint_index("left_knee")])
    turn = complex(math.cos(0.3), math.sin(0.3))
    t = kz - turn * kz
    transforms = {name: shift for name in SKELETON.part_names}
    shin = Similarity.from_complex(complex(math.cos(0.3), math.sin(0.3)), complex(8.0, -5.0) + t)
    transforms["left_shin"] = shin
    fig, src, dst, part_of, bad = person_matches(transforms, outliers=5)
    result = deform.deform_joints(
        SKELETON, fig.joints, part_of, src, dst, np.ones(len(src)), rng=0, tol=3.0
    )
    assert all(result.part_ok.values())
    np.testing.assert_array_equal(result.inliers, ~bad)
    expected = shift.apply(fig.joints)
    ankle = SKELETON.joint_index("left_ankle")
    expected[ankle] = shin.apply(fig.joints[ankle : ankle + 1])[0]
    np.testing.assert_allclose(result.joints, expected, atol=1e-6)
    # 20 of 25 points are inliers everywhere, at equal costs: confidence 0.8 * 1/2.
    np.testing.assert_allclose(result.confidence, 0.4)


def test_shared_joint_is_between_its_parts_predictions():
    thigh = Similarity(1.0, 0.0, (0.0, 0.0))
    shin = Similarity(1.0, 0.0, (10.0, 0.0))
    fig, src, dst, part_of, _ = person_matches({"left_thigh": thigh, "left_shin": shin})
    # Give the thigh 25 inliers and the shin 15 (10 of its points are pushed away).
    shin_points = np.flatnonzero(part_of == PART["left_shin"])
    dst[shin_points[:10]] += 50.0
    result = deform.deform_joints(
        SKELETON, fig.joints, part_of, src, dst, np.ones(len(src)), rng=0, tol=3.0
    )
    knee = SKELETON.joint_index("left_knee")
    from_thigh = thigh.apply(fig.joints[knee : knee + 1])[0]
    from_shin = shin.apply(fig.joints[knee : knee + 1])[0]
    got = result.joints[knee]
    # On the segment between the two predictions, at the inlier-weighted position 15/40.
    np.testing.assert_allclose(got, from_thigh + (15 / 40) * (from_shin - from_thigh), atol=1e-6)
    assert result.confidence[knee] < result.confidence[SKELETON.joint_index("left_hip")]


def test_part_with_too_few_points_takes_its_parents_transform():
    parent = Similarity(1.05, 0.1, (5.0, 3.0))
    transforms = {name: parent for name in SKELETON.part_names}
    transforms["left_lower_arm"] = Similarity(1.0, 0.0, (90.0, 90.0))  # no points to show it
    fig, src, dst, part_of, _ = person_matches(transforms, drop=("left_lower_arm",))
    lower = PART["left_lower_arm"]
    # Two stray points on the forearm: too few for a fit of its own.
    src = np.vstack([src, fig.joints[[3, 4]]])
    dst = np.vstack([dst, fig.joints[[3, 4]] + 70.0])
    part_of = np.r_[part_of, lower, lower]
    result = deform.deform_joints(
        SKELETON, fig.joints, part_of, src, dst, np.ones(len(src)), rng=0, tol=3.0
    )
    assert not result.part_ok["left_lower_arm"]
    assert result.part_transforms["left_lower_arm"] == result.part_transforms["left_upper_arm"]
    wrist = SKELETON.joint_index("left_wrist")
    np.testing.assert_allclose(result.joints[wrist], parent.apply(fig.joints[[wrist]])[0])
    assert result.confidence[wrist] == 0.0


def test_failed_root_falls_back_to_all_points():
    everywhere = Similarity(0.9, -0.2, (12.0, 4.0))
    transforms = {name: everywhere for name in SKELETON.part_names}
    fig, src, dst, part_of, _ = person_matches(transforms, drop=("torso",))
    result = deform.deform_joints(
        SKELETON, fig.joints, part_of, src, dst, np.ones(len(src)), rng=0, tol=3.0
    )
    assert not result.part_ok["torso"]
    neck = SKELETON.joint_index("neck")
    np.testing.assert_allclose(result.joints[neck], everywhere.apply(fig.joints[[neck]])[0])


def test_confidence_falls_with_match_cost():
    same = {name: Similarity() for name in SKELETON.part_names}
    fig, src, dst, part_of, _ = person_matches(same)
    costs = np.ones(len(src))
    costs[part_of == PART["right_thigh"]] = 3.0
    result = deform.deform_joints(SKELETON, fig.joints, part_of, src, dst, costs, rng=0, tol=3.0)
    conf = dict(zip(SKELETON.joints, result.confidence, strict=True))
    assert conf["left_hip"] == pytest.approx(0.5)  # torso and left thigh: cost at the median
    assert conf["neck"] == pytest.approx(0.5)
    assert 0 <= conf["right_knee"] < conf["left_knee"]
    assert np.all((result.confidence >= 0) & (result.confidence <= 1))


def test_nan_joints_stay_nan_and_default_tolerance():
    same = {name: Similarity() for name in SKELETON.part_names}
    fig, src, dst, part_of, _ = person_matches(same)
    joints = fig.joints.copy()
    joints[4] = np.nan
    result = deform.deform_joints(SKELETON, joints, part_of, src, dst, np.ones(len(src)), rng=0)
    assert np.isnan(result.joints[4]).all() and result.confidence[4] == 0
    np.testing.assert_allclose(np.delete(result.joints, 4, 0), np.delete(joints, 4, 0))
    assert result.tol == pytest.approx(deform.default_tolerance(dst))
    assert 3.0 < result.tol < 10.0  # a tenth of the person's scale, for a 200 px person


def test_deform_bad_input():
    same = {name: Similarity() for name in SKELETON.part_names}
    fig, src, dst, part_of, _ = person_matches(same)
    costs = np.ones(len(src))
    with pytest.raises(InputError):
        deform.deform_joints(SKELETON, fig.joints[:5], part_of, src, dst, costs)
    with pytest.raises(InputError):
        deform.deform_joints(SKELETON, fig.joints, part_of + 20, src, dst, costs)
    with pytest.raises(InputError):
        deform.deform_joints(SKELETON, fig.joints, part_of, src, dst, -costs)
    with pytest.raises(InputError):
        deform.deform_joints(SKELETON, fig.joints, part_of, src, dst[:-1], costs)


def test_recovers_the_joints_of_another_pose():
    # Exemplar and query are the same synthetic person at two walking phases. Each part's true
    # motion is the similarity through its own joints, so points sampled inside the exemplar's
    # parts land exactly where that part moved; a fifth of them are then made outliers.
    rng = np.random.default_rng(5)
    exemplar = synth.render_figure(synth.walking_pose(0.1), background="plain", rng=1)
    query = synth.render_figure(synth.walking_pose(0.35), background="plain", rng=2)
    src, dst, part_of = [], [], []
    for k, part in enumerate(SKELETON.parts):
        idx = [SKELETON.joint_index(j) for j in part.joints]
        motion = deform.fit_similarity(exemplar.joints[idx], query.joints[idx])
        ys, xs = np.nonzero(exemplar.part_masks[part.name])
        pick = rng.choice(len(xs), 30, replace=False)
        p = np.c_[xs[pick], ys[pick]] + 0.5
        src.append(p)
        dst.append(motion.apply(p))
        part_of.append(np.full(30, k))
    src, dst, part_of = np.vstack(src), np.vstack(dst), np.concatenate(part_of)
    outliers = rng.uniform(size=len(src)) < 0.2
    dst[outliers] += rng.uniform(15, 40, (outliers.sum(), 1)) * rng.choice(
        [-1, 1], (outliers.sum(), 2)
    )
    result = deform.deform_joints(
        SKELETON, exemplar.joints, part_of, src, dst, np.ones(len(src)), rng=0, tol=2.0
    )
    assert all(result.part_ok.values())
    np.testing.assert_array_equal(result.inliers, ~outliers)
    # The torso keeps its lean through the cycle, so every part's motion is rigid and the
    # inliers pin each joint exactly, shared ones included.
    np.testing.assert_allclose(result.joints, query.joints, atol=1e-6)
    assert np.all(result.confidence == pytest.approx(0.5 * (1 - outliers.mean()), abs=0.15))


def test_local_joints_follow_their_neighbourhood_and_are_held_otherwise():
    from gbdb.matching.match import local_joints

    rng = np.random.default_rng(0)
    joints = np.array([[50.0, 50.0], [150.0, 50.0], [50.0, 150.0], [np.nan, np.nan]])
    base = joints + 10.0  # the whole-body alignment: a shift
    src = np.vstack(
        [
            joints[0] + rng.normal(0, 3, (8, 2)),  # moved by (5, -3) beyond the shift
            joints[1] + rng.normal(0, 3, (2, 2)),  # too few matches
            joints[2] + rng.normal(0, 3, (8, 2)),  # moved too far
        ]
    )
    base_of_src = src + 10.0
    dst = base_of_src.copy()
    dst[:8] += (5.0, -3.0)
    dst[10:] += (40.0, 0.0)
    inliers = np.ones(len(src), bool)
    out, held = local_joints(joints, base, src, dst, base_of_src, inliers, radius=15, limit=20)
    np.testing.assert_allclose(out[0], base[0] + (5.0, -3.0))
    np.testing.assert_allclose(out[1:3], base[1:3])
    assert held.tolist() == [False, True, True, True]
    assert np.isnan(out[3]).all()
    # outliers do not count
    out2, held2 = local_joints(
        joints, base, src, dst, base_of_src, np.zeros(len(src), bool), radius=15, limit=20
    )
    assert held2.all()
    np.testing.assert_allclose(out2[:3], base[:3])
