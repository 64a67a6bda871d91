"""The report: an :class:`~teachers.ablate.results.Outcome` -> the Markdown of ``RESULTS.md``.

Every metric table is a :class:`MetricTable` (heading, rows of result groups, metric columns
from :data:`teachers.metrics.names.TABLE_COLUMNS`, which windows, notes) rendered by one
function; :func:`table_specs` lists the study's tables. The verdicts apply the rules of
:mod:`teachers.ablate.statistics`. :func:`write_outputs` writes the report and its figures
(drawn by :mod:`teachers.report.figures`).
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from teachers.ablate.config import MEMBER_BATCH, AblationConfig
from teachers.ablate.jobs import BASELINE_DIRS, CV_BASELINE
from teachers.ablate.plan import (
    DIAGNOSIS_RECIPES,
    data_paths,
    fit_check_train,
    plan_runs,
    tables,
)
from teachers.ablate.results import (
    MEMBER_SELECT_METRIC,
    STEP_NAMES,
    Hardware,
    Outcome,
    best_member,
    busy_seconds,
    collect,
    current_step_intervals,
    cv_inconsistency,
    elapsed_s,
    inconsistency_curve,
    on_split,
    results_of,
    row_results,
    row_seeds,
    void_runs,
    with_split_makeups,
)
from teachers.ablate.statistics import (
    NOT_MEASURED,
    change_with_p,
    claim_verdict,
    compare_runs,
    direction,
    format_p,
    improvement,
    judge_target,
    mean_difference,
    mean_std,
    metric_stats,
    metric_values,
    paired_windows_test,
    relative_change_pct,
    side_of,
    welch_p_from_stats,
    welch_test,
)
from teachers.ablate.targets import forecaster_targets
from teachers.data.formats.shards import atomic_write_bytes
from teachers.metrics.names import (
    BRIER_MARGIN_6,
    BRIER_MIN_FDE_6,
    BRIER_MIN_FDE_6_CAL,
    MIN_FDE_1,
    MIN_FDE_6,
    MODE_SPREAD,
    MODE_SPREAD_LATERAL,
    TABLE_COLUMNS,
    WOMD_MAP,
    WOMD_MISS_RATE,
    WOMD_OVERLAP_RATE,
    WOMD_SOFT_MAP,
)
from teachers.report.makeup import format_makeup

if TYPE_CHECKING:
    from teachers.train.config import TrainConfig

#: Which metrics of a result a table shows: every window of the report split.
ALL_WINDOWS = "metrics"
#: ... or the intersection windows alone.
INTERSECTION = "intersection"
#: The Δ columns of a table against its reference row.
DELTAS = ((MIN_FDE_1, "ΔminFDE1"), (MIN_FDE_6, "ΔminFDE6"))
#: Fig. 4 curves: recipe -> legend (without / with temporal consistency).
FIG4 = (("t3-goal-ref", "goal + ref., no temporal consistency"),
        ("t3-temporal", "goal + ref. + temporal consistency"),
        ("t3-ttc", "TTC alone (no temporal consistency)"),
        ("t3-misc", "full MISC (temporal + spatial + TTC)"))
#: Fig. 4 line formats, in :data:`FIG4`'s order: dashed without temporal consistency.
_FIG4_STYLES = ("o--", "o-", "s--", "s-")
#: The official WOMD columns, shown on every-window tables where a result has them.
WOMD_COLUMNS = ((WOMD_SOFT_MAP, "soft mAP"), (WOMD_MAP, "mAP"), (WOMD_MISS_RATE, "MR (WOMD)"))
#: ... and the overlap rate, where a result has it (scenarios with box sizes).
WOMD_OVERLAP_COLUMN = ((WOMD_OVERLAP_RATE, "overlap rate"),)
#: brier-minFDE6 with each model's score temperature fitted on val, where a result has it
#: (runs and members evaluated with ``--calibrate-on val``; forecasts from elsewhere and the
#: teachers have no val fit, and show "—").
CALIBRATED_COLUMN = ((BRIER_MIN_FDE_6_CAL, "brier-minFDE6, T on val"),)
#: The training-curve column the report plots.
_CURVE = "val_brier_min_fde_6"


@dataclass(frozen=True)
class TableRow:
    """One row of a :class:`MetricTable`: its leading cells and the results it summarises.

    Attributes:
        cells: The leading cells (row label, flags).
        results: The finished results (seeds, draws, members) behind the row.
        planned: How many were planned (None: no count column).
        timed: Whether the wall-time column shows its results' time (False: "—", for
            forecasts made elsewhere, whose training time is not known here).
    """

    cells: tuple[str, ...]
    results: tuple[dict[str, Any], ...]
    planned: int | None = None
    timed: bool = True


@dataclass(frozen=True)
class MetricTable:
    """One metric table of the report with its section heading.

    Each row shows mean ± std over its results of every column, the relative change of the
    ``deltas`` metrics against the ``reference`` results, and optionally how many of the
    planned results finished and their mean wall time.

    Attributes:
        heading: The section heading (``## ...`` or ``### ...``).
        lead: Names of the leading columns (row label, flags).
        rows: The rows.
        reference: The results of the reference row (the Δ columns are against their means).
        notes: The paragraph under the heading ("": none).
        footnote: The paragraph under the table ("": none).
        columns: The metric columns, (key, label).
        deltas: The Δ columns, (key, label).
        subset: Which metrics of a result: :data:`ALL_WINDOWS` or :data:`INTERSECTION`.
        count: Name of the finished/planned column ("": none).
        wall: Whether to show the mean wall time (train + evaluate) per result.
        versus: Columns comparing every learned row with a trivial baseline: (label, metric,
            the baseline's result).
    """

    heading: str
    lead: tuple[str, ...]
    rows: tuple[TableRow, ...]
    reference: tuple[dict[str, Any], ...]
    notes: str = ""
    footnote: str = ""
    columns: tuple[tuple[str, str], ...] = TABLE_COLUMNS
    deltas: tuple[tuple[str, str], ...] = DELTAS
    subset: str = ALL_WINDOWS
    count: str = ""
    wall: bool = False
    versus: tuple[tuple[str, str, dict[str, Any]], ...] = ()


#: What every Δ and "vs" cell's p is (the report's setup says it once).
P_RULE = ("p beside every Δ: Welch's two-sided t-test over seeds where both rows have at least "
          "two runs, else a seeded paired bootstrap over the same windows (10,000 resamples; "
          "a single model on a side: the best member, the ensemble, a trivial baseline); a "
          "difference is better or worse only at p < 0.05, else within noise")


def write_outputs(cfg: AblationConfig, workdir: Path, report: Path | None = None,
                  figure: Path | None = None) -> str:
    """Write the report and the Fig. 4 plot from what finished under ``workdir``."""
    fit_train = fit_check_train(cfg, workdir) if cfg.fit_check_scenarios else None
    outcome = with_split_makeups(collect(cfg, workdir), data_paths(cfg, workdir), fit_train)
    report = report or Path(cfg.report)
    figure = figure or Path(cfg.figure)
    plotted = plot_inconsistency(outcome, cfg, figure)
    plot_curves(outcome, cfg, figure.with_name("training_curves.png"))
    text = render_report(cfg, outcome, figure if plotted else None, report)
    report.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(report, text.encode())
    return text


# ---------------------------------------------------------------------------------------------
# Tables


def _fmt(mean: float, std: float, count: int) -> str:
    if count == 0 or math.isnan(mean):
        return "—"
    return f"{mean:.3f} ± {std:.3f}" if count > 1 else f"{mean:.3f}"


def _rel(value: float, ref: float) -> str:
    change = relative_change_pct(value, ref)
    return "—" if math.isnan(change) else f"{change:+.1f}%"


def render_table(table: MetricTable) -> list[str]:
    """The Markdown lines of one table (heading, notes, header, rows, footnote)."""
    head = [*table.lead, *(label for _, label in table.columns),
            *(label for _, label in table.deltas), *(label for label, _, _ in table.versus),
            *([table.count] if table.count else []),
            *(["wall s/run"] if table.wall else [])]
    lines = [table.heading, ""] + ([table.notes, ""] if table.notes else [])
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    refs = {key: metric_stats(table.reference, key, table.subset)[0] for key, _ in table.deltas}
    for row in table.rows:
        count = ([f"{len(row.results)}/{row.planned}"] if row.planned is not None else ["—"]) \
            if table.count else []
        if not row.results:
            cells = ["not finished"] + ["—"] * (len(table.columns) + len(table.deltas)
                                                 + len(table.versus) - 1)
            cells += [f"0/{row.planned}"] if table.count else []
            cells += ["—"] if table.wall else []
        else:
            cells = [_fmt(*metric_stats(row.results, key, table.subset))
                     for key, _ in table.columns]
            is_ref = list(row.results) == list(table.reference)
            cells += [_rel(metric_stats(row.results, key, table.subset)[0], refs[key])
                      if is_ref else
                      change_with_p(*compare_runs(row.results, table.reference, key,
                                                  table.subset)[:2])
                      for key, _ in table.deltas]
            is_baseline = any(list(row.results) == [base] for _, _, base in table.versus)
            cells += ["—" if is_baseline else
                      change_with_p(*compare_runs(row.results, (base,), key, table.subset)[:2])
                      for _, key, base in table.versus]
            cells += count
            if table.wall and not row.timed:
                cells.append("—")
            elif table.wall:
                wall = np.mean([r.get("train_s", 0.0) + r.get("eval_s", 0.0)
                                for r in row.results])
                cells.append(f"{wall:.0f}")
        lines.append("| " + " | ".join([*row.cells, *cells]) + " |")
    if table.footnote:
        lines += ["", table.footnote]
    return lines


def _baseline_rows(outcome: Outcome, width: int) -> tuple[TableRow, ...]:
    """The trivial forecasters as the first rows of a table (``width`` leading cells)."""
    return tuple(TableRow((name, *[""] * (width - 1)), (result,))
                 for name, result in outcome.baselines.items())


#: What marks an outside row (another model's forecasts, read from prediction shard sets).
OUTSIDE_MARK = "(outside: predictions)"


def outside_label(label: str) -> str:
    """An outside row's label as the tables show it."""
    return f"{label} {OUTSIDE_MARK}"


def outside_rows(cfg: AblationConfig, outcome: Outcome, width: int) -> tuple[TableRow, ...]:
    """The outside rows of a table on the report split (``width`` leading cells).

    One result per seed, on the report split (rows without it are left out); no wall time:
    the model was trained elsewhere.
    """
    rows = []
    for label, sets in cfg.outside_rows.items():
        if cfg.report_split not in sets:
            continue
        results = [on_split(r, cfg.report_split) for r in outcome.outside.get(label, [])]
        rows.append(TableRow((outside_label(label), *[""] * (width - 1)),
                             tuple(r for r in results if r is not None),
                             len(sets[cfg.report_split]), timed=False))
    return tuple(rows)


#: The trivial baseline each learned row is compared with, per metric: (row, metric, label).
VERSUS = (("constant velocity", MIN_FDE_1, "minFDE1"),
          ("constant-velocity fan", MIN_FDE_6, "minFDE6"))
#: The column heading of each :data:`VERSUS` comparison.
_VERSUS_HEAD = {"constant velocity": "vs CV", "constant-velocity fan": "vs CV fan"}


def versus_columns(outcome: Outcome) -> tuple[tuple[str, str, dict[str, Any]], ...]:
    """The "vs constant velocity" columns of a table, for the baselines that were evaluated."""
    return tuple((f"{_VERSUS_HEAD[name]} {label}", metric, outcome.baselines[name])
                 for name, metric, label in VERSUS if name in outcome.baselines)


def worse_than_baselines(rows: Sequence[TableRow], outcome: Outcome, subset: str) -> str:
    """The footnote naming the rows worse than constant velocity (minFDE1) or the fan (minFDE6).

    Worse means p < 0.05 by :func:`~teachers.ablate.statistics.compare_runs` (paired over the
    windows on every window; on a subset, where no paired test is kept, on the means and so
    marked); "" where no baseline was evaluated or no row is worse.
    """
    parts = []
    for name, metric, label in VERSUS:
        base = outcome.baselines.get(name)
        if base is None or metric not in base.get(subset, {}):
            continue
        ref = float(base[subset][metric])
        worse, level = [], []
        for row in rows:
            if not row.results or row.cells[0] in outcome.baselines:
                continue
            change, p, test, _ = compare_runs(row.results, (base,), metric, subset)
            if side_of(change, p) == "worse":
                worse.append(f"{row.cells[0]} {change:+.1f}%, {format_p(p)}")
            elif math.isnan(p) and change > 0:
                worse.append(f"{row.cells[0]} {change:+.1f}% (means only)")
            elif change > 0:
                level.append(f"{row.cells[0]} {change:+.1f}%, {format_p(p)}")
        if worse:
            parts.append(f"worse than {name} on {label} ({ref:.3f} m), so nothing learned "
                         f"there yet: {'; '.join(worse)}")
        if level:
            parts.append(f"within noise of {name} on {label} but above it: "
                         f"{'; '.join(level)}")
    return ("Marked against the trivial baselines: " + "; ".join(parts) + ".") \
        if parts else ""


def columns_of(outcome: Outcome, subset: str = ALL_WINDOWS) -> tuple[tuple[str, str], ...]:
    """The metric columns of a table.

    :data:`TABLE_COLUMNS`, plus :data:`CALIBRATED_COLUMN` where some result has the tempered
    brier-minFDE6, :data:`WOMD_COLUMNS` on the every-window tables where some
    result has the official WOMD metrics (WOMD data only, so every other study renders as
    before), and :data:`WOMD_OVERLAP_COLUMN` where some result also has the overlap rate.
    """
    results = [*outcome.runs.values(), *outcome.members.values(),
               *(r for draws in outcome.teachers.values() for r in draws)]

    def some_result_has(key: str, part: str = ALL_WINDOWS) -> bool:
        return any(key in r.get(part, {}) for r in results)

    calibrated = CALIBRATED_COLUMN if some_result_has(BRIER_MIN_FDE_6_CAL, subset) else ()
    if subset != ALL_WINDOWS:
        return TABLE_COLUMNS + calibrated
    womd = some_result_has(WOMD_MAP)
    return (TABLE_COLUMNS + calibrated + (WOMD_COLUMNS if womd else ())
            + (WOMD_OVERLAP_COLUMN if womd and some_result_has(WOMD_OVERLAP_RATE) else ()))


def _run_table(cfg: AblationConfig, outcome: Outcome, heading: str, rows: str,
               flags: Sequence[str], reference: str, notes: str = "",
               subset: str = ALL_WINDOWS) -> MetricTable:
    """A table of training runs: one row per recipe of ``tables(cfg)[rows]``, over seeds.

    The trivial baselines (where evaluated) come first, and the footnote names the learned
    rows worse than them.
    """
    first = "matching" if list(flags) == ["similarity"] else "row"
    learned = tuple(TableRow((row.label, *row.flags), tuple(row_results(cfg, outcome, row.recipe)),
                             len(row_seeds(cfg, row.recipe))) for row in tables(cfg)[rows])
    if rows == "table3" and subset == ALL_WINDOWS:
        # the main table: other models' forecasts beside the learned rows
        learned = outside_rows(cfg, outcome, 1 + len(flags)) + learned
    return MetricTable(
        heading, (first, *flags), _baseline_rows(outcome, 1 + len(flags)) + learned,
        tuple(row_results(cfg, outcome, reference)), notes=notes, subset=subset,
        columns=columns_of(outcome, subset),
        count="seeds", wall=True, footnote=worse_than_baselines(learned, outcome, subset),
        versus=versus_columns(outcome) if subset == ALL_WINDOWS else ())


def _teacher_table(cfg: AblationConfig, outcome: Outcome, heading: str, notes: str = "",
                   subset: str = ALL_WINDOWS) -> MetricTable:
    """The N study: teacher targets of N members as predictions, one row per N, over draws."""
    learned = tuple(TableRow((str(num),), tuple(outcome.teachers.get(num, [])),
                             len(cfg.member_offsets(num)))
                    for num in sorted(set(cfg.member_numbers)))
    return MetricTable(
        heading, ("N",), _baseline_rows(outcome, 1) + learned,
        tuple(outcome.teachers.get(min(cfg.member_numbers), [])), notes=notes, subset=subset,
        columns=columns_of(outcome, subset), count="draws",
        footnote=worse_than_baselines(learned, outcome, subset),
        versus=versus_columns(outcome) if subset == ALL_WINDOWS else ())


def _ensemble_table(cfg: AblationConfig, outcome: Outcome) -> MetricTable:
    """The best member, all members, the ensemble's teachers and the student."""
    best = best_member(outcome)
    top = max(cfg.member_numbers)
    student = results_of(outcome, "t3-misc", row_seeds(cfg, "t3-misc"))
    rows = [(f"best member ({best[0]}, chosen on val)" if best else "best member",
             [best[1]] if best else []),
            (f"all {len(outcome.members)} members (mean ± std)", list(outcome.members.values())),
            (f"ensemble (N={top} teachers, J={cfg.ttc_j}, as predictions)",
             outcome.teachers.get(top, [])),
            (f"student: full MISC ({len(student)} seeds)", student)]
    members = ", ".join(f"{mid} {r['metrics'][MIN_FDE_6]:.3f} "
                        f"[{r['val_metrics'][MEMBER_SELECT_METRIC]:.3f}]"
                        for mid, r in sorted(outcome.members.items()))
    learned = tuple(TableRow((name,), tuple(results)) for name, results in rows)
    worse = worse_than_baselines(learned, outcome, ALL_WINDOWS)
    return MetricTable(
        "## Ensemble vs its best member vs the student", ("model",),
        _baseline_rows(outcome, 1) + learned,
        (best[1],) if best else (), columns=columns_of(outcome),
        deltas=((MIN_FDE_6, "ΔminFDE6 vs best member"),),
        versus=versus_columns(outcome),
        footnote=f"Members ({cfg.report_split}, minFDE6; val brier-minFDE6 in brackets, the "
                 f"metric that picks the best member): {members or 'none finished'}."
                 + (f" {worse}" if worse else ""))


def table_specs(cfg: AblationConfig, outcome: Outcome) -> list[MetricTable]:
    """Every metric table of the report, in order."""
    split = cfg.report_split
    t3 = ("Goal", "Ref.", "Temp.", "Spatial", "TTC")
    specs = [
        _run_table(cfg, outcome, "## Table 3: components", "table3", t3, "t3-baseline",
                   "Reference row: baseline (no goal, no refinement)."),
        _run_table(cfg, outcome, "### Table 3 on the intersection windows alone", "table3", t3,
                   "t3-baseline", subset=INTERSECTION),
        _run_table(cfg, outcome,
                   "## Table 4: matching strategy x similarity of the temporal consistency",
                   "table4", ["similarity"], "t3-goal-ref",
                   "Goal + refinement + temporal + spatial, no TTC. Reference row: "
                   "Table 3 \"+ refinement\" (no consistency)."),
        _run_table(cfg, outcome, "## Teacher number J", "tableJ", ["J"], "t3-goal-ref",
                   f"TTC alone (goal + refinement + TTC), targets of all {cfg.ensemble.members} "
                   "members clustered at J. Reference row: Table 3 \"+ refinement\" (no TTC)."),
        _run_table(cfg, outcome, "### Teacher number J on the intersection windows alone",
                   "tableJ", ["J"], "t3-goal-ref", subset=INTERSECTION),
        _teacher_table(cfg, outcome, "## Ensemble size N (teachers used directly as predictions)",
                       f"N members clustered at J={cfg.ttc_j} on the {split} windows, evaluated "
                       "with `targets_as_predictions`; mean ± std over the draws of N members. "
                       "Reference row: the smallest N."),
        _teacher_table(cfg, outcome, "### Ensemble size N on the intersection windows alone",
                       subset=INTERSECTION),
    ]
    if cfg.other_backbone:
        bb = cfg.other_backbone
        specs.append(_run_table(
            cfg, outcome, f"## Table 5: plug-ins on the second backbone ({bb})", "table5",
            ["backbone", "consistency", "TTC"], f"t5-{bb}-base",
            "The goal + refinement head on the other backbone, without constraints, with Dual "
            "Consistency Constraints (temporal + spatial), and with TTC alone; one seed. "
            "Reference row: that backbone without constraints."))
    specs.append(_ensemble_table(cfg, outcome))
    return specs


def _fig4_table(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    head = ["row", *(f"s={s}" for s in range(1, cfg.max_shift + 1))]
    lines = ["Average L2 (m) between overlapping waypoints of the predictions for a window and "
             "the window shifted by s frames, per matched mode; mean ± std over seeds.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    cv_curve = cv_inconsistency(outcome)
    if cv_curve:
        # the trivial row: what one more observed velocity alone moves a forecast by
        lines.append(f"| {CV_BASELINE} | " + " | ".join(
            f"{cv_curve[s]:.3f}" if s in cv_curve else "—"
            for s in range(1, cfg.max_shift + 1)) + " |")
    for recipe, label in FIG4:
        shifts, means, stds = inconsistency_curve(cfg, outcome, recipe)
        got = dict(zip(shifts, zip(means, stds, strict=True), strict=True))
        n = len(row_results(cfg, outcome, recipe))
        cells = [_fmt(got[s][0], got[s][1], n) if s in got else "—"
                 for s in range(1, cfg.max_shift + 1)]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


# ---------------------------------------------------------------------------------------------
# Figures (drawn by teachers.report.figures)


def plot_inconsistency(outcome: Outcome, cfg: AblationConfig, path: Path) -> bool:
    """Fig. 4: inconsistency (m) against s, with and without temporal consistency.

    Returns:
        Whether a curve was drawn (False: no finished run has one; no file written).
    """
    from teachers.report import figures

    curves, spread, styles = {}, {}, {}
    for (recipe, label), style in zip(FIG4, _FIG4_STYLES, strict=True):
        shifts, means, stds = inconsistency_curve(cfg, outcome, recipe)
        if shifts:
            curves[label] = dict(zip(shifts, means, strict=True))
            spread[label] = dict(zip(shifts, stds, strict=True))
            styles[label] = style
    if not curves:
        return False
    colors = {label: figures.model_color("member", i) for i, label in enumerate(curves)}
    png = figures.draw(figures.inconsistency, curves, colors, spread, styles,
                       f"{cfg.name}\ninconsistency vs shift, mean ± std over seeds")
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, png)
    return True


@dataclass(frozen=True)
class _MeanCurve:
    """A row's val curve, mean over its seeds (what :func:`figures.training_curves` draws)."""

    name: str
    role: str
    epochs: tuple[int, ...]
    columns: dict[str, tuple[float, ...]]


def plot_curves(outcome: Outcome, cfg: AblationConfig, path: Path) -> bool:
    """Val brier-minFDE6 per epoch of the Table 3 rows (mean over seeds), best epochs marked.

    Returns:
        Whether a curve was drawn (False: no finished run has one; no file written).
    """
    from teachers.report import figures

    curves, marks = [], {}
    for row in tables(cfg)["table3"]:
        results = row_results(cfg, outcome, row.recipe)
        series = [r["curves"][_CURVE] for r in results if r.get("curves", {}).get(_CURVE)]
        if not series:
            continue
        length = min(len(x) for x in series)
        mean = np.mean([x[:length] for x in series], axis=0)
        name = f"{row.label} ({len(series)} seeds)"
        # 1-based epochs; a run's best epoch is 0-based in its result
        curves.append(_MeanCurve(name, "mean", tuple(range(1, length + 1)),
                                 {_CURVE: tuple(float(v) for v in mean)}))
        marks[name] = [int(r["best_epoch"]) + 1 for r in results
                       if "best_epoch" in r and int(r["best_epoch"]) < length]
    if not curves:
        return False
    colors = {c.name: figures.model_color("member", i) for i, c in enumerate(curves)}
    panel = figures.CurvePanel(_CURVE, f"{cfg.name}: training curves (dots: best epochs)",
                               "val brier-minFDE6")
    png = figures.draw(figures.training_curves, curves, colors, [panel], marks,
                       panel_in=(6.0, 3.8), per_row=1)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, png)
    return True


# ---------------------------------------------------------------------------------------------
# Setup


def _intersection_count(outcome: Outcome) -> str:
    counts = {(int(r.get("num_intersection", 0)), int(r["metrics"].get("num_scenarios", 0)))
              for r in outcome.runs.values()}
    if not counts:
        return "? (no run finished)"
    inter, total = max(counts)
    return f"{inter} ({100.0 * inter / max(total, 1):.0f}%)"


def _best_epochs(cfg: AblationConfig, outcome: Outcome, epochs: int) -> str:
    parts = []
    for row in tables(cfg)["table3"]:
        best = [str(int(r["best_epoch"]) + 1) for r in row_results(cfg, outcome, row.recipe)
                if "best_epoch" in r]
        if best:
            parts.append(f"{row.label}: {', '.join(best)}")
    return (f"Best epochs (1-based, of {epochs}) per seed: " + "; ".join(parts) + "."
            if parts else "")


def _hardware(hardware: Hardware | None, jobs: Any) -> str:
    """The Setup's hardware line: the driver's machine, jobs, threads, devices, versions."""
    if hardware is None:
        return f"not recorded; {jobs} concurrent jobs"
    machine = hardware.machine
    threads = "/".join(str(t) for t in hardware.threads) or "?"
    plural = "" if hardware.threads == (1,) else "s"
    devices = ("no GPU" if set(hardware.devices) <= {"cpu"} and hardware.devices else
               "devices " + (", ".join(hardware.devices) or "not recorded"))
    return (f"{machine.cpu_count} CPU cores visible ({machine.cpu}), shared with other work; "
            f"{jobs} concurrent jobs with {threads} torch thread{plural} each; {devices}; "
            f"torch {machine.torch}, Python {machine.python}")


def _source(cfg: AblationConfig) -> str:
    if cfg.data.train and cfg.data.val:
        sets = [cfg.data.train, cfg.data.val] + ([cfg.data.test] if cfg.data.test else [])
        return "ready shard sets " + " / ".join(f"`{x}`" for x in sets)
    d = cfg.data
    test = f", {d.test_fraction:g} test" if d.test_fraction else ""
    return (f"CommonRoad recordings `{d.commonroad}` (NGSIM), split by recording group "
            f"({d.val_fraction:g} of the groups val{test}, the rest train; split seed "
            f"{d.split_seed})")


def _resolved_base(cfg: AblationConfig) -> TrainConfig:
    """The study's base config with today's defaults (what every field of it means now)."""
    from teachers.train.config import train_config_from_dict

    return train_config_from_dict(copy.deepcopy(cfg.base))


def _inputs_phrase(resolved: TrainConfig) -> str:
    """What the model reads and what its first stage outputs, for the Setup line."""
    model = resolved.model
    steps = model.constant_velocity_steps
    return (f"motion input `{model.motion_input.value}`, {model.lane_points} points per lane "
            "piece"
            + (", every stage-1 output an offset from the constant-velocity path (its step the "
               + ("last observed displacement" if steps == 1
                  else f"mean of the last {steps} displacements") + ")"
               if model.constant_velocity_offsets else "")
            + (", the completion ending on its goal" if model.goal_anchored_completion else ""))


def selection_phrase(resolved: TrainConfig) -> str:
    """How a run's best.pt is chosen, for the Setup line (1-based epochs)."""
    window = (f" among epochs {resolved.first_selectable_epoch + 1}-{resolved.optim.epochs} "
              f"(select_from_fraction {resolved.select_from_fraction:g})"
              if resolved.first_selectable_epoch > 0 else "")
    return f"best epoch by val `{resolved.select_metric.value}`{window}"


def _batched_line(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    """The Setup line on batched training (none when no run was trained batched)."""
    batched = sum(bool(r.get("batched")) for r in outcome.runs.values())
    if not (cfg.batch_seeds or batched):
        return []
    return [f"- Batched seeds (`batch_seeds: {str(cfg.batch_seeds).lower()}`): {batched} of "
            f"{len(outcome.runs)} finished runs trained beside the other seeds of their row as "
            "one batched model (`teachers.ensemble.batched`; not bit-equal to a run trained "
            "alone), the rest alone"
            + (f", and the members in batches of at most {MEMBER_BATCH}" if cfg.batch_seeds
               else "")
            + "; a batched run's wall time is its share of its batch's training time plus "
            "its own evaluation."]


def _setup(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    """The title, the preamble and the Setup section (ending with a blank line)."""
    st = outcome.state
    counts = st.get("counts", {})
    resolved = _resolved_base(cfg)
    split = cfg.report_split
    planned, _ = plan_runs(cfg, Path(cfg.workdir), Path("train"), Path("val"))
    spans = current_step_intervals(Path(cfg.workdir))
    if spans:
        steps = {step: busy_seconds(spans[step]) for step in STEP_NAMES if step in spans}
        total_s = busy_seconds([span for step in spans.values() for span in step])
        timing = (f"- Wall time: {total_s / 60:.1f} min during which a stage whose outputs are "
                  "current ran (the union of their spans in the runner's records: the time "
                  "between the sessions of a resumed study is left out, and work redone since, "
                  "such as a stale run retrained, is not counted; steps: ")
    else:
        steps = st.get("steps_s", {})
        total_s = elapsed_s(st, outcome)
        timing = (f"- Wall time: {total_s / 60:.1f} min from the first start to the last result "
                  f"written, over {len(st.get('sessions', []))} session(s) of the driver (a "
                  "re-run keeps finished runs and resumes interrupted ones; step times are "
                  "summed over sessions, the runs step of an interrupted session excluded; "
                  "steps: ")
    rate = f"{outcome.sample_rate_hz:g}" if outcome.sample_rate_hz else "?"
    seconds = (f" ({resolved.features.history_steps / outcome.sample_rate_hz:g} s / "
               f"{resolved.features.future_steps / outcome.sample_rate_hz:g} s)"
               if outcome.sample_rate_hz else "")
    return [
        f"# Ablations on recorded traffic: {cfg.name}", "",
        "Generated by `teachers ablate` from the results under the work directory; every "
        "number below was measured by that run (nothing is copied from the paper). "
        "Rows marked *not finished* did not complete in the time given.", "",
        "## Setup", "",
        f"- Command: `{st.get('command', '?')}`",
        f"- Data: {_source(cfg)}; " + ", ".join(
            f"{counts.get(s, '?')} {s} windows (of {counts.get(s + '_full', '?')})"
            for s in ("train", "val", "test") if s in counts or s != "test")
        + f"; {resolved.features.history_steps} observed / "
        f"{resolved.features.future_steps} predicted steps at {rate} Hz{seconds}.",
        *([f"- Trivial baselines, the first rows of every table: constant velocity (K=1, the "
           f"recorded velocity at the last observed step) and a constant-velocity fan (K=6, "
           f"{outcome.baselines['constant-velocity fan'].get('fan', '?')}, spread and mode "
           f"probabilities chosen on val)."] if "constant-velocity fan" in outcome.baselines
          else []),
        *([f"- Rows marked {OUTSIDE_MARK}: forecasts made by another model, read from its "
           "prediction shard sets (every scenario id of the split, checked) and evaluated "
           "here like the runs (the same metrics, per-window errors and tests); their "
           "training is not this study's, so they have no wall time: "
           + "; ".join(f"{label}: {len(sets['val'])} sets (seeds) of "
                       + "/".join(s for s in ("train", "val", "test") if s in sets)
                       for label, sets in cfg.outside_rows.items()) + "."]
          if cfg.outside_rows else []),
        f"- **Protocol: every table is on the {split} split.** "
        + ("The test recording groups are never used for a choice: the best epoch of "
           "every run is picked by the trainer's `select_metric` on val, the best member "
           "by val brier-minFDE6, J, N and every hyper-parameter are fixed in the config "
           "before any run." if split == "test" else
           "There is no test split: the best epochs were chosen on these same windows, "
           "which flatters every row."),
        f"- Model: backbone `{resolved.model.backbone.value}`"
        + (f" (Table 5: `{cfg.other_backbone}`)" if cfg.other_backbone else "")
        + f", hidden_dim {resolved.model.hidden_dim}, K={resolved.model.num_modes} "
        f"modes, {_inputs_phrase(resolved)}, mode scorer `{resolved.model.scorer.value}`"
        + (f" with the constant-velocity prior at {resolved.model.kinematic_prior_m:g} m"
           if resolved.model.kinematic_prior_m > 0 else "")
        + f", classification loss `{resolved.loss.cls_loss.value}` to softmin targets at "
        f"{resolved.loss.cls_temperature_m:g} m; "
        f"{resolved.optim.epochs} epochs, batch {resolved.optim.batch_size}, "
        f"lr {resolved.optim.lr}; {selection_phrase(resolved)}.",
        f"- Seeds: every row of Tables 3, 4 and the J study over seeds {list(cfg.seeds)}"
        + (f", the headline rows (baseline, + refinement, + spatial, TTC alone, full MISC) "
           f"also over {list(cfg.headline_seeds)}" if cfg.headline_seeds else "")
        + ", shown as mean ± sample std"
        + (f"; Table 5 is one run at seed {cfg.seeds[0]}." if cfg.other_backbone else "."),
        f"- Teachers: {cfg.ensemble.members} members (seeds {list(cfg.ensemble.seeds)} x "
        f"lrs {list(cfg.ensemble.lrs)}, first {cfg.ensemble.members}; overrides "
        f"{dict(cfg.ensemble.overrides) or 'none'}), weighted k-means (J as stated; TTC "
        f"rows use J={cfg.ttc_j} from all members); the N study takes "
        f"{cfg.member_draws} draws of N members (rotated) per N."
        + (f" Every row with teacher targets also sets {dict(cfg.ttc_overrides)}."
           if cfg.ttc_overrides else ""),
        f"- Hardware: {_hardware(outcome.hardware, st.get('jobs', '?'))}.",
        *_batched_line(cfg, outcome),
        *(["- Augmentation and TTC: the trainer's flip/scale augmentation did not act on "
           "the teacher targets (`teachers.data.view.dataset.XY_KEYS` lacks `teacher_xy_m`), "
           "so a mirrored scene kept unmirrored teachers; the TTC runs here were trained "
           "with the key added by the driver (`teachers.ablate.jobs.augment_teacher_targets`)."]
          if any(r.get("augment_patched") for r in outcome.runs.values()) else []),
        timing
        + (", ".join(f"{k} {v / 60:.1f} min" for k, v in steps.items()) or "none")
        + f"); {len(outcome.runs)}/{len(planned)} training "
        "runs finished. Per-row wall time (train + evaluate, per run, one core each, "
        f"{st.get('jobs', '?')} runs at a time) is in the tables.",
        f"- Metrics on the {split} windows: minADE/minFDE (m) of the most probable mode "
        "(K=1) and the best of six (K=6), miss rate (FDE > 2 m), brier-minFDE6, and "
        "brier−minFDE6 = mean (1 − p_best)² (0.69 when the scores are uniform over six "
        "modes, 0.25 at p_best = 0.5); Δ = relative change of minFDE against the table's "
        "reference row (negative is better); \"vs CV\" columns: the same against constant "
        "velocity (minFDE1) and the constant-velocity fan (minFDE6); " + P_RULE + ".",
        f"- Intersection windows: the focal agent's last observed position or ground-truth "
        f"future within 5 m of a junction lane (2018b maps carry no lanelet types: "
        f"junction lanes are derived from the lane graph, forks, merges and crossing "
        f"centerlines); {_intersection_count(outcome)} of the {split} windows.",
        *([("- Make-up of each split (do val and test hold the same traffic?): "
            + "; ".join(format_makeup(m, s) for s, m in outcome.makeups.items()) + ".")]
          if outcome.makeups else []),
        ""]


def render_report(cfg: AblationConfig, outcome: Outcome, figure: Path | None,
                  report_path: Path) -> str:
    """The Markdown report of a (possibly partial) study."""
    lines = _setup(cfg, outcome)
    if cfg.notes:
        lines += ["## Choices made before this run (on val)", "",
                  *(f"- {note}" for note in cfg.notes), ""]
    for i, table in enumerate(table_specs(cfg, outcome)):
        lines += ([""] if i else []) + render_table(table)
    curves = figure.with_name("training_curves.png") if figure is not None else None
    epochs = _resolved_base(cfg).optim.epochs
    lines += ["", "## Training curves", "",
              "Val brier-minFDE6 per epoch (mean over seeds) of the Table 3 rows; the marked "
              "epoch of each run is its best.pt. " + _best_epochs(cfg, outcome, epochs), ""]
    if curves is not None and curves.exists():
        rel = os.path.relpath(curves.resolve(), report_path.resolve().parent)
        lines += [f"![training curves]({rel})", ""]
    lines += ["", "## Fig. 4: temporal inconsistency against the shift s", ""]
    if figure is not None:
        rel = os.path.relpath(figure.resolve(), report_path.resolve().parent)
        lines += [f"![temporal inconsistency vs s]({rel})", ""]
    lines += _fig4_table(cfg, outcome)
    lines += diagnosis_section(cfg, outcome)
    lines += ["", "## Where the paper's effects reproduce", ""]
    lines += _verdict(cfg, outcome)
    lines += ["", "## Targets: a forecaster that beats constant velocity and the MLP, and "
              "teachers that help", ""]
    lines += forecaster_targets(cfg, outcome)
    lines += _void_section(Path(cfg.workdir))
    return "\n".join(lines) + "\n"


def _void_section(workdir: Path) -> list[str]:
    found = [f"- `{name}`: minFDE1 {m[MIN_FDE_1]:.3f}, minFDE6 {m[MIN_FDE_6]:.3f}, "
             f"brier-minFDE6 {m[BRIER_MIN_FDE_6]:.3f}" for name, m in void_runs(workdir)]
    if not found:
        return []
    return ["", "## Void runs (not in the tables)", "",
            "Trained before the teacher targets were augmented with their scene (see Setup); "
            "kept to show the size of that bug's effect:", "", *found]


# ---------------------------------------------------------------------------------------------
# Diagnosis on val

#: Focal-speed bins of the diagnosis, m/s: (label, low, high).
SPEED_BINS = (("< 2 m/s", 0.0, 2.0), ("2-8 m/s", 2.0, 8.0), ("≥ 8 m/s", 8.0, math.inf))


def window_groups(cov: Any) -> list[tuple[str, np.ndarray]]:
    """The diagnosis columns: (label, ``[S]`` bool mask) by speed bin and manoeuvre."""
    speed = np.asarray(cov.speed_mps)
    groups = [(label, (speed >= low) & (speed < high)) for label, low, high in SPEED_BINS]
    turning, junction = np.asarray(cov.turning, bool), np.asarray(cov.junction, bool)
    return groups + [("turning", turning), ("straight", ~turning), ("junction", junction),
                     ("elsewhere", ~junction)]


def _group_means(results: Sequence[Mapping[str, Any]], metric: str, mask: np.ndarray
                 ) -> list[float]:
    """Per result, the mean of ``metric`` over the val windows in ``mask``."""
    out = []
    for r in results:
        values = r.get("splits", {}).get("val", {}).get("windows", {}).get(metric)
        if values is not None and len(values) == mask.size and mask.any():
            out.append(float(np.asarray(values, np.float64)[mask].mean()))
    return out


@dataclass(frozen=True)
class DiagnosisRow:
    """One row of the diagnosis: its label, its val results and its fit checks.

    Attributes:
        label: The row label.
        results: Results with ``splits.val`` (per-window errors, mode spread), one per seed.
        fits: Fit-check results (``splits.train`` and ``splits.val``), one per seed.
    """

    label: str
    results: tuple[Mapping[str, Any], ...]
    fits: tuple[Mapping[str, Any], ...]


def diagnosis_rows(cfg: AblationConfig, outcome: Outcome) -> list[DiagnosisRow]:
    """The diagnosis rows: the trivial baselines, the outside rows, the Table 3 recipes."""
    rows = []
    for name in BASELINE_DIRS:
        # the fit check's own val evaluation stands in where the study's is not there
        fits = tuple([outcome.fit_checks[name]] if name in outcome.fit_checks else [])
        results = (outcome.baselines[name],) if name in outcome.baselines else fits
        if results:
            rows.append(DiagnosisRow(name, results, fits))
    rows += [DiagnosisRow(outside_label(label), tuple(results),
                          tuple(r for r in results if "train" in r["splits"]))
             for label, results in outcome.outside.items()]
    for label, recipe in DIAGNOSIS_RECIPES:
        ids = [run_id for seed in row_seeds(cfg, recipe)
               if (run_id := outcome.index.get((recipe, seed))) in outcome.runs]
        rows.append(DiagnosisRow(label, tuple(outcome.runs[i] for i in ids),
                                 tuple(outcome.fit_checks[i] for i in ids
                                       if i in outcome.fit_checks)))
    return rows


def _split_metric(result: Mapping[str, Any], split: str, metric: str) -> float:
    """``metric`` of ``split`` in a result with ``splits`` (NaN where it has none)."""
    return float(result.get("splits", {}).get(split, {}).get("metrics", {}).get(metric,
                                                                               math.nan))


def _cell(values: Sequence[float]) -> str:
    """Mean ± std of the finite values (one value: the value; none: —)."""
    return _fmt(*mean_std([v for v in values if math.isfinite(v)]))


def fit_check_table(cfg: AblationConfig, outcome: Outcome, rows: Sequence[DiagnosisRow]
                    ) -> list[str]:
    """Train against val error per row: under- or over-fitting ([] without a fit check).

    Per seed, the model's minFDE6 and minFDE1 on the fit check's train windows and on val and
    their gap (val - train); mean ± std over seeds.
    """
    fitted = [row for row in rows if row.fits]
    if cfg.fit_check_scenarios <= 0 or not fitted:
        return []
    counts = outcome.state.get("counts", {})
    makeup = outcome.fit_train_makeup
    val_makeup = outcome.makeups.get("val")
    windows = makeup.windows if makeup is not None else cfg.fit_check_scenarios
    lines = ["### Fit check: train against val", "",
             f"Each row's models (the same best.pt as above; nothing retrained) on {windows} "
             f"evenly spaced windows of the train split (of {counts.get('train', '?')}) and on "
             f"all {counts.get('val', '?')} val windows; gap = val − train per seed, then mean "
             "± std over seeds (positive: worse on val). Constant velocity fits nothing, so its "
             "gap is what the two splits' windows alone make: a learned row's gap beyond it is "
             "over-fitting, and a learned row whose train error is not far below the trivial "
             "baselines' learned little even on the windows it was trained on (under-fitting)."
             + (" Make-up: " + format_makeup(makeup, "fit-check train") + "; "
                + format_makeup(val_makeup, "val") + "." if makeup is not None
                and val_makeup is not None else ""), ""]
    head = ["row", "train minFDE6", "val minFDE6", "gap minFDE6 (val − train)",
            "train minFDE1", "val minFDE1", "gap minFDE1 (val − train)", "seeds"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in fitted:
        cells = []
        for metric in (MIN_FDE_6, MIN_FDE_1):
            train = [_split_metric(r, "train", metric) for r in row.fits]
            val = [_split_metric(r, "val", metric) for r in row.fits]
            cells += [_cell(train), _cell(val),
                      _cell([v - t for t, v in zip(train, val, strict=True)])]
        lines.append("| " + " | ".join([row.label, *cells, str(len(row.fits))]) + " |")
    return [*lines, ""]


def _val_spread(row: DiagnosisRow, key: str) -> list[float]:
    """Per seed, a row's val mode spread: its results', else its fit checks'.

    A run evaluated before the spread was recorded has none in its result; its fit check has.
    """
    for results in (row.results, row.fits):
        found = [float(spread[key]) for r in results
                 if key in (spread := r.get("splits", {}).get("val", {}).get("mode_spread")
                            or {})]
        if found:
            return found
    return []


def mode_spread_table(rows: Sequence[DiagnosisRow]) -> list[str]:
    """Mode spread on val per row ([] where no row has one)."""
    spreads = [(row, _val_spread(row, MODE_SPREAD), _val_spread(row, MODE_SPREAD_LATERAL))
               for row in rows]
    spreads = [(row, a, b) for row, a, b in spreads if a]
    if not spreads:
        return []
    lines = ["### Mode spread on val", "",
             "How far apart each forecast's modes end: per val window the mean over pairs of "
             "modes of the distance between their end points, and its lateral part (across "
             "the focal heading at the last observed step), averaged over the windows; mean ± "
             "std over seeds (`teachers.metrics.modes`). Six modes that end on one point score "
             "minFDE6 like one mode.", "",
             "| row | mode spread (m) | lateral (m) | seeds |", "|---|---|---|---|"]
    for row, spread, lateral in spreads:
        lines.append(f"| {row.label} | {_cell(spread)} | {_cell(lateral)} | {len(spread)} |")
    return [*lines, ""]


def diagnosis_section(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    """Where the forecasters lose, on val: minFDE1 and minFDE6 by focal speed and manoeuvre.

    Per row and group, the mean over the group's val windows of each run's per-window error,
    then mean ± std over the row's seeds; the trivial baselines first, then the outside rows.
    Val only, so nothing chosen here reads test. Then the fit check (train against val, with
    ``fit_check_scenarios``) and the mode spread on val, where measured.
    """
    cov = outcome.val_windows
    if cov is None or not len(cov.speed_mps):
        return []
    groups = window_groups(cov)
    rows = diagnosis_rows(cfg, outcome)
    lines = ["", "## Diagnosis on val: where the error is", "",
             "Mean error over the val windows of each group (focal speed at the last observed "
             "step; turning: heading change > 30° over the future; junction: the intersection "
             "windows' rule), mean ± std over seeds; val only, so nothing here reads test. "
             "Window counts: " + ", ".join(f"{label} {int(mask.sum())}"
                                            for label, mask in groups) + ".", ""]
    for metric, label in ((MIN_FDE_1, "minFDE1"), (MIN_FDE_6, "minFDE6")):
        head = ["row", *(g for g, _ in groups)]
        lines += [f"{label} (m):", "", "| " + " | ".join(head) + " |",
                  "|" + "---|" * len(head)]
        for row in rows:
            cells = [_fmt(*mean_std(_group_means(row.results, metric, mask)))
                     for _, mask in groups]
            lines.append("| " + " | ".join([row.label, *cells]) + " |")
        lines.append("")
    return lines + fit_check_table(cfg, outcome, rows) + mode_spread_table(rows)


# ---------------------------------------------------------------------------------------------
# Verdicts


def _verdict(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    t = cfg.targets
    split = cfg.report_split
    base = results_of(outcome, "t3-baseline", row_seeds(cfg, "t3-baseline"))
    misc = results_of(outcome, "t3-misc", row_seeds(cfg, "t3-misc"))
    lines = [f"Issue targets on the {split} split (relative improvements, means over seeds; a "
             "target reproduces only where it is met and the difference is significant, "
             "p < 0.05 two-sided by Welch's t-test over seeds; one run against one run "
             "is untested):", ""]
    member_std = {m: metric_stats(list(outcome.members.values()), m)[1]
                  for m in (MIN_FDE_6, MIN_FDE_1, BRIER_MIN_FDE_6)}

    def target(label: str, new: list[dict[str, Any]], ref: list[dict[str, Any]],
               metric: str, goal: float, ref_std: float | None = None,
               paired_ok: bool = False) -> None:
        if not new or not ref:
            lines.append(f"- {label}: {NOT_MEASURED}.")
            return
        m_new, s_new, n_new = metric_stats(new, metric)
        m_ref, s_ref, n_ref = metric_stats(ref, metric)
        gain = improvement(m_new, m_ref)
        diff, se = mean_difference(new, ref, metric, ref_std)
        paired = paired_windows_test(new, ref, metric) if paired_ok else None
        if paired is not None:
            p = paired[1]
            test = f"{format_p(p)}, paired bootstrap over {paired[2]} windows"
        else:
            p, dof = welch_test(metric_values(new, metric), metric_values(ref, metric))
            test = f"{format_p(p)}, Welch, {dof:.1f} dof" if not math.isnan(p) else format_p(p)
        lines.append(f"- {label}: measured {100 * gain:.1f}% (target >= {100 * goal:.0f}%; "
                     f"{metric} {m_ref:.3f} ± {s_ref:.3f} (n={n_ref}) -> {m_new:.3f} ± "
                     f"{s_new:.3f} (n={n_new}); difference {diff:.3f} ± {se:.3f} SE, {test}): "
                     f"{judge_target(gain, goal, p)}.")

    worst = []
    for row in (*tables(cfg)["table3"][1:], *tables(cfg)["tableJ"]):
        mean = metric_stats(row_results(cfg, outcome, row.recipe), BRIER_MARGIN_6)[0]
        if not math.isnan(mean):
            worst.append((mean, row.label))
    if worst:
        top = max(worst)
        ok = top[0] <= t["brier_margin_max"]
        lines.append(f"- brier−minFDE6 <= {t['brier_margin_max']:.2f} for every goal/refinement "
                     f"row: the largest is {top[0]:.3f} ({top[1]}), the smallest "
                     f"{min(worst)[0]:.3f} ({min(worst)[1]}): "
                     + ("**met**" if ok else "**not met**") + ".")
    else:
        lines.append(f"- brier−minFDE6 of the goal/refinement rows: {NOT_MEASURED}.")
    target("Full MISC vs baseline, minFDE6", misc, base, MIN_FDE_6, t["misc_min_fde_6"])
    target("Full MISC vs baseline, minFDE1", misc, base, MIN_FDE_1, t["misc_min_fde_1"])
    no_t = inconsistency_curve(cfg, outcome, "t3-goal-ref")
    with_t = inconsistency_curve(cfg, outcome, "t3-temporal")
    if no_t[0] and with_t[0] and no_t[0][0] == 1 and with_t[0][0] == 1:
        gain = improvement(with_t[1][0], no_t[1][0])
        n_no = len(results_of(outcome, "t3-goal-ref", row_seeds(cfg, "t3-goal-ref")))
        n_with = len(results_of(outcome, "t3-temporal", row_seeds(cfg, "t3-temporal")))
        p = welch_p_from_stats(with_t[1][0], with_t[2][0], n_with, no_t[1][0], no_t[2][0],
                               n_no)
        lines.append(f"- Temporal inconsistency at s=1, + temporal vs + refinement: measured "
                     f"{abs(100 * gain):.1f}% {'lower' if gain >= 0 else 'higher'} "
                     f"(target >= {100 * t['inconsistency_s1']:.0f}% lower; "
                     f"{no_t[1][0]:.3f} ± {no_t[2][0]:.3f} m -> {with_t[1][0]:.3f} ± "
                     f"{with_t[2][0]:.3f} m, {format_p(p)}, Welch): "
                     f"{judge_target(gain, t['inconsistency_s1'], p)}.")
    else:
        lines.append(f"- Temporal inconsistency at s=1: {NOT_MEASURED}.")
    best = best_member(outcome)
    top_n = max(cfg.member_numbers)
    teachers = outcome.teachers.get(top_n, [])
    best_list = [best[1]] if best else []
    for metric in (MIN_FDE_6, BRIER_MIN_FDE_6):
        target(f"{top_n}-member teachers vs the best member (chosen on val), {metric}",
               teachers, best_list, metric,
               t["ensemble_min_fde_6"] if metric == MIN_FDE_6 else 0.0, member_std[metric],
               paired_ok=True)
    for metric in (MIN_FDE_6, MIN_FDE_1, BRIER_MIN_FDE_6):
        target(f"Student (full MISC) vs the best member (chosen on val), {metric}", misc,
               best_list, metric, t["student_vs_best_member"], member_std[metric],
               paired_ok=True)
    ttc_note = f"{top_n} members, J={cfg.ttc_j}, as predictions"
    for metric in (MIN_FDE_6, MIN_FDE_1, BRIER_MIN_FDE_6):
        target(f"Student (full MISC) vs its teachers ({ttc_note}), {metric}", misc, teachers,
               metric, 0.0, paired_ok=True)
    lines += ["", "The paper's other qualitative claims, checked on minFDE6 (K=6) and minFDE1:",
              ""]
    lines += _qualitative(cfg, outcome)
    return lines


def _larger_is_better(text: str, letter: str,
                      groups: Sequence[tuple[int, Sequence[Mapping[str, Any]]]],
                      extra: str = "") -> str:
    """The claim line "the largest of ``letter`` beats the smallest" on minFDE6."""
    side, diff, se, p = direction(groups[-1][1], groups[0][1], MIN_FDE_6)
    return (f"- {text} (minFDE6 " + ", ".join(
        f"{letter}={k}: {metric_stats(v, MIN_FDE_6)[0]:.3f}" for k, v in groups)
        + f"; {letter}={groups[-1][0]} against {letter}={groups[0][0]}{extra}: difference "
        f"{diff:.3f} ± {se:.3f} SE, {format_p(p)}): "
        + (claim_verdict({"minFDE6": side}) if not math.isnan(p) else UNTESTED) + ".")


#: The verdict of a claim no test could be made for (a side with one run, or no spread).
UNTESTED = "**untested** (a side has one run or no spread: no test over seeds yet)"


def _qualitative(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    lines: list[str] = []

    def runs(recipe: str) -> list[dict[str, Any]]:
        return row_results(cfg, outcome, recipe)

    def claim(text: str, better: str, worse: str) -> None:
        new, ref = runs(better), runs(worse)
        if not new or not ref:
            lines.append(f"- {text}: {NOT_MEASURED}.")
            return
        parts, directions, tested = [], {}, False
        for metric, label in ((MIN_FDE_6, "minFDE6"), (MIN_FDE_1, "minFDE1")):
            side, diff, se, p = direction(new, ref, metric)
            directions[label] = side
            tested = tested or not math.isnan(p)
            m_new, m_ref = metric_stats(new, metric)[0], metric_stats(ref, metric)[0]
            parts.append(f"{label} {m_ref:.3f} -> {m_new:.3f} ({_rel(m_new, m_ref)}, "
                         f"difference {diff:.3f} ± {se:.3f} SE, {format_p(p)})")
        verdict = claim_verdict(directions) if tested else UNTESTED
        lines.append(f"- {text}: {', '.join(parts)}: {verdict}.")

    claim("Goal prediction helps (baseline -> + goal)", "t3-goal", "t3-baseline")
    claim("Refinement helps (+ goal -> + refinement)", "t3-goal-ref", "t3-goal")
    claim("Temporal consistency helps (+ refinement -> + temporal)", "t3-temporal",
          "t3-goal-ref")
    claim("Spatial consistency helps (+ temporal -> + spatial)", "t3-spatial", "t3-temporal")
    claim("TTC alone helps (+ refinement -> TTC alone)", "t3-ttc", "t3-goal-ref")
    claim("TTC on top of consistency helps (+ spatial -> full MISC)", "t3-misc", "t3-spatial")
    bb = cfg.other_backbone
    if bb:
        claim(f"Consistency as a plug-in on {bb}", f"t5-{bb}-consistency", f"t5-{bb}-base")
        claim(f"TTC as a plug-in on {bb}", f"t5-{bb}-ttc", f"t5-{bb}-base")
    t4 = {f"{m}/{s}": runs(f"t4-{m}-{s}") for m in cfg.matchings for s in cfg.similarities}
    planned = len(cfg.matchings) * len(cfg.similarities)
    t4 = {k: v for k, v in t4.items() if v}
    if len(t4) < 2:
        lines.append(f"- Table 4, paper's best is bidirectional/FDE: {NOT_MEASURED}.")
    else:
        means = {k: metric_stats(v, MIN_FDE_6)[0] for k, v in t4.items()}
        best = min(means, key=lambda k: means[k])
        spread = max(means.values()) - min(means.values())
        paper = "bidirectional/fde"
        if paper not in t4:
            verdict = NOT_MEASURED
        elif best == paper:
            second = min((k for k in means if k != paper), key=lambda k: means[k])
            side = direction(t4[paper], t4[second], MIN_FDE_6)[0]
            verdict = "**reproduces**" if side == "better" else \
                f"**within noise** (the best, not significantly better than {second})"
        else:
            side = direction(t4[paper], t4[best], MIN_FDE_6)[0]
            verdict = "**does not reproduce**" if side == "worse" else \
                f"**within noise** (not significantly worse than the best, {best})"
        lines.append(f"- Table 4, paper's best is bidirectional/FDE: the best here is {best} "
                     f"(minFDE6 {means[best]:.3f}; spread over the {len(t4)} of {planned} "
                     f"variants measured {spread:.3f} m, means over seeds): {verdict}.")
    js = [(j, runs(f"j{j}-ttc")) for j in sorted(cfg.teacher_numbers)]
    js = [(j, v) for j, v in js if v]
    if len(js) > 1:
        lines.append(_larger_is_better("More teacher targets are better", "J", js))
    ns = [(n, outcome.teachers[n]) for n in sorted(cfg.member_numbers) if outcome.teachers.get(n)]
    if len(ns) > 1:
        lines.append(_larger_is_better(
            "Larger ensembles give better teachers", "N", ns,
            f", over {len(ns[0][1])} and {len(ns[-1][1])} draws"))
    lines += ["", "Each claim compares the two rows' runs over seeds: a metric counts as "
              "better or worse only where Welch's two-sided t-test (Welch-Satterthwaite degrees "
              "of freedom) gives p < 0.05, otherwise it is within noise; the difference is "
              "shown with its standard error (sqrt(s_a^2/n_a + s_b^2/n_b))."]
    return lines
