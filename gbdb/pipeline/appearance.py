"""The exemplars whose boxes look most like a box query's, and their poses placed in its box.

Every labelled exemplar's box appearance (:mod:`gbdb.segmentation.appearance`) is kept in one
derived file of the database (``derived/appearance``), a row per exemplar and descriptor set:
a new silhouette is a new descriptor set and so a new row, and the first query after exemplars
were added computes only theirs (an image read and a HOG each, about 4 ms) and writes the table
again whole. Rows of removed exemplars stay until the table is next written and are never
candidates. A process keeps the table it read for its next queries.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass

import numpy as np

from gbdb.joints import joints_array
from gbdb.matching.match import Query
from gbdb.segmentation.appearance import DIM, appearance_distances, box_appearance, box_placed
from gbdb.silhouette import mask_bbox
from gbdb.skeleton import Skeleton

KIND = "appearance"
#: Names the table's layout and the vector's settings: another layout is another file.
TABLE_KEY = "v1-hog-6x9"


@dataclass(frozen=True)
class AppearanceTable:
    """Box appearances of exemplars.

    Attributes
    ----------
    keys : (N,) int64, ``exemplar id << 32 | descriptor set row``, ascending (a lookup is a
        binary search)
    boxes : (N, 4) float64, each exemplar's person box (x, y, w, h)
    vectors : (N, DIM) uint8, each box's plain vector
    """

    keys: np.ndarray
    boxes: np.ndarray
    vectors: np.ndarray

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        np.savez(buf, keys=self.keys, boxes=self.boxes, vectors=self.vectors)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes | None) -> AppearanceTable | None:
        """The table stored in ``data``, or None for no data or a damaged or foreign file (the
        table is then made again)."""
        if data is None:
            return None
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                keys, boxes, vectors = z["keys"], z["boxes"], z["vectors"]
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            return None
        n = len(keys)
        if boxes.shape != (n, 4) or vectors.shape != (n, DIM) or vectors.dtype != np.uint8:
            return None
        if n > 1 and not (np.diff(keys) > 0).all():
            return None
        return cls(keys.astype(np.int64), boxes.astype(np.float64), vectors)

    def with_rows(self, keys: np.ndarray, boxes: np.ndarray, vectors: np.ndarray):
        """This table with more rows (keys it does not hold), kept in key order."""
        all_keys = np.concatenate([self.keys, keys])
        order = np.argsort(all_keys, kind="stable")
        return AppearanceTable(
            all_keys[order],
            np.concatenate([self.boxes, boxes])[order],
            np.concatenate([self.vectors, vectors])[order],
        )

    def positions(self, wanted: np.ndarray) -> np.ndarray:
        """Each wanted key's row in the table, -1 where absent."""
        if not len(self.keys):
            return np.full(len(wanted), -1, np.int64)
        pos = np.searchsorted(self.keys, wanted).clip(0, len(self.keys) - 1)
        return np.where(self.keys[pos] == wanted, pos, -1)


EMPTY = AppearanceTable(np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros((0, DIM), np.uint8))
#: (database root, url) -> the table last read or written by this process.
_TABLES: dict[tuple, AppearanceTable] = {}


def exemplar_boxes(library, infos) -> tuple[list[np.ndarray], list[tuple]]:
    """The exemplars' images and person boxes: the given silhouette's box, else the stored box
    (an estimated silhouette may have cut off a limb, the stored box has not).

    Returns
    -------
    images : list of (H, W, 3) uint8
    boxes : list of (x, y, w, h)
    """
    images, boxes = [], []
    for info in infos:
        box = None
        if not info.mask_estimated:
            box = mask_bbox(library.load_mask(info))
        images.append(library.load_image(info))
        boxes.append(tuple(float(v) for v in (box if box is not None else info.bbox)))
    return images, boxes


