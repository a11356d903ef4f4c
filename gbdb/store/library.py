"""Adding, labelling and removing exemplars: the one place that keeps catalog and files consistent.

The store keeps what the vision side prepared (a silhouette, features, each point's part) and
knows nothing of how it was made: ``gbdb.pipeline`` prepares, the library stores.

Every operation writes its files first (each under a temporary name, then renamed into place)
and commits the catalog rows last, as the point of no return. A process killed anywhere leaves
the database as before the operation (plus orphan files, which ``check`` finds and ``repair``
moves to ``quarantine/``) or as after it; never an exemplar with missing parts.
"""

from __future__ import annotations

import datetime as dt
import os
import shutil
import signal
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import selectinload

from gbdb import imageio
from gbdb.errors import (
    DuplicateError,
    GbdbError,
    InputError,
    NotFoundError,
    ParameterMismatchError,
)
from gbdb.featureset import Features, SilhouetteShape
from gbdb.fileio import sha256_hex, write_atomic
from gbdb.joints import JointLabel, validate_joints, validate_part_masks
from gbdb.params import DEFAULT, Params, descriptor_hash
from gbdb.silhouette import mask_bbox
from gbdb.skeleton import Skeleton, load_template, skeleton_from_dict
from gbdb.store import descriptors as descriptor_store
from gbdb.store.database import DESCRIPTORS_DIR, IMAGES_DIR, Database
from gbdb.store.derived import DerivedFiles
from gbdb.store.index import RetrievalIndex
from gbdb.store.models import (
    DescriptorSet,
    EmptyPhoto,
    ExemplarRow,
    Image,
    Joint,
    PartMask,
    Template,
    Visibility,
)

#: Named places in add_exemplar where ``GBDB_CRASH_AT=<name>`` kills the process (crash tests).
#: Other operations have their own: ``labels_written`` (set_labels, part-mask files written, rows
#: not yet committed), ``descriptors_replaced`` (replace_descriptors, likewise), ``removed``
#: (remove_exemplar, rows gone, files not yet deleted).
CRASH_POINTS = (
    "image_written",
    "mask_written",
    "part_masks_written",
    "descriptors_written",
    "before_commit",
    "after_commit",
)


#: Callables run at the named points (tests use them to force two writers to overlap).
HOOKS: dict[str, list[Callable[[], None]]] = {}


def _crash_point(name: str) -> None:
    if os.environ.get("GBDB_CRASH_AT") == name:
        os.kill(os.getpid(), signal.SIGKILL)
    for hook in HOOKS.get(name, ()):
        hook()


class ConflictError(GbdbError):
    """A save started from an older version of the exemplar than the one stored."""

    def __init__(self, message: str, current_version: int):
        super().__init__(message)
        self.current_version = current_version


@dataclass(frozen=True)
class ExemplarInfo:
    """Everything about one exemplar, detached from the catalog session."""

    id: int
    uid: str
    template: str
    image_file: Path
    image_sha256: str
    width: int
    height: int
    bbox: tuple[float, float, float, float]
    mask_file: Path
    mask_estimated: bool
    source: str | None
    sequence: str | None
    external_id: str | None
    extra: dict | None
    original_name: str | None
    joints: list[JointLabel]
    #: The part masks the user edited: part name -> file.
    part_mask_files: dict[str, Path]
    version: int
    created_at: dt.datetime
    updated_at: dt.datetime
    descriptor_hashes: list[str] = field(default_factory=list)
    n_points: int | None = None
    #: The descriptor file for the library's current parameters, if there is one.
    descriptor_file: Path | None = None
    #: That descriptor set's catalog row (the retrieval index's key) and its points' parts
    #: (int8 bytes), so that loading the exemplar needs no further query.
    descriptor_row: int | None = None
    point_parts: bytes | None = None

    @property
    def labelled(self) -> bool:
        return bool(self.joints)

    @property
    def edited_parts(self) -> list[str]:
        return list(self.part_mask_files)

    def to_dict(self) -> dict:
        return {
            "id": self.id,
            "uid": self.uid,
            "template": self.template,
            "image": str(self.image_file),
            "width": self.width,
            "height": self.height,
            "bbox": list(self.bbox),
            "mask_estimated": self.mask_estimated,
            "source": self.source,
            "sequence": self.sequence,
            "joints": [j.to_dict() for j in self.joints],
            "edited_parts": self.edited_parts,
            "version": self.version,
            "n_points": self.n_points,
            "created_at": self.created_at.isoformat(),
        }


@dataclass(frozen=True)
class EmptyPhotoInfo:
    """A stored photo with nobody in it.

    Attributes
    ----------
    id : the empty photo's id (its own numbering, not an exemplar's)
    image_file : absolute path of the stored image
    image_sha256 : its content hash
    width, height : pixels
    original_name : the file it was added from
    sequence : the recording it belongs to, if any
    """

    id: int
    image_file: Path
    image_sha256: str
    width: int
    height: int
    original_name: str | None
    sequence: str | None

    def to_dict(self) -> dict:
        return {
            "id": self.id,
            "image_file": str(self.image_file),
            "width": self.width,
            "height": self.height,
            "original_name": self.original_name,
            "sequence": self.sequence,
        }


class ExemplarSummary(NamedTuple):
    """The catalog facts that choose exemplars for a match, read for a whole library at once
    without loading any exemplar (:meth:`Library.summaries`). A named tuple: 100,000 of them
    are built in a twentieth of a second, a frozen dataclass's in a third."""

    id: int
    template: str
    sequence: str | None
    labelled: bool
    image_sha256: str
    mask_estimated: bool
    #: The current descriptor set's row (the retrieval index's key), None without one.
    descriptor_row: int | None
    #: Bumped by every save of labels: with ``updated_at``, tells a cache its copy is stale.
    version: int
    updated_at: dt.datetime


