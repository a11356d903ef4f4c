"""Chain-wise refinement with per-part rotation (Chen et al. 3.3.2), on synthetic figures.

The exemplar and the query are the same person in the same pose except one limb, turned about
its joint by a known angle, so the rotation the refinement should find and every joint's true
position are known by construction.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gbdb import synth
from gbdb.errors import InputError
from gbdb.features import extract_features, label_points, prepare_rotations, rotated_descriptors
from gbdb.features.mirror import mirror_descriptors
from gbdb.matching import iqp
from gbdb.matching import refine as R
from gbdb.matching.match import Exemplar, build_problem, match_exemplar
from gbdb.params import DEFAULT, Params, RefineParams, override
from gbdb.pipeline import prepare_query
from gbdb.skeleton import load_template, skeleton_from_dict

SKELETON = load_template("default14")
# The paper's transfer (each joint by its parts' similarity), with and without the guard.
PARTS = override(DEFAULT, match__transfer__method="parts")
UNGUARDED = override(
    DEFAULT, match__transfer__method="parts", match__transfer__deform_guard=math.inf
)
STEP = math.radians(DEFAULT.match.refine.rotation_step_deg)
#: A pose with the limbs apart (a three-quarter view), so each limb's edges are its own.
BASE = synth.Pose(
    torso=0.05,
    left_upper_arm=0.3,
    left_lower_arm=0.4,
    right_upper_arm=-0.3,
    right_lower_arm=0.3,
    left_thigh=0.3,
    left_shin=-0.3,
    right_thigh=-0.2,
    right_shin=-0.2,
    view=0.8,
)
#: The knee bends by this much more in the query than in the exemplar: within what the seeded
#: regions hold, and a turn so far that they lose the shin.
SHIN_TURN = math.radians(-30.0)
FAR_TURN = math.radians(-45.0)


def with_params(**kw) -> Params:
    return override(DEFAULT, **kw)


def make_exemplar(figure, tmp_path, skeleton=SKELETON, *, mirrored=False) -> Exemplar:
    """An exemplar as the loader would give it: features, point parts, its channel stack."""
    feats = extract_features(figure.image, figure.mask, role="exemplar", rng=0)
    parts = label_points(feats.xy, figure.part_masks, SKELETON).astype(np.int8)
    return Exemplar(
        id=1,
        skeleton=skeleton,
        joints=figure.joints.copy(),
        features=feats,
        point_parts=parts,
        height=figure.bbox[3],
        mirrored=mirrored,
        image_size=figure.mask.shape,
        rotations=lambda params: prepare_rotations(figure.image, figure.mask, params=params),
    )


def shin_pair(tmp, turn):
    """(exemplar, query, query figure): the query's left shin turned by ``turn``."""
    exemplar_fig = synth.render_figure(BASE, rng=1, height=220)
    query_pose = dataclasses.replace(BASE, left_shin=BASE.left_shin + turn)
    query_fig = synth.render_figure(query_pose, rng=1, height=220)
    query = prepare_query(query_fig.image, mask=query_fig.mask, params=DEFAULT)
    return make_exemplar(exemplar_fig, tmp), query, query_fig


@pytest.fixture(scope="module")
def turned_shin(tmp_path_factory):
    return shin_pair(tmp_path_factory.mktemp("refine"), SHIN_TURN)


def expected_rotation(pose_change: float, facing: int = 1) -> float:
    """The image rotation of a limb whose pose angle grows by ``pose_change``.

    Pose angles are measured from the downward vertical towards +x (for a figure facing +x);
    the refinement's angles turn +x towards +y, so a limb swinging towards +x turns by minus
    that angle.
    """
    return -facing * pose_change


def joint_error(result, figure, joint: str) -> float:
    k = SKELETON.joint_index(joint)
    return float(np.linalg.norm(result.joints[k] - figure.joints[k]))


def context_of(query, exemplar, params=DEFAULT) -> dict:
    """The context match_exemplar hands to its refine hook."""
    got = {}

    def grab(ctx):
        got.update(ctx)
        return ctx["labels"], ctx["cand"], {}, ctx["result"]

    match_exemplar(query, exemplar, params, refine=grab)
    return got


