"""How each joint of a pose looks in the photo: a vote, joint by joint, in a box query's
consensus, learnt from the library's own labels.

The members of a cluttered photo's consensus (its matches and appearance neighbours) nearly
always hold a good position for every joint: on the Leeds Sports Pose tuning half the best
member per joint is 3.7 px off the truth, while the consensus is 14.0 px off. What is missing
is a judge of which member is right where. The library's labelled exemplars say what a joint
looks like: each joint gets a linear model of the oriented-gradient histograms (HOG; Dalal and
Triggs, CVPR 2005) of a square window around it, the window's side a fixed share of the
person's height and not turned (the part filters of Yang and Ramanan's flexible mixtures of
parts, CVPR 2011). A member's vote for a joint is then multiplied by
``exp((score - best score) / scale)``, the best being that of the members at that joint.

Each model is a linear discriminant with a covariance shared by both classes, which has a
closed form and needs no iterations (Hariharan, Malik and Ramanan, ECCV 2012, show such models
do about as well as linear SVMs on HOG). Its positives are the exemplars' labelled joints, and
those of their mirror images with the sides swapped. Its negatives are wrong the way a
consensus member is wrong: the same joint of other exemplars' poses placed in the exemplar's
box (what an appearance neighbour is) and of its own pose jittered, wherever it lies more than
``NEGATIVE_DISTANCE`` of the height from the labelled joint.

A small library teaches more from each exemplar: below ``AUGMENT_BELOW`` exemplars each
labelled joint is also a positive a little off its label (``SHIFT`` of the height each way)
and every window is also taken at the heights ``SCALES`` times the person's, so that a model
tolerates the offsets and scales a member's joint is placed at rather than learning the few
exemplars' exact windows.
"""

from __future__ import annotations

import io
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from gbdb.errors import InputError
from gbdb.skeleton import Skeleton

#: Version of the stored model's layout and of how it is learnt, beyond the settings of
#: :func:`learning_settings` (2: a small library's windows are shifted and rescaled, its
#: negatives rescaled too): a new value learns a new one.
LOOKS_FORMAT = 2
#: The window's side as a share of the person's height, and its side in pixels once resampled.
WINDOW = 0.3
PATCH = 24
#: Pixels per side of a histogram cell; orientation bins over 0-180 degrees.
CELL = 4
BINS = 9
#: Added to the shared covariance's diagonal, as a share of its mean variance: HOG bins are
#: strongly correlated and some are nearly constant.
RIDGE = 0.1
#: Negatives per exemplar and side: this many other exemplars' poses placed in its box, and
#: as many copies of its own pose with each joint moved by a normal draw of ``JITTER`` of the
#: height.
WRONG_POSES = 6
JITTER = 0.08
#: A negative lies at least this share of the height from the labelled joint.
NEGATIVE_DISTANCE = 0.06
#: At most this many exemplars (evenly spaced by id) teach the models: enough windows for a
#: (D, D) covariance many times over, and learning stays a matter of seconds.
MAX_TRAINING_EXEMPLARS = 1000
#: Fewer exemplars than this teach models too loose to judge by, even with a small library's
#: shifted and rescaled windows: such models weigh members worse than no models
#: (``docs/decisions.md``).
MIN_TRAINING_EXEMPLARS = 50
#: Fewer exemplars than this teach with shifted and rescaled windows as well (see the module's
#: docstring): the positives at the label and ``SHIFT`` of the height left, right, up and
#: down (``SHIFTS``), every window at the heights ``SCALES`` times the person's. A larger library's own
#: variety does as much, and the extra windows would only cost learning time.
AUGMENT_BELOW = 400
SHIFT = 0.02
SHIFTS = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))
SCALES = (0.9, 1.0, 1.1)


def learning_settings() -> dict:
    """Every setting the models depend on, for naming stored ones (a change learns anew)."""
    return {
        "window": WINDOW,
        "patch": PATCH,
        "cell": CELL,
        "bins": BINS,
        "ridge": RIDGE,
        "wrong_poses": WRONG_POSES,
        "jitter": JITTER,
        "negative_distance": NEGATIVE_DISTANCE,
        "augment_below": AUGMENT_BELOW,
        "shift": SHIFT,
        "shifts": [list(d) for d in SHIFTS],
        "scales": list(SCALES),
    }


def feature_size() -> int:
    """D: the length of a window's features (2 x 2 cell blocks of ``BINS`` bins)."""
    cells = PATCH // CELL
    return (cells - 1) ** 2 * 4 * BINS


