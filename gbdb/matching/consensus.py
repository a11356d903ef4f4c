"""One pose from the best few matches: the per-joint weighted geometric median of their joints.

The match cost ranks exemplars only moderately well: the exemplar whose deformed joints are
closest to the truth is typically not the top-ranked one but among the first few
(``../shared/CALIBRATION.md``: median rank 4). The median of the top ``k`` matches' joints
keeps what most of them agree on and drops a single wrong one. Weighing the match at rank
``r`` by ``decay ** r`` lets more members vote without the tail outvoting the head of the
ranking. The spread of the members around the estimate also says how sure it is.

The median is the geometric one (the point nearest to all members in summed distance), not
the median of each coordinate: members spread along a swinging limb pull the estimate along
it, whatever the limb's direction in the image.

A given silhouette bounds the estimate: a joint the members put outside it is moved to the
nearest silhouette pixel (``keep_inside``): the members overshoot a swinging foot or wrist
past the outline more often than they fall short of it.

Members may disagree about which side is which: a silhouette or an edge map looks much the
same from the front and from the back, and some data sets' sides are only consistent within
themselves (TUD's ``_a``/``_b``). Each member's joints are first put in the side assignment
closer to a reference, so that the median of a wrist is taken over wrists on one side of the
body, never half way between the two (on the tuning half of Leeds Sports Pose this took
0.6 px off the side-swap invariant error). The reference is the best match where sides are
only a data set's convention, and the members' own per-joint median where they are the
person's left and right.

A box query may also bring members of another kind (``extra``): exemplars whose boxes look
like the query's, their joints placed in its box (``gbdb.pipeline.appearance``); they vote
beside the matches, never as the best.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gbdb.matching.match import MatchResult
from gbdb.params import ConsensusParams
from gbdb.skeleton import Skeleton


@dataclass
class PoseEstimate:
    """The pose a ranking settles on.

    Attributes
    ----------
    joints : (J, 2) float, template order, NaN where no member placed the joint
    confidence : (J,) float in [0, 1]: the best match's own confidence in the joint times the
        members' agreement on it
    spread : (J,) float, weighted median distance in pixels of the members' joints to the
        estimate
    members : (exemplar id, mirrored) of the matches combined, best first, then the extra
        members
    weights : (len(members),) float, their votes
    edge_votes : (len(members),) float, the factors the photo's edges put on those votes
        (``gbdb.matching.limb_edges``; all 1 where the query takes none)
    sources : (len(members),) "match" for a full match, "appearance" for an extra member
    moved_inside : (J,) bool, joints moved into the query's silhouette (``keep_inside``)
    look_votes : (len(members), J) float, the factors the joints' looks in the photo put on
        each member's vote at each joint, in the member's own side assignment
        (``gbdb.matching.joint_looks``); None where the query takes none
    member_joints : (len(members), J, 2) float, the members' joints as combined (each member's
        sides turned to agree), NaN where a member did not place a joint
    joint_weights : (len(members), J) float, each member's vote at each joint as combined (its
        vote times its joint's look factor, following its sides), 0 where it placed none
    """

    joints: np.ndarray
    confidence: np.ndarray
    spread: np.ndarray
    members: list[tuple[int, bool]]
    weights: np.ndarray
    moved_inside: np.ndarray
    sources: list[str]
    edge_votes: np.ndarray
    look_votes: np.ndarray | None = None
    member_joints: np.ndarray | None = None
    joint_weights: np.ndarray | None = None


def align_sides(reference: np.ndarray, joints: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """``joints`` or their side-swapped version, whichever lies closer to ``reference``.

    Parameters
    ----------
    reference, joints : (J, 2) float, NaN allowed

    Returns
    -------
    (J, 2) float
    """
    return joints[skeleton.mirror_permutation()] if _swaps(reference, joints, skeleton) else joints


def _swaps(reference: np.ndarray, joints: np.ndarray, skeleton: Skeleton) -> bool:
    """Whether :func:`align_sides` would swap ``joints``' sides."""
    swapped = joints[skeleton.mirror_permutation()]
    d_same = np.nansum(np.linalg.norm(joints - reference, axis=1))
    d_swap = np.nansum(np.linalg.norm(swapped - reference, axis=1))
    return bool(d_swap < d_same)


def weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """The smallest value at which the weights of the values up to it reach half the total.

    With equal weights and an even count this is the lower of the two middle values, so the
    estimate is always a position some member proposed.

    Parameters
    ----------
    values, weights : (N,) float, N >= 1, weights > 0
    """
    order = np.argsort(values, kind="stable")
    cum = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cum, 0.5 * cum[-1])])


