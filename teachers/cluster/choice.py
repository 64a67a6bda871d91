"""Which aggregation of the ensemble to keep, from the val metrics of the targets it made.

The teachers are judged as predictions (``teachers evaluate --targets``, one row per
aggregation: ``kmeans``, ``nms``, ...). On WOMD the rule is the official mAP, higher is
better: it rewards confidences that rank the right target first, which minFDE does not see
(a published WOMD ensemble distillation whose NMS aggregation raised mAP
while its minFDE got worse), so minFDE alone can pick the wrong aggregation. Elsewhere
(no mAP) it is brier-minFDE6, lower is better: minFDE6 plus the cost of the confidence given
to the best target.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from teachers.errors import MetricInputError
from teachers.metrics.names import BRIER_MIN_FDE_6, WOMD_MAP

__all__ = ["AggregationChoice", "choose_aggregation"]


@dataclass(frozen=True)
class AggregationChoice:
    """The aggregation chosen and why.

    Attributes:
        name: Its row name.
        metric: The metric it was chosen by (``womd_map`` or ``brier_min_fde_6``).
        value: Its value of that metric.
        higher_is_better: Whether the metric was maximised.
    """

    name: str
    metric: str
    value: float
    higher_is_better: bool


def choose_aggregation(rows: Mapping[str, Mapping[str, float]]) -> AggregationChoice:
    """The row with the best val mAP where every row has one, else the best brier-minFDE6.

    Args:
        rows: Row name -> its metrics (``metrics.json``'s ``rows``), one row per aggregation.

    Returns:
        The chosen row; ties go to the first row in order.

    Raises:
        MetricInputError: No rows, or a row without the metric the rule needs.
    """
    if not rows:
        raise MetricInputError("no aggregation rows to choose from")
    higher = all(WOMD_MAP in row for row in rows.values())
    metric = WOMD_MAP if higher else BRIER_MIN_FDE_6
    lacking = [name for name, row in rows.items() if metric not in row]
    if lacking:
        raise MetricInputError(f"rows {lacking} have no {metric!r}: expected every row to "
                               f"carry it (got {sorted(next(iter(rows.values())))[:6]} ...)")
    best = None
    for name, row in rows.items():
        value = float(row[metric])
        if best is None or (value > best.value if higher else value < best.value):
            best = AggregationChoice(name, metric, value, higher)
    assert best is not None
    return best
