"""The study's own jobs, each behind a ``teachers ablate`` internal subcommand.

What no generic command does: train-and-evaluate one run, evaluate a member or a
teacher-target set on every split, cut an evenly spaced subset of a shard set, evaluate
another model's forecasts (an outside row) and a finished run on train windows (the fit
check).

Each job writes its result JSON where :mod:`teachers.ablate.results` reads it: ``result.json``
in a run or member directory, ``<targets>.result.json`` beside a teacher-target set,
``outside/<row>/s<i>/result.json`` and ``fit-check/runs/<run>.json`` under the work directory
(:mod:`teachers.ablate.plan` names them).
"""

from __future__ import annotations

import copy
import json
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from teachers.config import build_dataclass
from teachers.data.formats.paths import refuse_overlap
from teachers.data.formats.shards import atomic_write_json, config_hash, set_digest
from teachers.errors import CheckpointError, ConfigError, NoFutureError, PredictionShardError
from teachers.metrics.names import (
    BRIER_MARGIN_6,
    BRIER_MIN_FDE_6,
    BRIER_MIN_FDE_6_CAL,
    MIN_FDE_1,
    MIN_FDE_6,
)

RESULT_NAME = "result.json"


def split_metrics(pred: np.ndarray, probs: np.ndarray, store: Any,
                  scenarios: Sequence[Any] | None = None,
                  mode_valid: np.ndarray | None = None) -> dict[str, Any]:
    """Metrics of predictions on one split, overall and on its intersection windows.

    Adds ``brier_margin_6`` (brier-minFDE6 - minFDE6 = mean ``(1 - p_best)^2``: 0.69 for
    uniform scores over 6 modes), ``mode_spread`` where a window has two modes (the mean over
    windows of the pairwise end-point distance of the ``mode_valid`` modes and its lateral
    part, :func:`teachers.metrics.modes.mode_spread_summary`) and, where every window has its
    final step, ``windows``:
    each window's minFDE1 / minFDE6 / brier-minFDE6 in window order (paired tests). Intersection
    windows: the focal agent's last observed position or ground-truth future within
    :data:`~teachers.metrics.subsets.DEFAULT_INTERSECTION_RADIUS_M` of a junction lane.
    Given the ``scenarios`` of ``store`` and all of them WOMD ones, ``metrics`` also holds the
    official WOMD metrics (:func:`teachers.evaluate.womd_official_metrics`; every window
    only); other data gets exactly the keys it always did.
    """
    from teachers.metrics.displacement import reported_metrics
    from teachers.metrics.scoring import has_final_step

    arrays = store.arrays
    gt = arrays["future_xy_m"]
    valid = arrays["future_valid"]

    def metrics(keep: np.ndarray) -> dict[str, float]:
        out = reported_metrics(pred[keep], gt[keep], probs[keep], valid[keep])
        if BRIER_MIN_FDE_6 in out:
            out[BRIER_MARGIN_6] = out[BRIER_MIN_FDE_6] - out[MIN_FDE_6]
        return out

    inter = intersection_windows(store)
    from teachers.metrics.displacement import per_window_errors

    result: dict[str, Any] = {"metrics": metrics(np.ones(len(gt), bool)),
                              "num_scenarios": len(gt), "num_intersection": int(inter.sum())}
    if scenarios and all(sc.dataset == "womd" for sc in scenarios):
        from teachers.evaluate import womd_official_metrics

        result["metrics"].update(womd_official_metrics(pred, probs, store, list(scenarios)))
    if has_final_step(valid).all():
        # per-window errors, for tests paired over the same windows
        result["windows"] = {k: v.tolist() for k, v in
                             per_window_errors(pred, gt, probs, valid).items()}
    if inter.any():
        result["intersection"] = metrics(inter)
    from teachers.metrics.modes import mode_spread_summary

    spread = mode_spread_summary(pred, mode_valid)
    if spread:
        result["mode_spread"] = spread
    return result


def intersection_windows(store: Any) -> np.ndarray:
    """``[S]`` bool: the intersection windows of ``store`` (see :func:`split_metrics`)."""
    from teachers.metrics.scoring import has_final_step
    from teachers.metrics.subsets import near_intersection

    arrays = store.arrays
    valid = arrays["future_valid"]
    path = np.concatenate([arrays["agent_xy_m"][:, 0, -1:], arrays["future_xy_m"]], axis=1)
    path_valid = np.concatenate([arrays["agent_valid"][:, 0, -1:], valid], axis=1)
    return near_intersection(arrays["lane_xy_m"], arrays["lane_valid"],
                             arrays["lane_is_intersection"], path, path_valid) & \
        has_final_step(valid)