def row_keys(exemplar_ids: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(M,) int64 table keys of exemplars and their descriptor set rows."""
    return (np.asarray(exemplar_ids, np.int64) << 32) | np.asarray(rows, np.int64)


def appearance_table(
    library, exemplar_ids, rows, margin: float
) -> tuple[AppearanceTable, np.ndarray]:
    """The table holding every given exemplar, with the rows it lacked computed and stored.

    Parameters
    ----------
    library : Library
    exemplar_ids, rows : (M,) int, candidates and their current descriptor set rows (those with
        none, -1, are left out)
    margin : the box margin the vectors are computed with

    Returns
    -------
    table : AppearanceTable
    at : (M,) int64, each candidate's row in the table, -1 where it has none
    """
    ids = np.asarray(exemplar_ids, np.int64)
    rows = np.asarray(rows, np.int64)
    wanted = row_keys(ids, rows)
    memo = (str(library.db.root), library.db.url)
    table = _TABLES.get(memo)
    if table is None:
        table = AppearanceTable.from_bytes(library.derived.read(KIND, TABLE_KEY)) or EMPTY
    at = table.positions(wanted)
    missing = np.flatnonzero((at < 0) & (rows >= 0))
    if len(missing):
        # Another process may have added rows since this one read the table.
        stored = AppearanceTable.from_bytes(library.derived.read(KIND, TABLE_KEY))
        if stored is not None and len(stored.keys) > len(table.keys):
            table = stored
            at = table.positions(wanted)
            missing = np.flatnonzero((at < 0) & (rows >= 0))
    if len(missing):
        infos = library.list(ids=[int(e) for e in ids[missing]])
        images, boxes = exemplar_boxes(library, infos)
        by_id = {info.id: k for k, info in enumerate(infos)}
        new_keys, new_boxes, new_vectors = [], [], []
        for m in missing:
            k = by_id.get(int(ids[m]))
            if k is None:
                continue
            new_keys.append(wanted[m])
            new_boxes.append(boxes[k])
            new_vectors.append(box_appearance(images[k], boxes[k], margin, mirrored=False)[0])
        if new_keys:
            table = table.with_rows(
                np.array(new_keys, np.int64),
                np.array(new_boxes, np.float64).reshape(-1, 4),
                np.array(new_vectors, np.uint8).reshape(-1, DIM),
            )
            library.derived.write(KIND, TABLE_KEY, table.to_bytes())
            at = table.positions(wanted)
    _TABLES[memo] = table
    return table, at


@dataclass(frozen=True)
class AppearanceMembers:
    """The box query's nearest exemplars by appearance, nearest first.

    Attributes
    ----------
    members : (exemplar id, mirrored) of each
    joints : (K, J, 2) float, their joints placed in the query's person box
    distances : (K,) int, their L1 appearance distances
    """

    members: list[tuple[int, bool]]
    joints: np.ndarray
    distances: np.ndarray


def appearance_members(
    library,
    query: Query,
    exemplar_ids,
    rows,
    skeleton: Skeleton,
    k: int,
    margin: float,
) -> AppearanceMembers | None:
    """The ``k`` exemplar sides whose boxes look most like the query's, their joints placed
    in the query's person box (each axis scaled, :func:`box_placed`).

    Parameters
    ----------
    library : Library
    query : Query with a person box (``query.bbox``)
    exemplar_ids, rows : (M,) int, the candidates and their descriptor set rows
    skeleton : the candidates' template
    k : members wanted
    margin : ``SegmentationParams.box_margin``

    Returns
    -------
    AppearanceMembers, or None when the query has no box or no candidate has a row
    """
    if query.bbox is None or k < 1 or not len(exemplar_ids):
        return None
    ids = np.asarray(exemplar_ids, np.int64)
    table, at = appearance_table(library, ids, rows, margin)
    have = at >= 0
    if not have.any():
        return None
    vec = box_appearance(query.image, query.bbox, margin)
    dist = appearance_distances(table.vectors[at[have]], vec)  # (M', 2)
    flat = np.argsort(dist.ravel(), kind="stable")[: min(k, dist.size)]
    cand, side = np.divmod(flat, 2)
    chosen_ids = ids[have][cand]
    infos = {info.id: info for info in library.list(ids=sorted({int(e) for e in chosen_ids}))}
    perm = skeleton.mirror_permutation()
    members, joints, dists = [], [], []
    for c, s, eid in zip(cand, side, chosen_ids, strict=True):
        info = infos.get(int(eid))
        if info is None:
            continue
        xy, vis = joints_array(info.joints, skeleton)
        xy = np.where((vis > 0)[:, None], xy, np.nan)
        box = table.boxes[at[have][c]]
        joints.append(box_placed(xy, box, query.bbox, bool(s), perm))
        members.append((int(eid), bool(s)))
        dists.append(int(dist[c, s]))
    if not members:
        return None
    return AppearanceMembers(members, np.stack(joints), np.array(dists, np.int64))
