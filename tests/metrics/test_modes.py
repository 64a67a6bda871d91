"""Mode spread (teachers.metrics.modes): hand-worked ends, and its laws."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teachers.metrics.modes import mode_spread_m, mode_spread_summary
from teachers.metrics.names import MODE_SPREAD, MODE_SPREAD_LATERAL


def _ends(points: list[tuple[float, float]], steps: int = 3) -> np.ndarray:
    """``[1, K, T, 2]`` modes that all start at 0 and end at ``points``."""
    end = np.asarray(points, np.float64)[:, None, :]
    return (np.linspace(0, 1, steps)[None, :, None] * end)[None]


@pytest.mark.parametrize(("points", "valid", "spread", "lateral"), [
    ([(0, 0), (3, 4)], None, 5.0, 4.0),
    ([(10, 0), (10, 0), (10, 0)], None, 0.0, 0.0),                 # collapsed modes
    ([(0, 0), (0, 2), (0, 4)], None, (2 + 4 + 2) / 3, (2 + 4 + 2) / 3),  # all lateral
    ([(0, 0), (6, 0), (99, 99)], [True, True, False], 6.0, 0.0),   # an invalid mode ignored
    ([(1, 1), (2, 2)], [True, False], math.nan, math.nan),         # one valid mode: none
], ids=["pair", "collapsed", "lateral-fan", "masked", "one-mode"])
def test_mode_spread_table(points: list, valid: list | None, spread: float,
                           lateral: float) -> None:
    mask = None if valid is None else np.asarray([valid])
    got, got_lateral = mode_spread_m(_ends(points), mask)
    np.testing.assert_allclose(got, [spread], equal_nan=True)
    np.testing.assert_allclose(got_lateral, [lateral], equal_nan=True)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16), k=st.integers(2, 8), angle=st.floats(-3.1, 3.1))
def test_spread_ignores_mode_order_and_rotation_lateral_only_order(seed: int, k: int,
                                                                   angle: float) -> None:
    rng = np.random.default_rng(seed)
    pred = rng.normal(0, 5, (4, k, 6, 2))
    spread, lateral = mode_spread_m(pred)
    perm = rng.permutation(k)
    spread_p, lateral_p = mode_spread_m(pred[:, perm])
    np.testing.assert_allclose(spread_p, spread)
    np.testing.assert_allclose(lateral_p, lateral)
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    np.testing.assert_allclose(mode_spread_m(pred @ rot.T)[0], spread, rtol=1e-9, atol=1e-9)
    assert np.all(lateral <= spread + 1e-12)


def test_summary_skips_scenarios_without_two_modes() -> None:
    pred = np.concatenate([_ends([(0, 0), (3, 4)]), _ends([(1, 1), (5, 5)])])
    out = mode_spread_summary(pred, np.array([[True, True], [True, False]]))
    assert out == {MODE_SPREAD: 5.0, MODE_SPREAD_LATERAL: 4.0}
    assert mode_spread_summary(pred[:, :1]) == {}


def test_shapes_are_checked() -> None:
    with pytest.raises(ValueError, match=r"\[S, K, T, 2\]"):
        mode_spread_m(np.zeros((3, 4, 2)))
    with pytest.raises(ValueError, match="mode_valid"):
        mode_spread_m(np.zeros((1, 2, 3, 2)), np.ones((2, 2), bool))
