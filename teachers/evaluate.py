"""Evaluation of a forecaster on a scenario shard set: displacement metrics and consistency.

Thin plumbing: predictions come from the model in batches, the numbers from the pure metric
functions of :mod:`teachers.metrics`. Reported (Argoverse conventions):

* ``min_ade_1``, ``min_fde_1``, ``mr_1``: the most probable mode;
* ``min_ade_6``, ``min_fde_6``, ``mr_6``: the best of the top six modes (miss: FDE > 2 m);
* ``brier_min_fde_6``: the official rule (top six renormalised, lowest-FDE mode plus (1-p)^2);
* ``inconsistency_s{S}``: average L2 (m) between overlapping waypoints of the predictions for
  the reference window and the window shifted by s frames, per matched mode (paper Fig. 4).

The whole-future metrics are at the models' horizon T; ``metrics.json`` records it as
``horizon_steps`` and, at the scenarios' ``sample_rate_hz``, ``horizon_s`` (30 steps at 10 Hz:
3 s), and ``metrics.md`` opens with it (``Horizon 3 s (30 steps at 10 Hz) ...``); metrics at
other horizons are keyed in seconds (``min_fde_6@5s``). The keys themselves name no horizon,
so that a key means the same on every dataset.

With ``--calibrate-on VAL`` each checkpoint's row also has ``brier_min_fde_6_cal``: its
mode probabilities tempered by the score temperature fitted on the VAL shards
(:mod:`teachers.metrics.temperature`; ``score_temperature``), which moves only the brier term.

On an all-WOMD shard set also Waymo Open Motion's official ``womd_soft_map``, ``womd_map``,
``womd_mr`` (speed-scaled lateral/longitudinal miss) and, where every scenario holds box sizes
(WOMD imports since 2026-12-24), ``womd_overlap_rate`` at 3, 5 and 8 s, per object type and
averaged (:func:`womd_official_metrics`, the math in :mod:`teachers.metrics.womd`).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from teachers.data.formats.paths import refuse_overlap
from teachers.data.formats.scenario import Scenario
from teachers.data.formats.shards import atomic_write_bytes, atomic_write_json
from teachers.data.view.dataset import FeatureStore, build_feature_store
from teachers.data.view.features import FeatureConfig, rotation_matrix, to_source
from teachers.errors import NoFutureError
from teachers.metrics import scoring
from teachers.metrics.consistency import temporal_inconsistency
from teachers.metrics.displacement import fde as fde_m
from teachers.metrics.displacement import per_window_errors, reported_top_ks
from teachers.metrics.horizons import (
    horizon_caption,
    horizon_fields,
    horizon_label,
    horizon_steps,
    metrics_at_horizons,
)
from teachers.metrics.modes import mode_spread_summary
from teachers.metrics.names import (
    BRIER_MIN_FDE_6,
    BRIER_MIN_FDE_6_CAL,
    MIN_ADE_1,
    MIN_ADE_6,
    MIN_FDE_1,
    MIN_FDE_6,
    MODE_SPREAD,
    MODE_SPREAD_LATERAL,
    MR_1,
    MR_6,
    SCORE_TEMPERATURE,
    WOMD_MAP,
    WOMD_METRICS,
    WOMD_MISS_RATE,
    WOMD_OVERLAP_RATE,
    WOMD_SOFT_MAP,
    inconsistency_key,
    womd_key,
)
from teachers.metrics.paired import best_member, compare_rows, paired_markdown
from teachers.metrics.temperature import TemperatureFit, fit_score_temperature, temper_probs
from teachers.metrics.womd import (
    CHALLENGE_STEPS,
    REPORTED_OBJECT_TYPES,
    WomdMetricsConfig,
    WomdObjectType,
    WomdScene,
    subsample_prediction,
    womd_metrics,
)
from teachers.models.baselines import (
    DEFAULT_FAN,
    FAN_GRID,
    TurnRateFan,
    best_mode_frequencies,
    constant_velocity_xy,
    start_state,
    turn_rate_fan_xy,
)
from teachers.models.inference import predict_store
from teachers.models.misc import MISCModel
from teachers.train.val_metrics import metrics_of_predictions

METRIC_ORDER = (MIN_ADE_1, MIN_FDE_1, MR_1, MIN_ADE_6, MIN_FDE_6, MR_6, BRIER_MIN_FDE_6,
                BRIER_MIN_FDE_6_CAL, SCORE_TEMPERATURE, MODE_SPREAD, MODE_SPREAD_LATERAL)
#: Metrics shown per horizon (``min_fde_6@3s`` ...) in the Markdown table; metrics.json has all.
#: The ``womd_*`` ones exist only for all-WOMD shard sets.
HORIZON_COLUMNS = (MIN_ADE_6, MIN_FDE_6, MR_6, WOMD_SOFT_MAP, WOMD_MAP, WOMD_MISS_RATE,
                   WOMD_OVERLAP_RATE)
#: Waymo Open Motion's reporting horizons, seconds, used by default on WOMD scenarios.
WOMD_HORIZONS_S = (3.0, 5.0, 8.0)


def inconsistency_curve_of_model(model: MISCModel, scenarios: list[Scenario],
                                 features: FeatureConfig, max_shift: int, batch_size: int = 64,
                                 device: torch.device | str = "cpu",
                                 store_of: Callable[[FeatureConfig], FeatureStore] | None = None,
                                 ) -> dict[int, float]:
    """Temporal inconsistency (m) of ``model`` for shifts s = 1..max_shift (the paper's Fig. 4).

    Runs the model on the reference window and on each shifted window of ``scenarios``;
    scenarios whose shifted window is not observed at its last history step are skipped for
    that s (the pure curve of given predictions is
    :func:`teachers.metrics.consistency.inconsistency_curve_from_predictions`).
    ``store_of(cfg)`` gives the features of ``scenarios`` at the config of each shift (a
    cached store, say); None builds them here.
    """
    curve: dict[int, float] = {}
    ref_pred: np.ndarray | None = None
    for shift in range(1, max_shift + 1):
        cfg = FeatureConfig(**{**features.to_dict(), "shift_steps": shift})
        store = (store_of(cfg) if store_of is not None
                 else build_feature_store(scenarios, cfg, total=len(scenarios)))
        if ref_pred is None:
            ref_pred, _ = predict_store(model, store, batch_size, device, window="ref")
        shift_pred, _ = predict_store(model, store, batch_size, device, window="shift")
        ok = store.arrays["shift_agent_valid"][:, 0, -1]
        if ok.any():
            curve[shift] = float(temporal_inconsistency(ref_pred[ok], shift_pred[ok], shift))
    return curve


def markdown_table(rows: dict[str, dict[str, float]], columns: Iterable[str]) -> str:
    """A Markdown table with one row per entry of ``rows`` and the given metric columns."""
    cols = [c for c in columns if any(c in r for r in rows.values())]
    lines = ["| model | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for name, row in rows.items():
        cells = [f"{row[c]:.3f}" if c in row else "" for c in cols]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def horizon_line(steps_by_row: dict[str, int], sample_rate_hz: float) -> str:
    """The Markdown report's first line: the horizon of its whole-future metrics, in seconds.

    ``Horizon 3 s (30 steps at 10 Hz): ...``, or one horizon per row where they differ; empty
    for no row.
    """
    if not steps_by_row:
        return ""
    what = ("the whole-future metrics (min_ade_*, min_fde_*, mr_*, brier_*); a column named "
            "@Xs scores the first X s")
    if len(set(steps_by_row.values())) == 1:
        steps = next(iter(steps_by_row.values()))
        return f"Horizon {horizon_caption(steps, sample_rate_hz)} of {what}.\n\n"
    per_row = "; ".join(f"{row}: {horizon_caption(steps, sample_rate_hz)}"
                        for row, steps in steps_by_row.items())
    return f"Horizon of {what}, per row: {per_row}.\n\n"


def write_report(out_dir: Path, rows: dict[str, dict[str, float]], extra: dict[str, Any],
                 steps_by_row: dict[str, int] | None = None,
                 sample_rate_hz: float = 10.0, footer: str = "") -> str:
    """Write ``metrics.json`` and ``metrics.md`` under ``out_dir``; return the Markdown.

    Args:
        out_dir: The report directory.
        rows: Row name -> metric key -> value.
        extra: More top-level fields of ``metrics.json``.
        steps_by_row: Row name -> T, the steps its whole-future metrics cover; with
            ``sample_rate_hz`` they give ``metrics.json`` its ``sample_rate_hz``,
            ``horizon_steps`` and ``horizon_s`` (:func:`~teachers.metrics.horizons.
            horizon_fields`) and ``metrics.md`` its first line (:func:`horizon_line`).
        sample_rate_hz: The scenarios' rate.
        footer: Markdown appended after the table and its notes (the paired comparisons).
    """
    columns = list(METRIC_ORDER) + sorted({k for r in rows.values() for k in r
                                           if k.startswith("inconsistency")})
    columns += sorted({k for r in rows.values() for k in r if "@" in k and
                       k.split("@")[0] in HORIZON_COLUMNS},
                      key=lambda k: (float(k.split("@")[1].rstrip("s")), k))
    steps_by_row = steps_by_row or {}
    table = (horizon_line(steps_by_row, sample_rate_hz) + markdown_table(rows, columns)
             + worse_than_baselines(rows) + footer)
    atomic_write_json(out_dir / "metrics.json", {
        "rows": rows, **extra, **horizon_fields(steps_by_row, sample_rate_hz)})
    atomic_write_bytes(out_dir / "metrics.md", table.encode())
    return table


def row_windows(pred_xy: np.ndarray, probs: np.ndarray, store: FeatureStore
                ) -> dict[str, np.ndarray]:
    """Per-window minFDE1 (and minFDE6, brier-minFDE6 where K >= 6) of one row, metres.

    Empty where a window's last future step is not valid (its FDE is not defined; the table's
    means leave such windows out, and a paired test over windows would not).
    """
    if not scoring.has_final_step(store.arrays["future_valid"]).all():
        return {}
    return per_window_errors(pred_xy, store.arrays["future_xy_m"], probs,
                             store.arrays["future_valid"])


def fit_temperature_on(model: MISCModel, store: FeatureStore, name: str) -> TemperatureFit:
    """The score temperature of ``model`` fitted on ``store`` (val).

    Over the windows whose last future step is valid (the others have no FDE).

    Raises:
        NoFutureError: No window of ``store`` has a valid last step (``name`` names the row).
    """
    pred, probs = predict_store(model, store)
    keep = scoring.has_final_step(store.arrays["future_valid"])
    if not keep.any():
        raise NoFutureError(f"{name}: no calibration window has a valid last future step")
    return fit_score_temperature(pred[keep], store.arrays["future_xy_m"][keep], probs[keep],
                                 store.arrays["future_valid"][keep])


def worse_than_baselines(rows: dict[str, dict[str, float]]) -> str:
    """Lines naming the rows worse than constant velocity (minFDE1) or the fan (minFDE6).

    Empty where the table has no baseline rows.
    """
    lines = []
    for baseline, metric in ((CV_ROW, MIN_FDE_1), (CV_FAN_ROW, MIN_FDE_6)):
        if baseline not in rows or metric not in rows[baseline]:
            continue
        ref = rows[baseline][metric]
        worse = [name for name, row in rows.items() if name not in (CV_ROW, CV_FAN_ROW)
                 and metric in row and row[metric] > ref]
        if worse:
            lines.append(f"Worse than {baseline} on {metric} ({ref:.3f} m), so nothing "
                         f"learned there yet: {', '.join(worse)}.")
    return "".join(f"\n{line}\n" for line in lines)


def predictions_to_source(pred_xy: np.ndarray, store: FeatureStore) -> np.ndarray:
    """Predictions ``[S, K, T, 2]`` from each scenario's focal frame to its source frame."""
    out = np.empty(pred_xy.shape, np.float64)
    for i in range(len(store)):
        out[i] = to_source(pred_xy[i].astype(np.float64), store.arrays["origin_xy_m"][i],
                           float(store.arrays["rotation_rad"][i]))
    return out


