"""A query ready to match: its foreground (``gbdb.segmentation.foreground``) and its densely
sampled features."""

from __future__ import annotations

import math

import numpy as np

from gbdb.errors import InputError, NoEdgesError
from gbdb.features import extract_features
from gbdb.matching.centres import row_centres
from gbdb.matching.match import Query
from gbdb.params import Params
from gbdb.segmentation.foreground import query_foreground
from gbdb.segmentation.prior import ShapePrior


def prepare_query(
    image: np.ndarray,
    *,
    params: Params,
    mask: np.ndarray | None = None,
    background: np.ndarray | None = None,
    bbox: tuple[float, float, float, float] | None = None,
    prior: ShapePrior | None = None,
    rng: int = 0,
    box_detected: bool = False,
) -> Query:
    """Features of a query image with the best foreground it comes with.

    Parameters
    ----------
    image : (H, W, 3) uint8
    params : Params
    mask : (H, W) bool, the person's silhouette
    background : (H, W, 3) uint8, an empty plate of the scene (background subtraction)
    bbox : (x, y, w, h), a box drawn around the person: GrabCut estimates the silhouette
    prior : ShapePrior, the exemplars' silhouettes that guide GrabCut inside ``bbox``
        (:func:`gbdb.pipeline.shape_prior`)
    rng : seed of the sampling
    box_detected : ``bbox`` came from the person detector, not a user (``Query.box_detected``)

    Returns
    -------
    Query
        ``foreground`` says which was used; with none the whole image is the search area.

    Raises
    ------
    InputError
        When the foreground is empty or the image has no edges to match.
    """
    fg = query_foreground(
        image, mask=mask, background=background, bbox=bbox, prior=prior, params=params
    )
    features = extract_features(
        image,
        fg.search,
        role="query",
        params=params,
        rng=rng,
        bbox=bbox if fg.how == "none" else None,
        scale=fg.scale,
    )
    if features.empty:
        raise NoEdgesError(f"the query has no edges to match (foreground: {fg.how})")
    if not math.isfinite(features.scale) or features.scale <= 0:
        raise InputError("could not find the person's scale in the query")
    return Query(
        features=features,
        image=image,
        mask=fg.search,
        foreground=fg.how,
        height=fg.height,
        bbox=fg.box,
        shape_code=fg.shape_code,
        centres=None
        if fg.outline is None
        else row_centres(fg.outline, fg.height, params.match.transfer.centre_band),
        box_detected=bool(box_detected and fg.how == "box"),
    )
