"""The catalog's schema: SQLAlchemy 2.0 typed ORM models.

Files (images, masks, descriptors) live beside the catalog and are named here by their
content hash or a per-exemplar uid; the catalog row is what makes a file part of the database.
"""

from __future__ import annotations

import datetime as dt
import enum
from typing import Annotated

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Enum,
    Float,
    ForeignKey,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

intpk = Annotated[int, mapped_column(Integer, primary_key=True)]
str64 = Annotated[str, mapped_column(String(64))]
str255 = Annotated[str, mapped_column(String(255))]


def utcnow() -> dt.datetime:
    return dt.datetime.now(dt.UTC).replace(tzinfo=None)


timestamp = Annotated[dt.datetime, mapped_column(DateTime, default=utcnow)]


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class Visibility(enum.StrEnum):
    """Whether a joint is seen, hidden behind something (position estimated), or not there."""

    visible = "visible"
    occluded = "occluded"
    absent = "absent"


class Meta(Base):
    """Key/value facts about the catalog (which gbdb version wrote it)."""

    __tablename__ = "gbdb_meta"
    key: Mapped[str] = mapped_column(String(64), primary_key=True)
    value: Mapped[str] = mapped_column(Text)


class Template(Base):
    """A skeleton template, stored whole so the catalog explains itself."""

    __tablename__ = "templates"
    id: Mapped[intpk]
    name: Mapped[str64] = mapped_column(unique=True)
    definition: Mapped[dict] = mapped_column(JSON)
    created_at: Mapped[timestamp]


class Image(Base):
    """A stored image file, shared by every exemplar (person) in it."""

    __tablename__ = "images"
    id: Mapped[intpk]
    sha256: Mapped[str64] = mapped_column(unique=True)
    file: Mapped[str255]
    width: Mapped[int]
    height: Mapped[int]
    original_name: Mapped[str | None] = mapped_column(String(1024))
    created_at: Mapped[timestamp]
    exemplars: Mapped[list[ExemplarRow]] = relationship(back_populates="image")


class EmptyPhoto(Base):
    """A stored image with nobody in it: the person detector's negatives and calibration."""

    __tablename__ = "empty_photos"
    id: Mapped[intpk]
    image_id: Mapped[int] = mapped_column(ForeignKey("images.id"), unique=True)
    sequence: Mapped[str | None] = mapped_column(String(255))
    created_at: Mapped[timestamp]
    image: Mapped[Image] = relationship()


class ExemplarRow(Base):
    """One person in one image, with its silhouette, joints and part masks."""

    __tablename__ = "exemplars"
    __table_args__ = (UniqueConstraint("image_id", "template_id", "box_key"),)
    id: Mapped[intpk]
    uid: Mapped[str] = mapped_column(String(32), unique=True)
    image_id: Mapped[int] = mapped_column(ForeignKey("images.id"), index=True)
    template_id: Mapped[int] = mapped_column(ForeignKey("templates.id"))
    bbox_x: Mapped[float] = mapped_column(Float)
    bbox_y: Mapped[float] = mapped_column(Float)
    bbox_w: Mapped[float] = mapped_column(Float)
    bbox_h: Mapped[float] = mapped_column(Float)
    #: The box rounded to a tenth of a pixel: what makes "the same person" for duplicates.
    box_key: Mapped[str64]
    mask_sha256: Mapped[str64]
    mask_file: Mapped[str255]
    mask_estimated: Mapped[bool] = mapped_column(Boolean, default=False)
    source: Mapped[str | None] = mapped_column(String(1024))
    sequence: Mapped[str | None] = mapped_column(String(255), index=True)
    external_id: Mapped[str | None] = mapped_column(String(64))
    #: Fields of the source record gbdb does not interpret (COCO's scene, area...), kept so an
    #: export gives back what was imported.
    extra: Mapped[dict | None] = mapped_column(JSON)
    #: Bumped by every change of joints or part masks (the label page's optimistic locking).
    version: Mapped[int] = mapped_column(Integer, default=1)
    created_at: Mapped[timestamp]
    updated_at: Mapped[dt.datetime] = mapped_column(DateTime, default=utcnow, onupdate=utcnow)

    image: Mapped[Image] = relationship(back_populates="exemplars")
    template: Mapped[Template] = relationship()
    joints: Mapped[list[Joint]] = relationship(
        back_populates="exemplar", cascade="all, delete-orphan", order_by="Joint.id"
    )
    part_masks: Mapped[list[PartMask]] = relationship(
        back_populates="exemplar", cascade="all, delete-orphan", order_by="PartMask.id"
    )
    descriptor_sets: Mapped[list[DescriptorSet]] = relationship(
        back_populates="exemplar", cascade="all, delete-orphan"
    )


class Joint(Base):
    __tablename__ = "joints"
    __table_args__ = (UniqueConstraint("exemplar_id", "name"),)
    id: Mapped[intpk]
    exemplar_id: Mapped[int] = mapped_column(
        ForeignKey("exemplars.id", ondelete="CASCADE"), index=True
    )
    name: Mapped[str64]
    visibility: Mapped[Visibility] = mapped_column(
        Enum(Visibility, native_enum=False, length=16, validate_strings=True)
    )
    x: Mapped[float | None] = mapped_column(Float)
    y: Mapped[float | None] = mapped_column(Float)
    exemplar: Mapped[ExemplarRow] = relationship(back_populates="joints")


class PartMask(Base):
    """A part mask the user edited; parts without a row use the default from joints and
    silhouette."""

    __tablename__ = "part_masks"
    __table_args__ = (UniqueConstraint("exemplar_id", "part"),)
    id: Mapped[intpk]
    exemplar_id: Mapped[int] = mapped_column(
        ForeignKey("exemplars.id", ondelete="CASCADE"), index=True
    )
    part: Mapped[str64]
    mask_sha256: Mapped[str64]
    mask_file: Mapped[str255]
    exemplar: Mapped[ExemplarRow] = relationship(back_populates="part_masks")


class DescriptorSet(Base):
    """An exemplar's descriptor file for one parameter hash, and its points' part labels."""

    __tablename__ = "descriptor_sets"
    __table_args__ = (UniqueConstraint("exemplar_id", "param_hash"),)
    id: Mapped[intpk]
    exemplar_id: Mapped[int] = mapped_column(
        ForeignKey("exemplars.id", ondelete="CASCADE"), index=True
    )
    param_hash: Mapped[str] = mapped_column(String(32))
    file: Mapped[str255]
    n_points: Mapped[int]
    #: Part index of each point (int8, -1 for none), kept here because it changes with labels
    #: while the descriptor file is written once.
    point_parts: Mapped[bytes | None] = mapped_column(LargeBinary)
    #: The retrieval index's vector of these descriptors (``gbdb.store.index``): the word
    #: histogram as float16 bytes, committed with the row so that index and catalog agree.
    #: None until the library has a vocabulary.
    code: Mapped[bytes | None] = mapped_column(LargeBinary)
    #: The vocabulary ``code`` was made with (``gbdb.codebook.vocabulary_hash``).
    code_vocab: Mapped[str | None] = mapped_column(String(16))
    #: The silhouette's coarse shape (``gbdb.silhouette.coarse_shape``, 36 bytes) the index
    #: ranks by beside the vector; None where the descriptor file holds no shape.
    shape_bits: Mapped[bytes | None] = mapped_column(LargeBinary)
    created_at: Mapped[timestamp]
    exemplar: Mapped[ExemplarRow] = relationship(back_populates="descriptor_sets")
