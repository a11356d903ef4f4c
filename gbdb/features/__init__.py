"""Oriented channels, geometric blur descriptors (rotated by steering) and edge sampling.

The public API::

    extract_features(image, mask, role=..., params=..., rng=...) -> Features
    prepare_rotations(image, mask, params=..., bbox=None) -> ChannelStack
    rotated_descriptors(stack, xy, thetas) -> (T, N, D)
    gb_costs(rotated, query_desc, candidates) -> (T, N, k)
    label_points(xy, part_masks, skeleton) -> (N,)
"""

from gbdb.features.blur import ChannelStack, descriptors, prepare_rotations, rotated_descriptors
from gbdb.features.distance import gb_costs
from gbdb.features.extract import descriptor_dim, extract_features
from gbdb.features.point_parts import label_points
from gbdb.featureset import Features

__all__ = [
    "ChannelStack",
    "Features",
    "descriptor_dim",
    "descriptors",
    "extract_features",
    "gb_costs",
    "label_points",
    "prepare_rotations",
    "rotated_descriptors",
]
