"""The forecaster study's targets as verdicts, and the paper's Table 3 effects beside ours.

The targets (on the report split, every window, p < 0.05 by the tests of
:func:`~teachers.ablate.statistics.compare_runs`: Welch over seeds between trained rows, the
paired bootstrap over the same windows where a side is one model):

- every learned row (the study's tables and the outside rows) beats constant velocity at
  minFDE1;
- the best MISC row, chosen on val by minFDE6, beats the MLP outside row at minFDE6;
- the largest ensemble's teacher targets beat its best member (chosen on val) on minFDE6 and
  brier-minFDE6;
- the TTC student ("TTC alone") beats the same recipe without teacher targets ("+ refinement")
  on minFDE6 and brier-minFDE6, and its minFDE6 is within ``student_vs_ensemble_max`` of the
  largest ensemble's;
- temporal consistency ("+ temporal" against "+ refinement") cuts the inconsistency at s = 1
  by ``inconsistency_s1`` or more with minFDE6 no worse.

The verdict lines only read finished results (:class:`~teachers.ablate.results.Outcome`);
a target whose rows are missing says so.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from teachers.ablate.config import AblationConfig
from teachers.ablate.jobs import CV_BASELINE
from teachers.ablate.plan import tables
from teachers.ablate.results import (
    Outcome,
    best_member,
    cv_inconsistency,
    on_split,
    row_results,
)
from teachers.ablate.statistics import (
    NOT_MEASURED,
    change_with_p,
    compare_runs,
    format_p,
    metric_stats,
    relative_change_pct,
    side_of,
    welch_test,
)
from teachers.metrics.names import BRIER_MIN_FDE_6, BRIER_MIN_FDE_6_CAL, MIN_FDE_1, MIN_FDE_6

#: The paper's Table 3 (Argoverse 1 val, TPCN backbone): recipe -> (minFDE1, minFDE6), metres.
PAPER_TABLE3: dict[str, tuple[float, float]] = {
    "t3-baseline": (2.95, 1.15), "t3-goal": (2.91, 1.10), "t3-goal-ref": (2.89, 1.07),
    "t3-temporal": (2.70, 0.981), "t3-spatial": (2.67, 0.954), "t3-ttc": (2.77, 1.01),
    "t3-misc": (2.60, 0.929)}
#: The row a MISC row's constant-velocity comparison names (the one-mode baseline).
CONSTANT_VELOCITY = CV_BASELINE
_METRIC_LABEL = {MIN_FDE_1: "minFDE1", MIN_FDE_6: "minFDE6", BRIER_MIN_FDE_6: "brier-minFDE6",
                 BRIER_MIN_FDE_6_CAL: "brier-minFDE6 tempered on val"}

Results = Sequence[Mapping[str, Any]]


def _mean(results: Results, metric: str, subset: str = "metrics") -> float:
    return metric_stats(results, metric, subset)[0]


def _comparison(new: Results, ref: Results, metric: str) -> tuple[str, str]:
    """``(side, text)`` of one comparison: better / worse / within noise, and its numbers."""
    change, p, test, _ = compare_runs(new, ref, metric)
    side = side_of(change, p)
    text = (f"{_METRIC_LABEL[metric]} {_mean(ref, metric):.3f} -> {_mean(new, metric):.3f} "
            f"({change_with_p(change, p)}, {test}, n={len(new)} vs {len(ref)})")
    return side, text


def _verdict(ok: bool, tested: bool) -> str:
    if not tested:
        return "**untested** (a side has one run or no spread)"
    return "**met**" if ok else "**not met**"


def learned_rows(cfg: AblationConfig, outcome: Outcome) -> list[tuple[str, list[dict[str, Any]]]]:
    """Every learned row with results on the report split: the study's tables, then outside rows."""
    rows: list[tuple[str, list[dict[str, Any]]]] = []
    seen: set[tuple[int, ...]] = set()  # a run shared by two rows (J=6 is TTC alone) counts once
    for title in ("table3", "table4", "tableJ", "table5"):
        for row in tables(cfg)[title]:
            results = row_results(cfg, outcome, row.recipe)
            key = tuple(id(r) for r in results)
            if results and key not in seen:
                seen.add(key)
                rows.append((row.label, results))
    for label, found in outcome.outside.items():
        results = [r for r in (on_split(x, cfg.report_split) for x in found) if r is not None]
        if results:
            rows.append((f"{label} (outside)", results))
    return rows


