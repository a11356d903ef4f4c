"""Every tunable of gbdb, as frozen, validated dataclasses.

The descriptor settings (:class:`DescriptorParams` and :class:`SamplingParams`) are hashed into a
short stable name, :func:`descriptor_hash`, stored with every descriptor file, so that a change of
settings is detected (``gbdb reindex``) instead of silently mixing descriptors. The matcher's
settings (:class:`MatchParams`, grouped by the stage they steer) are used at match time only and
are not part of that hash.

Every group checks itself when it is built: a string choice outside its ``Literal`` (a typo such
as ``joint_transfer="lcoal"``) or a number outside its range raises :class:`gbdb.errors.InputError`
at once, rather than silently taking another branch later. Why each default is what it is, with
the figures that decided it, is in ``docs/decisions.md``.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import typing
from dataclasses import dataclass, field
from typing import Literal

from gbdb.errors import InputError

#: Version of the descriptor computation itself; bump it when the code changes what it computes
#: for the same parameters, so stored descriptors are recomputed.
DESCRIPTOR_CODE_VERSION = 1

IQPMethod = Literal["greedy", "icm", "ipfp"]
RefineMode = Literal["chains", "none"]
RefineContext = Literal["ancestors", "all"]
RefineRankCost = Literal["global", "refined"]
JointTransfer = Literal["local", "parts"]


@functools.cache
def _choices(cls: type) -> dict[str, tuple]:
    """The allowed values of each ``Literal`` field of a settings class (``X | None`` too)."""
    out = {}
    for name, hint in typing.get_type_hints(cls).items():
        args: tuple = ()
        if typing.get_origin(hint) is Literal:
            args = typing.get_args(hint)
        else:
            for arg in typing.get_args(hint):
                if typing.get_origin(arg) is Literal:
                    args = typing.get_args(arg) + (None,)
        if args:
            out[name] = args
    return out


class _Checked:
    """Checks the ``Literal`` fields and the ranges in ``_RANGES`` when an instance is built."""

    #: field name -> (low, high, low included); None for an open end.
    _RANGES: typing.ClassVar[dict[str, tuple]] = {}

    def __post_init__(self) -> None:
        group = type(self).__name__
        for name, allowed in _choices(type(self)).items():
            value = getattr(self, name)
            if value not in allowed:
                names = ", ".join(repr(a) for a in allowed)
                raise InputError(f"{group}.{name} must be one of {names}, got {value!r}")
        for name, (low, high, closed) in self._RANGES.items():
            value = getattr(self, name)
            if value is None:
                continue
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            ok = ok and math.isfinite(value) if high is not None else ok and not math.isnan(value)
            if ok and low is not None:
                ok = value >= low if closed else value > low
            if ok and high is not None:
                ok = value <= high
            if not ok:
                lo = "-inf" if low is None else f"{low:g}"
                hi = "inf" if high is None else f"{high:g}"
                bracket = "[" if closed else "("
                raise InputError(f"{group}.{name} must lie in {bracket}{lo}, {hi}], got {value!r}")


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
class IQPParams(_Checked):
    """The cost of a correspondence (equations 1 and 2) and the solver that minimises it."""

    #: Weight of the descriptor term against the distortion term.
    alpha: float = 0.5
    #: Distortion (equation 2): weight of the direction change, and its constants.
    gamma: float = 0.1
    alpha_d: float = 10.0
    beta_d: float = 1.0
    #: Length that counts as one pixel of the distortion cost, as a fraction of the person's
    #: scale (sqrt of the silhouette's area): 0.01 is a pixel of a person about 260 px tall,
    #: roughly the paper's MoBo frames. See gbdb.matching.costs.
    distortion_unit: float = 0.01
    #: Pairwise graph: each exemplar point joined to its nearest n_neighbours within
    #: neighbour_radius (a fraction of the person's scale).
    n_neighbours: int = 8
    neighbour_radius: float = 0.65
    #: Solver of the global IQP (gbdb.matching.iqp).
    method: IQPMethod = "ipfp"

    _RANGES = {
        "alpha": (0.0, 1.0, True),
        "gamma": (0.0, None, True),
        "distortion_unit": (0.0, None, False),
        "n_neighbours": (1, None, True),
        "neighbour_radius": (0.0, None, False),
    }


@dataclass(frozen=True)
class SeedingParams(_Checked):
    """Seeding (section 3.3.1) and the candidate regions it opens."""

    #: Candidates per exemplar point (the paper's m).
    n_candidates: int = 15
    #: Radius of a point's candidate region, a fraction of the query person's height.
    seed_radius: float = 0.1
    #: Seeds whose offsets predict where an exemplar point lies in the query (their median).
    n_predicting_seeds: int = 5

    _RANGES = {
        "n_candidates": (1, None, True),
        "seed_radius": (0.0, None, False),
        "n_predicting_seeds": (1, None, True),
    }


@dataclass(frozen=True)
class RefineParams(_Checked):
    """The chain-wise refinement with a rotation per part (section 3.3.2, gbdb.matching.refine)."""

    #: "chains" runs it after the global IQP; "none" keeps the global correspondence.
    mode: RefineMode = "chains"
    #: Solver of the per-part problems, and of the global IQP that the refinement starts from
    #: (None: ``IQPParams.method``). ICM runs all parts and trial angles of a depth in one
    #: stacked pass; IPFP runs problem by problem.
    method: IQPMethod | None = "icm"
    #: Grid and window of the trial angles, degrees.
    rotation_step_deg: float = 15.0
    rotation_window_deg: float = 90.0
    #: How many trial angles per part, those of the lowest lower bound (descriptor and
    #: consistency terms alone), get the full IQP; None for all of them.
    keep_trials: int | None = 1
    #: Besides its seeded region, a point of a limb may also match within the seed radius of
    #: where the limb turned by the trial angle about its joint puts it.
    articulated: bool = False
    #: The consistency term of a part counts its edges to the matched points of its ancestors
    #: only ("ancestors", the paper's independent chains) or to every other point at its
    #: current match ("all").
    context: RefineContext = "ancestors"
    #: The cost terms a refined match is ranked by: those of the global IQP ("global"; the
    #: refinement then moves only the correspondence the deformation uses) or of the refined
    #: correspondence ("refined"). Turned limbs lower the cost of poor exemplars too.
    rank_cost: RefineRankCost = "global"
    #: Parent points nearest a joint that place it in the query.
    n_predicting_points: int = 5

    _RANGES = {
        "rotation_step_deg": (0.0, 360.0, False),
        "rotation_window_deg": (0.0, None, True),
        "keep_trials": (1, None, True),
        "n_predicting_points": (1, None, True),
    }


@dataclass(frozen=True)
class RansacParams(_Checked):
    """The per-part similarity transforms by relaxing RANSAC (section 3.4, gbdb.matching.deform)."""

    #: Share of a part's points a transform must explain, from start_inliers down to
    #: min_inliers in steps of step, with trials random pairs at each requirement.
    start_inliers: float = 0.8
    min_inliers: float = 0.3
    step: float = 0.1
    trials: int = 50
    #: Inlier tolerance, a fraction of the person's scale.
    tol: float = 0.1
    #: Fewer matched points than this and a part's RANSAC fails (two fix a similarity exactly,
    #: so a third is the least that can vote).
    min_points: int = 3

    _RANGES = {
        "start_inliers": (0.0, 1.0, True),
        "min_inliers": (0.0, 1.0, True),
        "step": (0.0, 1.0, False),
        "trials": (1, None, True),
        "tol": (0.0, None, False),
        "min_points": (2, None, True),
    }


@dataclass(frozen=True)
class TransferParams(_Checked):
    """How the best exemplars' joints are carried onto the query (gbdb.matching.match)."""

    #: "parts": each joint by its parts' similarity, as in the paper; "local": the whole-body
    #: position moved by the median offset of the RANSAC inliers within local_radius of the
    #: person's height around the joint. Both are held by the guard.
    method: JointTransfer = "local"
    #: A part's transform may move a joint at most this far (a fraction of the person's height)
    #: from where the whole-body alignment puts it; past that the part fit is taken to be wrong
    #: (arms inside the silhouette have few true matches) and the joint keeps the whole-body
    #: position.
    deform_guard: float = 0.08
    #: The same for a box the person detector found: its centre and size are a few pixels
    #: off, and the exemplar's box is aligned onto it, so the matches are let correct more.
    detected_deform_guard: float = 0.16
    local_radius: float = 0.07
    #: Above this fraction of the box's height from its top (the head and shoulders), the
    #: whole-body alignment carries x about the silhouettes' row middles rather than by their
    #: boxes (gbdb.matching.centres); 0 for the boxes alone.
    upper_body_centred: float = 0.35
    #: Smallest descriptor cost scale for the joints' confidence (normalised L2 lies in [0, 2]),
    #: so that a near perfect match is not judged against nothing.
    min_cost_scale: float = 0.05
    #: Rows averaged on each side of a row for its middle, a fraction of the person's box height:
    #: one row's middle jumps with the outline's pixels, a band's follows the body.
    centre_band: float = 0.05
    #: Height (fraction of the box) over which the row-middle and the box alignment blend.
    centre_ramp: float = 0.05

    _RANGES = {
        "deform_guard": (0.0, None, True),
        "detected_deform_guard": (0.0, None, True),
        "local_radius": (0.0, None, False),
        "upper_body_centred": (0.0, 1.0, True),
        "min_cost_scale": (0.0, None, False),
        "centre_band": (0.0, 1.0, True),
        "centre_ramp": (0.0, 1.0, False),
    }


