"""The ablation driver: one config file -> every run of the paper's ablations -> one report.

Reproduces, at a configurable scale, the paper's Table 3 (components), Table 4 (matching x
similarity of the temporal consistency), the teacher-number study (J), the ensemble-size study
(N), Table 5 (consistency and Teacher-Target Constraints as plug-ins on a second backbone),
Fig. 4 (temporal inconsistency against the shift s) and the ensemble against its best member
and the student trained with it. Steps, each resumable and skipped when done::

    data       import the NGSIM CommonRoad recordings (train/val/test split by recording
               group) and cut evenly spaced subsets of ``train_scenarios`` / ``val_scenarios``
               / ``test_scenarios`` windows
    members    the ensemble: seed x lr grid of MISC models without TTC (ensemble-train)
    predict    every member's predictions of the train and report subsets
    cluster    teacher targets of all members at every J (train), and of N members at J=6
               (report split; several draws of N members), evaluated as predictions
               (``targets_as_predictions``)
    runs       every table row: one TrainConfig (base + overrides), trained with
               ``train(..., resume=True)`` and evaluated on val and test, in parallel

The protocol: every choice (best epoch, by the trainer's ``select_metric``; the best member)
is made on the val split; every table is on the *report split*, the test split when there is
one (``data.test_fraction`` or ``data.test``), val otherwise (and the report says so).
    report     Markdown (``report``) and the Fig. 4 plot (``figure``)

A row is a *recipe* (overrides of the base config); rows of different tables with the same
final config (e.g. Table 3 "+ spatial" and Table 4 bidirectional/FDE) share one run directory.
Every run directory holds ``result.json`` (metrics, inconsistency curve, wall times) once it is
done; the report is rebuilt from those files only, so what it shows is what was measured.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import os
import platform
import shlex
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from teachers.config import build_dataclass, load_config_file
from teachers.data.shards import atomic_write_bytes, atomic_write_json, config_hash
from teachers.errors import ConfigError

logger = logging.getLogger(__name__)

RESULT_NAME = "result.json"
#: Issue targets of the verdict: relative improvements, except ``brier_margin_max`` (metres).
DEFAULT_TARGETS: dict[str, float] = {
    "misc_min_fde_6": 0.15, "misc_min_fde_1": 0.10, "inconsistency_s1": 0.30,
    "ensemble_min_fde_6": 0.05, "student_vs_best_member": 0.03, "brier_margin_max": 0.25}
STATE_NAME = "ablate-state.json"
#: Matching strategies and similarities of Table 4, in the paper's order.
MATCHINGS = ("forward", "backward", "bidirectional", "hungarian")
SIMILARITIES = ("ade", "fde")


@dataclass(frozen=True)
class DataSpec:
    """Where the scenario shards come from.

    Attributes:
        commonroad: CommonRoad XML directory (imported into ``WORKDIR/data/{train,val}-full``);
            ignored when ``train`` and ``val`` are given.
        train: Ready training shard set (instead of importing).
        val: Ready validation shard set (instead of importing).
        test: Ready held-out test shard set ("" for none, unless imported).
        workers: Processes of the CommonRoad import.
        val_fraction: Fraction of recording groups imported as the val split.
        test_fraction: Fraction of recording groups imported as the held-out test split
            (0: no test split; the tables are then on val, where the choices were made).
        split_seed: Seed of the group permutation of the import.
        train_scenarios: Evenly spaced subset of the training windows (0: all).
        val_scenarios: Evenly spaced subset of the validation windows (0: all).
        test_scenarios: Evenly spaced subset of the test windows (0: all).
    """

    commonroad: str = ""
    train: str = ""
    val: str = ""
    test: str = ""
    workers: int = 2
    val_fraction: float = 0.2
    test_fraction: float = 0.0
    split_seed: int = 0
    train_scenarios: int = 0
    val_scenarios: int = 0
    test_scenarios: int = 0

    def __post_init__(self) -> None:
        if min(self.train_scenarios, self.val_scenarios, self.test_scenarios) < 0 or \
                self.workers < 1:
            raise ConfigError("data: train_scenarios, val_scenarios and test_scenarios must "
                              "be >= 0, workers >= 1")
        if not 0 < self.val_fraction < 1 or not 0 <= self.test_fraction < 1 - self.val_fraction:
            raise ConfigError(f"data: val_fraction={self.val_fraction}, test_fraction="
                              f"{self.test_fraction}: expected 0 < val, 0 <= test, val + test "
                              "< 1")

    @property
    def has_test(self) -> bool:
        """Whether the study has a held-out test split."""
        return bool(self.test) if (self.train and self.val) else self.test_fraction > 0


@dataclass(frozen=True)
class EnsembleSpec:
    """The self-ensemble (teacher) of the TTC rows and of the N study.

    Attributes:
        seeds: Seeds of the member grid (outer loop).
        lrs: Learning rates of the member grid (inner loop).
        members: Members trained: the first ``members`` of the grid.
        overrides: Dotted config overrides applied to every member over the base config.
    """

    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    lrs: tuple[float, ...] = (2e-3, 1e-3)
    members: int = 10
    overrides: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 1 <= self.members <= len(self.seeds) * len(self.lrs):
            raise ConfigError(f"ensemble.members={self.members}: expected 1 .. "
                              f"{len(self.seeds) * len(self.lrs)} (seeds x lrs)")


@dataclass(frozen=True)
class AblationConfig:
    """One ablation study.

    Attributes:
        name: Title of the report.
        workdir: Where data, members, targets and runs go (``--workdir`` overrides it).
        report: Markdown report path.
        figure: Fig. 4 PNG path.
        data: Scenario shards.
        base: Nested TrainConfig values shared by every run (paths are filled in here).
        seeds: Seeds of every row of Tables 3, 4 and the J study (Table 5 uses the first).
        other_backbone: Backbone of Table 5 (the base's backbone is the main one); "" leaves
            Table 5 out.
        ensemble: The teacher ensemble.
        teacher_numbers: J of the teacher-number study; its largest is the J of every TTC row.
        member_numbers: N of the ensemble-size study (each <= ``ensemble.members``).
        member_draws: Draws of N members per N < ``ensemble.members`` (members rotated by
            ``members // draws`` per draw), for the spread of the N study.
        matchings: Matching strategies of Table 4.
        similarities: Similarities of Table 4.
        max_shift: Fig. 4 shifts s = 1 .. max_shift (each <= the data's extra steps).
        inconsistency_scenarios: Val scenarios of the inconsistency curve (0: all).
        cluster_restarts: k-means restarts of the cluster stage.
        targets: Issue targets checked in the report's verdict (relative improvements).
        notes: Lines printed verbatim in the report's "Choices made before this run" section:
            what was tried on val before the study (with its numbers and command), so the
            report says why the config is what it is.
    """

    name: str = "ablation"
    workdir: str = "runs/ablate"
    report: str = "docs/RESULTS.md"
    figure: str = "docs/fig4_inconsistency.png"
    data: DataSpec = field(default_factory=DataSpec)
    base: dict[str, Any] = field(default_factory=dict)
    seeds: tuple[int, ...] = (0, 1, 2)
    other_backbone: str = "tpcn"
    ensemble: EnsembleSpec = field(default_factory=EnsembleSpec)
    teacher_numbers: tuple[int, ...] = (1, 3, 6)
    member_numbers: tuple[int, ...] = (1, 3, 5, 10)
    member_draws: int = 3
    matchings: tuple[str, ...] = MATCHINGS
    similarities: tuple[str, ...] = SIMILARITIES
    max_shift: int = 5
    inconsistency_scenarios: int = 0
    cluster_restarts: int = 10
    targets: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_TARGETS))
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.data.commonroad and not (self.data.train and self.data.val):
            raise ConfigError("data: give commonroad (a directory to import) or both train "
                              "and val shard sets")
        if not self.seeds:
            raise ConfigError("seeds: need at least one")
        if not self.teacher_numbers or min(self.teacher_numbers) < 1:
            raise ConfigError("teacher_numbers: need J values >= 1")
        if not self.member_numbers or not all(1 <= n <= self.ensemble.members
                                              for n in self.member_numbers):
            raise ConfigError(f"member_numbers {list(self.member_numbers)}: each must be in "
                              f"1 .. ensemble.members={self.ensemble.members}")
        bad = sorted(set(self.matchings) - set(MATCHINGS)) + \
            sorted(set(self.similarities) - set(SIMILARITIES))
        if bad:
            raise ConfigError(f"matchings/similarities: unknown {bad}")
        if self.max_shift < 1:
            raise ConfigError("max_shift must be >= 1")
        if self.member_draws < 1:
            raise ConfigError("member_draws must be >= 1")

    @property
    def report_split(self) -> str:
        """The split every table is on: ``test`` when there is one, else ``val``."""
        return "test" if self.data.has_test else "val"

    def member_offsets(self, num: int) -> list[int]:
        """Start indices of the draws of ``num`` members (one draw when all are taken)."""
        total = self.ensemble.members
        if num >= total:
            return [0]
        step = max(1, total // self.member_draws)
        return sorted({(k * step) % total for k in range(self.member_draws)})

    @property
    def ttc_j(self) -> int:
        """J of every TTC row (the largest of ``teacher_numbers``)."""
        return max(self.teacher_numbers)


def load_ablation_config(path: Path, workdir: Path | None = None,
                         data: Mapping[str, str] | None = None) -> AblationConfig:
    """Read an ablation config file (YAML/TOML/JSON).

    Args:
        path: The file.
        workdir: Override of its ``workdir``.
        data: Overrides of its ``data`` section (e.g. ready ``train``/``val`` shard sets).

    Raises:
        ConfigError: Unknown keys, wrong types or invalid values (base config included).
    """
    values = load_config_file(path)
    if workdir is not None:
        values["workdir"] = str(workdir)
    if data:
        values["data"] = {**values.get("data", {}), **data}
    cfg = build_dataclass(AblationConfig, values)
    cfg = AblationConfig(**{**cfg.__dict__, "targets": {**DEFAULT_TARGETS, **cfg.targets}})
    from teachers.train.config import train_config_from_dict

    train_config_from_dict(copy.deepcopy(cfg.base))  # fail early on a bad base
    return cfg


# ---------------------------------------------------------------------------------------------
# Plan: recipes -> runs, tables -> rows


@dataclass(frozen=True)
class Recipe:
    """One table row's config: overrides of the base config.

    Attributes:
        key: Unique name (first user's name is the run directory's).
        overrides: Dotted key -> value.
        targets_j: J of the teacher targets the row trains with (0: no TTC).
        headline: Repeated over every seed of the study.
    """

    key: str
    overrides: tuple[tuple[str, Any], ...]
    targets_j: int = 0
    headline: bool = False


@dataclass(frozen=True)
class Row:
    """One row of a report table.

    Attributes:
        label: Row name.
        recipe: Recipe key.
        flags: Extra cells before the metrics (checkmarks, matching, J, ...).
    """

    label: str
    recipe: str
    flags: tuple[str, ...] = ()


@dataclass(frozen=True)
class RunSpec:
    """One training run (a recipe at one seed).

    Attributes:
        run_id: Directory name under ``WORKDIR/runs``.
        recipe: Recipe key that named it (others may share it).
        seed: Seed.
        values: Full nested TrainConfig values.
        targets_j: J of its teacher targets (0: none).
    """

    run_id: str
    recipe: str
    seed: int
    values: dict[str, Any]
    targets_j: int


_NO_ARCH = (("model.use_goal", False), ("model.use_refinement", False))
_GOAL = (("model.use_goal", True), ("model.use_refinement", False))
_GOAL_REF = (("model.use_goal", True), ("model.use_refinement", True))
_TEMPORAL = (("loss.temporal", True),)
_SPATIAL = (("loss.spatial", True),)
_TTC = (("loss.teacher", True),)
_CHECK = "✓"


def recipes(cfg: AblationConfig) -> dict[str, Recipe]:
    """Every recipe of the study, by key."""
    j = cfg.ttc_j
    out = [
        Recipe("t3-baseline", _NO_ARCH, headline=True),
        Recipe("t3-goal", _GOAL, headline=True),
        Recipe("t3-goal-ref", _GOAL_REF, headline=True),
        Recipe("t3-temporal", _GOAL_REF + _TEMPORAL, headline=True),
        Recipe("t3-spatial", _GOAL_REF + _TEMPORAL + _SPATIAL, headline=True),
        Recipe("t3-ttc", _GOAL_REF + _TTC, targets_j=j, headline=True),
        Recipe("t3-misc", _GOAL_REF + _TEMPORAL + _SPATIAL + _TTC, targets_j=j, headline=True),
    ]
    for matching in cfg.matchings:
        for similarity in cfg.similarities:
            out.append(Recipe(f"t4-{matching}-{similarity}", _GOAL_REF + _TEMPORAL + _SPATIAL
                              + (("loss.matching", matching), ("loss.similarity", similarity)),
                              headline=True))
    for num in cfg.teacher_numbers:
        out.append(Recipe(f"j{num}-ttc", _GOAL_REF + _TTC, targets_j=num, headline=True))
    if not cfg.other_backbone:
        return {r.key: r for r in out}
    other = (("model.backbone", cfg.other_backbone),)
    out += [
        Recipe(f"t5-{cfg.other_backbone}-base", other + _GOAL_REF),
        Recipe(f"t5-{cfg.other_backbone}-consistency", other + _GOAL_REF + _TEMPORAL
               + _SPATIAL),
        Recipe(f"t5-{cfg.other_backbone}-ttc", other + _GOAL_REF + _TTC, targets_j=j),
    ]
    return {r.key: r for r in out}


def tables(cfg: AblationConfig) -> dict[str, list[Row]]:
    """The report's tables: title -> rows (recipes by key)."""
    c, o = _CHECK, ""
    t3 = [Row("baseline", "t3-baseline", (o, o, o, o, o)),
          Row("+ goal", "t3-goal", (c, o, o, o, o)),
          Row("+ refinement", "t3-goal-ref", (c, c, o, o, o)),
          Row("+ temporal", "t3-temporal", (c, c, c, o, o)),
          Row("+ spatial", "t3-spatial", (c, c, c, c, o)),
          Row("TTC alone", "t3-ttc", (c, c, o, o, c)),
          Row("full MISC", "t3-misc", (c, c, c, c, c))]
    t4 = [Row(m, f"t4-{m}-{s}", (s.upper(),)) for m in cfg.matchings for s in cfg.similarities]
    tj = [Row(f"J={num}", f"j{num}-ttc", (str(num),)) for num in cfg.teacher_numbers]
    bb = cfg.other_backbone
    t5 = [Row(f"{bb}", f"t5-{bb}-base", (bb, "×", "×")),
          Row(f"{bb} + consistency", f"t5-{bb}-consistency", (bb, c, "×")),
          Row(f"{bb} + TTC", f"t5-{bb}-ttc", (bb, "×", c))]
    return {"table3": t3, "table4": t4, "tableJ": tj, "table5": t5 if bb else []}


def _set(values: dict[str, Any], dotted: str, value: Any) -> None:
    node = values
    parts = dotted.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value


def targets_dir(workdir: Path, split: str, members: int, num_targets: int,
                offset: int = 0) -> Path:
    """Teacher-target shard set of ``members`` members from index ``offset`` at J."""
    draw = f"-o{offset}" if offset else ""
    return workdir / "targets" / f"{split}-N{members}-J{num_targets}{draw}"


def plan_runs(cfg: AblationConfig, workdir: Path, train: Path, val: Path,
              ) -> tuple[list[RunSpec], dict[tuple[str, int], str]]:
    """Every distinct training run, and (recipe, seed) -> run id.

    Recipes whose final configs are equal share one run (the first recipe names it).
    """
    from teachers.train.config import train_config_from_dict

    runs: list[RunSpec] = []
    by_hash: dict[str, str] = {}
    index: dict[tuple[str, int], str] = {}
    for recipe in recipes(cfg).values():
        for seed in cfg.seeds if recipe.headline else cfg.seeds[:1]:
            values = copy.deepcopy(cfg.base)
            for key, value in recipe.overrides:
                _set(values, key, value)
            _set(values, "seed", seed)
            _set(values, "data.train", str(train))
            _set(values, "data.val", str(val))
            if recipe.targets_j:
                _set(values, "data.targets", str(targets_dir(
                    workdir, "train", cfg.ensemble.members, recipe.targets_j)))
            full = train_config_from_dict(copy.deepcopy(values)).to_dict()
            key = config_hash(full)
            if key not in by_hash:
                by_hash[key] = f"{recipe.key}-s{seed}"
                runs.append(RunSpec(by_hash[key], recipe.key, seed, values, recipe.targets_j))
            index[(recipe.key, seed)] = by_hash[key]
    return runs, index


# ---------------------------------------------------------------------------------------------
# Jobs (each runs in a worker process; arguments and results are plain data)


def split_metrics(pred: np.ndarray, probs: np.ndarray, store: Any) -> dict[str, Any]:
    """Metrics of predictions on one split, overall and on its intersection windows.

    Adds ``brier_margin_6`` (brier-minFDE6 - minFDE6 = mean ``(1 - p_best)^2``: 0.69 for
    uniform scores over 6 modes). Intersection windows: the focal agent's last observed
    position or ground-truth future within
    :data:`~teachers.metrics.subsets.DEFAULT_INTERSECTION_RADIUS_M` of a junction lane.
    """
    from teachers.metrics.displacement import summarize
    from teachers.metrics.subsets import near_intersection

    arrays = store.arrays
    gt = arrays["future_xy_m"].astype(np.float64)
    valid = arrays["future_valid"]

    def metrics(keep: np.ndarray) -> dict[str, float]:
        top_ks = tuple(k for k in (1, 6) if k <= pred.shape[1])
        out = {k: float(v) for k, v in summarize(
            pred[keep].astype(np.float64), gt[keep], probs[keep].astype(np.float64),
            valid[keep], top_ks=top_ks).items()}
        if "brier_min_fde_6" in out:
            out["brier_margin_6"] = out["brier_min_fde_6"] - out["min_fde_6"]
        return out

    path = np.concatenate([arrays["agent_xy_m"][:, 0, -1:], arrays["future_xy_m"]], axis=1)
    path_valid = np.concatenate([arrays["agent_valid"][:, 0, -1:], valid], axis=1)
    inter = near_intersection(arrays["lane_xy_m"], arrays["lane_valid"],
                              arrays["lane_is_intersection"], path, path_valid) & valid[:, -1]
    result: dict[str, Any] = {"metrics": metrics(np.ones(len(gt), bool)),
                              "num_scenarios": len(gt), "num_intersection": int(inter.sum())}
    if inter.any():
        result["intersection"] = metrics(inter)
    return result


def _evaluate_model(checkpoint: Path, splits: Sequence[tuple[str, str, int]], max_shift: int,
                    incons_limit: int) -> dict[str, Any]:
    """Metrics of a checkpoint on every split, and its inconsistency curve on the last.

    Args:
        checkpoint: The checkpoint.
        splits: ``(name, shard set, scenario limit or 0)``; the last is the report split.
        max_shift: Curve s = 1..max_shift (0: no curve).
        incons_limit: Scenarios of the curve (0: all).

    Returns:
        ``{"splits": {name: split_metrics(...)}, "inconsistency": {s: m}, ...}``.
    """
    from teachers.data.dataset import build_feature_store
    from teachers.data.shards import load_scenarios
    from teachers.evaluate import inconsistency_curve, predict_store
    from teachers.train.loop import model_from_checkpoint

    model, train_cfg = model_from_checkpoint(checkpoint)
    out: dict[str, Any] = {"splits": {}}
    scenarios: list[Any] = []
    for name, path, limit in splits:
        scenarios = load_scenarios(Path(path), limit)
        store = build_feature_store(scenarios, train_cfg.features, total=len(scenarios))
        pred, probs = predict_store(model, store)
        out["splits"][name] = split_metrics(pred, probs, store)
    curve: dict[int, float] = {}
    if max_shift:
        subset = scenarios[:incons_limit] if incons_limit else scenarios
        curve = inconsistency_curve(model, subset, train_cfg.features, max_shift)
    out["inconsistency"] = {str(k): v for k, v in curve.items()}
    out["inconsistency_split"] = splits[-1][0]
    return out


def _has_splits(result: Mapping[str, Any], splits: Sequence[tuple[str, str, int]]) -> bool:
    return all(name in result.get("splits", {}) for name, _, _ in splits)


def _curves(run_dir: Path) -> dict[str, list[float]]:
    """Per-epoch val metrics of a run, from its ``metrics.csv`` (the training curve)."""
    import csv

    path = run_dir / "metrics.csv"
    if not path.exists():
        return {}
    rows = list(csv.DictReader(path.open()))
    keys = ("val_brier_min_fde_6", "val_min_fde_6", "val_min_fde_1", "train_total")
    return {k: [float(r[k]) for r in rows if r.get(k)] for k in keys if rows and k in rows[0]}


def _augment_teacher_targets() -> bool:
    """Make the trainer's flip/scale augmentation act on the teacher targets too.

    ``teachers.data.dataset.XY_KEYS`` (not this module's file) omits ``teacher_xy_m``, so with
    augmentation on, a mirrored or scaled scene kept its unmirrored, unscaled teacher
    trajectories and TTC pulled predictions towards the wrong side. Until that is fixed there,
    add the key for the runs of this study; a no-op once it is.

    Returns:
        Whether the key had to be added.
    """
    from teachers.data import dataset

    if "teacher_xy_m" in dataset.XY_KEYS:
        return False
    dataset.XY_KEYS = (*dataset.XY_KEYS, "teacher_xy_m")  # type: ignore[assignment]
    return True


def run_job(run_dir: str, values: dict[str, Any], max_shift: int, incons_limit: int,
            splits: Sequence[tuple[str, str, int]]) -> dict[str, Any]:
    """Train (resume, or skip) one run and evaluate it; write and return its result.

    Args:
        run_dir: The run directory.
        values: Full nested TrainConfig values.
        max_shift: Inconsistency curve s = 1..max_shift.
        incons_limit: Scenarios of the curve (0: all), from the report split.
        splits: ``(name, shard set, limit)`` to evaluate on; the last is the report split.

    Returns:
        The content of ``run_dir/result.json``.
    """
    import torch

    from teachers.ensemble.members import is_finished
    from teachers.train.checkpoint import load_checkpoint
    from teachers.train.config import train_config_from_dict
    from teachers.train.loop import train

    os.environ["TEACHERS_NO_PROGRESS"] = "1"
    patched = _augment_teacher_targets()
    path = Path(run_dir)
    cfg = train_config_from_dict(copy.deepcopy(values))
    torch.set_num_threads(cfg.num_threads or 1)
    result_path = path / RESULT_NAME
    hash_ = config_hash(cfg.to_dict())
    if result_path.exists():
        old = json.loads(result_path.read_text())
        if old.get("config_hash") == hash_ and is_finished(path, cfg) and \
                _has_splits(old, splits):
            return dict(old)
    timing_path = path / "ablate-timing.json"
    timing = json.loads(timing_path.read_text()) if timing_path.exists() else {"train_s": 0.0}
    if not is_finished(path, cfg):
        started = time.perf_counter()
        train(cfg, path, resume=True)
        timing["train_s"] = float(timing.get("train_s", 0.0)) + time.perf_counter() - started
        atomic_write_json(timing_path, timing)
    started = time.perf_counter()
    result = _evaluate_model(path / "best.pt", splits, max_shift, incons_limit)
    best_epoch = int(load_checkpoint(path / "best.pt")["epoch"])
    result.update({"config_hash": hash_, "seed": cfg.seed, "epochs": cfg.optim.epochs,
                   "best_epoch": best_epoch, "select_metric": cfg.select_metric.value,
                   "curves": _curves(path),
                   "teacher_xy_augmented": True, "augment_patched": patched,
                   "train_s": timing["train_s"], "eval_s": time.perf_counter() - started})
    atomic_write_json(result_path, result)
    return result


def member_eval_job(member_dir: str, splits: Sequence[tuple[str, str, int]],
                    ) -> dict[str, Any]:
    """Evaluate one finished ensemble member on every split (cached in ``result.json``)."""
    import torch

    os.environ["TEACHERS_NO_PROGRESS"] = "1"
    torch.set_num_threads(1)
    path = Path(member_dir)
    result_path = path / RESULT_NAME
    checkpoint = path / "best.pt"
    stamp = checkpoint.stat().st_mtime
    if result_path.exists():
        old = json.loads(result_path.read_text())
        if old.get("checkpoint_mtime") == stamp and _has_splits(old, splits):
            return dict(old)
    started = time.perf_counter()
    result = _evaluate_model(checkpoint, splits, 0, 0)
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
    from teachers.data.dataset import build_feature_store
    from teachers.data.features import FeatureConfig
    from teachers.data.shards import load_scenarios, read_manifest
    from teachers.evaluate import targets_as_predictions

    os.environ["TEACHERS_NO_PROGRESS"] = "1"
    path = Path(targets)
    manifest = read_manifest(path) or {}
    stamp = config_hash(manifest)
    result_path = path.parent / f"{path.name}.result.json"
    if result_path.exists():
        old = json.loads(result_path.read_text())
        if old.get("manifest_hash") == stamp:
            return dict(old)
    started = time.perf_counter()
    scenarios = load_scenarios(Path(val), val_limit)
    store = build_feature_store(scenarios, build_dataclass(FeatureConfig, features),
                                total=len(scenarios))
    xy, conf = targets_as_predictions(path, store, max_targets=6)
    result = {**split_metrics(xy, conf, store), "manifest_hash": stamp,
              "eval_s": time.perf_counter() - started}
    atomic_write_json(result_path, result)
    return result


# ---------------------------------------------------------------------------------------------
# Stages


def _subset(source: Path, out: Path, count: int) -> Path:
    """An evenly spaced subset of ``count`` scenarios of a shard set (the set itself for 0)."""
    from teachers.data.shards import (
        ShardSetSpec,
        iter_scenarios,
        read_manifest,
        write_scenario_shards,
    )

    manifest = read_manifest(source)
    if manifest is None:
        raise ConfigError(f"{source}: not a finished shard set (no manifest.json)")
    total = int(manifest["num_rows"])
    if not count or count >= total:
        return source
    keep = set(np.linspace(0, total - 1, count).round().astype(int).tolist())
    spec = ShardSetSpec("scenarios", {"subset_of": source.name, "count": len(keep),
                                      "rule": "evenly spaced"},
                        {"source": config_hash(manifest)}, 1000)
    stream = (sc for i, sc in enumerate(iter_scenarios(source)) if i in keep)
    write_scenario_shards(stream, out, spec, overwrite=True)
    return out


def prepare_data(cfg: AblationConfig, workdir: Path) -> dict[str, Any]:
    """The train, val (and test) shard sets the runs use (importing and subsetting).

    Returns:
        ``{"train": path, "val": path, "test": path or None, "counts": {...}}`` with counts
        ``{train_full, val_full, test_full, train, val, test}``.
    """
    from teachers.data.shards import read_manifest

    data = cfg.data
    names = ("train", "val", "test") if data.has_test else ("train", "val")
    if data.train and data.val:
        full = {"train": Path(data.train), "val": Path(data.val)}
        if data.test:
            full["test"] = Path(data.test)
    else:
        from teachers.data.base import convert
        from teachers.data.commonroad import CommonRoadAdapter, CommonRoadConfig, Split

        full = {}
        for split in names:
            out = workdir / "data" / f"{split}-full"
            adapter = CommonRoadAdapter([Path(data.commonroad)], CommonRoadConfig(
                split=Split(split), val_fraction=data.val_fraction,
                test_fraction=data.test_fraction, split_seed=data.split_seed),
                workers=data.workers)
            convert(adapter, out)
            full[split] = out
    limits = {"train": data.train_scenarios, "val": data.val_scenarios,
              "test": data.test_scenarios}
    used = {split: _subset(full[split], workdir / "data" / f"{split}-{limits[split]}",
                           limits[split]) for split in names}
    counts = {}
    for split in names:
        for name, path in ((f"{split}_full", full[split]), (split, used[split])):
            manifest = read_manifest(path)
            counts[name] = int(manifest["num_rows"]) if manifest else 0
    return {"train": used["train"].resolve(), "val": used["val"].resolve(),
            "test": used["test"].resolve() if "test" in used else None, "counts": counts}


def eval_splits(data: Mapping[str, Any]) -> list[tuple[str, str, int]]:
    """``(name, shard set, limit)`` every model is evaluated on; the report split last."""
    out = [("val", str(data["val"]), 0)]
    if data.get("test"):
        out.append(("test", str(data["test"]), 0))
    return out


def _parallel(jobs: int) -> Any:
    from teachers.parallel import Backend, ParallelConfig

    return ParallelConfig(Backend.LOKY, n_jobs=jobs)


def build_ensemble(cfg: AblationConfig, workdir: Path, train: Path, val: Path, jobs: int,
                   report: Path | None = None) -> list[str]:
    """Train the members, predict train and the report split, and cluster every target set.

    Members are selected (best epoch) on ``val``; the N study's teachers are built on
    ``report`` (the test split when there is one, else ``val``).

    Returns:
        Member ids, in grid order.
    """
    from teachers.cluster.stage import ClusterConfig, cluster_targets
    from teachers.ensemble.members import grid_members, train_ensemble
    from teachers.ensemble.predict import predict_ensemble

    base = copy.deepcopy(cfg.base)
    for key, value in cfg.ensemble.overrides.items():
        _set(base, key, value)
    _set(base, "data.train", str(train))
    _set(base, "data.val", str(val))
    members = grid_members(base, list(cfg.ensemble.seeds), list(cfg.ensemble.lrs),
                           cfg.ensemble.members)
    ens_dir = workdir / "ensemble"
    train_ensemble(members, ens_dir, _parallel(jobs))
    ids = [m.member_id for m in members]
    report_split = cfg.report_split
    report = report or val
    for split, shards in (("train", train), (report_split, report)):
        predict_ensemble(ens_dir, shards, workdir / "predictions" / split, ids,
                         num_threads=1, overwrite=True, parallel=_parallel(jobs))
    wanted = [("train", cfg.ensemble.members, j, 0) for j in sorted(set(cfg.teacher_numbers))]
    wanted += [(report_split, n, 6, off) for n in sorted(set(cfg.member_numbers))
               for off in cfg.member_offsets(n)]
    for split, count, num_targets, offset in wanted:
        pred_dir = workdir / "predictions" / split
        if count < len(ids):
            # The cluster stage takes every member folder of PRED: give it the N of the draw.
            draw = f"-o{offset}" if offset else ""
            pred_dir = workdir / "predictions" / f"{split}-first{count}{draw}"
            pred_dir.mkdir(parents=True, exist_ok=True)
            for k in range(count):
                mid = ids[(offset + k) % len(ids)]
                link = pred_dir / mid
                if not link.exists():
                    link.symlink_to((workdir / "predictions" / split / mid).resolve())
        cluster_targets(pred_dir, targets_dir(workdir, split, count, num_targets, offset),
                        ClusterConfig(num_targets=num_targets,
                                      restarts=cfg.cluster_restarts),
                        parallel=_parallel(jobs), overwrite=True)
    return ids


def _run_order(runs: list[RunSpec], cfg: AblationConfig) -> list[RunSpec]:
    """Runs in the order they are started.

    Table 3 at the first seed goes first, then the headline rows' other seeds (their error
    bars carry the verdict), then every other table's rows (a study cut short still has its
    headline rows); within each group the slowest-looking runs first, for load balance.
    """
    other = cfg.other_backbone
    table3 = {row.recipe for row in tables(cfg)["table3"]}

    def group(run: RunSpec) -> int:
        if run.seed == cfg.seeds[0]:
            return 0 if run.recipe in table3 else 2
        return 1

    def cost(run: RunSpec) -> float:
        loss = run.values.get("loss", {})
        model = run.values.get("model", {})
        return (4.0 if model.get("backbone") == other else 1.0) * \
            (1.3 if loss.get("temporal") else 1.0) * (1.2 if loss.get("spatial") else 1.0)

    return sorted(runs, key=lambda r: (group(r), -cost(r)))


@dataclass(frozen=True)
class Outcome:
    """What the study measured, as read back from the work directory.

    Attributes:
        runs: Run id -> result (only finished runs).
        index: (recipe, seed) -> run id.
        members: Member id -> result (only evaluated members).
        teachers: N -> results of the report split's teacher targets (J=6), one per draw
            of N members.
        state: The driver's state file (command, counts, wall times).
    """

    runs: dict[str, dict[str, Any]]
    index: dict[tuple[str, int], str]
    members: dict[str, dict[str, Any]]
    teachers: dict[int, list[dict[str, Any]]]
    state: dict[str, Any]


def _read_json(path: Path) -> dict[str, Any] | None:
    if not path.exists():
        return None
    data = dict(json.loads(path.read_text()))
    data.setdefault("finished_at", path.stat().st_mtime)
    return data


def collect(cfg: AblationConfig, workdir: Path) -> Outcome:
    """Read every finished result under ``workdir`` (nothing is recomputed)."""
    state = _read_json(workdir / STATE_NAME) or {}
    train = Path(state.get("train", workdir / "data" / "train"))
    val = Path(state.get("val", workdir / "data" / "val"))
    split = cfg.report_split
    runs_plan, index = plan_runs(cfg, workdir, train, val)
    runs = {}
    for run in runs_plan:
        result = _on_split(_read_json(workdir / "runs" / run.run_id / RESULT_NAME), split)
        # A TTC run trained before its teacher targets were augmented with the scene is void.
        if result is not None and (result.get("teacher_xy_augmented") or not run.targets_j):
            runs[run.run_id] = result
    members = {}
    for mid in state.get("members", []):
        result = _on_split(_read_json(workdir / "ensemble" / mid / RESULT_NAME), split)
        if result is not None:
            members[mid] = result
    teachers: dict[int, list[dict[str, Any]]] = {}
    for num in cfg.member_numbers:
        for offset in cfg.member_offsets(num):
            path = targets_dir(workdir, split, num, 6, offset)
            result = _read_json(path.parent / f"{path.name}.result.json")
            if result is not None and "num_intersection" in result:
                teachers.setdefault(num, []).append(result)
    return Outcome(runs, index, members, teachers, state)


def _on_split(result: dict[str, Any] | None, split: str) -> dict[str, Any] | None:
    """A result with ``metrics`` (and ``intersection``) of ``split``, ``val_metrics`` of val.

    Results evaluated before the split protocol (no ``splits``) count as not finished.
    """
    if result is None or split not in result.get("splits", {}):
        return None
    chosen = result["splits"][split]
    return {**result, "metrics": chosen["metrics"],
            "intersection": chosen.get("intersection", {}),
            "num_intersection": chosen.get("num_intersection", 0),
            "val_metrics": result["splits"]["val"]["metrics"]}


def run_ablation(cfg: AblationConfig, workdir: Path, jobs: int = 2,
                 echo: Callable[[str], None] = print, command: str = "") -> str:
    """Run every step of the study that is not done yet, then write the report.

    Args:
        cfg: The study.
        workdir: Work directory (data, ensemble, targets, runs).
        jobs: Concurrent jobs (one torch thread each).
        echo: Where progress lines go.
        command: The command line, recorded in the report.

    Returns:
        The report's Markdown.
    """
    os.environ["TEACHERS_NO_PROGRESS"] = "1"
    workdir.mkdir(parents=True, exist_ok=True)
    state_path = workdir / STATE_NAME
    state = _read_json(state_path) or {}
    session_start = time.time()
    state.update({"command": command or state.get("command", ""), "jobs": jobs,
                  "sessions": [*state.get("sessions", []), {"start": session_start}]})
    steps: dict[str, float] = dict(state.get("steps_s", {}))

    def step_done(name: str, started: float) -> None:
        steps[name] = steps.get(name, 0.0) + time.perf_counter() - started
        state["steps_s"] = steps
        state["sessions"][-1]["end"] = time.time()
        atomic_write_json(state_path, state)

    t0 = time.perf_counter()
    echo("data: preparing shard sets")
    data = prepare_data(cfg, workdir)
    train, val, test, counts = data["train"], data["val"], data["test"], data["counts"]
    splits = eval_splits(data)
    report = Path(splits[-1][1])
    state.update({"train": str(train), "val": str(val), "test": str(test) if test else "",
                  "counts": counts, "report_split": cfg.report_split})
    step_done("data", t0)
    echo("data: " + " / ".join(f"{counts[s]} {s}" for s in ("train", "val", "test")
                               if s in counts) + " windows")

    t0 = time.perf_counter()
    echo(f"ensemble: {cfg.ensemble.members} members, predictions, teacher targets")
    ids = build_ensemble(cfg, workdir, train, val, jobs, report)
    state["members"] = ids
    step_done("ensemble", t0)

    t0 = time.perf_counter()
    member_jobs = [(str(workdir / "ensemble" / mid), splits) for mid in ids]
    from teachers.parallel import run_parallel

    features = copy.deepcopy(cfg.base.get("features", {}))
    teacher_jobs = [(str(targets_dir(workdir, cfg.report_split, n, 6, off)), str(report), 0,
                     features)
                    for n in sorted(set(cfg.member_numbers)) for off in cfg.member_offsets(n)]
    run_parallel(member_eval_job, member_jobs, _parallel(jobs))
    run_parallel(teacher_eval_job, teacher_jobs, _parallel(jobs))
    step_done("ensemble-eval", t0)

    t0 = time.perf_counter()
    runs, _ = plan_runs(cfg, workdir, train, val)
    ordered = _run_order(runs, cfg)
    echo(f"runs: {len(ordered)} training runs on {jobs} jobs")
    run_parallel(run_job, [(str(workdir / "runs" / r.run_id), r.values, cfg.max_shift,
                            cfg.inconsistency_scenarios, splits) for r in ordered],
                 _parallel(jobs))
    step_done("runs", t0)
    return write_outputs(cfg, workdir)


def write_outputs(cfg: AblationConfig, workdir: Path, report: Path | None = None,
                  figure: Path | None = None) -> str:
    """Write the report and the Fig. 4 plot from what finished under ``workdir``."""
    outcome = collect(cfg, workdir)
    report = report or Path(cfg.report)
    figure = figure or Path(cfg.figure)
    plotted = plot_inconsistency(outcome, cfg, figure)
    plot_curves(outcome, cfg, figure.with_name("training_curves.png"))
    text = render_report(cfg, outcome, figure if plotted else None, report)
    report.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(report, text.encode())
    return text


# ---------------------------------------------------------------------------------------------
# Report (pure: outcome -> Markdown)

_METRICS_34 = (("min_ade_1", "minADE1"), ("min_fde_1", "minFDE1"), ("mr_1", "MR1"),
               ("min_ade_6", "minADE6"), ("min_fde_6", "minFDE6"), ("mr_6", "MR6"),
               ("brier_min_fde_6", "brier-minFDE6"), ("brier_margin_6", "brier−minFDE6"))


def _values(outcome: Outcome, recipe: str, seeds: Sequence[int]) -> list[dict[str, Any]]:
    out = []
    for seed in seeds:
        run_id = outcome.index.get((recipe, seed))
        if run_id and run_id in outcome.runs:
            out.append(outcome.runs[run_id])
    return out


def _stats(results: Sequence[Mapping[str, Any]], metric: str,
           key: str = "metrics") -> tuple[float, float, int]:
    """Mean, sample std and count of ``metric`` over results (``key``: which metrics)."""
    vals = [float(r[key][metric]) for r in results if metric in r.get(key, {})]
    if not vals:
        return math.nan, math.nan, 0
    return float(np.mean(vals)), float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0, \
        len(vals)


def _fmt(mean: float, std: float, count: int) -> str:
    if count == 0 or math.isnan(mean):
        return "—"
    return f"{mean:.3f} ± {std:.3f}" if count > 1 else f"{mean:.3f}"


def _rel(value: float, ref: float) -> str:
    if math.isnan(value) or math.isnan(ref) or ref == 0:
        return "—"
    return f"{100.0 * (value - ref) / ref:+.1f}%"


def _row_seeds(cfg: AblationConfig, recipe: str) -> Sequence[int]:
    return cfg.seeds if recipes(cfg)[recipe].headline else cfg.seeds[:1]


def _metric_table(cfg: AblationConfig, outcome: Outcome, rows: list[Row],
                  flag_names: Sequence[str], reference: str | None,
                  metrics: Sequence[tuple[str, str]] = _METRICS_34,
                  key: str = "metrics") -> list[str]:
    first = "matching" if list(flag_names) == ["similarity"] else "row"
    head = [first, *flag_names, *(m[1] for m in metrics), "ΔminFDE1", "ΔminFDE6", "seeds",
            "wall s/run"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    ref = _values(outcome, reference, _row_seeds(cfg, reference)) if reference else []
    ref1, ref6 = _stats(ref, "min_fde_1", key)[0], _stats(ref, "min_fde_6", key)[0]
    for row in rows:
        seeds = _row_seeds(cfg, row.recipe)
        results = _values(outcome, row.recipe, seeds)
        if not results:
            cells = ["not finished"] + ["—"] * (len(metrics) + 1) + [f"0/{len(seeds)}", "—"]
        else:
            cells = [_fmt(*_stats(results, m, key)) for m, _ in metrics]
            cells += [_rel(_stats(results, "min_fde_1", key)[0], ref1),
                      _rel(_stats(results, "min_fde_6", key)[0], ref6)]
            wall = np.mean([r.get("train_s", 0.0) + r.get("eval_s", 0.0) for r in results])
            cells += [f"{len(results)}/{len(seeds)}", f"{wall:.0f}"]
        lines.append("| " + " | ".join([row.label, *row.flags, *cells]) + " |")
    return lines


def _check(ok: bool | None) -> str:
    return "**reproduces**" if ok else ("**does not reproduce**" if ok is not None
                                        else "**not measured** (runs missing)")


def _improvement(value: float, ref: float) -> float:
    return (ref - value) / ref if ref and not (math.isnan(value) or math.isnan(ref)) \
        else math.nan


#: Metric that picks the best member, on the val split (the official ranking metric).
MEMBER_SELECT_METRIC = "brier_min_fde_6"


def _best_member(outcome: Outcome) -> tuple[str, dict[str, Any]] | None:
    """The member with the lowest val brier-minFDE6 (chosen on val, reported on test)."""
    if not outcome.members:
        return None
    mid = min(outcome.members,
              key=lambda m: outcome.members[m]["val_metrics"][MEMBER_SELECT_METRIC])
    return mid, outcome.members[mid]


def _teacher_stats(outcome: Outcome, num: int, metric: str,
                   key: str = "metrics") -> tuple[float, float, int]:
    return _stats(outcome.teachers.get(num, []), metric, key)


def _curve(outcome: Outcome, cfg: AblationConfig, recipe: str,
           ) -> tuple[list[int], list[float], list[float]]:
    results = _values(outcome, recipe, _row_seeds(cfg, recipe))
    shifts, means, stds = [], [], []
    for s in range(1, cfg.max_shift + 1):
        vals = [float(r["inconsistency"][str(s)]) for r in results
                if str(s) in r.get("inconsistency", {})]
        if vals:
            shifts.append(s)
            means.append(float(np.mean(vals)))
            stds.append(float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0)
    return shifts, means, stds


#: Fig. 4 curves: recipe -> legend (without / with temporal consistency).
_FIG4 = (("t3-goal-ref", "goal + ref., no temporal consistency"),
         ("t3-temporal", "goal + ref. + temporal consistency"),
         ("t3-ttc", "TTC alone (no temporal consistency)"),
         ("t3-misc", "full MISC (temporal + spatial + TTC)"))


def _save_figure(fig: Any, ax: Any, path: Path) -> None:
    """Grid, legend, tight layout; write ``path`` (creating its folder) and close."""
    import matplotlib.pyplot as plt

    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def plot_inconsistency(outcome: Outcome, cfg: AblationConfig, path: Path) -> bool:
    """Fig. 4: inconsistency (m) against s, with and without temporal consistency.

    Returns:
        Whether a curve was drawn (False: no finished run has one; no file written).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = [(label, *_curve(outcome, cfg, recipe)) for recipe, label in _FIG4]
    curves = [c for c in curves if c[1]]
    if not curves:
        return False
    fig, ax = plt.subplots(figsize=(5.5, 3.8), dpi=120)
    for (label, shifts, means, stds), style in zip(curves, ("o--", "o-", "s--", "s-"),
                                                   strict=False):
        ax.errorbar(shifts, means, yerr=stds, fmt=style, capsize=3, label=label)
    ax.set_xlabel("time shift s (frames)")
    ax.set_ylabel("temporal inconsistency, L2 (m)")
    ax.set_title(f"{cfg.name}\ninconsistency vs shift, mean ± std over seeds", fontsize=9)
    ax.set_xticks(range(1, cfg.max_shift + 1))
    ax.set_ylim(bottom=0)
    _save_figure(fig, ax, path)
    return True


def plot_curves(outcome: Outcome, cfg: AblationConfig, path: Path) -> bool:
    """Val brier-minFDE6 per epoch of the Table 3 rows (mean over seeds), best epochs marked.

    Returns:
        Whether a curve was drawn (False: no finished run has one; no file written).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    drawn = False
    fig, ax = plt.subplots(figsize=(6.0, 3.8), dpi=120)
    for row in tables(cfg)["table3"]:
        results = _values(outcome, row.recipe, _row_seeds(cfg, row.recipe))
        series = [r["curves"]["val_brier_min_fde_6"] for r in results
                  if r.get("curves", {}).get("val_brier_min_fde_6")]
        if not series:
            continue
        length = min(len(x) for x in series)
        mean = np.mean([x[:length] for x in series], axis=0)
        epochs = np.arange(1, length + 1)
        (line,) = ax.plot(epochs, mean, "-", label=f"{row.label} ({len(series)} seeds)")
        best = [int(r["best_epoch"]) for r in results if "best_epoch" in r]
        ax.plot([b + 1 for b in best if b < length], [mean[b] for b in best if b < length],
                "o", color=line.get_color(), ms=4)
        drawn = True
    if not drawn:
        plt.close(fig)
        return False
    ax.set_xlabel("epoch")
    ax.set_ylabel("val brier-minFDE6")
    ax.set_title(f"{cfg.name}: training curves (dots: best epochs)", fontsize=9)
    _save_figure(fig, ax, path)
    return True


def _intersection_count(outcome: Outcome) -> str:
    counts = {(int(r.get("num_intersection", 0)), int(r["metrics"].get("num_scenarios", 0)))
              for r in outcome.runs.values()}
    if not counts:
        return "? (no run finished)"
    inter, total = max(counts)
    return f"{inter} ({100.0 * inter / max(total, 1):.0f}%)"


def _best_epochs(cfg: AblationConfig, outcome: Outcome) -> str:
    parts = []
    for row in tables(cfg)["table3"]:
        results = _values(outcome, row.recipe, _row_seeds(cfg, row.recipe))
        best = [str(int(r["best_epoch"]) + 1) for r in results if "best_epoch" in r]
        if best:
            parts.append(f"{row.label}: {', '.join(best)}")
    epochs = cfg.base.get("optim", {}).get("epochs", 10)
    return (f"Best epochs (1-based, of {epochs}) per seed: " + "; ".join(parts) + "."
            if parts else "")


def _hardware(state: Mapping[str, Any]) -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import torch

    return (f"{os.cpu_count()} CPU cores visible ({cpu}), shared with other work; "
            f"{state.get('jobs', '?')} concurrent jobs with 1 torch thread each; no GPU; "
            f"torch {torch.__version__}, Python {platform.python_version()}")


def render_report(cfg: AblationConfig, outcome: Outcome, figure: Path | None,
                  report_path: Path) -> str:
    """The Markdown report of a (possibly partial) study."""
    st = outcome.state
    counts = st.get("counts", {})
    base = cfg.base
    model = base.get("model", {})
    optim = base.get("optim", {})
    feats = base.get("features", {})
    tb = tables(cfg)
    split = cfg.report_split
    planned, _ = plan_runs(cfg, Path(cfg.workdir), Path("train"), Path("val"))
    done = len(outcome.runs)
    steps = st.get("steps_s", {})
    total_s = _elapsed_s(st, outcome)
    lines = [f"# Ablations on recorded traffic: {cfg.name}", "",
             "Generated by `teachers ablate` from the results under the work directory; every "
             "number below was measured by that run (nothing is copied from the paper). "
             "Rows marked *not finished* did not complete in the time given.", "",
             "## Setup", "",
             f"- Command: `{st.get('command', '?')}`",
             f"- Data: {_source(cfg)}; " + ", ".join(
                 f"{counts.get(s, '?')} {s} windows (of {counts.get(s + '_full', '?')})"
                 for s in ("train", "val", "test") if s in counts or s != "test")
             + f"; {feats.get('history_steps', 20)} observed / "
             f"{feats.get('future_steps', 30)} predicted steps at 10 Hz.",
             f"- **Protocol: every table is on the {split} split.** "
             + ("The test recording groups are never used for a choice: the best epoch of "
                "every run is picked by the trainer's `select_metric` on val, the best member "
                "by val brier-minFDE6, J, N and every hyper-parameter are fixed in the config "
                "before any run." if split == "test" else
                "There is no test split: the best epochs were chosen on these same windows, "
                "which flatters every row."),
             f"- Model: backbone `{model.get('backbone', 'tpcn')}`"
             + (f" (Table 5: `{cfg.other_backbone}`)" if cfg.other_backbone else "")
             + f", hidden_dim {model.get('hidden_dim', 64)}, K=6 modes, mode scorer "
             f"`{model.get('scorer', 'joint')}`, classification loss "
             f"`{base.get('loss', {}).get('cls_loss', 'cross_entropy')}`; "
             f"{optim.get('epochs', 10)} epochs, batch {optim.get('batch_size', 32)}, "
             f"lr {optim.get('lr', 1e-3)}; best epoch by val "
             f"`{base.get('select_metric', 'brier_min_fde_6')}`.",
             f"- Seeds: every row of Tables 3, 4 and the J study over seeds {list(cfg.seeds)}, "
             "shown as mean ± sample std"
             + (f"; Table 5 is one run at seed {cfg.seeds[0]}." if cfg.other_backbone else "."),
             f"- Teachers: {cfg.ensemble.members} members (seeds {list(cfg.ensemble.seeds)} x "
             f"lrs {list(cfg.ensemble.lrs)}, first {cfg.ensemble.members}; overrides "
             f"{dict(cfg.ensemble.overrides) or 'none'}), weighted k-means (J as stated; TTC "
             f"rows use J={cfg.ttc_j} from all members); the N study takes "
             f"{cfg.member_draws} draws of N members (rotated) per N.",
             f"- Hardware: {_hardware(st)}.",
             *(["- Augmentation and TTC: the trainer's flip/scale augmentation did not act on "
                "the teacher targets (`teachers.data.dataset.XY_KEYS` lacks `teacher_xy_m`), "
                "so a mirrored scene kept unmirrored teachers; the TTC runs here were trained "
                "with the key added by the driver (`teachers.ablate._augment_teacher_targets`)."]
               if any(r.get("augment_patched") for r in outcome.runs.values()) else []),
             f"- Wall time: {total_s / 60:.1f} min from the first start to the last result "
             f"written, over {len(st.get('sessions', []))} session(s) of the driver (a re-run "
             "keeps finished runs and resumes interrupted ones; step times are summed over "
             "sessions, the runs step of an interrupted session excluded; steps: "
             + (", ".join(f"{k} {v / 60:.1f} min" for k, v in steps.items()) or "none")
             + f"); {done}/{len(planned)} training "
             "runs finished. Per-row wall time (train + evaluate, per run, one core each, "
             f"{st.get('jobs', '?')} runs at a time) is in the tables.",
             f"- Metrics on the {split} windows: minADE/minFDE (m) of the most probable mode "
             "(K=1) and the best of six (K=6), miss rate (FDE > 2 m), brier-minFDE6, and "
             "brier−minFDE6 = mean (1 − p_best)² (0.69 when the scores are uniform over six "
             "modes, 0.25 at p_best = 0.5); Δ = relative change of minFDE against the table's "
             "reference row (negative is better).",
             f"- Intersection windows: the focal agent's last observed position or ground-truth "
             f"future within 5 m of a junction lane (2018b maps carry no lanelet types: "
             f"junction lanes are derived from the lane graph, forks, merges and crossing "
             f"centerlines); {_intersection_count(outcome)} of the {split} windows.",
             ""]
    if cfg.notes:
        lines += ["## Choices made before this run (on val)", "",
                  *(f"- {note}" for note in cfg.notes), ""]
    lines += ["## Table 3: components", "",
              "Reference row: baseline (no goal, no refinement).", ""]
    lines += _metric_table(cfg, outcome, tb["table3"],
                           ["Goal", "Ref.", "Temp.", "Spatial", "TTC"], "t3-baseline")
    lines += ["", "### Table 3 on the intersection windows alone", ""]
    lines += _metric_table(cfg, outcome, tb["table3"],
                           ["Goal", "Ref.", "Temp.", "Spatial", "TTC"], "t3-baseline",
                           key="intersection")
    lines += ["", "## Table 4: matching strategy x similarity of the temporal consistency", "",
              "Goal + refinement + temporal + spatial, no TTC. Reference row: "
              "Table 3 \"+ refinement\" (no consistency).", ""]
    lines += _metric_table(cfg, outcome, tb["table4"], ["similarity"], "t3-goal-ref")
    lines += ["", "## Teacher number J", "",
              f"TTC alone (goal + refinement + TTC), targets of all {cfg.ensemble.members} "
              "members clustered at J. Reference row: Table 3 \"+ refinement\" "
              "(no TTC).", ""]
    lines += _metric_table(cfg, outcome, tb["tableJ"], ["J"], "t3-goal-ref")
    lines += ["", "### Teacher number J on the intersection windows alone", ""]
    lines += _metric_table(cfg, outcome, tb["tableJ"], ["J"], "t3-goal-ref",
                           key="intersection")
    lines += ["", "## Ensemble size N (teachers used directly as predictions)", "",
              f"N members clustered at J=6 on the {split} windows, evaluated with "
              "`targets_as_predictions`; mean ± std over the draws of N members. Reference "
              "row: the smallest N.", ""]
    lines += _teacher_table(cfg, outcome)
    lines += ["", "### Ensemble size N on the intersection windows alone", ""]
    lines += _teacher_table(cfg, outcome, key="intersection")
    if cfg.other_backbone:
        lines += ["", f"## Table 5: plug-ins on the second backbone ({cfg.other_backbone})",
                  "", "The goal + refinement head on the other backbone, without constraints, "
                  "with Dual Consistency Constraints (temporal + spatial), and with TTC alone; "
                  "one seed. Reference row: that backbone without constraints.", ""]
        lines += _metric_table(cfg, outcome, tb["table5"], ["backbone", "consistency", "TTC"],
                               f"t5-{cfg.other_backbone}-base")
    lines += ["", "## Ensemble vs its best member vs the student", ""]
    lines += _ensemble_table(cfg, outcome)
    curves = figure.with_name("training_curves.png") if figure is not None else None
    lines += ["", "## Training curves", "",
              "Val brier-minFDE6 per epoch (mean over seeds) of the Table 3 rows; the marked "
              "epoch of each run is its best.pt. " + _best_epochs(cfg, outcome), ""]
    if curves is not None and curves.exists():
        rel = os.path.relpath(curves.resolve(), report_path.resolve().parent)
        lines += [f"![training curves]({rel})", ""]
    lines += ["", "## Fig. 4: temporal inconsistency against the shift s", ""]
    if figure is not None:
        rel = os.path.relpath(figure.resolve(), report_path.resolve().parent)
        lines += [f"![temporal inconsistency vs s]({rel})", ""]
    lines += _fig4_table(cfg, outcome)
    lines += ["", "## Where the paper's effects reproduce", ""]
    lines += _verdict(cfg, outcome)
    lines += _void_runs(Path(cfg.workdir))
    return "\n".join(lines) + "\n"


def _void_runs(workdir: Path) -> list[str]:
    """Runs set aside under ``workdir/void-*`` (trained with a known bug), for the record."""
    found = []
    for path in sorted(workdir.glob("void-*/*/" + RESULT_NAME)):
        m = json.loads(path.read_text())["metrics"]
        found.append(f"- `{path.parent.parent.name}/{path.parent.name}`: minFDE1 "
                     f"{m['min_fde_1']:.3f}, minFDE6 {m['min_fde_6']:.3f}, brier-minFDE6 "
                     f"{m['brier_min_fde_6']:.3f}")
    if not found:
        return []
    return ["", "## Void runs (not in the tables)", "",
            "Trained before the teacher targets were augmented with their scene (see Setup); "
            "kept to show the size of that bug's effect:", "", *found]


def _elapsed_s(state: Mapping[str, Any], outcome: Outcome) -> float:
    """Seconds from the first session's start to the last result written (or step ended)."""
    sessions = state.get("sessions", [])
    if not sessions:
        return math.nan
    ends = [float(s.get("end", s["start"])) for s in sessions]
    ends += [float(r["finished_at"]) for r in outcome.runs.values() if "finished_at" in r]
    ends += [float(r["finished_at"]) for r in outcome.members.values() if "finished_at" in r]
    return max(ends) - float(sessions[0]["start"])


def _source(cfg: AblationConfig) -> str:
    if cfg.data.train and cfg.data.val:
        sets = [cfg.data.train, cfg.data.val] + ([cfg.data.test] if cfg.data.test else [])
        return "ready shard sets " + " / ".join(f"`{x}`" for x in sets)
    d = cfg.data
    test = f", {d.test_fraction:g} test" if d.test_fraction else ""
    return (f"CommonRoad recordings `{d.commonroad}` (NGSIM), split by recording group "
            f"({d.val_fraction:g} of the groups val{test}, the rest train; split seed "
            f"{d.split_seed})")


def _teacher_table(cfg: AblationConfig, outcome: Outcome, key: str = "metrics") -> list[str]:
    metrics = _METRICS_34
    head = ["N", *(m[1] for m in metrics), "ΔminFDE1", "ΔminFDE6", "draws"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    first = min(cfg.member_numbers)
    ref1 = _teacher_stats(outcome, first, "min_fde_1", key)[0]
    ref6 = _teacher_stats(outcome, first, "min_fde_6", key)[0]
    for num in sorted(set(cfg.member_numbers)):
        planned = len(cfg.member_offsets(num))
        if not outcome.teachers.get(num):
            lines.append(f"| {num} | not finished |" + " — |" * (len(metrics) + 1)
                         + f" 0/{planned} |")
            continue
        cells = [_fmt(*_teacher_stats(outcome, num, k, key)) for k, _ in metrics]
        cells += [_rel(_teacher_stats(outcome, num, "min_fde_1", key)[0], ref1),
                  _rel(_teacher_stats(outcome, num, "min_fde_6", key)[0], ref6),
                  f"{len(outcome.teachers[num])}/{planned}"]
        lines.append(f"| {num} | " + " | ".join(cells) + " |")
    return lines


def _ensemble_table(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    metrics = _METRICS_34
    head = ["model", *(m[1] for m in metrics), "ΔminFDE6 vs best member"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    best = _best_member(outcome)
    ref6 = best[1]["metrics"]["min_fde_6"] if best else math.nan
    rows: list[tuple[str, list[dict[str, Any]]]] = []
    rows.append((f"best member ({best[0]}, chosen on val)" if best else "best member",
                 [best[1]] if best else []))
    rows.append((f"all {len(outcome.members)} members (mean ± std)",
                 list(outcome.members.values())))
    top = max(cfg.member_numbers)
    rows.append((f"ensemble (N={top} teachers, J=6, as predictions)",
                 outcome.teachers.get(top, [])))
    student = _values(outcome, "t3-misc", cfg.seeds)
    rows.append((f"student: full MISC ({len(student)} seeds)", student))
    for name, results in rows:
        if not results:
            lines.append(f"| {name} | not finished |" + " — |" * len(metrics))
            continue
        cells = [_fmt(*_stats(results, k)) for k, _ in metrics]
        lines.append(f"| {name} | " + " | ".join(cells)
                     + f" | {_rel(_stats(results, 'min_fde_6')[0], ref6)} |")
    lines += ["", f"Members ({cfg.report_split}, minFDE6; val brier-minFDE6 in brackets, the "
              "metric that picks the best member): " + (", ".join(
                  f"{mid} {r['metrics']['min_fde_6']:.3f} "
                  f"[{r['val_metrics'][MEMBER_SELECT_METRIC]:.3f}]"
                  for mid, r in sorted(outcome.members.items())) or "none finished") + "."]
    return lines


def _fig4_table(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    head = ["row", *(f"s={s}" for s in range(1, cfg.max_shift + 1))]
    lines = ["Average L2 (m) between overlapping waypoints of the predictions for a window and "
             "the window shifted by s frames, per matched mode; mean ± std over seeds.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for recipe, label in _FIG4:
        shifts, means, stds = _curve(outcome, cfg, recipe)
        got = dict(zip(shifts, zip(means, stds, strict=True), strict=True))
        n = len(_values(outcome, recipe, _row_seeds(cfg, recipe)))
        cells = [_fmt(got[s][0], got[s][1], n) if s in got else "—"
                 for s in range(1, cfg.max_shift + 1)]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def _significant(new: Sequence[Mapping[str, Any]], ref: Sequence[Mapping[str, Any]],
                 metric: str, ref_std: float | None = None) -> tuple[float, float]:
    """``(ref mean - new mean, its standard error)``; lower metric values are better.

    The standard error is ``sqrt(s_new^2 / n_new + s_ref^2 / n_ref)``; a single run takes
    ``ref_std`` (the seed spread of its kind, e.g. over the members) as its std when given,
    else counts as 0 (and the verdict says how many runs it rests on).
    """
    m_new, s_new, n_new = _stats(new, metric)
    m_ref, s_ref, n_ref = _stats(ref, metric)
    if n_ref == 1 and ref_std is not None:
        s_ref = ref_std
    se = math.sqrt((s_new ** 2 / n_new if n_new else 0.0) + (s_ref ** 2 / n_ref if n_ref else 0.0))
    return m_ref - m_new, se


def _judge(gain: float, goal: float, diff: float, se: float) -> str:
    """The verdict of one comparison: the target met beyond twice the standard error."""
    if math.isnan(gain):
        return _check(None)
    if se > 0 and abs(diff) <= 2 * se:
        return "**within noise** (|difference| <= 2 SE)"
    if gain >= goal:
        return "**reproduces**" if se > 0 else "**reproduces** (single runs, no error bar)"
    return "**does not reproduce**"


def _verdict(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    t = cfg.targets
    seeds = cfg.seeds
    split = cfg.report_split
    base = _values(outcome, "t3-baseline", seeds)
    misc = _values(outcome, "t3-misc", seeds)
    lines = [f"Issue targets on the {split} split (relative improvements, means over seeds; a "
             "target reproduces only where it is met and the difference exceeds twice its "
             "standard error):", ""]
    member_std = {m: _stats(list(outcome.members.values()), m)[1]
                  for m in ("min_fde_6", "min_fde_1", "brier_min_fde_6")}

    def target(label: str, new: list[dict[str, Any]], ref: list[dict[str, Any]],
               metric: str, goal: float, ref_std: float | None = None) -> None:
        if not new or not ref:
            lines.append(f"- {label}: {_check(None)}.")
            return
        m_new, s_new, n_new = _stats(new, metric)
        m_ref, s_ref, n_ref = _stats(ref, metric)
        gain = _improvement(m_new, m_ref)
        diff, se = _significant(new, ref, metric, ref_std)
        lines.append(f"- {label}: measured {100 * gain:.1f}% (target >= {100 * goal:.0f}%; "
                     f"{metric} {m_ref:.3f} ± {s_ref:.3f} (n={n_ref}) -> {m_new:.3f} ± "
                     f"{s_new:.3f} (n={n_new}); difference {diff:.3f} ± {se:.3f} SE): "
                     f"{_judge(gain, goal, diff, se)}.")

    margin_rows = [r for r in (*tables(cfg)["table3"][1:], *tables(cfg)["tableJ"])]
    worst = []
    for row in margin_rows:
        results = _values(outcome, row.recipe, _row_seeds(cfg, row.recipe))
        mean = _stats(results, "brier_margin_6")[0]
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
        lines.append(f"- brier−minFDE6 of the goal/refinement rows: {_check(None)}.")
    target("Full MISC vs baseline, minFDE6", misc, base, "min_fde_6", t["misc_min_fde_6"])
    target("Full MISC vs baseline, minFDE1", misc, base, "min_fde_1", t["misc_min_fde_1"])
    no_t = _curve(outcome, cfg, "t3-goal-ref")
    with_t = _curve(outcome, cfg, "t3-temporal")
    if no_t[0] and with_t[0] and no_t[0][0] == 1 and with_t[0][0] == 1:
        gain = _improvement(with_t[1][0], no_t[1][0])
        n_no = len(_values(outcome, "t3-goal-ref", seeds))
        n_with = len(_values(outcome, "t3-temporal", seeds))
        se = math.sqrt(no_t[2][0] ** 2 / max(n_no, 1) + with_t[2][0] ** 2 / max(n_with, 1))
        diff = no_t[1][0] - with_t[1][0]
        lines.append(f"- Temporal inconsistency at s=1, + temporal vs + refinement: measured "
                     f"{100 * gain:.1f}% lower (target >= {100 * t['inconsistency_s1']:.0f}%; "
                     f"{no_t[1][0]:.3f} ± {no_t[2][0]:.3f} m -> {with_t[1][0]:.3f} ± "
                     f"{with_t[2][0]:.3f} m): "
                     f"{_judge(gain, t['inconsistency_s1'], diff, se)}.")
    else:
        lines.append(f"- Temporal inconsistency at s=1: {_check(None)}.")
    best = _best_member(outcome)
    top_n = max(cfg.member_numbers)
    teachers = outcome.teachers.get(top_n, [])
    best_list = [best[1]] if best else []
    for metric in ("min_fde_6", "brier_min_fde_6"):
        target(f"{top_n}-member teachers vs the best member (chosen on val), {metric}",
               teachers, best_list, metric,
               t["ensemble_min_fde_6"] if metric == "min_fde_6" else 0.0, member_std[metric])
    for metric in ("min_fde_6", "min_fde_1", "brier_min_fde_6"):
        target(f"Student (full MISC) vs the best member (chosen on val), {metric}", misc,
               best_list, metric, t["student_vs_best_member"], member_std[metric])
    lines += ["", "The paper's other qualitative claims, checked on minFDE6 (K=6) and minFDE1:",
              ""]
    lines += _qualitative(cfg, outcome)
    return lines


def _mean(outcome: Outcome, cfg: AblationConfig, recipe: str, metric: str) -> float:
    return _stats(_values(outcome, recipe, _row_seeds(cfg, recipe)), metric)[0]


def _qualitative(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    lines = []

    def claim(text: str, better: str, worse: str) -> None:
        b6, w6 = _mean(outcome, cfg, better, "min_fde_6"), _mean(outcome, cfg, worse,
                                                                "min_fde_6")
        b1, w1 = _mean(outcome, cfg, better, "min_fde_1"), _mean(outcome, cfg, worse,
                                                                "min_fde_1")
        if any(math.isnan(v) for v in (b6, w6, b1, w1)):
            lines.append(f"- {text}: {_check(None)}.")
            return
        ok6, ok1 = b6 < w6, b1 < w1
        verdict = "**reproduces**" if ok6 and ok1 else (
            "**partly** (one of the two metrics)" if ok6 or ok1 else "**does not reproduce**")
        lines.append(f"- {text}: minFDE6 {w6:.3f} -> {b6:.3f} ({_rel(b6, w6)}), minFDE1 "
                     f"{w1:.3f} -> {b1:.3f} ({_rel(b1, w1)}): {verdict}.")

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
    t4 = {f"{m}/{s}": _mean(outcome, cfg, f"t4-{m}-{s}", "min_fde_6")
          for m in cfg.matchings for s in cfg.similarities}
    planned = len(cfg.matchings) * len(cfg.similarities)
    t4 = {k: v for k, v in t4.items() if not math.isnan(v)}
    if len(t4) < 2:
        lines.append(f"- Table 4, paper's best is bidirectional/FDE: {_check(None)}.")
    else:
        best = min(t4, key=lambda k: t4[k])
        spread = max(t4.values()) - min(t4.values())
        lines.append(f"- Table 4, paper's best is bidirectional/FDE: the best here is {best} "
                     f"(minFDE6 {t4[best]:.3f}; spread over the {len(t4)} of {planned} "
                     f"variants measured {spread:.3f} m, means over seeds): " + (
                         "**reproduces**" if best == "bidirectional/fde" else
                         "**does not reproduce**") + ".")
    js = [(j, _mean(outcome, cfg, f"j{j}-ttc", "min_fde_6")) for j in sorted(cfg.teacher_numbers)]
    js = [(j, v) for j, v in js if not math.isnan(v)]
    if len(js) > 1:
        mono = all(b[1] <= a[1] for a, b in zip(js, js[1:], strict=False))
        lines.append("- More teacher targets are better (minFDE6 " + ", ".join(
            f"J={j}: {v:.3f}" for j, v in js) + "): " + ("**reproduces**" if mono else
                                                         "**does not reproduce**") + ".")
    ns = [(n, _teacher_stats(outcome, n, "min_fde_6")[0]) for n in sorted(cfg.member_numbers)
          if outcome.teachers.get(n)]
    if len(ns) > 1:
        mono = all(b[1] <= a[1] for a, b in zip(ns, ns[1:], strict=False))
        lines.append("- Larger ensembles give better teachers (minFDE6 " + ", ".join(
            f"N={n}: {v:.3f}" for n, v in ns) + "): " + ("**reproduces**" if mono else
                                                         "**does not reproduce**") + ".")
    lines += ["", "These qualitative checks compare means only; a difference within twice its "
              "standard error (see the seed spreads in the tables) is within noise."]
    return lines


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command as typed (``teachers ...``), for the report."""
    args = list(sys.argv if argv is None else argv)
    return "teachers " + " ".join(shlex.quote(a) for a in args[1:])
