"""Where the person is: a query's search area, and an exemplar's silhouette, from whatever the
user handed over (a silhouette, an empty background plate, a box, labelled joints, or nothing).

This is the one place that knows the ways a silhouette is found, so ``match``, ``eval``, the
label page's suggestions and ``add-exemplar`` agree on them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gbdb.errors import InputError
from gbdb.params import Params, SegmentationParams
from gbdb.segmentation.person import estimate_person, estimate_silhouette
from gbdb.segmentation.plate import mask_from_background
from gbdb.segmentation.prior import ShapePrior, person_box, skeleton_foreground
from gbdb.silhouette import largest_component, mask_bbox, shape_code


@dataclass
class QueryForeground:
    """What is known of the person in a query image before any feature is computed.

    Attributes
    ----------
    how : "mask", "background", "box" or "none"
    search : (H, W) bool or None, the search area (None: the whole image)
    outline : (H, W) bool or None, the silhouette itself (GrabCut's own for a box, narrower than
        the search area), for aligning the upper body
    shape_code : (96, 48) bool or None, the box-normalised silhouette that ranks
    box : (x, y, w, h) of the person, or None
    height : the person's height in pixels
    scale : the person's scale (sqrt of the silhouette's area) to compute features at, or None
        to take it from ``search``
    """

    how: str
    search: np.ndarray | None
    outline: np.ndarray | None
    shape_code: np.ndarray | None
    box: tuple[float, float, float, float] | None
    height: float
    scale: float | None


def query_foreground(
    image: np.ndarray,
    *,
    mask: np.ndarray | None = None,
    background: np.ndarray | None = None,
    bbox: tuple[float, float, float, float] | None = None,
    prior: ShapePrior | None = None,
    params: Params,
) -> QueryForeground:
    """The search area of a query with the best foreground it comes with.

    Parameters
    ----------
    image : (H, W, 3) uint8
    mask : (H, W) bool, the person's silhouette
    background : (H, W, 3) uint8, an empty plate of the scene (background subtraction)
    bbox : (x, y, w, h), a box drawn around the person: GrabCut estimates the silhouette
    prior : ShapePrior, the exemplars' silhouettes that guide GrabCut inside ``bbox``; without
        it GrabCut starts from the bare box, which fails on low-contrast scenes
    params : Params (``segmentation`` and ``match.query``)

    Returns
    -------
    QueryForeground

    Raises
    ------
    InputError
        A mask of the wrong size, or an empty foreground.
    """
    h, w = image.shape[:2]
    sp, qp = params.segmentation, params.match.query
    placed = None
    if mask is not None:
        if mask.shape != (h, w):
            raise InputError(
                f"mask of size {mask.shape[1]} x {mask.shape[0]} does not match the query's "
                f"{w} x {h}"
            )
        search, how = mask.astype(bool), "mask"
        code, outline = shape_code(search), search
    elif background is not None:
        search, how = mask_from_background(image, background, sp.plate_threshold), "background"
        code, outline = None, search
    elif bbox is not None:
        search, placed = estimate_person(image, bbox, prior, params=sp)
        how = "box"
        # GrabCut's own silhouette ranks and aligns the upper body; the search area may be wider.
        code, outline = shape_code(search), search
        if placed is not None:
            # GrabCut misses parts whose colours match the scene (dark legs before a dark car);
            # the likely region of the prior that guided it (shaped like the box and facing the
            # person's way) keeps their edges in the search area.
            search = search | (placed > qp.likely_prior)
        if not search.any():
            # GrabCut found nothing and no prior says where the person is likely (a person in
            # the colours of the scene): the person's box itself is searched, so that every
            # box gets an answer; without a silhouette the shape does not rank.
            search = box_mask(person_box(bbox, sp.box_margin), (h, w))
            code, outline = None, search
    else:
        search, how, code, outline = None, "none", None, None
    if search is not None and not search.any():
        raise InputError(f"the query's foreground ({how}) is empty: nothing to match")
    if how == "box":
        # The drawn box says how big the person is more reliably than an estimated silhouette,
        # which may miss the legs or take in the scenery.
        box = person_box(bbox, sp.box_margin)
        height = box[3]
        scale = qp.scale_per_height * height
    elif search is not None:
        box = mask_bbox(search)
        height, scale = box[3], None
    else:
        box = bbox
        height = qp.no_foreground_height * h if bbox is None else bbox[3]
        scale = qp.scale_per_height * height
    return QueryForeground(how, search, outline, code, box, float(height), scale)


def box_mask(bbox: tuple[float, float, float, float], shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool, True inside the box (clipped to the image)."""
    h, w = shape
    m = np.zeros(shape, bool)
    x0, y0 = max(0, int(bbox[0])), max(0, int(bbox[1]))
    x1, y1 = min(w, int(np.ceil(bbox[0] + bbox[2]))), min(h, int(np.ceil(bbox[1] + bbox[3])))
    m[y0:y1, x0:x1] = True
    return m


