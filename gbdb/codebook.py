"""A visual vocabulary of GB descriptors, and the word histograms the retrieval index ranks by.

The prefilter scores an exemplar by the mean, over its points, of the cost of its best query
point. Replace each exemplar point by the nearest word of a vocabulary and that mean becomes a
dot product: the exemplar's histogram of words (fixed at add time) with the query's cost of each
word (``cost_w = min_q |c_w - q|``, computed once per query). So one matrix product ranks a whole
library, and only the best few hundred sides need their descriptors read. This is the bag of
visual words of Sivic and Zisserman (ICCV 2003) scored with the asymmetric distance of Jégou,
Douze and Schmid (product quantization, PAMI 2011): the query is not quantised, only the library.

Descriptors are compared at unit length (``gbdb.features.distance``), so the vocabulary is a
spherical k-means: centres of unit rows, scaled back to unit length.
"""

from __future__ import annotations

import hashlib

import numpy as np

from gbdb.errors import InputError

#: Words in a vocabulary (``benchmarks/bench_index.py`` measures the choice).
DEFAULT_WORDS = 512
#: Descriptors a vocabulary is trained on at most, drawn from the training exemplars.
TRAIN_SAMPLES = 20_000


def _unit(d: np.ndarray) -> np.ndarray:
    d = np.asarray(d, np.float32)
    return d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), np.float32(1e-6))


def train_vocabulary(
    descriptors: np.ndarray, words: int = DEFAULT_WORDS, seed: int = 0, iterations: int = 10
) -> np.ndarray:
    """Spherical k-means centres of descriptors (Dhillon and Modha, Machine Learning 2001).

    Each iteration assigns every descriptor to its most similar centre (one matrix product) and
    moves each centre to the normalised sum of its members; a centre left without members is
    moved to the descriptor its centre fits worst. Started from distinct descriptors drawn with
    ``seed``, so the same input gives the same vocabulary.

    Parameters
    ----------
    descriptors : (N, D) float, N >= words
    words : how many centres
    seed : seed of the sample and of the starting centres
    iterations : assignment rounds

    Returns
    -------
    (words, D) float32, unit rows
    """
    x = _unit(descriptors)
    if len(x) < words:
        raise InputError(f"{len(x)} descriptors cannot train a vocabulary of {words} words")
    rng = np.random.default_rng(seed)
    if len(x) > TRAIN_SAMPLES:
        x = x[np.sort(rng.choice(len(x), TRAIN_SAMPLES, replace=False))]
    centres = x[np.sort(rng.choice(len(x), words, replace=False))].copy()
    for _ in range(iterations):
        sim = x @ centres.T
        nearest = np.argmax(sim, axis=1)
        counts = np.bincount(nearest, minlength=words)
        order = np.argsort(nearest, kind="stable")
        present = np.flatnonzero(counts)
        starts = np.concatenate([[0], np.cumsum(counts[present])[:-1]])
        sums = np.zeros_like(centres)
        sums[present] = np.add.reduceat(x[order], starts, axis=0)
        empty = np.flatnonzero(counts == 0)
        if len(empty):
            worst = np.argsort(sim[np.arange(len(x)), nearest], kind="stable")[: len(empty)]
            sums[empty] = x[worst]
        centres = _unit(sums)
    return centres


def vocabulary_hash(vocabulary: np.ndarray) -> str:
    """A short name of a vocabulary's content: codes are only comparable under the same one."""
    v = np.ascontiguousarray(vocabulary, np.float32)
    return hashlib.sha256(v.tobytes() + str(v.shape).encode()).hexdigest()[:16]


def encode(descriptors: np.ndarray, vocabulary: np.ndarray) -> np.ndarray:
    """An exemplar's word histogram: the share of its points nearest each word.

    Parameters
    ----------
    descriptors : (N, D) float, the exemplar's descriptors as stored
    vocabulary : (W, D) float32 unit rows

    Returns
    -------
    (W,) float32, summing to 1 (all zero for an exemplar without points)
    """
    hist = np.zeros(len(vocabulary), np.float32)
    if len(descriptors) == 0:
        return hist
    nearest = np.argmax(_unit(descriptors) @ vocabulary.T, axis=1)
    hist += np.bincount(nearest, minlength=len(vocabulary)).astype(np.float32)
    return hist / np.float32(len(descriptors))