# -- the rotation of a turned limb -------------------------------------------------------------
def test_finds_the_turned_shin_and_its_joints(turned_shin):
    exemplar, query, truth = turned_shin
    # Without the deformation guard, which keeps joints near the whole-body alignment on real
    # data (test_guard_keeps_the_ankle_no_worse below).
    plain = match_exemplar(query, exemplar, UNGUARDED, refine=None)
    refined = match_exemplar(query, exemplar, UNGUARDED, refine=R.refine_chains)
    assert refined.ok and plain.ok
    want = expected_rotation(SHIN_TURN)
    got = refined.part_rotations["left_shin"]
    assert abs(math.remainder(got - want, 2 * math.pi)) <= STEP + 1e-9, math.degrees(got)
    # The unturned parts stay near zero.
    for name in ("torso", "left_thigh", "right_thigh", "right_shin"):
        assert abs(refined.part_rotations[name]) <= STEP + 1e-9, name
    # The ankle follows the shin only when the rotation is searched.
    before, after = (
        joint_error(plain, truth, "left_ankle"),
        joint_error(refined, truth, "left_ankle"),
    )
    assert after < 0.5 * before and after < 6.0, (before, after)


def test_the_guard_keeps_joints_near_the_whole_body_alignment(turned_shin):
    """A joint the parts would move past the guard keeps the whole-body position; the others
    are the parts' own. The turned shin's large (and here right) move is one it refuses: the
    trade-off measured on real data (``docs/decisions.md``)."""
    from gbdb.matching.match import whole_body_map

    exemplar, query, truth = turned_shin
    guarded = match_exemplar(query, exemplar, PARTS, refine=R.refine_chains)
    free = match_exemplar(query, exemplar, UNGUARDED, refine=R.refine_chains)
    assert guarded.part_rotations == free.part_rotations, "the guard leaves the search alone"
    base = whole_body_map(exemplar, query, free.src, free.dst)(exemplar.joints)
    limit = DEFAULT.match.transfer.deform_guard * query.height
    far = np.linalg.norm(free.joints - base, axis=1) > limit
    np.testing.assert_array_equal(guarded.guarded, far)
    np.testing.assert_allclose(guarded.joints[far], base[far])
    np.testing.assert_allclose(guarded.joints[~far], free.joints[~far])
    assert far[SKELETON.joint_index("left_ankle")], "the turned shin moves the ankle far"


def test_a_detected_box_is_guarded_by_its_own_limit(turned_shin):
    """A query whose box the person detector found is held by ``detected_deform_guard``
    instead: unlimited, the turned shin's ankle moves as the parts say; the same query from a
    user's box keeps the guard."""
    exemplar, query, _ = turned_shin
    params = override(PARTS, match__transfer__detected_deform_guard=math.inf)
    free = match_exemplar(query, exemplar, UNGUARDED, refine=R.refine_chains)
    users = match_exemplar(query, exemplar, params, refine=R.refine_chains)
    detected = dataclasses.replace(query, box_detected=True)
    found = match_exemplar(detected, exemplar, params, refine=R.refine_chains)
    ankle = SKELETON.joint_index("left_ankle")
    assert users.guarded[ankle] and not found.guarded.any()
    np.testing.assert_allclose(found.joints, free.joints)


def test_window_zero_does_not_find_the_rotation(turned_shin):
    exemplar, query, _ = turned_shin
    refined = match_exemplar(
        query, exemplar, with_params(match__refine__rotation_window_deg=0.0), refine=R.refine_chains
    )
    assert set(refined.part_rotations.values()) == {0.0}


@pytest.fixture(scope="module")
def far_turned_shin(tmp_path_factory):
    return shin_pair(tmp_path_factory.mktemp("refine_far"), FAR_TURN)


