"""Exemplars prepared for the store: silhouettes found, features computed, points labelled by
part, then handed to :class:`gbdb.store.library.Library`, which keeps them.

The store is a leaf that knows nothing of vision; every operation that needs vision on the way in
(adding an exemplar, relabelling it, recomputing descriptors, repairing a check) goes through
here, so the command line, COCO import, the label page and the demo add exemplars the same way.
"""

from __future__ import annotations

import os
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gbdb import imageio
from gbdb.errors import DuplicateError, GbdbError, InputError, NotFoundError
from gbdb.features import extract_features, label_points
from gbdb.featureset import Features, SilhouetteShape
from gbdb.fileio import sha256_hex
from gbdb.joints import JointLabel, joints_array, validate_joints, validate_part_masks
from gbdb.matching.centres import row_centres
from gbdb.segmentation.foreground import exemplar_silhouette
from gbdb.segmentation.partmasks import default_part_masks
from gbdb.segmentation.prior import ShapePrior
from gbdb.silhouette import mask_bbox, shape_code
from gbdb.skeleton import DEFAULT_TEMPLATE, Skeleton, load_template
from gbdb.store.library import CheckReport, EmptyPhotoInfo, ExemplarInfo, Library


@dataclass
class PreparedExemplar:
    """One person in one image, ready for the store.

    Attributes
    ----------
    data : the image file's bytes
    size : (H, W)
    silhouette : (H, W) bool
    estimated : whether GrabCut estimated the silhouette
    bbox : (x, y, w, h) of the person
    joints : validated, template order
    part_masks : edited part masks, part name -> (H, W) bool
    features : Features for the library's parameters
    point_parts : (N,) int8, each point's part index (-1 none)
    skeleton : the template
    shape : the silhouette's shape as matching uses it (:func:`silhouette_shape`)
    """

    data: bytes
    size: tuple[int, int]
    silhouette: np.ndarray
    estimated: bool
    bbox: tuple[float, float, float, float]
    joints: list[JointLabel]
    part_masks: dict[str, np.ndarray]
    features: Features
    point_parts: np.ndarray
    skeleton: Skeleton
    shape: SilhouetteShape | None = None


def silhouette_shape(silhouette: np.ndarray) -> SilhouetteShape | None:
    """What matching needs of an exemplar's silhouette (box, shape code, row middles), computed
    once when the exemplar is stored; None for an empty silhouette.

    Parameters
    ----------
    silhouette : (H, W) bool
    """
    box = mask_bbox(silhouette)
    if box is None:
        return None
    box = tuple(float(v) for v in box)
    centres = row_centres(silhouette, box[3])
    return SilhouetteShape(box, shape_code(silhouette), centres)


def exemplar_features(pixels: np.ndarray, silhouette: np.ndarray, image_sha256: str, params):
    """An exemplar's features; the sampling's seed comes from the image's content, so the same
    exemplar always gets the same points, on any machine."""
    seed = int(image_sha256[:8], 16)
    return extract_features(pixels, silhouette, role="exemplar", params=params, rng=seed)


def point_parts(
    xy: np.ndarray,
    skeleton: Skeleton,
    joints: list[JointLabel],
    silhouette: np.ndarray,
    person_height: float,
    edited: dict[str, np.ndarray],
) -> np.ndarray:
    """Each feature point's part: by the user's edited part masks, else the default ones.

    Returns
    -------
    (N,) int8, index into ``skeleton.parts``, -1 for none
    """
    jxy, _ = joints_array(joints, skeleton)
    masks = default_part_masks(skeleton, jxy, silhouette, person_height=person_height)
    masks.update(edited)
    if len(xy) == 0 or not masks:
        return np.full(len(xy), -1, np.int8)
    return np.asarray(label_points(xy, masks, skeleton), np.int8)


def _silhouette_from(mask, pixels: np.ndarray, what: str) -> np.ndarray:
    h, w = pixels.shape[:2]
    if isinstance(mask, np.ndarray):
        silhouette = np.asarray(mask)
        if silhouette.shape != (h, w):
            raise InputError(
                f"mask of size {silhouette.shape[1]} x {silhouette.shape[0]} does not match the "
                f"image's {w} x {h}"
            )
        if silhouette.dtype != bool:
            if not np.all(np.isin(silhouette, (0, 1, 255))):
                raise InputError(f"{what}: mask is not binary")
            silhouette = silhouette > 0
        return silhouette
    if isinstance(mask, bytes):
        return imageio.decode_mask(mask, (h, w))
    return imageio.load_mask(mask, (h, w))