def weighted_geometric_median(
    points: np.ndarray, weights: np.ndarray, iterations: int = 100, tol: float = 1e-3
) -> np.ndarray:
    """The point minimising the weighted sum of Euclidean distances to ``points``.

    Weiszfeld's iteration, started at the per-coordinate weighted median, with Vardi and
    Zhang's step where the estimate sits on members (PNAS 97, 2000): it stays there when
    their weight outweighs the others' pull, which makes that point the minimum, and otherwise
    moves by a step damped by their weight, which keeps the sum decreasing. Unlike the
    per-coordinate median it does not depend on the image's axes: members either side of a
    limb's direction pull along it, not across.

    Parameters
    ----------
    points : (N, 2) float, N >= 1
    weights : (N,) float >= 0, not all zero
    iterations : int, most steps taken
    tol : float, the iteration stops once a step moves the estimate less than this (pixels)

    Returns
    -------
    (2,) float
    """
    keep = weights > 0
    points, weights = points[keep], weights[keep]
    x = np.array([weighted_median(points[:, 0], weights), weighted_median(points[:, 1], weights)])
    for _ in range(int(iterations)):
        dist = np.linalg.norm(points - x, axis=1)
        on = dist < 1e-9
        off = ~on
        if not off.any():
            break
        pull = weights[off] / dist[off]
        target = pull @ points[off] / pull.sum()
        step_to = target
        if on.any():
            # r: the size of the others' pull; eta: the weight sitting on the estimate.
            r = np.linalg.norm(pull @ (points[off] - x))
            eta = weights[on].sum()
            if r <= eta:
                break
            step_to = (1.0 - eta / r) * target + (eta / r) * x
        moved = np.linalg.norm(step_to - x)
        x = step_to
        if moved < tol:
            break
    return x


def combine(
    results: list[MatchResult],
    skeleton: Skeleton,
    k: int,
    height: float,
    decay: float = 1.0,
    spread_scale: float = ConsensusParams.spread_scale,
    extra: tuple[list[tuple[int, bool]], np.ndarray, float] | None = None,
    votes: Callable[[np.ndarray], np.ndarray] | None = None,
    joint_votes: Callable[[np.ndarray], np.ndarray] | None = None,
) -> PoseEstimate | None:
    """The per-joint weighted geometric median of the first ``k`` successful results (best first).

    Parameters
    ----------
    results : MatchResult, ranked best first (failed ones are skipped)
    skeleton : Skeleton
    k : how many to combine (1: the best match alone)
    height : the query person's height in pixels, for the agreement scale
    decay : the result at rank r (0 for the best) weighs ``decay ** r``; 1 for a plain median
    spread_scale : the members' spread, a fraction of ``height``, at which a joint's agreement
        factor is one half
    extra : (members, joints, weight): more members, their (K, J, 2) joints, and their total
        vote as a multiple of the results' total (shared equally among them)
    votes : given the (M, J, 2) joints of all members (best first, then the extra ones), a
        (M,) factor on each member's vote (``gbdb.matching.limb_edges``: how well its limbs
        lie along the photo's edges)
    joint_votes : likewise, a (M, J) factor on each member's vote at each joint
        (``gbdb.matching.joint_looks``: how much each joint looks like one in the photo)

    Returns
    -------
    PoseEstimate, or None when no result succeeded
    """
    ok = [r for r in results if r.ok and r.joints is not None][: max(1, int(k))]
    if not ok:
        return None
    best = ok[0]
    others = [r.joints for r in ok[1:]]
    weights = float(decay) ** np.arange(len(ok), dtype=np.float64)
    members = [(int(r.exemplar_id), bool(r.mirrored)) for r in ok]
    sources = ["match"] * len(ok)
    if extra is not None and len(extra[0]) and extra[2] > 0:
        more, more_joints, share = extra
        others += list(np.asarray(more_joints, np.float64))
        each = float(share) * weights.sum() / len(more)
        weights = np.concatenate([weights, np.full(len(more), each)])
        members += [(int(e), bool(m)) for e, m in more]
        sources += ["appearance"] * len(more)
    raw = np.stack([best.joints] + others)
    factors = np.ones(len(raw)) if votes is None else np.asarray(votes(raw), np.float64)
    weights = weights * factors
    looks = None if joint_votes is None else np.asarray(joint_votes(raw), np.float64)
    # (M, J) votes: a member's vote at each joint.
    per_joint = weights[:, None] * (np.ones(raw.shape[:2]) if looks is None else looks)
    if skeleton.true_sides:
        # Sides the exemplars' labels mean: the members' own vote, joint by joint, says which
        # side is which better than the best match alone (on the LSP tuning half the strict
        # error was 18.6 px against 19.1), and each member is then turned to agree with it.
        reference = _medians(raw, weights if looks is None else per_joint.mean(axis=1))[0]
    else:
        reference = best.joints
    swapped = [_swaps(reference, j, skeleton) for j in raw]
    perm = skeleton.mirror_permutation()
    stack = np.stack([j[perm] if s else j for j, s in zip(raw, swapped, strict=True)])
    # A member's joint votes follow its joints when its sides are swapped.
    per_joint = np.stack([v[perm] if s else v for v, s in zip(per_joint, swapped, strict=True)])
    # A member that placed no joint has no vote there (the medians skip it anyway; a picture
    # of the votes must not scale the others by it).
    per_joint = np.where(np.isfinite(stack).all(axis=2), per_joint, 0.0)
    joints, spread = _medians(stack, per_joint)
    n_joints = stack.shape[1]
    own = np.asarray(best.confidence, float) if best.confidence is not None else np.ones(n_joints)
    scale = spread_scale * max(float(height), 1.0)
    # One member has spread 0 and so agreement 1: its own confidence stands.
    agreement = np.where(np.isfinite(spread), 1.0 / (1.0 + np.nan_to_num(spread) / scale), 0.0)
    confidence = np.clip(own * agreement, 0.0, 1.0)
    return PoseEstimate(
        joints=joints,
        confidence=confidence,
        spread=spread,
        members=members,
        weights=weights,
        moved_inside=np.zeros(n_joints, bool),
        sources=sources,
        edge_votes=factors,
        look_votes=looks,
        member_joints=stack,
        joint_weights=per_joint,
    )


