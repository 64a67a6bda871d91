"""What the study measured, read back from the work directory (nothing is recomputed).

:func:`collect` reads the result files the study's stages wrote (runs, members, teacher-target
sets), the driver's state file, the device and threads each run trained with (its recorded
``config.json``) and the sample rate of the data; :func:`stale_runs` names the finished runs
whose recorded config no longer matches the plan. The step spans come from the pipeline
runner's records.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from teachers.ablate.config import AblationConfig
from teachers.ablate.jobs import BASELINE_DIRS, CV_BASELINE, RESULT_NAME
from teachers.ablate.plan import (
    data_paths,
    fit_check_dir,
    fit_check_path,
    outside_dir,
    plan_runs,
    recipe_seeds,
    recipes,
    targets_dir,
)
from teachers.ablate.statistics import mean_std
from teachers.metrics.names import BRIER_MIN_FDE_6
from teachers.report.makeup import SplitMakeup, makeup_of

if TYPE_CHECKING:
    from teachers.report.makeup import WindowCovariates

#: The driver's state file under the work directory.
STATE_NAME = "ablate-state.json"
#: Metric that picks the best member, on the val split (the official ranking metric).
MEMBER_SELECT_METRIC = BRIER_MIN_FDE_6
#: Report step of each stage-name prefix (a row's seeds trained as one batch, ``train-batch-``,
#: and each run's evaluation, ``run-``, are both the runs step).
STEPS = (("data-", "data"), ("ensemble-", "ensemble"), ("eval-", "ensemble-eval"),
         ("train-batch-", "runs"), ("run-", "runs"), ("diagnosis-", "diagnosis"))
#: The report steps, each once, in :data:`STEPS` order.
STEP_NAMES = tuple(dict.fromkeys(step for _, step in STEPS))


@dataclass(frozen=True)
class Machine:
    """The machine the driver ran on, as it recorded it in its state file.

    Attributes:
        cpu_count: CPU cores visible to the driver.
        cpu: The CPU's model name.
        torch: torch version.
        python: Python version.
    """

    cpu_count: int | None
    cpu: str
    torch: str
    python: str


@dataclass(frozen=True)
class Hardware:
    """What the study ran on: the machine, and the devices and threads its runs trained with.

    Attributes:
        machine: The driver's machine (recorded in the state; probed now for an older state).
        devices: Every device a finished run or member trained on (``cpu``, ``cuda``,
            ``cuda:N``, their recorded ``config.json``), sorted.
        threads: The torch threads of the finished runs (``num_threads``, 0 meaning the one
            thread the run job sets), sorted.
    """

    machine: Machine
    devices: tuple[str, ...]
    threads: tuple[int, ...]


@dataclass(frozen=True)
class Outcome:
    """What the study measured, as read back from the work directory.

    Attributes:
        runs: Run id -> result (only finished runs).
        index: (recipe, seed) -> run id.
        members: Member id -> result (only evaluated members).
        teachers: N -> results of the report split's teacher targets (J = ``ttc_j``), one per
            draw of N members.
        state: The driver's state file (command, counts, wall times).
        hardware: What the runs ran on (None: not read, e.g. an outcome built by hand).
        sample_rate_hz: The data's sample rate, Hz (None: unknown or mixed).
        baselines: Row name -> result of the trivial forecasters on the report split
            (constant velocity, the turn-rate fan); empty where not evaluated.
        val_windows: Per-window covariates of the val split (focal speed, turning,
            junction; :func:`teachers.report.makeup.window_covariates`), for the diagnosis
            on val; None where the val shards are not there.
        makeups: Split -> its make-up (sites, speeds, turns, junctions), for the splits
            whose shards are there.
        outside: Outside row label -> its evaluated prediction sets (one result per seed,
            ``{"splits": {split: split_metrics(...)}}``, in the config's order); only rows
            and seeds whose result matches the config's prediction sets.
        fit_checks: Run id, or trivial baseline name -> its fit-check result (``splits``
            ``train``: the fit check's train windows, and ``val``); only where it is of the
            run's current result.
        fit_train_makeup: The make-up of the fit check's train windows (None: not there).
    """

    runs: dict[str, dict[str, Any]]
    index: dict[tuple[str, int], str]
    members: dict[str, dict[str, Any]]
    teachers: dict[int, list[dict[str, Any]]]
    state: dict[str, Any]
    hardware: Hardware | None = field(default=None)
    sample_rate_hz: float | None = None
    baselines: dict[str, dict[str, Any]] = field(default_factory=dict)
    val_windows: WindowCovariates | None = None
    makeups: dict[str, SplitMakeup] = field(default_factory=dict)
    outside: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    fit_checks: dict[str, dict[str, Any]] = field(default_factory=dict)
    fit_train_makeup: SplitMakeup | None = None


def read_json(path: Path) -> dict[str, Any] | None:
    """A JSON file's object with ``finished_at`` (its mtime) added; None if absent."""
    if not path.exists():
        return None
    data = dict(json.loads(path.read_text()))
    data.setdefault("finished_at", path.stat().st_mtime)
    return data


def _data_paths(cfg: AblationConfig, state: Mapping[str, Any], workdir: Path
                ) -> tuple[Path, Path]:
    """Train and val sets: the state file's, else the config's.

    A session cut off before it wrote its state so still reports what finished.
    """
    paths = data_paths(cfg, workdir)
    return (Path(state.get("train", paths["train"])), Path(state.get("val", paths["val"])))


def _member_ids(state: Mapping[str, Any], workdir: Path) -> list[str]:
    """The members of the state file, else every evaluated member directory (grid order)."""
    if "members" in state:
        return list(state["members"])
    folder = workdir / "ensemble"
    return sorted(p.name for p in folder.iterdir() if (p / RESULT_NAME).is_file()) \
        if folder.is_dir() else []


def collect(cfg: AblationConfig, workdir: Path) -> Outcome:
    """Read every finished result under ``workdir`` (nothing is recomputed)."""
    state = read_json(workdir / STATE_NAME) or {}
    train, val = _data_paths(cfg, state, workdir)
    split = cfg.report_split
    runs_plan, index = plan_runs(cfg, workdir, train, val)
    runs = {}
    for run in runs_plan:
        result = on_split(read_json(workdir / "runs" / run.run_id / RESULT_NAME), split)
        # A TTC run trained before its teacher targets were augmented with the scene is void.
        if result is not None and (result.get("teacher_xy_augmented") or not run.targets_j):
            runs[run.run_id] = result
    members = {}
    for mid in _member_ids(state, workdir):
        result = on_split(read_json(workdir / "ensemble" / mid / RESULT_NAME), split)
        if result is not None:
            members[mid] = result
    teachers: dict[int, list[dict[str, Any]]] = {}
    for num in cfg.member_numbers:
        for offset in cfg.member_offsets(num):
            path = targets_dir(workdir, split, num, cfg.ttc_j, offset)
            result = read_json(path.parent / f"{path.name}.result.json")
            if result is not None and "num_intersection" in result:
                teachers.setdefault(num, []).append(result)
    configs = [workdir / "runs" / run_id / "config.json" for run_id in runs]
    hardware = study_hardware(state, configs,
                              [workdir / "ensemble" / mid / "config.json" for mid in members])
    rate = data_sample_rate_hz([train, val])
    baselines = {}
    for name, sub in BASELINE_DIRS.items():
        result = on_split(read_json(workdir / "baselines" / sub / RESULT_NAME), split)
        if result is not None:
            baselines[name] = result
    return Outcome(runs, index, members, teachers, state, hardware, rate, baselines,
                   outside=_outside_results(cfg, workdir),
                   fit_checks=_fit_checks(cfg, workdir, runs))


def _outside_results(cfg: AblationConfig, workdir: Path) -> dict[str, list[dict[str, Any]]]:
    """Every outside row's evaluated prediction sets that match the config (seed order)."""
    out: dict[str, list[dict[str, Any]]] = {}
    for label, sets in cfg.outside_rows.items():
        found = []
        for index in range(len(sets["val"])):
            result = read_json(outside_dir(workdir, label, index) / RESULT_NAME)
            if result is None or "val" not in result.get("splits", {}):
                continue
            # a result of other prediction sets (the config changed since) is not this row's
            if all(result.get("predictions", {}).get(name) == sets[name][index]
                   for name in result["splits"] if name in sets):
                found.append(result)
        if found:
            out[label] = found
    return out


def _fit_checks(cfg: AblationConfig, workdir: Path, runs: Mapping[str, Mapping[str, Any]]
                ) -> dict[str, dict[str, Any]]:
    """The fit-check results of the finished runs and of the trivial baselines."""
    if cfg.fit_check_scenarios <= 0:
        return {}
    out: dict[str, dict[str, Any]] = {}
    for name, sub in BASELINE_DIRS.items():
        result = read_json(fit_check_dir(workdir) / "baselines" / sub / RESULT_NAME)
        if result is not None and {"train", "val"} <= set(result.get("splits", {})):
            out[name] = result
    for run_id, run in runs.items():
        result = read_json(fit_check_path(workdir, run_id))
        # a fit check of a checkpoint since retrained is not this run's
        if result is not None and result.get("config_hash") == run.get("config_hash") and \
                {"train", "val"} <= set(result.get("splits", {})):
            out[run_id] = result
    return out


def with_split_makeups(outcome: Outcome, paths: Mapping[str, Path],
                       fit_train: Path | None = None) -> Outcome:
    """``outcome`` with the make-up of every finished split and the val windows' covariates.

    Args:
        outcome: What :func:`collect` read.
        paths: Split -> its shard set (:func:`teachers.ablate.plan.data_paths`).
        fit_train: The fit check's train windows, whose make-up the fit check shows (None,
            or not there: none).
    """
    from teachers.data.formats.shards import load_scenarios, read_manifest
    from teachers.report.makeup import split_makeup, window_covariates

    covariates = {split: window_covariates(load_scenarios(path))
                  for split, path in paths.items() if read_manifest(path)}
    fit = split_makeup(load_scenarios(fit_train)) \
        if fit_train is not None and read_manifest(fit_train) else None
    return dataclasses.replace(outcome, val_windows=covariates.get("val"),
                               makeups={s: makeup_of(c) for s, c in covariates.items()},
                               fit_train_makeup=fit)


def stale_runs(cfg: AblationConfig, workdir: Path) -> list[str]:
    """Finished runs whose recorded config hash differs from the plan's config for them.

    Such a run was trained with a config that no longer matches (a field added or changed
    since): re-running the study retrains it. The report still renders it; callers say so.
    """
    from teachers.data.formats.shards import config_hash
    from teachers.train.config import train_config_from_dict

    state = read_json(workdir / STATE_NAME) or {}
    train, val = _data_paths(cfg, state, workdir)
    stale = []
    for run in plan_runs(cfg, workdir, train, val)[0]:
        result = read_json(workdir / "runs" / run.run_id / RESULT_NAME)
        want = config_hash(train_config_from_dict(dict(run.values)).to_dict())
        if result is not None and result.get("config_hash") != want:
            stale.append(run.run_id)
    return stale


def on_split(result: dict[str, Any] | None, split: str) -> dict[str, Any] | None:
    """A result with ``metrics`` (and ``intersection``) of ``split``, ``val_metrics`` of val.

    Results evaluated before the split protocol (no ``splits``) count as not finished.
    """
    if result is None or split not in result.get("splits", {}):
        return None
    chosen = result["splits"][split]
    return {**result, "metrics": chosen["metrics"],
            "windows": chosen.get("windows", {}),
            "intersection": chosen.get("intersection", {}),
            "num_intersection": chosen.get("num_intersection", 0),
            "val_metrics": result["splits"]["val"]["metrics"]}


def row_seeds(cfg: AblationConfig, recipe: str) -> Sequence[int]:
    """The seeds a table row is run over (:func:`~teachers.ablate.plan.recipe_seeds`)."""
    return recipe_seeds(cfg, recipes(cfg)[recipe])


def results_of(outcome: Outcome, recipe: str, seeds: Sequence[int]) -> list[dict[str, Any]]:
    """The finished results of ``recipe`` at ``seeds``, in seed order."""
    out = []
    for seed in seeds:
        run_id = outcome.index.get((recipe, seed))
        if run_id and run_id in outcome.runs:
            out.append(outcome.runs[run_id])
    return out


def row_results(cfg: AblationConfig, outcome: Outcome, recipe: str) -> list[dict[str, Any]]:
    """The finished results of a table row over its seeds (:func:`row_seeds`)."""
    return results_of(outcome, recipe, row_seeds(cfg, recipe))


def best_member(outcome: Outcome) -> tuple[str, dict[str, Any]] | None:
    """The member with the lowest val brier-minFDE6 (chosen on val, reported on test)."""
    if not outcome.members:
        return None
    mid = min(outcome.members,
              key=lambda m: outcome.members[m]["val_metrics"][MEMBER_SELECT_METRIC])
    return mid, outcome.members[mid]


def inconsistency_curve(cfg: AblationConfig, outcome: Outcome, recipe: str,
                        ) -> tuple[list[int], list[float], list[float]]:
    """A row's temporal inconsistency against the shift: ``(shifts, means_m, stds_m)``.

    Means and sample stds over the row's finished seeds, for the shifts ``1..max_shift`` that
    some finished run measured.
    """
    results = row_results(cfg, outcome, recipe)
    shifts, means, stds = [], [], []
    for s in range(1, cfg.max_shift + 1):
        mean, std, count = mean_std([float(r["inconsistency"][str(s)]) for r in results
                                     if str(s) in r.get("inconsistency", {})])
        if count:
            shifts.append(s)
            means.append(mean)
            stds.append(std)
    return shifts, means, stds


def cv_inconsistency(outcome: Outcome) -> dict[int, float]:
    """Constant velocity's temporal inconsistency by shift (m), where its result has it."""
    result = outcome.baselines.get(CV_BASELINE) or {}
    return {int(s): float(v) for s, v in result.get("inconsistency", {}).items()}


def void_runs(workdir: Path) -> list[tuple[str, dict[str, Any]]]:
    """Runs set aside under ``workdir/void-*`` (trained with a known bug): name -> metrics."""
    return [(f"{path.parent.parent.name}/{path.parent.name}",
             json.loads(path.read_text())["metrics"])
            for path in sorted(workdir.glob("void-*/*/" + RESULT_NAME))]


def busy_seconds(intervals: Sequence[tuple[float, float]]) -> float:
    """Length of the union of ``(start, end)`` intervals, seconds: time when any of them ran.

    Overlaps count once and gaps (a study resumed in a later session) not at all.
    """
    total, reach = 0.0, -math.inf
    for start, end in sorted(intervals):
        if end > reach:
            total += end - max(start, reach)
            reach = end
    return total


def current_step_intervals(workdir: Path) -> dict[str, list[tuple[float, float]]]:
    """Step -> the ``(start, end)`` of each of its stages whose outputs are current.

    Read from the runner's records (``workdir/.pipeline/<stage>.json``, rewritten each time a
    stage runs), so work that was since redone (a stale run retrained) does not count.
    """
    out: dict[str, list[tuple[float, float]]] = {}
    for path in sorted((workdir / ".pipeline").glob("*.json")):
        record = read_json(path) or {}
        if "started" not in record or "seconds" not in record:
            continue
        step = next((step for prefix, step in STEPS if path.stem.startswith(prefix)), None)
        if step is None:
            continue
        start = float(record["started"])
        out.setdefault(step, []).append((start, start + float(record["seconds"])))
    return out


def elapsed_s(state: Mapping[str, Any], outcome: Outcome) -> float:
    """Seconds from the first session's start to the last result written (or step ended)."""
    sessions = state.get("sessions", [])
    if not sessions:
        return math.nan
    ends = [float(s.get("end", s["start"])) for s in sessions]
    ends += [float(r["finished_at"]) for r in outcome.runs.values() if "finished_at" in r]
    ends += [float(r["finished_at"]) for r in outcome.members.values() if "finished_at" in r]
    return max(ends) - float(sessions[0]["start"])


def this_machine() -> Machine:
    """Probe the machine this process runs on (the driver records it in its state)."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import torch

    return Machine(os.cpu_count(), cpu, str(torch.__version__), platform.python_version())


def study_hardware(state: Mapping[str, Any], run_configs: Sequence[Path],
                   member_configs: Sequence[Path]) -> Hardware:
    """The machine of the state file and the devices and threads of the recorded configs.

    Args:
        state: The driver's state; its ``machine`` entry (absent in a state written before
            it was recorded: this machine is probed instead).
        run_configs: ``config.json`` of every finished run (a missing file is skipped).
        member_configs: ``config.json`` of every evaluated member (devices only).
    """
    recorded = state.get("machine")
    machine = Machine(**recorded) if isinstance(recorded, dict) else this_machine()
    devices, threads = set(), set()
    for path in (*run_configs, *member_configs):
        if path.exists():
            values = json.loads(path.read_text())
            devices.add(str(values.get("device", "cpu")))
            if path in run_configs:
                # The run job sets 1 torch thread where the config leaves it to torch (0).
                threads.add(int(values.get("num_threads", 0)) or 1)
    return Hardware(machine, tuple(sorted(devices)), tuple(sorted(threads)))


def data_sample_rate_hz(shard_sets: Sequence[Path]) -> float | None:
    """The one sample rate (Hz) of the scenario shard sets; None if unreadable or mixed."""
    from teachers.data.formats.shards import read_manifest
    from teachers.ensemble.predict import scenario_sample_rate_hz

    rates = set()
    for shards in shard_sets:
        manifest = read_manifest(shards) if shards.is_dir() else None
        if manifest is None:
            return None
        rates.add(scenario_sample_rate_hz(shards, manifest))
    return rates.pop() if len(rates) == 1 else None