def test_articulated_regions_follow_a_limb_the_seeds_lose(far_turned_shin):
    # Turned 45 degrees the shin leaves its seeded regions; with the regions of the turned limb
    # (about the knee placed by the thigh's matches) the refinement follows it, and only with
    # the rotation searched (window 0, the control, keeps the ankle where it was).
    exemplar, query, truth = far_turned_shin
    plain = match_exemplar(query, exemplar, UNGUARDED, refine=None)
    params = with_params(
        match__refine__articulated=True,
        match__transfer__deform_guard=math.inf,
        match__transfer__method="parts",
    )
    refined = match_exemplar(query, exemplar, params, refine=R.refine_chains)
    want = expected_rotation(FAR_TURN)
    got = refined.part_rotations["left_shin"]
    assert abs(math.remainder(got - want, 2 * math.pi)) <= STEP + 1e-9, math.degrees(got)
    before, after = (
        joint_error(plain, truth, "left_ankle"),
        joint_error(refined, truth, "left_ankle"),
    )
    assert after < 0.2 * before and after < 5.0, (before, after)
    still = match_exemplar(
        query,
        exemplar,
        with_params(
            match__refine__articulated=True,
            match__refine__rotation_window_deg=0.0,
            match__transfer__deform_guard=math.inf,
            match__transfer__method="parts",
        ),
        refine=R.refine_chains,
    )
    assert set(still.part_rotations.values()) == {0.0}
    assert joint_error(still, truth, "left_ankle") > 0.5 * before


def test_chains_follow_the_template_not_names(turned_shin):
    exemplar, query, _ = turned_shin
    rename = {p.name: f"segment{k}" for k, p in enumerate(SKELETON.parts)}
    data = SKELETON.to_dict()
    data["name"] = "renamed"
    for p in data["parts"]:
        p["name"] = rename[p["name"]]
        p["parent"] = rename.get(p["parent"]) if p["parent"] else None
    data["part_pairs"] = [[rename[a], rename[b]] for a, b in data["part_pairs"]]
    renamed = dataclasses.replace(exemplar, skeleton=skeleton_from_dict(data))
    original = match_exemplar(query, exemplar, refine=R.refine_chains)
    other = match_exemplar(query, renamed, refine=R.refine_chains)
    assert other.part_rotations == {rename[k]: v for k, v in original.part_rotations.items()}
    np.testing.assert_allclose(other.joints, original.joints)
    assert other.cost == pytest.approx(original.cost)


def test_result_is_consistent_and_comparable(turned_shin):
    exemplar, query, _ = turned_shin
    ctx = context_of(query, exemplar)
    labels, cand, rotations, result, details = R.refine_details(ctx)
    n, m = ctx["cand"].shape
    assert labels.shape == (n,) and cand.shape == (n, m)
    assert np.all(cand[np.arange(n), labels] >= 0)
    np.testing.assert_array_equal(result.labels, labels)
    assert result.cost == pytest.approx(
        DEFAULT.match.iqp.alpha * result.match_cost
        + (1 - DEFAULT.match.iqp.alpha) * result.dist_cost
    )
    # Every part's points took candidates at its own angle, within the window of its parent's.
    for name, d in details.items():
        parent = SKELETON.part(name).parent
        if parent is None:
            assert d.theta == 0.0
        else:
            gap = math.remainder(d.theta - rotations[parent], 2 * math.pi)
            assert abs(gap) <= math.radians(DEFAULT.match.refine.rotation_window_deg) + 1e-9
        np.testing.assert_array_equal(cand[d.rows], d.cand)
        assert d.cost == min(d.trials.values())


def test_chain_cost_with_zero_angles_is_the_global_objective(turned_shin):
    # Refined and unrefined matches are ranked against each other: with every angle zero the
    # refinement's cost must be exactly the global IQP's.
    exemplar, query, _ = turned_shin
    ctx = context_of(query, exemplar)
    e_xy, q_xy, cand, labels = ctx["e_xy"], ctx["q_xy"], ctx["cand"], ctx["labels"]
    problem = build_problem(e_xy, q_xy, ctx["costs"], cand, DEFAULT)
    want = iqp.evaluate(problem, labels)
    rows = np.arange(len(labels))
    got = R.chain_cost(
        e_xy,
        q_xy[cand[rows, labels]],
        problem.unary[rows, labels],
        np.zeros(len(labels)),
        problem.edges,
        DEFAULT.match.iqp,
    )
    assert got.cost == pytest.approx(want.cost, rel=1e-9)
    assert got.dist_cost == pytest.approx(want.dist_cost, rel=1e-9)


