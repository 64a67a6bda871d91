"""The val diagnosis: outside rows, the fit check and the mode spread (teachers.ablate.render)."""

import json
from pathlib import Path

import numpy as np

from teachers.ablate import AblationConfig, DataSpec, EnsembleSpec, Outcome, collect, plan_runs
from teachers.ablate.render import diagnosis_section, render_table, table_specs
from teachers.metrics.names import MIN_FDE_1, MIN_FDE_6, MODE_SPREAD, MODE_SPREAD_LATERAL
from teachers.report.makeup import WindowCovariates

#: Four val windows: focal speeds 1, 5, 10, 20 m/s; the last one turns, the first is a junction.
COVARIATES = WindowCovariates(("s",) * 4, np.array([1.0, 5.0, 10.0, 20.0]),
                              np.array([False, False, False, True]),
                              np.array([True, False, False, False]))


def _config(**fields: object) -> AblationConfig:
    return AblationConfig(**{"data": DataSpec(train="t", val="v"), "seeds": (0, 1),
                             "ensemble": EnsembleSpec(seeds=(0, 1), lrs=(1e-3,), members=2),
                             "member_numbers": (1, 2), "other_backbone": "",
                             "base": {"model": {"backbone": "vectornet"}}, **fields})


def _split(fde6: list[float], fde1: list[float], spread: tuple[float, float] | None = None
           ) -> dict:
    out = {"metrics": {MIN_FDE_6: float(np.mean(fde6)), MIN_FDE_1: float(np.mean(fde1))},
           "windows": {MIN_FDE_6: fde6, MIN_FDE_1: fde1}, "num_scenarios": len(fde6)}
    if spread is not None:
        out["mode_spread"] = {MODE_SPREAD: spread[0], MODE_SPREAD_LATERAL: spread[1]}
    return out


def _result(val: dict, train: dict | None = None) -> dict:
    """A result as the collector gives it on the val report split (``metrics`` of val)."""
    splits = {"val": val, **({"train": train} if train else {})}
    return {"splits": splits, "metrics": val["metrics"], "windows": val["windows"],
            "val_metrics": val["metrics"], "config_hash": "h"}


def _outcome(cfg: AblationConfig) -> Outcome:
    _, index = plan_runs(cfg, Path("w"), Path("t"), Path("v"))
    # the outside row: seed 0 errs 1..4 m at K=6, seed 1 two metres more; 0.5 m less on train
    outside = [_result(_split([1.0, 2.0, 3.0, 4.0], [2.0] * 4, (2.0, 0.5)),
                       _split([1.0], [1.5])),
               _result(_split([3.0, 4.0, 5.0, 6.0], [4.0] * 4, (3.0, 1.5)),
                       _split([2.0], [3.5]))]
    runs, fits = {}, {}
    for seed, shift in ((0, 0.0), (1, 2.0)):
        run_id = index[("t3-baseline", seed)]
        # the study's result has no spread (evaluated before it was recorded), its fit check has
        runs[run_id] = _result(_split([1.0 + shift, 3.0 + shift, 1.0, 3.0], [3.0] * 4))
        fits[run_id] = {"splits": {"val": _split([2.0], [3.0], (1.0 + shift, 0.1)),
                                   "train": _split([1.0], [2.0])}, "config_hash": "h"}
    return Outcome(runs, index, {}, {}, {"counts": {"train": 100, "val": 4}},
                   val_windows=COVARIATES, outside={"MLP": outside}, fit_checks=fits)


