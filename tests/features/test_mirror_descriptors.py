"""Mirrored descriptors by permutation equal descriptors computed on the flipped image."""

import numpy as np

from gbdb import synth
from gbdb.features import extract_features, prepare_rotations, rotated_descriptors
from gbdb.features.mirror import mirror_descriptors, mirror_permutation


def test_permutation_is_an_involution():
    perm = mirror_permutation()
    assert sorted(perm) == list(range(192))
    assert np.array_equal(perm[perm], np.arange(192))


def test_mirrored_descriptors_match_the_flipped_image():
    fig = synth.render_figure(synth.walking_pose(0.2), rng=4)
    feats = extract_features(fig.image, fig.mask, role="exemplar", rng=0)
    flipped = np.ascontiguousarray(fig.image[:, ::-1])
    fmask = np.ascontiguousarray(fig.mask[:, ::-1])
    w = fig.image.shape[1]
    xy = feats.xy.astype(np.float64).copy()
    xy[:, 0] = w - xy[:, 0]
    stack = prepare_rotations(flipped, fmask)
    direct = rotated_descriptors(stack, xy, np.zeros(1))[0]
    permuted = mirror_descriptors(feats.descriptors)
    unpermuted = feats.descriptors

    def rel(a, b):
        return np.linalg.norm(a - b, axis=1) / np.maximum(np.linalg.norm(b, axis=1), 1e-6)

    good, control = np.median(rel(permuted, direct)), np.median(rel(unpermuted, direct))
    assert good < 0.1, good
    assert control > 3 * good, (good, control)