def summary_rows(summaries) -> np.ndarray:
    """(M,) int64: each summary's ``descriptor_row``, -1 where it has none: the retrieval
    index's keys of candidates read with :meth:`Library.summaries` (``Matcher.rank``'s
    ``index_rows``)."""
    return np.array(
        [-1 if s.descriptor_row is None else s.descriptor_row for s in summaries], np.int64
    )


@dataclass
class CheckReport:
    """What ``check`` found. ``ok`` when nothing is damaged and nothing is orphaned."""

    exemplars: int = 0
    empty_photos: int = 0
    damaged: list[str] = field(default_factory=list)
    orphans: list[Path] = field(default_factory=list)
    missing_descriptors: list[int] = field(default_factory=list)
    #: What is wrong with the retrieval index (``RetrievalIndex.check``); a repair rebuilds it.
    index: list[str] = field(default_factory=list)
    repaired: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not (self.damaged or self.orphans or self.missing_descriptors or self.index)


def _box_key(bbox: tuple[float, float, float, float]) -> str:
    return ",".join(f"{v:.1f}" for v in bbox)


def _image_ext(data: bytes) -> str:
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return ".png"
    if data[:3] == b"\xff\xd8\xff":
        return ".jpg"
    return ".img"


def _image_row(session, sha: str, rel: str, size: tuple[int, int], original_name) -> Image:
    """The catalog row of a stored image file, inserted where there is none yet.

    Another process may insert the same image at the same moment (PostgreSQL runs both
    transactions at once): the insert is tried in a savepoint and theirs is read if it loses.
    """
    find = select(Image).where(Image.sha256 == sha)
    img = session.execute(find).scalar_one_or_none()
    if img is not None:
        return img
    try:
        with session.begin_nested():
            img = Image(
                sha256=sha, file=rel, width=size[1], height=size[0], original_name=original_name
            )
            session.add(img)
    except IntegrityError:
        img = session.execute(find).scalar_one()
    return img


def _joint_rows(joints: list[JointLabel]) -> list[Joint]:
    return [Joint(name=j.name, visibility=Visibility(j.visibility), x=j.x, y=j.y) for j in joints]


def _labels_of(ex: ExemplarRow) -> list[JointLabel]:
    skel_order = {n: i for i, n in enumerate(ex.template.definition["joints"])}
    rows = sorted(ex.joints, key=lambda j: skel_order.get(j.name, 1 << 30))
    return [JointLabel(j.name, j.visibility.value, j.x, j.y) for j in rows]