def test_outside_rows_fit_check_and_spread_give_the_hand_worked_cells() -> None:
    cfg = _config(outside_rows={"MLP": {"val": ["a", "b"], "train": ["c", "d"]}},
                  fit_check_scenarios=2)
    lines = diagnosis_section(cfg, _outcome(cfg))
    fde6 = lines[lines.index("minFDE6 (m):"):]
    # windows by group: < 2 m/s {0}, 2-8 {1}, >= 8 {2, 3}, turning {3}, straight {0, 1, 2},
    # junction {0}, elsewhere {1, 2, 3}; each seed's group mean, then mean ± std
    assert "| MLP (outside: predictions) | 2.000 ± 1.414 | 3.000 ± 1.414 | 4.500 ± 1.414 | " \
        "5.000 ± 1.414 | 3.000 ± 1.414 | 2.000 ± 1.414 | 4.000 ± 1.414 |" in fde6
    # baseline: seed 0 errs 1, 3, 1, 3 m, seed 1 3, 5, 1, 3 m (straight: 5/3 and 3)
    assert "| baseline | 2.000 ± 1.414 | 4.000 ± 1.414 | 2.000 ± 0.000 | 3.000 ± 0.000 | " \
        "2.333 ± 0.943 | 2.000 ± 1.414 | 2.667 ± 0.471 |" in fde6
    fit = lines[lines.index("### Fit check: train against val"):]
    assert fit[4] == ("| row | train minFDE6 | val minFDE6 | gap minFDE6 (val − train) | "
                      "train minFDE1 | val minFDE1 | gap minFDE1 (val − train) | seeds |")
    # MLP: train 1, 2 / val 2.5, 4.5 at K=6 (gaps 1.5, 2.5); 1.5, 3.5 / 2, 4 at K=1 (0.5, 0.5)
    assert "| MLP (outside: predictions) | 1.500 ± 0.707 | 3.500 ± 1.414 | 2.000 ± 0.707 | " \
        "2.500 ± 1.414 | 3.000 ± 1.414 | 0.500 ± 0.000 | 2 |" in fit
    assert "| baseline | 1.000 ± 0.000 | 2.000 ± 0.000 | 1.000 ± 0.000 | 2.000 ± 0.000 | " \
        "3.000 ± 0.000 | 1.000 ± 0.000 | 2 |" in fit
    assert "evenly spaced windows of the train split (of 100)" in fit[2]
    spread = lines[lines.index("### Mode spread on val"):]
    assert "| MLP (outside: predictions) | 2.500 ± 0.707 | 1.000 ± 0.707 | 2 |" in spread
    assert "| baseline | 2.000 ± 1.414 | 0.100 ± 0.000 | 2 |" in spread  # from the fit checks
    assert lines[-1] == ""


def test_an_outside_row_sits_in_table_3_with_its_tests_and_no_wall_time() -> None:
    cfg = _config(outside_rows={"MLP": {"val": ["a", "b"]}})
    table3 = render_table(table_specs(cfg, _outcome(cfg))[0])
    row = next(line for line in table3 if line.startswith("| MLP (outside: predictions) |"))
    # val is the report split here; baseline minFDE6 2, 3 (seed means), MLP 2.5, 4.5: +40%,
    # Welch over the two seeds of each (difference 1 ± 1.118 SE, t = 0.894, 1.47 dof)
    assert "| 3.500 ± 1.414 |" in row and "| +0.0% (p = 1.000) | +40.0% (p = 0.493) |" in row
    assert row.endswith("| 2/2 | — |")
    assert table3.index(row) < next(i for i, line in enumerate(table3)
                                    if line.startswith("| baseline |"))
    # no outside row in the intersection table, none without the field
    assert not any("outside" in line for line in render_table(table_specs(cfg, _outcome(
        cfg))[1]))
    plain = _config()
    assert not any("outside" in line for spec in table_specs(plain, _outcome(plain))
                   for line in render_table(spec))


def test_without_the_fields_the_diagnosis_is_as_before() -> None:
    cfg = _config()
    outcome = _outcome(cfg)
    lines = diagnosis_section(cfg, Outcome(outcome.runs, outcome.index, {}, {}, {},
                                           val_windows=COVARIATES))
    assert not any("Fit check" in line or "Mode spread" in line or "outside" in line
                   for line in lines)
    assert lines[-2:] == ["| full MISC | — | — | — | — | — | — | — |", ""]


def test_the_collector_keeps_only_the_configs_outside_sets_and_current_fit_checks(
        tmp_path: Path) -> None:
    cfg = _config(outside_rows={"MLP": {"val": ["a", "b"]}}, fit_check_scenarios=2)
    _, index = plan_runs(cfg, tmp_path, Path("t"), Path("v"))
    val = _split([1.0], [2.0])
    for seed, pred in ((0, "a"), (1, "elsewhere")):  # seed 1's result is of another set
        path = tmp_path / "outside" / "mlp" / f"s{seed}" / "result.json"
        path.parent.mkdir(parents=True)
        path.write_text(json.dumps({"splits": {"val": val}, "predictions": {"val": pred}}))
    for seed, recorded in ((0, "h"), (1, "old")):
        run = tmp_path / "runs" / index[("t3-baseline", seed)]
        run.mkdir(parents=True)
        (run / "result.json").write_text(json.dumps({"splits": {"val": val},
                                                     "config_hash": "h"}))
        fit = tmp_path / "fit-check" / "runs" / f"{run.name}.json"
        fit.parent.mkdir(parents=True, exist_ok=True)
        fit.write_text(json.dumps({"splits": {"val": val, "train": val},
                                   "config_hash": recorded}))
    outcome = collect(cfg, tmp_path)
    assert [r["predictions"] for r in outcome.outside["MLP"]] == [{"val": "a"}]
    # the fit check of a checkpoint retrained since (another config hash) is not shown
    assert set(outcome.fit_checks) == {index[("t3-baseline", 0)]}