def prepare_exemplar(
    library: Library,
    image: str | os.PathLike | bytes,
    *,
    mask: str | os.PathLike | bytes | np.ndarray | None = None,
    background: str | os.PathLike | np.ndarray | None = None,
    bbox: tuple[float, float, float, float] | None = None,
    joints: list[JointLabel] | None = None,
    part_masks: dict[str, np.ndarray] | None = None,
    template: str | Skeleton,
    original_name: str | None = None,
    decoded: np.ndarray | None = None,
) -> PreparedExemplar:
    """Everything the store keeps of one person, computed and checked, nothing written.

    Parameters
    ----------
    library : the library it is for (its parameters, shape prior and duplicates)
    image : path or the file's bytes
    mask : the person's silhouette: a path, PNG bytes or an (H, W) bool array
    background : an empty plate of the same scene, for background subtraction
    bbox : (x, y, w, h) of the person; default the silhouette's box. Without a mask or
        background, GrabCut estimates the silhouette from this box (or from the joints' box
        plus a margin) and the exemplar is marked as estimated.
    joints : labelled joints (validated against the template and the image)
    part_masks : edited part masks, part name -> (H, W) bool
    template : a template name or a Skeleton
    original_name : the image's file name, for the catalog
    decoded : the image already decoded (H, W, 3) uint8, to avoid decoding twice

    Raises
    ------
    InputError, NotFoundError, DuplicateError
    """
    if isinstance(image, bytes):
        data, what = image, original_name or "image"
    else:
        data, what = imageio.read_bytes(image), str(image)
    pixels = decoded if decoded is not None else imageio.decode_image(data, what)
    h, w = pixels.shape[:2]
    skel = template if isinstance(template, Skeleton) else load_template(template)
    joints = validate_joints(list(joints or []), skel, (h, w))
    if mask is not None:
        silhouette, estimated = _silhouette_from(mask, pixels, what), False
    else:
        plate = background
        if plate is not None and not isinstance(plate, np.ndarray):
            plate = imageio.load_image(plate)
        jxy = joints_array(joints, skel)[0] if joints else None
        limbs = [(skel.joint_index(a), skel.joint_index(b)) for a, b in skel.edges]
        prior = shape_prior(library) if plate is None and bbox is not None else None
        silhouette, estimated = exemplar_silhouette(
            pixels,
            background=plate,
            bbox=bbox,
            joints_xy=jxy,
            limbs=limbs,
            prior=prior,
            params=library.params.segmentation,
            what=what,
        )
    if not silhouette.any():
        raise InputError(f"{what}: the silhouette is empty")
    box = mask_bbox(silhouette) if bbox is None else bbox
    box = tuple(float(v) for v in box)
    if box[2] <= 0 or box[3] <= 0:
        raise InputError(f"{what}: box {box} has no area")
    edited = {
        part: m
        for part, m in validate_part_masks(part_masks, skel, (h, w)).items()
        if m is not None
    }
    image_sha = sha256_hex(data)
    dup = library.find_duplicate(image_sha, skel.name, box)
    if dup is not None:
        raise DuplicateError(f"{what}: this person is already exemplar {dup}")
    features = exemplar_features(pixels, silhouette, image_sha, library.params)
    parts = point_parts(features.xy, skel, joints, silhouette, box[3], edited)
    return PreparedExemplar(
        data=data,
        size=(h, w),
        silhouette=silhouette,
        estimated=estimated,
        bbox=box,
        joints=joints,
        part_masks=edited,
        features=features,
        point_parts=parts,
        skeleton=skel,
        shape=silhouette_shape(silhouette),
    )


def add_exemplar(
    library: Library,
    image: str | os.PathLike | bytes,
    *,
    mask=None,
    background=None,
    bbox: tuple[float, float, float, float] | None = None,
    joints: list[JointLabel] | None = None,
    part_masks: dict[str, np.ndarray] | None = None,
    template: str | Skeleton | None = None,
    sequence: str | None = None,
    source: str | None = None,
    external_id: str | None = None,
    extra: dict | None = None,
    original_name: str | None = None,
    decoded: np.ndarray | None = None,
) -> ExemplarInfo:
    """Prepare one person (:func:`prepare_exemplar`) and store it.

    ``template`` defaults to the database's (:func:`default_template`); the other parameters
    are :func:`prepare_exemplar`'s and the catalog fields of
    :meth:`gbdb.store.library.Library.add_exemplar`.

    Returns
    -------
    ExemplarInfo, as stored

    Raises
    ------
    InputError, NotFoundError, DuplicateError
        Before anything is written.
    """
    if not isinstance(image, bytes):
        original_name = original_name or Path(image).name
    what = original_name if isinstance(image, bytes) else str(image)
    if template is None:
        template = default_template(library)
    prepared = prepare_exemplar(
        library,
        image,
        mask=mask,
        background=background,
        bbox=bbox,
        joints=joints,
        part_masks=part_masks,
        template=template,
        original_name=original_name,
        decoded=decoded,
    )
    return store_prepared(
        library,
        prepared,
        sequence=sequence,
        source=source,
        external_id=external_id,
        extra=extra,
        original_name=original_name,
        what=what,
    )