def _medians(stack: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each joint's weighted geometric median over the members that placed it, and the weighted
    median distance of those members to it.

    Parameters
    ----------
    stack : (M, J, 2) float, NaN where a member did not place a joint
    weights : (M,) float, or (M, J) for a weight per member and joint

    Returns
    -------
    joints : (J, 2) float, NaN where no member placed the joint
    spread : (J,) float, NaN likewise
    """
    placed = np.isfinite(stack).all(axis=2)
    n_joints = stack.shape[1]
    weights = np.asarray(weights, np.float64)
    if weights.ndim == 1:
        weights = np.repeat(weights[:, None], n_joints, axis=1)
    joints = np.full((n_joints, 2), np.nan)
    spread = np.full(n_joints, np.nan)
    for j in range(n_joints):
        pts, w = stack[placed[:, j], j], weights[placed[:, j], j]
        if len(pts) == 0:
            continue
        joints[j] = weighted_geometric_median(pts, w)
        spread[j] = weighted_median(np.linalg.norm(pts - joints[j], axis=1), w)
    return joints, spread


def keep_inside(joints: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joints outside a silhouette moved to the centre of its nearest pixel.

    A person's joints lie on the person, so a given silhouette bounds them: the members of a
    consensus overshoot a swinging wrist or foot past the outline more often than they fall
    short of it, and the outline is the better guess.

    Parameters
    ----------
    joints : (J, 2) float, pixels with the origin at the top-left pixel's corner, NaN allowed
    mask : (H, W) bool, not empty

    Returns
    -------
    joints : (J, 2) float
    moved : (J,) bool
    """
    out = np.array(joints, dtype=np.float64, copy=True)
    h, w = mask.shape
    placed = np.isfinite(out).all(axis=1)
    cols = np.floor(np.where(placed, out[:, 0], -1)).astype(np.int64)
    rows = np.floor(np.where(placed, out[:, 1], -1)).astype(np.int64)
    in_image = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    on = np.zeros(len(out), bool)
    on[in_image] = mask[rows[in_image], cols[in_image]]
    moved = placed & ~on
    if not moved.any() or not mask.any():
        return out, np.zeros(len(out), bool)
    ys, xs = np.nonzero(mask)
    centres = np.stack([xs + 0.5, ys + 0.5], axis=1)
    for j in np.flatnonzero(moved):
        out[j] = centres[np.argmin(((centres - out[j]) ** 2).sum(axis=1))]
    return out, moved
