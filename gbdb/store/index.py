"""The retrieval index: every exemplar's word histogram (``gbdb.codebook``), ready for one matrix
product per query.

Where the vectors live, and why that keeps them consistent:

- **The catalog holds the truth.** Each descriptor set row carries its vector (``code``, float16
  bytes) and the vocabulary it was made with (``code_vocab``). Adding an exemplar or replacing
  its descriptors writes the vector in the same transaction as the row, so index and catalog
  never disagree, and removing an exemplar removes its vector with it: the row's deletion is
  the tombstone. Relabelling changes no vector (the histogram depends on the descriptors alone).
- **A snapshot makes it fast.** ``index/snapshot-<vocabulary>-<max row id>-<tag>/`` holds the vectors
  of every row up to that id as one (N, W) float32 array, memory-mapped by readers. A reader
  takes the snapshot's rows that are still current and reads from the catalog only the rows
  added since. The snapshot is written under the exclusive files lock (so no writer is between
  its first file and its commit, and every row up to the max id is committed), complete under a
  temporary name, renamed into place, and only then named in the catalog (``gbdb_meta``): files
  first, catalog last. A missing or damaged snapshot costs speed, never an answer, and
  ``rebuild`` makes everything again from the descriptor files.
- **The vocabulary** (``index/vocabulary-<hash>.npy``, named in ``gbdb_meta``) is trained on the
  library itself once it has ``MIN_TRAIN_EXEMPLARS`` exemplars, and trained again once it has
  ``RETRAIN_GROWTH`` times the exemplars it saw, until it has seen ``VOCAB_EXEMPLARS``; each
  retraining re-encodes every row. After that it stays, and an add only encodes its own
  descriptors.

The snapshot also holds a projection of its vectors onto their ``PROJECTION_DIMS`` principal
directions (mean, basis, coordinates). A query's scores are then first approximated in that
space, an eighth of the bytes of the vectors, and only the rows whose approximate scores are
among the best few thousand are scored exactly (the refinement step of Jégou, Tavenard, Douze
and Amsaleg, ICASSP 2011). Snapshots written without it are scored in full.

A snapshot is rewritten (compacted) when the rows added or removed since exceed an eighth of
it, so an import writes each vector a bounded number of times (never a rewrite per add) and
removals do not pile up in it.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sqlalchemy import case, func, select, update

from gbdb.codebook import DEFAULT_WORDS, encode, train_vocabulary, vocabulary_hash
from gbdb.errors import GbdbError
from gbdb.fileio import fsync_dir, write_atomic
from gbdb.silhouette import COARSE_BYTES, coarse_overlaps, coarse_shape
from gbdb.store import descriptors as descriptor_store
from gbdb.store.models import DescriptorSet, Meta

INDEX_DIR = "index"
#: The library size from which a vocabulary is trained: with fewer exemplars, their sides are
#: no more than the default ``index_top_k`` and every query reads them all anyway.
MIN_TRAIN_EXEMPLARS = 100
#: Exemplars a vocabulary is trained on at most, evenly spaced by row id.
VOCAB_EXEMPLARS = 400
#: A vocabulary is trained again once the library has this many times the exemplars it saw
#: (up to VOCAB_EXEMPLARS): at 100 and then 400, so importing a few hundred trains once.
RETRAIN_GROWTH = 4
#: Rows added since the snapshot that make a new one worth writing: at least this many ...
SNAPSHOT_MIN_NEW = 256
#: ... and at least this share of the snapshot's rows.
SNAPSHOT_GROWTH = 0.125

#: Principal directions a snapshot's projection keeps (measured in ``docs/decisions.md``, "Scale").
PROJECTION_DIMS = 64
#: Rows the projection is fitted on at most, evenly spaced.
PROJECTION_SAMPLE = 20_000

#: A method's default for "read the catalog entry here" (None is an entry that is not there).
_READ_HERE = object()


@dataclass(frozen=True)
class Vocabulary:
    """The index's vocabulary: (W, D) float32 unit rows, its hash, how many exemplars it saw."""

    words: np.ndarray
    hash: str
    trained_on: int


