"""Metrics at several horizons: hand-worked cases and the errors."""

from __future__ import annotations

import numpy as np
import pytest

from teachers.errors import MetricInputError
from teachers.metrics.horizons import (
    WOMD_HORIZONS_S,
    horizon_label,
    horizon_steps,
    metrics_at_horizons,
)

T = 80


def _straight(offset_per_step_m: float, const_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """One scenario, one mode: ground truth along +x, prediction off by c + a*t in y."""
    t = np.arange(1, T + 1, dtype=np.float64)
    gt = np.stack([t, np.zeros(T)], axis=-1)[None]
    pred = np.stack([t, const_m + offset_per_step_m * t], axis=-1)[None, None]
    return pred, gt


def test_womd_horizons_in_steps() -> None:
    assert horizon_steps(WOMD_HORIZONS_S, 10.0) == (30, 50, 80)
    assert [horizon_label(h, 10.0) for h in (30, 50, 80)] == ["3s", "5s", "8s"]


@pytest.mark.parametrize("rate_per_step, const, expected_fde", [
    (0.0, 1.0, {30: 1.0, 50: 1.0, 80: 1.0}),
    (0.1, 0.0, {30: 3.0, 50: 5.0, 80: 8.0}),
    (0.0, 0.0, {30: 0.0, 50: 0.0, 80: 0.0}),
], ids=["constant-offset", "growing-offset", "perfect"])
def test_hand_worked(rate_per_step: float, const: float, expected_fde: dict[int, float]) -> None:
    pred, gt = _straight(rate_per_step, const)
    out = metrics_at_horizons(pred, gt, None, None, (30, 50, 80), top_ks=(1,),
                              miss_threshold_m=(2.0, 4.0, 6.0))
    for h, fde in expected_fde.items():
        label = horizon_label(h, 10.0)
        assert out[f"min_fde_1@{label}"] == pytest.approx(fde)
        # ADE of a linear error a*t over t = 1..h is a*(h+1)/2.
        assert out[f"min_ade_1@{label}"] == pytest.approx(const + rate_per_step * (h + 1) / 2)
    # growing offset: 3 m > 2 m misses at 3 s, 5 m > 4 m at 5 s, 8 m > 6 m at 8 s
    assert out["mr_1@8s"] == (1.0 if rate_per_step else 0.0)


def test_masked_step_excludes_only_that_horizon() -> None:
    pred, gt = _straight(0.0, 1.0)
    pred, gt = np.concatenate([pred, pred]), np.concatenate([gt, gt])
    valid = np.ones((2, T), bool)
    valid[1, 79] = False
    out = metrics_at_horizons(pred, gt, np.ones((2, 1)), valid, (30, 80), top_ks=(1,))
    assert out["num_scenarios@3s"] == 2 and out["num_scenarios@8s"] == 1
    assert out["num_excluded@8s"] == 1


@pytest.mark.parametrize("kwargs, needle", [
    ({"steps": (81,)}, "1 <= h <= T"),
    ({"steps": (0,)}, "1 <= h <= T"),
    ({"steps": (30, 50), "miss_threshold_m": (1.0, 2.0, 3.0)}, "expected 1 or 2 thresholds"),
], ids=["beyond-T", "zero", "thresholds"])
def test_bad_arguments(kwargs: dict, needle: str) -> None:
    pred, gt = _straight(0.0)
    args = {"steps": (30,), **kwargs}
    with pytest.raises(MetricInputError, match=needle):
        metrics_at_horizons(pred, gt, None, None, **args)


@pytest.mark.parametrize("horizons, rate", [((0.05,), 10.0), ((0.0,), 10.0), ((3.0,), 0.0)],
                         ids=["fractional-step", "zero-horizon", "zero-rate"])
def test_bad_horizons(horizons: tuple[float, ...], rate: float) -> None:
    with pytest.raises(MetricInputError):
        horizon_steps(horizons, rate)
