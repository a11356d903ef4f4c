"""The one loader of exemplars for matching: from the library's catalog and files into the plain
:class:`~gbdb.matching.match.Exemplar` the matcher works on, with a cache.

Everything the matcher needs of an exemplar is read here, once: its catalog entry (in bulk,
:meth:`ExemplarSource.preload`), its features, parts and silhouette's shape (box, shape code,
row middles) from its one descriptor file, and (on the refinement's first request) the channel
stack of its image for rotated descriptors. No mask is decoded for a descriptor file that holds
the shape (every file written since format 2). The matcher itself never opens a file.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import numpy as np

from gbdb.errors import ParameterMismatchError
from gbdb.features import ChannelStack, prepare_rotations
from gbdb.joints import joints_array
from gbdb.matching.match import Exemplar
from gbdb.matching.retrieve import mirror_exemplar
from gbdb.params import Params, descriptor_hash
from gbdb.pipeline.library import silhouette_shape

#: Exemplars kept (as stored and mirrored count apart); past it the cache starts afresh.
EXEMPLAR_CACHE_SIZE = 4096
#: Descriptor arrays kept for the prefilter, least recently used dropped first (each about
#: 200 kB: the prefilter of a one-shot match reads about 200, a warm label page all of them).
DESCRIPTOR_CACHE_SIZE = 2048
#: Channel stacks kept, least recently used dropped first: matching one query against many
#: exemplars, and many queries against the same exemplars in an evaluation, asks for the same
#: stacks again, and each is a few megabytes.
STACK_CACHE_SIZE = 32


def stamp(info) -> tuple:
    """What changes when an exemplar's catalog entry does: its version (every save of labels),
    update time and current descriptor set. ``info``: ExemplarInfo or ExemplarSummary."""
    return (info.version, info.updated_at, info.descriptor_row)


class ExemplarSource:
    """Loads exemplars from a library for matching, with a cache (a worker keeps its own).

    A cache kept between requests (the label page's suggestions, a pool's workers) forgets an
    exemplar once its catalog entry changes (:meth:`sync`): loading the exemplars costs about
    as much as matching them, and a match must never use joints older than the last save.

    Parameters
    ----------
    library : gbdb.store.library.Library
    """

    def __init__(self, library) -> None:
        self.library = library
        self._cache: dict[tuple[int, bool], Exemplar] = {}
        self._infos: dict[int, object] = {}
        self._stamps: dict[int, tuple] = {}
        self._skeletons: dict = {}
        self._stacks: OrderedDict[tuple, ChannelStack] = OrderedDict()
        self._files: dict[int, Path] = {}
        self._descriptors: OrderedDict[Path, np.ndarray] = OrderedDict()

    def sync(self, infos) -> None:
        """Drop cached exemplars whose catalog entry changed since they were loaded.

        Parameters
        ----------
        infos : iterable of ExemplarInfo or ExemplarSummary, fresh from the catalog
        """
        for fresh in infos:
            held = self._infos.get(fresh.id)
            old = self._stamps.get(fresh.id, None if held is None else stamp(held))
            if old is not None and old != stamp(fresh):
                self.forget(fresh.id)

    def infos(self, exemplar_ids) -> list:
        """The catalog entries the cache holds of these exemplars, to hand a worker
        (:meth:`adopt`)."""
        return [self._infos[e] for e in exemplar_ids if e in self._infos]

    def files(self, exemplar_ids) -> dict[int, Path]:
        """The descriptor files known of these exemplars (:meth:`know_files`), to hand a
        worker."""
        return {e: self._files[e] for e in exemplar_ids if e in self._files}

    def adopt(self, infos) -> None:
        """Take catalog entries read by another process: exemplars cached from an older entry
        are forgotten (:meth:`sync`), and loading the others needs no catalog query."""
        infos = list(infos)
        self.sync(infos)
        for info in infos:
            self._infos.setdefault(info.id, info)

    def get(self, exemplar_id: int, mirrored: bool = False) -> Exemplar:
        """The exemplar as stored, or mirrored left-right.

        Raises
        ------
        NotFoundError
            No exemplar with that id.
        ParameterMismatchError
            Its descriptors were made with other parameters (``gbdb reindex``).
        """
        key = (exemplar_id, mirrored)
        if key in self._cache:
            return self._cache[key]
        if mirrored:
            plain = self.get(exemplar_id, False)
            ex = mirror_exemplar(
                plain, plain.image_size[1], rotations=self._rotations(exemplar_id, True)
            )
        else:
            ex = self._load(exemplar_id)
        if len(self._cache) > EXEMPLAR_CACHE_SIZE:
            self._cache.clear()
            self._infos.clear()
            self._stamps.clear()
        self._cache[key] = ex
        return ex

    def know_files(self, files: dict[int, Path]) -> None:
        """Take the exemplars' current descriptor files (:meth:`Library.descriptor_files_of`,
        read by this process or handed over by another), so :meth:`descriptors` reads them
        without a catalog query."""
        self._files.update(files)

    def descriptors(self, exemplar_id: int) -> np.ndarray:
        """(N, D) float32: the exemplar's descriptors as stored, all the prefilter needs.

        Read alone from the current descriptor file, unless the whole exemplar is cached; the
        arrays are kept by file path, which names a file's content (files are never rewritten).

        Raises
        ------
        ParameterMismatchError
            The exemplar has no descriptors for the library's parameters.
        """
        held = self._cache.get((exemplar_id, False))
        if held is not None:
            return held.features.descriptors
        path = self._files.get(exemplar_id)
        if path is None:
            path = self.library.descriptor_files_of([exemplar_id]).get(exemplar_id)
            if path is None:
                raise ParameterMismatchError(
                    f"exemplar {exemplar_id} has no descriptors for the current parameters; "
                    "run `gbdb reindex`"
                )
            self._files[exemplar_id] = path
        desc = self._descriptors.get(path)
        if desc is None:
            desc = self._descriptors[path] = self.library.load_descriptors(path)
            while len(self._descriptors) > DESCRIPTOR_CACHE_SIZE:
                self._descriptors.popitem(last=False)
        else:
            self._descriptors.move_to_end(path)
        return desc

    def preload(self, exemplar_ids) -> None:
        """Read the catalog entries of the exemplars not cached yet in one query, so that
        loading each of them needs none."""
        todo = [i for i in dict.fromkeys(exemplar_ids) if i not in self._infos]
        if todo:
            for info in self.library.list(ids=todo):
                self._infos[info.id] = info

    def forget(self, exemplar_id: int) -> None:
        """Drop an exemplar (both sides) from the cache, so the next ``get`` reads it afresh."""
        for mirrored in (False, True):
            self._cache.pop((exemplar_id, mirrored), None)
        self._infos.pop(exemplar_id, None)
        self._stamps.pop(exemplar_id, None)
        self._files.pop(exemplar_id, None)
        for key in [k for k in self._stacks if k[0] == exemplar_id]:
            del self._stacks[key]

    def _load(self, exemplar_id: int) -> Exemplar:
        info = self._infos.get(exemplar_id)
        if info is None:
            info = self._infos[exemplar_id] = self.library.get(exemplar_id)
        self._stamps[exemplar_id] = stamp(info)
        skel = self._skeletons.get(info.template) or self.library.skeleton(info.template)
        self._skeletons[info.template] = skel
        feats, parts, shape = self.library.load_ready(info)
        if shape is None:  # a descriptor file from before shapes were stored
            shape = silhouette_shape(self.library.load_mask(info))
        jxy, _ = joints_array(info.joints, skel)
        return Exemplar(
            id=info.id,
            skeleton=skel,
            joints=jxy,
            features=feats,
            point_parts=parts,
            height=info.bbox[3],
            sequence=info.sequence,
            image_size=(info.height, info.width),
            box=None if shape is None else shape.box,
            shape_code=None if shape is None else shape.code,
            centres=None if shape is None else shape.centres,
            rotations=self._rotations(exemplar_id, False),
        )

    def _rotations(self, exemplar_id: int, mirrored: bool):
        def build(params: Params) -> ChannelStack:
            key = (
                exemplar_id,
                mirrored,
                descriptor_hash(params.descriptor, params.sampling),
                float(params.match.refine.rotation_step_deg),
            )
            stack = self._stacks.get(key)
            if stack is not None:
                self._stacks.move_to_end(key)
                return stack
            # The entry the exemplar was loaded from, so its image is the one its points are on.
            info = self._infos.get(exemplar_id) or self.library.get(exemplar_id)
            image = self.library.load_image(info)
            mask = self.library.load_mask(info)
            if mirrored:
                image = np.ascontiguousarray(image[:, ::-1])
                mask = np.ascontiguousarray(mask[:, ::-1])
            stack = prepare_rotations(image, mask, params=params)
            self._stacks[key] = stack
            while len(self._stacks) > STACK_CACHE_SIZE:
                self._stacks.popitem(last=False)
            return stack

        return build
