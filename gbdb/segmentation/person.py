"""A person's silhouette from a box: GrabCut guided by a shape prior that faces their way.

The prior laid into the box (``gbdb.segmentation.prior``) comes from the exemplars whose boxes
are shaped most like this one, since a wide box is a long stride or a reaching arm. A prior averaged with its
mirror image cannot know which way the person faces, and for a long stride it puts the torso
over the middle of the box, where the back leg and the scenery behind it are: GrabCut then
fixes a stretch of wall as foreground and loses the head. So GrabCut runs twice: first with
the symmetric prior, whose rough silhouette says which way the person faces, then with the
prior facing that way. Last, the legs get a GrabCut of their own, with colour models that
have not learnt the shirt (a white shirt made a white car seen between the legs pass for the
person). ``benchmarks/bench_grabcut.py`` measures each step against hand-drawn silhouettes.

References
----------
C. Rother, V. Kolmogorov, A. Blake. "GrabCut": interactive foreground extraction using iterated
graph cuts. SIGGRAPH 2004.
"""

from __future__ import annotations

import numpy as np

from gbdb.errors import InputError
from gbdb.params import SegmentationParams
from gbdb.segmentation.grabcut import grabcut_mask
from gbdb.segmentation.prior import ShapePrior, normalised_silhouette, place_prior
from gbdb.silhouette import largest_component

#: The settings' defaults, shared (they are frozen).
_DEFAULTS = SegmentationParams()


def estimate_silhouette(
    image: np.ndarray,
    bbox: tuple[float, float, float, float],
    prior: ShapePrior | None,
    *,
    sure_foreground: np.ndarray | None = None,
    params: SegmentationParams = _DEFAULTS,
) -> np.ndarray:
    """The person inside a drawn box: the mask of :func:`estimate_person` alone."""
    return estimate_person(image, bbox, prior, sure_foreground=sure_foreground, params=params)[0]


def estimate_person(
    image: np.ndarray,
    bbox: tuple[float, float, float, float],
    prior: ShapePrior | None,
    *,
    sure_foreground: np.ndarray | None = None,
    params: SegmentationParams = _DEFAULTS,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The person inside a drawn box, and the prior that guided GrabCut to it.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB
    bbox : (x, y, w, h), the box as drawn (``params.box_margin`` larger than the person)
    prior : ShapePrior or None
        The exemplars' silhouettes; None runs GrabCut from the bare box.
    sure_foreground : (H, W) bool, optional
        Pixels known to be the person (labelled limbs).
    params : SegmentationParams
        Among them ``legs_from``, where the legs' own GrabCut starts, a fraction of the box's
        height (:func:`_legs_pass`); None keeps the whole box's silhouette.

    Returns
    -------
    mask : (H, W) bool, the largest foreground component inside the box
    placed : (H, W) float32, the prior laid into the image (facing the person's way), or None
        without a prior

    Raises
    ------
    InputError
        When the box is too small for GrabCut.
    """
    shape = image.shape[:2]
    sp, margin = params, params.box_margin
    if prior is None:
        return grabcut_mask(image, bbox, sure_foreground=sure_foreground, params=sp), None
    symmetric, facing = prior.for_box(bbox, sp.prior_nearest, margin)
    placed = place_prior(symmetric, bbox, shape, margin)
    rough = grabcut_mask(
        image, bbox, sp.rough_iterations, prior=placed, sure_foreground=sure_foreground, params=sp
    )
    seen = normalised_silhouette(rough)
    if seen is None:
        return rough, placed
    # The way the rough silhouette agrees with better is the way the person faces.
    if (seen * facing[:, ::-1]).sum() > (seen * facing).sum():
        facing = facing[:, ::-1]
    placed = place_prior(facing, bbox, shape, margin)
    mask = grabcut_mask(image, bbox, prior=placed, sure_foreground=sure_foreground, params=sp)
    if sp.legs_from is not None:
        mask = _legs_pass(image, bbox, placed, mask, sure_foreground, sp)
    return mask, placed


def _legs_pass(
    image: np.ndarray,
    bbox: tuple[float, float, float, float],
    placed: np.ndarray,
    mask: np.ndarray,
    sure_foreground: np.ndarray | None,
    params: SegmentationParams = _DEFAULTS,
) -> np.ndarray:
    """The silhouette with its lower part (the legs) re-estimated by a GrabCut of their own.

    One GrabCut over the whole box models the person's colours with the shirt's among them, so
    a white car or a grey road seen between a stride's legs passes for the person. Below
    ``params.legs_from`` of the box the colour models are learnt afresh from the legs and the scenery
    around them (the window stops at the split, so the shirt is in neither), with the same
    prior.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB
    bbox : (x, y, w, h), the box as drawn
    placed : (H, W) float32, the prior laid into the image
    mask : (H, W) bool, the whole box's silhouette
    sure_foreground : (H, W) bool or None
    params : SegmentationParams, with ``legs_from`` set

    Returns
    -------
    (H, W) bool, the largest component of the upper part of ``mask`` joined with the legs
    """
    top = int(np.clip(np.floor(bbox[1] + params.legs_from * bbox[3]), 0, image.shape[0]))
    bottom = int(np.clip(np.ceil(bbox[1] + bbox[3]), 0, image.shape[0]))
    if bottom - top < 4:
        return mask
    lower_box = (bbox[0], 0.0, bbox[2], float(bottom - top))
    try:
        legs = grabcut_mask(
            image[top:],
            lower_box,
            prior=placed[top:],
            sure_foreground=None if sure_foreground is None else sure_foreground[top:],
            params=params,
            largest=False,  # two legs apart below the hips are two components
        )
    except InputError:
        return mask
    if not legs.any():
        return mask
    out = mask.copy()
    out[top:] = legs
    return largest_component(out)
