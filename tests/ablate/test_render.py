"""The report's tables from specs, and its figures (teachers.ablate.render)."""

from pathlib import Path

import pytest

from teachers.ablate import AblationConfig, DataSpec, EnsembleSpec, Outcome, plan_runs
from teachers.ablate.render import (
    MetricTable,
    TableRow,
    plot_curves,
    plot_inconsistency,
    render_table,
    table_specs,
)
from teachers.metrics.names import MIN_FDE_1, MIN_FDE_6

PNG = b"\x89PNG\r\n\x1a\n"


def _result(fde1: float, fde6: float, wall_s: float = 10.0) -> dict:
    return {"metrics": {MIN_FDE_1: fde1, MIN_FDE_6: fde6}, "train_s": wall_s, "eval_s": 0.0}


def test_a_table_renders_means_deltas_counts_and_unfinished_rows() -> None:
    columns = ((MIN_FDE_1, "minFDE1"), (MIN_FDE_6, "minFDE6"))
    ref = (_result(2.0, 1.0), _result(2.0, 1.0))
    table = MetricTable(
        "## T", ("row", "flag"),
        (TableRow(("ref", "no"), ref, 2),
         TableRow(("new", "yes"), (_result(1.0, 0.5, 20.0), _result(3.0, 0.5, 40.0)), 2),
         TableRow(("gone", "yes"), (), 2)),
        ref, notes="Reference row: ref.", footnote="That is all.", columns=columns,
        count="seeds", wall=True)
    assert render_table(table) == [
        "## T", "", "Reference row: ref.", "",
        "| row | flag | minFDE1 | minFDE6 | ΔminFDE1 | ΔminFDE6 | seeds | wall s/run |",
        "|---|---|---|---|---|---|---|---|",
        "| ref | no | 2.000 ± 0.000 | 1.000 ± 0.000 | +0.0% | +0.0% | 2/2 | 10 |",
        # Welch over the two seeds: equal means (p = 1); no spread on either side: no test
        "| new | yes | 2.000 ± 1.414 | 0.500 ± 0.000 | +0.0% (p = 1.000) | -50.0% | 2/2 | 30 |",
        "| gone | yes | not finished | — | — | — | 0/2 | — |",
        "", "That is all."]


def _windows(fde1: list[float]) -> dict:
    return {"metrics": {MIN_FDE_1: sum(fde1) / len(fde1)}, "windows": {MIN_FDE_1: fde1}}


def test_a_row_against_a_baseline_is_paired_over_windows() -> None:
    # every window 1 m better than constant velocity: paired p at its floor, 1 / 10001
    cv = _windows([3.0, 4.0, 5.0, 6.0])
    better = _windows([2.0, 3.0, 4.0, 5.0])
    mixed = _windows([2.0, 5.0, 4.0, 7.0])  # -1, +1, -1, +1: no difference
    table = MetricTable("## V", ("row",),
                        (TableRow(("constant velocity",), (cv,)),
                         TableRow(("better",), (better,)), TableRow(("mixed",), (mixed,))),
                        (cv,), columns=((MIN_FDE_1, "minFDE1"),), deltas=(),
                        versus=(("vs CV minFDE1", MIN_FDE_1, cv),))
    assert render_table(table)[2:] == [
        "| row | minFDE1 | vs CV minFDE1 |", "|---|---|---|",
        "| constant velocity | 4.500 | — |",
        "| better | 3.500 | -22.2% (p < 0.001) |",
        "| mixed | 4.500 | +0.0% (p = 1.000) |"]


def test_a_table_without_counts_or_reference() -> None:
    table = MetricTable("### U", ("model",), (TableRow(("one",), (_result(1.0, 2.0),)),
                                              TableRow(("none",), ())), (),
                        columns=((MIN_FDE_6, "minFDE6"),), deltas=((MIN_FDE_6, "Δ"),))
    assert render_table(table)[2:] == ["| model | minFDE6 | Δ |", "|---|---|---|",
                                       "| one | 2.000 | — |", "| none | not finished | — |"]


def _small() -> AblationConfig:
    return AblationConfig(data=DataSpec(train="t", val="v"), seeds=(0, 1, 2),
                          ensemble=EnsembleSpec(seeds=(0, 1), lrs=(1e-3,), members=2),
                          member_numbers=(1, 2), base={"model": {"backbone": "vectornet"}})


def test_the_study_has_one_spec_per_table() -> None:
    cfg = _small()
    specs = table_specs(cfg, Outcome({}, {}, {}, {}, {}))
    assert [s.heading.split(":")[0] for s in specs] == [
        "## Table 3", "### Table 3 on the intersection windows alone", "## Table 4",
        "## Teacher number J", "### Teacher number J on the intersection windows alone",
        "## Ensemble size N (teachers used directly as predictions)",
        "### Ensemble size N on the intersection windows alone",
        "## Table 5", "## Ensemble vs its best member vs the student"]
    assert all(not row.results for spec in specs for row in spec.rows)


