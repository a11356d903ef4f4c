"""Descriptor files: one HDF5 file per exemplar, written once (the only module that imports h5py).

A file holds what :func:`gbdb.features.extract_features` computed for one exemplar: the sample
points, their unrotated descriptors (float32, or float16 to halve the disk) and the initialiser
subset, with the parameter hash that names the settings and a format version (the layout is
documented field by field in ``docs/descriptors.md``). Format 2 adds the silhouette's shape
(:class:`~gbdb.featureset.SilhouetteShape`: box, shape code, row middles), so that matching an
exemplar reads this one file and decodes no mask. Labels (each point's body part) change when a user edits joints or part
masks, so they are not in this file.

Writes are atomic: the file is written under a temporary name in the same folder, flushed to disk and
renamed into place, so a reader (or a crash) sees either the old file or the new one, never a half
written one. The layout follows hloc's one dataset per field, with anndata's habit of versioning
attributes on every file.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from pathlib import Path

import h5py
import numpy as np

from gbdb import __version__
from gbdb.errors import DatabaseError, InputError, NotFoundError, ParameterMismatchError
from gbdb.featureset import Features, SilhouetteShape
from gbdb.fileio import fsync_dir
from gbdb.silhouette import SHAPE_SIZE

#: Version of the file layout written; readers take every version in READABLE_VERSIONS.
FORMAT_VERSION = 2
#: Format 1 has no shape group; its exemplars' shapes come from their masks.
READABLE_VERSIONS = (1, 2)
#: How descriptors may be stored on disk (they are always float32 in memory).
DESCRIPTOR_DTYPES = ("float32", "float16")

_REINDEX = "run `gbdb reindex` to recompute them"


def _check_features(features: Features) -> None:
    xy, desc, init = features.xy, features.descriptors, features.initial
    n = len(xy)
    if np.ndim(xy) != 2 or np.shape(xy)[1] != 2:
        raise InputError(f"features.xy: expected shape (N, 2), got {np.shape(xy)}")
    if np.ndim(desc) != 2 or len(desc) != n:
        raise InputError(f"features.descriptors: expected shape ({n}, D), got {np.shape(desc)}")
    if np.ndim(init) != 1 or (len(init) and (np.min(init) < 0 or np.max(init) >= n)):
        raise InputError(f"features.initial: expected indices into {n} points")
    if not isinstance(features.param_hash, str) or not features.param_hash:
        raise InputError("features.param_hash: expected a non-empty string")


def write_features(
    path: str | Path,
    features: Features,
    *,
    shape: SilhouetteShape | None = None,
    dtype: str = "float32",
    rotated: np.ndarray | None = None,
    thetas: np.ndarray | None = None,
) -> Path:
    """Write one exemplar's features atomically.

    Parameters
    ----------
    path : str or Path
        Destination; its folder is created if needed, an existing file is replaced.
    features : gbdb.features.Features
    shape : the silhouette's shape, stored so that matching decodes no mask
    dtype : "float32" or "float16", how the descriptors are stored
    rotated, thetas : (T, N, D) float32 and (T,) float ndarray, optional
        Precomputed rotated descriptors and their angles (radians). gbdb does not store them by
        default (``docs/decisions.md``: computing them at match time is cheaper than reading
        them); the option exists to measure that.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        If the features' arrays are inconsistent.
    """
    _check_features(features)
    if dtype not in DESCRIPTOR_DTYPES:
        raise InputError(f"descriptor dtype {dtype!r}: expected one of {DESCRIPTOR_DTYPES}")
    path = Path(path)
    n, d = features.descriptors.shape
    if rotated is not None:
        rotated = np.asarray(rotated, np.float32)
        thetas = np.asarray(thetas, np.float64)
        if rotated.shape[1:] != (n, d) or thetas.shape != rotated.shape[:1]:
            raise InputError(f"rotated: expected shape (T, {n}, {d}) with (T,) thetas")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}.tmp")
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["format_version"] = np.int64(FORMAT_VERSION)
            f.attrs["param_hash"] = features.param_hash
            f.attrs["scale"] = np.float64(features.scale)
            f.attrs["gbdb_version"] = __version__
            f.create_dataset("points", data=np.asarray(features.xy, np.float32))
            f.create_dataset("descriptors", data=np.asarray(features.descriptors, dtype))
            f.create_dataset("initial", data=np.asarray(features.initial, np.int32))
            if shape is not None:
                g = f.create_group("shape")
                g.create_dataset("box", data=np.asarray(shape.box, np.float64))
                # 96 x 48 bits packed: 576 bytes instead of a PNG to decode.
                g.create_dataset("code", data=np.packbits(np.asarray(shape.code, bool)))
                g.create_dataset("centres", data=np.asarray(shape.centres, np.float64))
            if rotated is not None:
                ds = f.create_dataset("rotated", data=rotated)
                ds.attrs["thetas"] = thetas
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_dir(path.parent)
    return path


def _open(path: Path) -> h5py.File:
    if not path.is_file():
        raise NotFoundError(f"{path}: no such descriptor file")
    try:
        # Files are written once and renamed into place: readers need no HDF5 file lock.
        return h5py.File(path, "r", locking=False)
    except OSError as exc:
        raise DatabaseError(f"{path}: not a readable descriptor file ({exc})") from None


def _check_attrs(f: h5py.File, path: Path, expected_hash: str | None) -> str:
    version = f.attrs.get("format_version")
    if version is None:
        raise DatabaseError(f"{path}: not a gbdb descriptor file (no format_version)")
    if int(version) not in READABLE_VERSIONS:
        raise ParameterMismatchError(
            f"{path}: descriptor file format {int(version)}, this gbdb reads formats "
            f"{', '.join(map(str, READABLE_VERSIONS))}; {_REINDEX}"
        )
    phash = f.attrs.get("param_hash")
    if isinstance(phash, bytes):
        phash = phash.decode()
    if not isinstance(phash, str):
        raise DatabaseError(f"{path}: descriptor file without a parameter hash")
    if expected_hash is not None and phash != expected_hash:
        raise ParameterMismatchError(
            f"{path}: descriptors were computed with parameters {phash}, but {expected_hash} are "
            f"in use; {_REINDEX}"
        )
    return phash


def read_features(path: str | Path, *, expected_hash: str | None = None) -> Features:
    """Read one exemplar's features (:func:`read_exemplar` without the shape)."""
    return read_exemplar(path, expected_hash=expected_hash)[0]