@dataclass(frozen=True)
class JointLooks:
    """One linear model per joint of a template.

    Attributes
    ----------
    weights : (J, D) float32, zero for a joint no exemplar labels
    biases : (J,) float32, so that a score is a log-likelihood ratio under the shared Gaussians
    """

    weights: np.ndarray
    biases: np.ndarray

    def scores(self, image: np.ndarray, poses: np.ndarray, height: float) -> np.ndarray:
        """Each pose's score at each of its joints (higher: looks more like that joint).

        Parameters
        ----------
        image : (H, W, 3) uint8 RGB
        poses : (M, J, 2) float, pixels, NaN where not placed
        height : the person's height in pixels

        Returns
        -------
        (M, J) float, NaN where a joint is not placed
        """
        poses = np.asarray(poses, np.float64)
        m, j = poses.shape[:2]
        if j != len(self.biases):
            raise InputError(f"the joint models know {len(self.biases)} joints, the poses {j}")
        feats = window_features(grey_image(image), poses.reshape(-1, 2), height)
        feats = feats.reshape(m, j, -1)
        out = np.einsum("mjd,jd->mj", feats, self.weights) + self.biases
        return np.where(np.isfinite(poses).all(-1), out, np.nan)

    def to_bytes(self) -> bytes:
        """The models as bytes for the derived store (npz, with ``LOOKS_FORMAT``)."""
        buf = io.BytesIO()
        np.savez(buf, format=np.int64(LOOKS_FORMAT), weights=self.weights, biases=self.biases)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> JointLooks | None:
        """The stored models, or None for another format or damaged bytes."""
        try:
            with np.load(io.BytesIO(data)) as z:
                if int(z["format"]) != LOOKS_FORMAT:
                    return None
                weights, biases = z["weights"].astype(np.float32), z["biases"].astype(np.float32)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            return None
        if weights.ndim != 2 or weights.shape != (len(biases), feature_size()):
            return None
        return cls(weights, biases)


