"""The descriptor files: round trip, atomic replacement, version and parameter checks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gbdb.errors import DatabaseError, InputError, NotFoundError, ParameterMismatchError
from gbdb.featureset import Features
from gbdb.store import descriptors as store


def _features(n: int = 5, d: int = 192, seed: int = 0) -> Features:
    rng = np.random.default_rng(seed)
    return Features(
        rng.random((n, 2), dtype=np.float32) * 100,
        rng.random((n, d), dtype=np.float32),
        np.arange(min(n, 3), dtype=np.int64),
        12.5,
        "0123456789abcdef",
    )


def _same(a: Features, b: Features) -> None:
    np.testing.assert_array_equal(a.xy, b.xy)
    np.testing.assert_array_equal(a.descriptors, b.descriptors)
    np.testing.assert_array_equal(a.initial, b.initial)
    assert a.scale == b.scale and a.param_hash == b.param_hash
    assert b.xy.dtype == np.float32 and b.descriptors.dtype == np.float32


def test_round_trip(tmp_path):
    f = _features()
    path = store.write_features(tmp_path / "sub" / "a.h5", f)
    _same(f, store.read_features(path, expected_hash=f.param_hash))
    assert sorted(p.name for p in path.parent.iterdir()) == ["a.h5"]  # no temporary left


@settings(max_examples=20, deadline=None)
@given(n=st.integers(0, 40), seed=st.integers(0, 2**16))
def test_round_trip_any_size(tmp_path_factory, n, seed):
    f = _features(n, seed=seed)
    path = store.write_features(tmp_path_factory.mktemp("h") / "f.h5", f)
    _same(f, store.read_features(path))


def test_rewrite_replaces_the_file(tmp_path):
    path = tmp_path / "a.h5"
    store.write_features(path, _features(seed=0))
    new = _features(seed=1)
    store.write_features(path, new)
    _same(new, store.read_features(path))


def test_failed_write_leaves_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "a.h5"
    old = _features(seed=0)
    store.write_features(path, old)

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(store.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        store.write_features(path, _features(seed=1))
    _same(old, store.read_features(path))
    assert [p.name for p in tmp_path.iterdir()] == ["a.h5"]


def test_other_parameters_are_refused_with_reindex_advice(tmp_path):
    path = store.write_features(tmp_path / "a.h5", _features())
    with pytest.raises(ParameterMismatchError, match="gbdb reindex"):
        store.read_features(path, expected_hash="ffffffffffffffff")


def test_other_format_version_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(store, "FORMAT_VERSION", 99)
    path = store.write_features(tmp_path / "a.h5", _features())
    monkeypatch.setattr(store, "FORMAT_VERSION", 2)
    with pytest.raises(ParameterMismatchError, match="format 99.*gbdb reindex"):
        store.read_features(path)


def test_missing_and_damaged_files(tmp_path):
    with pytest.raises(NotFoundError):
        store.read_features(tmp_path / "none.h5")
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5 at all")
    with pytest.raises(DatabaseError):
        store.read_features(bad)
    good = store.write_features(tmp_path / "good.h5", _features())
    cut = tmp_path / "cut.h5"
    cut.write_bytes(good.read_bytes()[:1000])
    with pytest.raises(DatabaseError):
        store.read_features(cut)


def test_inconsistent_features_are_refused(tmp_path):
    f = _features()
    bad = Features(f.xy, f.descriptors[:3], f.initial, f.scale, f.param_hash)
    with pytest.raises(InputError, match="descriptors"):
        store.write_features(tmp_path / "a.h5", bad)
    bad = Features(f.xy, f.descriptors, np.array([7]), f.scale, f.param_hash)
    with pytest.raises(InputError, match="initial"):
        store.write_features(tmp_path / "a.h5", bad)
    assert not any(tmp_path.iterdir())


def test_stored_rotations_round_trip(tmp_path):
    f = _features()
    thetas = np.radians([0.0, 15.0])
    rot = np.random.default_rng(2).random((2, 5, 192), dtype=np.float32)
    path = store.write_features(tmp_path / "r.h5", f, rotated=rot, thetas=thetas)
    got_t, got_r = store.read_rotated(path)
    np.testing.assert_array_equal(got_t, thetas)
    np.testing.assert_array_equal(got_r, rot)
    assert store.read_rotated(store.write_features(tmp_path / "p.h5", f)) is None
