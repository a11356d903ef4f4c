"""One query of a batch match, turned into a plain record: the same code whether the query runs
in the command's own process or on a Dask worker, so both give the same results.

A record is JSON (it is appended to the partial results file as it finishes)::

    {"index": 3, "name": "a.png", "entries": [COCO results...], "doc": {...} | null,
     "skipped": "no person found" | null}
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gbdb import imageio
from gbdb.errors import InputError, NoPersonError, NotFoundError
from gbdb.params import Params


@dataclass(frozen=True)
class MatchJob:
    """What every query of one batch match shares; small, so it travels with each task.

    Attributes
    ----------
    db_root : the database folder (the same path on every machine of a cluster)
    db_url : the catalog's URL, as the command resolved it
    params : the batch's settings
    ids : the candidate exemplars, in id order
    template : their skeleton template's name
    seed : the seed of every query (the sampling and the per-(exemplar, side) RANSAC seeds)
    mask_threshold : grey level that reads non-binary mask files, or None
    max_people : proposals posed at most per photo alone
    background : a background plate's path, or None
    with_docs : also keep each query's match document (``--json``)
    rows : each candidate's descriptor set row (-1 for none), the retrieval index's keys, as
        read with the candidates (None: the matcher reads them)
    run : names this run of the command, so a worker's cache checks the catalog once per run
    """

    db_root: str
    db_url: str
    params: Params
    ids: tuple[int, ...]
    template: str
    seed: int = 0
    mask_threshold: int | None = None
    max_people: int = 10
    background: str | None = None
    with_docs: bool = False
    rows: tuple[int, ...] | None = None
    run: str = ""

    def index_rows(self) -> np.ndarray | None:
        """:attr:`rows` as the matcher takes them, (M,) int64."""
        return None if self.rows is None else np.asarray(self.rows, np.int64)

    def key(self, queries) -> str:
        """The batch's name for its partial file: everything that decides its results."""
        from gbdb.batch.partial import batch_key

        fields = dataclasses.asdict(self)
        fields.pop("run")
        fields["params"] = repr(self.params)
        names = [(q.name, repr(q.image_id), repr(q.bbox)) for q in queries]
        return batch_key(sorted(fields.items()), names)


@dataclass(frozen=True)
class EvalTask:
    """What every chunk of an evaluation on a cluster shares.

    Attributes
    ----------
    db_root, db_url, params, run : as in :class:`MatchJob`
    plan : gbdb.evaluate.EvalPlan, the queries and their candidates
    """

    db_root: str
    db_url: str
    params: Params
    plan: object
    run: str = ""


def absolute_query(query):
    """A batch query whose files are named by absolute paths, so a worker started in another
    folder reads the same files."""
    files = {}
    for field in ("image_file", "mask_file"):
        value = getattr(query, field)
        if value is not None:
            files[field] = Path(value).absolute()
    return dataclasses.replace(query, **files)


def match_query(matcher, skeleton, job: MatchJob, index: int, query, plate) -> dict:
    """Match one batch query (:class:`gbdb.formats.coco.BatchQuery`) and return its record.

    A query with a silhouette, a box or a plate that applies to it is posed once; a photo with
    none of them is searched for people and each one found is posed. A query that cannot be
    used (unreadable image, empty silhouette) or that finds nobody is a record with
    ``skipped`` set, so one bad image loses no other query's results.

    Parameters
    ----------
    matcher : gbdb.pipeline.Matcher
    skeleton : the candidates' Skeleton
    job : MatchJob
    index : the query's place in the batch (the results are written in this order)
    query : BatchQuery
    plate : (H, W, 3) uint8 background plate, or None

    Returns
    -------
    dict, the record (module docstring)
    """
    from gbdb.formats.match_document import (
        coco_people_results,
        coco_result,
        match_document,
        no_person_document,
        people_document,
    )
    from gbdb.pipeline import estimate_pose
    from gbdb.pipeline.people import estimate_people

    record = {"index": index, "name": query.name, "entries": [], "doc": None, "skipped": None}
    ids = list(job.ids)
    try:
        image = imageio.load_image(query.image_file)
        alone = query.bbox is None and query.mask_file is None and query.segmentation is None
        if alone and (plate is None or not query.uses_plate):
            # Nothing says where the person is: the detector finds everyone.
            try:
                people = estimate_people(
                    matcher,
                    image,
                    ids,
                    skeleton,
                    name=query.name,
                    seed=job.seed,
                    max_people=job.max_people,
                    index_rows=job.index_rows(),
                )
            except NoPersonError as exc:
                record["skipped"] = "no person found"
                if job.with_docs:
                    size = (image.shape[1], image.shape[0])
                    record["doc"] = no_person_document(
                        query.name, size, skeleton.name, exc.proposed
                    )
                return record
            record["entries"] = coco_people_results(people, query.image_id)
            if job.with_docs:
                record["doc"] = people_document(people, top_n=0)
            return record
        run = estimate_pose(
            matcher,
            image,
            ids,
            skeleton,
            name=query.name,
            mask=_mask(job, query, image.shape),
            background=plate if query.uses_plate else None,
            bbox=query.bbox,
            seed=job.seed,
            index_rows=job.index_rows(),
        )
    except (InputError, NotFoundError) as exc:
        record["skipped"] = str(exc)
        return record
    entry = coco_result(run, query.image_id)
    if entry is None:
        record["skipped"] = "no exemplar matched"
    else:
        record["entries"] = [entry]
    if job.with_docs:
        record["doc"] = match_document(run, top_n=0)
    return record


def _mask(job: MatchJob, query, shape: tuple[int, ...]) -> np.ndarray | None:
    """A batch query's silhouette, its mask file read with the job's threshold if given."""
    if job.mask_threshold is not None and query.mask_file is not None:
        return imageio.load_mask(query.mask_file, shape[:2], job.mask_threshold)
    return query.mask(shape)