#: This package's object types -> the ``Track.ObjectType`` they came from (WOMD adapter).
_WOMD_TYPE_OF = {"vehicle": WomdObjectType.VEHICLE, "pedestrian": WomdObjectType.PEDESTRIAN,
                 "cyclist": WomdObjectType.CYCLIST}


def womd_scene(scenarios: list[Scenario], num_steps: int) -> WomdScene | None:
    """Every object's boxes of each scenario, for the official overlap rate.

    Only the objects valid at the current step (the last history step) can count
    (``ComputeOverlapRate``), so only they are kept, the focal one among them; scenarios with
    fewer are padded with invalid objects.

    Args:
        scenarios: WOMD scenarios of one history length.
        num_steps: ``T_all``, the steps kept from the first (history, current and future).

    Returns:
        ``[S, N, num_steps]`` arrays (``focal_index`` ``[S, 1]``), source frame; None unless
        every scenario holds box sizes (:attr:`Scenario.has_boxes`).
    """
    if not scenarios or not all(sc.has_boxes for sc in scenarios):
        return None
    current = scenarios[0].history_steps - 1
    kept = [np.flatnonzero(sc.valid[:, current]) for sc in scenarios]
    count = max(len(k) for k in kept)
    xy = np.zeros((len(scenarios), count, num_steps, 2))
    heading, length, width = (np.zeros((len(scenarios), count, num_steps)) for _ in range(3))
    valid = np.zeros((len(scenarios), count, num_steps), dtype=bool)
    focal = np.zeros((len(scenarios), 1), dtype=np.int64)
    for i, (sc, objects) in enumerate(zip(scenarios, kept, strict=True)):
        n = len(objects)
        assert sc.length_m is not None and sc.width_m is not None  # has_boxes
        xy[i, :n] = sc.xy_m[objects, :num_steps]
        heading[i, :n] = sc.heading_rad[objects, :num_steps]
        length[i, :n] = sc.length_m[objects, :num_steps]
        width[i, :n] = sc.width_m[objects, :num_steps]
        valid[i, :n] = sc.valid[objects, :num_steps]
        focal[i, 0] = int(np.searchsorted(objects, sc.focal_index))
    return WomdScene(focal_index=focal, xy_m=xy, heading_rad=heading, length_m=length,
                     width_m=width, valid=valid)