def _as_study_job() -> None:
    """Set up a study job: no progress bars, and the in-process store cache on.

    A job's output is a log file; the cache (:mod:`teachers.data.view.store_cache`) lets the
    pipeline's reusable workers read and cut each shard set once, not once per run.
    """
    from teachers.data.view import store_cache

    os.environ["TEACHERS_NO_PROGRESS"] = "1"
    store_cache.enable()


def split_scenarios(path: str, limit: int) -> list[Any]:
    """The first ``limit`` scenarios (0: all) of a shard set (cached while the cache is on)."""
    from teachers.data.formats.shards import load_scenarios
    from teachers.data.view import store_cache

    return store_cache.cached(("scenarios", *store_cache.set_key(path, limit)),
                              lambda: load_scenarios(Path(path), limit))


def split_store(path: str, limit: int, features: Any, scenarios: list[Any],
                subset: int = 0) -> Any:
    """The feature store of ``scenarios`` (cached while the cache is on).

    ``scenarios`` are those of :func:`split_scenarios` for ``path`` and ``limit`` (their
    first ``subset`` where > 0): the key names them so.
    """
    from teachers.data.view import store_cache
    from teachers.data.view.dataset import build_feature_store

    key = ("split-store", *store_cache.set_key(path, limit, features), int(subset))
    return store_cache.cached(key, lambda: build_feature_store(scenarios, features,
                                                               total=len(scenarios)))


def _evaluate_model(checkpoint: Path, splits: Sequence[tuple[str, str, int]], max_shift: int,
                    incons_limit: int, calibrate_on: str = "") -> dict[str, Any]:
    """Metrics of a checkpoint on every split, and its inconsistency curve on the last.

    Args:
        checkpoint: The checkpoint.
        splits: ``(name, shard set, scenario limit or 0)``; the last is the report split.
        max_shift: Curve s = 1..max_shift (0: no curve).
        incons_limit: Scenarios of the curve (0: all).
        calibrate_on: A split of ``splits`` to fit the score temperature on
            (:func:`add_tempered_brier`); empty: none.

    Returns:
        ``{"splits": {name: split_metrics(...)}, "inconsistency": {s: m}, ...}``, and
        ``calibration`` with ``calibrate_on``.
    """
    from teachers.evaluate import inconsistency_curve_of_model
    from teachers.models.inference import predict_store
    from teachers.train.checkpoint import model_from_checkpoint

    model, train_cfg = model_from_checkpoint(checkpoint)
    out: dict[str, Any] = {"splits": {}}
    scenarios: list[Any] = []
    predicted: dict[str, tuple[np.ndarray, np.ndarray, Any]] = {}
    for name, path, limit in splits:
        scenarios = split_scenarios(path, limit)
        store = split_store(path, limit, train_cfg.features, scenarios)
        pred, probs = predict_store(model, store)
        out["splits"][name] = split_metrics(pred, probs, store, scenarios)
        predicted[name] = (pred, probs, store)
    if calibrate_on:
        out["calibration"] = add_tempered_brier(out["splits"], predicted, calibrate_on)
    curve: dict[int, float] = {}
    if max_shift:
        subset = scenarios[:incons_limit] if incons_limit else scenarios
        _, last_path, last_limit = splits[-1]
        curve = inconsistency_curve_of_model(
            model, subset, train_cfg.features, max_shift,
            store_of=lambda cfg: split_store(last_path, last_limit, cfg, subset, incons_limit))
    out["inconsistency"] = {str(k): v for k, v in curve.items()}
    out["inconsistency_split"] = splits[-1][0]
    return out


