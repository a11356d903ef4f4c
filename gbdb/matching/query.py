"""Prepare a query: its foreground (mask, background plate, GrabCut from a box, or none) and its
densely sampled features."""

from __future__ import annotations

import math

import numpy as np

from gbdb import imageio
from gbdb.errors import InputError
from gbdb.features import extract_features
from gbdb.matching.centres import row_centres
from gbdb.matching.match import Query
from gbdb.params import DEFAULT, Params
from gbdb.prior import ShapePrior, person_box, shape_code
from gbdb.segment import estimate_person

#: With no foreground the person's height is unknown: take this fraction of the image height.
NO_FOREGROUND_HEIGHT = 0.8
#: A person's scale (sqrt of the silhouette's area) per pixel of height: 0.417 on average over
#: the tud-dev tuning split's silhouettes (people walking, seen from the side).
SCALE_PER_HEIGHT = 0.417
#: A box query's search area: GrabCut's silhouette and where the prior exceeds this. Tuning
#: split: 5.61 px at 0.3, 5.37 at 0.5, 5.68 at 0.7.
LIKELY_PRIOR = 0.5


def prepare_query(
    image: np.ndarray,
    *,
    mask: np.ndarray | None = None,
    background: np.ndarray | None = None,
    bbox: tuple[float, float, float, float] | None = None,
    params: Params = DEFAULT,
    rng: int = 0,
    prior: ShapePrior | None = None,
) -> Query:
    """Features of a query image with the best foreground it comes with.

    Parameters
    ----------
    image : (H, W, 3) uint8
    mask : (H, W) bool, the person's silhouette
    background : (H, W, 3) uint8, an empty plate of the scene (background subtraction)
    bbox : (x, y, w, h), a box around the person: GrabCut estimates the silhouette
    prior : ShapePrior, the exemplars' silhouettes (``Library.shape_prior``) that guide
        GrabCut inside ``bbox`` (``gbdb.segment``); without it GrabCut starts from the bare
        box, which fails on low-contrast scenes
    params : Params
    rng : seed of the sampling

    Returns
    -------
    Query
        ``foreground`` says which was used; with none the whole image is the search area.

    Raises
    ------
    InputError
        When the foreground is empty or the image has no edges to match.
    """
    h, w = image.shape[:2]
    if mask is not None:
        if mask.shape != (h, w):
            raise InputError(
                f"mask of size {mask.shape[1]} x {mask.shape[0]} does not match the query's "
                f"{w} x {h}"
            )
        fg, how = mask.astype(bool), "mask"
        shape = shape_code(fg)
        outline = fg
    elif background is not None:
        fg, how = imageio.mask_from_background(image, background), "background"
        shape = None
        outline = fg
    elif bbox is not None:
        fg, placed = estimate_person(image, bbox, prior)
        how = "grabcut"
        # GrabCut's own silhouette ranks and aligns the upper body (tuning split 5.50 ->
        # 5.49 px over three draws against the search area's); the search area below may be
        # wider.
        shape = shape_code(fg)
        outline = fg
        if placed is not None:
            # GrabCut misses parts whose colours match the scene (dark legs before a dark
            # car); the likely region of the prior that guided it (shaped like the box and
            # facing the person's way) keeps their edges in the search area. The symmetric
            # mean of all exemplars here instead: tuning split 5.74 px against 5.35.
            fg = fg | (placed > LIKELY_PRIOR)
    else:
        fg, how, shape, outline = None, "none", None, None
    if fg is not None and not fg.any():
        raise InputError(f"the query's foreground ({how}) is empty: nothing to match")
    if fg is not None and how == "grabcut":
        # The given box says how big the person is more reliably than an estimated
        # silhouette, which may miss the legs or take in the scenery.
        box = person_box(bbox)
        height = box[3]
        features = extract_features(
            image, fg, role="query", params=params, rng=rng, scale=SCALE_PER_HEIGHT * height
        )
    elif fg is not None:
        box = imageio.mask_bbox(fg)
        height = box[3]
        features = extract_features(image, fg, role="query", params=params, rng=rng)
    else:
        box = bbox
        height = NO_FOREGROUND_HEIGHT * h if bbox is None else bbox[3]
        # Without a silhouette the scale comes from the assumed height.
        scale = SCALE_PER_HEIGHT * height
        features = extract_features(
            image, None, role="query", params=params, rng=rng, bbox=bbox, scale=scale
        )
    if features.empty:
        raise InputError(f"the query has no edges to match (foreground: {how})")
    if not math.isfinite(features.scale) or features.scale <= 0:
        raise InputError("could not find the person's scale in the query")
    return Query(
        features=features,
        image=image,
        mask=fg,
        foreground=how,
        height=height,
        bbox=box,
        shape=shape,
        centres=None if outline is None else row_centres(outline, height),
    )
