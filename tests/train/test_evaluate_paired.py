"""`teachers evaluate --ensemble --checkpoint --baseline cv`: the paired tests under the table."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from click.testing import CliRunner

from teachers.cli.main import cli
from tests.train.conftest import TINY


def _train(runner: CliRunner, train_dir: Path, val_dir: Path, out: Path, seed: int) -> None:
    args = ["train", "--train", str(train_dir), "--val", str(val_dir), "--out", str(out),
            "--epochs", "1", "--seed", str(seed)]
    for item in TINY:
        args += ["--set", item]
    result = runner.invoke(cli, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output


def _two_members_and_a_student(tmp_path: Path, shards: tuple[Path, Path]) -> Path:
    """Members ``ens/m0``, ``ens/m1`` and a ``student`` under ``tmp_path``; the val shards."""
    train_dir, val_dir = shards
    runner = CliRunner()
    for seed in (0, 1):
        _train(runner, train_dir, val_dir, tmp_path / f"ens/m{seed}", seed)
    _train(runner, train_dir, val_dir, tmp_path / "student", 2)
    return val_dir


def test_student_is_tested_against_the_member_best_on_val(
        tmp_path: Path, synthetic_shards: tuple[Path, Path]) -> None:
    val_dir = _two_members_and_a_student(tmp_path, synthetic_shards)
    runner = CliRunner()
    # The member recorded as best on val is m1 whatever its numbers here: the choice reads
    # the checkpoints' own validation values, never the evaluated windows.
    for name, best in (("m0", 9.0), ("m1", 1.0)):
        path = tmp_path / f"ens/{name}/best.pt"
        state = torch.load(path, weights_only=True)
        state["best"] = best
        torch.save(state, path)
    result = runner.invoke(cli, [
        "evaluate", "--ensemble", str(tmp_path / "ens"), "--checkpoint",
        str(tmp_path / "student/best.pt"), "--shards", str(val_dir), "--baseline", "cv",
        "--max-shift", "0", "--out", str(tmp_path / "eval")], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "best member m1, lowest validation brier_min_fde_6 (1.000)" in result.output
    report = json.loads((tmp_path / "eval/metrics.json").read_text())
    assert report["best_member"] == "m1"
    pairs = {(p["row"], p["against"], p["metric"]) for p in report["paired"]}
    assert pairs == {("m0", "constant velocity", "min_fde_1"),
                     ("m1", "constant velocity", "min_fde_1"),
                     ("student", "constant velocity", "min_fde_1"),
                     ("student", "m1", "min_fde_6"), ("student", "m1", "brier_min_fde_6"),
                     # the student against the trivial K = 6 row
                     ("student", "constant-velocity fan", "min_fde_6"),
                     ("student", "constant-velocity fan", "brier_min_fde_6")}
    assert all(p["windows"] == 12 and 0 < p["p"] <= 1 for p in report["paired"])
    assert "| student | m1 | min_fde_6 |" in (tmp_path / "eval/metrics.md").read_text()


def test_plain_evaluate_has_no_paired_section(tmp_path: Path,
                                              synthetic_shards: tuple[Path, Path]) -> None:
    train_dir, val_dir = synthetic_shards
    runner = CliRunner()
    _train(runner, train_dir, val_dir, tmp_path / "run", 0)
    result = runner.invoke(cli, ["evaluate", "--checkpoint", str(tmp_path / "run/best.pt"),
                                 "--shards", str(val_dir), "--max-shift", "0", "--out",
                                 str(tmp_path / "eval")], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "Paired" not in result.output
    assert "paired" not in json.loads((tmp_path / "eval/metrics.json").read_text())


def test_calibrate_on_fits_a_temperature_per_checkpoint(
        tmp_path: Path, synthetic_shards: tuple[Path, Path]) -> None:
    from teachers.data.formats.shards import load_scenarios
    from teachers.data.view.dataset import build_feature_store
    from teachers.metrics.temperature import fit_score_temperature
    from teachers.models.inference import predict_store
    from teachers.train.checkpoint import model_from_checkpoint

    val_dir = _two_members_and_a_student(tmp_path, synthetic_shards)
    runner = CliRunner()
    # calibrated on the evaluated windows themselves: T = 1 is on the grid, so the tempered
    # brier-minFDE6 can only be lower or equal, and minFDE6 does not move
    result = runner.invoke(cli, [
        "evaluate", "--ensemble", str(tmp_path / "ens"), "--checkpoint",
        str(tmp_path / "student/best.pt"), "--shards", str(val_dir), "--max-shift", "0",
        "--calibrate-on", str(val_dir),
        "--out", str(tmp_path / "eval")], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "eval/metrics.json").read_text())
    assert set(report["calibration"]["rows"]) == {"m0", "m1", "student"}
    for name, row in report["rows"].items():
        assert row["brier_min_fde_6_cal"] <= row["brier_min_fde_6"] + 1e-9
        assert 0 <= row["brier_min_fde_6_cal"] - row["min_fde_6"] <= 1
        fit = report["calibration"]["rows"][name]
        assert fit["val_penalty_after"] <= fit["val_penalty_before"]
    # the temperature is the one the pure fit finds on the calibration set's predictions
    model, cfg = model_from_checkpoint(tmp_path / "ens/m0/best.pt", "cpu")
    scenarios = load_scenarios(val_dir)
    store = build_feature_store(scenarios, cfg.features, total=len(scenarios))
    pred, probs = predict_store(model, store)
    fit = fit_score_temperature(pred, store.arrays["future_xy_m"], probs,
                                store.arrays["future_valid"])
    assert report["rows"]["m0"]["score_temperature"] == fit.temperature
    pairs = {(p["row"], p["against"], p["metric"]) for p in report["paired"]}
    assert ("student", "m0", "brier_min_fde_6_cal") in pairs or \
        ("student", "m1", "brier_min_fde_6_cal") in pairs
    assert "brier_min_fde_6_cal" in (tmp_path / "eval/metrics.md").read_text()