def misc_rows(cfg: AblationConfig, outcome: Outcome) -> list[tuple[str, list[dict[str, Any]]]]:
    """The study's own rows (Tables 3, 4, J) with results, by label."""
    rows = []
    for title in ("table3", "table4", "tableJ"):
        for row in tables(cfg)[title]:
            results = row_results(cfg, outcome, row.recipe)
            if results:
                rows.append((f"{row.label} ({title.replace('table', 'Table ')})", results))
    return rows


def best_on_val(rows: Sequence[tuple[str, Results]], metric: str) -> tuple[str, Results] | None:
    """The row with the lowest mean val ``metric`` over its seeds (None without rows)."""
    scored = [(_mean(results, metric, "val_metrics"), label, results)
              for label, results in rows]
    scored = [s for s in scored if not math.isnan(s[0])]
    if not scored:
        return None
    best = min(scored, key=lambda s: s[0])
    return best[1], best[2]


def _beats_cv(cfg: AblationConfig, outcome: Outcome) -> str:
    head = "Every learned row beats constant velocity at minFDE1"
    cv = outcome.baselines.get(CONSTANT_VELOCITY)
    rows = learned_rows(cfg, outcome)
    if cv is None or not rows:
        return f"- {head}: {NOT_MEASURED}."
    losers, tested = [], True
    for label, results in rows:
        change, p, test, _ = compare_runs(results, (cv,), MIN_FDE_1)
        tested = tested and not math.isnan(p)
        if side_of(change, p) != "better":
            losers.append(f"{label} {change_with_p(change, p)}")
    ref = float(cv["metrics"][MIN_FDE_1])
    detail = (f"{len(rows) - len(losers)} of {len(rows)} rows beat it ({ref:.3f} m, paired "
              "bootstrap over the same windows)")
    if losers:
        detail += "; not better: " + "; ".join(losers)
    return f"- {head}: {detail}: {_verdict(not losers, tested)}."


def _beats_mlp(cfg: AblationConfig, outcome: Outcome) -> str:
    head = "The best MISC row (chosen on val by minFDE6) beats the MLP at minFDE6"
    mlp = [(label, results) for label, results in learned_rows(cfg, outcome)
           if label.endswith("(outside)")]
    best = best_on_val(misc_rows(cfg, outcome), MIN_FDE_6)
    if not mlp or best is None:
        return f"- {head}: {NOT_MEASURED}."
    label, results = best
    parts, ok = [], True
    for name, ref in mlp:
        side, text = _comparison(results, ref, MIN_FDE_6)
        ok = ok and side == "better"
        parts.append(f"against {name}: {text}, {side}")
    return f"- {head}: {label}; " + "; ".join(parts) + f": {_verdict(ok, True)}."


def _teachers_beat_best(cfg: AblationConfig, outcome: Outcome) -> str:
    top_n = max(cfg.member_numbers)
    head = f"The {top_n}-member teachers beat their best member (chosen on val), paired"
    teachers = outcome.teachers.get(top_n, [])
    best = best_member(outcome)
    if not teachers or best is None:
        return f"- {head}: {NOT_MEASURED}."
    sides, parts = [], []
    for metric in (MIN_FDE_6, BRIER_MIN_FDE_6):
        side, text = _comparison(teachers, [best[1]], metric)
        sides.append(side)
        parts.append(f"{text}, {side}")
    return (f"- {head} ({best[0]}, J={cfg.ttc_j}): " + "; ".join(parts)
            + f": {_verdict(all(s == 'better' for s in sides), True)}.")