def add_tempered_brier(results: dict[str, dict[str, Any]],
                       predicted: Mapping[str, tuple[np.ndarray, np.ndarray, Any]],
                       calibrate_on: str) -> dict[str, Any]:
    """Fit the score temperature on one split and add the tempered brier to every split.

    As ``teachers evaluate --calibrate-on`` does: ``T`` is fitted on the windows of
    ``calibrate_on`` whose last future step is valid
    (:func:`teachers.metrics.temperature.fit_score_temperature`); each split's ``metrics`` (and
    ``intersection``, and the per-window ``windows``) gain ``brier_min_fde_6_cal``, the
    brier-minFDE6 of its probabilities tempered by that ``T``. Ranks do not change, so no other
    metric moves.

    Args:
        results: ``split -> split_metrics(...)``, updated in place.
        predicted: ``split -> (pred [S, K, T, 2], probs [S, K], store)``.
        calibrate_on: The split to fit on (val).

    Returns:
        ``{"split", "temperature", "penalty_before", "penalty_after"}`` (the fit's mean
        ``(1 - p_best)^2`` on ``calibrate_on`` before and after tempering); a model of fewer
        than six modes has no brier-minFDE6: ``{"split", "temperature": None}``.

    Raises:
        ConfigError: ``calibrate_on`` is not a split here.
        NoFutureError: None of its windows has a valid last future step.
    """
    from teachers.metrics.displacement import per_window_errors, reported_metrics
    from teachers.metrics.scoring import has_final_step
    from teachers.metrics.temperature import fit_score_temperature, temper_probs

    if calibrate_on not in predicted:
        raise ConfigError(f"calibrate_on={calibrate_on!r}: not one of the evaluated splits "
                            f"{sorted(predicted)}")
    pred, probs, store = predicted[calibrate_on]
    if pred.shape[1] < 6:  # no brier-minFDE6 below six modes, so nothing to temper
        return {"split": calibrate_on, "temperature": None}
    keep = has_final_step(store.arrays["future_valid"])
    if not keep.any():
        raise NoFutureError(f"{calibrate_on}: no window has a valid last future step to fit "
                            "the score temperature on")
    fit = fit_score_temperature(pred[keep], store.arrays["future_xy_m"][keep], probs[keep],
                                store.arrays["future_valid"][keep])
    for name, (pred, probs, store) in predicted.items():
        # Only the brier terms move with the temperature: the split's other metrics stand.
        tempered = temper_probs(probs, fit.temperature)
        gt, valid = store.arrays["future_xy_m"], store.arrays["future_valid"]
        parts = {"metrics": np.ones(len(gt), bool)}
        if "intersection" in results[name]:
            parts["intersection"] = intersection_windows(store)
        for part, keep in parts.items():
            value = reported_metrics(pred[keep], gt[keep], tempered[keep], valid[keep])
            if BRIER_MIN_FDE_6 in value:
                results[name][part][BRIER_MIN_FDE_6_CAL] = value[BRIER_MIN_FDE_6]
        if "windows" in results[name]:
            windows = per_window_errors(pred, gt, tempered, valid)
            if BRIER_MIN_FDE_6 in windows:
                results[name]["windows"][BRIER_MIN_FDE_6_CAL] = windows[BRIER_MIN_FDE_6].tolist()
    return {"split": calibrate_on, "temperature": fit.temperature,
            "penalty_before": fit.penalty_before, "penalty_after": fit.penalty_after}


def _has_splits(result: Mapping[str, Any], splits: Sequence[tuple[str, str, int]],
                calibrate_on: str = "") -> bool:
    """Whether a cached result covers ``splits`` (and holds the fit on ``calibrate_on``)."""
    if calibrate_on and result.get("calibration", {}).get("split") != calibrate_on:
        return False
    return all(name in result.get("splits", {}) for name, _, _ in splits)


def _curves(run_dir: Path) -> dict[str, list[float]]:
    """Per-epoch val metrics of a run, from its ``metrics.csv`` (the training curve)."""
    import csv

    path = run_dir / "metrics.csv"
    if not path.exists():
        return {}
    rows = list(csv.DictReader(path.open()))
    keys = (*(f"val_{key}" for key in (BRIER_MIN_FDE_6, MIN_FDE_6, MIN_FDE_1)), "train_total")
    return {k: [float(r[k]) for r in rows if r.get(k)] for k in keys if rows and k in rows[0]}


def augment_teacher_targets() -> bool:
    """Make the trainer's flip/scale augmentation act on the teacher targets too.

    ``teachers.data.view.dataset.XY_KEYS`` (not this module's file) omits ``teacher_xy_m``, so with
    augmentation on, a mirrored or scaled scene kept its unmirrored, unscaled teacher
    trajectories and TTC pulled predictions towards the wrong side. Until that is fixed there,
    add the key for the runs of this study; a no-op once it is.

    Returns:
        Whether the key had to be added.
    """
    from teachers.data.view import dataset

    if "teacher_xy_m" in dataset.XY_KEYS:
        return False
    dataset.XY_KEYS = (*dataset.XY_KEYS, "teacher_xy_m")  # type: ignore[assignment]
    return True


TIMING_NAME = "ablate-timing.json"


def _read_timing(run_dir: Path, stale: bool) -> dict[str, Any]:
    """``run_dir``'s timing record (``train_s`` 0 where there is none or the run is stale)."""
    timing_path = run_dir / TIMING_NAME
    if timing_path.exists() and not stale:
        return dict(json.loads(timing_path.read_text()))
    return {"train_s": 0.0}


