"""Finding people in a photo: histograms of oriented gradients scored by linear window models
learnt from the library's own exemplars, over positions and scales, then non-maximum
suppression.

OpenCV 5 no longer ships its HOG people detector in the main package, and a model trained
elsewhere would be data from elsewhere; so the detector is Dalal and Triggs' method with the
exemplars as its positives. Each exemplar's person box, mirrored too, is one positive window;
windows of the exemplars' images away from the person are the negatives, and one round of
hard negatives (the first model's best-scoring mistakes on those images) follows, as in their
paper. The exemplars' boxes are grouped by aspect (tall walkers, square crouches, wide
gymnasts) and each group gets its own window shape, like the components of Felzenszwalb et
al. A detection's score is the linear model's margin shifted so that 0 is passed by a wrong
window in only 5 % of the exemplars' photos (``DetectParams.calibration``); a window above
``DetectParams.threshold`` is a person.

A window of the pyramid sits on the person only to within a cell and a scale step, and the
jittered positives teach the model to accept that, so the box it returns is a few pixels off;
the pose is aligned by that box. Each window shape therefore also learns a box regression, as
in Felzenszwalb et al. and Girshick et al.: a ridge regression from the window's HOG blocks to
the offset of the person's true box, learnt on windows around the exemplars moved and scaled
at random, and applied once to every detection.

Everything here is plain arrays: the pipeline (``gbdb.pipeline.people``) hands in the
exemplars' images and boxes and caches the model.

References
----------
N. Dalal, B. Triggs. Histograms of oriented gradients for human detection. CVPR 2005.
P. Felzenszwalb, R. Girshick, D. McAllester, D. Ramanan. Object detection with
discriminatively trained part-based models. PAMI 2010.
R. Girshick, J. Donahue, T. Darrell, J. Malik. Rich feature hierarchies for accurate object
detection and semantic segmentation. CVPR 2014 (appendix C, bounding-box regression).
"""

from __future__ import annotations

import dataclasses
import io
import json
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from gbdb.errors import InputError

#: Pixels per side of a HOG cell; orientation bins over 0-180 degrees (unsigned gradients).
CELL = 8
BINS = 9
#: A window holds the person and this fraction of the person's size on each side (the INRIA
#: windows' 16 px of 64 x 128 around a 96 px person are about 0.15 of the height).
WINDOW_MARGIN = 0.15
#: Cells in a window of each component (its cells' count stays about 8 x 16, as in the paper).
WINDOW_CELLS = 128
#: Non-maximum suppression also drops a detection whose overlap with a better one covers this
#: much of the smaller box.
SMALLER_COVERED = 0.6
#: Windows above the threshold kept for the non-maximum suppression, best first.
MAX_CANDIDATES = 400
#: Empty photos calibrate the detector's scores only when at least so many of them are left
#: for it (as many again teach it): the 95th percentile of fewer says little.
MIN_CALIBRATION_EMPTIES = 10
#: The box regression moves a box's centre by at most this fraction of its height, and scales
#: it by at most e to this power.
MAX_BOX_OFFSET = 0.5


@dataclass(frozen=True)
class DetectParams:
    """Settings of the person detector.

    Attributes
    ----------
    threshold : a window scoring above it is a person; scores are calibrated (below)
    calibration : each model's scores are shifted so that 0 is passed by a window that is not
        the person in only ``1 - calibration`` of its exemplars' photos; with enough empty
        photos to calibrate on, all are then shifted together so that ``threshold`` is passed
        in only ``1 - calibration`` of those
    min_height : the smallest person looked for, pixels of the photo (photos are enlarged so
        such a person fills a window), or ``min_fraction`` of the photo's height where that
        is less (a small photo is a crop around its person)
    max_height : the largest, as a fraction of the photo's taller side (the photo is padded so
        a person filling it still has a window with a margin)
    scale_step : ratio of successive pyramid levels
    overlap : non-maximum suppression: a detection overlapping a better one by more than this
        IoU is dropped
    components : window shapes (aspect groups) learnt, fewer when there are few exemplars
    negatives_per_image : random negative windows taken from each exemplar's image and each
        empty photo that teaches
    jitter : positives added per exemplar, its box shifted and scaled a little (a window of the
        pyramid never sits exactly on the person)
    hard_images : at most so many exemplars' images (evenly spaced) are searched for hard
        negatives, which costs a detection each, and as many empty photos of each half
    regularisation : L2 weight of the linear models
    box_ridge : L2 weight of the box regression (over the window's block features, whose
        blocks have unit norm); 0 learns none and returns the windows' own boxes
    box_samples : windows per exemplar (and as many mirrored) the box regression learns from
    box_spread : how far those windows are moved from the person, sd as a fraction of the
        height for each axis of the centre (the size's log by 1.5 times as much)
    """

    threshold: float = 0.25
    calibration: float = 0.95
    min_height: float = 80.0
    min_fraction: float = 0.35
    max_height: float = 1.25
    scale_step: float = 1.1
    overlap: float = 0.4
    components: int = 3
    negatives_per_image: int = 30
    jitter: int = 2
    hard_images: int = 60
    regularisation: float = 1e-3
    box_ridge: float = 30.0
    box_samples: int = 8
    box_spread: float = 0.05


