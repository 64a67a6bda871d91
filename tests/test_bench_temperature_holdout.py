"""bench/temperature_holdout.py: the two-half fit, on hand-made windows."""

from __future__ import annotations

import pytest

from bench.temperature_holdout import holdout
from tests.metrics.test_temperature import _two_mode_windows as _windows


def test_likely_mode_always_right_sharpens_both_halves():
    # every window ends on the likely mode: each half fits the grid's smallest T, which
    # gives it p_best ~ 1, so the tempered mean brier (FDE 0 + penalty) falls from
    # (1 - 0.8)^2 = 0.04 to ~0
    pred, gt, probs = _windows([0] * 8)
    result = holdout(pred, gt, probs, top_k=2)
    assert result.raw == pytest.approx(0.04)
    assert result.tempered == pytest.approx(0.0, abs=1e-12)
    assert result.temperatures == (pytest.approx(0.01), pytest.approx(0.01))


def test_a_single_window_is_refused():
    pred, gt, probs = _windows([0])
    with pytest.raises(SystemExit, match="at least 2"):
        holdout(pred, gt, probs, top_k=2)


def test_likely_mode_always_wrong_flattens_both_halves():
    # every window ends on the unlikely mode: each half flattens as far as the grid goes
    # (T = 100), p_best = 0.2^0.01 / (0.8^0.01 + 0.2^0.01) = 0.4965, so the brier falls from
    # (1 - 0.2)^2 = 0.64 to 0.5035^2 = 0.2535
    pred, gt, probs = _windows([1] * 8)
    result = holdout(pred, gt, probs, top_k=2)
    assert result.temperatures == (pytest.approx(100.0), pytest.approx(100.0))
    assert result.raw == pytest.approx(0.64)
    assert result.tempered == pytest.approx(0.5035 ** 2, abs=2e-4)