def _add_train_seconds(run_dir: Path, seconds: float, stale: bool, **extra: Any) -> dict[str, Any]:
    """Add ``seconds`` of training to ``run_dir``'s timing record (reset for a stale run)."""
    timing = _read_timing(run_dir, stale)
    timing["train_s"] = float(timing.get("train_s", 0.0)) + seconds
    timing.update(extra)
    atomic_write_json(run_dir / TIMING_NAME, timing)
    return timing


def train_batch_job(run_dirs: Sequence[str], values: Sequence[dict[str, Any]]
                    ) -> dict[str, str]:
    """Train (resume, or skip) runs that differ only in their seed as one batched model.

    The runs' directories must share a parent (``WORKDIR/runs``). Unfinished runs train
    together (:func:`~teachers.ensemble.batched.train_batched`, ``num_threads`` torch
    threads), each directory as ``teachers train`` writes it; one that holds another config is
    cleared and trained anew (the plan owns it, as in :func:`run_job`). A run started as a
    separate job (epoch checkpoints not marked batched) goes on as one, so that its numbers do
    not depend on a kill. Each trained run's ``ablate-timing.json`` gets its share of the
    batch's seconds (the batch's wall time over its runs), which :func:`run_job` reports as the
    run's training time.

    Args:
        run_dirs: The run directories, one per config.
        values: Full nested TrainConfig values of each run.

    Returns:
        Per run directory, ``trained``, ``resumed`` or ``skipped`` (finished before).

    Raises:
        ConfigError: Different parents or lengths, or configs that cannot train as one batch
            (:func:`~teachers.ensemble.batched.unbatchable_reason`,
            :func:`~teachers.ensemble.batched.shared_config_key`).
    """
    import torch

    from teachers.ensemble.batched import resumes_batched, train_batched, unbatchable_reason
    from teachers.train.config import train_config_from_dict
    from teachers.train.loop import train
    from teachers.train.run_dir import epoch_checkpoints, is_finished, run_config_matches

    _as_study_job()
    if len(run_dirs) != len(values) or not run_dirs:
        raise ConfigError(f"train-batch: {len(run_dirs)} run directories for {len(values)} "
                          "configs; expected one per config, at least one")
    paths = [Path(d) for d in run_dirs]
    parents = {p.parent.resolve() for p in paths}
    if len(parents) != 1:
        raise ConfigError(f"train-batch: run directories {run_dirs} have different parents; "
                          "a batch's runs sit side by side")
    cfgs = [train_config_from_dict(copy.deepcopy(v)) for v in values]
    reason = unbatchable_reason(cfgs[0])
    if reason:
        raise ConfigError(f"train-batch {paths[0]}: cannot train batched ({reason}); train it "
                          "with `teachers ablate run-one`")
    status = {str(p): "skipped" for p, c in zip(paths, cfgs, strict=True) if is_finished(p, c)}
    stale = {str(p) for p, c in zip(paths, cfgs, strict=True)
             if (p / "config.json").exists() and not run_config_matches(p, c)}
    alone = [i for i, p in enumerate(paths) if str(p) not in status and str(p) not in stale
             and epoch_checkpoints(p) and not resumes_batched(p)]
    together = [i for i, p in enumerate(paths) if str(p) not in status and i not in alone]
    torch.set_num_threads(cfgs[0].num_threads or 1)
    seconds: dict[int, float] = {}
    for i in alone:
        started = time.perf_counter()
        train(cfgs[i], paths[i], resume=True)
        seconds[i], status[str(paths[i])] = time.perf_counter() - started, "resumed"
    if together:
        trained = train_batched([paths[i].name for i in together], [cfgs[i] for i in together],
                                parents.pop(), threads=cfgs[0].num_threads or 1,
                                overwrite=True)
        for i, (state, total_s) in zip(together, trained, strict=True):
            seconds[i], status[str(paths[i])] = total_s / len(together), state
    for i, share_s in seconds.items():
        _add_train_seconds(paths[i], share_s, str(paths[i]) in stale,
                           batched_with=len(together) if i in together else 1)
    return {str(p): status[str(p)] for p in paths}


