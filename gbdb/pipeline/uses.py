"""The settings each use of the pipeline starts from, stated in one place.

Every command that estimates a pose takes its defaults from :func:`settings_for`, so ``match``,
``eval``, batch matching, the demo and the label page's suggestions differ only where this table
says they do:

========== ============ ======================================================================
use        refinement   why
========== ============ ======================================================================
match      chains       the most accurate estimate of one photo
batch      chains       as ``match``, for many
eval       chains       the protocol measures what ``match`` does
demo       chains       the demo shows what ``match`` does
suggest    none         the label page asks while a person waits; a suggestion is a first
                        guess the labeller corrects
========== ============ ======================================================================
"""

from __future__ import annotations

from typing import Literal

from gbdb.params import DEFAULT, Params, override

Use = Literal["match", "batch", "eval", "demo", "suggest"]

_REFINEMENT: dict[str, str] = {
    "match": "chains",
    "batch": "chains",
    "eval": "chains",
    "demo": "chains",
    "suggest": "none",
}


def settings_for(use: Use, base: Params = DEFAULT) -> Params:
    """The settings a use starts from: ``base`` with that use's refinement.

    Raises
    ------
    KeyError
        An unknown use.
    """
    return override(base, match__refine__mode=_REFINEMENT[use])