def test_figures_of_finished_runs(tmp_path: Path) -> None:
    cfg = _small()
    _, index = plan_runs(cfg, Path("w"), Path("t"), Path("v"))
    runs = {}
    for (_, seed), run_id in index.items():
        runs[run_id] = {"inconsistency": {"1": 0.5 + seed, "2": 0.7}, "best_epoch": seed % 2,
                        "curves": {"val_brier_min_fde_6": [3.0, 2.0 + seed]}}
    outcome = Outcome(runs, index, {}, {}, {})
    assert plot_inconsistency(outcome, cfg, tmp_path / "a" / "fig4.png")
    assert plot_curves(outcome, cfg, tmp_path / "a" / "curves.png")
    assert (tmp_path / "a" / "fig4.png").read_bytes()[:8] == PNG
    assert (tmp_path / "a" / "curves.png").read_bytes()[:8] == PNG
    empty = Outcome({}, index, {}, {}, {})
    assert not plot_inconsistency(empty, cfg, tmp_path / "b.png")
    assert not plot_curves(empty, cfg, tmp_path / "c.png")
    assert not (tmp_path / "b.png").exists() and not (tmp_path / "c.png").exists()


def test_the_fig4_table_starts_with_constant_velocity() -> None:
    from teachers.ablate.render import _fig4_table

    cfg = _small()
    _, index = plan_runs(cfg, Path("w"), Path("t"), Path("v"))
    runs = {run_id: {"inconsistency": {"1": 0.2 + 0.01 * seed, "2": 0.3}}
            for (_, seed), run_id in index.items()}
    cv = {"inconsistency": {"1": 0.25, "3": 0.5}}
    lines = _fig4_table(cfg, Outcome(runs, index, {}, {}, {},
                                     baselines={"constant velocity": cv}))
    rows = [ln for ln in lines if ln.startswith("| ") and not ln.startswith("| row")]
    assert rows[0] == "| constant velocity | 0.250 | — | 0.500 | — | — |"
    assert rows[1].startswith("| goal + ref., no temporal consistency | 0.210 ± 0.010 | 0.300")
    # no curve in the baselines' result (evaluated before it existed): no row, no dashes
    plain = _fig4_table(cfg, Outcome(runs, index, {}, {}, {},
                                     baselines={"constant velocity": {}}))
    assert not any(ln.startswith("| constant velocity") for ln in plain)


def test_womd_columns_only_where_a_result_has_them() -> None:
    from teachers.ablate.render import WOMD_COLUMNS
    from teachers.metrics.names import TABLE_COLUMNS, WOMD_MAP

    cfg = _small()
    _, index = plan_runs(cfg, Path("w"), Path("t"), Path("v"))
    run = index[("t3-baseline", 0)]
    plain = table_specs(cfg, Outcome({run: _result(2.0, 1.0)}, index, {}, {}, {}))
    assert all(spec.columns == TABLE_COLUMNS for spec in plain)
    womd = {**_result(2.0, 1.0)}
    womd["metrics"] = {**womd["metrics"], WOMD_MAP: 0.25}
    specs = table_specs(cfg, Outcome({run: womd}, index, {}, {}, {}))
    for spec in specs:
        every_window = spec.subset == "metrics"
        assert spec.columns == TABLE_COLUMNS + (WOMD_COLUMNS if every_window else ())
    table3 = render_table(specs[0])
    assert "| soft mAP | mAP | MR (WOMD) |" in table3[4]
    assert any(line.startswith("| baseline ") and "| 0.250 |" in line for line in table3)
    assert "overlap rate" not in table3[4]  # no result has it: the table as before


def test_the_overlap_rate_column_only_where_a_result_has_it() -> None:
    from teachers.ablate.render import WOMD_COLUMNS, WOMD_OVERLAP_COLUMN
    from teachers.metrics.names import TABLE_COLUMNS, WOMD_MAP, WOMD_OVERLAP_RATE

    cfg = _small()
    _, index = plan_runs(cfg, Path("w"), Path("t"), Path("v"))
    run = index[("t3-baseline", 0)]
    womd = {**_result(2.0, 1.0)}
    womd["metrics"] = {**womd["metrics"], WOMD_MAP: 0.25, WOMD_OVERLAP_RATE: 0.125}
    specs = table_specs(cfg, Outcome({run: womd}, index, {}, {}, {}))
    for spec in specs:
        every_window = spec.subset == "metrics"
        assert spec.columns == TABLE_COLUMNS + (
            WOMD_COLUMNS + WOMD_OVERLAP_COLUMN if every_window else ())
    table3 = render_table(specs[0])
    assert "| soft mAP | mAP | MR (WOMD) | overlap rate |" in table3[4]
    assert any(line.startswith("| baseline ") and "| 0.250 |" in line and "| 0.125 |" in line
               for line in table3)


