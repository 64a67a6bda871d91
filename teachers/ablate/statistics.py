"""The study's statistics: means over seeds, Welch-type differences and the verdict rules.

Every function reads metric values (or results holding them) and returns numbers or the
words of a verdict; nothing here reads files. Lower metric values are better throughout
(minADE, minFDE, miss rate, brier-minFDE, inconsistency, all in metres or fractions).

A difference between two groups of runs (independent seeds) is ``ref mean - new mean`` with
the standard error ``sqrt(s_new^2 / n_new + s_ref^2 / n_ref)`` (``s``: sample standard
deviation); it counts as better or worse only where Welch's two-sided t-test (Welch-
Satterthwaite degrees of freedom) gives p < 0.05, otherwise it is within noise. Models
evaluated on the same windows are compared paired (:func:`paired_bootstrap_test`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy import stats

from teachers.metrics.paired import ALPHA, format_p, paired_bootstrap_test

#: The verdict of a comparison one of whose sides has no finished run.
NOT_MEASURED = "**not measured** (runs missing)"


def mean_std(values: Sequence[float]) -> tuple[float, float, int]:
    """Mean, sample standard deviation (``ddof=1``) and count of ``values``.

    Args:
        values: ``[n]`` one value per run (seed, draw, member).

    Returns:
        ``(mean, std, n)``; ``std`` is 0 for one value, and ``(nan, nan, 0)`` for none.
    """
    if not values:
        return math.nan, math.nan, 0
    return float(np.mean(values)), float(np.std(values, ddof=1)) if len(values) > 1 else 0.0, \
        len(values)


def metric_stats(results: Sequence[Mapping[str, Any]], metric: str,
                 subset: str = "metrics") -> tuple[float, float, int]:
    """:func:`mean_std` of ``metric`` over the results that have it.

    Args:
        results: Result records, each with a ``subset`` mapping of metric -> value.
        metric: The metric key (``teachers.metrics.names``).
        subset: Which metrics of a result: ``"metrics"`` (every window of the report split)
            or ``"intersection"`` (the intersection windows alone).
    """
    return mean_std(metric_values(results, metric, subset))


def metric_values(results: Sequence[Mapping[str, Any]], metric: str,
                  subset: str = "metrics") -> list[float]:
    """``metric`` of every result that has it (see :func:`metric_stats`)."""
    return [float(r[subset][metric]) for r in results if metric in r.get(subset, {})]


def relative_change_pct(value: float, ref: float) -> float:
    """``100 (value - ref) / ref``, percent (negative is better); NaN if either is NaN or ref 0."""
    if math.isnan(value) or math.isnan(ref) or ref == 0:
        return math.nan
    return 100.0 * (value - ref) / ref


def improvement(value: float, ref: float) -> float:
    """The relative improvement ``(ref - value) / ref`` (lower is better); NaN if undefined."""
    return (ref - value) / ref if ref and not (math.isnan(value) or math.isnan(ref)) \
        else math.nan


def mean_difference(new: Sequence[Mapping[str, Any]], ref: Sequence[Mapping[str, Any]],
                    metric: str, ref_std: float | None = None) -> tuple[float, float]:
    """``(ref mean - new mean, its standard error)`` of ``metric`` (lower values are better).

    The standard error is ``sqrt(s_new^2 / n_new + s_ref^2 / n_ref)``; a single reference run
    takes ``ref_std`` (the seed spread of its kind, e.g. over the members) as its std when
    given, else counts as 0 (and the verdict says how many runs it rests on).
    """
    m_new, s_new, n_new = metric_stats(new, metric)
    m_ref, s_ref, n_ref = metric_stats(ref, metric)
    if n_ref == 1 and ref_std is not None:
        s_ref = ref_std
    se = math.sqrt((s_new ** 2 / n_new if n_new else 0.0) + (s_ref ** 2 / n_ref if n_ref else 0.0))
    return m_ref - m_new, se


def welch_test(new_values: Sequence[float], ref_values: Sequence[float]
               ) -> tuple[float, float]:
    """Welch's two-sided t-test of two independent samples: ``(p, dof)``.

    Degrees of freedom by Welch-Satterthwaite. NaN and NaN where a side has fewer than two
    values or neither varies (no test is possible: single runs, identical seeds).
    """
    a = np.asarray(new_values, np.float64)
    b = np.asarray(ref_values, np.float64)
    if len(a) < 2 or len(b) < 2:
        return math.nan, math.nan
    return _welch(float(a.mean()), float(a.std(ddof=1)), len(a), float(b.mean()),
                  float(b.std(ddof=1)), len(b))


def _welch(mean_a: float, std_a: float, n_a: int, mean_b: float, std_b: float, n_b: int
           ) -> tuple[float, float]:
    va, vb = std_a ** 2 / n_a, std_b ** 2 / n_b
    if va + vb == 0.0:
        return math.nan, math.nan
    dof = (va + vb) ** 2 / (va ** 2 / (n_a - 1) + vb ** 2 / (n_b - 1))
    return float(2.0 * stats.t.sf(abs(mean_a - mean_b) / math.sqrt(va + vb), dof)), float(dof)


def welch_p_from_stats(mean_a: float, std_a: float, n_a: int, mean_b: float, std_b: float,
                       n_b: int) -> float:
    """Welch's two-sided p from means, sample standard deviations and counts (NaN: no test)."""
    if n_a < 2 or n_b < 2 or any(math.isnan(v) for v in (mean_a, std_a, mean_b, std_b)):
        return math.nan
    return _welch(mean_a, std_a, n_a, mean_b, std_b, n_b)[0]


