"""`teachers ablate` tempers every model's scores on val: the fit, the columns, the reuse."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from teachers.ablate.jobs import add_tempered_brier, run_job, split_metrics
from teachers.data.sources.synthetic import straight_road_scenario
from teachers.data.view.dataset import build_feature_store
from teachers.data.view.features import FeatureConfig
from teachers.errors import ConfigError
from teachers.metrics.names import BRIER_MIN_FDE_6, BRIER_MIN_FDE_6_CAL, MIN_FDE_1, MIN_FDE_6
from teachers.metrics.temperature import TEMPERATURE_GRID

STEPS = 6


def _split(first_prob: float) -> tuple[np.ndarray, np.ndarray, object]:
    """Three windows, six modes: mode 0 is the truth, the others end 10, 20, .. 50 m off it."""
    scenarios = [straight_road_scenario(f"c/{i}", num_agents=2, num_steps=8 + STEPS,
                                        history_steps=8, future_steps=STEPS, seed=i)
                 for i in range(3)]
    store = build_feature_store(scenarios, FeatureConfig(history_steps=8, future_steps=STEPS,
                                                         shift_steps=0, max_agents=2))
    truth = store.arrays["future_xy_m"].astype(np.float64)
    pred = np.stack([truth + [0.0, 10.0 * k] for k in range(6)], axis=1)
    probs = np.tile([first_prob] + [(1.0 - first_prob) / 5] * 5, (3, 1))
    return pred, probs, store


def test_temperature_comes_from_val_and_tempers_every_split() -> None:
    # val puts 0.1 on the right mode (0.18 on each other): the best fit flattens as far as the
    # grid goes (T = 100): p_best = 0.1^0.01 / (0.1^0.01 + 5 * 0.18^0.01) = 0.165852, brier
    # term 0.834148^2 = 0.695803 (raw 0.81). test puts 0.9 on it (0.02 on each other): the same
    # T gives p_best = 0.172021, brier term 0.685549, worse than its raw 0.01 (a fit on test
    # would sharpen instead).
    predicted = {"val": _split(0.1), "test": _split(0.9)}
    results = {name: split_metrics(*value) for name, value in predicted.items()}
    raw = {name: dict(r["metrics"]) for name, r in results.items()}
    fit = add_tempered_brier(results, predicted, "val")
    assert fit["split"] == "val" and fit["temperature"] == pytest.approx(TEMPERATURE_GRID[-1])
    assert fit["penalty_before"] == pytest.approx(0.81)
    assert fit["penalty_after"] == pytest.approx(0.695803, abs=1e-5)
    val, test = results["val"]["metrics"], results["test"]["metrics"]
    assert val[BRIER_MIN_FDE_6_CAL] == pytest.approx(0.695803, abs=1e-4)
    assert test[BRIER_MIN_FDE_6_CAL] == pytest.approx(0.685549, abs=1e-4)
    assert test[BRIER_MIN_FDE_6] == pytest.approx(0.01, abs=1e-6)
    for name in ("val", "test"):  # ranks kept: nothing else moves
        assert {k: v for k, v in results[name]["metrics"].items()
                if k != BRIER_MIN_FDE_6_CAL} == raw[name]
        windows = results[name]["windows"]
        assert np.mean(windows[BRIER_MIN_FDE_6_CAL]) == \
            pytest.approx(results[name]["metrics"][BRIER_MIN_FDE_6_CAL])
        assert windows[MIN_FDE_1] == split_metrics(*predicted[name])["windows"][MIN_FDE_1]


def test_an_unknown_calibration_split_is_named() -> None:
    predicted = {"val": _split(0.1)}
    with pytest.raises(ConfigError, match="calibrate_on='dev'.*'val'"):
        add_tempered_brier({"val": split_metrics(*predicted["val"])}, predicted, "dev")


def test_run_job_adds_the_fit_to_a_finished_run_without_retraining(tmp_path: Path) -> None:
    from teachers.ablate import DataSpec, plan_runs
    from tests.ablate.test_outside import TINY_BASE, _config
    from tests.train.conftest import write_synthetic

    train = write_synthetic(tmp_path / "train", 16, 0)
    val = write_synthetic(tmp_path / "val", 8, 1)
    cfg = _config(data=DataSpec(train=str(train), val=str(val)), base=TINY_BASE)
    runs, index = plan_runs(cfg, tmp_path / "w", train.resolve(), val.resolve())
    run = next(r for r in runs if r.run_id == index[("t3-goal-ref", 0)])
    run_dir = tmp_path / "w" / "runs" / run.run_id
    splits = [("val", str(val), 0), ("test", str(val), 0)]
    before = run_job(str(run_dir), run.values, 0, 0, splits)
    assert "calibration" not in before
    weights = (run_dir / "best.pt").stat().st_mtime_ns
    after = run_job(str(run_dir), run.values, 0, 0, splits, calibrate_on="val")
    assert (run_dir / "best.pt").stat().st_mtime_ns == weights  # evaluated again, not trained
    assert after["calibration"]["split"] == "val"
    assert after["splits"]["test"]["metrics"][MIN_FDE_6] == \
        before["splits"]["test"]["metrics"][MIN_FDE_6]
    assert BRIER_MIN_FDE_6_CAL in after["splits"]["test"]["metrics"]
    assert json.loads((run_dir / "result.json").read_text())["calibration"] == \
        after["calibration"]
    # kept from now on: a second call reads it back
    shutil.copy(run_dir / "result.json", tmp_path / "kept.json")
    run_job(str(run_dir), run.values, 0, 0, splits, calibrate_on="val")
    assert (run_dir / "result.json").read_bytes() == (tmp_path / "kept.json").read_bytes()


def test_fewer_than_six_modes_have_nothing_to_temper() -> None:
    pred, probs, store = _split(0.1)
    two = (pred[:, :2], probs[:, :2] / probs[:, :2].sum(1, keepdims=True), store)
    results = {"val": split_metrics(*two)}
    assert add_tempered_brier(results, {"val": two}, "val") == {"split": "val",
                                                                "temperature": None}
    assert BRIER_MIN_FDE_6_CAL not in results["val"]["metrics"]