def run_job(run_dir: str, values: dict[str, Any], max_shift: int, incons_limit: int,
            splits: Sequence[tuple[str, str, int]], calibrate_on: str = "") -> dict[str, Any]:
    """Train (resume, or skip) one run and evaluate it; write and return its result.

    Args:
        run_dir: The run directory.
        values: Full nested TrainConfig values.
        max_shift: Inconsistency curve s = 1..max_shift.
        incons_limit: Scenarios of the curve (0: all), from the report split.
        splits: ``(name, shard set, limit)`` to evaluate on; the last is the report split.
        calibrate_on: Split to fit the score temperature on (:func:`add_tempered_brier`);
            empty: none. A cached result without that fit is evaluated again (not retrained).

    Returns:
        The content of ``run_dir/result.json``.
    """
    import torch

    from teachers.train.checkpoint import load_checkpoint
    from teachers.train.config import train_config_from_dict
    from teachers.train.loop import train
    from teachers.train.run_dir import is_finished, run_config_matches

    _as_study_job()
    patched = augment_teacher_targets()
    path = Path(run_dir)
    cfg = train_config_from_dict(copy.deepcopy(values))
    torch.set_num_threads(cfg.num_threads or 1)
    result_path = path / RESULT_NAME
    hash_ = config_hash(cfg.to_dict())
    if result_path.exists():
        old = json.loads(result_path.read_text())
        if old.get("config_hash") == hash_ and is_finished(path, cfg) and \
                _has_splits(old, splits, calibrate_on):
            return dict(old)
    stale = (path / "config.json").exists() and not run_config_matches(path, cfg)
    if is_finished(path, cfg):
        timing = _read_timing(path, stale)
    else:
        started = time.perf_counter()
        # The plan owns this directory: a run of another config (a field changed or added
        # since) is retrained from scratch, never resumed or reused.
        train(cfg, path, resume=True, overwrite=stale)
        timing = _add_train_seconds(path, time.perf_counter() - started, stale)
    started = time.perf_counter()
    result = _evaluate_model(path / "best.pt", splits, max_shift, incons_limit, calibrate_on)
    best = load_checkpoint(path / "best.pt")
    best_epoch = best.get("epoch")
    if isinstance(best_epoch, bool) or not isinstance(best_epoch, int):
        raise CheckpointError(f"{path / 'best.pt'}: expected an integer entry 'epoch' (the "
                              f"epoch it was saved at), got {best_epoch!r}; retrain the run")
    result.update({"config_hash": hash_, "seed": cfg.seed, "epochs": cfg.optim.epochs,
                   "best_epoch": best_epoch, "select_metric": cfg.select_metric.value,
                   "batched": bool(best.get("batched", False)),
                   "curves": _curves(path),
                   "teacher_xy_augmented": True, "augment_patched": patched,
                   "train_s": timing["train_s"], "eval_s": time.perf_counter() - started})
    atomic_write_json(result_path, result)
    return result


def member_eval_job(member_dir: str, splits: Sequence[tuple[str, str, int]],
                    calibrate_on: str = "") -> dict[str, Any]:
    """Evaluate one finished ensemble member on every split (cached in ``result.json``).

    ``calibrate_on``: as for :func:`run_job`.
    """
    import torch

    _as_study_job()
    torch.set_num_threads(1)
    path = Path(member_dir)
    result_path = path / RESULT_NAME
    checkpoint = path / "best.pt"
    stamp = checkpoint.stat().st_mtime
    if result_path.exists():
        old = json.loads(result_path.read_text())
        if old.get("checkpoint_mtime") == stamp and _has_splits(old, splits, calibrate_on):
            return dict(old)
    started = time.perf_counter()
    result = _evaluate_model(checkpoint, splits, 0, 0, calibrate_on)
    train_s = 0.0
    timing = path / "timing.csv"
    if timing.exists():
        lines = timing.read_text().splitlines()
        col = lines[0].split(",").index("epoch_s") if lines else -1
        train_s = sum(float(line.split(",")[col]) for line in lines[1:] if col >= 0)
    result.update({"checkpoint_mtime": stamp, "eval_s": time.perf_counter() - started,
                   "train_s": train_s})
    atomic_write_json(result_path, result)
    return result


def teacher_eval_job(targets: str, val: str, val_limit: int, features: dict[str, Any],
                     ) -> dict[str, Any]:
    """Evaluate a teacher-target set of the report split as predictions (cached beside it)."""
    from teachers.data.formats.shards import read_manifest
    from teachers.data.formats.targets_arrow import num_targets_of
    from teachers.data.view.features import FeatureConfig
    from teachers.evaluate import targets_as_predictions

    _as_study_job()
    path = Path(targets)
    manifest = read_manifest(path) or {}
    stamp = config_hash(manifest)
    result_path = path.parent / f"{path.name}.result.json"
    if result_path.exists():
        old = json.loads(result_path.read_text())
        if old.get("manifest_hash") == stamp:
            return dict(old)
    started = time.perf_counter()
    scenarios = split_scenarios(val, val_limit)
    store = split_store(val, val_limit, build_dataclass(FeatureConfig, features), scenarios)
    xy, conf = targets_as_predictions(path, store, num_targets_of(path))
    result = {**split_metrics(xy, conf, store, scenarios, conf > 0), "manifest_hash": stamp,
              "eval_s": time.perf_counter() - started}
    atomic_write_json(result_path, result)
    return result



