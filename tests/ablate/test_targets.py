"""The forecaster study's verdicts: hand-worked outcomes, one target at a time."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from teachers.ablate import AblationConfig, DataSpec, EnsembleSpec, Outcome, plan_runs
from teachers.ablate.statistics import NOT_MEASURED
from teachers.ablate.targets import (
    best_on_val,
    forecaster_targets,
    learned_rows,
    paper_beside_ours,
)

WINDOWS = 40


def _cfg() -> AblationConfig:
    return AblationConfig(data=DataSpec(train="t", val="v"), seeds=(0, 1, 2),
                          ensemble=EnsembleSpec(seeds=(0, 1), lrs=(1e-3,), members=2),
                          member_numbers=(1, 2), base={"model": {"backbone": "vectornet"}})


def _result(fde6: float, seed: int = 0, fde1: float | None = None, val_fde6: float | None = None,
            brier: float | None = None, inconsistency: float | None = None) -> dict[str, Any]:
    """A finished result: metrics on the report split, val metrics, per-window errors."""
    jitter = 0.01 * (seed - 1)  # seeds 0, 1, 2 spread by -0.01, 0, +0.01
    fde6, fde1 = fde6 + jitter, (2 * fde6 if fde1 is None else fde1) + jitter
    brier = (fde6 + 0.5 if brier is None else brier) + jitter
    wiggle = np.linspace(-0.2, 0.2, WINDOWS)
    out: dict[str, Any] = {
        "metrics": {"min_fde_6": fde6, "min_fde_1": fde1, "brier_min_fde_6": brier},
        "val_metrics": {"min_fde_6": (fde6 if val_fde6 is None else val_fde6) + jitter},
        "windows": {"min_fde_6": (fde6 + wiggle).tolist(), "min_fde_1": (fde1 + wiggle).tolist(),
                    "brier_min_fde_6": (brier + wiggle).tolist()}}
    if inconsistency is not None:
        out["inconsistency"] = {"1": inconsistency + jitter}
    return out


def _outcome(cfg: AblationConfig, rows: dict[str, dict[str, Any]], **extra: Any) -> Outcome:
    """``rows``: recipe -> keyword arguments of :func:`_result` for each of seeds 0-2."""
    _, index = plan_runs(cfg, Path("w"), Path("t"), Path("v"))
    runs = {}
    for recipe, kwargs in rows.items():
        for seed in cfg.seeds:
            runs[index[(recipe, seed)]] = _result(seed=seed, **kwargs)
    return Outcome(runs, index, extra.pop("members", {}), extra.pop("teachers", {}), {},
                   **extra)


def _line(lines: list[str], start: str) -> str:
    return next(ln for ln in lines if ln.startswith(start))


def test_every_learned_row_against_constant_velocity() -> None:
    cfg = _cfg()
    cv = _result(1.0, seed=1, fde1=3.0)
    good = _outcome(cfg, {"t3-goal-ref": {"fde6": 1.0, "fde1": 2.5},
                          "t3-ttc": {"fde6": 0.9, "fde1": 2.4}},
                    baselines={"constant velocity": cv})
    line = _line(forecaster_targets(cfg, good), "- Every learned row beats constant velocity")
    assert "2 of 2 rows beat it (3.000 m" in line and line.endswith("**met**.")
    # one row at 3.2 m (worse on every window) makes the target missed and is named
    bad = _outcome(cfg, {"t3-goal-ref": {"fde6": 1.0, "fde1": 2.5},
                         "t3-ttc": {"fde6": 0.9, "fde1": 3.2}},
                   baselines={"constant velocity": cv})
    line = _line(forecaster_targets(cfg, bad), "- Every learned row beats constant velocity")
    assert "1 of 2 rows beat it" in line and "not better: TTC alone +6.7%" in line
    assert line.endswith("**not met**.")
    # no baseline evaluated: not measured, never met
    line = _line(forecaster_targets(cfg, _outcome(cfg, {"t3-ttc": {"fde6": 0.9}})),
                 "- Every learned row")
    assert NOT_MEASURED in line


def test_the_best_misc_row_is_chosen_on_val_and_never_on_test() -> None:
    rows = [("A", [_result(2.0, s, val_fde6=1.0) for s in range(3)]),
            ("B", [_result(2.5, s, val_fde6=0.9) for s in range(3)])]
    assert best_on_val(rows, "min_fde_6")[0] == "B"  # type: ignore[index]
    # the test numbers can be anything: the choice stays
    rows_swapped = [("A", [_result(0.1, s, val_fde6=1.0) for s in range(3)]), rows[1]]
    assert best_on_val(rows_swapped, "min_fde_6")[0] == "B"  # type: ignore[index]
    assert best_on_val([], "min_fde_6") is None


def test_the_best_misc_row_against_the_mlp() -> None:
    cfg = _cfg()
    mlp = [{"splits": {"val": {"metrics": {"min_fde_6": 1.2}},
                       "test": {"metrics": {"min_fde_6": 1.2 + 0.01 * (s - 1)}}}}
           for s in range(3)]
    test_cfg = AblationConfig(**{**cfg.__dict__, "data": DataSpec(train="t", val="v",
                                                                   test="x")})
    outcome = _outcome(test_cfg, {"t3-goal-ref": {"fde6": 1.0, "val_fde6": 1.1},
                                  "t3-ttc": {"fde6": 1.5, "val_fde6": 1.3}},
                       outside={"MLP": mlp})
    lines = forecaster_targets(test_cfg, outcome)
    assert [label for label, _ in learned_rows(test_cfg, outcome)] == \
        ["+ refinement", "TTC alone", "MLP (outside)"]
    line = _line(lines, "- The best MISC row")
    assert "+ refinement (Table 3)" in line and "1.200 -> 1.000 (-16.7%" in line
    assert line.endswith("**met**.")


def test_the_student_within_three_percent_of_the_ensemble() -> None:
    cfg = _cfg()
    teachers = {2: [_result(1.0, seed=1)]}
    for student, verdict in ((1.02, "**met**"), (1.05, "**not met**")):
        outcome = _outcome(cfg, {"t3-ttc": {"fde6": student}, "t3-goal-ref": {"fde6": 1.2}},
                           teachers=teachers)
        line = _line(forecaster_targets(cfg, outcome), "- The TTC student's minFDE6 is within 3%")
        assert f"{100 * (student - 1):+.1f}% against the limit +3%: {verdict}." in line
        beats = _line(forecaster_targets(cfg, outcome), "- The TTC student (TTC alone) beats")
        assert beats.endswith("**met**.")  # 0.2 m better than + refinement on both metrics


@pytest.mark.parametrize("with_t, fde6, verdict", [
    (0.10, 1.0, "**met**"),      # a 50% cut, minFDE6 equal
    (0.18, 1.0, "**not met**"),  # a 10% cut: significant but under 30%
    (0.10, 1.5, "**not met**"),  # the cut bought with minFDE6
])
def test_temporal_consistency_target(with_t: float, fde6: float, verdict: str) -> None:
    cfg = _cfg()
    outcome = _outcome(cfg, {"t3-goal-ref": {"fde6": 1.0, "inconsistency": 0.2},
                             "t3-temporal": {"fde6": fde6, "inconsistency": with_t}})
    line = _line(forecaster_targets(cfg, outcome), "- Temporal consistency")
    assert line.endswith(f"{verdict}."), line


def test_the_temporal_target_names_constant_velocitys_inconsistency() -> None:
    cfg = _cfg()
    rows = {"t3-goal-ref": {"fde6": 1.0, "inconsistency": 0.2},
            "t3-temporal": {"fde6": 1.0, "inconsistency": 0.1}}
    cv = {**_result(1.0, seed=1, fde1=3.0), "inconsistency": {"1": 0.25, "2": 0.4}}
    line = _line(forecaster_targets(cfg, _outcome(cfg, rows, baselines={
        "constant velocity": cv})), "- Temporal consistency")
    assert "0.200 -> 0.100 m (constant velocity: 0.250 m), a 50.0% cut" in line
    # a baseline result without the curve (evaluated before it existed) names nothing
    line = _line(forecaster_targets(cfg, _outcome(cfg, rows, baselines={
        "constant velocity": _result(1.0, seed=1)})), "- Temporal consistency")
    assert "constant velocity" not in line and "0.200 -> 0.100 m, a 50.0% cut" in line


def test_the_paper_beside_ours() -> None:
    cfg = _cfg()
    outcome = _outcome(cfg, {"t3-baseline": {"fde6": 1.0, "fde1": 2.0},
                             "t3-misc": {"fde6": 0.9, "fde1": 2.0}})
    table = paper_beside_ours(cfg, outcome)
    misc = _line(table, "| full MISC |")
    # paper: 2.95 -> 2.60 is -11.9%, 1.15 -> 0.929 is -19.2%; ours: minFDE1 equal, minFDE6 -10%
    assert misc == ("| full MISC | -11.9% | +0.0% (p = 1.000) | -19.2% | -10.0% (p < 0.001) |")
    assert _line(table, "| + goal |") == \
        "| + goal | -1.4% | not measured | -4.3% | not measured |"


def test_the_tempered_brier_of_the_ttc_target_where_every_run_has_it() -> None:
    cfg = _cfg()
    outcome = _outcome(cfg, {"t3-ttc": {"fde6": 1.0}, "t3-goal-ref": {"fde6": 1.2}})
    assert not any("temperature fitted on val" in ln for ln in forecaster_targets(cfg, outcome))
    # tempered: + refinement 1.4 +- 0.01, TTC alone 1.3 +- 0.01 over the three seeds
    for run_id, result in outcome.runs.items():
        seed = result["metrics"]["min_fde_6"] - (1.0 if run_id.startswith("t3-ttc") else 1.2)
        result["metrics"]["brier_min_fde_6_cal"] = \
            (1.3 if run_id.startswith("t3-ttc") else 1.4) + seed
    lines = forecaster_targets(cfg, outcome)
    beats = lines.index(_line(lines, "- The TTC student (TTC alone) beats"))
    tempered = lines[beats + 1]
    assert tempered.startswith("  - The same with each model's score temperature fitted on val")
    assert "brier-minFDE6 tempered on val 1.400 -> 1.300" in tempered
    assert tempered.endswith(", better.")
