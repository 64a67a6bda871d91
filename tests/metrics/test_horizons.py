"""Metrics at several horizons: hand-worked cases and the errors."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.data.formats.shards import ShardSetSpec, write_scenario_shards
from teachers.data.sources.synthetic import straight_road_scenario
from teachers.errors import MetricInputError
from teachers.evaluate import CV_FAN_ROW, CV_ROW, horizon_line
from teachers.metrics.horizons import (
    WOMD_HORIZONS_S,
    horizon_caption,
    horizon_fields,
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


CAPTIONS = [(30, 10.0, "3 s (30 steps at 10 Hz)"), (15, 5.0, "3 s (15 steps at 5 Hz)"),
            (30, 5.0, "6 s (30 steps at 5 Hz)"), (80, 10.0, "8 s (80 steps at 10 Hz)"),
            (7, 2.5, "2.8 s (7 steps at 2.5 Hz)")]


@pytest.mark.parametrize(("steps", "rate", "caption"), CAPTIONS,
                         ids=[c for _, _, c in CAPTIONS])
def test_horizon_caption(steps: int, rate: float, caption: str) -> None:
    assert horizon_caption(steps, rate) == caption


FIELDS = [
    ({}, 10.0, {}),
    ({"a": 30, "b": 30}, 10.0, {"sample_rate_hz": 10.0, "horizon_steps": 30, "horizon_s": 3.0}),
    ({"a": 30}, 5.0, {"sample_rate_hz": 5.0, "horizon_steps": 30, "horizon_s": 6.0}),
    ({"a": 30, "b": 60}, 10.0, {"sample_rate_hz": 10.0, "horizon_steps": {"a": 30, "b": 60},
                                "horizon_s": {"a": 3.0, "b": 6.0}}),
]


@pytest.mark.parametrize(("steps", "rate", "expected"), FIELDS,
                         ids=["no-row", "one-horizon", "5Hz", "two-horizons"])
def test_horizon_fields(steps: dict[str, int], rate: float, expected: dict) -> None:
    assert horizon_fields(steps, rate) == expected


def test_horizon_fields_refuse_a_bad_rate() -> None:
    with pytest.raises(MetricInputError, match="sample_rate_hz"):
        horizon_fields({"a": 30}, 0.0)


def test_horizon_line_per_row_where_rows_differ() -> None:
    assert horizon_line({}, 10.0) == ""
    line = horizon_line({"a": 30, "b": 60}, 10.0)
    assert "per row: a: 3 s (30 steps at 10 Hz); b: 6 s (60 steps at 10 Hz)" in line


def _shards(out: Path, count: int, rate_hz: float) -> Path:
    scenarios = [dataclasses.replace(straight_road_scenario(f"syn/{i}", seed=i),
                                     sample_rate_hz=rate_hz) for i in range(count)]
    write_scenario_shards(scenarios, out, ShardSetSpec("scenarios", {"rate": rate_hz}, {}, 16))
    return out


@pytest.mark.parametrize(("rate", "seconds", "first_line"), [
    (10.0, 3.0, "Horizon 3 s (30 steps at 10 Hz) of the whole-future metrics"),
    (5.0, 6.0, "Horizon 6 s (30 steps at 5 Hz) of the whole-future metrics"),
], ids=["10Hz", "5Hz"])
def test_evaluate_names_the_horizon_in_seconds(tmp_path: Path, rate: float, seconds: float,
                                               first_line: str) -> None:
    """The default features' T = 30 steps is 3 s of 10 Hz shards and 6 s of 5 Hz ones."""
    shards = _shards(tmp_path / "shards", 6, rate)
    out = tmp_path / "eval"
    done = CliRunner().invoke(cli, ["evaluate", "--baseline", "cv", "--shards", str(shards),
                                    "--max-shift", "0", "--out", str(out)],
                             catch_exceptions=False)
    assert done.exit_code == 0, done.output
    report = json.loads((out / "metrics.json").read_text())
    assert (report["sample_rate_hz"], report["horizon_steps"], report["horizon_s"]) == \
        (rate, 30, seconds)
    assert "min_fde_6" in report["rows"][CV_FAN_ROW]  # the keys keep their names
    assert "min_fde_1" in report["rows"][CV_ROW]
    markdown = (out / "metrics.md").read_text()
    assert markdown.startswith(first_line) and first_line in done.output
    assert markdown.splitlines()[2].startswith("| model | min_ade_1 | min_fde_1 |")
