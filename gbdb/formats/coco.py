"""COCO keypoint files: import into a library and export from it, losslessly.

Import reads images and masks under one root folder (the file's, or one given) and refuses names
that leave it; keypoints ``[x, y, v]`` (v: 2 visible, 1 occluded, 0 absent), the silhouette from
``mask_file`` (where present), else ``segmentation`` (polygons or RLE), else GrabCut from
``bbox``. A malformed field refuses its annotation alone. Fields gbdb does not interpret are kept
and given back by export. Export writes inside its own folder, one name per file, every field
COCO requires, visibility as v (absent and never-placed joints as 0, 0, 0, the latter also named
in the extra field ``gbdb_unlabelled``), the silhouette as ``mask_file`` PNGs and uncompressed
RLE, and edited part masks in the extra field ``gbdb_part_masks`` (documented in
``docs/coco-export.md``).

References
----------
T.-Y. Lin et al. Microsoft COCO: common objects in context. ECCV 2014.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath

import numpy as np

from gbdb import imageio, rle
from gbdb.errors import DuplicateError, GbdbError, InputError
from gbdb.joints import JointLabel
from gbdb.pipeline import (
    add_empty_photo,
    add_exemplar,
    part_masks,
    prepare_exemplar,
    store_prepared,
)
from gbdb.skeleton import Skeleton, builtin_template_names, derive_template, load_template
from gbdb.store.library import EmptyPhotoInfo, ExemplarInfo, Library

V_OF = {"visible": 2, "occluded": 1, "absent": 0}
VIS_OF = {2: "visible", 1: "occluded", 0: "absent"}

# Fields that gbdb reads itself; everything else in an image or annotation record is kept.
_IMAGE_FIELDS = {"id", "file_name", "width", "height", "sequence"}
_ANN_FIELDS = {
    "id",
    "image_id",
    "category_id",
    "keypoints",
    "num_keypoints",
    "segmentation",
    "bbox",
    "mask_file",
    "gbdb_part_masks",
    "gbdb_unlabelled",
}


@dataclass
class ImportReport:
    """What :func:`import_coco` did.

    Attributes
    ----------
    added : the exemplars added
    refused : (what, reason) of the people that could not be added
    existing : (what, reason) of the people already in the database (same image, box and
        template), not added again; kept apart from ``refused`` because re-running an import
        meets every one of them
    notes : how the template was chosen
    template : its name
    empty_added : the empty photos added (``empty_images``: the images with no annotation)
    empty_existing : how many of those images were stored as empty photos already (not an
        error: an import is run again after adding to its file)
    """

    added: list[ExemplarInfo] = field(default_factory=list)
    refused: list[tuple[str, str]] = field(default_factory=list)
    existing: list[tuple[str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    template: str = ""
    empty_added: list[EmptyPhotoInfo] = field(default_factory=list)
    empty_existing: int = 0


def _load_json(path: Path) -> dict:
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        data = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a COCO object with images, annotations, categories")
    for key in ("images", "annotations", "categories"):
        if not isinstance(data.get(key), list):
            raise InputError(f"{path}: missing the list {key!r}")
    return data


def safe_relative_name(name: object) -> str | None:
    """Why ``name`` is not a plain relative file name inside its folder, or None when it is.

    Only the text is looked at (no file system): absolute paths (POSIX or Windows, drive letters
    included) and ``..`` components are refused, since either can name a file outside the folder
    the name is meant to be read from or written to.
    """
    if not isinstance(name, str):
        return f"is {type(name).__name__} {_show(name, 100)}, not a file name"
    # a folder's name ("", ".", "sub/") would be read or written as the folder itself
    if PurePosixPath(name).name in ("", ".") or name.endswith(("/", "\\")) or "\x00" in name:
        return f"{_show(name, 100)} is not a file name"
    win = PureWindowsPath(name)
    if PurePosixPath(name).is_absolute() or win.drive or win.root:
        return f"{_show(name, 100)} is an absolute path"
    if ".." in win.parts:  # Windows parsing splits on both separators
        return f"{_show(name, 100)} has a '..' component"
    return None


def resolve_under(root: Path, name: object, what: str) -> Path:
    """``root / name``, refused unless it stays inside ``root`` once symlinks are followed.

    Parameters
    ----------
    root : the folder names are read from
    name : a file name from the COCO file
    what : the record and field, for the message (``"image 3 file_name"``)

    Raises
    ------
    InputError
        The name is not a string, is absolute, has a ``..`` component, or resolves (through a
        symlink) outside ``root``.
    """
    why = safe_relative_name(name)
    if why is None and not (root / name).resolve().is_relative_to(root.resolve()):
        why = f"{_show(name, 100)} resolves outside {root} (through a symlink)"
    if why is not None:
        raise InputError(f"{what} {why}; names must stay inside {root}")
    return root / name


def choose_template(
    category: dict, template: str | None, annotations: list[dict] | None = None
) -> tuple[Skeleton, list[str]]:
    """The template for a COCO category: the one named, a built-in one with the same keypoint
    names in the same order, or one derived from the category's skeleton."""
    names = category.get("keypoints")
    if not isinstance(names, list) or not names:
        raise InputError("the person category has no 'keypoints' list")
    if not all(isinstance(n, str) and n for n in names) or len(set(names)) != len(names):
        raise InputError("the person category's 'keypoints' are not distinct joint names")
    if template:
        skel = load_template(template)
        if list(skel.joints) != list(names):
            missing = set(names) - set(skel.joints)
            if missing:
                raise InputError(
                    f"template {template!r} lacks the file's keypoints {', '.join(sorted(missing))}"
                )
        return skel, [f"template {skel.name} (as asked)"]
    for name in builtin_template_names():
        skel = load_template(name)
        if list(skel.joints) == list(names):
            return skel, [f"template {skel.name} (its joints match the file's keypoints)"]
    edges = []
    for e in category.get("skeleton") or []:
        try:
            a, b = int(e[0]) - 1, int(e[1]) - 1
            if a < 0 or b < 0:  # 1-based: a 0 would silently name the last joint
                raise IndexError
            edges.append((names[a], names[b]))
        except (TypeError, ValueError, IndexError, KeyError, OverflowError):
            raise InputError(f"malformed skeleton edge {_show(e)}") from None
    lengths: dict[tuple[str, str], list[float]] = {}
    heights = []
    for ann in annotations or []:
        kp = ann.get("keypoints")
        try:  # a malformed annotation is refused later, with its reason; here it only drops out
            kp = np.asarray(kp if isinstance(kp, list) else [], float).reshape(-1, 3)
        except (TypeError, ValueError, OverflowError):
            continue
        if len(kp) != len(names) or not np.isfinite(kp).all():
            continue
        ok = kp[:, 2] > 0
        if ok.sum() >= 2:
            heights.append(np.ptp(kp[ok, 1]))
        for a, b in edges:
            ia, ib = names.index(a), names.index(b)
            if ok[ia] and ok[ib]:
                lengths.setdefault((a, b), []).append(float(np.hypot(*(kp[ia, :2] - kp[ib, :2]))))
    med = {k: float(np.median(v)) for k, v in lengths.items()}
    min_len = 0.1 * float(np.median(heights)) if heights else 0.0
    skel, notes = derive_template(
        f"derived-{category.get('name', 'person')}-{len(names)}", list(names), edges, med, min_len
    )
    return skel, ["derived a template: " + "; ".join(notes)]