#: The one-mode trivial baseline's row.
CV_BASELINE = "constant velocity"
#: Where the trivial baselines' results go under the work directory, by row.
BASELINE_DIRS = {CV_BASELINE: "cv", "constant-velocity fan": "cv-fan"}


def baseline_eval_job(out_dir: str, splits: Sequence[tuple[str, str, int]],
                      features: dict[str, Any], max_shift: int = 0, incons_limit: int = 0
                      ) -> dict[str, dict[str, Any]]:
    """Constant velocity and the turn-rate fan on every split; the fan chosen on ``val``.

    Writes ``OUT/cv/result.json`` and ``OUT/cv-fan/result.json`` (the layout of a run's
    result: ``{"splits": {name: split_metrics(...)}}``), skipped where both exist for these
    splits and features. With ``max_shift``, constant velocity's result also has its
    inconsistency curve s = 1..max_shift on the last split's first ``incons_limit`` windows
    (0: all), as :func:`run_job` measures a run's
    (:func:`teachers.evaluate.constant_velocity_inconsistency_curve`).
    """
    from teachers.data.formats.shards import load_scenarios
    from teachers.data.view.dataset import build_feature_store
    from teachers.data.view.features import FeatureConfig
    from teachers.evaluate import (
        choose_fan,
        constant_velocity_inconsistency_curve,
        constant_velocity_on,
        fan_on,
    )

    _as_study_job()
    out = Path(out_dir)
    # the curve's settings enter the stamp only where asked, so results without it stay valid
    curve_args = {"max_shift": max_shift, "incons_limit": incons_limit} if max_shift else {}
    stamp = config_hash({"splits": [list(s) for s in splits], "features": features,
                         "version": 1, **curve_args})
    paths = {name: out / sub / RESULT_NAME for name, sub in BASELINE_DIRS.items()}
    old = {name: json.loads(p.read_text()) for name, p in paths.items() if p.exists()}
    if len(old) == len(paths) and all(r.get("stamp") == stamp for r in old.values()):
        return old
    cfg = build_dataclass(FeatureConfig, features)
    started = time.perf_counter()
    stores = {}
    for name, shards, limit in splits:
        scenarios = load_scenarios(Path(shards), limit)
        stores[name] = (scenarios, build_feature_store(scenarios, cfg, total=len(scenarios)))
    fan, val_fde = choose_fan(*stores["val"])
    results: dict[str, dict[str, Any]] = {
        CV_BASELINE: {"splits": {}, "stamp": stamp},
        "constant-velocity fan": {"splits": {}, "stamp": stamp, "fan": fan.label(),
                                  "fan_probs": list(fan.probs), "fan_chosen_on": "val",
                                  "fan_val_min_fde_6": val_fde}}
    for name, (scenarios, store) in stores.items():
        cv = constant_velocity_on(scenarios, store)
        results[CV_BASELINE]["splits"][name] = split_metrics(
            cv, np.ones(cv.shape[:2]), store)
        xy, probs = fan_on(scenarios, store, fan)
        results["constant-velocity fan"]["splits"][name] = split_metrics(xy, probs, store)
    if max_shift:
        last = stores[splits[-1][0]][0]
        curve = constant_velocity_inconsistency_curve(
            last[:incons_limit] if incons_limit else last, cfg, max_shift)
        results[CV_BASELINE]["inconsistency"] = {str(k): v for k, v in curve.items()}
        results[CV_BASELINE]["inconsistency_split"] = splits[-1][0]
    for name, result in results.items():
        result["eval_s"] = time.perf_counter() - started
        atomic_write_json(paths[name], result)
    return results


def split_scenario_ids(shards: Path) -> list[str]:
    """The scenario ids of a scenario shard set, in order (its ``scenario_id`` column only)."""
    from teachers.data.formats.shards import read_shard_table, shard_paths

    return [str(sid) for shard in shard_paths(shards)
            for sid in read_shard_table(shard, ["scenario_id"]).column("scenario_id").to_pylist()]