class Library:
    """The exemplar library of one database.

    Parameters
    ----------
    db : an open Database.
    params : descriptor and sampling settings used for new descriptors.
    """

    def __init__(self, db: Database, params: Params = DEFAULT):
        self.db = db
        self.params = params
        self.param_hash = descriptor_hash(params.descriptor, params.sampling)
        self.index = RetrievalIndex(db, self.param_hash)
        self.derived = DerivedFiles(db.root)

    # -- paths -------------------------------------------------------------------------------
    def _abs(self, rel: str) -> Path:
        return self.db.root / rel

    def _content_file(self, data: bytes, ext: str) -> tuple[str, str]:
        sha = sha256_hex(data)
        rel = f"{IMAGES_DIR}/{sha[:2]}/{sha}{ext}"
        path = self._abs(rel)
        if not path.exists():
            write_atomic(path, data)
        return sha, rel

    # -- templates ---------------------------------------------------------------------------
    def _template_row(self, session, skeleton: Skeleton) -> Template:
        row = session.execute(
            select(Template).where(Template.name == skeleton.name)
        ).scalar_one_or_none()
        if row is None:
            # Another process may insert the same template at the same moment (PostgreSQL runs
            # both transactions at once): try in a savepoint and read theirs if we lose.
            try:
                with session.begin_nested():
                    row = Template(name=skeleton.name, definition=skeleton.to_dict())
                    session.add(row)
            except IntegrityError:
                row = session.execute(
                    select(Template).where(Template.name == skeleton.name)
                ).scalar_one()
        if row.definition != skeleton.to_dict():
            raise InputError(
                f"template {skeleton.name!r} in this database differs from the one given; "
                "choose another name"
            )
        return row

    def skeleton(self, name: str) -> Skeleton:
        """The template stored in the catalog under ``name``, else the built-in one."""
        with self.db.session() as s:
            row = s.execute(select(Template).where(Template.name == name)).scalar_one_or_none()
            if row is not None:
                return skeleton_from_dict(row.definition)
        return load_template(name)

    # -- reading -----------------------------------------------------------------------------
    def _info(self, ex: ExemplarRow) -> ExemplarInfo:
        sets = list(ex.descriptor_sets)
        current = next((d for d in sets if d.param_hash == self.param_hash), None)
        return ExemplarInfo(
            id=ex.id,
            uid=ex.uid,
            template=ex.template.name,
            image_file=self._abs(ex.image.file),
            image_sha256=ex.image.sha256,
            width=ex.image.width,
            height=ex.image.height,
            bbox=(ex.bbox_x, ex.bbox_y, ex.bbox_w, ex.bbox_h),
            mask_file=self._abs(ex.mask_file),
            mask_estimated=ex.mask_estimated,
            source=ex.source,
            sequence=ex.sequence,
            external_id=ex.external_id,
            extra=ex.extra,
            original_name=ex.image.original_name,
            joints=_labels_of(ex),
            part_mask_files={p.part: self._abs(p.mask_file) for p in ex.part_masks},
            version=ex.version,
            created_at=ex.created_at,
            updated_at=ex.updated_at,
            descriptor_hashes=[d.param_hash for d in sets],
            n_points=current.n_points if current else None,
            descriptor_file=self._abs(current.file) if current else None,
            descriptor_row=current.id if current else None,
            point_parts=current.point_parts if current else None,
        )

    @staticmethod
    def _load_options():
        return (
            selectinload(ExemplarRow.image),
            selectinload(ExemplarRow.template),
            selectinload(ExemplarRow.joints),
            selectinload(ExemplarRow.part_masks),
            selectinload(ExemplarRow.descriptor_sets),
        )

    def _load(self, session, exemplar_id: int) -> ExemplarRow:
        """An exemplar's row with everything _info needs; NotFoundError if there is none."""
        ex = session.execute(
            select(ExemplarRow).where(ExemplarRow.id == exemplar_id).options(*self._load_options())
        ).scalar_one_or_none()
        if ex is None:
            raise NotFoundError(f"no exemplar {exemplar_id}")
        return ex

    def get(self, exemplar_id: int) -> ExemplarInfo:
        """One exemplar; NotFoundError if there is none with that id."""
        with self.db.session() as s:
            return self._info(self._load(s, exemplar_id))

    def list(
        self,
        ids: Iterable[int] | None = None,
        sequence: str | None = None,
        unlabeled: bool = False,
    ) -> list[ExemplarInfo]:
        """Exemplars in id order, optionally only some ids, one sequence or the unlabelled."""
        q = select(ExemplarRow).options(*self._load_options()).order_by(ExemplarRow.id)
        if ids is not None:
            ids = list(ids)
            q = q.where(ExemplarRow.id.in_(ids))
        if sequence is not None:
            q = q.where(ExemplarRow.sequence == sequence)
        with self.db.session() as s:
            out = [self._info(ex) for ex in s.execute(q).scalars()]
        if ids is not None:
            missing = sorted(set(ids) - {e.id for e in out})
            if missing:
                raise NotFoundError(f"no exemplar {', '.join(map(str, missing))}")
        if unlabeled:
            out = [e for e in out if not e.labelled]
        return out

    def _raw_rows(self, stmt) -> list[tuple]:
        """A read through the driver's own cursor, as plain tuples: for 100,000 rows,
        SQLAlchemy's result rows cost most of a second, the driver's tuples a few tens of
        milliseconds. Only for statements whose parameters are this library's own values."""
        sql = str(
            stmt.compile(dialect=self.db.engine.dialect, compile_kwargs={"literal_binds": True})
        )
        raw = self.db.engine.raw_connection()
        try:
            cursor = raw.cursor()
            cursor.execute(sql)
            out = cursor.fetchall()
            cursor.close()
        finally:
            raw.close()
        return out

    def summaries(self) -> list[ExemplarSummary]:
        """Every exemplar's :class:`ExemplarSummary`, in id order: three plain queries, so that
        choosing among 100,000 exemplars costs a fraction of a second."""
        labelled = {e for (e,) in self._raw_rows(select(Joint.exemplar_id).distinct())}
        rows_of = self.descriptor_rows()
        rows = self._raw_rows(
            select(
                ExemplarRow.id,
                Template.name,
                ExemplarRow.sequence,
                Image.sha256,
                ExemplarRow.mask_estimated,
                ExemplarRow.version,
                ExemplarRow.updated_at,
            )
            .join(Template, ExemplarRow.template_id == Template.id)
            .join(Image, ExemplarRow.image_id == Image.id)
            .order_by(ExemplarRow.id)
        )
        # The driver's timestamps as the ORM hands them over, so that stamps compare equal.
        dialect = self.db.engine.dialect
        column_type = ExemplarRow.__table__.c.updated_at.type.dialect_impl(dialect)
        when = column_type.result_processor(dialect, None) or (lambda v: v)
        return [
            ExemplarSummary(
                eid, tpl, seq, eid in labelled, sha, bool(est), rows_of.get(eid), ver, when(upd)
            )
            for eid, tpl, seq, sha, est, ver, upd in rows
        ]

    def _descriptor_pairs(self) -> list[tuple[int, int]]:
        """(exemplar id, current descriptor set row) of every exemplar that has one."""
        return self._raw_rows(
            select(DescriptorSet.exemplar_id, DescriptorSet.id).where(
                DescriptorSet.param_hash == self.param_hash
            )
        )

    def descriptor_rows(self) -> dict[int, int]:
        """Exemplar id -> its current descriptor set's row id (the retrieval index's key), for
        every exemplar that has one: a single plain query."""
        return {int(e): int(r) for e, r in self._descriptor_pairs()}

    def descriptor_rows_of(self, exemplar_ids: np.ndarray) -> np.ndarray:
        """(M,) int64: each exemplar's current descriptor set row, -1 where it has none; one
        query read straight into arrays (100,000 exemplars in a fraction of a second)."""
        pairs = np.array(self._descriptor_pairs(), np.int64).reshape(-1, 2)
        keys, rows = pairs[:, 0], pairs[:, 1]
        ids = np.asarray(exemplar_ids, np.int64)
        if not len(keys) or len(keys) != len(rows):
            return np.full(len(ids), -1, np.int64)
        by_exemplar = np.argsort(keys, kind="stable")
        keys, rows = keys[by_exemplar], rows[by_exemplar]
        pos = np.searchsorted(keys, ids).clip(0, len(keys) - 1)
        return np.where(keys[pos] == ids, rows[pos], -1)

    def descriptor_files_of(self, exemplar_ids: Iterable[int]) -> dict[int, Path]:
        """Exemplar id -> its current descriptor file, for those of ``exemplar_ids`` that have
        one: a single plain query. A file is written once and never changed (a new one takes
        its place), so its path also names its content."""
        ids = sorted({int(e) for e in exemplar_ids})
        if not ids:
            return {}
        pairs = self._raw_rows(
            select(DescriptorSet.exemplar_id, DescriptorSet.file).where(
                DescriptorSet.param_hash == self.param_hash, DescriptorSet.exemplar_id.in_(ids)
            )
        )
        return {int(e): self._abs(f) for e, f in pairs}

    def label_versions_of(self, exemplar_ids: Iterable[int]) -> dict[int, int]:
        """Exemplar id -> its labels' version (bumped by every save of labels), for those of
        ``exemplar_ids`` that exist: a single plain query, for naming what was learnt from
        their labels."""
        ids = sorted({int(e) for e in exemplar_ids})
        if not ids:
            return {}
        pairs = self._raw_rows(
            select(ExemplarRow.id, ExemplarRow.version).where(ExemplarRow.id.in_(ids))
        )
        return {int(e): int(v) for e, v in pairs}

    def templates(self) -> list[str]:
        """Names of the templates the database's exemplars use, sorted."""
        with self.db.session() as s:
            return sorted(
                set(
                    s.execute(
                        select(Template.name).join(
                            ExemplarRow, ExemplarRow.template_id == Template.id
                        )
                    ).scalars()
                )
            )

    def count(self) -> int:
        with self.db.session() as s:
            return s.execute(select(func.count(ExemplarRow.id))).scalar_one()

    def load_image(self, info: ExemplarInfo) -> np.ndarray:
        """(H, W, 3) uint8 RGB of an exemplar's stored image."""
        return imageio.load_image(info.image_file)

    def load_mask(self, info: ExemplarInfo) -> np.ndarray:
        """(H, W) bool silhouette."""
        return imageio.load_mask(info.mask_file, (info.height, info.width))

    def edited_masks(self, info: ExemplarInfo) -> dict[str, np.ndarray]:
        """Only the part masks the user edited, part name -> (H, W) bool."""
        shape = (info.height, info.width)
        return {p: imageio.load_mask(f, shape) for p, f in info.part_mask_files.items()}

    # -- adding ------------------------------------------------------------------------------
    def find_duplicate(self, image_sha256: str, template: str, bbox) -> int | None:
        """The exemplar that already holds this person (same image, template and box), if any."""
        with self.db.session() as s:
            return s.execute(
                select(ExemplarRow.id)
                .join(Image)
                .join(Template)
                .where(
                    Image.sha256 == image_sha256,
                    Template.name == template,
                    ExemplarRow.box_key == _box_key(tuple(float(v) for v in bbox)),
                )
            ).scalar_one_or_none()

    def find_image(self, image_sha256: str) -> list[int]:
        """Ids of the exemplars whose image has this content hash, ascending."""
        with self.db.session() as s:
            return list(
                s.execute(
                    select(ExemplarRow.id)
                    .join(Image)
                    .where(Image.sha256 == image_sha256)
                    .order_by(ExemplarRow.id)
                ).scalars()
            )

    def add_exemplar(
        self,
        data: bytes,
        *,
        size: tuple[int, int],
        silhouette: np.ndarray,
        features: Features,
        point_parts: np.ndarray,
        template: Skeleton,
        shape: SilhouetteShape | None = None,
        joints: list[JointLabel] | None = None,
        part_masks: dict[str, np.ndarray] | None = None,
        bbox: tuple[float, float, float, float] | None = None,
        mask_estimated: bool = False,
        sequence: str | None = None,
        source: str | None = None,
        external_id: str | None = None,
        extra: dict | None = None,
        original_name: str | None = None,
        what: str | None = None,
    ) -> ExemplarInfo:
        """Store one prepared person in one image (``gbdb.pipeline.add_exemplar`` prepares it).

        Parameters
        ----------
        data : the image file's bytes (stored as given, content-addressed)
        size : (H, W) of the decoded image
        silhouette : (H, W) bool, not empty
        features : the exemplar's features for this library's parameters
        point_parts : (N,) int8, each feature point's part index (-1 none)
        template : Skeleton
        shape : the silhouette's box, shape code and row middles, stored with the descriptors
            so that matching decodes no mask (``gbdb.pipeline.silhouette_shape``)
        joints : labelled joints (checked against the template and the image)
        part_masks : edited part masks, part name -> (H, W) bool
        bbox : (x, y, w, h) of the person; default the silhouette's box
        mask_estimated : whether the silhouette was estimated (GrabCut) rather than given
        sequence, source, external_id, extra, original_name : catalog fields
        what : what to call the image in messages (its path); default its original name

        Raises
        ------
        InputError, DuplicateError, ParameterMismatchError
            Before anything is written.
        """
        # 1. Everything that can be refused is checked before any file is written.
        what = what or original_name or "image"
        h, w = size
        skel = template
        joints = validate_joints(list(joints or []), skel, (h, w))
        silhouette = np.asarray(silhouette)
        if silhouette.shape != (h, w) or silhouette.dtype != bool:
            raise InputError(
                f"{what}: the silhouette must be ({h}, {w}) bool, got {silhouette.shape} "
                f"{silhouette.dtype}"
            )
        if not silhouette.any():
            raise InputError(f"{what}: the silhouette is empty")
        if features.param_hash != self.param_hash:
            raise ParameterMismatchError(
                f"{what}: features for parameters {features.param_hash}, the library's are "
                f"{self.param_hash}"
            )
        point_parts = np.asarray(point_parts, np.int8)
        if point_parts.shape != (len(features.xy),):
            raise InputError(
                f"{what}: {len(point_parts)} point parts for {len(features.xy)} feature points"
            )
        if bbox is None:
            bbox = mask_bbox(silhouette)
        bbox = tuple(float(v) for v in bbox)
        if bbox[2] <= 0 or bbox[3] <= 0:
            raise InputError(f"{what}: box {bbox} has no area")
        edited = {
            part: m
            for part, m in validate_part_masks(part_masks, skel, (h, w)).items()
            if m is not None
        }
        estimated = bool(mask_estimated)
        image_sha = sha256_hex(data)
        box_key = _box_key(bbox)
        dup = self.find_duplicate(image_sha, skel.name, bbox)
        if dup is not None:
            raise DuplicateError(f"{what}: this person is already exemplar {dup}")
        empty = self._empty_photo_of(image_sha)
        if empty is not None:
            raise InputError(
                f"{what}: this photo is stored as empty photo {empty} (nobody in it); "
                f"remove it with `gbdb rm-empty {empty}` first"
            )

        # Files and rows under the shared files lock: a repair or a removal running meanwhile
        # must not take a file for an orphan before the rows that refer to it are committed.
        with self.db.files_lock.shared():
            # 2. Files, each complete before the next.
            uid = uuid.uuid4().hex
            _, image_rel = self._content_file(data, _image_ext(data))
            _crash_point("image_written")
            mask_sha, mask_rel = self._content_file(imageio.encode_png(silhouette), ".png")
            _crash_point("mask_written")
            part_rows = []
            for part, m in edited.items():
                psha, prel = self._content_file(imageio.encode_png(m), ".png")
                part_rows.append(PartMask(part=part, mask_sha256=psha, mask_file=prel))
            _crash_point("part_masks_written")
            desc_rel = f"{DESCRIPTORS_DIR}/{uid}-{self.param_hash}.h5"
            descriptor_store.write_features(
                self._abs(desc_rel), features, shape=shape, dtype=self.db.descriptor_dtype
            )
            _crash_point("descriptors_written")
            # Encoded under the lock, so a vocabulary retrained meanwhile (which takes it alone)
            # is either the one used here or retrains this row too.
            index_columns = self.index.encode(features.descriptors, shape)

            # 3. The catalog rows: the point of no return.
            try:
                with self.db.write() as s:
                    tpl = self._template_row(s, skel)
                    img = _image_row(s, image_sha, image_rel, (h, w), original_name)
                    if s.execute(
                        select(EmptyPhoto.id).where(EmptyPhoto.image_id == img.id)
                    ).first():  # stored as empty by another process since the check above
                        raise InputError(f"{what}: this photo was just stored as an empty photo")
                    ex = ExemplarRow(
                        uid=uid,
                        image_id=img.id,
                        template_id=tpl.id,
                        bbox_x=bbox[0],
                        bbox_y=bbox[1],
                        bbox_w=bbox[2],
                        bbox_h=bbox[3],
                        box_key=box_key,
                        mask_sha256=mask_sha,
                        mask_file=mask_rel,
                        mask_estimated=estimated,
                        source=source or original_name,
                        sequence=sequence,
                        external_id=external_id,
                        extra=extra,
                        version=1,
                    )
                    ex.joints = _joint_rows(joints)
                    ex.part_masks = part_rows
                    ex.descriptor_sets = [
                        DescriptorSet(
                            param_hash=self.param_hash,
                            file=desc_rel,
                            n_points=int(len(features.xy)),
                            point_parts=point_parts.tobytes(),
                            **index_columns,
                        )
                    ]
                    s.add(ex)
                    s.flush()
                    new_id = ex.id
                    _crash_point("before_commit")
            except IntegrityError:
                self._abs(desc_rel).unlink(missing_ok=True)
                raise DuplicateError(
                    f"{what}: this person was just added by another process"
                ) from None
        _crash_point("after_commit")
        self._refresh_index()
        return self.get(new_id)

    def _refresh_index(self) -> None:
        """The index's vocabulary or snapshot brought up to date where due, after a commit.

        The exemplar is stored whatever happens here: a vector the snapshot lacks is read from
        its row, so an index left behind costs speed, never an answer (``check`` reports it).
        """
        try:
            self.index.refresh()
        except (GbdbError, OSError):
            pass

    # -- labelling ---------------------------------------------------------------------------
    def set_labels(
        self,
        exemplar_id: int,
        *,
        joints: list[JointLabel] | None = None,
        part_masks: dict[str, np.ndarray | None] | None = None,
        expected_version: int | None = None,
        template: str | None = None,
        point_parts: np.ndarray | None = None,
    ) -> ExemplarInfo:
        """Replace an exemplar's joints and/or edited part masks in one step.

        Parameters
        ----------
        joints : the full new list of joints (None keeps the current ones).
        part_masks : part name -> (H, W) bool to keep as edited, or None to reset that part to
            its default. Parts not named keep their current mask.
        expected_version : the version the caller's edit started from; a save over a newer
            version raises ConflictError instead of overwriting someone's work.
        template : change the exemplar's template (its joints must then fit the new one).
        point_parts : (N,) int8, each stored feature point's part under the new labels
            (``gbdb.pipeline.set_labels`` computes them); None keeps the stored ones.
        """
        info = self.get(exemplar_id)
        skel = load_template(template) if template else self.skeleton(info.template)
        size = (info.height, info.width)
        new_joints = (
            validate_joints(list(joints), skel, size)
            if joints is not None
            else validate_joints(info.joints, skel, size)
        )
        masks = validate_part_masks(part_masks, skel, size)
        # The part-mask files and the rows that refer to them under the shared files lock.
        with self.db.files_lock.shared():
            new_files = {
                part: None if m is None else self._content_file(imageio.encode_png(m), ".png")
                for part, m in masks.items()
            }
            parts = None
            if point_parts is not None:
                if info.n_points is not None and len(point_parts) != info.n_points:
                    raise InputError(
                        f"{len(point_parts)} point parts for exemplar {exemplar_id}'s "
                        f"{info.n_points} feature points"
                    )
                parts = np.asarray(point_parts, np.int8).tobytes()
            _crash_point("labels_written")
            with self.db.write() as s:
                ex = self._load(s, exemplar_id)
                if expected_version is not None and ex.version != expected_version:
                    raise ConflictError(
                        f"exemplar {exemplar_id} was changed by someone else (version {ex.version}, "
                        f"your edit started from {expected_version})",
                        ex.version,
                    )
                if template:
                    ex.template_id = self._template_row(s, skel).id
                if joints is not None:
                    ex.joints.clear()
                    s.flush()
                    ex.joints.extend(_joint_rows(new_joints))
                by_part = {p.part: p for p in ex.part_masks}
                for part, val in new_files.items():
                    if part in by_part:
                        ex.part_masks.remove(by_part.pop(part))
                        s.flush()
                    if val is not None:
                        ex.part_masks.append(
                            PartMask(part=part, mask_sha256=val[0], mask_file=val[1])
                        )
                ex.version += 1
                ex.updated_at = dt.datetime.now(dt.UTC).replace(tzinfo=None)
                if parts is not None:
                    for d in ex.descriptor_sets:
                        if d.param_hash == self.param_hash:
                            d.point_parts = parts
        return self.get(exemplar_id)

    # -- removing ----------------------------------------------------------------------------
    def remove_exemplar(self, exemplar_id: int) -> None:
        """Remove an exemplar; its files go once no other row refers to them."""
        with self.db.write() as s:
            ex = self._load(s, exemplar_id)
            files = [ex.mask_file] + [p.mask_file for p in ex.part_masks]
            files += [d.file for d in ex.descriptor_sets]
            img = ex.image
            s.delete(ex)
            s.flush()
            others = s.execute(
                select(func.count(ExemplarRow.id)).where(ExemplarRow.image_id == img.id)
            ).scalar_one()
            empty = s.execute(
                select(func.count(EmptyPhoto.id)).where(EmptyPhoto.image_id == img.id)
            ).scalar_one()
            if others == 0 and empty == 0:
                files.append(img.file)
                s.delete(img)
        _crash_point("removed")
        # After the commit: delete what nothing refers to any more (a crash here leaves orphans
        # for `check`, never a row without its files). Alone under the files lock: an add in
        # flight may rely on an image file it found already there, and refers to it only once
        # it commits.
        with self.db.files_lock.exclusive():
            referenced = self._referenced_files()
            for rel in files:
                if rel not in referenced:
                    self._abs(rel).unlink(missing_ok=True)
        self._refresh_index()

    # -- empty photos ------------------------------------------------------------------------
    def _empty_photo_of(self, image_sha256: str) -> int | None:
        with self.db.session() as s:
            return s.execute(
                select(EmptyPhoto.id).join(Image).where(Image.sha256 == image_sha256)
            ).scalar_one_or_none()

    def _empty_info(self, row: EmptyPhoto) -> EmptyPhotoInfo:
        img = row.image
        return EmptyPhotoInfo(
            id=row.id,
            image_file=self._abs(img.file),
            image_sha256=img.sha256,
            width=img.width,
            height=img.height,
            original_name=img.original_name,
            sequence=row.sequence,
        )

    def add_empty_photo(
        self,
        data: bytes,
        *,
        size: tuple[int, int],
        sequence: str | None = None,
        original_name: str | None = None,
        what: str | None = None,
    ) -> EmptyPhotoInfo:
        """Store a photo with nobody in it (the person detector's negatives).

        Parameters
        ----------
        data : the image file's bytes, already decoded once by the caller (stored as given)
        size : (H, W) of the decoded image
        sequence, original_name : catalog fields
        what : what to call the image in messages

        Raises
        ------
        DuplicateError
            The photo is already an empty photo.
        InputError
            The photo holds exemplars (a photo with a person in it is not empty).
        """
        what = what or original_name or "image"
        h, w = size
        sha = sha256_hex(data)
        held = self.find_image(sha)
        if held:
            raise InputError(f"{what}: this photo holds exemplar {held[0]}, so it is not empty")
        with self.db.files_lock.shared():
            _, rel = self._content_file(data, _image_ext(data))
            _crash_point("image_written")
            try:
                with self.db.write() as s:
                    img = _image_row(s, sha, rel, (h, w), original_name)
                    if s.execute(
                        select(ExemplarRow.id).where(ExemplarRow.image_id == img.id).limit(1)
                    ).first():
                        raise InputError(
                            f"{what}: this photo holds an exemplar, so it is not empty"
                        )
                    row = EmptyPhoto(image_id=img.id, sequence=sequence)
                    s.add(row)
                    s.flush()
                    new_id = row.id
                    _crash_point("before_commit")
            except IntegrityError:
                raise DuplicateError(f"{what}: this photo is already an empty photo") from None
        return self.empty_photo(new_id)

    def empty_photo(self, empty_id: int) -> EmptyPhotoInfo:
        """One stored empty photo.

        Raises
        ------
        NotFoundError
        """
        with self.db.session() as s:
            row = s.get(EmptyPhoto, empty_id, options=[selectinload(EmptyPhoto.image)])
            if row is None:
                raise NotFoundError(f"no empty photo {empty_id}")
            return self._empty_info(row)

    def empty_photos(self) -> list[EmptyPhotoInfo]:
        """Every stored empty photo, by id."""
        with self.db.session() as s:
            rows = s.execute(
                select(EmptyPhoto).options(selectinload(EmptyPhoto.image)).order_by(EmptyPhoto.id)
            ).scalars()
            return [self._empty_info(r) for r in rows]

    def empty_photo_hashes(self) -> list[tuple[int, str]]:
        """(id, image content hash) of every empty photo, by id: what names a detector, read
        without the rest of the rows."""
        with self.db.session() as s:
            return [
                (int(i), str(h))
                for i, h in s.execute(
                    select(EmptyPhoto.id, Image.sha256).join(Image).order_by(EmptyPhoto.id)
                ).all()
            ]

    def count_empty_photos(self) -> int:
        with self.db.session() as s:
            return s.execute(select(func.count(EmptyPhoto.id))).scalar_one()

    def load_empty_photo(self, info: EmptyPhotoInfo) -> np.ndarray:
        """(H, W, 3) uint8 RGB of a stored empty photo."""
        return imageio.load_image(info.image_file)

    def remove_empty_photo(self, empty_id: int) -> None:
        """Remove an empty photo; its image file goes once no row refers to it.

        Raises
        ------
        NotFoundError
        """
        with self.db.write() as s:
            row = s.get(EmptyPhoto, empty_id)
            if row is None:
                raise NotFoundError(f"no empty photo {empty_id}")
            img = row.image
            rel = img.file
            s.delete(row)
            s.flush()
            # Adding refuses an exemplar on an empty photo, but two processes adding both at
            # once could each have missed the other.
            if (
                s.execute(
                    select(ExemplarRow.id).where(ExemplarRow.image_id == img.id).limit(1)
                ).first()
                is None
            ):
                s.delete(img)
        _crash_point("removed")
        with self.db.files_lock.exclusive():
            if rel not in self._referenced_files():
                self._abs(rel).unlink(missing_ok=True)

    # -- descriptors -------------------------------------------------------------------------
    def load_features(self, info: ExemplarInfo):
        """An exemplar's stored features and each point's part index.

        Returns
        -------
        features : gbdb.features.Features
        point_parts : (N,) int8, index into the template's parts, -1 for none

        Raises
        ------
        ParameterMismatchError
            If the exemplar has no descriptors for the current parameters.
        """
        feats, parts, _ = self.load_ready(info)
        return feats, parts

    def load_ready(self, info: ExemplarInfo):
        """Everything matching needs from an exemplar's files: one descriptor file read.

        Returns
        -------
        features : gbdb.features.Features
        point_parts : (N,) int8, index into the template's parts, -1 for none
        shape : SilhouetteShape, or None for a descriptor file written before shapes were
            stored (the caller computes it from the mask)

        Raises
        ------
        ParameterMismatchError
            If the exemplar has no descriptors for the current parameters.
        """
        if info.descriptor_file is None:
            raise ParameterMismatchError(
                f"exemplar {info.id} has descriptors for other parameters "
                f"({', '.join(info.descriptor_hashes) or 'none'}, current {self.param_hash}); "
                "run `gbdb reindex`"
            )
        feats, shape = descriptor_store.read_exemplar(
            info.descriptor_file, expected_hash=self.param_hash
        )
        parts = (
            np.frombuffer(info.point_parts, np.int8).copy()
            if info.point_parts is not None
            else np.full(len(feats.xy), -1, np.int8)
        )
        return feats, parts, shape

    def load_descriptors(self, path: Path) -> np.ndarray:
        """(N, D) float32: the descriptors of one descriptor file of this library's parameters
        (:meth:`descriptor_files_of`), without the rest of the file.

        Raises
        ------
        ParameterMismatchError
            The file holds descriptors of other parameters.
        """
        return descriptor_store.read_descriptors(path, expected_hash=self.param_hash)

    def needs_descriptors(self, force: bool = False) -> list[ExemplarInfo]:
        """Exemplars without descriptors for the library's parameters (all with ``force``)."""
        return [e for e in self.list() if force or self.param_hash not in e.descriptor_hashes]

    def replace_descriptors(
        self,
        info: ExemplarInfo,
        features: Features,
        point_parts: np.ndarray,
        shape: SilhouetteShape | None = None,
    ) -> None:
        """Store new features of an exemplar in place of all its descriptor sets.

        The new file is written first and the rows swapped in one transaction; the old files go
        after the commit. An exemplar removed meanwhile keeps nothing.

        Parameters
        ----------
        info : the exemplar
        features : its features for the library's parameters
        point_parts : (N,) int8, each point's part index
        shape : the silhouette's shape, stored with the descriptors
        """
        if features.param_hash != self.param_hash:
            raise ParameterMismatchError(
                f"exemplar {info.id}: features for parameters {features.param_hash}, the "
                f"library's are {self.param_hash}"
            )
        with self.db.files_lock.shared():
            rel = f"{DESCRIPTORS_DIR}/{info.uid}-{self.param_hash}-{uuid.uuid4().hex[:6]}.h5"
            descriptor_store.write_features(
                self._abs(rel), features, shape=shape, dtype=self.db.descriptor_dtype
            )
            _crash_point("descriptors_replaced")
            index_columns = self.index.encode(features.descriptors, shape)
            old_files = []
            with self.db.write() as s:
                ex = s.get(ExemplarRow, info.id)
                if ex is None:
                    self._abs(rel).unlink(missing_ok=True)
                    return
                for d in list(ex.descriptor_sets):
                    old_files.append(d.file)
                    ex.descriptor_sets.remove(d)
                s.flush()
                ex.descriptor_sets.append(
                    DescriptorSet(
                        param_hash=self.param_hash,
                        file=rel,
                        n_points=int(len(features.xy)),
                        point_parts=np.asarray(point_parts, np.int8).tobytes(),
                        **index_columns,
                    )
                )
        for f in old_files:
            self._abs(f).unlink(missing_ok=True)
        self._refresh_index()

    # -- checking ----------------------------------------------------------------------------
    def _referenced_files(self) -> set[str]:
        with self.db.session() as s:
            refs = set(s.execute(select(Image.file)).scalars())
            refs |= set(s.execute(select(ExemplarRow.mask_file)).scalars())
            refs |= set(s.execute(select(PartMask.mask_file)).scalars())
            refs |= set(s.execute(select(DescriptorSet.file)).scalars())
        return refs

    def _damage(self, info: ExemplarInfo, sizes: dict[Path, tuple[int, int]]) -> list[str]:
        """What is wrong with the files an exemplar's rows refer to, one line each."""
        out = []
        shape = (info.height, info.width)

        def problem(label: str, path: Path, read: Callable[[], object]) -> None:
            try:
                read()
            except (GbdbError, OSError) as exc:
                if not path.is_file():
                    out.append(f"exemplar {info.id}: {label} file {path} is missing")
                    return
                reason = str(exc).removeprefix(f"{path}: ")
                out.append(f"exemplar {info.id}: {label} file {path} is unreadable: {reason}")

        def image_size() -> None:
            # The header alone: decoding every image would make check as slow as a reindex.
            if info.image_file not in sizes:
                sizes[info.image_file] = imageio.read_size(info.image_file)
            if sizes[info.image_file] != shape:
                h, w = sizes[info.image_file]
                raise InputError(f"{w} x {h}, the catalog says {info.width} x {info.height}")

        problem("image", info.image_file, image_size)
        problem("mask", info.mask_file, lambda: imageio.load_mask(info.mask_file, shape))
        for part, path in sorted(info.part_mask_files.items()):
            problem(f"part mask {part!r}", path, lambda p=path: imageio.load_mask(p, shape))
        return out

    def _empty_damage(self, info: EmptyPhotoInfo, sizes: dict[Path, tuple[int, int]]) -> list[str]:
        """What is wrong with an empty photo's image file, one line or none."""
        path = info.image_file
        try:
            if path not in sizes:
                sizes[path] = imageio.read_size(path)
        except (GbdbError, OSError) as exc:
            if not path.is_file():
                return [f"empty photo {info.id}: image file {path} is missing"]
            reason = str(exc).removeprefix(f"{path}: ")
            return [f"empty photo {info.id}: image file {path} is unreadable: {reason}"]
        if sizes[path] != (info.height, info.width):
            h, w = sizes[path]
            return [
                f"empty photo {info.id}: image file {path} is {w} x {h}, the catalog says "
                f"{info.width} x {info.height}"
            ]
        return []

    def _descriptor_files(self) -> list[tuple[int, str, Path]]:
        """(exemplar id, parameter hash, file) of every descriptor set, current or not."""
        with self.db.session() as s:
            rows = s.execute(
                select(DescriptorSet.exemplar_id, DescriptorSet.param_hash, DescriptorSet.file)
            ).all()
        return [(ex_id, phash, self._abs(rel)) for ex_id, phash, rel in rows]

    def check(self, repair: bool = False) -> CheckReport:
        """Verify that every row has its files and every file its row (:meth:`_check`).

        Alone under the files lock: files a writer has written but not yet committed are
        neither reported as orphans nor moved.
        """
        with self.db.files_lock.exclusive():
            report = self._check(repair)
        if repair and report.index:
            # After the lock is let go: the rebuild takes it alone itself.
            n = self.index.rebuild()
            report.repaired.append(f"rebuilt the retrieval index ({n} exemplars)")
            report.index = self.index.check()
        return report

    def _check(self, repair: bool) -> CheckReport:
        """Verify that every row has its files and every file its row.

        Every file a row refers to is checked: the image (its header, against the stored size),
        the silhouette and each edited part mask (decoded, against the image's size) and the
        descriptor files of every parameter set. A missing or unreadable one is reported in
        ``damaged``; a missing or damaged descriptor file for the library's parameters in
        ``missing_descriptors`` (recomputing it is the pipeline's, ``gbdb.pipeline.check``).
        Nothing here raises on a damaged file.

        With ``repair``, files no row refers to (what a crash left half-done) move to
        ``quarantine/<time>/``. A file is moved only if no committed row refers to it when it is
        moved, so a row committed while check ran keeps its files; referenced files, damaged or
        not, are never moved or deleted.
        """
        report = CheckReport()
        refs = self._referenced_files()
        infos = self.list()
        report.exemplars = len(infos)
        sizes: dict[Path, tuple[int, int]] = {}
        current = {}
        for info in infos:
            report.damaged.extend(self._damage(info, sizes))
            current[info.id] = info.descriptor_file
            if info.descriptor_file is not None:
                try:
                    descriptor_store.read_features(info.descriptor_file)
                except (GbdbError, OSError):  # missing or damaged
                    report.missing_descriptors.append(info.id)
        empties = self.empty_photos()
        report.empty_photos = len(empties)
        for empty in empties:
            report.damaged.extend(self._empty_damage(empty, sizes))
        for ex_id, phash, path in self._descriptor_files():
            # Sets of other parameters are only kept until a reindex replaces them; their file
            # must still be there, since removing the exemplar deletes it by name.
            if ex_id in current and path != current[ex_id] and not path.is_file():
                report.damaged.append(
                    f"exemplar {ex_id}: descriptor file {path} (parameters {phash}) is missing"
                )
        for base in (self.db.images_dir, self.db.descriptors_dir):
            if not base.is_dir():
                continue
            for path in sorted(base.rglob("*")):
                if path.is_file():
                    rel = path.relative_to(self.db.root).as_posix()
                    if rel not in refs:
                        report.orphans.append(path)
        report.index = self.index.check()
        if repair:
            # Read again: an add or a save that committed since the first read owns its files.
            refs = self._referenced_files()
            stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
            qdir = self.db.quarantine_dir / stamp
            for path in report.orphans:
                rel = path.relative_to(self.db.root)
                if rel.as_posix() in refs:
                    continue
                dest = qdir / rel
                dest.parent.mkdir(parents=True, exist_ok=True)
                try:
                    shutil.move(str(path), dest)
                except FileNotFoundError:  # gone meanwhile (another repair, an rm): nothing to do
                    continue
                report.repaired.append(f"moved {rel} to {dest}")
            report.orphans = []
        return report