def segmentation_mask(seg, shape: tuple[int, int], what: str) -> np.ndarray | None:
    """A COCO ``segmentation`` (RLE or polygons) as an (H, W) bool mask; None when absent.

    ``what`` names the field in messages. A malformed one (wrong types, non-finite numbers, an
    RLE of another size than ``shape``) is refused before anything is decoded.
    """
    _check_segmentation(seg, what)
    if isinstance(seg, dict):
        return _decode_rle(seg, shape, what)
    if isinstance(seg, list) and seg:
        m = np.zeros(shape, bool)
        for poly in seg:
            pts = np.asarray(poly, float).reshape(-1, 2)
            if len(pts) >= 3:
                m ^= polygon_mask(pts, shape)
        return m
    return None


def polygon_mask(xy: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Pixels whose centres lie inside a polygon (even-odd rule).

    Parameters
    ----------
    xy : (N, 2) vertices in pixel-corner coordinates (COCO's).
    shape : (H, W)

    Returns
    -------
    (H, W) bool. A w x h axis-aligned rectangle covers exactly w * h pixels, which OpenCV's
    fillPoly (boundary pixels included) does not give.
    """
    h, w = shape
    out = np.zeros(shape, bool)
    a = xy
    b = np.roll(xy, -1, axis=0)
    ys = np.arange(h) + 0.5
    # edges crossing each row's centre line, half-open in y so shared vertices count once
    lo = np.minimum(a[:, 1], b[:, 1])
    hi = np.maximum(a[:, 1], b[:, 1])
    cross = (ys[:, None] >= lo[None]) & (ys[:, None] < hi[None])  # (H, E)
    dy = np.where(b[:, 1] == a[:, 1], 1.0, b[:, 1] - a[:, 1])
    xs = a[None, :, 0] + (ys[:, None] - a[None, :, 1]) * (b[:, 0] - a[:, 0])[None] / dy[None]
    centres = np.arange(w) + 0.5
    for r in np.nonzero(cross.any(axis=1))[0]:
        xr = np.sort(xs[r, cross[r]])
        for x0, x1 in zip(xr[0::2], xr[1::2], strict=False):
            out[r, (centres >= x0) & (centres < x1)] = True
    return out


def _show(value: object, limit: int = 40) -> str:
    """A value for a one-line message, cut short: a malformed field can be megabytes long."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _label(value: object) -> str:
    """An id or name as written in messages: as it is when short, else cut short."""
    if isinstance(value, int | str) and not isinstance(value, bool) and len(str(value)) <= 40:
        return str(value)
    return _show(value)


def _number(value: object, label: str) -> float:
    """A JSON number as a finite float, else InputError naming the field."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{label} {_show(value)} is not a number")
    try:
        out = float(value)
    except OverflowError:  # an integer past float's range
        out = math.inf
    if not math.isfinite(out):
        raise InputError(f"{label} {_show(value)} is not finite")
    return out


def _check_id(value: object, label: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int | str):
        raise InputError(f"{label} {_show(value)} is not an integer or string")


def _check_rle(seg: object, label: str) -> None:
    """Refuse an RLE whose fields have the wrong types, before anything is decoded."""
    if not isinstance(seg, dict):
        raise InputError(f"{label} {_show(seg)} is not an RLE object")
    size = seg.get("size")
    if not (
        isinstance(size, list)
        and len(size) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in size)
    ):
        raise InputError(f"{label} size {_show(size)} is not [height, width]")
    counts = seg.get("counts")
    if isinstance(counts, str):
        return
    if not isinstance(counts, list) or not all(
        isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in counts
    ):
        raise InputError(f"{label} counts {_show(counts)} is neither a string nor a list of counts")


def _decode_rle(seg: object, shape: tuple[int, int], label: str) -> np.ndarray:
    _check_rle(seg, label)
    try:
        return rle.decode(seg, shape)  # compares the size with the image before decoding
    except InputError as exc:
        raise InputError(f"{label}: {exc}") from None


def _parse_joints(kp: object, skel: Skeleton) -> list[JointLabel]:
    """An annotation's ``keypoints`` as joint labels; [] when it has none."""
    if kp is None or kp == []:
        return []
    if not isinstance(kp, list):
        raise InputError(f"keypoints {_show(kp)} is not a list [x, y, v, ...]")
    if len(kp) != 3 * len(skel.joints):
        raise InputError(
            f"keypoints has {len(kp)} numbers, but template {skel.name} needs "
            f"{3 * len(skel.joints)} (x, y, v for {len(skel.joints)} joints)"
        )
    joints = []
    for j, name in enumerate(skel.joints):
        x = _number(kp[3 * j], f"keypoints[{3 * j}] ({name} x)")
        y = _number(kp[3 * j + 1], f"keypoints[{3 * j + 1}] ({name} y)")
        v = kp[3 * j + 2]
        if isinstance(v, bool) or not isinstance(v, int | float) or v not in VIS_OF:
            raise InputError(f"keypoints[{3 * j + 2}] ({name} v) {_show(v)} is not 0, 1 or 2")
        vis = VIS_OF[int(v)]
        joints.append(JointLabel(name, vis, *((None, None) if vis == "absent" else (x, y))))
    return joints


def _drop_unlabelled(joints: list[JointLabel], names: object, skel: Skeleton) -> list[JointLabel]:
    """The joints without those ``gbdb_unlabelled`` names: COCO's v = 0 cannot tell a joint
    never placed from one labelled absent, and gbdb keeps the difference (an unlabelled
    joint is one missing from the list)."""
    if names is None:
        return joints
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise InputError(f"gbdb_unlabelled {_show(names)} is not a list of joint names")
    by_name = {j.name: j for j in joints}
    for name in names:
        skel.joint_index(name)  # an unknown name is refused with it
        j = by_name.get(name)
        if j is not None and j.visibility != "absent":
            raise InputError(f"gbdb_unlabelled names {name!r}, but its keypoint is {j.visibility}")
    return [j for j in joints if j.name not in set(names)]


def _parse_bbox(bbox: object) -> tuple[float, float, float, float] | None:
    if bbox is None:
        return None
    if not isinstance(bbox, list) or len(bbox) != 4:
        raise InputError(f"bbox {_show(bbox)} is not [x, y, w, h]")
    return tuple(_number(v, f"bbox[{i}]") for i, v in enumerate(bbox))


def _check_segmentation(seg: object, label: str) -> None:
    """Refuse a ``segmentation`` that is neither polygons nor RLE, before anything is decoded."""
    if seg is None or seg == []:
        return
    if isinstance(seg, dict):
        _check_rle(seg, label)
        return
    if not isinstance(seg, list):
        raise InputError(f"{label} {_show(seg)} is neither polygons nor RLE")
    for i, poly in enumerate(seg):
        if not isinstance(poly, list) or len(poly) % 2:
            raise InputError(f"{label}[{i}] {_show(poly)} is not a polygon [x, y, x, y, ...]")
        for k, v in enumerate(poly):
            _number(v, f"{label}[{i}][{k}]")


@dataclass
class _Person:
    """One annotation's fields, checked: everything :func:`add_exemplar` needs but the pixels."""

    image: dict
    image_file: Path
    joints: list[JointLabel]
    bbox: tuple[float, float, float, float] | None
    mask_file: Path | None
    segmentation: object
    part_masks: dict
    sequence: str | None


def _index_images(records: list, report: ImportReport, path: Path) -> tuple[dict, dict]:
    """The image records by id, and why some ids cannot be used (an id given twice)."""
    images: dict = {}
    problems: dict = {}
    for k, im in enumerate(records):
        if not isinstance(im, dict) or "id" not in im or "file_name" not in im:
            raise InputError(f"{path}: an image record lacks 'id' or 'file_name'")
        try:
            _check_id(im["id"], "id")
        except InputError as exc:
            report.refused.append((f"images[{k}]", str(exc)))
            continue
        if im["id"] in images:
            # Which record an annotation means cannot be known: refuse all of them.
            problems[im["id"]] = f"image id {_show(im['id'])} appears more than once in images"
        images[im["id"]] = im
    for image_id, why in problems.items():
        report.refused.append((f"image {_label(image_id)}", f"{why}; its annotations are refused"))
    return images, problems


def _check_person(ann: dict, images: dict, problems: dict, skel: Skeleton, base: Path) -> _Person:
    """Every field of an annotation and its image checked, nothing read or written yet.

    Raises
    ------
    InputError
        One line naming the field (``bbox[2]``, ``image 3 file_name``, ...) and what is wrong.
    """
    if "id" in ann:
        _check_id(ann["id"], "id")
    if "image_id" not in ann:
        raise InputError("no image_id")
    _check_id(ann["image_id"], "image_id")
    if ann["image_id"] in problems:
        raise InputError(f"image_id: {problems[ann['image_id']]}")
    im = images.get(ann["image_id"])
    if im is None:
        raise InputError(f"image_id: image {_show(ann['image_id'])} is not in the file")
    image_file = resolve_under(base, im["file_name"], f"image {im['id']} file_name")
    sequence = im.get("sequence")
    if sequence is not None and not isinstance(sequence, str):
        raise InputError(f"image {im['id']} sequence {_show(sequence)} is not a string")
    joints = _parse_joints(ann.get("keypoints"), skel)
    joints = _drop_unlabelled(joints, ann.get("gbdb_unlabelled"), skel)
    bbox = _parse_bbox(ann.get("bbox"))
    mask_file = None
    if ann.get("mask_file") is not None and ann.get("mask_file") != "":
        mask_file = resolve_under(base, ann["mask_file"], "mask_file")
    seg = ann.get("segmentation")
    _check_segmentation(seg, "segmentation")
    parts = ann.get("gbdb_part_masks")
    if parts is None:
        parts = {}
    if not isinstance(parts, dict):
        raise InputError(f"gbdb_part_masks {_show(parts)} is not an object of part masks")
    for name, r in parts.items():
        skel.part(name)  # an unknown part is refused with its name
        _check_rle(r, f"gbdb_part_masks[{name!r}]")
    return _Person(im, image_file, joints, bbox, mask_file, seg, parts, sequence)


def import_coco(
    library: Library,
    path: str | os.PathLike,
    *,
    template: str | None = None,
    images_dir: str | os.PathLike | None = None,
    progress: Callable[[int, int], None] | None = None,
    mask_threshold: int | None = None,
    prepare_many: Callable | None = None,
    empty_images: bool = False,
) -> ImportReport:
    """Import a COCO keypoint file, one exemplar per person annotation.

    With ``empty_images`` the images no annotation refers to (of any category) are stored as
    empty photos, which the person detector learns from (``gbdb add-empty``); those already
    stored are counted in ``empty_existing``.

    Each exemplar is committed on its own; refused ones are reported with their reason and the
    rest are added. People already in the database are not added again and are reported
    apart (``ImportReport.existing``). ``mask_threshold`` reads the ``mask_file`` images by
    their brightness (:func:`gbdb.imageio.decode_mask`), for masks that are not strictly
    binary.

    Image (``file_name``) and mask (``mask_file``) names are read under one root folder:
    ``images_dir`` when given (COCO's own layout keeps ``val2017/`` beside ``annotations/``),
    else the COCO file's folder. A name that leaves it (absolute, ``..``, a symlink out) refuses
    its annotation.

    A malformed field (a wrong type, a non-finite number, an image id given twice) refuses its
    annotation with one line naming the field; every field is checked and every mask decoded
    before the exemplar is stored, so a refused annotation leaves nothing behind.

    ``prepare_many`` prepares exemplars elsewhere (``gbdb.batch``: on a cluster's workers): a
    function of an iterable of :func:`gbdb.pipeline.prepare_exemplar` keyword arguments (the
    image's bytes as ``image``) that yields each one's PreparedExemplar, or the GbdbError that
    refused it, in their order. This process still commits every exemplar, in the file's
    order, through the library's one add, so the catalog is the one a local import makes.

    Raises
    ------
    InputError
        Only when the file itself cannot be used (not JSON, no category with keypoints, an
        image record without ``id`` or ``file_name``).
    """
    path = Path(path)
    data = _load_json(path)
    base = Path(images_dir) if images_dir is not None else path.parent
    if not base.is_dir():
        raise InputError(f"{base}: no such folder (the images' root)")
    cats = [c for c in data["categories"] if isinstance(c, dict) and c.get("keypoints")]
    if not cats:
        raise InputError(f"{path}: no category with keypoints")
    cat = cats[0]
    anns = [a for a in data["annotations"] if isinstance(a, dict)]
    cat_anns = [a for a in anns if a.get("category_id", cat.get("id")) == cat.get("id")]
    skel, notes = choose_template(cat, template, cat_anns)
    report = ImportReport(notes=notes, template=skel.name)
    images, problems = _index_images(data["images"], report, path)
    staged = _stage(cat_anns, images, problems, skel, base, path, mask_threshold)
    n = len(cat_anns)
    if prepare_many is None:
        for k, person in enumerate(staged):
            _commit(
                library, report, person, lambda p: add_exemplar(library, **p.inputs, **p.catalog)
            )
            if progress:
                progress(k + 1, n)
    else:
        for k, (person, prepared) in enumerate(_prepared_in_order(library, staged, prepare_many)):
            _commit(library, report, person, lambda p, r=prepared: _store(library, p, r))
            if progress:
                progress(k + 1, n)
    if empty_images:
        # An id of a wrong type refused its annotation above; it names no image here.
        ids = (a.get("image_id") for a in anns)
        annotated = {i for i in ids if isinstance(i, int | str)}
        for image_id, im in images.items():
            if image_id not in annotated and image_id not in problems:
                _add_empty(library, report, base, image_id, im)
    return report


def _add_empty(library: Library, report: ImportReport, base: Path, image_id, im: dict) -> None:
    """One image with no annotation stored as an empty photo, or the reason it is not."""
    what = f"image {_label(image_id)}"
    try:
        path = resolve_under(base, im["file_name"], f"{what} file_name")
        sequence = im.get("sequence")
        report.empty_added.append(
            add_empty_photo(library, path, sequence=sequence if isinstance(sequence, str) else None)
        )
    except DuplicateError:
        report.empty_existing += 1
    except GbdbError as exc:
        report.refused.append((what, str(exc)))


@dataclass
class _Staged:
    """One annotation read and checked: ``add_exemplar``'s inputs and catalog fields, or the
    error that refuses it."""

    what: str
    inputs: dict | None = None
    catalog: dict | None = None
    error: GbdbError | None = None

    @property
    def elsewhere(self) -> bool:
        """Whether another process may prepare it: not when GrabCut would estimate its
        silhouette with the library's shape prior, which the exemplars committed before it
        change (so it is prepared here, in the file's order, as a local import does)."""
        return self.inputs["mask"] is not None or self.inputs["bbox"] is None


def _stage(cat_anns, images, problems, skel, base: Path, path: Path, mask_threshold):
    """Each annotation's :class:`_Staged`, read lazily (one image decoded at a time)."""
    decoded: dict[object, np.ndarray] = {}
    for k, ann in enumerate(cat_anns):
        what = f"annotation {_label(ann.get('id', k))}"
        image_id = ann.get("image_id")
        if isinstance(image_id, int | str) and image_id in images and image_id not in problems:
            what = f"{_label(images[image_id]['file_name'])} ({what})"
        try:
            person = _check_person(ann, images, problems, skel, base)
            im = person.image
            data_bytes = imageio.read_bytes(person.image_file)
            if im["id"] not in decoded:
                decoded.clear()  # annotations of one image usually follow each other
                decoded[im["id"]] = imageio.decode_image(data_bytes, str(person.image_file))
            pixels = decoded[im["id"]]
            shape = pixels.shape[:2]
            if person.mask_file is not None:
                mask = imageio.load_mask(person.mask_file, shape, mask_threshold)
            else:
                mask = segmentation_mask(person.segmentation, shape, "segmentation")
            part_masks = {
                p: _decode_rle(r, shape, f"gbdb_part_masks[{p!r}]")
                for p, r in person.part_masks.items()
            }
            extra = {
                "image": {k2: v for k2, v in im.items() if k2 not in _IMAGE_FIELDS},
                "annotation": {k2: v for k2, v in ann.items() if k2 not in _ANN_FIELDS},
                "image_id": im["id"],
            }
            if person.mask_file is not None:
                extra["mask_file"] = ann["mask_file"]
        except GbdbError as exc:
            yield _Staged(what, error=exc)
            continue
        inputs = {
            "image": data_bytes,
            "decoded": pixels,
            "mask": mask,
            "bbox": person.bbox,
            "joints": person.joints,
            "part_masks": part_masks or None,
            "template": skel,
        }
        catalog = {
            "sequence": person.sequence,
            "source": f"{path.name}#{ann.get('id', k)}",
            "external_id": str(ann["id"]) if "id" in ann else None,
            "extra": extra,
            "original_name": im["file_name"],
        }
        yield _Staged(what, inputs, catalog)


def _prepared_in_order(library: Library, staged, prepare_many):
    """(staged, PreparedExemplar or the error that refused it) in the file's order, those
    another process may prepare (:attr:`_Staged.elsewhere`) through ``prepare_many`` while
    this process reads the next ones, the others here when their turn comes."""
    from collections import deque

    queue: deque = deque()

    def sent():
        for person in staged:
            queue.append(person)
            if person.error is None and person.elsewhere:
                # The worker decodes the bytes itself: the pixels would double what is sent.
                inputs = {k: v for k, v in person.inputs.items() if k != "decoded"}
                yield inputs | {"original_name": person.catalog["original_name"]}

    results = iter(prepare_many(sent()))
    ahead = None  # a result pulled while the queue was empty: the first remote one's
    while True:
        if not queue:
            try:
                ahead = next(results)
            except StopIteration:
                if not queue:
                    return
        person = queue.popleft()
        if person.error is not None:
            yield person, person.error
        elif person.elsewhere:
            got, ahead = (ahead, None) if ahead is not None else (next(results), None)
            yield person, got
        else:
            try:
                inputs = person.inputs | {"original_name": person.catalog["original_name"]}
                yield person, prepare_exemplar(library, inputs.pop("image"), **inputs)
            except GbdbError as exc:
                yield person, exc


def _store(library: Library, person: _Staged, prepared) -> ExemplarInfo:
    if isinstance(prepared, BaseException):
        raise prepared
    return store_prepared(library, prepared, **person.catalog, what=person.catalog["original_name"])


def _commit(library: Library, report: ImportReport, person: _Staged, store) -> None:
    """Store one staged person (``store(person)``) and note the outcome in the report."""
    try:
        if person.error is not None:
            raise person.error
        report.added.append(store(person))
    except DuplicateError as exc:
        report.existing.append((person.what, str(exc)))
    except GbdbError as exc:
        report.refused.append((person.what, str(exc)))


class _OutputNames:
    """File names in an export's folder: each used once, none leaving the folder.

    A stored name (an image's original name, an imported ``mask_file``) is kept, folders
    included, when it is a safe relative name not yet taken; on a clash the content hash (or
    uid) goes before the suffix; a name that is not safe, or that a symlink in the output folder
    would carry out of it, gives way to the fallback name.
    """

    def __init__(self, base: Path, reserved: str) -> None:
        self.base = base
        self.root = base.resolve()
        # case-folded: two names that differ only in case are one file on macOS and Windows
        self.taken = {reserved.casefold()}

    def claim(self, wanted: str | None, tag: str, fallback: str) -> str:
        """A free name for a file: ``wanted`` if possible, else it with ``tag``, else
        ``fallback``.

        Raises
        ------
        InputError
            Even the fallback would be written outside the output folder.
        """
        candidates = []
        if wanted and safe_relative_name(wanted) is None:
            p = PurePosixPath(wanted)
            candidates += [wanted, str(p.with_name(f"{p.stem}-{tag}{p.suffix}"))]
        candidates.append(fallback)
        for name in candidates:
            if name.casefold() not in self.taken and self._inside(name):
                self.taken.add(name.casefold())
                return name
        raise InputError(
            f"cannot write {fallback} inside {self.base}: the name is taken or leaves it"
        )

    def _inside(self, name: str) -> bool:
        dest = self.base / name
        return dest.resolve().is_relative_to(self.root) and not dest.is_dir()


def export_coco(library: Library, out: str | os.PathLike, ids: list[int] | None = None) -> dict:
    """Write the library (or some exemplars) as a COCO keypoint file beside its images and masks.

    Every file is written inside ``out``'s folder, each under its own name: images under their
    original relative name (folders kept), silhouettes under ``mask_file`` (the imported name,
    else ``masks/<uid>.png``); on a clash of names the first 8 hex digits of the image's content
    hash (for masks, the uid) are added, and a stored name that would leave the folder
    (absolute, ``..``) is replaced. Images several exemplars share are one image record.
    Returns the written document.
    """
    out = Path(out)
    base = out.parent
    base.mkdir(parents=True, exist_ok=True)
    names = _OutputNames(base, out.name)
    infos = library.list(ids=ids)
    if not infos:
        raise InputError("nothing to export: the database has no exemplars")
    templates = sorted({i.template for i in infos})
    if len(templates) > 1:
        raise InputError(
            f"exemplars use several templates ({', '.join(templates)}); export one at a time"
        )
    skel = library.skeleton(templates[0])
    images: dict[str, dict] = {}
    anns = []
    used_image_ids: set = set()
    used_ann_ids: set = set()
    for info in infos:
        extra = info.extra or {}
        if info.image_sha256 not in images:
            name = names.claim(
                info.original_name,
                info.image_sha256[:8],
                f"images/{info.image_sha256[:16]}{info.image_file.suffix}",
            )
            image_id = extra.get("image_id")
            if image_id is None or image_id in used_image_ids:
                image_id = max([0, *[i for i in used_image_ids if isinstance(i, int)]]) + 1
            used_image_ids.add(image_id)
            rec = {"id": image_id, "file_name": name, "width": info.width, "height": info.height}
            rec.update(extra.get("image") or {})
            if info.sequence is not None:
                rec["sequence"] = info.sequence
            images[info.image_sha256] = rec
            dest = base / name
            if dest.resolve() != info.image_file.resolve():
                dest.parent.mkdir(parents=True, exist_ok=True)
                dest.write_bytes(info.image_file.read_bytes())
        img_rec = images[info.image_sha256]
        ann_id = int(info.external_id) if (info.external_id or "").isdigit() else None
        if ann_id is None or ann_id in used_ann_ids:
            ann_id = max([0, *used_ann_ids]) + 1
        used_ann_ids.add(ann_id)
        by_name = {j.name: j for j in info.joints}
        kp = []
        for name in skel.joints:
            j = by_name.get(name)
            if j is None or j.visibility == "absent":
                kp += [0, 0, 0]
            else:
                kp += [j.x, j.y, V_OF[j.visibility]]
        unlabelled = [name for name in skel.joints if name not in by_name]
        mask = library.load_mask(info)
        stored = extra.get("mask_file")
        mask_name = names.claim(
            stored if isinstance(stored, str) else None, info.uid[:8], f"masks/{info.uid}.png"
        )
        mdest = base / mask_name
        mdest.parent.mkdir(parents=True, exist_ok=True)
        mdest.write_bytes(imageio.encode_png(mask))
        kept = extra.get("annotation") or {}
        ann = {"id": ann_id, "image_id": img_rec["id"], "category_id": 1}
        ann.update(kept)
        # Every field COCO requires is written, whatever the source carried: readers such as
        # datumaro refuse an annotation without iscrowd or area.
        ann.update(
            {
                "iscrowd": 1 if kept.get("iscrowd") == 1 else 0,
                "keypoints": kp,
                "num_keypoints": sum(1 for j in info.joints if j.visibility != "absent"),
                "segmentation": rle.encode(mask),
                "area": int(mask.sum()),
                "bbox": list(info.bbox),
                "mask_file": mask_name,
            }
        )
        if unlabelled:
            ann["gbdb_unlabelled"] = unlabelled
        if info.edited_parts:
            masks = part_masks(library, info, mask)
            ann["gbdb_part_masks"] = {p: rle.encode(masks[p]) for p in info.edited_parts}
        anns.append(ann)
    doc = {
        "info": {"description": "exported by gbdb", "template": skel.name},
        "images": list(images.values()),
        "annotations": anns,
        "categories": [
            {
                "id": 1,
                "name": "person",
                "supercategory": "person",
                "keypoints": list(skel.joints),
                "skeleton": [
                    [skel.joint_index(a) + 1, skel.joint_index(b) + 1] for a, b in skel.edges
                ],
            }
        ],
    }
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(doc))
    os.replace(tmp, out)
    return doc


# -- queries to match -----------------------------------------------------------------------------
@dataclass
class BatchQuery:
    """One person to match in a batch: an image and what is known of its foreground.

    Attributes
    ----------
    name : str, for messages
    image_file : Path
    image_id : the id written into the results (the COCO file's, else from the file name)
    bbox : (x, y, w, h) or None, GrabCut's starting box when there is no mask
    mask_file : Path or None, a silhouette PNG
    segmentation : COCO polygons or RLE, or None
    uses_plate : whether a background plate (if one is given) applies to this query
    """

    name: str
    image_file: object
    image_id: object
    bbox: tuple[float, float, float, float] | None = None
    mask_file: object = None
    segmentation: object = None
    uses_plate: bool = True

    def mask(self, shape: tuple[int, ...]) -> np.ndarray | None:
        """The silhouette, (H, W) bool, for an image of ``shape``; None without one."""
        hw = (int(shape[0]), int(shape[1]))
        if self.mask_file is not None:
            return imageio.load_mask(self.mask_file, hw)
        return segmentation_mask(self.segmentation, hw, f"{self.name} segmentation")


def image_queries(files, bbox: tuple[float, float, float, float] | None = None) -> list[BatchQuery]:
    """Batch queries for plain image files.

    The image id is the file's stem as an integer when it is one (``000123.png`` -> 123, as in
    COCO's own file names), else the file name.
    """
    out = []
    for f in files:
        p = Path(f)
        image_id = int(p.stem) if p.stem.isdigit() else p.name
        out.append(BatchQuery(name=str(p), image_file=p, image_id=image_id, bbox=bbox))
    return out


def coco_queries(path, images_dir=None) -> list[BatchQuery]:
    """One batch query per person annotation of a COCO file (images without one: the image).

    The silhouette is the annotation's ``mask_file``, else its ``segmentation``, else GrabCut
    from its ``bbox``; an image without annotations is searched for people (``gbdb match``).
    Image and mask files are read under ``images_dir``, else the COCO file's folder, as in
    :func:`import_coco`.

    Raises
    ------
    InputError
        The file is missing, not JSON, or lacks ``images``; a name leaves the root folder.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        data = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("images"), list):
        raise InputError(f"{path}: expected a COCO object with a list of images")
    base = Path(images_dir) if images_dir is not None else path.parent
    cats = [c for c in data.get("categories") or [] if isinstance(c, dict)]
    # lists, not sets: an id of the wrong type is unhashable, and only has to compare unequal
    person_ids = [c.get("id") for c in cats if c.get("keypoints")] or [c.get("id") for c in cats]
    by_image: dict = {}
    for ann in data.get("annotations") or []:
        if not isinstance(ann, dict) or "image_id" not in ann:
            raise InputError(f"{path}: an annotation without image_id")
        try:
            _check_id(ann["image_id"], "image_id")
        except InputError as exc:
            raise InputError(f"{path}: annotation {_label(ann.get('id', '?'))} {exc}") from None
        if person_ids and ann.get("category_id", person_ids[0]) not in person_ids:
            continue
        by_image.setdefault(ann["image_id"], []).append(ann)
    out = []
    for img in data["images"]:
        if not isinstance(img, dict) or "id" not in img or "file_name" not in img:
            raise InputError(f"{path}: an image without id or file_name")
        try:
            _check_id(img["id"], "id")
        except InputError as exc:
            raise InputError(f"{path}: an image's {exc}") from None
        file = resolve_under(base, img["file_name"], f"image {img['id']} file_name")
        anns = by_image.get(img["id"], [])
        if not anns:
            out.append(BatchQuery(name=str(img["file_name"]), image_file=file, image_id=img["id"]))
        for ann in anns:
            try:
                box = _parse_bbox(ann.get("bbox"))
                _check_segmentation(ann.get("segmentation"), "segmentation")
            except InputError as exc:
                raise InputError(f"{path}: annotation {_label(ann.get('id', '?'))} {exc}") from None
            out.append(
                BatchQuery(
                    name=f"{img['file_name']} (annotation {ann.get('id', '?')})",
                    image_file=file,
                    image_id=img["id"],
                    bbox=box,
                    mask_file=resolve_under(
                        base, ann["mask_file"], f"annotation {ann.get('id', '?')} mask_file"
                    )
                    if ann.get("mask_file")
                    else None,
                    segmentation=ann.get("segmentation") or None,
                    uses_plate=False,
                )
            )
    return out