@dataclass(frozen=True)
class RankingParams(_Checked):
    """Which exemplars are matched, and how their matches are ranked (gbdb.matching.retrieve).

    A match's score (lower is better) is its match cost + dist_weight * distortion cost -
    confidence_weight * mean joint confidence - shape_weight * the IoU of the two
    box-normalised silhouettes (estimated_shape_weight when the query's silhouette was
    estimated from a box).
    """

    #: Exemplar sides fully matched after the prefilter; None for all of them.
    prefilter_top_k: int | None = 20
    #: Exemplar sides the retrieval index (``gbdb.store.index``) hands the prefilter, which
    #: then reads only their descriptors; None reads every exemplar's. A library with no more
    #: sides than this is prefiltered in full, exactly as without an index.
    index_top_k: int | None = 200
    #: The same for a query whose silhouette was estimated (a box, a plate, a detection):
    #: its sides rank less surely, so the index hands on more of them to find as many of the
    #: full match's best. None for ``index_top_k``; ignored when that is None.
    estimated_index_top_k: int | None = 400
    #: The index ranks a side by its vector's score less this times the overlap of its coarse
    #: silhouette shape with the query's (``gbdb.silhouette.coarse_shape``; not for a query
    #: without a measured silhouette): the full match's score rewards that overlap too.
    index_shape_weight: float = 0.05
    #: Also match each exemplar mirrored left-right.
    mirror: bool = True
    dist_weight: float = 0.25
    confidence_weight: float = 0.4
    shape_weight: float = 0.25
    estimated_shape_weight: float = 0.1

    _RANGES = {
        "prefilter_top_k": (1, None, True),
        "index_top_k": (1, None, True),
        "estimated_index_top_k": (1, None, True),
        "index_shape_weight": (0.0, None, True),
    }


