"""The settings each use of the pipeline starts from, stated in one place.

Every command that estimates a pose takes its defaults from :func:`settings_for`, so ``match``,
``eval``, batch matching, the demo and the label page's suggestions differ only where this table
says they do:

========== ============ ============ =========================================================
use        refinement   full matches why
========== ============ ============ =========================================================
match      chains       20           the most accurate estimate of one photo
batch      chains       20           as ``match``, for many
eval       chains       20           the protocol measures what ``match`` does
demo       chains       20           the demo shows what ``match`` does
suggest    none         12           the label page asks while a person waits; a suggestion is
                                     a first guess the labeller corrects (12 instead of 20 best
                                     sides: the same error on tud-dev, 0.6 of the time)
========== ============ ============ =========================================================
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


#: Sides matched in full (``RankingParams.prefilter_top_k``) where a use departs from ``base``.
_FULL_MATCHES: dict[str, int] = {"suggest": 12}


def settings_for(use: Use, base: Params = DEFAULT) -> Params:
    """The settings a use starts from: ``base`` with that use's refinement and, for the
    suggestions, its number of full matches.

    Raises
    ------
    KeyError
        An unknown use.
    """
    changes = {"match__refine__mode": _REFINEMENT[use]}
    if use in _FULL_MATCHES:
        changes["match__ranking__prefilter_top_k"] = _FULL_MATCHES[use]
    return override(base, **changes)
