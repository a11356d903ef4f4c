"""Settings: grouped, typed and checked when built; the descriptor hash stays put."""

from __future__ import annotations

import dataclasses

import pytest

from gbdb.errors import InputError
from gbdb.params import (
    DEFAULT,
    ConsensusParams,
    IQPParams,
    MatchParams,
    RankingParams,
    RefineParams,
    SegmentationParams,
    TransferParams,
    descriptor_hash,
    override,
)
from gbdb.pipeline import settings_for

#: The name of the default descriptor settings. Every stored descriptor file carries it: if it
#: changes, every database needs ``gbdb reindex``, so a change must be deliberate (bump
#: DESCRIPTOR_CODE_VERSION and say so).
DEFAULT_DESCRIPTOR_HASH = "2d690f642f43a985"


def test_the_default_descriptor_hash_is_pinned():
    assert descriptor_hash(DEFAULT.descriptor, DEFAULT.sampling) == DEFAULT_DESCRIPTOR_HASH


def test_matcher_settings_do_not_change_the_descriptor_hash():
    changed = override(DEFAULT, match__iqp__alpha=0.3, match__refine__mode="none")
    assert descriptor_hash(changed.descriptor, changed.sampling) == DEFAULT_DESCRIPTOR_HASH


@pytest.mark.parametrize(
    "build, field",
    [
        (lambda: TransferParams(method="lcoal"), "method"),
        (lambda: RefineParams(mode="chain"), "mode"),
        (lambda: RefineParams(context="ancestor"), "context"),
        (lambda: RefineParams(rank_cost="globl"), "rank_cost"),
        (lambda: RefineParams(method="ipf"), "method"),
        (lambda: IQPParams(method="IPFP"), "method"),
    ],
)
def test_a_typo_in_a_choice_raises_when_built(build, field):
    with pytest.raises(InputError, match=rf"\.{field} must be one of"):
        build()


@pytest.mark.parametrize(
    "build, field",
    [
        (lambda: IQPParams(alpha=-0.1), "alpha"),
        (lambda: RefineParams(keep_trials=0), "keep_trials"),
        (lambda: RefineParams(rotation_step_deg=0.0), "rotation_step_deg"),
        (lambda: RankingParams(prefilter_top_k=0), "prefilter_top_k"),
        (lambda: ConsensusParams(decay=0.0), "decay"),
        (lambda: ConsensusParams(k=0), "k"),
        (lambda: TransferParams(upper_body_centred=1.5), "upper_body_centred"),
        (lambda: IQPParams(neighbour_radius=float("nan")), "neighbour_radius"),
        (lambda: SegmentationParams(legs_from=1.5), "legs_from"),
        (lambda: SegmentationParams(prior_nearest=0), "prior_nearest"),
        (lambda: SegmentationParams(sure_background=-0.1), "sure_background"),
    ],
)
def test_a_number_out_of_range_raises_when_built(build, field):
    with pytest.raises(InputError, match=rf"\.{field} must lie in"):
        build()


def test_none_means_all_where_a_count_allows_it():
    assert SegmentationParams(legs_from=None, grabcut_context=None).legs_from is None
    assert RefineParams(keep_trials=None).keep_trials is None
    assert RankingParams(prefilter_top_k=None).prefilter_top_k is None
    assert RefineParams(method=None).method is None


def test_override_reaches_nested_groups_and_validates_again():
    p = override(DEFAULT, match__transfer__method="parts", match__consensus__k=1)
    assert p.match.transfer.method == "parts" and p.match.consensus.k == 1
    assert DEFAULT.match.transfer.method == "local", "the defaults are not touched"
    with pytest.raises(InputError, match="has no setting 'consensus_k'"):
        override(DEFAULT, match__consensus_k=3)
    with pytest.raises(InputError, match="must be one of"):
        override(DEFAULT, match__refine__mode="chainz")


def test_settings_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        DEFAULT.match.refine.mode = "none"  # type: ignore[misc]


def test_each_use_states_its_refinement():
    assert settings_for("match").match.refine.mode == "chains"
    assert settings_for("eval").match.refine.mode == "chains"
    assert settings_for("batch").match.refine.mode == "chains"
    assert settings_for("suggest").match.refine.mode == "none"
    # the suggestions match fewer sides in full; a use changes nothing else
    assert settings_for("suggest").match.ranking.prefilter_top_k == 12
    assert settings_for("match").match.ranking == MatchParams().ranking
    assert override(settings_for("suggest"), match__ranking__prefilter_top_k=20).match.ranking == (
        MatchParams().ranking
    )
    assert settings_for("suggest").match.iqp == MatchParams().iqp
    with pytest.raises(KeyError):
        settings_for("nonsense")  # type: ignore[arg-type]