def paired_windows_test(new: Sequence[Mapping[str, Any]], ref: Sequence[Mapping[str, Any]],
                        metric: str, resamples: int = 10_000, seed: int = 0
                        ) -> tuple[float, float, int] | None:
    """Paired bootstrap of ``metric`` over the same windows: ``(ref - new, p, windows)``.

    Each side's per-window errors (``result["windows"][metric]``) are averaged over its
    results (seeds, draws) first. None where a side lacks them or the window counts differ
    (then only :func:`welch_test` applies).
    """
    sides = []
    for rows in (new, ref):
        arrays = [np.asarray(r.get("windows", {}).get(metric, ()), np.float64) for r in rows]
        if not arrays or any(a.size == 0 or a.shape != arrays[0].shape for a in arrays):
            return None
        sides.append(np.mean(arrays, axis=0))
    if sides[0].shape != sides[1].shape:
        return None
    diff, p = paired_bootstrap_test(sides[0], sides[1], resamples, seed)
    return diff, p, int(sides[0].size)


def judge_target(gain: float, goal: float, p: float) -> str:
    """The verdict on one of the issue's targets: met, and significant (p < :data:`ALPHA`).

    Args:
        gain: Measured relative improvement (:func:`improvement`).
        goal: The target's relative improvement.
        p: Two-sided p-value of the difference behind ``gain`` (NaN: no test possible).
    """
    if math.isnan(gain):
        return NOT_MEASURED
    if math.isnan(p):
        return ("**met on the means, untested**" if gain >= goal else
                "**not met on the means, untested**") + " (one run or no spread on a side)"
    if p >= ALPHA:
        return f"**within noise** ({format_p(p)})"
    return "**reproduces**" if gain >= goal else "**does not reproduce**"


def direction(new: Sequence[Mapping[str, Any]], ref: Sequence[Mapping[str, Any]],
              metric: str) -> tuple[str, float, float, float]:
    """``("better" | "worse" | "within noise", diff, se, p)`` of ``new`` against ``ref``.

    ``diff`` is ref mean - new mean (lower metric values are better); a side wins only where
    Welch's two-sided test over the runs (seeds) gives p < :data:`ALPHA`. Without a test
    (single runs, no spread) it is within noise.
    """
    diff, se = mean_difference(new, ref, metric)
    p, _ = welch_test(metric_values(new, metric), metric_values(ref, metric))
    if math.isnan(diff) or math.isnan(p) or p >= ALPHA:
        return "within noise", diff, se, p
    return ("better" if diff > 0 else "worse"), diff, se, p


def claim_verdict(directions: Mapping[str, str]) -> str:
    """One claim's verdict from its per-metric directions (``better``/``worse``/noise).

    Every metric better (p < 0.05): reproduces; some better and none worse: partly; none
    significant either way: within noise; some worse and none better: does not reproduce;
    better on some and worse on others: mixed.
    """
    better = [m for m, d in directions.items() if d == "better"]
    worse = [m for m, d in directions.items() if d == "worse"]
    if better and worse:
        return f"**mixed** (better on {', '.join(better)}, worse on {', '.join(worse)})"
    if better:
        return "**reproduces**" if len(better) == len(directions) else \
            f"**partly** (better on {', '.join(better)} only; the rest within noise)"
    if worse:
        return f"**does not reproduce** (worse on {', '.join(worse)})"
    return "**within noise** (p >= 0.05 on every metric)"


#: How :func:`compare_runs` tested a difference.
WELCH, PAIRED, NO_TEST = "Welch", "paired bootstrap", "no test"


def compare_runs(new: Sequence[Mapping[str, Any]], ref: Sequence[Mapping[str, Any]],
                 metric: str, subset: str = "metrics", resamples: int = 10_000
                 ) -> tuple[float, float, str, float]:
    """One comparison of the report: ``(relative change %, p, test, dof or windows)``.

    Separately trained models with at least two runs on each side (seeds) are compared by
    Welch's two-sided t-test; otherwise (a single model on a side: the best member, the
    ensemble, a trivial baseline) by the seeded paired bootstrap over the same windows, each
    side's per-window errors averaged over its runs (:func:`paired_windows_test`; every window
    only, ``subset="metrics"``). Where neither applies: NaN and :data:`NO_TEST`.

    Args:
        new: Results of the row.
        ref: Results it is compared with.
        metric: Metric key (lower is better).
        subset: Which metrics of a result (``"metrics"``: every window).
        resamples: Bootstrap resamples.

    Returns:
        ``100 * (new - ref) / ref`` of the means (negative: better), the two-sided p, the
        test's name and its degrees of freedom (Welch) or window count (paired).
    """
    m_new = metric_stats(new, metric, subset)[0]
    m_ref = metric_stats(ref, metric, subset)[0]
    change = relative_change_pct(m_new, m_ref)
    if len(new) >= 2 and len(ref) >= 2:
        p, dof = welch_test(metric_values(new, metric, subset), metric_values(ref, metric, subset))
        return change, p, (WELCH if not math.isnan(p) else NO_TEST), dof
    if subset == "metrics":
        paired = paired_windows_test(new, ref, metric, resamples)
        if paired is not None:
            return change, paired[1], PAIRED, float(paired[2])
    return change, math.nan, NO_TEST, math.nan


def change_with_p(change_pct: float, p: float) -> str:
    """A table cell: ``-17.0% (p < 0.001)``, ``+1.2% (p = 0.31)``, ``—`` without a change."""
    if math.isnan(change_pct):
        return "—"
    return f"{change_pct:+.1f}%" + ("" if math.isnan(p) else f" ({format_p(p)})")


def side_of(change_pct: float, p: float) -> str:
    """``better`` / ``worse`` (p < :data:`ALPHA`) or ``within noise`` of a change."""
    if math.isnan(change_pct) or math.isnan(p) or p >= ALPHA:
        return "within noise"
    return "better" if change_pct < 0 else "worse"
