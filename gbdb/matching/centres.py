"""Where a silhouette's middle lies on each of its rows: what aligns the upper body.

The whole-body alignment maps the exemplar's silhouette box onto the query's. Its horizontal
scale and shift come from the widest parts of the person, the stride and the arms, which say
little about where the head and shoulders are: a walker whose back leg reaches far behind has
his head off the middle of his box. Near the top of a person a row of the silhouette holds only
the head or the shoulders, so that row's middle is where the upper body is, and offsets from
it scale with the person's height, not with the box's width. Lower down the rows also hold the
hands and both legs, whose middles say little about the hips, so only the top of the box
(``TransferParams.upper_body_centred``) is carried this way.
"""

from __future__ import annotations

import numpy as np

from gbdb.params import TransferParams


def row_centres(
    mask: np.ndarray, height: float, band: float = TransferParams.centre_band
) -> np.ndarray:
    """The mean column of each row's silhouette pixels, averaged over a band of rows.

    Parameters
    ----------
    mask : (H, W) bool, the silhouette
    height : the person's box height in pixels, which sets the band
    band : rows averaged on each side of a row, a fraction of ``height``

    Returns
    -------
    (H,) float, in pixel coordinates (a pixel's centre at column + 0.5); NaN where the band
    holds no silhouette pixel
    """
    m = np.asarray(mask, bool)
    rows = max(1, int(round(band * max(float(height), 1.0))))
    counts = _band_sums(m.sum(axis=1).astype(np.float64), rows)
    sums = _band_sums((m * (np.arange(m.shape[1], dtype=np.float64) + 0.5)).sum(axis=1), rows)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / counts, np.nan)


def _band_sums(values: np.ndarray, band: int) -> np.ndarray:
    """(H,) sums of ``values`` over rows ``i - band`` to ``i + band`` (clipped to the array)."""
    cum = np.concatenate([[0.0], np.cumsum(values)])
    i = np.arange(len(values))
    return cum[np.minimum(i + band + 1, len(values))] - cum[np.maximum(i - band, 0)]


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


def centre_upper_body(
    xy: np.ndarray,
    by_box: np.ndarray,
    exemplar_box: tuple[float, float, float, float],
    exemplar_centres: np.ndarray,
    query_centres: np.ndarray,
    scale: float,
    upper: float,
    ramp: float = TransferParams.centre_ramp,
) -> np.ndarray:
    """Exemplar points carried to the query, x about the row middles near the top of the box.

    A point's share of the row-middle position is 1 down to ``upper - ramp / 2`` of the
    exemplar's box height and 0 from ``upper + ramp / 2``, linear between. Where either
    silhouette has no middle at the point's row (a joint labelled off the silhouette's band),
    the box's x stands.

    Parameters
    ----------
    xy : (K, 2) float, exemplar pixels, NaN allowed
    by_box : (K, 2) float, the same points carried by the boxes alone
    exemplar_box : (x, y, w, h) of the exemplar's silhouette
    exemplar_centres, query_centres : (H_e,), (H_q,) float, from :func:`row_centres`
    scale : query pixels per exemplar pixel (the boxes' height ratio)
    upper : fraction of the box's height the blend is centred on; 0 leaves ``by_box`` as is
    ramp : height (fraction of the box) over which the row middles and the box blend

    Returns
    -------
    (K, 2) float, ``by_box`` with x replaced or blended where the share is positive
    """
    out = np.array(by_box, dtype=np.float64, copy=True)
    if upper <= 0:
        return out
    _, ey, _, eh = exemplar_box
    v = (xy[:, 1] - ey) / max(eh, 1e-6)
    share = np.clip((upper - np.nan_to_num(v, nan=1.0)) / ramp + 0.5, 0.0, 1.0)
    # About the middle, offsets scale with the person's height: the box's width grows with
    # the stride, the shoulders' span does not.
    about_row = (
        at_rows(query_centres, out[:, 1]) + (xy[:, 0] - at_rows(exemplar_centres, xy[:, 1])) * scale
    )
    use = (share > 0) & np.isfinite(about_row)
    out[use, 0] = share[use] * about_row[use] + (1.0 - share[use]) * out[use, 0]
    return out