@dataclass(frozen=True)
class Detection:
    """A person found in a photo.

    Attributes
    ----------
    box : (x, y, w, h), the person's own box in the photo's pixels (not enlarged)
    score : the window model's margin; above ``DetectParams.threshold``
    component : which window shape found it
    """

    box: tuple[float, float, float, float]
    score: float
    component: int


@dataclass(frozen=True, eq=False)
class WindowModel:
    """One window shape's linear model over its HOG blocks.

    Attributes
    ----------
    cells : (columns, rows) of cells in the window
    aspect : the person's width over height inside the window
    weights : (rows - 1, columns - 1, 4 * BINS) float32
    bias : float
    box_weights : (D + 1, 4) float32 or None, the box regression (:func:`regressed_box`):
        the window's flattened blocks (D of them) and a 1 to the person's box offset; None
        keeps the window's box
    """

    cells: tuple[int, int]
    aspect: float
    weights: np.ndarray
    bias: float
    box_weights: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class PersonDetector:
    """The window models learnt from a set of exemplars, and the settings they search with."""

    models: tuple[WindowModel, ...]
    params: DetectParams

    def detect(self, image: np.ndarray, threshold: float | None = None) -> list[Detection]:
        """The people in a photo, best first, after non-maximum suppression.

        Parameters
        ----------
        image : (H, W, 3) uint8 RGB
        threshold : score a detection must pass (None: ``params.threshold``)

        Returns
        -------
        list of Detection
        """
        t = self.params.threshold if threshold is None else float(threshold)
        found = non_maximum_suppression(
            scan(image, self.models, self.params, t), self.params.overlap
        )
        refined = [
            dataclasses.replace(d, box=regressed_box(image, d.box, self.models[d.component]))
            for d in found
        ]
        # Two windows on one person may be moved onto the same box.
        return non_maximum_suppression(refined, self.params.overlap)


#: Version of :func:`detector_bytes`' layout; a stored detector of another is learnt again.
DETECTOR_FORMAT = 2