def grey_image(image: np.ndarray) -> np.ndarray:
    """(H, W) float32 grey of an RGB or grey image."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    return img.astype(np.float32)


def window_features(grey: np.ndarray, points: np.ndarray, height: float) -> np.ndarray:
    """HOG of the window around each point.

    Parameters
    ----------
    grey : (H, W) float32
    points : (N, 2) float, pixels (x, y); NaN gives zero features
    height : the person's height in pixels (the window's side is ``WINDOW`` of it)

    Returns
    -------
    (N, D) float32
    """
    points = np.asarray(points, np.float64).reshape(-1, 2)
    scale = PATCH / max(WINDOW * float(height), 1.0)
    finite = np.isfinite(points).all(1)
    if not finite.any():
        return np.zeros((len(points), feature_size()), np.float32)
    # Only the part of the photo the windows reach is resampled: a small person in a large
    # photo would otherwise have the whole photo enlarged.
    reach = WINDOW * float(height) / 2 + 2
    lo = np.floor(points[finite].min(0) - reach).clip(0).astype(int)
    hi = np.ceil(points[finite].max(0) + reach).astype(int)
    hi = np.minimum(hi, [grey.shape[1], grey.shape[0]])
    if (hi <= lo).any():
        return np.zeros((len(points), feature_size()), np.float32)
    grey = grey[lo[1] : hi[1], lo[0] : hi[0]]
    points = points - lo
    # Resampled once, with area averaging where it shrinks (LSP's people are 150 px tall, a
    # window 45 px), so that every window is a plain crop.
    if scale < 1.0:
        small = cv2.resize(grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    else:
        small = cv2.resize(grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
    sy, sx = small.shape[0] / grey.shape[0], small.shape[1] / grey.shape[1]
    patches = np.zeros((len(points), PATCH, PATCH), np.float32)
    for i, (x, y) in enumerate(points):
        if np.isfinite(x) and np.isfinite(y):
            # getRectSubPix's centre is in pixel-centre coordinates; ours have the origin at
            # the top-left pixel's corner.
            centre = (float(x * sx - 0.5), float(y * sy - 0.5))
            patches[i] = cv2.getRectSubPix(small, (PATCH, PATCH), centre)
    return patch_hog(patches)


def patch_hog(patches: np.ndarray) -> np.ndarray:
    """Block-normalised orientation histograms of square patches.

    Each pixel votes its gradient's magnitude into the two nearest of ``BINS`` unsigned
    orientation bins of its ``CELL`` x ``CELL`` cell; 2 x 2 cell blocks are normalised,
    clipped at 0.2, normalised and clipped again (Dalal and Triggs' L2-Hys, whose second
    clip only bounds the few values the renormalisation lifts past 0.2).

    Parameters
    ----------
    patches : (N, P, P) float32

    Returns
    -------
    (N, D) float32
    """
    p = np.asarray(patches, np.float32)
    n, h, w = p.shape
    gx = np.zeros_like(p)
    gy = np.zeros_like(p)
    # Central differences inside each patch only: a crop's border says nothing.
    gx[:, :, 1:-1] = p[:, :, 2:] - p[:, :, :-2]
    gy[:, 1:-1] = p[:, 2:] - p[:, :-2]
    mag = np.hypot(gx, gy)
    pos = np.mod(np.degrees(np.arctan2(gy, gx)), 180.0) * (BINS / 180.0) - 0.5
    lo = np.floor(pos)
    upper = mag * (pos - lo)
    lo = lo.astype(np.int64) % BINS
    hc, wc = h // CELL, w // CELL
    cell = (np.arange(h)[:, None] // CELL) * wc + (np.arange(w)[None, :] // CELL)
    base = (np.arange(n)[:, None, None] * (hc * wc) + cell[None]) * BINS
    total = n * hc * wc * BINS
    hist = np.bincount((base + lo).ravel(), (mag - upper).ravel(), total)
    hist += np.bincount((base + (lo + 1) % BINS).ravel(), upper.ravel(), total)
    c = hist.reshape(n, hc, wc, BINS)
    blocks = np.concatenate([c[:, :-1, :-1], c[:, :-1, 1:], c[:, 1:, :-1], c[:, 1:, 1:]], axis=3)
    for _ in range(2):
        blocks = blocks / np.sqrt((blocks * blocks).sum(3, keepdims=True) + 1e-3)
        blocks = np.minimum(blocks, 0.2)
    return blocks.reshape(n, -1).astype(np.float32)


def learn_joint_looks(
    images: Sequence[np.ndarray],
    poses: Sequence[np.ndarray],
    boxes: Sequence[tuple[float, float, float, float]],
    skeleton: Skeleton,
    seed: int = 0,
) -> JointLooks:
    """Each joint's model from labelled exemplars (see the module's docstring).

    Parameters
    ----------
    images : K (H, W, 3) uint8 RGB
    poses : K (J, 2) float, the labelled joints, NaN where not labelled
    boxes : K (x, y, w, h), the people's boxes (their heights scale the windows)
    skeleton : their template (its mirror permutation swaps the sides of a mirror image)
    seed : of the negatives' draws

    Returns
    -------
    JointLooks

    Raises
    ------
    InputError
        Fewer than two exemplars.
    """
    if len(images) < 2:
        raise InputError("the joint models need at least two labelled exemplars")
    rng = np.random.default_rng(seed)
    perm = skeleton.mirror_permutation()
    all_poses = np.stack([np.asarray(p, np.float64) for p in poses])  # (K, J, 2)
    all_boxes = np.asarray(boxes, np.float64)  # (K, 4)
    moments = _Moments(len(skeleton.joints), feature_size())
    augment = len(images) < AUGMENT_BELOW
    # In units of SHIFT of the height; every window, negatives too, at each of the scales.
    shifts = np.array(SHIFTS if augment else ((0, 0),), np.float64) * SHIFT
    scales = SCALES if augment else (1.0,)
    for k, image in enumerate(images):
        grey = grey_image(image)
        height = all_boxes[k, 3]
        if not height > 0:
            continue
        for mirrored in (False, True):
            pose, box = all_poses[k].copy(), all_boxes[k].copy()
            g = grey
            if mirrored:
                g = np.ascontiguousarray(grey[:, ::-1])
                pose[:, 0] = grey.shape[1] - pose[:, 0]
                pose = pose[perm]
                box[0] = grey.shape[1] - box[0] - box[2]
            wrong = _wrong_poses(all_poses, all_boxes, k, pose, box, rng)  # (C, J, 2)
            dist = np.linalg.norm(wrong - pose[None], axis=2)
            bad = np.isfinite(dist) & (dist > NEGATIVE_DISTANCE * height)
            ci, ji = np.nonzero(bad)
            placed = np.flatnonzero(np.isfinite(pose).all(1))
            positives = np.concatenate([pose[placed] + d * height for d in shifts])
            positive_joint = np.tile(placed, len(shifts))
            points = np.concatenate([positives, wrong[ci, ji]])
            for scale in scales:
                feats = window_features(g, points, height * scale)
                moments.add(feats[: len(positives)], positive_joint, feats[len(positives) :], ji)
    return moments.models()


class _Moments:
    """Counts, sums and one scatter matrix per joint over both classes' windows: what the
    shared-covariance discriminant needs, gathered a few thousand windows at a time rather
    than holding them all (a library of 1000 gives 320,000 windows of 900 floats, 1.2 GB).

    Parameters
    ----------
    n_joints, dim : J and D
    """

    #: Windows held before they are added in: large enough for fast products.
    BATCH = 8000

    def __init__(self, n_joints: int, dim: int):
        self.count = np.zeros((n_joints, 2))  # positives, negatives
        self.sums = np.zeros((n_joints, 2, dim))
        self.scatter = np.zeros((n_joints, dim, dim))
        self._held: list[tuple[np.ndarray, np.ndarray, int]] = []
        self._n_held = 0

    def add(self, pos: np.ndarray, pos_joint: np.ndarray, neg: np.ndarray, neg_joint: np.ndarray):
        """Windows (N, D) of each class and the joint (N,) each is of."""
        self._held += [(pos, pos_joint, 0), (neg, neg_joint, 1)]
        self._n_held += len(pos) + len(neg)
        if self._n_held >= self.BATCH:
            self._flush()

    def _flush(self) -> None:
        for cls in (0, 1):
            parts = [(f, j) for f, j, c in self._held if c == cls and len(f)]
            if not parts:
                continue
            feats = np.concatenate([f for f, _ in parts]).astype(np.float64)
            joint = np.concatenate([j for _, j in parts])
            for j in np.unique(joint):
                f = feats[joint == j]
                self.count[j, cls] += len(f)
                self.sums[j, cls] += f.sum(0)
                self.scatter[j] += f.T @ f
        self._held, self._n_held = [], 0

    def models(self) -> JointLooks:
        """One discriminant per joint; zero for a joint with fewer than two windows of a
        class (nobody labels it: it votes the same for every member)."""
        self._flush()
        n_joints, dim = self.sums.shape[0], self.sums.shape[2]
        weights = np.zeros((n_joints, dim), np.float32)
        biases = np.zeros(n_joints, np.float32)
        for j in range(n_joints):
            n_pos, n_neg = self.count[j]
            if n_pos < 2 or n_neg < 2:
                continue
            mp, mq = self.sums[j, 0] / n_pos, self.sums[j, 1] / n_neg
            cov = (self.scatter[j] - n_pos * np.outer(mp, mp) - n_neg * np.outer(mq, mq)) / (
                n_pos + n_neg
            )
            cov[np.diag_indices(dim)] += RIDGE * np.trace(cov) / dim
            w = np.linalg.solve(cov, mp - mq)
            weights[j] = w
            biases[j] = -0.5 * w @ (mp + mq)
        return JointLooks(weights, biases)


def _wrong_poses(all_poses, all_boxes, k, pose, box, rng) -> np.ndarray:
    """Poses wrong the way a consensus member is: other exemplars' poses placed in ``box``
    (each mirrored or not at random) and ``pose`` jittered.

    Parameters
    ----------
    all_poses : (K, J, 2) float, every exemplar's labelled joints (NaN where not labelled)
    all_boxes : (K, 4) float, their boxes (x, y, w, h)
    k : the exemplar being taught from (never its own pose among the others)
    pose : (J, 2) float, its joints as seen (mirrored or not)
    box : (4,) float, its box as seen
    rng : numpy Generator

    Returns
    -------
    (C, J, 2) float, C at most ``2 * WRONG_POSES``
    """
    others = np.delete(np.arange(len(all_poses)), k)
    chosen = rng.choice(others, min(WRONG_POSES, len(others)), replace=False)
    out = []
    for o in chosen:
        p, b = all_poses[o].copy(), all_boxes[o]
        if not (b[2] > 0 and b[3] > 0):
            continue
        if rng.random() < 0.5:
            p[:, 0] = 2 * b[0] + b[2] - p[:, 0]
        out.append((p - b[:2]) / b[2:] * box[2:] + box[:2])
    height = box[3]
    for _ in range(WRONG_POSES):
        out.append(pose + rng.normal(0.0, JITTER * height, pose.shape))
    return np.stack(out)


def look_votes(scores: np.ndarray, scale: float) -> np.ndarray:
    """Vote multipliers from the members' scores: 1 for the best-looking member at each joint.

    Parameters
    ----------
    scores : (M, J) float, :meth:`JointLooks.scores`, NaN where a member did not place a joint
    scale : score difference at which a vote falls by a factor of e

    Returns
    -------
    (M, J) float in (0, 1]; 1 where a joint is not placed (it has no vote there anyway)
    """
    s = np.asarray(scores, np.float64)
    if s.size == 0:
        return np.ones_like(s)
    best = np.nanmax(np.where(np.isfinite(s), s, -np.inf), axis=0, keepdims=True)
    out = np.exp((s - best) / scale)
    return np.where(np.isfinite(out), out, 1.0)
