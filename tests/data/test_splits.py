"""Site-stratified, window-balanced assignment of file groups to splits."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.data.sources.splits import (
    Split,
    assign_balanced,
    assign_stratified,
    draw_seed,
    split_imbalance,
)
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


# --- balanced draws (re-randomisation on observed covariates) ------------------------------

def _speeds(values: list[float], count: int) -> np.ndarray:
    return np.repeat(np.asarray(values, np.float64), count)


@pytest.mark.parametrize(("splits", "expected_slow"), [
    # two fast groups and two stopped ones: val/test each one of a kind -> slow shares 0 and 1
    ([T, T, V, E], {T: 0.0, V: 0.5, E: 0.5}),
    ([T, T, E, V], {T: 0.0, V: 0.5, E: 0.5}),
])
def test_split_imbalance_hand_worked(splits: list[Split],
                                     expected_slow: dict[Split, float]) -> None:
    # groups: fast, stopped, fast, stopped (10 windows each); whole slow share 0.5
    speeds = [_speeds([10.0], 10), _speeds([0.0], 10), _speeds([10.0], 10), _speeds([0.0], 10)]
    sites = ["a"] * 4
    balance = split_imbalance(splits, sites, speeds, 0.25, 0.25)
    assert balance.slow == pytest.approx(expected_slow)
    assert balance.size == pytest.approx({T: 0.0, V: 0.0, E: 0.0})
    assert balance.site == pytest.approx({T: 0.0, V: 0.0, E: 0.0})
    # mean speeds 5 / 10 / 0 (or 0 / 10) against 5: |diff| / 5 = 0, 1, 1
    assert balance.speed == pytest.approx({T: 0.0, V: 1.0, E: 1.0})
    assert balance.score == pytest.approx(1.5)


def test_split_imbalance_of_an_empty_split_is_infinite() -> None:
    balance = split_imbalance([T, T], ["a", "a"], [_speeds([1.0], 3)] * 2, 0.2, 0.0)
    assert balance.score == float("inf")


def test_split_imbalance_site_term() -> None:
    # val holds only site b, which is a quarter of the whole: TV distance 0.75
    speeds = [_speeds([5.0], 10)] * 4
    balance = split_imbalance([T, T, T, V], ["a", "a", "a", "b"], speeds, 0.25, 0.0)
    assert balance.site[V] == pytest.approx(0.75)
    assert balance.site[T] == pytest.approx(0.25)


def test_assign_balanced_prefers_alike_splits() -> None:
    # one site, 8 groups: 4 of free flow and 4 of cars waiting at a light
    speeds = [_speeds([12.0], 25) if g % 2 else _speeds([0.1], 25) for g in range(8)]
    sites = ["a"] * 8
    out, draw, balance = assign_balanced(sites, speeds, 0.25, 0.25, seed=3, draws=64)
    # val and test each get one of each kind: the same slow share as the whole
    for split in (V, E):
        rows = [g for g in range(8) if out[g] is split]
        assert sorted(g % 2 for g in rows) == [0, 1]
    assert balance.score == pytest.approx(0.0)
    first = assign_stratified(sites, [25.0] * 8, 0.25, 0.25, draw_seed(3, draw))
    assert out == first
    # one draw is the stratified assignment at the seed
    only, d, _ = assign_balanced(sites, speeds, 0.25, 0.25, seed=3, draws=1)
    assert d == 0 and only == assign_stratified(sites, [25.0] * 8, 0.25, 0.25, 3)


@settings(max_examples=30, deadline=None)
@given(sizes=st.lists(st.integers(1, 40), min_size=2, max_size=20), seed=st.integers(0, 50),
       draws=st.integers(1, 16))
def test_assign_balanced_properties(sizes: list[int], seed: int, draws: int) -> None:
    rng = np.random.default_rng(seed)
    speeds = [rng.uniform(0, 15, n) for n in sizes]
    sites = [f"s{i % 2}" for i in range(len(sizes))]
    out, draw, balance = assign_balanced(sites, speeds, 0.2, 0.2, seed, draws)
    assert (out, draw) == assign_balanced(sites, speeds, 0.2, 0.2, seed, draws)[:2]
    assert 0 <= draw < draws
    # never worse than the first draw, and its score is that of the assignment it returns
    first = assign_stratified(sites, [float(n) for n in sizes], 0.2, 0.2, seed)
    assert balance.score <= split_imbalance(first, sites, speeds, 0.2, 0.2).score
    assert balance.score == split_imbalance(out, sites, speeds, 0.2, 0.2).score


@pytest.mark.parametrize(("speeds", "draws", "error"), [
    ([np.array([1.0])], 0, ConfigError),
    ([np.array([np.nan])], 4, InvalidValueError),
    ([np.array([1.0]), np.array([1.0])], 4, InvalidValueError),  # two speed arrays, one site
])
def test_assign_balanced_refuses(speeds: list[np.ndarray], draws: int,
                                 error: type[Exception]) -> None:
    with pytest.raises(error):
        assign_balanced(["a"], speeds, 0.2, 0.2, 0, draws)