def detector_bytes(detector: PersonDetector) -> bytes:
    """A detector as the bytes of one ``.npz`` (its models' weights, shapes and biases, its
    settings), to be kept with the database and read back by :func:`detector_from_bytes`."""
    arrays = {
        "format": np.array(DETECTOR_FORMAT),
        "params": np.array(json.dumps(dataclasses.asdict(detector.params))),
    }
    for k, m in enumerate(detector.models):
        arrays[f"weights{k}"] = np.asarray(m.weights, np.float32)
        arrays[f"shape{k}"] = np.array([m.cells[0], m.cells[1], m.aspect, m.bias], np.float64)
        if m.box_weights is not None:
            arrays[f"box{k}"] = np.asarray(m.box_weights, np.float32)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def detector_from_bytes(data: bytes) -> PersonDetector | None:
    """The detector :func:`detector_bytes` wrote, or None for bytes of another format or
    damaged ones (the caller learns it again)."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as f:
            if int(f["format"]) != DETECTOR_FORMAT:
                return None
            params = DetectParams(**json.loads(str(f["params"])))
            models = []
            k = 0
            while f"weights{k}" in f.files:
                cols, rows, aspect, bias = (float(v) for v in f[f"shape{k}"])
                weights = np.asarray(f[f"weights{k}"], np.float32)
                if weights.shape != (int(rows) - 1, int(cols) - 1, 4 * BINS):
                    return None
                box = None
                if f"box{k}" in f.files:
                    box = np.asarray(f[f"box{k}"], np.float32)
                    if box.shape != (weights.size + 1, 4):
                        return None
                models.append(WindowModel((int(cols), int(rows)), aspect, weights, bias, box))
                k += 1
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile):
        return None
    return PersonDetector(tuple(models), params) if models else None


# -- features --------------------------------------------------------------------------------


def cell_histograms(image: np.ndarray) -> np.ndarray:
    """Gradient orientation histograms of ``CELL`` x ``CELL`` pixel cells.

    Each pixel of the grey image votes with its gradient's magnitude, split between the two
    nearest of ``BINS`` unsigned orientation bins.

    Parameters
    ----------
    image : (H, W, 3) uint8 or float

    Returns
    -------
    (H // CELL, W // CELL, BINS) float32
    """
    img = np.asarray(image)
    hc, wc = img.shape[0] // CELL, img.shape[1] // CELL
    img = np.ascontiguousarray(img[: hc * CELL, : wc * CELL])
    if img.ndim == 3:
        # Grey, not the strongest colour channel of Dalal and Triggs: a third of the time, and
        # they measured the difference as small.
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    img = img.astype(np.float32)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=1)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=1)
    mag, angle = cv2.cartToPolar(gx, gy, angleInDegrees=True)
    pos = angle * np.float32(BINS / 180.0) - np.float32(0.5)  # in bins, two turns of BINS
    lo = np.floor(pos)
    upper = mag * (pos - lo)
    lo = lo.astype(np.int32) % BINS
    # Each pixel's cell and bin as one index: two weighted counts give every cell's histogram.
    cell = (np.arange(hc * CELL, dtype=np.int32)[:, None] // CELL) * wc + (
        np.arange(wc * CELL, dtype=np.int32)[None, :] // CELL
    )
    n = hc * wc * BINS
    base = cell * BINS
    out = np.bincount((base + lo).ravel(), (mag - upper).ravel(), n)
    out += np.bincount((base + (lo + 1) % BINS).ravel(), upper.ravel(), n)
    return out.reshape(hc, wc, BINS).astype(np.float32)


def block_features(cells: np.ndarray) -> np.ndarray:
    """2 x 2 cell blocks, each normalised by L2-Hys (clipped at 0.2 and renormalised).

    Parameters
    ----------
    cells : (Hc, Wc, BINS) float32

    Returns
    -------
    (Hc - 1, Wc - 1, 4 * BINS) float32
    """
    hc, wc = cells.shape[:2]
    if hc < 2 or wc < 2:
        return np.zeros((max(hc - 1, 0), max(wc - 1, 0), 4 * BINS), np.float32)
    blocks = np.concatenate(
        [cells[:-1, :-1], cells[:-1, 1:], cells[1:, :-1], cells[1:, 1:]], axis=2
    )
    for _ in range(2):
        blocks = blocks / np.sqrt((blocks * blocks).sum(axis=2, keepdims=True) + 1e-3)
        blocks = np.minimum(blocks, 0.2)
    return blocks / np.sqrt((blocks * blocks).sum(axis=2, keepdims=True) + 1e-3)


def window_features(
    image: np.ndarray, window: tuple[float, float, float, float], cells
) -> np.ndarray:
    """The HOG blocks of one window of an image, resized to ``cells`` (columns, rows) cells.

    Parts of the window outside the image are filled by replicating its border.

    Returns
    -------
    (rows - 1, columns - 1, 4 * BINS) float32
    """
    cw, ch = cells
    x, y, w, h = window
    size = (cw * CELL, ch * CELL)
    # An affine warp samples the window straight from the photo, with the border replicated.
    sx, sy = size[0] / w, size[1] / h
    m = np.array([[sx, 0, -x * sx], [0, sy, -y * sy]], np.float32)
    interp = cv2.INTER_AREA if sx < 1 else cv2.INTER_LINEAR
    crop = cv2.warpAffine(image, m, size, flags=interp, borderMode=cv2.BORDER_REPLICATE)
    return block_features(cell_histograms(crop))


def person_window(box, aspect: float, margin: float = WINDOW_MARGIN):
    """The window of shape ``aspect`` (the person's width over height) around a person's box,
    centred on it, ``margin`` of the person's height above and below."""
    x, y, w, h = box
    cx, cy = x + w / 2, y + h / 2
    # The window's person part takes the box's height, or its width where the box is wider.
    ph = max(h, w / aspect)
    pw = ph * aspect
    wh, ww = ph * (1 + 2 * margin), pw + 2 * margin * ph
    return (cx - ww / 2, cy - wh / 2, ww, wh)


def window_person(window, aspect: float, margin: float = WINDOW_MARGIN):
    """The person's box inside a window (the inverse of :func:`person_window`)."""
    x, y, ww, wh = window
    ph = wh / (1 + 2 * margin)
    pw = ph * aspect
    return (x + (ww - pw) / 2, y + margin * ph, pw, ph)


def component_cells(aspect: float, margin: float = WINDOW_MARGIN) -> tuple[int, int]:
    """(columns, rows) of cells of a window around a person of width over height ``aspect``,
    about ``WINDOW_CELLS`` cells in all."""
    window_aspect = (aspect + 2 * margin) / (1 + 2 * margin)
    rows = max(4, int(round(np.sqrt(WINDOW_CELLS / window_aspect))))
    cols = max(4, int(round(WINDOW_CELLS / rows)))
    return cols, rows


def window_aspect_of(cells: tuple[int, int], margin: float = WINDOW_MARGIN) -> float:
    """The person's aspect in a window of ``cells`` (columns, rows)."""
    cw, ch = cells
    return (cw / ch) * (1 + 2 * margin) - 2 * margin


def box_offset(box, person) -> np.ndarray:
    """(4,) where ``box`` lies from a window's ``person`` box: its centre's offset in x and
    y over the person's height, and the logs of its height's and width's ratios."""
    bx, by, bw, bh = box
    px, py, pw, ph = person
    return np.array(
        [
            (bx + bw / 2 - px - pw / 2) / ph,
            (by + bh / 2 - py - ph / 2) / ph,
            np.log(bh / ph),
            np.log(bw / pw),
        ]
    )


def offset_box(person, offset) -> tuple[float, float, float, float]:
    """The box :func:`box_offset` describes (its inverse)."""
    px, py, pw, ph = person
    cx = px + pw / 2 + offset[0] * ph
    cy = py + ph / 2 + offset[1] * ph
    h, w = ph * np.exp(offset[2]), pw * np.exp(offset[3])
    return (float(cx - w / 2), float(cy - h / 2), float(w), float(h))


def regressed_box(image: np.ndarray, box, model: WindowModel) -> tuple[float, float, float, float]:
    """A detection's box moved by the model's box regression, read from the HOG blocks of the
    window the model places around it (the box unchanged without one)."""
    if model.box_weights is None:
        return tuple(float(v) for v in box)
    window = person_window(box, model.aspect)
    feats = window_features(image, window, model.cells).ravel()
    w = model.box_weights
    # A window far from anything the regression learnt on must not be thrown across the photo.
    offset = np.clip(feats @ w[:-1] + w[-1], -MAX_BOX_OFFSET, MAX_BOX_OFFSET)
    return offset_box(window_person(window, model.aspect), offset)


# -- scanning --------------------------------------------------------------------------------


def scan(
    image: np.ndarray,
    models: Iterable[WindowModel],
    params: DetectParams,
    threshold: float,
) -> list[Detection]:
    """Every window of every model scoring above ``threshold``, over positions and scales.

    The photo is enlarged so the smallest person looked for (``params.min_height``) fills a
    window, then shrunk by ``params.scale_step`` per level until the largest
    (``params.max_height`` of the taller side) does; it is padded by replicating its border so a
    person touching its edge still gets a window with a margin.

    Returns
    -------
    list of Detection, in no particular order, boxes in the photo's pixels
    """
    models = list(models)
    if image.ndim != 3 or image.shape[2] != 3:
        raise InputError("the person detector needs an (H, W, 3) colour image")
    h, w = image.shape[:2]
    if not models or min(h, w) < 8:
        return []
    rows = max(m.cells[1] for m in models)
    person_px = rows * CELL / (1 + 2 * WINDOW_MARGIN)  # a person's height at a window's size
    first = person_px / min(params.min_height, params.min_fraction * h)
    last = person_px / (params.max_height * max(h, w))
    # Enough border for the window margin around a person who fills the photo.
    pad = int(np.ceil(WINDOW_MARGIN * params.max_height * max(h, w))) + CELL
    padded = cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
    boxes, scores, comps = [], [], []
    scale = first
    while scale >= last * 0.999:
        size = (int(round(padded.shape[1] * scale)), int(round(padded.shape[0] * scale)))
        if min(size) < 2 * CELL:
            break
        interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
        blocks = block_features(cell_histograms(cv2.resize(padded, size, interpolation=interp)))
        for k, model in enumerate(models):
            smap = score_map(blocks, model)
            ys, xs = np.nonzero(smap > threshold)
            if not len(ys):
                continue
            # Window corners back in the photo's pixels, then the person's box inside each.
            wx, wy = xs * CELL / scale - pad, ys * CELL / scale - pad
            ww, wh = model.cells[0] * CELL / scale, model.cells[1] * CELL / scale
            ph = wh / (1 + 2 * WINDOW_MARGIN)
            pw = ph * model.aspect
            px, py = wx + (ww - pw) / 2, wy + WINDOW_MARGIN * ph
            boxes.append(np.stack([px, py, np.full_like(px, pw), np.full_like(px, ph)], 1))
            scores.append(smap[ys, xs])
            comps.append(np.full(len(ys), k))
        scale /= params.scale_step
    if not boxes:
        return []
    box_arr, score_arr, comp_arr = map(np.concatenate, (boxes, scores, comps))
    # Only the best windows can survive the suppression; the rest need no Python objects.
    keep = np.argsort(-score_arr, kind="stable")[:MAX_CANDIDATES]
    return [
        Detection(tuple(float(v) for v in box_arr[i]), float(score_arr[i]), int(comp_arr[i]))
        for i in keep
    ]


def score_map(blocks: np.ndarray, model: WindowModel) -> np.ndarray:
    """The model's score of the window at each cell position of a level.

    Parameters
    ----------
    blocks : (Hb, Wb, 4 * BINS) float32, a level's :func:`block_features`
    model : WindowModel

    Returns
    -------
    (Hb - rows + 2, Wb - columns + 2) float32 (empty when the level is smaller than a window)
    """
    kh, kw = model.weights.shape[:2]
    hb, wb = blocks.shape[:2]
    oh, ow = hb - kh + 1, wb - kw + 1
    if oh <= 0 or ow <= 0:
        return np.zeros((0, 0), np.float32)
    # One product gives every block's dot product with every one of the model's block weights;
    # a window's score is then the sum along its diagonal of offsets.
    per = blocks.reshape(-1, blocks.shape[2]) @ model.weights.reshape(-1, blocks.shape[2]).T
    per = per.reshape(hb, wb, kh, kw)
    out = np.full((oh, ow), model.bias, np.float32)
    for dy in range(kh):
        for dx in range(kw):
            out += per[dy : dy + oh, dx : dx + ow, dy, dx]
    return out


def box_iou(a, b) -> float:
    """Intersection over union of two (x, y, w, h) boxes."""
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = a[2] * a[3] + b[2] * b[3] - inter
    return float(inter / union) if union > 0 else 0.0


def non_maximum_suppression(found: list[Detection], overlap: float) -> list[Detection]:
    """The detections, best first, without any that overlaps a better one by more than
    ``overlap`` (IoU), or whose overlap with it covers most of the smaller of the two (a
    person's legs, or a window half on the person, are not another person).

    A worse detection that holds a better one as its part (the better box lies mostly inside
    it and overlaps it by at most ``overlap``) takes that one's place, with its score: a
    walker's legs or head and shoulders often score above the whole walker's window, and the
    person is the answer, not the part.
    """
    kept: list[Detection] = []
    for d in sorted(found, key=lambda d: -d.score):
        clashes = [i for i, k in enumerate(kept) if _clash(d.box, k.box, overlap)]
        if not clashes:
            kept.append(d)
        elif len(clashes) == 1 and _holds_part(d.box, kept[clashes[0]].box, overlap):
            kept[clashes[0]] = dataclasses.replace(d, score=kept[clashes[0]].score)
    return kept


def _clash(a, b, overlap: float) -> bool:
    """Whether two boxes stand for one person (non-maximum suppression's test)."""
    return box_iou(a, b) > overlap or max(_inside(a, b), _inside(b, a)) >= SMALLER_COVERED


def _holds_part(whole, part, overlap: float) -> bool:
    """Whether box ``part`` is mostly inside box ``whole`` and much smaller than it."""
    return box_iou(whole, part) <= overlap and _inside(part, whole) >= SMALLER_COVERED


def _inside(a, b) -> float:
    """The fraction of box ``a`` that lies inside box ``b``."""
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    return float(ix * iy / max(a[2] * a[3], 1e-9))


# -- learning --------------------------------------------------------------------------------


def train_detector(
    images: list[np.ndarray],
    boxes: list[tuple[float, float, float, float]],
    params: DetectParams = DetectParams(),
    rng: int = 0,
    empties: Sequence[np.ndarray] = (),
) -> PersonDetector:
    """Window models learnt from photos of people and their boxes, and from photos with nobody
    in them.

    Parameters
    ----------
    images : (H, W, 3) uint8 RGB each
    boxes : each photo's person box (x, y, w, h), not enlarged
    params : DetectParams
    rng : seed of the negative windows' draw
    empties : (H, W, 3) uint8 RGB photos with no person in them (the library's empty photos):
        every window of them is a negative, and the scores are calibrated on them too

    Returns
    -------
    PersonDetector

    Raises
    ------
    InputError
        Fewer than two exemplars to learn from.
    """
    if len(images) != len(boxes):
        raise InputError("one box per image is needed to learn the person detector")
    if len(images) < 2:
        raise InputError("the person detector needs at least two exemplars to learn from")
    gen = np.random.default_rng(rng)
    aspects = np.array([b[2] / max(b[3], 1e-6) for b in boxes])
    groups = aspect_groups(aspects, params.components)
    # Empty photos teach (every other one) and calibrate (the rest), so the threshold is set
    # on photos the models have not learnt from: hard negatives mined on a photo make that
    # photo score lower than a new one would.
    empties = list(empties)
    if len(empties) >= 2 * MIN_CALIBRATION_EMPTIES:
        teaching, calibrating = empties[0::2], empties[1::2]
    else:
        teaching, calibrating = empties, []
    # Every photo the negatives come from; an empty photo has no person to keep clear of.
    photos = [*images, *teaching]
    clear_of = [*boxes, *([None] * len(teaching))]
    negatives = _random_negatives(photos, clear_of, params.negatives_per_image, gen)
    models = []
    for members in groups:
        aspect = float(np.median(aspects[members]))
        cells = component_cells(aspect)
        aspect = window_aspect_of(cells)
        pos = []
        for i in members:
            for box in [boxes[i], *_jittered(boxes[i], params.jitter, gen)]:
                f = window_features(images[i], person_window(box, aspect), cells)
                pos += [f, _mirrored(f)]
        neg = [window_features(photos[i], _shaped(win, aspect), cells) for i, win in negatives]
        # Near misses: windows on a part of the person or around them at the wrong scale, which
        # teach the model where a person's box begins and ends.
        for i, box in enumerate(boxes):
            for miss in _near_misses(box):
                neg.append(window_features(images[i], person_window(miss, aspect), cells))
        model = _fit(np.stack(pos), np.stack(neg), cells, aspect, params.regularisation)
        # One round of hard negatives: the model's own best mistakes on the exemplars' photos.
        hard = _hard_negatives(images, boxes, model, params)
        hard += [(len(images) + i, w) for i, w in _hard_negatives(teaching, None, model, params)]
        if hard:
            neg += [window_features(photos[i], win, cells) for i, win in hard]
            model = _fit(np.stack(pos), np.stack(neg), cells, aspect, params.regularisation)
        model = _calibrated(model, images, boxes, params)
        if params.box_ridge > 0:
            # Its own draw, so the window models do not depend on whether a regression is
            # learnt (the next shape's jittered positives come from ``gen``).
            moves = np.random.default_rng([rng, len(models)])
            model = dataclasses.replace(
                model, box_weights=_box_regression(images, boxes, model, params, moves)
            )
        models.append(model)
    if calibrating:
        models = _calibrated_on_empties(models, calibrating, params)
    return PersonDetector(tuple(models), params)


def _box_regression(images, boxes, model: WindowModel, params: DetectParams, gen) -> np.ndarray:
    """(D + 1, 4) float32: the ridge regression from a window's blocks to where the person's
    box lies from the window's own (:func:`box_offset`), learnt on every exemplar's box moved
    and scaled at random (``params.box_spread``) and on their mirror images, the intercept
    not penalised."""
    feats, targets = [], []
    flip = np.array([-1.0, 1.0, 1.0, 1.0])  # the mirror image moves the other way in x
    for img, box in zip(images, boxes, strict=True):
        for _ in range(params.box_samples):
            log_scale = gen.normal(0.0, 1.5 * params.box_spread)
            dx, dy = gen.normal(0.0, params.box_spread, 2)
            moved = offset_box(box, (dx, dy, log_scale, log_scale))
            window = person_window(moved, model.aspect)
            target = box_offset(box, window_person(window, model.aspect))
            f = window_features(img, window, model.cells)
            feats += [f.ravel(), _mirrored(f).ravel()]
            targets += [target, target * flip]
    x = np.asarray(feats, np.float64)
    t = np.asarray(targets)
    mean_x, mean_t = x.mean(axis=0), t.mean(axis=0)
    xc = x - mean_x
    gram = xc.T @ xc
    gram[np.diag_indices_from(gram)] += params.box_ridge
    coef = np.linalg.solve(gram, xc.T @ (t - mean_t))
    return np.vstack([coef, mean_t - mean_x @ coef]).astype(np.float32)


def _calibrated(model: WindowModel, images, boxes, params: DetectParams) -> WindowModel:
    """The model with its bias moved so that a score of 0 is passed by a window that is not
    the person in only ``1 - params.calibration`` of the exemplars' photos.

    A linear model's margin depends on how many exemplars taught it and on its window shape (a
    model learnt from 164 TUD exemplars scored the people of tud-arms far lower than one learnt
    from 106), so the threshold is set on each model's own mistakes instead.
    """
    worst = np.array(
        [_worst_wrong(model, images[i], boxes[i], params) for i in _spaced(len(images), params)]
    )
    if not np.isfinite(worst).any():
        return model
    level = float(np.quantile(worst[np.isfinite(worst)], params.calibration))
    return dataclasses.replace(model, bias=model.bias - level)


def _calibrated_on_empties(
    models: list[WindowModel], empties, params: DetectParams
) -> list[WindowModel]:
    """The models with their biases moved together so that the threshold
    (``params.threshold``) is passed anywhere in only ``1 - params.calibration`` of these
    empty photos (none of which taught them).

    Each model's own calibration (:func:`_calibrated`) sets the models against each other from
    the exemplars' photos, which are the background the library's people stand in; a photo
    from elsewhere offers other clutter, and a photo reports a person when any window of any
    model passes, so the shift is set on the best window of all the models at once. It lowers
    the bar where the empty photos are cleaner than the exemplars' backgrounds as it raises it
    where they are not: they are the witness of where the library's queries come from.
    """
    tops = np.array(
        [
            max((d.score for d in scan(empties[i], models, params, -np.inf)), default=-np.inf)
            for i in _spaced(len(empties), params)
        ]
    )
    if not np.isfinite(tops).any():
        return models
    level = float(np.quantile(tops[np.isfinite(tops)], params.calibration))
    return [dataclasses.replace(m, bias=m.bias - level + params.threshold) for m in models]


def _spaced(n: int, params: DetectParams) -> range:
    """Indices of at most ``params.hard_images`` of ``n`` photos, evenly spaced: those a
    model is scanned over while it learns, which costs a detection each."""
    return range(0, n, max(1, -(-n // params.hard_images)))


def _clear_of(found: Detection, box, iou: float, inside: float) -> bool:
    """Whether a window keeps clear of the person's box (any window does where the photo has
    no person): at most ``iou`` overlap and at most ``inside`` of it inside the box."""
    if box is None:
        return True
    return box_iou(found.box, box) < iou and _inside(found.box, box) < inside


def _worst_wrong(model: WindowModel, image, box, params: DetectParams) -> float:
    """The best score of a window of the photo clear of its person (-inf: none): what an
    empty photo offers (a window half on the person is the suppression's business, not
    another person)."""
    found = scan(image, [model], params, threshold=-np.inf)
    wrong = [
        d.score
        for d in found
        if _clear_of(d, box, 0.2, 0.3) and (box is None or _inside(box, d.box) < 0.3)
    ]
    return max(wrong, default=-np.inf)


def aspect_groups(aspects: np.ndarray, n: int) -> list[np.ndarray]:
    """Indices of the boxes split into up to ``n`` groups of similar aspect (equal counts by
    log aspect, at least 40 in a group)."""
    order = np.argsort(np.log(np.maximum(aspects, 1e-6)), kind="stable")
    n = max(1, min(n, len(order) // 40))
    return [g for g in np.array_split(order, n) if len(g)]


def _near_misses(box):
    """Person-shaped boxes that a detection must not return for this person: the upper and
    the lower half, the box twice as large and half as large about its centre, and the box
    moved sideways by two thirds of its width either way (each at IoU 0.5 or less)."""
    x, y, w, h = box
    cx, cy = x + w / 2, y + h / 2
    return [
        (x, y, w, h / 2),
        (x, y + h / 2, w, h / 2),
        (cx - w, cy - h, 2 * w, 2 * h),
        (cx - w / 4, cy - h / 4, w / 2, h / 2),
        (x - 2 * w / 3, y, w, h),
        (x + 2 * w / 3, y, w, h),
    ]


def _jittered(box, n: int, gen: np.random.Generator):
    """``n`` copies of a box moved by up to 4 % of its height and scaled by up to 6 %."""
    x, y, w, h = box
    out = []
    for _ in range(n):
        s = float(np.exp(gen.uniform(-0.06, 0.06)))
        dx, dy = gen.uniform(-0.04, 0.04, 2) * h
        cx, cy = x + w / 2 + dx, y + h / 2 + dy
        out.append((cx - s * w / 2, cy - s * h / 2, s * w, s * h))
    return out


def _mirrored(blocks: np.ndarray) -> np.ndarray:
    """The blocks of the mirror image of a window: columns reversed, each block's cells
    swapped left for right and its orientations reflected (phi -> pi - phi)."""
    b = blocks[:, ::-1].reshape(blocks.shape[0], blocks.shape[1], 4, BINS)
    b = b[:, :, [1, 0, 3, 2]]
    # Bin k covers angles around (k + 0.5) pi / BINS; its reflection is bin BINS - 1 - k.
    b = b[..., ::-1]
    return np.ascontiguousarray(b.reshape(blocks.shape))


def _shaped(window, aspect: float):
    """A random negative window (x, y, h) given only by its top-left corner and height, made
    the component's shape."""
    x, y, h = window
    cols_over_rows = (aspect + 2 * WINDOW_MARGIN) / (1 + 2 * WINDOW_MARGIN)
    return (x, y, h * cols_over_rows, h)


def _random_negatives(images, boxes, per_image: int, gen: np.random.Generator):
    """(image index, (x, y, height)) of random windows that keep clear of the person (a box
    of None: a photo with nobody in it)."""
    out = []
    for i, (img, box) in enumerate(zip(images, boxes, strict=True)):
        ih, iw = img.shape[:2]
        got = tries = 0
        while got < per_image and tries < 20 * per_image:
            tries += 1
            hgt = gen.uniform(0.3, 1.0) * ih
            wid = 0.5 * hgt
            if wid > iw:
                continue  # a narrow photo: only its shorter windows fit
            x, y = gen.uniform(-0.1 * wid, iw - 0.9 * wid), gen.uniform(-0.1 * hgt, ih - 0.9 * hgt)
            if box is not None and (
                box_iou((x, y, wid, hgt), box) > 0.2 or _inside(box, (x, y, wid, hgt)) > 0.3
            ):
                continue
            out.append((i, (x, y, hgt)))
            got += 1
    return out


def _hard_negatives(images, boxes, model: WindowModel, params: DetectParams, per_image: int = 3):
    """(image index, window) of the model's best-scoring windows that are not the person
    (``boxes`` None: photos with nobody in them)."""
    out = []
    for i in _spaced(len(images), params):
        box = None if boxes is None else boxes[i]
        found = scan(images[i], [model], params, threshold=-1.0)
        wrong = [d for d in found if _clear_of(d, box, 0.4, 0.5)]
        for d in sorted(wrong, key=lambda d: -d.score)[:per_image]:
            out.append((i, person_window(d.box, model.aspect)))
    return out


def _fit(pos: np.ndarray, neg: np.ndarray, cells, aspect: float, lam: float) -> WindowModel:
    """A linear model by the squared hinge loss (an L2-SVM), positives weighted as much as the
    negatives in all."""
    from scipy.optimize import minimize

    x = np.concatenate([pos.reshape(len(pos), -1), neg.reshape(len(neg), -1)]).astype(np.float64)
    y = np.concatenate([np.ones(len(pos)), -np.ones(len(neg))])
    c = np.where(y > 0, 0.5 / len(pos), 0.5 / len(neg))

    def loss(wb):
        w, b = wb[:-1], wb[-1]
        margin = 1 - y * (x @ w + b)
        act = np.maximum(margin, 0)
        f = float((c * act * act).sum() + 0.5 * lam * w @ w)
        g = -2 * (c * act * y)
        return f, np.concatenate([x.T @ g + lam * w, [g.sum()]])

    res = minimize(loss, np.zeros(x.shape[1] + 1), jac=True, method="L-BFGS-B")
    w = res.x[:-1].astype(np.float32).reshape(pos.shape[1:])
    return WindowModel(tuple(cells), float(aspect), w, float(res.x[-1]))
