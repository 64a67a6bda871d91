"""Least-cost assignment by enumerating permutations: hand-worked cases, SciPy, vmap."""

import itertools

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import linear_sum_assignment

from teachers.errors import LossInputError
from teachers.losses.assignment import MAX_ENUMERATED_MODES, assignment_by_enumeration

# (cost, expected columns), worked by hand.
CASES = [
    ([[0.0]], [0]),
    ([[1.0, 0.0], [0.0, 1.0]], [1, 0]),
    # Greedy takes row 0 -> col 0 (cost 1) and pays 10 for row 1; the optimum swaps: 2 + 2.
    ([[1.0, 2.0], [2.0, 10.0]], [1, 0]),
    # |A_m - B_n| with A = [0, 1, 10], B = [0.9, 1.2, 5]: the diagonal, total 0.9 + 0.2 + 5.
    ([[0.9, 1.2, 5.0], [0.1, 0.2, 4.0], [9.1, 8.8, 5.0]], [0, 1, 2]),
    # Every assignment costs the same (rank-one sums): the first permutation, the identity.
    ([[1.0, 2.0, 3.0], [2.0, 3.0, 4.0], [3.0, 4.0, 5.0]], [0, 1, 2]),
    # A cyclic shift is free.
    ([[5.0, 0.0, 5.0], [5.0, 5.0, 0.0], [0.0, 5.0, 5.0]], [1, 2, 0]),
]


@pytest.mark.parametrize(("cost", "cols"), CASES, ids=[f"case{i}" for i in range(len(CASES))])
def test_hand_worked_cases(cost: list, cols: list) -> None:
    got = assignment_by_enumeration(torch.tensor(cost))
    assert got.dtype == torch.int64 and got.tolist() == cols


@settings(max_examples=60, deadline=None)
@given(cost=arrays("float32", st.tuples(st.integers(1, 4), st.integers(1, 6),
                                        st.integers(1, 6)).map(lambda s: (s[0], s[1], s[1])),
                   elements=st.floats(0, 50, width=32)))
def test_matches_scipy_on_the_total_and_is_a_permutation(cost: np.ndarray) -> None:
    cols = assignment_by_enumeration(torch.from_numpy(cost)).numpy()
    rows = np.arange(cost.shape[1])
    for item, item_cost in enumerate(cost.astype(np.float64)):
        assert sorted(cols[item].tolist()) == rows.tolist()
        best = item_cost[rows, linear_sum_assignment(item_cost)[1]].sum()
        assert item_cost[rows, cols[item]].sum() == pytest.approx(best, rel=1e-12, abs=1e-12)


def test_same_columns_as_scipy_where_the_optimum_is_unique() -> None:
    # Continuous random costs: the optimum is unique almost surely, so the columns agree.
    cost = torch.rand(200, 6, 6, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    got = assignment_by_enumeration(cost)
    want = np.stack([linear_sum_assignment(c)[1] for c in cost.numpy()])
    assert np.array_equal(got.numpy(), want)


def test_runs_under_vmap_as_on_each_member() -> None:
    cost = torch.rand(3, 5, 6, 6, generator=torch.Generator().manual_seed(1))
    vmapped = torch.func.vmap(assignment_by_enumeration)(cost)
    assert torch.equal(vmapped, torch.stack([assignment_by_enumeration(c) for c in cost]))


def test_leading_axes_and_no_gradient() -> None:
    cost = torch.rand(2, 3, 4, 4, requires_grad=True)
    cols = assignment_by_enumeration(cost)
    assert cols.shape == (2, 3, 4) and not cols.requires_grad
    for index in itertools.product(range(2), range(3)):
        assert sorted(cols[index].tolist()) == [0, 1, 2, 3]


@pytest.mark.parametrize(
    ("shape", "match"),
    [((3,), "K, K"), ((2, 3), "K, K"), ((1, 0, 0), "K = 0"),
     ((1, MAX_ENUMERATED_MODES + 1, MAX_ENUMERATED_MODES + 1), "K = 9")],
    ids=["vector", "not-square", "no-modes", "too-many-modes"],
)
def test_bad_costs_raise(shape: tuple, match: str) -> None:
    with pytest.raises(LossInputError, match=match):
        assignment_by_enumeration(torch.zeros(shape))
