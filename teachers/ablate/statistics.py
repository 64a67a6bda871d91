"""The study's statistics: means over seeds, Welch-type differences and the verdict rules.

Every function reads metric values (or results holding them) and returns numbers or the
words of a verdict; nothing here reads files. Lower metric values are better throughout
(minADE, minFDE, miss rate, brier-minFDE, inconsistency, all in metres or fractions).

A difference between two groups of runs (independent seeds) is ``ref mean - new mean`` with
the standard error ``sqrt(s_new^2 / n_new + s_ref^2 / n_ref)`` (``s``: sample standard
deviation); it counts only beyond twice that standard error.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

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
    return mean_std([float(r[subset][metric]) for r in results if metric in r.get(subset, {})])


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


def judge_target(gain: float, goal: float, diff: float, se: float) -> str:
    """The verdict on one of the issue's targets: met, and beyond twice the standard error.

    Args:
        gain: Measured relative improvement (:func:`improvement`).
        goal: The target's relative improvement.
        diff: The absolute difference behind ``gain`` (:func:`mean_difference`).
        se: Its standard error (0: single runs, no error bar).
    """
    if math.isnan(gain):
        return NOT_MEASURED
    if se > 0 and abs(diff) <= 2 * se:
        return "**within noise** (|difference| <= 2 SE)"
    if gain >= goal:
        return "**reproduces**" if se > 0 else "**reproduces** (single runs, no error bar)"
    return "**does not reproduce**"


def direction(new: Sequence[Mapping[str, Any]], ref: Sequence[Mapping[str, Any]],
              metric: str) -> tuple[str, float, float]:
    """``("better" | "worse" | "within noise", diff, se)`` of ``new`` against ``ref``.

    ``diff`` is ref mean - new mean (lower metric values are better); a side wins only beyond
    twice the standard error. With no spread at all (single runs) the sign decides.
    """
    diff, se = mean_difference(new, ref, metric)
    if math.isnan(diff) or (se > 0 and abs(diff) <= 2 * se) or diff == 0:
        return "within noise", diff, se
    return ("better" if diff > 0 else "worse"), diff, se


def claim_verdict(directions: Mapping[str, str]) -> str:
    """One claim's verdict from its per-metric directions (``better``/``worse``/noise).

    Every metric better beyond 2 SE: reproduces; some better and none worse: partly; none
    beyond 2 SE either way: within noise; some worse and none better: does not reproduce;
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
    return "**within noise** (|difference| <= 2 SE on every metric)"
