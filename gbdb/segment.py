"""A person's silhouette from a box: GrabCut guided by a shape prior that faces their way.

The prior laid into the box (``gbdb.prior``) comes from the exemplars whose boxes are shaped most
like this one, since a wide box is a long stride or a reaching arm. A prior averaged with its
mirror image cannot know which way the person faces, and for a long stride it puts the torso
over the middle of the box, where the back leg and the scenery behind it are: GrabCut then
fixes a stretch of wall as foreground and loses the head. So GrabCut runs twice: first with
the symmetric prior, whose rough silhouette says which way the person faces, then with the
prior facing that way.

Silhouette IoU against the hand-drawn masks (``benchmarks/README.md``): on the tud-dev tuning
split 0.772 with the symmetric mean of all exemplars, 0.781 with the 30 nearest in box shape,
0.789 with those facing the chosen way (0.795 had the way been chosen by the truth); on
tud-arms, with its long strides and reaching arms, 0.652, 0.691 and 0.739.

References
----------
C. Rother, V. Kolmogorov, A. Blake. "GrabCut": interactive foreground extraction using iterated
graph cuts. SIGGRAPH 2004.
"""

from __future__ import annotations

import numpy as np

from gbdb import imageio
from gbdb.prior import ShapePrior, normalised_silhouette, place_prior

#: GrabCut iterations of the first pass, which only has to say which way the person faces: on
#: the tuning split 1, 2, 3 and 5 chose the same way for all 55 queries.
ROUGH_ITERATIONS = 1


def estimate_silhouette(
    image: np.ndarray,
    bbox: tuple[float, float, float, float],
    prior: ShapePrior | None,
    *,
    sure_foreground: np.ndarray | None = None,
) -> np.ndarray:
    """The person inside a drawn box (:func:`estimate_person` without the prior)."""
    return estimate_person(image, bbox, prior, sure_foreground=sure_foreground)[0]


def estimate_person(
    image: np.ndarray,
    bbox: tuple[float, float, float, float],
    prior: ShapePrior | None,
    *,
    sure_foreground: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The person inside a drawn box, and the prior that guided GrabCut to it.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB
    bbox : (x, y, w, h), the box as drawn (``gbdb.prior.BOX_MARGIN`` larger than the person)
    prior : ShapePrior or None
        The exemplars' silhouettes; None runs GrabCut from the bare box.
    sure_foreground : (H, W) bool, optional
        Pixels known to be the person (labelled limbs).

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
    if prior is None:
        return imageio.grabcut_mask(image, bbox, sure_foreground=sure_foreground), None
    symmetric, facing = prior.for_box(bbox)
    placed = place_prior(symmetric, bbox, shape)
    rough = imageio.grabcut_mask(
        image, bbox, ROUGH_ITERATIONS, prior=placed, sure_foreground=sure_foreground
    )
    seen = normalised_silhouette(rough)
    if seen is None:
        return rough, placed
    # The way the rough silhouette agrees with better is the way the person faces.
    if (seen * facing[:, ::-1]).sum() > (seen * facing).sum():
        facing = facing[:, ::-1]
    placed = place_prior(facing, bbox, shape)
    mask = imageio.grabcut_mask(image, bbox, prior=placed, sure_foreground=sure_foreground)
    return mask, placed