def read_exemplar(
    path: str | Path, *, expected_hash: str | None = None
) -> tuple[Features, SilhouetteShape | None]:
    """Read one exemplar's features and, where stored, its silhouette's shape.

    Parameters
    ----------
    path : str or Path
    expected_hash : str, optional
        The parameter hash in use; a file of other parameters is refused.

    Returns
    -------
    features : gbdb.features.Features (descriptors as float32 whatever their storage)
    shape : SilhouetteShape, or None for a file of format 1

    Raises
    ------
    NotFoundError
        If there is no such file.
    ParameterMismatchError
        If the file has another format version or parameter hash (the message says to run
        ``gbdb reindex``).
    DatabaseError
        If the file is damaged or not a descriptor file.
    """
    path = Path(path)
    shape = None
    with _open(path) as f:
        try:
            phash = _check_attrs(f, path, expected_hash)
            scale = float(f.attrs["scale"])
            xy = np.asarray(f["points"][()], np.float32)
            desc = np.asarray(f["descriptors"][()], np.float32)
            init = np.asarray(f["initial"][()], np.int64)
            if "shape" in f:
                g = f["shape"]
                box = tuple(float(v) for v in np.asarray(g["box"][()], np.float64))
                bits = np.asarray(g["code"][()], np.uint8)
                centres = np.asarray(g["centres"][()], np.float64)
                rows, cols = SHAPE_SIZE[1], SHAPE_SIZE[0]
                if len(box) != 4 or bits.shape != (rows * cols // 8,) or centres.ndim != 1:
                    raise ValueError("inconsistent shape group")
                code = np.unpackbits(bits)[: rows * cols].reshape(rows, cols).astype(bool)
                shape = SilhouetteShape(box, code, centres)
        except (KeyError, OSError, ValueError, TypeError) as exc:
            raise DatabaseError(f"{path}: damaged descriptor file ({exc})") from None
    n = len(xy)
    if xy.shape != (n, 2) or desc.ndim != 2 or len(desc) != n or init.ndim != 1:
        raise DatabaseError(f"{path}: damaged descriptor file (inconsistent shapes)")
    if len(init) and (init.min() < 0 or init.max() >= n):
        raise DatabaseError(f"{path}: damaged descriptor file (initial indices out of range)")
    return Features(xy, desc, init, scale, phash), shape


def read_descriptors(path: str | Path, *, expected_hash: str | None = None) -> np.ndarray:
    """Only the descriptors of one exemplar's file: what the prefilter needs, at a fraction of
    :func:`read_exemplar`'s cost (one dataset instead of seven).

    Returns
    -------
    (N, D) float32 ndarray, whatever the storage type

    Raises
    ------
    NotFoundError, ParameterMismatchError, DatabaseError
        As :func:`read_exemplar`.
    """
    path = Path(path)
    with _open(path) as f:
        try:
            _check_attrs(f, path, expected_hash)
            desc = np.asarray(f["descriptors"][()], np.float32)
        except (KeyError, OSError, ValueError, TypeError) as exc:
            raise DatabaseError(f"{path}: damaged descriptor file ({exc})") from None
    if desc.ndim != 2:
        raise DatabaseError(f"{path}: damaged descriptor file (inconsistent shapes)")
    return desc


def read_rotated(
    path: str | Path, *, expected_hash: str | None = None
) -> tuple[np.ndarray, np.ndarray] | None:
    """Stored rotated descriptors, if the file has them.

    Returns
    -------
    (thetas, rotated) : (T,) float64 and (T, N, D) float32 ndarray, or None
    """
    path = Path(path)
    with _open(path) as f:
        _check_attrs(f, path, expected_hash)
        if "rotated" not in f:
            return None
        try:
            ds = f["rotated"]
            return np.asarray(ds.attrs["thetas"], np.float64), np.asarray(ds[()], np.float32)
        except (KeyError, OSError, ValueError) as exc:
            raise DatabaseError(f"{path}: damaged descriptor file ({exc})") from None