@dataclass(frozen=True)
class Snapshot:
    """Vectors of every row up to ``max_id``: ``row_ids`` (N,) int64 ascending, ``vectors``
    (N, W) float32 and ``shapes`` (N, 36) uint8 coarse shapes, zero where a row has none (both
    memory-mapped); and, where it was written with one, the vectors' projection: ``mean`` (W,)
    float32, ``basis`` (W, P) float32 orthonormal columns and ``coords`` (N, P) float32, the
    vectors less the mean times the basis (memory-mapped)."""

    name: str
    vocab: str
    max_id: int
    row_ids: np.ndarray
    vectors: np.ndarray
    shapes: np.ndarray
    mean: np.ndarray | None = None
    basis: np.ndarray | None = None
    coords: np.ndarray | None = None


def _npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def _code_bytes(hist: np.ndarray) -> bytes:
    return np.asarray(hist, np.float16).tobytes()


def _code_array(code: bytes, words: int) -> np.ndarray | None:
    v = np.frombuffer(code, np.float16)
    return v.astype(np.float32) if len(v) == words else None


def _shape_array(bits: bytes | None) -> np.ndarray:
    """(36,) uint8 coarse shape of a catalog row; zeros (an empty shape: no bonus) for none."""
    v = np.frombuffer(bits, np.uint8) if bits is not None else np.zeros(0, np.uint8)
    return v if len(v) == COARSE_BYTES else np.zeros(COARSE_BYTES, np.uint8)


