"""Every tunable of gbdb, as frozen dataclasses.

The descriptor settings (:class:`DescriptorParams` and :class:`SamplingParams`) are hashed into a
short stable name, :func:`descriptor_hash`, stored with every descriptor file, so that a change of
settings is detected (``gbdb reindex``) instead of silently mixing descriptors. The matcher's
settings (:class:`MatchParams`) are not part of that hash: they are used at match time only.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field

#: Version of the descriptor computation itself; bump it when the code changes what it computes
#: for the same parameters, so stored descriptors are recomputed.
DESCRIPTOR_CODE_VERSION = 1


@dataclass(frozen=True)
class DescriptorParams:
    """Geometric blur descriptor settings (section 3.1 of Chen et al., after Berg et al. 2005).

    Lengths are in pixels of the *normalised* person, whose scale (square root of the silhouette's
    area) is ``reference_scale`` pixels; see ``gbdb.features.channels``.
    """

    #: Orientations of the gradient channels, in degrees.
    channel_angles_deg: tuple[float, ...] = (0.0, 45.0, 90.0, 135.0)
    #: Gain of the sigmoid tanh(gain * v) that compresses the absolute channel responses v
    #: (v: directional derivative of the [0, 1] grey level per normalised pixel).
    sigmoid_gain: float = 16.0
    #: Keep only oriented edges after non-maximum suppression (Berg's sparse signal) or the dense
    #: channel.
    sparse: bool = False
    #: Gradient threshold (Canny, 8-bit grey levels) of the sparse variant's non-maximum suppressed
    #: edges; low, since the sigmoid already discounts weak edges.
    sparse_threshold: float = 10.0
    #: Take the absolute value of the oriented response (off only for the contrast control in the
    #: tests: signed channels cannot be steered over a half turn).
    absolute: bool = True
    #: Spatially varying blur: sigma(r) = gb_alpha * r + gb_beta, r in normalised pixels.
    gb_alpha: float = 0.5
    gb_beta: float = 1.0
    #: Orientations sampled around each point and logarithmically spaced radii.
    n_orientations: int = 12
    n_radii: int = 4
    #: Inner and outer radius as fractions of the person's scale (sqrt of silhouette area, about
    #: 0.38 of the height of a standing person: 0.5 is about a fifth of the height).
    radius_min: float = 0.05
    radius_max: float = 0.5
    #: Person scale: the image is resized so that sqrt(silhouette area) equals this many pixels,
    #: which makes descriptors independent of the person's size and of rotation.
    reference_scale: float = 64.0
    #: Margin around the foreground's box, as a fraction of the person's scale. Channels are zero
    #: outside the (dilated) foreground, so cropping is exact once the margin covers the outer
    #: radius plus the blur there.
    crop_margin: float = 0.9
    #: Whether scale normalisation is on (off only for controls in tests: radii are then
    #: ``radius * reference_scale`` pixels of the original image whatever the person's size).
    normalise_scale: bool = True
    #: Without a foreground mask or an explicit scale, the person is taken to fill the height of
    #: the image (or of the given box), with scale = height_to_scale * height.
    height_to_scale: float = 0.38


@dataclass(frozen=True)
class SamplingParams:
    """Where descriptors are computed: points along the Canny edges of the foreground."""

    n_exemplar_points: int = 250
    #: Queries get query_density times as many points as exemplars.
    query_density: float = 2.5
    #: Size of the initialiser subset P0 (section 3.3.1).
    n_initial_points: int = 100
    #: Canny hysteresis thresholds on the normalised 8-bit grey image.
    canny_low: float = 50.0
    canny_high: float = 150.0
    #: Dilation of the silhouette (pixels of the normalised person) so its outline's edges count,
    #: both for sampling and for the channels' support.
    mask_dilation: int = 3
    #: Sample points are at least this far apart (pixels of the normalised person); fewer points
    #: than asked for come back when the edges are too short.
    min_distance: float = 1.0


@dataclass(frozen=True)
class MatchParams:
    """Matcher settings (sections 3.2-3.4); not part of the descriptor hash."""

    alpha: float = 0.5
    gamma: float = 0.1
    alpha_d: float = 10.0
    beta_d: float = 1.0
    n_candidates: int = 15
    seed_radius: float = 0.1
    rotation_step_deg: float = 15.0
    rotation_window_deg: float = 90.0
    ransac_start_inliers: float = 0.8
    ransac_min_inliers: float = 0.3
    ransac_step: float = 0.1
    ransac_trials: int = 50
    prefilter_top_k: int = 20
    #: Ranking score of a match: match cost + rank_dist_weight * distortion cost
    #: - rank_confidence_weight * mean joint confidence. The deformation's confidence (how many
    #: matched points each part's transform explains) ranks exemplars better than the IQP cost
    #: alone (tuned on the tud-dev split outside tud-arms: 10.4 -> 7.9 px).
    rank_dist_weight: float = 0.25
    rank_confidence_weight: float = 0.4
    #: ... - rank_shape_weight * the IoU of the two box-normalised silhouettes when the query
    #: has a given silhouette. With the consensus below, 0.25 took the tuning split from 5.28
    #: to 5.08 px.
    rank_shape_weight: float = 0.25
    #: The same for a silhouette GrabCut estimated from a box (its own output, without the
    #: prior's likely region that widens the search area). Rougher, so it weighs less: tuning
    #: split with GrabCut silhouettes 6.26 px without it, 6.11 at 0.05, 6.02 at 0.1, 6.14 at
    #: 0.15, 6.31 at 0.25.
    rank_estimated_shape_weight: float = 0.1
    mirror: bool = True
    #: A part's transform may move a joint at most this far (a fraction of the person's height)
    #: from where the whole-body alignment puts it; past that the part fit is taken to be
    #: wrong (arms inside the silhouette have few true matches) and the joint keeps the
    #: whole-body position. Tuned on the tud-dev split outside tud-arms (gbdb.matching.match).
    deform_guard: float = 0.08
    #: How joints are carried onto the query: "parts" (each by its parts' similarity, as in the
    #: paper, held by the guard) or "local" (the whole-body position moved by the median offset
    #: of the RANSAC inliers within local_radius of the person's height around the joint, also
    #: held by the guard; gbdb.matching.match.local_joints).
    joint_transfer: str = "local"
    local_radius: float = 0.07
    #: Above this fraction of the box's height from its top (the head and shoulders), the
    #: whole-body alignment carries x about the silhouettes' row middles rather than by their
    #: boxes (gbdb.matching.centres); 0 for the boxes alone.
    upper_body_centred: float = 0.35
    #: The estimate is the per-joint weighted geometric median of the best consensus_k matches'
    #: joints (sides aligned to the best), the match at rank r (0 for the best) weighing
    #: consensus_decay ** r; consensus_k = 1 keeps the single best exemplar, as in the paper
    #: (gbdb.matching.consensus). Tuning split, plain median: 6.28 px at k = 1, 5.25 at 3, 5.05
    #: at 5, 4.86 at 7, 4.95 at 12, 6.31 at 20; weighted: 4.73 at k = 15 and decay 0.85, within
    #: 0.1 px of it over k 9-20 and decay 0.8-0.9.
    consensus_k: int = 15
    consensus_decay: float = 0.85
    #: Length that counts as one pixel of the distortion cost (equation 2), as a fraction of the
    #: person's scale (sqrt of the silhouette's area): 0.01 is a pixel of a person about 260 px
    #: tall, roughly the paper's MoBo frames. See gbdb.matching.costs.
    distortion_unit: float = 0.01
    #: Pairwise graph of the IQP: each exemplar point joined to its nearest n_neighbours within
    #: neighbour_radius (a fraction of the person's scale).
    n_neighbours: int = 8
    neighbour_radius: float = 0.65
    #: IQP solver: "greedy", "icm" or "ipfp" (gbdb.matching.iqp).
    iqp_method: str = "ipfp"
    #: RANSAC inlier tolerance for the per-part transforms, as a fraction of the person's scale.
    ransac_tol: float = 0.1
    #: Fewer matched points than this and a part's RANSAC fails (two fix a similarity exactly,
    #: so a third is the least that can vote).
    ransac_min_points: int = 3
    #: Refinement (section 3.3.2, gbdb.matching.refine): IQP solver of the per-part problems
    #: ("" for iqp_method). ICM runs all parts and trial angles of a depth in one stacked pass;
    #: IPFP runs problem by problem, several times slower for no measured gain.
    refine_iqp_method: str = "icm"
    #: Refinement: how many trial angles per part, those of the lowest lower bound (descriptor
    #: and consistency terms alone), get the full IQP; 0 for all of them. Two rather than four:
    #: 5.09 against 5.06 px on the tuning split, about 40 ms less per pair. One rather than two
    #: (with the weighted consensus): 4.56 against 4.66 px on the tuning split, tud-arms 5.98
    #: both, 10-35 ms less per pair in interleaved runs on a noisy machine.
    refine_keep_trials: int = 1
    #: Refinement: besides its seeded region, a point of a limb may also match within the seed
    #: radius of where the limb turned by the trial angle about its joint puts it. The seeded
    #: regions follow the exemplar's pose and lose a limb turned far from it (a synthetic shin
    #: turned 45 degrees); on 30 tud-dev queries they lowered the mean (12.6 px against 13.7
    #: off) only through a few failed queries, and raised the median per query (7.2 against
    #: 6.7): the extra regions let wrong angles reach the other leg. Off until tuned further.
    refine_articulated: bool = False
    #: Refinement: the consistency term of a part counts its edges to the matched points of its
    #: ancestors only ("ancestors", the paper's independent chains) or to every other point at
    #: its current match ("all": siblings and other chains as the global IQP matched them).
    refine_context: str = "ancestors"
    #: Refinement: the cost terms a refined match is ranked by: "refined" (chain_cost of the
    #: refined correspondence) or "global" (the global IQP's; the refinement then moves only
    #: the correspondence the deformation uses). Turned limbs lower the cost of poor exemplars
    #: too: on 30 tud-dev queries "global" gave 12.0 px, "refined" 13.7 (no refinement 14.2).
    refine_rank_cost: str = "global"


@dataclass(frozen=True)
class Params:
    """All settings together."""

    descriptor: DescriptorParams = field(default_factory=DescriptorParams)
    sampling: SamplingParams = field(default_factory=SamplingParams)
    match: MatchParams = field(default_factory=MatchParams)


def descriptor_hash(descriptor: DescriptorParams, sampling: SamplingParams) -> str:
    """A short stable name for a descriptor configuration.

    Parameters
    ----------
    descriptor, sampling : the settings that decide what is stored in a descriptor file.

    Returns
    -------
    str
        16 hexadecimal characters; equal settings give equal names across runs and machines.
    """
    payload = {
        "code": DESCRIPTOR_CODE_VERSION,
        "descriptor": dataclasses.asdict(descriptor),
        "sampling": dataclasses.asdict(sampling),
    }
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


DEFAULT = Params()
