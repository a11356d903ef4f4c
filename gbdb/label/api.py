"""What the label page can ask of the library, as plain dictionaries (no HTTP here).

A :class:`LabelSession` holds the exemplars chosen for one ``gbdb label`` run and answers the
page's questions: the list, one exemplar with its template and part masks, the default masks that
unsaved joints imply, a save, and a suggestion from the matcher. The HTTP layer
(:mod:`gbdb.label.server`) only routes requests here and turns exceptions into status codes.

Masks travel as COCO uncompressed RLE (:mod:`gbdb.rle`), as in the labels JSON format; a
save body *is* a labels JSON document plus ``expected_version``, so what the page saves and what
``gbdb label ID --labels FILE`` reads are the same thing.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterable

from gbdb import imageio, pipeline, rle
from gbdb.errors import InputError, NotFoundError
from gbdb.joints import joints_array, parse_joint, validate_joints
from gbdb.labels_json import Labels, parse_labels
from gbdb.segmentation.partmasks import default_part_masks
from gbdb.skeleton import load_template
from gbdb.store.library import ExemplarInfo, Library

#: Media types of the image files the library stores (it keeps the bytes it was given).
IMAGE_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}

Suggest = Callable[[Library, int], "dict | None"]


def exemplars_to_label(
    library: Library,
    ids: Iterable[int] | None = None,
    *,
    unlabeled: bool = False,
    sequence: str | None = None,
) -> list[int]:
    """Ids to label, in id order: the given ones, or all, narrowed by ``unlabeled``/``sequence``.

    Raises
    ------
    NotFoundError
        If a given id does not exist, or nothing is left to label.
    """
    ids = list(ids) if ids else None
    infos = library.list(ids=ids, sequence=sequence, unlabeled=unlabeled)
    if not infos:
        what = []
        if unlabeled:
            what.append("unlabelled")
        if sequence is not None:
            what.append(f"in sequence {sequence!r}")
        raise NotFoundError(f"no exemplars to label{' (' + ', '.join(what) + ')' if what else ''}")
    return [i.id for i in infos]


def apply_labels(
    library: Library,
    exemplar_id: int,
    labels: Labels,
    expected_version: int | None = None,
) -> ExemplarInfo:
    """Save a labels document on an exemplar (the page's save and ``--labels FILE`` alike).

    The joints replace the exemplar's joints; each part mask named replaces (or, as null, resets)
    that part's edited mask. A template other than the exemplar's moves it to that template.
    """
    current = library.get(exemplar_id)
    template = labels.template if labels.template and labels.template != current.template else None
    return pipeline.set_labels(
        library,
        exemplar_id,
        joints=labels.joints,
        part_masks=labels.part_masks or None,
        expected_version=expected_version,
        template=template,
    )


def _finite(value: object, what: str) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"suggestion: {what} is not a number: {value!r}") from None
    if not math.isfinite(v):
        raise InputError(f"suggestion: {what} is not finite")
    return v


def _clean_suggestion(raw: dict, info: ExemplarInfo, joint_names: tuple[str, ...]) -> dict:
    """The matcher's answer with plain JSON types, only known joints, and points in the image."""
    joints = {}
    for name, j in (raw.get("joints") or {}).items():
        if name not in joint_names:
            continue
        x, y = _finite(j["x"], f"{name}.x"), _finite(j["y"], f"{name}.y")
        # A transferred joint can land just outside the picture; the page can only place it inside.
        x, y = min(max(x, 0.0), float(info.width)), min(max(y, 0.0), float(info.height))
        joints[name] = {"x": x, "y": y, "confidence": _finite(j.get("confidence", 0.0), name)}
    return {
        "exemplar": int(raw["exemplar"]),
        "cost": None if raw.get("cost") is None else _finite(raw["cost"], "cost"),
        "confidence": _finite(raw.get("confidence", 0.0), "confidence"),
        "mirrored": bool(raw.get("mirrored", False)),
        "joints": joints,
    }


class LabelSession:
    """The exemplars of one labelling run and the page's operations on them.

    Parameters
    ----------
    library : the Library to read and label.
    ids : the exemplar ids shown, in page order (see :func:`exemplars_to_label`).
    suggest : ``suggest(library, exemplar_id) -> dict | None``; the pipeline's by default. Tests
        pass their own.
    known : suggestions already made (exemplar id -> the answer of ``suggest``), as
        ``gbdb label --next`` makes them to choose its exemplars; kept for the exemplars'
        current versions
    """

    def __init__(
        self,
        library: Library,
        ids: list[int],
        suggest: Suggest | None = None,
        known: dict[int, dict | None] | None = None,
    ):
        if not ids:
            raise NotFoundError("no exemplars to label")
        self.library = library
        self.ids = list(ids)
        self.suggest = suggest or pipeline.suggest_joints
        # Saves go one at a time: two pages saving the same exemplar at once then meet the
        # version check one after the other instead of racing inside the library.
        self.save_lock = threading.Lock()
        self._suggestions: dict[tuple[int, int], dict | None] = {}
        self._suggest_lock = threading.Lock()
        if known:
            shown = set(self.ids)
            for info in library.list(ids=[e for e in known if e in shown]):
                raw = known[info.id]
                self._suggestions[(info.id, info.version)] = (
                    None if raw is None else self._clean(raw, info)
                )

    def _info(self, exemplar_id: int) -> ExemplarInfo:
        # Only the exemplars of this run are reachable: the page is no window on the database.
        if exemplar_id not in self.ids:
            raise NotFoundError(f"exemplar {exemplar_id} is not among the ones being labelled")
        return self.library.get(exemplar_id)

    # -- reading -------------------------------------------------------------------------------
    def listing(self) -> dict:
        """The run's exemplars in page order, with how many are labelled."""
        place = {e: k for k, e in enumerate(self.ids)}
        infos = sorted(self.library.list(ids=self.ids), key=lambda i: place[i.id])
        items = [
            {
                "id": i.id,
                "labelled": i.labelled,
                "placed": sum(1 for j in i.joints if j.visibility != "absent"),
                "sequence": i.sequence,
                "version": i.version,
            }
            for i in infos
        ]
        return {
            "exemplars": items,
            "total": len(items),
            "labelled": sum(1 for i in items if i["labelled"]),
        }

    def exemplar(self, exemplar_id: int) -> dict:
        """One exemplar: its labels, its template and every part's current mask (RLE)."""
        info = self._info(exemplar_id)
        skel = self.library.skeleton(info.template)
        masks = pipeline.part_masks(self.library, info)
        out = info.to_dict()
        del out["image"]  # an absolute path on the server: the page has no use for it
        out.update(
            {
                "index": self.ids.index(info.id),
                "count": len(self.ids),
                "image_url": f"/api/exemplars/{info.id}/image",
                "skeleton": skel.to_dict(),
                "part_masks": {part: rle.encode(m) for part, m in masks.items()},
            }
        )
        return out

    def image(self, exemplar_id: int) -> tuple[bytes, str]:
        """The stored image file's bytes and media type, found by id (never by a path)."""
        info = self._info(exemplar_id)
        root = self.library.db.root.resolve()
        path = info.image_file.resolve()
        if not path.is_relative_to(root) or not path.is_file():
            raise NotFoundError(f"exemplar {exemplar_id}: image file is missing")
        kind = IMAGE_TYPES.get(path.suffix.lower())
        if kind is None:
            # Stored as given (TIFF, BMP, ...): not every browser shows those, so send a PNG.
            return imageio.encode_png(self.library.load_image(info)), "image/png"
        return path.read_bytes(), kind

    def default_masks(self, exemplar_id: int, body: object) -> dict:
        """The part masks that (unsaved) joints and the silhouette imply, for live defaults."""
        info = self._info(exemplar_id)
        if not isinstance(body, dict) or not isinstance(body.get("joints"), list):
            raise InputError("default masks: expected {'joints': [...]}")
        skel = self.library.skeleton(info.template)
        try:
            joints = validate_joints(
                [parse_joint(j) for j in body["joints"]], skel, (info.height, info.width)
            )
        except InputError as exc:
            raise InputError(f"default masks: {exc}") from None
        xy, _ = joints_array(joints, skel)
        masks = default_part_masks(skel, xy, self.library.load_mask(info), info.bbox[3])
        return {"part_masks": {part: rle.encode(m) for part, m in masks.items()}}

    # -- writing -------------------------------------------------------------------------------
    def save(self, exemplar_id: int, body: object) -> dict:
        """Save a labels document carrying the version the edit started from.

        :meth:`parse_save` then :meth:`save_parsed`; the server holds the save between the two
        so that stopping waits for it.

        Returns
        -------
        the exemplar as :meth:`exemplar` gives it, after the save

        Raises
        ------
        InputError
            For a malformed document, unknown joints or parts, points outside the image, masks
            of the wrong size (refused before they are decoded), or a missing
            ``expected_version``.
        ConflictError
            If the exemplar changed since ``expected_version``.
        """
        self.save_parsed(exemplar_id, self.parse_save(exemplar_id, body))
        return self.exemplar(exemplar_id)

    def parse_save(self, exemplar_id: int, body: object) -> tuple[Labels, int]:
        """Check a save's document without touching the library: its labels and version.

        Everything about the body is checked here, so that a malformed one is an InputError
        (the page's 400) and never a missing thing (404): only the exemplar itself may be
        missing.
        """
        info = self._info(exemplar_id)
        if not isinstance(body, dict):
            raise InputError("save: expected a labels JSON object")
        version = body.get("expected_version")
        if not isinstance(version, int) or isinstance(version, bool):
            raise InputError(
                "save: 'expected_version' (the version the edit started from) is required"
            )
        # The masks' declared sizes are checked against the image before any is decoded.
        labels = parse_labels(body, "save", (info.height, info.width))
        try:
            skel = (
                load_template(labels.template)
                if labels.template and labels.template != info.template
                else self.library.skeleton(info.template)
            )
            validate_joints(labels.joints, skel, (info.height, info.width))
            for part in labels.part_masks:
                skel.part(part)
        except NotFoundError as exc:  # an unknown template or part named in the body
            raise InputError(f"save: {exc}") from None
        return labels, version

    def save_parsed(self, exemplar_id: int, parsed: tuple[Labels, int]) -> ExemplarInfo:
        """Apply what :meth:`parse_save` returned; saves go one at a time."""
        labels, version = parsed
        with self.save_lock:
            return apply_labels(self.library, exemplar_id, labels, expected_version=version)

    # -- suggestions ---------------------------------------------------------------------------
    def suggestion(self, exemplar_id: int) -> dict:
        """The matcher's joints for an exemplar, ``{"suggestion": None}`` when it has none.

        Raises
        ------
        SuggestionsUnavailable
            When the matcher is missing.
        """
        info = self._info(exemplar_id)
        key = (info.id, info.version)
        # One match at a time: each takes seconds of every core, and a user flicking through
        # exemplars would otherwise start one per page. Answers are kept per version.
        with self._suggest_lock:
            if key not in self._suggestions:
                raw = self.suggest(self.library, info.id)
                self._suggestions[key] = None if raw is None else self._clean(raw, info)
            return {"suggestion": self._suggestions[key]}

    def _clean(self, raw: object, info: ExemplarInfo) -> dict:
        try:
            return _clean_suggestion(raw, info, self.library.skeleton(info.template).joints)
        except (KeyError, TypeError, AttributeError) as exc:
            raise InputError(f"suggestion: malformed answer from the matcher ({exc})") from None
