"""Where a silhouette's middle lies on each of its rows: what aligns the upper body.

The whole-body alignment maps the exemplar's silhouette box onto the query's. Its horizontal
scale and shift come from the widest parts of the person, the stride and the arms, which say
little about where the head and shoulders are: a walker whose back leg reaches far behind has
his head off the middle of his box. Near the top of a person a row of the silhouette holds only
the head or the shoulders, so that row's middle is where the upper body is, and offsets from
it scale with the person's height, not with the box's width. On the tud-dev tuning split (55
queries) carrying the top third of the body so took the neck from 5.1 to 4.6 px and the head
from 4.1 to 3.9 at the default exemplar draw, and the mean over three draws from 4.70 to 4.65
px (GrabCut silhouettes: 5.53 to 5.52). Lower down the rows also hold the hands and both legs,
and their middles moved the hips the wrong way (6.2 -> 6.4 px with the top 45 %).
"""

from __future__ import annotations

import numpy as np

#: Rows averaged on each side of a row, as a fraction of the person's box height: one row's
#: middle jumps with the outline's pixels, a band's follows the body.
CENTRE_BAND = 0.05


def row_centres(mask: np.ndarray, height: float) -> np.ndarray:
    """The mean column of each row's silhouette pixels, averaged over a band of rows.

    Parameters
    ----------
    mask : (H, W) bool, the silhouette
    height : the person's box height in pixels, which sets the band

    Returns
    -------
    (H,) float, in pixel coordinates (a pixel's centre at column + 0.5); NaN where the band
    holds no silhouette pixel
    """
    m = np.asarray(mask, bool)
    band = max(1, int(round(CENTRE_BAND * max(float(height), 1.0))))
    kernel = np.ones(2 * band + 1)
    counts = np.convolve(m.sum(axis=1).astype(np.float64), kernel, mode="same")
    sums = np.convolve(
        (m * (np.arange(m.shape[1], dtype=np.float64) + 0.5)).sum(axis=1), kernel, mode="same"
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / counts, np.nan)


def at_rows(centres: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``centres`` looked up at image heights ``y`` (NaN off the image or where unknown).

    Parameters
    ----------
    centres : (H,) float
    y : (K,) float, NaN allowed

    Returns
    -------
    (K,) float
    """
    y = np.asarray(y, np.float64)
    rows = np.floor(np.where(np.isfinite(y), y, -1.0)).astype(np.int64)
    inside = (rows >= 0) & (rows < len(centres))
    out = np.full(len(y), np.nan)
    out[inside] = centres[rows[inside]]
    return out