def test_refinement_never_worsens_the_torso_objective(turned_shin):
    # The torso's IQP starts from the global labels, so its objective is at most theirs.
    exemplar, query, _ = turned_shin
    ctx = context_of(query, exemplar)
    *_, details = R.refine_details(ctx)
    torso = details["torso"]
    problem = R._part_problem(
        ctx["e_xy"][torso.rows],
        ctx["q_xy"],
        torso.cand,
        R._unary(ctx["costs"], torso.rows, torso.cand),
        R._local_edges(
            iqp.neighbour_graph(
                ctx["e_xy"], DEFAULT.match.iqp.n_neighbours, DEFAULT.match.iqp.neighbour_radius
            ),
            torso.rows,
            len(ctx["e_xy"]),
        ),
        None,
        0.0,
        DEFAULT.match.iqp,
    )
    assert torso.cost <= iqp.evaluate(problem, ctx["labels"][torso.rows]).cost + 1e-12


# -- pieces ------------------------------------------------------------------------------------
def test_trial_angles_window_and_wrap():
    mp = RefineParams(rotation_step_deg=15.0, rotation_window_deg=90.0)
    got = np.degrees(R.trial_angles(0.0, mp))
    assert got[0] == 0 and len(got) == 13
    assert sorted(np.round(got)) == list(range(-90, 91, 15))
    # Around 165 degrees the window wraps past 180 into negative angles, without repeats.
    got = np.round(np.degrees(R.trial_angles(math.radians(165), mp)))
    assert len(set(got)) == 13 and got.min() >= -180 and got.max() < 180
    assert {165, -180, -165, -105, 75} <= set(got)
    # A window of a full turn covers the circle once.
    assert len(R.trial_angles(0.0, RefineParams(rotation_window_deg=360.0))) == 24
    assert list(R.trial_angles(0.3, RefineParams(rotation_window_deg=0.0))) == [
        pytest.approx(math.radians(15))
    ]
    with pytest.raises(InputError, match="rotation_step_deg"):
        R.trial_angles(0.0, RefineParams(rotation_step_deg=0.0))


def test_mirrored_exemplar_reads_the_flipped_image(tmp_path):
    # A mirrored exemplar's points are flipped; the loader must build its stack from the flipped
    # image, so that theta = 0 gives the mirrored descriptors the matcher uses.
    from gbdb.demo import build_demo_database
    from gbdb.pipeline import ExemplarSource

    lib, _, _ = build_demo_database(tmp_path / "db", n=2)
    source = ExemplarSource(lib)
    exemplar_id = lib.list()[0].id
    exemplar = source.get(exemplar_id)
    mirrored = source.get(exemplar_id, mirrored=True)
    stack = R.exemplar_rotations(mirrored, DEFAULT)
    got = rotated_descriptors(stack, mirrored.features.xy, np.zeros(1))[0]
    want = mirror_descriptors(exemplar.features.descriptors)
    rel = np.linalg.norm(got - want) / np.linalg.norm(want)
    assert rel < 0.02
    unflipped = R.exemplar_rotations(exemplar, DEFAULT)
    wrong = rotated_descriptors(unflipped, mirrored.features.xy, np.zeros(1))[0]
    assert np.linalg.norm(wrong - want) / np.linalg.norm(want) > 10 * rel
    lib.db.dispose()


def test_exemplar_without_rotations_is_refused(turned_shin):
    exemplar, query, _ = turned_shin
    bare = dataclasses.replace(exemplar, rotations=None, id=77)
    with pytest.raises(InputError, match="exemplar 77"):
        match_exemplar(query, bare, refine=R.refine_chains)


def test_part_without_points_passes_its_parent_angle_on(turned_shin):
    exemplar, query, _ = turned_shin
    thigh = SKELETON.part_names.index("left_thigh")
    parts = exemplar.point_parts.copy()
    parts[parts == thigh] = -1
    ctx = context_of(query, dataclasses.replace(exemplar, point_parts=parts))
    labels, cand, rotations, result = R.refine_chains(ctx)
    assert "left_thigh" not in rotations
    # The shin's window is then centred on the torso's angle.
    assert abs(rotations["left_shin"]) <= math.radians(DEFAULT.match.refine.rotation_window_deg)
    assert np.isfinite(result.cost)