def test_split_metrics_add_the_womd_metrics_on_womd_only() -> None:
    import dataclasses

    import numpy as np

    from teachers.ablate.jobs import split_metrics
    from teachers.data.sources.synthetic import straight_road_scenario
    from teachers.data.view.dataset import build_feature_store
    from teachers.data.view.features import FeatureConfig
    from teachers.metrics.names import WOMD_MAP

    features = FeatureConfig(history_steps=11, future_steps=80, shift_steps=0)
    for dataset, expected in (("womd", 1.0), ("sumo", None)):
        scenarios = [dataclasses.replace(
            straight_road_scenario(f"w/{i}", num_agents=2, num_steps=91, history_steps=11,
                                   future_steps=80, speed_mps=5.0 + i, seed=i),
            dataset=dataset) for i in range(2)]
        store = build_feature_store(scenarios, features)
        pred = store.arrays["future_xy_m"][:, None].astype(np.float64)
        got = split_metrics(pred, np.ones((2, 1)), store, scenarios)["metrics"]
        assert got.get(WOMD_MAP) == expected
        without = split_metrics(pred, np.ones((2, 1)), store)["metrics"]
        assert WOMD_MAP not in without
        assert {k: v for k, v in got.items() if not k.startswith("womd_")} == without


def test_the_tempered_brier_column_only_where_a_result_has_it() -> None:
    from teachers.ablate.render import CALIBRATED_COLUMN
    from teachers.metrics.names import BRIER_MIN_FDE_6_CAL, TABLE_COLUMNS

    cfg = _small()
    _, index = plan_runs(cfg, Path("w"), Path("t"), Path("v"))
    base, ref = index[("t3-baseline", 0)], index[("t3-goal-ref", 0)]
    tempered = {**_result(2.0, 1.0)}
    tempered["metrics"] = {**tempered["metrics"], BRIER_MIN_FDE_6_CAL: 1.375}
    specs = table_specs(cfg, Outcome({base: tempered, ref: _result(1.5, 0.9)}, index,
                                     {}, {}, {}))
    # the intersection tables have no tempered value here (no result holds one there)
    assert [spec.columns for spec in specs] == [
        TABLE_COLUMNS + (CALIBRATED_COLUMN if spec.subset == "metrics" else ())
        for spec in specs]
    table3 = render_table(specs[0])
    assert "| brier-minFDE6, T on val |" in table3[4]
    baseline = next(line for line in table3 if line.startswith("| baseline "))
    assert "| 1.375 |" in baseline
    # a row whose results were not tempered shows a dash in that column
    refined = next(line for line in table3 if line.startswith("| + refinement "))
    column = table3[4].split(" | ").index("brier-minFDE6, T on val")
    assert refined.split(" | ")[column].strip() == "—"


def test_the_setup_names_the_selection_window() -> None:
    from teachers.ablate.render import selection_phrase
    from teachers.train.config import load_train_config

    every = load_train_config(None, ["optim.epochs=24"])
    assert selection_phrase(every) == "best epoch by val `brier_min_fde_6`"
    late = load_train_config(None, ["optim.epochs=24", "select_from_fraction=0.5"])
    assert selection_phrase(late) == ("best epoch by val `brier_min_fde_6` among epochs 13-24 "
                                      "(select_from_fraction 0.5)")


@pytest.mark.parametrize(
    ("sets", "phrase"),
    [
        ([], "motion input `displacement`, 10 points per lane piece"),
        (["model.motion_input=velocity", "model.lane_points=5", "features.lane_points=5"],
         "motion input `velocity`, 5 points per lane piece"),
        (["model.constant_velocity_offsets=true"],
         "motion input `displacement`, 10 points per lane piece, every stage-1 output an offset "
         "from the constant-velocity path (its step the last observed displacement)"),
        (["model.constant_velocity_offsets=true", "model.constant_velocity_steps=5",
          "model.goal_anchored_completion=true"],
         "motion input `displacement`, 10 points per lane piece, every stage-1 output an offset "
         "from the constant-velocity path (its step the mean of the last 5 displacements), the "
         "completion ending on its goal"),
    ],
    ids=["defaults", "velocity-5-points", "cv-offsets", "cv-5-steps-anchored"],
)
def test_the_setup_names_the_inputs(sets: list[str], phrase: str) -> None:
    from teachers.ablate.render import _inputs_phrase
    from teachers.train.config import load_train_config

    assert _inputs_phrase(load_train_config(None, sets)) == phrase