def _student_targets(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    head = "The TTC student (TTC alone) beats the same recipe without teacher targets"
    student = row_results(cfg, outcome, "t3-ttc")
    plain = row_results(cfg, outcome, "t3-goal-ref")
    lines = []
    if not student or not plain:
        lines.append(f"- {head}: {NOT_MEASURED}.")
    else:
        sides, parts = [], []
        for metric in (MIN_FDE_6, BRIER_MIN_FDE_6):
            side, text = _comparison(student, plain, metric)
            sides.append(side)
            parts.append(f"{text}, {side}")
        lines.append(f"- {head} (+ refinement): " + "; ".join(parts)
                     + f": {_verdict(all(s == 'better' for s in sides), True)}.")
        if all(BRIER_MIN_FDE_6_CAL in r["metrics"] for r in (*student, *plain)):
            side, text = _comparison(student, plain, BRIER_MIN_FDE_6_CAL)
            lines.append(f"  - The same with each model's score temperature fitted on val "
                         f"(not part of the target): {text}, {side}.")
    top_n = max(cfg.member_numbers)
    limit = cfg.targets["student_vs_ensemble_max"]
    head = (f"The TTC student's minFDE6 is within {100 * limit:.0f}% of the {top_n}-member "
            "ensemble's")
    teachers = outcome.teachers.get(top_n, [])
    if not student or not teachers:
        lines.append(f"- {head}: {NOT_MEASURED}.")
        return lines
    change = relative_change_pct(_mean(student, MIN_FDE_6), _mean(teachers, MIN_FDE_6))
    _, text = _comparison(student, teachers, MIN_FDE_6)
    lines.append(f"- {head}: {text}; {change:+.1f}% against the limit +{100 * limit:.0f}%: "
                 + ("**met**" if change <= 100 * limit else "**not met**") + ".")
    return lines


def _temporal_target(cfg: AblationConfig, outcome: Outcome) -> str:
    goal = cfg.targets["inconsistency_s1"]
    head = (f"Temporal consistency (+ temporal against + refinement) cuts the inconsistency at "
            f"s=1 by >= {100 * goal:.0f}% with minFDE6 no worse")
    with_t = row_results(cfg, outcome, "t3-temporal")
    no_t = row_results(cfg, outcome, "t3-goal-ref")
    a = [float(r["inconsistency"]["1"]) for r in with_t if "1" in r.get("inconsistency", {})]
    b = [float(r["inconsistency"]["1"]) for r in no_t if "1" in r.get("inconsistency", {})]
    if not a or not b:
        return f"- {head}: {NOT_MEASURED}."
    mean_a, mean_b = sum(a) / len(a), sum(b) / len(b)
    cut = -relative_change_pct(mean_a, mean_b)
    p, _ = welch_test(a, b)
    fde_side, fde_text = _comparison(with_t, no_t, MIN_FDE_6)
    ok = cut >= 100 * goal and not math.isnan(p) and p < 0.05 and fde_side != "worse"
    cv = cv_inconsistency(outcome).get(1)
    beside = f" (constant velocity: {cv:.3f} m)" if cv is not None else ""
    return (f"- {head}: inconsistency {mean_b:.3f} -> {mean_a:.3f} m{beside}, a {cut:.1f}% "
            f"cut ({format_p(p)}, Welch, n={len(a)} vs {len(b)}); {fde_text}, {fde_side}: "
            f"{_verdict(ok, not math.isnan(p))}.")


def paper_beside_ours(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    """Table 3's rows against its baseline: the paper's change beside ours (with p)."""
    base = row_results(cfg, outcome, "t3-baseline")
    lines = ["| Table 3 row | paper minFDE1 | ours minFDE1 | paper minFDE6 | ours minFDE6 |",
             "|---|---|---|---|---|"]
    ref_paper = PAPER_TABLE3["t3-baseline"]
    for row in tables(cfg)["table3"][1:]:
        paper = PAPER_TABLE3.get(row.recipe)
        ours = row_results(cfg, outcome, row.recipe)
        cells = []
        for i, metric in enumerate((MIN_FDE_1, MIN_FDE_6)):
            cells.append(f"{relative_change_pct(paper[i], ref_paper[i]):+.1f}%"
                         if paper else "—")
            if ours and base:
                change, p, _, _ = compare_runs(ours, base, metric)
                cells.append(change_with_p(change, p))
            else:
                cells.append("not measured")
        lines.append(f"| {row.label} | " + " | ".join(cells) + " |")
    return lines


def forecaster_targets(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    """The section's lines: one verdict per target, then the paper's effects beside ours."""
    split = cfg.report_split
    lines = [f"On the {split} split, every window. A row beats another only where the "
             "difference is significant (p < 0.05: Welch's two-sided t-test over seeds "
             "between trained rows, the paired bootstrap over the same windows where a side "
             "is one model, such as constant velocity, the best member or the teachers).", "",
             _beats_cv(cfg, outcome), _beats_mlp(cfg, outcome),
             _teachers_beat_best(cfg, outcome), *_student_targets(cfg, outcome),
             _temporal_target(cfg, outcome), "",
             f"The paper's Table 3 effects (Argoverse 1 val, TPCN) beside ours ({split}), each "
             "row's change against the baseline row (negative: lower error):", "",
             *paper_beside_ours(cfg, outcome)]
    return lines
