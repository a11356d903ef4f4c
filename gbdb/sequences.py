"""Sequences as a user names them: single names, and ranges ``FIRST..LAST``.

A data set whose images are each their own sequence (Leeds Sports Pose: ``lsp-0001`` to
``lsp-1000``) is split into a tuning and a report half by ranges of names rather than by
listing five hundred of them. A range holds every sequence whose name sorts between its two
ends, both included; the ends must themselves be sequences of the database, so a misspelt end
is refused rather than taken for an empty or a different range.
"""

from __future__ import annotations

from gbdb.errors import NotFoundError

RANGE = ".."


def expand_sequences(selection: list[str], held: list[str] | set[str]) -> list[str]:
    """The sequence names a selection stands for, each once, in the order selected.

    Parameters
    ----------
    selection : names and ``FIRST..LAST`` ranges
    held : the sequence names the database has

    Returns
    -------
    list of str
        Names of single items as given (whether held or not: the caller says what a missing
        name means), and the held names each range covers, sorted.

    Raises
    ------
    NotFoundError
        A range's end is not a held sequence, or its first end sorts after its last.
    """
    ordered = sorted(set(held))
    out: list[str] = []
    for item in selection:
        if RANGE not in item:
            out.append(item)
            continue
        first, _, last = item.partition(RANGE)
        for end in (first, last):
            if end not in ordered:
                raise NotFoundError(f"range {item!r}: no sequence {end!r}")
        if first > last:
            raise NotFoundError(f"range {item!r}: {first!r} sorts after {last!r}")
        out += [name for name in ordered if first <= name <= last]
    return list(dict.fromkeys(out))