def joints_box(
    joints_xy: np.ndarray,
    shape: tuple[int, int],
    margin: float = SegmentationParams.joint_box_margin,
) -> tuple[float, float, float, float] | None:
    """The labelled joints' box with ``margin`` of its longer side around it, clipped to the
    image; None for fewer than two joints."""
    pts = joints_xy[np.isfinite(joints_xy).all(axis=1)]
    if len(pts) < 2:
        return None
    h, w = shape
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    margin = margin * max(hi - lo)
    x0, y0 = max(0.0, lo[0] - margin), max(0.0, lo[1] - margin)
    x1, y1 = min(float(w), hi[0] + margin), min(float(h), hi[1] + margin)
    return (x0, y0, x1 - x0, y1 - y0)


def exemplar_silhouette(
    image: np.ndarray,
    *,
    background: np.ndarray | None = None,
    bbox: tuple[float, float, float, float] | None = None,
    joints_xy: np.ndarray | None = None,
    limbs: list[tuple[int, int]] | None = None,
    prior: ShapePrior | None = None,
    params: SegmentationParams,
    what: str = "image",
) -> tuple[np.ndarray, bool]:
    """An exemplar's silhouette when the user gave no mask.

    With a background plate: background subtraction (inside ``bbox`` when given). Otherwise
    GrabCut inside ``bbox``, or inside the labelled joints' box plus a margin; the limbs between
    labelled joints are surely the person. A drawn box also gets the shape prior laid into it;
    a box derived from the joints does not (the person does not fill it the way the prior
    assumes).

    Parameters
    ----------
    image : (H, W, 3) uint8
    background : (H, W, 3) uint8 or None
    bbox : (x, y, w, h) or None
    joints_xy : (J, 2) float, NaN where unlabelled, or None
    limbs : pairs of joint indices joined by a limb
    prior : ShapePrior or None
    params : SegmentationParams
    what : the image's name, for messages

    Returns
    -------
    silhouette : (H, W) bool
    estimated : bool, True when GrabCut estimated it

    Raises
    ------
    InputError
        Nothing to find the person from.
    """
    h, w = image.shape[:2]
    if background is not None:
        silhouette = mask_from_background(image, background, params.plate_threshold)
        if bbox is not None:
            silhouette = largest_component(silhouette & box_mask(bbox, (h, w)))
        return silhouette, False
    from_joints = bbox is None
    box = bbox
    if box is None and joints_xy is not None:
        box = joints_box(joints_xy, (h, w), params.joint_box_margin)
    if box is None:
        raise InputError(
            f"{what}: no silhouette; give a mask, a background plate, a box or joints "
            "(GrabCut then estimates it)"
        )
    sure = None
    if joints_xy is not None and np.isfinite(joints_xy).any() and limbs:
        sure = skeleton_foreground(joints_xy, limbs, (h, w), box[3])
    guide = None if from_joints else prior
    return estimate_silhouette(image, box, guide, sure_foreground=sure, params=params), True