def add_empty_photo(
    library: Library,
    image: str | os.PathLike,
    *,
    sequence: str | None = None,
) -> EmptyPhotoInfo:
    """Store a photo with nobody in it, which the person detector learns as "not a person"
    and calibrates its scores on (:func:`gbdb.pipeline.people.person_detector`).

    Raises
    ------
    InputError, DuplicateError
        Before anything is written: the photo does not decode as a colour image, holds an
        exemplar or is stored as empty already.
    """
    data, what = imageio.read_bytes(image), str(image)
    pixels = imageio.decode_image(data, what)
    return library.add_empty_photo(
        data, size=pixels.shape[:2], sequence=sequence, original_name=Path(image).name, what=what
    )


def store_prepared(
    library: Library,
    prepared: PreparedExemplar,
    *,
    sequence: str | None = None,
    source: str | None = None,
    external_id: str | None = None,
    extra: dict | None = None,
    original_name: str | None = None,
    what: str | None = None,
) -> ExemplarInfo:
    """Store an exemplar :func:`prepare_exemplar` made, possibly in another process (a
    cluster's worker): files first, the catalog row last, as every add.

    Parameters
    ----------
    library : Library
    prepared : PreparedExemplar
    sequence, source, external_id, extra, original_name, what : as in
        :meth:`gbdb.store.library.Library.add_exemplar`

    Returns
    -------
    ExemplarInfo, as stored

    Raises
    ------
    InputError, DuplicateError, ParameterMismatchError
        Before anything is written (a duplicate that was committed since the preparation
        among them).
    """
    return library.add_exemplar(
        prepared.data,
        size=prepared.size,
        silhouette=prepared.silhouette,
        features=prepared.features,
        point_parts=prepared.point_parts,
        template=prepared.skeleton,
        shape=prepared.shape,
        joints=prepared.joints,
        part_masks=prepared.part_masks,
        bbox=prepared.bbox,
        mask_estimated=prepared.estimated,
        sequence=sequence,
        source=source,
        external_id=external_id,
        extra=extra,
        original_name=original_name,
        what=what,
    )


def default_template(library: Library) -> str:
    """The template new exemplars get: the database's when all its exemplars share one, else
    the built-in default."""
    names = library.templates()
    return names[0] if len(names) == 1 else DEFAULT_TEMPLATE


def set_joints(library: Library, exemplar_id: int, joints: list[JointLabel], **kw) -> ExemplarInfo:
    """Replace an exemplar's joints; see :func:`set_labels`."""
    return set_labels(library, exemplar_id, joints=joints, **kw)


def set_part_masks(
    library: Library, exemplar_id: int, masks: dict[str, np.ndarray | None], **kw
) -> ExemplarInfo:
    """Replace (or, with None, reset) edited part masks; see :func:`set_labels`."""
    return set_labels(library, exemplar_id, part_masks=masks, **kw)


def set_labels(
    library: Library,
    exemplar_id: int,
    *,
    joints: list[JointLabel] | None = None,
    part_masks: dict[str, np.ndarray | None] | None = None,
    expected_version: int | None = None,
    template: str | None = None,
) -> ExemplarInfo:
    """Replace an exemplar's joints and/or edited part masks, its points relabelled by part.

    Parameters as :meth:`gbdb.store.library.Library.set_labels`; the stored descriptor file
    itself stays as it is, only each point's part changes.
    """
    info = library.get(exemplar_id)
    skel = load_template(template) if template else library.skeleton(info.template)
    size = (info.height, info.width)
    new_joints = validate_joints(list(joints if joints is not None else info.joints), skel, size)
    edited = library.edited_masks(info)
    for part, m in validate_part_masks(part_masks, skel, size).items():
        if m is None:
            edited.pop(part, None)
        else:
            edited[part] = m
    parts = None
    if info.descriptor_file is not None:
        xy = library.load_features(info)[0].xy
        parts = point_parts(xy, skel, new_joints, library.load_mask(info), info.bbox[3], edited)
    return library.set_labels(
        exemplar_id,
        joints=joints,
        part_masks=part_masks,
        expected_version=expected_version,
        template=template,
        point_parts=parts,
    )