@dataclass(frozen=True)
class ConsensusParams(_Checked):
    """The estimate from the best matches (gbdb.matching.consensus).

    The per-joint weighted geometric median of the best ``k`` matches' joints (sides aligned to
    the best), the match at rank r (0 for the best) weighing ``decay ** r``; ``k = 1`` keeps the
    single best exemplar, as in the paper.
    """

    k: int = 15
    decay: float = 0.85
    #: Spread (median distance of the members' joints to the median, a fraction of the person's
    #: height) at which a joint's agreement factor is one half.
    spread_scale: float = 0.03
    #: A box query (its silhouette estimated) also takes the poses of the exemplar sides whose
    #: boxes look most like its own (gbdb.pipeline.appearance), this many, placed in its box...
    appearance_k: int = 10
    #: ... and voting together this multiple of the matches' total vote (0: not at all).
    appearance_weight: float = 1.0
    #: A box query's members (matches and appearance neighbours) are also weighed by how well
    #: their limbs lie along the photo's edges (gbdb.matching.limb_edges): a member whose
    #: support is this much below the best one's votes e times less (0: not at all).
    edge_scale: float = 0.2
    #: ... and at each joint by how much it looks like that joint in the photo, by models
    #: learnt from the library's labels (gbdb.matching.joint_looks): a member whose score at a
    #: joint is this much below the best one's votes e times less there (0: not at all).
    look_scale: float = 2.0

    _RANGES = {
        "k": (1, None, True),
        "decay": (0.0, 1.0, False),
        "spread_scale": (0.0, None, False),
        "appearance_k": (1, None, True),
        "appearance_weight": (0.0, None, True),
        "edge_scale": (0.0, None, True),
        "look_scale": (0.0, None, True),
    }