def read_prediction_set(pred_dir: Path, store: Any, split: str, split_ids: Sequence[str],
                        ) -> tuple[np.ndarray, np.ndarray]:
    """One member's prediction shard set as ``store``'s forecasts, in ``store``'s frames.

    Args:
        pred_dir: The prediction shard set (``teachers predictions`` format, one member).
        store: Feature store of the windows evaluated (``split_ids`` or a subset of them).
        split: The split's name, for the messages.
        split_ids: Every scenario id of the split; the set must predict exactly these.

    Returns:
        ``[S, K, T, 2]`` float64 trajectories in the store's focal frames (metres) and
        ``[S, K]`` float64 mode probabilities, in the store's window order.

    Raises:
        PredictionShardError: No shard, a scenario of the split missing or one not in it,
            a scenario predicted twice, or (from the reader) bad rows.
        SchemaVersionError: Shards of another horizon than the store's.
    """
    from teachers.data.formats.predictions_arrow import read_prediction_shard
    from teachers.data.formats.shards import shard_paths
    from teachers.data.view.features import to_frame, to_source

    shards = shard_paths(pred_dir) if pred_dir.is_dir() else []
    if not shards:
        raise PredictionShardError(f"{pred_dir}: no prediction shards (a shard set of the "
                                   f"{split} split's forecasts, DIR/shard-*.parquet)")
    steps = store.arrays["future_xy_m"].shape[1]
    found: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, float]] = {}
    for shard in shards:
        pred = read_prediction_shard(shard, steps)
        for row, sid in enumerate(pred.scenario_ids):
            if sid in found:
                raise PredictionShardError(f"{shard}: scenario {sid} predicted twice in "
                                           f"{pred_dir}")
            found[sid] = (pred.pred_xy_m[row], pred.probs[row], pred.origin_xy_m[row],
                          float(pred.rotation_rad[row]))
    wanted = set(split_ids)
    missing = [sid for sid in split_ids if sid not in found]
    extra = sorted(set(found) - wanted)
    if missing or extra:
        parts = ([f"{len(missing)} of its scenarios missing, e.g. {missing[0]}"] if missing
                 else []) + ([f"{len(extra)} not in it, e.g. {extra[0]}"] if extra else [])
        raise PredictionShardError(f"{pred_dir}: predicts {len(found)} scenarios, the {split} "
                                   f"split has {len(wanted)}: " + "; ".join(parts)
                                   + f"; expected exactly the {split} split's scenario ids")
    ids = list(store.scenario_ids)
    first = found[ids[0]] if ids else None
    xy = np.empty((len(ids), *(first[0].shape if first else (0, steps, 2))), np.float64)
    probs = np.empty((len(ids), first[1].shape[0] if first else 0), np.float64)
    for i, sid in enumerate(ids):
        traj, p, origin, rotation = found[sid]
        # The model that made them may use another frame (another history): via the source.
        source = to_source(traj.astype(np.float64), origin, rotation)
        xy[i] = to_frame(source, store.arrays["origin_xy_m"][i],
                         float(store.arrays["rotation_rad"][i]))
        probs[i] = p
    return xy, probs


