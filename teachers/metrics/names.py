"""The names under which every metric is recorded (``metrics.json``, ``result.json``, tables).

One constant per reported key, so that validation, ``teachers evaluate``, the HTML report and
the ablation read and write the same strings; :func:`min_ade_key` and its siblings build the key
of any ``k`` (the metrics of :func:`teachers.metrics.displacement.summarize`).
"""

from __future__ import annotations


def min_ade_key(k: int) -> str:
    """``min_ade_<k>``: mean over scenarios of the best of the top-``k`` modes' ADE, metres."""
    return f"min_ade_{k}"


def min_fde_key(k: int) -> str:
    """``min_fde_<k>``: mean over scenarios of the best of the top-``k`` modes' FDE, metres."""
    return f"min_fde_{k}"


def miss_rate_key(k: int) -> str:
    """``mr_<k>``: share of scenarios whose top-``k`` minFDE exceeds the miss threshold."""
    return f"mr_{k}"


def brier_min_fde_key(k: int) -> str:
    """``brier_min_fde_<k>``: minFDE of the top ``k`` plus ``(1 - p)^2`` of its best mode."""
    return f"brier_min_fde_{k}"


MIN_ADE_1 = min_ade_key(1)
MIN_FDE_1 = min_fde_key(1)
MR_1 = miss_rate_key(1)
MIN_ADE_6 = min_ade_key(6)
MIN_FDE_6 = min_fde_key(6)
MR_6 = miss_rate_key(6)
BRIER_MIN_FDE_6 = brier_min_fde_key(6)
#: ``brier_min_fde_6 - min_fde_6``: the brier term ``(1 - p)^2`` alone, averaged.
BRIER_MARGIN_6 = "brier_margin_6"
#: brier-minFDE6 with the mode probabilities tempered by the score temperature fitted on
#: another split (val; :mod:`teachers.metrics.temperature`, ``teachers evaluate
#: --calibrate-on``).
BRIER_MIN_FDE_6_CAL = "brier_min_fde_6_cal"
#: That temperature, unitless (< 1 sharpens the probabilities, > 1 flattens them).
SCORE_TEMPERATURE = "score_temperature"

#: Mean pairwise distance between the modes' end points, metres
#: (:func:`teachers.metrics.modes.mode_spread_m`).
MODE_SPREAD = "mode_spread_m"
#: ... its lateral part (agent frame ``y``), metres.
MODE_SPREAD_LATERAL = "mode_spread_lateral_m"

#: The columns of every metric table at K = 1 and K = 6: (key, label).
TABLE_COLUMNS: tuple[tuple[str, str], ...] = (
    (MIN_ADE_1, "minADE1"), (MIN_FDE_1, "minFDE1"), (MR_1, "MR1"),
    (MIN_ADE_6, "minADE6"), (MIN_FDE_6, "minFDE6"), (MR_6, "MR6"),
    (BRIER_MIN_FDE_6, "brier-minFDE6"), (BRIER_MARGIN_6, "brier\u2212minFDE6"),
)


def inconsistency_key(shift_steps: int) -> str:
    """``inconsistency_s<s>``: temporal inconsistency at a shift of ``s`` steps, metres."""
    return f"inconsistency_s{shift_steps}"


#: Waymo Open Motion's official mAP (:mod:`teachers.metrics.womd`): ``womd_map@3s`` is the mean
#: over the object types present (vehicle, pedestrian, cyclist) at that step, ``womd_map`` the
#: mean of those over the steps (the leaderboard's headline), ``womd_map_vehicle@3s`` one type.
WOMD_MAP = "womd_map"
#: ... soft mAP (later matching modes of an object ignored, not false positives).
WOMD_SOFT_MAP = "womd_soft_map"
#: ... miss rate with the speed-scaled lateral/longitudinal thresholds.
WOMD_MISS_RATE = "womd_mr"
#: ... overlap rate: share of objects whose most confident mode's box overlaps another object's
#: ground-truth box up to that step; only where the scenarios hold box sizes.
WOMD_OVERLAP_RATE = "womd_overlap_rate"
#: The official metrics :func:`womd_key` names, in report order.
WOMD_METRICS: tuple[str, ...] = (WOMD_SOFT_MAP, WOMD_MAP, WOMD_MISS_RATE, WOMD_OVERLAP_RATE)


def womd_key(metric: str, horizon_label: str | None = None, object_type: str | None = None
             ) -> str:
    """``womd_map``, ``womd_map@3s`` or ``womd_map_vehicle@3s`` for one of :data:`WOMD_METRICS`."""
    name = metric if object_type is None else f"{metric}_{object_type}"
    return name if horizon_label is None else f"{name}@{horizon_label}"