@dataclass(frozen=True)
class QueryParams(_Checked):
    """What is assumed of a query's person when the foreground does not say it."""

    #: With no foreground the person is taken to be this fraction of the image height tall.
    no_foreground_height: float = 0.8
    #: A person's scale (sqrt of the silhouette's area) per pixel of height, for queries whose
    #: silhouette does not give it (a box, or nothing): the mean over walking people seen from
    #: the side.
    scale_per_height: float = 0.417
    #: A box query's search area: GrabCut's silhouette and where the shape prior that guided
    #: it exceeds this.
    likely_prior: float = 0.5

    _RANGES = {
        "no_foreground_height": (0.0, 1.0, False),
        "scale_per_height": (0.0, None, False),
        "likely_prior": (0.0, 1.0, True),
    }


@dataclass(frozen=True)
class SegmentationParams(_Checked):
    """How a silhouette is found from a box, a plate or labelled joints (gbdb.segmentation)."""

    #: A box drawn around a person is taken to be this fraction of the person's size larger on
    #: each side (the protocol's box queries are drawn with exactly this margin).
    box_margin: float = 0.10
    #: GrabCut sees the box and this fraction of its size around it on each side, so its
    #: background colours are those near the person (None: the whole image).
    grabcut_context: float | None = 0.25
    #: GrabCut iterations of the full pass, and of the first pass, which only has to say which
    #: way the person faces.
    grabcut_iterations: int = 5
    rough_iterations: int = 1
    #: The box's lower part, from this fraction of its height down (about the hips), gets a
    #: GrabCut of its own whose colour models never learn the shirt; None for one pass.
    legs_from: float | None = 0.5
    #: Shape-prior probability above which a box pixel is fixed as foreground, above which it
    #: starts as probable foreground, and below which it is fixed as background (hardly any
    #: exemplar's silhouette reaches it: without it GrabCut takes in stretches of a textured
    #: wall).
    sure_foreground: float = 0.8
    probable_foreground: float = 0.15
    sure_background: float = 0.03
    #: How many exemplars, those whose box is closest in shape to the query's, make the prior
    #: laid into a box: a wide box is a long stride or a reaching arm.
    prior_nearest: int = 30
    #: At most this many of the library's given silhouettes are averaged into the shape prior.
    prior_masks: int = 200
    #: Margin around the labelled joints' box, a fraction of its longer side, when an
    #: exemplar's silhouette is estimated from its joints (the head top and the feet lie past
    #: them).
    joint_box_margin: float = 0.15
    #: Colour distance (0-441) above which a pixel differs from the empty plate.
    plate_threshold: float = 30.0
    #: A default part mask reaches this fraction of the person's height from its bones.
    limb_radius: float = 0.07

    _RANGES = {
        "box_margin": (0.0, None, True),
        "grabcut_context": (0.0, None, True),
        "grabcut_iterations": (1, None, True),
        "rough_iterations": (1, None, True),
        "legs_from": (0.0, 1.0, False),
        "sure_foreground": (0.0, 1.0, True),
        "probable_foreground": (0.0, 1.0, True),
        "sure_background": (0.0, 1.0, True),
        "prior_nearest": (1, None, True),
        "prior_masks": (1, None, True),
        "joint_box_margin": (0.0, None, True),
        "plate_threshold": (0.0, None, False),
        "limb_radius": (0.0, None, False),
    }


