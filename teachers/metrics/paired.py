"""Paired comparisons of the rows of one evaluation: who beats whom, over the same windows.

A table of means cannot say "A beats B": every window is scored by both, so the test is paired
over windows (a seeded bootstrap of the per-window differences,
:func:`paired_bootstrap_test`). Two comparisons a reader of a
teacher-target report asks for:

* each learned row against constant velocity on minFDE1 (has it learned anything?);
* the student (and the ensemble's targets) against the best member on minFDE6 and
  brier-minFDE6, where the best member is the one with the lowest validation value of the
  members' selection metric, as recorded in their checkpoints: chosen before the evaluated
  windows are looked at;
* the student (and the ensemble's targets) against the constant-velocity fan, the trivial
  K = 6 row, on minFDE6 and brier-minFDE6.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from teachers.metrics.names import BRIER_MIN_FDE_6, MIN_FDE_1, MIN_FDE_6

__all__ = ["ALPHA", "PairedComparison", "best_member", "compare_rows", "format_p",
           "paired_bootstrap_test", "paired_markdown"]

#: Two-sided significance level of every "better" or "worse".
ALPHA = 0.05


def paired_bootstrap_test(new_errors: np.ndarray, ref_errors: np.ndarray,
                          resamples: int = 10_000, seed: int = 0) -> tuple[float, float]:
    """Seeded paired bootstrap over windows: ``(mean difference ref - new, two-sided p)``.

    Args:
        new_errors: ``[S]`` per-window errors of one model (e.g. FDE of its best mode), metres.
        ref_errors: ``[S]`` the other model's errors on the same windows.
        resamples: Bootstrap resamples (>= 10,000 for a reported p).
        seed: Seed of the resampling.

    Returns:
        The observed mean of ``ref - new`` and the p-value of "no difference": twice the share
        of resampled means on the far side of zero from the observed one (at most 1; one
        resample's worth at the least, ``1 / (resamples + 1)``).
    """
    diff = np.asarray(ref_errors, np.float64) - np.asarray(new_errors, np.float64)
    if diff.ndim != 1 or diff.size == 0:
        raise ValueError(f"paired_bootstrap_test: expected two [S] arrays, got {diff.shape}")
    observed = float(diff.mean())
    if np.all(diff == diff[0]):
        return observed, (1.0 if observed == 0 else 1.0 / (resamples + 1))
    rng = np.random.default_rng(seed)
    means = np.empty(resamples)
    for start in range(0, resamples, 1000):
        stop = min(start + 1000, resamples)
        idx = rng.integers(0, diff.size, (stop - start, diff.size))
        means[start:stop] = diff[idx].mean(axis=1)
    far = np.mean(means <= 0.0) if observed > 0 else np.mean(means >= 0.0)
    return observed, float(min(1.0, max(2.0 * far, 1.0 / (resamples + 1))))



def format_p(p: float) -> str:
    """``p = 0.012``, ``p < 0.001``, or ``no test`` (NaN)."""
    if math.isnan(p):
        return "no test"
    return "p < 0.001" if p < 0.001 else f"p = {p:.3f}"




@dataclass(frozen=True)
class PairedComparison:
    """One row against another on one metric, over the same windows.

    Attributes:
        row: The row tested.
        against: The row it is tested against.
        metric: Per-window error compared (metres).
        difference_m: Mean of ``row - against`` (negative: ``row`` is better).
        p: Two-sided p of "no difference" (paired bootstrap over windows).
        windows: Windows compared.
    """

    row: str
    against: str
    metric: str
    difference_m: float
    p: float
    windows: int

    @property
    def verdict(self) -> str:
        """``better``, ``worse`` (for ``row``, at p < ALPHA) or ``within noise``."""
        if self.p >= ALPHA:
            return "within noise"
        return "better" if self.difference_m < 0 else "worse"

    def to_dict(self) -> dict[str, object]:
        """Plain data for ``metrics.json``."""
        return {"row": self.row, "against": self.against, "metric": self.metric,
                "difference_m": self.difference_m, "p": self.p, "windows": self.windows,
                "verdict": self.verdict}


def best_member(val_scores: Mapping[str, tuple[str, float | None]]) -> str | None:
    """The member with the lowest validation score, or None where they cannot be ranked.

    Args:
        val_scores: Member row -> (selection metric, its best validation value), as each
            member's checkpoint records them.

    Returns:
        The member's row, None when there is none, a value is missing or not finite, or the
        members were selected on different metrics. Ties go to the first in order.
    """
    if not val_scores:
        return None
    metrics = {metric for metric, _ in val_scores.values()}
    values = [value for _, value in val_scores.values()]
    if len(metrics) != 1 or any(v is None or not np.isfinite(v) for v in values):
        return None
    names = list(val_scores)
    return names[int(np.argmin(np.asarray(values, np.float64)))]


def compare_rows(windows: Mapping[str, Mapping[str, np.ndarray]], cv_row: str | None,
                 learned: Sequence[str], best: str | None, students: Sequence[str],
                 resamples: int = 10_000, seed: int = 0,
                 student_metrics: Sequence[str] = (MIN_FDE_6, BRIER_MIN_FDE_6),
                 fan_row: str | None = None) -> list[PairedComparison]:
    """The comparisons above, for the rows that have the per-window errors they need.

    Args:
        windows: Row -> metric -> ``[S]`` per-window errors, metres, every row on the same
            S windows in the same order.
        cv_row: The constant-velocity row (minFDE1 only), or None.
        learned: Rows to test against ``cv_row`` on minFDE1.
        best: The best member's row, or None.
        students: Rows to test against ``best`` on minFDE6 and brier-minFDE6.
        resamples: Bootstrap resamples.
        seed: Bootstrap seed.
        student_metrics: The metrics ``students`` are tested on against ``best``.
        fan_row: The constant-velocity fan (the trivial K = 6 row), or None: ``students``
            are also tested against it on minFDE6 and brier-minFDE6.

    Returns:
        One comparison per (row, reference, metric) that both rows carry.

    Raises:
        ValueError: Two rows' errors on one metric cover different numbers of windows.
    """
    pairs = [(row, cv_row, MIN_FDE_1) for row in learned if cv_row is not None]
    pairs += [(row, best, metric) for row in students if best is not None and row != best
              for metric in student_metrics]
    pairs += [(row, fan_row, metric) for row in students if fan_row is not None
              for metric in (MIN_FDE_6, BRIER_MIN_FDE_6)]
    out = []
    for row, ref, metric in pairs:
        assert ref is not None
        new, old = windows.get(row, {}).get(metric), windows.get(ref, {}).get(metric)
        if new is None or old is None:
            continue
        if new.shape != old.shape:
            raise ValueError(f"compare_rows: {row} has {new.shape[0]} windows of {metric}, "
                             f"{ref} {old.shape[0]}")
        ref_minus_new, p = paired_bootstrap_test(new, old, resamples, seed)
        out.append(PairedComparison(row, ref, metric, -ref_minus_new, p, int(new.shape[0])))
    return out


def paired_markdown(comparisons: Sequence[PairedComparison], best_note: str = "") -> str:
    """The comparisons as a Markdown table (empty string for none)."""
    if not comparisons:
        return ""
    windows = comparisons[0].windows
    lines = ["", f"Paired over the same {windows} windows (seeded bootstrap of the per-window "
                 f"differences; difference = row - against, metres){best_note}:", "",
             "| row | against | metric | difference | p | verdict |", "|---|---|---|---|---|---|"]
    for c in comparisons:
        lines.append(f"| {c.row} | {c.against} | {c.metric} | {c.difference_m:+.3f} | "
                     f"{format_p(c.p)} | {c.verdict} |")
    return "\n".join(lines) + "\n"