def reindex_one(library: Library, info: ExemplarInfo) -> None:
    """Recompute one exemplar's features and parts for the library's parameters."""
    pixels = library.load_image(info)
    silhouette = library.load_mask(info)
    features = exemplar_features(pixels, silhouette, info.image_sha256, library.params)
    skel = library.skeleton(info.template)
    edited = library.edited_masks(info)
    parts = point_parts(features.xy, skel, info.joints, silhouette, info.bbox[3], edited)
    library.replace_descriptors(info, features, parts, silhouette_shape(silhouette))


def reindex(
    library: Library,
    progress: Callable[[int, int], None] | None = None,
    force: bool = False,
) -> int:
    """Compute descriptors for every exemplar that lacks them for the library's parameters.

    Each exemplar is committed on its own, so an interrupted reindex resumes where it stopped.

    Returns
    -------
    int, the number of exemplars (re)computed
    """
    todo = library.needs_descriptors(force)
    for k, info in enumerate(todo):
        reindex_one(library, info)
        if progress:
            progress(k + 1, len(todo))
    return len(todo)


def store_shapes(library: Library, progress: Callable[[int, int], None] | None = None) -> int:
    """Store the silhouette's shape with the descriptors of every exemplar whose descriptor file
    predates it (format 1), so that matching them decodes no mask (``gbdb db upgrade``).

    Each exemplar's file is replaced as a reindex replaces it (new file first, rows swapped in
    one transaction), its features and parts kept as they are, so an interrupted run resumes.

    Returns
    -------
    int, the exemplars given a shape
    """
    todo = []
    for info in library.list():
        if info.descriptor_file is None:
            continue
        try:
            _, _, shape = library.load_ready(info)
        except GbdbError:
            continue  # damaged or of other parameters: `check` and `reindex` deal with it
        if shape is None:
            todo.append(info)
    for k, info in enumerate(todo):
        features, parts, _ = library.load_ready(info)
        library.replace_descriptors(
            info, features, parts, silhouette_shape(library.load_mask(info))
        )
        if progress:
            progress(k + 1, len(todo))
    return len(todo)


def check(library: Library, repair: bool = False) -> CheckReport:
    """:meth:`Library.check`, and with ``repair`` the missing descriptor files recomputed.

    An exemplar whose descriptors cannot be recomputed (its image or silhouette is missing or
    unreadable too) stays in ``missing_descriptors`` and the reason goes to ``damaged``: check
    reports what it cannot mend instead of failing on it.
    """
    report = library.check(repair=repair)
    if repair:
        left = []
        for ex_id in report.missing_descriptors:
            try:
                info = library.get(ex_id)
            except NotFoundError:  # removed since the check read it: nothing to recompute
                continue
            try:
                reindex_one(library, info)
            except (GbdbError, OSError) as exc:  # its image or silhouette is gone too
                left.append(ex_id)
                report.damaged.append(f"exemplar {ex_id}: descriptors not recomputed ({exc})")
                continue
            report.repaired.append(f"recomputed descriptors of exemplar {ex_id}")
        report.missing_descriptors = left
    return report


def part_masks(
    library: Library, info: ExemplarInfo, mask: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Each part's mask: the user's edited one where there is one, else the default."""
    skel = library.skeleton(info.template)
    mask = library.load_mask(info) if mask is None else mask
    xy, _ = joints_array(info.joints, skel)
    out = default_part_masks(skel, xy, mask, person_height=info.bbox[3])
    out.update(library.edited_masks(info))
    return out


_PRIORS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def shape_prior(library: Library) -> ShapePrior | None:
    """The exemplars' given silhouettes, for GrabCut (``gbdb.segmentation``).

    Only silhouettes that were not themselves estimated count. At most
    ``SegmentationParams.prior_masks`` of the library's settings are read,
    evenly spaced by id so the result does not depend on when it is asked; the prior is kept
    per library until that set changes.

    Returns
    -------
    ShapePrior, or None when no exemplar has a given silhouette
    """
    max_masks = library.params.segmentation.prior_masks
    infos = [i for i in library.summaries() if not i.mask_estimated]
    if not infos:
        return None
    step = max(1, -(-len(infos) // max_masks))
    chosen = infos[::step]
    key = (max_masks, tuple(i.id for i in chosen))
    cached = _PRIORS.get(library)
    if cached is None or cached[0] != key:
        full = library.list(ids=[i.id for i in chosen])
        cached = (key, ShapePrior.from_masks(library.load_mask(i) for i in full))
        _PRIORS[library] = cached
    return cached[1]
