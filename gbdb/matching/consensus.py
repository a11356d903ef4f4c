"""One pose from the best few matches: the per-joint median of their transferred joints.

The match cost ranks exemplars only moderately well: the exemplar whose deformed joints are
closest to the truth is typically not the top-ranked one but among the first few
(``../shared/CALIBRATION.md``: median rank 4). The median of the top ``k`` matches' joints,
per joint and coordinate, keeps what most of them agree on and drops a single wrong one; on
the tud-dev tuning split it took the mean error from 6.5 px (best match alone) to 5.1 px at
``k = 7``. The spread of the members around the median also says how sure the estimate is.

Exemplars whose left and right are only consistent within a data set (TUD's ``_a``/``_b``)
may disagree with the best match about which side is which; for such skeletons each member's
joints are first put in the side assignment closer to the best match's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gbdb.matching.match import MatchResult
from gbdb.skeleton import Skeleton

#: Spread (median distance of the members' joints to the median, a fraction of the person's
#: height) at which a joint's agreement factor is one half.
SPREAD_SCALE = 0.03


@dataclass
class PoseEstimate:
    """The pose a ranking settles on.

    Attributes
    ----------
    joints : (J, 2) float, template order, NaN where no member placed the joint
    confidence : (J,) float in [0, 1]: the best match's own confidence in the joint times the
        members' agreement on it
    spread : (J,) float, median distance in pixels of the members' joints to the estimate
    members : (exemplar id, mirrored) of the matches combined, best first
    """

    joints: np.ndarray
    confidence: np.ndarray
    spread: np.ndarray
    members: list[tuple[int, bool]] = field(default_factory=list)


def align_sides(reference: np.ndarray, joints: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """``joints`` or their side-swapped version, whichever lies closer to ``reference``.

    Parameters
    ----------
    reference, joints : (J, 2) float, NaN allowed

    Returns
    -------
    (J, 2) float
    """
    swapped = joints[skeleton.mirror_permutation()]
    d_same = np.nansum(np.linalg.norm(joints - reference, axis=1))
    d_swap = np.nansum(np.linalg.norm(swapped - reference, axis=1))
    return swapped if d_swap < d_same else joints


def combine(
    results: list[MatchResult], skeleton: Skeleton, k: int, height: float
) -> PoseEstimate | None:
    """The per-joint median of the first ``k`` successful results (sorted best first).

    Parameters
    ----------
    results : MatchResult, ranked best first (failed ones are skipped)
    skeleton : Skeleton
    k : how many to combine (1: the best match alone)
    height : the query person's height in pixels, for the agreement scale

    Returns
    -------
    PoseEstimate, or None when no result succeeded
    """
    ok = [r for r in results if r.ok and r.joints is not None][: max(1, int(k))]
    if not ok:
        return None
    best = ok[0]
    if skeleton.true_sides:
        # Real left and right: a member that disagrees about the side is outvoted, not turned.
        stack = np.stack([r.joints for r in ok])
    else:
        stack = np.stack(
            [best.joints] + [align_sides(best.joints, r.joints, skeleton) for r in ok[1:]]
        )
    placed = np.isfinite(stack).all(axis=2)
    n_joints = stack.shape[1]
    joints = np.full((n_joints, 2), np.nan)
    spread = np.full(n_joints, np.nan)
    for j in range(n_joints):
        pts = stack[placed[:, j], j]
        if len(pts) == 0:
            continue
        joints[j] = np.median(pts, axis=0)
        spread[j] = float(np.median(np.linalg.norm(pts - joints[j], axis=1)))
    own = np.asarray(best.confidence, float) if best.confidence is not None else np.ones(n_joints)
    scale = SPREAD_SCALE * max(float(height), 1.0)
    # One member has spread 0 and so agreement 1: its own confidence stands.
    agreement = np.where(np.isfinite(spread), 1.0 / (1.0 + np.nan_to_num(spread) / scale), 0.0)
    confidence = np.clip(own * agreement, 0.0, 1.0)
    return PoseEstimate(
        joints=joints,
        confidence=confidence,
        spread=spread,
        members=[(int(r.exemplar_id), bool(r.mirrored)) for r in ok],
    )