def outside_eval_job(out_dir: str, splits: Sequence[tuple[str, str, int]],
                     predictions: Mapping[str, str], features: dict[str, Any],
                     ids_from: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Another model's forecasts (one prediction set per split) evaluated like a run.

    Writes ``OUT/result.json`` (a run's layout: ``{"splits": {name: split_metrics(...)}}``
    plus the prediction sets read), kept where it exists for the same splits, prediction sets
    (by their manifests) and features.

    Args:
        out_dir: The result's directory.
        splits: ``(name, scenario shard set, limit or 0)`` evaluated, val first.
        predictions: Split name -> the prediction shard set of its forecasts.
        features: FeatureConfig values (the study's base features: frames, horizon).
        ids_from: Split name -> the shard set whose scenario ids the prediction set must hold
            exactly, where that is not the evaluated set (the fit check's train windows are
            a subset of the train split; default: the evaluated set).

    Raises:
        PredictionShardError: A set does not hold exactly its split's scenario ids (named),
            or a split has no prediction set.
    """
    from teachers.data.view.features import FeatureConfig

    _as_study_job()
    ids_from = dict(ids_from or {})
    lacking = [name for name, _, _ in splits if name not in predictions]
    if lacking:
        raise PredictionShardError(f"{out_dir}: no prediction set for split(s) {lacking}")
    stamp = config_hash({
        "splits": [[name, path, limit, set_digest(path)] for name, path, limit in splits],
        "predictions": {name: [path, set_digest(path)] for name, path in predictions.items()},
        "ids_from": {name: [path, set_digest(path)] for name, path in ids_from.items()},
        "features": features, "version": 1})
    path = Path(out_dir) / RESULT_NAME
    if path.exists():
        old = json.loads(path.read_text())
        if old.get("stamp") == stamp:
            return dict(old)
    cfg = build_dataclass(FeatureConfig, features)
    started = time.perf_counter()
    result: dict[str, Any] = {"splits": {}, "predictions": dict(predictions), "stamp": stamp}
    for name, shards, limit in splits:
        scenarios = split_scenarios(shards, limit)
        store = split_store(shards, limit, cfg, scenarios)
        ids = split_scenario_ids(Path(ids_from.get(name, shards)))
        xy, probs = read_prediction_set(Path(predictions[name]), store, name, ids)
        result["splits"][name] = split_metrics(xy, probs, store, scenarios)
    result["eval_s"] = time.perf_counter() - started
    atomic_write_json(path, result)
    return result


def fit_check_job(run_dir: str, out_path: str, splits: Sequence[tuple[str, str, int]],
                  ) -> dict[str, Any]:
    """A finished run's ``best.pt`` on the fit check's train windows and val (nothing trained).

    Writes ``out_path`` (``{"splits": {name: split_metrics(...)}, "config_hash": the run's,
    ...}``), kept where it exists for the same checkpoint and shard sets.

    Raises:
        MissingInputError: The run has no ``best.pt`` or ``result.json`` (not finished).
    """
    import torch

    from teachers.data.formats.shards import file_sha256
    from teachers.errors import MissingInputError

    _as_study_job()
    torch.set_num_threads(1)
    run = Path(run_dir)
    checkpoint, result_path = run / "best.pt", run / RESULT_NAME
    if not checkpoint.is_file() or not result_path.is_file():
        raise MissingInputError(f"{run}: no best.pt or result.json (the run has not finished; "
                                "run the study first)")
    sha = file_sha256(checkpoint)
    stamp = config_hash({"checkpoint": sha, "version": 1,
                         "splits": [[n, p, k, set_digest(p)] for n, p, k in splits]})
    out = Path(out_path)
    if out.exists():
        old = json.loads(out.read_text())
        if old.get("stamp") == stamp:
            return dict(old)
    started = time.perf_counter()
    result = _evaluate_model(checkpoint, splits, 0, 0)
    result.update({"stamp": stamp, "checkpoint_sha256": sha, "run": run.name,
                   "config_hash": json.loads(result_path.read_text()).get("config_hash"),
                   "eval_s": time.perf_counter() - started})
    atomic_write_json(out, result)
    return result


def subset_shards(source: Path, out: Path, count: int) -> Path:
    """Write an evenly spaced subset of ``count`` scenarios of a shard set to ``out``.

    A ``count`` of at least the set's size keeps every scenario (a copy, so that the stages
    after it read one fixed path).

    Raises:
        OutputPathError: ``out`` is, lies inside or holds ``source``.
    """
    from teachers.data.formats.shards import (
        ShardSetSpec,
        iter_scenarios,
        read_manifest,
        write_scenario_shards,
    )

    refuse_overlap(out, {"source shard set": source}, "output directory")
    manifest = read_manifest(source)
    if manifest is None:
        raise ConfigError(f"{source}: not a finished shard set (no manifest.json)")
    total = int(manifest["num_rows"])
    keep = set(np.linspace(0, total - 1, min(count, total)).round().astype(int).tolist())
    spec = ShardSetSpec("scenarios", {"subset_of": source.name, "count": len(keep),
                                      "rule": "evenly spaced"},
                        {"source": config_hash(manifest)}, 1000)
    stream = (sc for i, sc in enumerate(iter_scenarios(source)) if i in keep)
    write_scenario_shards(stream, out, spec, overwrite=True)
    return out


def link_members(pred_dir: Path, members: Sequence[str], out: Path) -> Path:
    """A prediction folder of ``members`` only (links to ``pred_dir/<member>``), for cluster.

    The cluster stage takes every member folder of its predictions: this gives it the N
    members of one draw.

    Raises:
        OutputPathError: ``out`` is, lies inside or holds ``pred_dir`` (inside it, ``out``
            would be one more member folder to the cluster stage).
    """
    refuse_overlap(out, {"predictions directory": pred_dir}, "output directory")
    out.mkdir(parents=True, exist_ok=True)
    for mid in members:
        link = out / mid
        if not link.exists():
            link.symlink_to((pred_dir / mid).resolve())
    return out