def fit_projection(vectors: np.ndarray, dims: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The mean and principal directions of many vectors (Pearson's principal components, from
    the eigenvectors of the scatter matrix of an evenly spaced sample).

    Parameters
    ----------
    vectors : (N, W) float, N >= 1
    dims : how many directions (at most W); None for ``PROJECTION_DIMS``

    Returns
    -------
    mean : (W,) float32
    basis : (W, min(dims, W)) float32 orthonormal columns, the most variance first
    """
    v = np.asarray(vectors)
    step = max(1, -(-len(v) // PROJECTION_SAMPLE))
    sample = np.asarray(v[::step], np.float64)
    mean = sample.mean(axis=0)
    centred = sample - mean
    _, vecs = np.linalg.eigh(centred.T @ centred)
    dims = PROJECTION_DIMS if dims is None else dims
    basis = vecs[:, ::-1][:, : min(dims, v.shape[1])]
    return mean.astype(np.float32), np.ascontiguousarray(basis, np.float32)


def project(vectors: np.ndarray, mean: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """(N, W) vectors as coordinates in a projection's basis: (N, P) float32."""
    return ((np.asarray(vectors, np.float32) - mean) @ basis).astype(np.float32)


def shape_bits(shape) -> bytes | None:
    """A silhouette shape's (``SilhouetteShape``) coarse shape as stored in a catalog row."""
    return None if shape is None else coarse_shape(shape.code).tobytes()


class RetrievalIndex:
    """The retrieval index of one library's descriptor parameters.

    Parameters
    ----------
    db : gbdb.store.database.Database
    param_hash : the descriptor parameters whose rows it indexes
    """

    def __init__(self, db, param_hash: str):
        self.db = db
        self.param_hash = param_hash
        self._vocab: Vocabulary | None = None
        self._snapshot: Snapshot | None = None

    @property
    def folder(self) -> Path:
        return self.db.root / INDEX_DIR

    def _meta_key(self, what: str) -> str:
        return f"index.{what}.{self.param_hash}"

    def _meta(self, what: str) -> dict | None:
        with self.db.session() as s:
            row = s.get(Meta, self._meta_key(what))
        if row is None:
            return None
        try:
            return json.loads(row.value)
        except ValueError:
            return None

    def _metas(self) -> dict[str, dict | None]:
        """The vocabulary's and the snapshot's catalog entries, in one query."""
        keys = {self._meta_key(w): w for w in ("vocabulary", "snapshot")}
        out: dict[str, dict | None] = {"vocabulary": None, "snapshot": None}
        with self.db.session() as s:
            rows = s.execute(select(Meta.key, Meta.value).where(Meta.key.in_(keys))).all()
        for key, value in rows:
            try:
                out[keys[key]] = json.loads(value)
            except ValueError:
                pass
        return out

    # -- the vocabulary ------------------------------------------------------------------------
    def vocabulary(self, meta=_READ_HERE) -> Vocabulary | None:
        """The current vocabulary, or None before the library has one (or if its file is
        unreadable: the rows then wait for ``rebuild``). ``meta``: its catalog entry if the
        caller has just read it (:meth:`_metas`)."""
        meta = self._meta("vocabulary") if meta is _READ_HERE else meta
        if meta is None:
            return None
        if self._vocab is not None and self._vocab.hash == meta.get("hash"):
            return self._vocab
        path = self.folder / f"vocabulary-{meta.get('hash')}.npy"
        try:
            words = np.load(path, allow_pickle=False)
        except (OSError, ValueError):
            return None
        if words.ndim != 2 or vocabulary_hash(words) != meta.get("hash"):
            return None
        self._vocab = Vocabulary(words.astype(np.float32), meta["hash"], int(meta["trained_on"]))
        return self._vocab

    def encode(self, descriptors: np.ndarray, shape=None) -> dict:
        """An exemplar's index columns for its descriptor set row: ``code`` and
        ``code_vocab`` (None before the library has a vocabulary) and ``shape_bits``.

        Parameters
        ----------
        descriptors : (N, D) float
        shape : SilhouetteShape or None, the silhouette's shape stored with the descriptors
        """
        vocab = self.vocabulary()
        return {
            "code": None if vocab is None else _code_bytes(encode(descriptors, vocab.words)),
            "code_vocab": None if vocab is None else vocab.hash,
            "shape_bits": shape_bits(shape),
        }

    # -- reading -------------------------------------------------------------------------------
    def snapshot(self, meta=_READ_HERE) -> Snapshot | None:
        """The snapshot the catalog names, memory-mapped; None if there is none or it is
        unreadable. ``meta``: its catalog entry if the caller has just read it."""
        meta = self._meta("snapshot") if meta is _READ_HERE else meta
        if meta is None:
            return None
        name = meta.get("name", "")
        snap = self._snapshot
        if snap is not None and snap.name == name:
            return snap
        folder = self.folder / name
        try:
            row_ids = np.load(folder / "row_ids.npy", allow_pickle=False)
            vectors = np.load(folder / "vectors.npy", mmap_mode="r", allow_pickle=False)
            shapes = np.load(folder / "shapes.npy", mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError):
            return None
        if (
            row_ids.ndim != 1
            or vectors.ndim != 2
            or len(vectors) != len(row_ids)
            or shapes.shape != (len(row_ids), COARSE_BYTES)
        ):
            return None
        self._snapshot = Snapshot(
            name,
            meta["vocab"],
            int(meta["max_id"]),
            row_ids,
            vectors,
            shapes,
            *self._projection(folder, vectors.shape),
        )
        return self._snapshot

    @staticmethod
    def _projection(folder: Path, shape: tuple[int, int]) -> tuple:
        """A snapshot folder's projection (mean, basis, coords), or three Nones where it has
        none or it does not fit the vectors: the snapshot is then scored in full."""
        try:
            mean = np.load(folder / "mean.npy", allow_pickle=False)
            basis = np.load(folder / "basis.npy", allow_pickle=False)
            coords = np.load(folder / "coords.npy", mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError):
            return None, None, None
        n, width = shape
        if (
            mean.shape != (width,)
            or basis.ndim != 2
            or basis.shape[0] != width
            or coords.shape != (n, basis.shape[1])
        ):
            return None, None, None
        return mean.astype(np.float32), basis.astype(np.float32), coords

    def _usable_snapshot(self, vocab: Vocabulary) -> Snapshot | None:
        snap = self.snapshot()
        if snap is None or snap.vocab != vocab.hash or snap.vectors.shape[1] != len(vocab.words):
            return None
        return snap

    @staticmethod
    def _positions(snap: Snapshot, row_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which rows the snapshot holds, and where: (M,) bool and (M,) int positions."""
        if not len(snap.row_ids):
            return np.zeros(len(row_ids), bool), np.zeros(len(row_ids), np.int64)
        pos = np.searchsorted(snap.row_ids, row_ids).clip(0, len(snap.row_ids) - 1)
        return snap.row_ids[pos] == row_ids, pos

    def _catalog_vectors(
        self, row_ids: np.ndarray, after: int, vocab: Vocabulary
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectors and coarse shapes of the rows added since a snapshot (ids above ``after``),
        from the catalog: (M,) bool found, (found.sum(), W) float32, (found.sum(), 36) uint8."""
        found = np.zeros(len(row_ids), bool)
        out = np.zeros((len(row_ids), len(vocab.words)), np.float32)
        shapes = np.zeros((len(row_ids), COARSE_BYTES), np.uint8)
        where = {int(r): k for k, r in enumerate(row_ids)}
        with self.db.session() as s:
            rows = s.execute(
                select(DescriptorSet.id, DescriptorSet.code, DescriptorSet.shape_bits).where(
                    DescriptorSet.id > after,
                    DescriptorSet.param_hash == self.param_hash,
                    DescriptorSet.code_vocab == vocab.hash,
                )
            ).all()
        for rid, code, bits in rows:
            k = where.get(int(rid))
            vec = None if k is None or code is None else _code_array(code, len(vocab.words))
            if vec is not None:
                out[k] = vec
                shapes[k] = _shape_array(bits)
                found[k] = True
        return found, out[found], shapes[found]

    def vectors(self, row_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The vectors of the given descriptor set rows, where the index has them.

        Parameters
        ----------
        row_ids : (M,) int, descriptor set row ids (each exemplar's current set)

        Returns
        -------
        found : (M,) bool, which rows have a vector under the current vocabulary
        vectors : (found.sum(), W) float32, in the order of ``row_ids[found]``
        """
        row_ids = np.asarray(row_ids, np.int64)
        vocab = self.vocabulary()
        if vocab is None or len(row_ids) == 0:
            return np.zeros(len(row_ids), bool), np.zeros((0, DEFAULT_WORDS), np.float32)
        out = np.zeros((len(row_ids), len(vocab.words)), np.float32)
        found = np.zeros(len(row_ids), bool)
        snap = self._usable_snapshot(vocab)
        max_id = 0 if snap is None else snap.max_id
        if snap is not None:
            found, pos = self._positions(snap, row_ids)
            k = np.flatnonzero(found)
            order = np.argsort(pos[k], kind="stable")
            # Ascending positions read the memory map in one sweep.
            out[k[order]] = snap.vectors[pos[k][order]]
        later = ~found & (row_ids > max_id)
        if later.any():
            sub_found, vectors, _ = self._catalog_vectors(row_ids[later], max_id, vocab)
            k = np.flatnonzero(later)[sub_found]
            out[k] = vectors
            found[k] = True
        return found, out[found]

    def scores(
        self,
        row_ids: np.ndarray,
        costs: np.ndarray,
        query_shapes: np.ndarray | None = None,
        shape_weight: float = 0.0,
        best: int | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The index score of the given rows: their vectors times ``costs``, less
        ``shape_weight`` times the overlap of their coarse shapes with the query's, without
        gathering the vectors (at 100,000 exemplars they are 200 MB; the product is one pass
        over the memory map).

        With ``best``, a snapshot that holds a projection is scored in two steps: every row
        approximately, through the projection, then exactly only the rows with an entry among
        the ``best`` approximate scores. The other entries are +inf, so a shortlist of no more
        than ``best`` entries is drawn from exact scores alone.

        Parameters
        ----------
        row_ids : (M,) int, descriptor set row ids
        costs : (W, S) float32, a cost per word and column (``matching.retrieve.word_costs``)
        query_shapes : (S, 36) uint8 or None, the query's coarse shape for each column (as
            seen by the exemplars as stored, and mirrored); None ranks by the vectors alone
        shape_weight : float
        best : int or None, how many entries the approximate step keeps; None scores every
            row exactly

        Returns
        -------
        found : (M,) bool, which rows have a vector under the current vocabulary
        scores : (found.sum(), S) float32, in the order of ``row_ids[found]``
        """
        row_ids = np.asarray(row_ids, np.int64)
        costs = np.asarray(costs, np.float32)
        vocab = self.vocabulary()
        found = np.zeros(len(row_ids), bool)
        out = np.zeros((len(row_ids), costs.shape[1]), np.float32)
        if vocab is None or len(row_ids) == 0 or costs.shape[0] != len(vocab.words):
            return found, out[found]
        cols = costs.shape[1]
        use_shape = query_shapes is not None and shape_weight != 0.0

        def shape_terms(shapes: np.ndarray) -> np.ndarray | float:
            if not use_shape:
                return 0.0
            return shape_weight * coarse_overlaps(shapes, query_shapes[:cols])

        snap = self._usable_snapshot(vocab)
        max_id = 0 if snap is None else snap.max_id
        if snap is not None:
            found, pos = self._positions(snap, row_ids)
            if found.any():
                # Overlaps of every snapshot row in one contiguous pass: cheaper than gathering
                # the rows asked for first.
                terms = shape_terms(np.asarray(snap.shapes))
                out[found] = self._snapshot_scores(snap, pos[found], costs, terms, best)
        later = ~found & (row_ids > max_id)
        if later.any():
            sub_found, vectors, shapes = self._catalog_vectors(row_ids[later], max_id, vocab)
            k = np.flatnonzero(later)[sub_found]
            out[k] = vectors @ costs - shape_terms(shapes)
            found[k] = True
        return found, out[found]

    @staticmethod
    def _snapshot_scores(
        snap: Snapshot, at: np.ndarray, costs: np.ndarray, terms, best: int | None
    ) -> np.ndarray:
        """Scores of the snapshot rows at positions ``at`` (F,): (F, S) float32, exact, or
        exact for the rows the projection ranks among the ``best`` entries and +inf for the
        rest (:meth:`scores`)."""
        cols = costs.shape[1]
        if best is None or snap.coords is None or len(at) * cols <= best:
            return (np.asarray(snap.vectors @ costs) - terms)[at]
        offset = snap.mean @ costs
        approx = (np.asarray(snap.coords @ (snap.basis.T @ costs)) + offset - terms)[at]
        keep = np.argpartition(approx.ravel(), best - 1)[:best]
        rows = np.unique(keep // cols)
        # Ascending positions read the memory map in one sweep.
        order = np.argsort(at[rows], kind="stable")
        rows = rows[order]
        exact = np.asarray(snap.vectors[at[rows]]) @ costs
        if not np.isscalar(terms):
            exact -= terms[at[rows]]
        scores = np.full((len(at), cols), np.inf, np.float32)
        scores[rows] = exact
        return scores

    # -- keeping it up to date -------------------------------------------------------------------
    def _current_rows(self, session) -> list[tuple[int, str]]:
        return [
            (int(r), f)
            for r, f in session.execute(
                select(DescriptorSet.id, DescriptorSet.file)
                .where(DescriptorSet.param_hash == self.param_hash)
                .order_by(DescriptorSet.id)
            ).all()
        ]

    def _count(self, session) -> int:
        """Current rows of these parameters."""
        return session.execute(
            select(func.count(DescriptorSet.id)).where(DescriptorSet.param_hash == self.param_hash)
        ).scalar_one()

    def _training_due(self, vocab: Vocabulary | None, n: int) -> bool:
        return vocab is None or vocab.trained_on * RETRAIN_GROWTH <= min(n, VOCAB_EXEMPLARS)

    def needs_refresh(self) -> bool:
        """Whether :meth:`refresh` has work: a vocabulary to train, or a snapshot to write.

        Asked after every add, so it reads the catalog twice: both index entries at once, then
        both counts at once."""
        metas = self._metas()
        vocab = self.vocabulary(metas["vocabulary"])
        snap = None if vocab is None else self.snapshot(metas["snapshot"])
        max_id = snap.max_id if snap is not None and snap.vocab == vocab.hash else 0
        with self.db.session() as s:
            n, new = s.execute(
                select(
                    func.count(DescriptorSet.id),
                    func.coalesce(func.sum(case((DescriptorSet.id > max_id, 1), else_=0)), 0),
                ).where(DescriptorSet.param_hash == self.param_hash)
            ).one()
        n, new = int(n), int(new)
        if self._training_due(vocab, n):
            return n >= MIN_TRAIN_EXEMPLARS
        held = len(snap.row_ids) if snap is not None and max_id else 0
        # Rows removed since the snapshot are dead weight in it; rows added are read from the
        # catalog on every query. Either, past an eighth of the snapshot, pays for a rewrite.
        dead = held - (n - new) if held else 0
        due = max(SNAPSHOT_MIN_NEW, SNAPSHOT_GROWTH * held)
        return new >= due or dead >= due or bool(new and held == 0)

    def refresh(self, *, wait: bool = False) -> bool:
        """Train the vocabulary or write a snapshot where due (:meth:`needs_refresh`).

        Runs under the exclusive files lock; with ``wait=False`` (after an add) it gives up at
        once if another process holds the lock, since the next add will try again.

        Returns
        -------
        bool, whether anything was written
        """
        if not self.needs_refresh():
            return False
        with self.db.files_lock.exclusive(timeout=None if wait else 0.0) as held:
            if not held or not self.needs_refresh():
                return False
            with self.db.session() as s:
                n = self._count(s)
            if self._training_due(self.vocabulary(), n):
                self._train_and_encode()
            self._write_snapshot()
            return True

    def rebuild(self) -> int:
        """Train the vocabulary afresh, re-encode every row from its descriptor file and write
        the snapshot (``gbdb reindex --index``). Returns the rows encoded."""
        with self.db.files_lock.exclusive():
            n = self._train_and_encode(force=True)
            self._write_snapshot()
            return n

    def _train_and_encode(self, force: bool = False) -> int:
        """Under the exclusive lock: a vocabulary from up to VOCAB_EXEMPLARS rows, then every row
        re-encoded with it."""
        with self.db.session() as s:
            rows = self._current_rows(s)
        if len(rows) < MIN_TRAIN_EXEMPLARS and not force:
            return 0
        if not rows:
            return 0
        step = max(1, -(-len(rows) // VOCAB_EXEMPLARS))
        sample = rows[::step]
        descs = []
        for _, rel in sample:
            try:
                descs.append(descriptor_store.read_descriptors(self.db.root / rel))
            except GbdbError:
                continue  # a damaged file is `check`'s to report; train on the others
        stacked = np.concatenate(descs) if descs else np.zeros((0, 1), np.float32)
        words = min(DEFAULT_WORDS, len(stacked))
        if words < 2:
            return 0
        centres = train_vocabulary(stacked, words)
        vh = vocabulary_hash(centres)
        self.folder.mkdir(exist_ok=True)
        write_atomic(self.folder / f"vocabulary-{vh}.npy", _npy_bytes(centres))
        vocab = Vocabulary(centres, vh, len(sample))
        encoded = 0
        batch: list[dict] = []
        for rid, rel in rows:
            try:
                feats, shape = descriptor_store.read_exemplar(self.db.root / rel)
            except GbdbError:
                continue
            code = _code_bytes(encode(feats.descriptors, centres))
            batch.append(
                {"id": rid, "code": code, "code_vocab": vh, "shape_bits": shape_bits(shape)}
            )
            encoded += 1
            if len(batch) >= 500:
                self._store_codes(batch)
                batch = []
        self._store_codes(batch)
        with self.db.write() as s:
            s.merge(
                Meta(
                    key=self._meta_key("vocabulary"),
                    value=json.dumps({"hash": vh, "trained_on": vocab.trained_on}),
                )
            )
        self._vocab = vocab
        self._remove_unnamed()
        return encoded

    def _store_codes(self, batch: list[dict]) -> None:
        """Index columns of many rows: dicts of ``id`` and the columns to set."""
        if not batch:
            return
        with self.db.write() as s:
            for b in batch:
                values = {k: v for k, v in b.items() if k != "id"}
                s.execute(update(DescriptorSet).where(DescriptorSet.id == b["id"]).values(**values))

    def complete_shapes(self) -> int:
        """Store the coarse shape of every row that has none while its descriptor file holds a
        shape (rows of a catalog from before the index ranked by shape; ``gbdb db upgrade``),
        then write a snapshot. Under the exclusive files lock. Returns the rows completed."""
        with self.db.files_lock.exclusive():
            with self.db.session() as s:
                rows = s.execute(
                    select(DescriptorSet.id, DescriptorSet.file).where(
                        DescriptorSet.param_hash == self.param_hash,
                        DescriptorSet.shape_bits.is_(None),
                    )
                ).all()
            batch = []
            for rid, rel in rows:
                try:
                    _, shape = descriptor_store.read_exemplar(self.db.root / rel)
                except GbdbError:
                    continue
                if shape is not None:
                    batch.append({"id": int(rid), "shape_bits": shape_bits(shape)})
            for k in range(0, len(batch), 500):
                self._store_codes(batch[k : k + 500])
            if batch and self.vocabulary() is not None:
                self._write_snapshot()
            return len(batch)

    def _write_snapshot(self) -> None:
        """Under the exclusive lock: every current row's vector up to the newest id, as one
        array, then named in the catalog."""
        vocab = self.vocabulary()
        if vocab is None:
            return
        width = len(vocab.words)
        with self.db.session() as s:
            rows = s.execute(
                select(DescriptorSet.id, DescriptorSet.code, DescriptorSet.shape_bits)
                .where(
                    DescriptorSet.param_hash == self.param_hash,
                    DescriptorSet.code_vocab == vocab.hash,
                )
                .order_by(DescriptorSet.id)
            ).all()
            max_id = s.execute(select(func.max(DescriptorSet.id))).scalar_one() or 0
        ids, vecs, shapes = [], [], []
        for rid, code, bits in rows:
            v = None if code is None else _code_array(code, width)
            if v is not None:
                ids.append(int(rid))
                vecs.append(v)
                shapes.append(_shape_array(bits))
        # A name of its own: a compaction after removals has the same max id as the snapshot
        # it replaces, which readers may still have mapped.
        name = f"snapshot-{vocab.hash}-{max_id}-{uuid.uuid4().hex[:8]}"
        final = self.folder / name
        self.folder.mkdir(exist_ok=True)
        tmp = self.folder / f".{name}.tmp"
        tmp.mkdir()
        write_atomic(tmp / "row_ids.npy", _npy_bytes(np.asarray(ids, np.int64)))
        vectors = np.asarray(vecs, np.float32).reshape(len(ids), width)
        write_atomic(tmp / "vectors.npy", _npy_bytes(vectors))
        shape_rows = np.asarray(shapes, np.uint8).reshape(len(ids), COARSE_BYTES)
        write_atomic(tmp / "shapes.npy", _npy_bytes(shape_rows))
        if len(ids) > PROJECTION_DIMS:
            mean, basis = fit_projection(vectors)
            write_atomic(tmp / "mean.npy", _npy_bytes(mean))
            write_atomic(tmp / "basis.npy", _npy_bytes(basis))
            write_atomic(tmp / "coords.npy", _npy_bytes(project(vectors, mean, basis)))
        os.replace(tmp, final)
        fsync_dir(self.folder)
        with self.db.write() as s:
            s.merge(
                Meta(
                    key=self._meta_key("snapshot"),
                    value=json.dumps({"name": name, "vocab": vocab.hash, "max_id": max_id}),
                )
            )
        self._snapshot = None
        self._remove_unnamed()

    def _remove_unnamed(self) -> None:
        """Delete vocabularies and snapshots the catalog no longer names (under the exclusive
        lock; a reader that mapped an old snapshot keeps reading it until it closes)."""
        keep = set()
        for what in ("vocabulary", "snapshot"):
            meta = self._meta(what)
            if meta is not None:
                keep.add(meta.get("name") or f"vocabulary-{meta.get('hash')}.npy")
        others = _other_parameter_files(self.db, self.param_hash)
        for path in self.folder.iterdir() if self.folder.is_dir() else ():
            if path.name in keep or path.name in others:
                continue
            if path.is_dir():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)

    # -- checking --------------------------------------------------------------------------------
    def check(self) -> list[str]:
        """What is wrong with the index, one line each (nothing raises).

        Every current row must have a vector under the current vocabulary (once there is one),
        and the snapshot must hold each of its rows' vectors as the catalog has them.
        """
        problems = []
        with self.db.session() as s:
            rows = s.execute(
                select(
                    DescriptorSet.id,
                    DescriptorSet.code,
                    DescriptorSet.code_vocab,
                    DescriptorSet.shape_bits,
                ).where(DescriptorSet.param_hash == self.param_hash)
            ).all()
        meta = self._meta("vocabulary")
        vocab = self.vocabulary()
        if meta is None:
            if len(rows) >= MIN_TRAIN_EXEMPLARS:
                problems.append(f"the index has no vocabulary for {len(rows)} exemplars")
            return problems
        if vocab is None:
            return [f"index vocabulary {meta.get('hash')} is missing or damaged"]
        stale = [r for r, code, vh, _ in rows if code is None or vh != vocab.hash]
        if stale:
            problems.append(f"{len(stale)} exemplars are not in the index")
        snap_meta = self._meta("snapshot")
        if snap_meta is not None:
            snap = self.snapshot()
            if snap is None:
                problems.append(f"index snapshot {snap_meta.get('name')} is missing or damaged")
            elif snap.vocab == vocab.hash:
                codes = {int(r): (code, bits) for r, code, vh, bits in rows if vh == vocab.hash}
                wrong = 0
                for k, rid in enumerate(snap.row_ids):
                    code, bits = codes.get(int(rid), (None, None))
                    if code is None:
                        continue  # removed since: its deletion is the tombstone
                    v = _code_array(code, snap.vectors.shape[1])
                    if (
                        v is None
                        or not np.array_equal(v, snap.vectors[k])
                        or not np.array_equal(_shape_array(bits), snap.shapes[k])
                    ):
                        wrong += 1
                if wrong:
                    problems.append(f"the index snapshot disagrees with {wrong} catalog rows")
                if snap.coords is not None and not _projection_fits(snap):
                    problems.append(f"index snapshot {snap.name}'s projection disagrees with it")
        return problems


def _projection_fits(snap: Snapshot, chunk: int = 8192) -> bool:
    """Whether a snapshot's coordinates are its vectors projected (to float32 rounding)."""
    for k in range(0, len(snap.row_ids), chunk):
        want = project(snap.vectors[k : k + chunk], snap.mean, snap.basis)
        if not np.allclose(snap.coords[k : k + chunk], want, atol=1e-4):
            return False
    return True


def _other_parameter_files(db, param_hash: str) -> set[str]:
    """Index files other parameter sets' indexes name (kept until a reindex replaces them)."""
    names = set()
    with db.session() as s:
        rows = s.execute(select(Meta.key, Meta.value).where(Meta.key.like("index.%"))).all()
    for key, value in rows:
        if key.endswith(f".{param_hash}"):
            continue
        try:
            meta = json.loads(value)
        except ValueError:
            continue
        names.add(meta.get("name") or f"vocabulary-{meta.get('hash')}.npy")
    return names