@dataclass(frozen=True)
class PeopleParams(_Checked):
    """Which of a photo's detections are people (gbdb.pipeline.people).

    The detector proposes boxes; each is posed by the box path, and the box is a person when
    its detection score less ``match_weight`` times its best match's score (lower is better)
    passes ``threshold``. A window of background can look like a person to the detector's
    linear model, but the library's people then fit it badly: the match verifies what the
    detector proposes.
    """

    #: Detection score a box must pass to be proposed; None for the detector's own threshold
    #: (``DetectParams.threshold``: its scores are calibrated so that 0 is passed by a wrong
    #: window in 5 % of its exemplars' photos).
    propose_threshold: float | None = None
    #: Weight of the best match's score in the person score.
    match_weight: float = 2.0
    #: Person score a proposal must pass to be reported.
    threshold: float = 0.0

    _RANGES = {
        "propose_threshold": (None, None, True),
        "match_weight": (0.0, None, True),
        "threshold": (None, None, True),
    }


@dataclass(frozen=True)
class MatchParams(_Checked):
    """Matcher settings (sections 3.2-3.4), one group per stage; not part of the descriptor hash."""

    iqp: IQPParams = field(default_factory=IQPParams)
    seeding: SeedingParams = field(default_factory=SeedingParams)
    refine: RefineParams = field(default_factory=RefineParams)
    ransac: RansacParams = field(default_factory=RansacParams)
    transfer: TransferParams = field(default_factory=TransferParams)
    ranking: RankingParams = field(default_factory=RankingParams)
    consensus: ConsensusParams = field(default_factory=ConsensusParams)
    query: QueryParams = field(default_factory=QueryParams)


@dataclass(frozen=True)
class Params:
    """All settings together."""

    descriptor: DescriptorParams = field(default_factory=DescriptorParams)
    sampling: SamplingParams = field(default_factory=SamplingParams)
    segmentation: SegmentationParams = field(default_factory=SegmentationParams)
    match: MatchParams = field(default_factory=MatchParams)
    people: PeopleParams = field(default_factory=PeopleParams)


def override(settings, **changes):
    """A copy of frozen settings with some fields changed, nested groups by dotted names.

    Parameters
    ----------
    settings : Params or any settings group
    **changes : field name (``"__"`` for a dot: ``match__refine__mode="none"``) -> new value

    Returns
    -------
    The same type, validated again.

    Raises
    ------
    InputError
        An unknown field, or a value the group refuses.

    Examples
    --------
    >>> override(DEFAULT, match__transfer__method="parts").match.transfer.method
    'parts'
    """
    out = settings
    for dotted, value in changes.items():
        out = _set(out, dotted.split("__"), value)
    return out


def _set(settings, path: list[str], value):
    names = {f.name for f in dataclasses.fields(settings)}
    if path[0] not in names:
        raise InputError(f"{type(settings).__name__} has no setting {path[0]!r}")
    if len(path) > 1:
        value = _set(getattr(settings, path[0]), path[1:], value)
    return dataclasses.replace(settings, **{path[0]: value})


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
