"""A person's look inside their box: one HOG vector of the box, resized to a fixed grid.

A box query says where the person is and how big, and an estimated silhouette (GrabCut) says
little more on a cluttered sports photograph; the geometric blur match then ranks exemplars
only loosely. The gradient layout of the whole box, compared with the exemplars' own boxes,
is a second and independent opinion on the pose: exemplars that look alike in their boxes
tend to stand alike (Shakhnarovich, Viola and Darrell, "Fast pose estimation with
parameter-sensitive hashing", ICCV 2003, retrieve poses by such whole-window edge-direction
histograms). The HOG cells and blocks are Dalal and Triggs' (CVPR 2005), as the person
detector computes them.

Each box is warped to the same grid of cells whatever its shape, so a vector compares the
pose's layout relative to its box; the box's own shape is compared by the joints placed in it.
Vectors are kept as bytes (block values lie in [0, 1]): 1,440 bytes per exemplar.
"""

from __future__ import annotations

import numpy as np

from gbdb.segmentation.detect import window_features
from gbdb.segmentation.prior import drawn_box

#: HOG cells (columns, rows) a box is resized to: taller than wide, as most people are (on the
#: tuning half of LSP the grids from 4 x 6 to 12 x 12 cells placed poses within 0.7 px of
#: each other, this one best).
CELLS = (6, 9)
#: Blocks of 2 x 2 cells overlap by one cell: (columns - 1) x (rows - 1) blocks of 36 values.
DIM = (CELLS[0] - 1) * (CELLS[1] - 1) * 36


def box_appearance(
    image: np.ndarray,
    person_box: tuple[float, float, float, float],
    margin: float,
    mirrored: bool = True,
) -> np.ndarray:
    """The HOG vector of a person's box and of the same box in the mirrored image.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB
    person_box : (x, y, w, h), the person's own box
    margin : the box seen is ``margin`` of the person's size larger on each side (the box a
        user draws, ``SegmentationParams.box_margin``)
    mirrored : also the mirrored box (a query's; an exemplar's table row needs only its own)

    Returns
    -------
    (2, DIM) uint8, or (1, DIM) without ``mirrored``
        Row 0 the box as it is, row 1 the box of the image flipped left to right: a query's
        mirrored vector compared with an exemplar's plain one is the mirrored exemplar's
        distance.
    """
    window = drawn_box(tuple(float(v) for v in person_box), margin)
    rows = [window_features(image, window, CELLS).ravel()]
    if mirrored:
        flipped = np.ascontiguousarray(image[:, ::-1])
        x, y, w, h = window
        rows.append(window_features(flipped, (image.shape[1] - x - w, y, w, h), CELLS).ravel())
    return np.clip(np.rint(np.stack(rows) * 255.0), 0, 255).astype(np.uint8)


def appearance_distances(vectors: np.ndarray, query: np.ndarray) -> np.ndarray:
    """L1 distances of the exemplars' vectors to a query's (L1 placed poses better than L2 on
    the tuning half of LSP, by 0.3-0.6 px).

    Parameters
    ----------
    vectors : (N, DIM) uint8, the exemplars' plain vectors
    query : (2, DIM) uint8, the query's plain and mirrored vectors

    Returns
    -------
    (N, 2) int64
        Column 0 the exemplar as it is, column 1 the exemplar mirrored.
    """
    v = np.asarray(vectors, np.int16)
    q = np.asarray(query, np.int16)
    return np.stack([np.abs(v - q[0]).sum(axis=1), np.abs(v - q[1]).sum(axis=1)], axis=1).astype(
        np.int64
    )


def box_placed(
    joints: np.ndarray,
    from_box: tuple[float, float, float, float],
    to_box,
    mirrored: bool,
    mirror_permutation: np.ndarray,
) -> np.ndarray:
    """An exemplar's joints carried from its person box onto another, each axis scaled to fit.

    Parameters
    ----------
    joints : (J, 2) float, NaN where unlabelled
    from_box, to_box : (x, y, w, h)
    mirrored : flip the joints within the box first, and swap their sides
    mirror_permutation : (J,) int, each joint's counterpart on the other side

    Returns
    -------
    (J, 2) float
    """
    x0, y0, w0, h0 = from_box
    x1, y1, w1, h1 = to_box
    unit = (np.asarray(joints, np.float64) - (x0, y0)) / (max(w0, 1e-6), max(h0, 1e-6))
    if mirrored:
        unit = unit[mirror_permutation]
        unit[:, 0] = 1.0 - unit[:, 0]
    return unit * (w1, h1) + (x1, y1)