def womd_official_metrics(pred_xy: np.ndarray, probs: np.ndarray, store: FeatureStore,
                          scenarios: list[Scenario]) -> dict[str, float]:
    """Waymo Open Motion's official soft mAP, mAP, miss rate and overlap rate of predictions.

    Each scenario's focal track (history, current and future, source frame) is the ground
    truth; the ``[S, K, T, 2]`` focal-frame 10 Hz predictions go back to the source frame and
    are subsampled to 2 Hz (:func:`teachers.metrics.womd.subsample_prediction`). The
    challenge's steps (3, 5, 8 s) that the predictions and futures reach are reported, under
    :func:`~teachers.metrics.names.womd_key` names: per object type, their mean over the
    types present, and (no horizon) the mean over the steps. The overlap rate (the most
    confident mode's boxes against every other object's, :func:`womd_scene`) is reported
    only where every scenario holds box sizes: shards imported before they were kept have no
    ``womd_overlap_rate`` keys (absent, never 0).

    Returns:
        The metrics; empty unless every scenario is a 10 Hz WOMD one with the same history
        length, in the order of ``store``.
    """
    if (not scenarios or any(sc.dataset != "womd" or sc.sample_rate_hz != 10.0
                             or sc.history_steps != scenarios[0].history_steps
                             for sc in scenarios)
            or list(store.scenario_ids) != [sc.scenario_id for sc in scenarios]):
        return {}
    history = scenarios[0].history_steps
    ratio = 10 // WomdMetricsConfig().prediction_steps_per_second
    future = min(pred_xy.shape[2], *(sc.future_steps for sc in scenarios)) // ratio * ratio
    steps = tuple(s for s in CHALLENGE_STEPS if s.measurement_step < future // ratio)
    if not steps:
        return {}
    config = WomdMetricsConfig(track_history_samples=history - 1, track_future_samples=future,
                               step_configurations=steps)
    window = slice(0, history + future)
    focal = [(sc, sc.focal_index) for sc in scenarios]
    scene = womd_scene(scenarios, history + future)
    bundles = womd_metrics(
        subsample_prediction(predictions_to_source(pred_xy[:, :, :future], store), config),
        np.asarray(probs, dtype=np.float64),
        np.stack([sc.xy_m[i, window] for sc, i in focal]),
        np.stack([sc.heading_rad[i, window] for sc, i in focal]),
        np.stack([sc.velocity_mps[i, window] for sc, i in focal]),
        np.stack([sc.valid[i, window] for sc, i in focal]),
        np.array([_WOMD_TYPE_OF.get(sc.object_types[i], WomdObjectType.OTHER)
                  for sc, i in focal]), config, scene)
    out: dict[str, float] = {}
    per_step: dict[str, list[float]] = {metric: [] for metric in WOMD_METRICS}
    for step in steps:
        label = horizon_label(round(config.step_time_s(step.measurement_step) * 10), 10.0)
        present = [bundles[kind, step.measurement_step] for kind in REPORTED_OBJECT_TYPES
                   if (kind, step.measurement_step) in bundles]
        if not present:
            continue
        for metric, field in ((WOMD_SOFT_MAP, "soft_mean_average_precision"),
                              (WOMD_MAP, "mean_average_precision"),
                              (WOMD_MISS_RATE, "miss_rate"),
                              (WOMD_OVERLAP_RATE, "overlap_rate")):
            if metric == WOMD_OVERLAP_RATE and scene is None:
                continue  # no boxes: absent, not 0
            values = [float(getattr(bundle, field)) for bundle in present]
            for bundle, value in zip(present, values, strict=True):
                out[womd_key(metric, label, bundle.object_type.name.lower())] = value
            out[womd_key(metric, label)] = float(np.mean(values))
            per_step[metric].append(out[womd_key(metric, label)])
    out.update({womd_key(metric): float(np.mean(values))
                for metric, values in per_step.items() if values})
    return out


def report_json(path: Path) -> dict[str, Any]:
    """Read a ``metrics.json`` written by :func:`write_report`."""
    return dict(json.loads(path.read_text()))


def targets_as_predictions(path: Path, store: FeatureStore, max_targets: int,
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Teacher targets of ``store``'s scenarios as predictions ``[S, J, T, 2]``, ``[S, J]``.

    Empty target slots (fewer clusters than J) repeat the most confident target with
    probability 0, so they neither help nor hurt min-over-modes metrics.
    """
    from teachers.data.formats.targets_arrow import load_targets

    steps = store.arrays["future_xy_m"].shape[1]
    targets = load_targets(path, store.scenario_ids, steps, max_targets)
    xy, conf, mask = targets.teacher_xy_m, targets.teacher_conf, targets.teacher_mask
    best = scoring.top_k_modes(conf, 1, mask)[:, 0]  # the most confident real target
    filler = xy[np.arange(len(xy)), best]
    xy = np.where(mask[:, :, None, None], xy, filler[:, None])
    conf = np.where(mask, conf, 0.0)
    return xy, conf / conf.sum(axis=1, keepdims=True)


def refuse_without_future(scenarios: list[Scenario], shards: Path) -> None:
    """Raise where a scenario has no ground-truth future (a test split: AV2, WOMD).

    Raises:
        NoFutureError: Naming the shard set, how many and the first such scenario.
    """
    from teachers.data.formats.scenario import has_future

    blind = [sc.scenario_id for sc in scenarios if not has_future(sc)]
    if blind:
        raise NoFutureError(f"{shards}: {len(blind)} of {len(scenarios)} scenarios have no "
                            f"future to evaluate against (e.g. {blind[0]}, a test-split "
                            "scenario); predict them and write a submission with "
                            "`teachers predictions export --av2-submission` (Argoverse 2) or "
                            "`--womd-submission` (Waymo Open Motion) instead")


#: Row names of the trivial baselines (``teachers evaluate --baseline cv``).
CV_ROW = "constant velocity"
CV_FAN_ROW = "constant-velocity fan"
BASELINE_ROWS = (CV_ROW, CV_FAN_ROW)


def _start_states(scenarios: list[Scenario], store: FeatureStore, shift_steps: int = 0
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``[S, 2]`` focal positions and velocities, focal frame.

    ``shift_steps`` 0: the window's last observed step (the frame's origin); ``s``: the last
    observed step of the window shifted by ``s`` (``store`` built with ``shift_steps = s``),
    in the same frame. A window whose record ends before that step gets zeros there.
    """
    velocity = np.zeros((len(scenarios), 2))
    for i, sc in enumerate(scenarios):
        step = sc.history_steps - 1 + shift_steps
        if step >= sc.velocity_mps.shape[1]:
            continue
        recorded = np.asarray(sc.velocity_mps[sc.focal_index, step], np.float64)
        velocity[i] = recorded @ rotation_matrix(float(store.arrays["rotation_rad"][i]))
    prefix = "shift_" if shift_steps else ""
    history = store.arrays[f"{prefix}agent_xy_m"][:, 0].astype(np.float64)
    valid = store.arrays[f"{prefix}agent_valid"][:, 0]
    rate = scenarios[0].sample_rate_hz if scenarios else 10.0
    return history[:, -1], start_state(history, valid, velocity, rate)


def constant_velocity_on(scenarios: list[Scenario], store: FeatureStore) -> np.ndarray:
    """``[S, 1, T, 2]`` constant-velocity forecasts of the scenarios (focal frame)."""
    start, velocity = _start_states(scenarios, store)
    rate = scenarios[0].sample_rate_hz if scenarios else 10.0
    return constant_velocity_xy(start, velocity, store.arrays["future_xy_m"].shape[1], rate)


def constant_velocity_inconsistency_curve(scenarios: list[Scenario], features: FeatureConfig,
                                          max_shift: int) -> dict[int, float]:
    """Temporal inconsistency (m) of constant velocity for s = 1..max_shift (Fig. 4's baseline).

    Each window's forecast starts at its last observed position with the velocity recorded
    there; the shifted window's starts ``s`` steps later, with the velocity recorded at that
    step, in the same frame. Its inconsistency is what one more observed velocity alone moves
    a forecast by, with no learning at all. Windows whose shifted window is not observed at
    its last history step are skipped for that ``s``, as for a model
    (:func:`inconsistency_curve_of_model`).
    """
    curve: dict[int, float] = {}
    rate = scenarios[0].sample_rate_hz if scenarios else 10.0
    ref: np.ndarray | None = None
    for shift in range(1, max_shift + 1):
        cfg = FeatureConfig(**{**features.to_dict(), "shift_steps": shift})
        store = build_feature_store(scenarios, cfg, total=len(scenarios))
        steps = store.arrays["future_xy_m"].shape[1]
        if ref is None:  # the original window's forecast does not depend on s
            ref = constant_velocity_on(scenarios, store)
        start, velocity = _start_states(scenarios, store, shift)
        shifted = constant_velocity_xy(start, velocity, steps, rate)
        ok = store.arrays["shift_agent_valid"][:, 0, -1]
        if ok.any():
            curve[shift] = float(temporal_inconsistency(ref[ok], shifted[ok], shift))
    return curve


def fan_on(scenarios: list[Scenario], store: FeatureStore, fan: TurnRateFan
           ) -> tuple[np.ndarray, np.ndarray]:
    """``[S, K, T, 2]`` and ``[S, K]``: the fan's forecasts of the scenarios (focal frame)."""
    start, velocity = _start_states(scenarios, store)
    steps = store.arrays["future_xy_m"].shape[1]
    rate = scenarios[0].sample_rate_hz if scenarios else 10.0
    return turn_rate_fan_xy(start, velocity, steps, rate, fan)


def choose_fan(scenarios: list[Scenario], store: FeatureStore,
               grid: tuple[TurnRateFan, ...] = FAN_GRID) -> tuple[TurnRateFan, float]:
    """The fan of ``grid`` with the lowest minFDE6 on these (validation) scenarios.

    Its mode probabilities are how often each mode is best there (add-one smoothed), so its
    brier-minFDE6 is earned on val too. Returns the fan and its val minFDE6.
    """
    gt, valid = store.arrays["future_xy_m"], store.arrays["future_valid"]
    best: tuple[float, TurnRateFan] | None = None
    for fan in grid:
        xy, _ = fan_on(scenarios, store, fan)
        fde = fde_m(xy, gt, valid)
        fitted = TurnRateFan(fan.speed_factors, fan.yaw_rates_rad_s,
                             tuple(best_mode_frequencies(fde).tolist()))
        probs = np.broadcast_to(fitted.mode_probs(), fde.shape)
        value = metrics_of_predictions(xy, probs, store)[MIN_FDE_6]
        if best is None or value < best[0]:
            best = (value, fitted)
    assert best is not None
    return best[1], best[0]


def baseline_rows(scenarios: list[Scenario], features: FeatureConfig,
                  val_scenarios: list[Scenario] | None = None
                  ) -> tuple[dict[str, dict[str, float]], dict[str, Any], dict[str, np.ndarray],
                             dict[str, np.ndarray]]:
    """Metrics of constant velocity (K = 1) and of a turn-rate fan (K = 6).

    Args:
        scenarios: The windows to report on.
        features: The feature settings the models' rows use (same frame, same horizon).
        val_scenarios: Where the fan is chosen (:func:`choose_fan`); None: the fan of
            :data:`DEFAULT_FAN` with uniform probabilities, and the report says so.

    Returns:
        Rows by name, what was chosen (for the report's header), and the per-window errors
        (:func:`row_windows`) of constant velocity and of the fan.
    """
    store = build_feature_store(scenarios, features, total=len(scenarios))
    cv = constant_velocity_on(scenarios, store)
    rows = {CV_ROW: metrics_of_predictions(cv, np.ones(cv.shape[:2]), store)}
    if val_scenarios:
        val_store = build_feature_store(val_scenarios, features, total=len(val_scenarios))
        fan, val_fde = choose_fan(val_scenarios, val_store)
        chosen = {"fan": fan.label(), "fan_probs": list(fan.probs), "fan_chosen_on": "val",
                  "fan_val_min_fde_6": val_fde}
    else:
        fan = DEFAULT_FAN
        chosen = {"fan": fan.label(), "fan_chosen_on": "nothing (default fan)"}
    xy, probs = fan_on(scenarios, store, fan)
    rows[CV_FAN_ROW] = {**metrics_of_predictions(xy, probs, store), **mode_spread_summary(xy)}
    return rows, chosen, row_windows(cv, np.ones(cv.shape[:2]), store), \
        row_windows(xy, probs, store)


def evaluate_checkpoints(checkpoints: list[Path], shards: Path, out_dir: Path,
                         max_shift: int = 5, limit: int = 0,
                         av2_submission: Path | None = None,
                         device: str = "cpu", targets: list[Path] | None = None,
                         names: list[str] | None = None,
                         horizons_s: tuple[float, ...] | None = None,
                         baseline: bool = False, baseline_val: Path | None = None,
                         members: int = 0, calibrate_on: Path | None = None) -> str:
    """Evaluate checkpoints on a shard set; write the report; return its Markdown table.

    Args:
        checkpoints: Model checkpoints, one table row each (named by their run directory).
        shards: Scenario shard set.
        out_dir: Where ``metrics.json`` and ``metrics.md`` go.
        max_shift: Temporal inconsistency for s = 1..max_shift (0: skip).
        limit: Only the first S scenarios (0: all).
        av2_submission: Also write an Argoverse 2 submission Parquet for the first checkpoint.
        device: Where to run.
        targets: Teacher-target shard sets evaluated as predictions (one row each).
        names: Row names for ``checkpoints`` then ``targets`` (default: derived from paths).
        horizons_s: Also report minADE/minFDE/MR at these horizons, seconds (``min_fde_6@3s``;
            horizons beyond the models' T are left out). None: Waymo Open Motion's 3, 5 and
            8 s where every scenario is a WOMD one, else none.
        baseline: Also rows for constant velocity and a constant-velocity fan
            (:func:`baseline_rows`), first in the table.
        baseline_val: Validation shards the fan is chosen on (with ``baseline``).
        members: The first ``members`` checkpoints are ensemble members: the other
            checkpoints and the target sets are then also tested, paired over the windows,
            against the best member (the lowest validation value its checkpoint records,
            :mod:`teachers.metrics.paired`) on minFDE6 and brier-minFDE6; with ``baseline``
            every learned row is tested against constant velocity on minFDE1 too.
        calibrate_on: Validation shards on which each checkpoint's score temperature is
            fitted (:func:`fit_temperature_on`); its row then also has
            ``brier_min_fde_6_cal`` and ``score_temperature``, the paired tests against the
            best member cover ``brier_min_fde_6_cal`` too, and ``av2_submission`` gets the
            tempered probabilities. Target rows are not tempered.

    Raises:
        OutputPathError: ``av2_submission`` is, or lies inside, one of the inputs.
    """
    from teachers.data.formats.av2_submission import Av2Submission
    from teachers.data.formats.shards import load_scenarios
    from teachers.data.formats.targets_arrow import num_targets_of
    from teachers.train.checkpoint import load_checkpoint, model_from_checkpoint

    if av2_submission is not None:
        refuse_overlap(av2_submission, {
            "scenario shard set": shards, "baseline validation set": baseline_val,
            "calibration set": calibrate_on,
            **{f"checkpoint {p}": p for p in checkpoints},
            **{f"target set {p}": p for p in targets or []}}, "output file")
    scenarios = load_scenarios(shards, limit)
    refuse_without_future(scenarios, shards)
    womd = bool(scenarios) and all(sc.dataset == "womd" for sc in scenarios)
    if horizons_s is None:
        horizons_s = WOMD_HORIZONS_S if womd else ()
    rate = scenarios[0].sample_rate_hz if scenarios else 10.0

    def at_horizons(pred: np.ndarray, probs: np.ndarray, store: FeatureStore
                    ) -> dict[str, float]:
        steps = [h for h in horizon_steps(horizons_s, rate) if h <= pred.shape[2]]
        if not steps:
            return {}
        return metrics_at_horizons(
            pred, store.arrays["future_xy_m"], probs, store.arrays["future_valid"], steps,
            sample_rate_hz=rate, top_ks=reported_top_ks(pred.shape[1]))

    rows: dict[str, dict[str, float]] = {}
    header: dict[str, Any] = {}
    steps_by_row: dict[str, int] = {}
    windows: dict[str, dict[str, np.ndarray]] = {}
    member_scores: dict[str, tuple[str, float | None]] = {}
    calibration_set = None
    if calibrate_on is not None:
        calibration_set = load_scenarios(calibrate_on)
        refuse_without_future(calibration_set, calibrate_on)
    calibration: dict[str, dict[str, float]] = {}
    calibration_stores: dict[FeatureConfig, FeatureStore] = {}
    if baseline:
        features = model_from_checkpoint(checkpoints[0], device)[1].features if checkpoints \
            else FeatureConfig()
        val = load_scenarios(baseline_val) if baseline_val is not None else None
        rows, header, windows[CV_ROW], windows[CV_FAN_ROW] = baseline_rows(scenarios,
                                                                           features, val)
        for shift, value in constant_velocity_inconsistency_curve(scenarios, features,
                                                                  max_shift).items():
            rows[CV_ROW][inconsistency_key(shift)] = value
        header = {"baseline": header}
        steps_by_row = {name: features.future_steps for name in rows}
    for index, path in enumerate(checkpoints):
        model, cfg = model_from_checkpoint(path, device)
        store = build_feature_store(scenarios, cfg.features, total=len(scenarios))
        pred, probs = predict_store(model, store, device=device)
        row = metrics_of_predictions(pred, probs, store)
        row.update(mode_spread_summary(pred))
        row.update(at_horizons(pred, probs, store))
        if womd:
            row.update(womd_official_metrics(pred, probs, store, scenarios))
        if max_shift:
            for shift, value in inconsistency_curve_of_model(model, scenarios, cfg.features,
                                                             max_shift, device=device).items():
                row[inconsistency_key(shift)] = value
        name = names[index] if names else (path.parent.name if path.name == "best.pt"
                                           else path.stem)
        name = name if name not in rows else f"{name}-{index}"
        rows[name], steps_by_row[name] = row, int(pred.shape[2])
        windows[name] = row_windows(pred, probs, store)
        if calibration_set is not None and pred.shape[1] >= 6:
            if cfg.features not in calibration_stores:
                calibration_stores[cfg.features] = build_feature_store(
                    calibration_set, cfg.features, total=len(calibration_set))
            fit = fit_temperature_on(model, calibration_stores[cfg.features], name)
            probs = temper_probs(probs, fit.temperature)
            row[BRIER_MIN_FDE_6_CAL] = metrics_of_predictions(pred, probs, store)[BRIER_MIN_FDE_6]
            row[SCORE_TEMPERATURE] = fit.temperature
            calibrated = row_windows(pred, probs, store)
            if BRIER_MIN_FDE_6 in calibrated:
                windows[name][BRIER_MIN_FDE_6_CAL] = calibrated[BRIER_MIN_FDE_6]
            calibration[name] = {"temperature": fit.temperature,
                                 "val_penalty_before": fit.penalty_before,
                                 "val_penalty_after": fit.penalty_after}
        if index < members:
            recorded = load_checkpoint(path).get("best")
            member_scores[name] = (str(getattr(cfg.select_metric, "value", cfg.select_metric)),
                                   float(recorded) if isinstance(recorded, int | float) else None)
        if av2_submission is not None and index == 0:
            Av2Submission([sc.scenario_id for sc in scenarios],
                          [sc.focal_track_id for sc in scenarios],
                          predictions_to_source(pred, store),
                          probs.astype(np.float64)).to_parquet(av2_submission)
    for offset, path in enumerate(targets or []):
        features = cfg.features if checkpoints else FeatureConfig()
        store = build_feature_store(scenarios, features, total=len(scenarios))
        xy, conf = targets_as_predictions(path, store, num_targets_of(path))
        index = len(checkpoints) + offset
        name = names[index] if names and index < len(names) else f"ensemble ({path.name})"
        rows[name] = {**metrics_of_predictions(xy, conf, store),
                      **mode_spread_summary(xy, conf > 0), **at_horizons(xy, conf, store),
                      **(womd_official_metrics(xy, conf, store, scenarios) if womd else {})}
        steps_by_row[name] = int(xy.shape[2])
        windows[name] = row_windows(xy, conf, store)
    learned = [name for name in rows if name not in (CV_ROW, CV_FAN_ROW)]
    best = best_member(member_scores) if members else None
    students = [name for name in learned if name not in member_scores]
    comparisons = compare_rows(
        windows, CV_ROW if baseline else None, learned, best, students,
        fan_row=CV_FAN_ROW if baseline else None,
        student_metrics=(MIN_FDE_6, BRIER_MIN_FDE_6) + ((BRIER_MIN_FDE_6_CAL,)
                                                        if calibration_set is not None else ()))
    note = ""
    if best is not None:
        metric, best_val = member_scores[best]
        note = (f"; best member {best}, lowest validation {metric} ({best_val or 0.0:.3f}) of "
                "the members")
    elif members:
        note = "; no best member: the members' checkpoints do not record comparable validation"
    return write_report(out_dir, rows, {"shards": str(shards), "num_scenarios": len(scenarios),
                                        "checkpoints": [str(p) for p in checkpoints],
                                        "targets": [str(p) for p in targets or []], **header,
                                        **({"calibration": {"shards": str(calibrate_on),
                                                            "rows": calibration}}
                                           if calibrate_on is not None else {}),
                                        **({"paired": [c.to_dict() for c in comparisons],
                                            "best_member": best} if comparisons or members
                                           else {})},
                        steps_by_row, rate, paired_markdown(comparisons, note))
