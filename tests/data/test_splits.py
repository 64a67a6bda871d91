"""Site-stratified, window-balanced assignment of file groups to splits."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.data.sources.splits import Split, assign_stratified
from teachers.errors import ConfigError, InvalidValueError

T, V, E = Split.TRAIN, Split.VAL, Split.TEST


@pytest.mark.parametrize(("sites", "weights", "val", "test", "expected"), [
    (["a"], [10], 0.2, 0.2, [T]),
    (["a", "a"], [10, 10], 0.5, 0.0, None),  # one each, order by seed
    (["a"] * 5, [10] * 5, 0.2, 0.2, None),   # 3 / 1 / 1
    (["a", "a", "a"], [80, 10, 10], 0.1, 0.1, None),  # the big group goes to train
    (["a", "b"], [5, 5], 0.0, 0.0, [T, T]),
], ids=["one", "two-halves", "five-equal", "dominated", "no-val-no-test"])
def test_assign_stratified_table(sites: list[str], weights: list[float], val: float,
                                 test: float, expected: list[Split] | None) -> None:
    out = assign_stratified(sites, weights, val, test, seed=0)
    if expected is not None:
        assert out == expected
    counts = {s: out.count(s) for s in (T, V, E)}
    if len(sites) == 5:
        assert counts == {T: 3, V: 1, E: 1}
    if weights == [80, 10, 10]:
        assert out[0] is T and sorted(out[1:], key=lambda s: s.value) == [E, V]
    if weights == [10, 10]:
        assert sorted(s.value for s in out) == ["train", "val"]


def test_each_site_reaches_every_split() -> None:
    sites = ["lanker"] * 10 + ["us101"] * 10 + ["peach"] * 5
    rng = np.random.default_rng(0)
    weights = rng.integers(20, 40, len(sites)).tolist()
    out = assign_stratified(sites, weights, 0.2, 0.2, seed=4)
    for site in ("lanker", "us101", "peach"):
        got = {s for s, site_of in zip(out, sites, strict=True) if site_of == site}
        assert got == {T, V, E}, site


@settings(max_examples=50, deadline=None)
@given(weights=st.lists(st.integers(1, 100), min_size=1, max_size=30),
       val=st.floats(0, 0.5), test=st.floats(0, 0.5), seed=st.integers(0, 100))
def test_assign_stratified_properties(weights: list[int], val: float, test: float,
                                      seed: int) -> None:
    sites = [f"s{i % 3}" for i in range(len(weights))]
    out = assign_stratified(sites, weights, val, test, seed)
    assert out == assign_stratified(sites, weights, val, test, seed)  # deterministic
    assert len(out) == len(weights)
    if val == 0:
        assert V not in out
    if test == 0:
        assert E not in out
    # each split's share of a site's weight is within one group of its target
    for site in set(sites):
        rows = [i for i, s in enumerate(sites) if s == site]
        total = sum(weights[i] for i in rows)
        biggest = max(weights[i] for i in rows)
        for split, share in ((V, val), (E, test)):
            got = sum(weights[i] for i in rows if out[i] is split)
            assert got <= share * total + biggest


@pytest.mark.parametrize(("weights", "val", "test", "error"), [
    ([1.0, -1.0], 0.2, 0.2, InvalidValueError),
    ([1.0, float("nan")], 0.2, 0.2, InvalidValueError),
    ([1.0], 0.2, 0.2, InvalidValueError),
    ([1.0, 1.0], 0.7, 0.5, ConfigError),
])
def test_assign_stratified_refuses(weights: list[float], val: float, test: float,
                                   error: type[Exception]) -> None:
    with pytest.raises(error):
        assign_stratified(["a", "a"], weights, val, test, 0)
