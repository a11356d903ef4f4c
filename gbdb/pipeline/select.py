"""Which exemplars a query is matched against."""

from __future__ import annotations

from collections.abc import Iterable

from gbdb.errors import InputError


def candidates(
    library,
    template: str | None = None,
    *,
    sequences: Iterable[str] | None = None,
    exclude: Iterable[int] = (),
    exclude_sequences: Iterable[str] = (),
) -> tuple[str, list[int]]:
    """The template to match against and the ids of its labelled exemplars.

    Parameters
    ----------
    library : gbdb.store.library.Library
    template : str, optional
        Needed only when the database holds labelled exemplars of several templates.
    sequences : only exemplars of these sequences, when given
    exclude : exemplar ids left out (a query that is itself an exemplar, for instance)
    exclude_sequences : sequences left out

    Returns
    -------
    template : str
    ids : list of int, ascending

    Raises
    ------
    InputError
        No labelled exemplar (of that template, left after the selection), or several
        templates and none chosen.
    """
    infos = [i for i in library.list() if i.labelled]
    by_template: dict[str, list] = {}
    for info in infos:
        by_template.setdefault(info.template, []).append(info)
    if not by_template:
        raise InputError("the database has no labelled exemplars to match against")
    if template is None:
        if len(by_template) > 1:
            names = ", ".join(f"{t} ({len(v)})" for t, v in sorted(by_template.items()))
            raise InputError(
                f"labelled exemplars of several templates: {names}; choose one with --template"
            )
        template = next(iter(by_template))
    if template not in by_template:
        raise InputError(
            f"no labelled exemplar of template {template!r} "
            f"(there are: {', '.join(sorted(by_template))})"
        )
    chosen = by_template[template]
    wanted = None if sequences is None else set(sequences)
    dropped_ids, dropped_seqs = set(exclude), set(exclude_sequences)
    chosen = [
        i
        for i in chosen
        if (wanted is None or i.sequence in wanted)
        and i.id not in dropped_ids
        and i.sequence not in dropped_seqs
    ]
    if not chosen:
        raise InputError(f"no labelled exemplar of template {template!r} is left to match against")
    return template, sorted(i.id for i in chosen)
