"""The study as a pipeline: an ablation config -> a pipeline file run by the pipeline runner.

Stages (names by step; the step's wall time is summed over its stages' span in the report)::

    data-import-{split}       teachers data import commonroad (when importing)
    data-subset-{split}       teachers ablate subset (when *_scenarios > 0)
    ensemble-member-{index}   teachers ensemble-train --member-index (one member each)
    ensemble-members-{first}  teachers ensemble-train --member-index ... (up to MEMBER_BATCH
                              members as one batch, from index first; batch_seeds)
    ensemble-record           teachers ensemble-train (records them all in ensemble.json)
    ensemble-predict-...      teachers predict --members (one member, one split each)
    ensemble-draw-...         teachers ablate link-members (N members of a draw, as links)
    ensemble-cluster-...      teachers cluster (every J of train, every N draw of the report split)
    eval-member-{member}      teachers ablate eval-member
    eval-teacher-...          teachers ablate eval-teacher
    train-batch-{run}         teachers ablate train-batch (a row's seeds as one batch, named
                              by its first run; batch_seeds)
    run-{run}                 teachers ablate run-one (train + evaluate one table run)
    diagnosis-outside-...     teachers ablate eval-outside (an outside row's forecasts, one
                              prediction set per split; only with ``outside_rows``)
    diagnosis-subset-train    teachers ablate subset (the fit check's train windows)
    diagnosis-fit-baselines   teachers ablate eval-baselines (on them and val)
    diagnosis-fit-{run}       teachers ablate fit-check (a diagnosis run's best.pt on them and
                              val; these three only with ``fit_check_scenarios``)

The diagnosis stages also make a pipeline of their own (:func:`diagnosis_pipeline`,
``teachers ablate diagnose CONFIG``), for a finished study: it evaluates what the diagnosis
reads and trains nothing. Their names start with no step prefix of the report's wall times.

Besides ``pipeline.yaml`` the generator writes, under ``WORKDIR/ablate/``, the members' base
config (``member.json``) and every run's full TrainConfig (``runs/<run>.json``); the runner
fingerprints them as the stages' inputs, so a changed row re-runs that row only.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import json
import os
import shlex
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import yaml

from teachers.ablate.config import MEMBER_BATCH, AblationConfig
from teachers.ablate.jobs import BASELINE_DIRS
from teachers.ablate.plan import (
    data_paths,
    diagnosis_run_ids,
    fit_check_dir,
    fit_check_path,
    fit_check_train,
    outside_dir,
    plan_runs,
    run_order,
    targets_dir,
)
from teachers.ablate.render import write_outputs
from teachers.ablate.results import STATE_NAME, STEP_NAMES, STEPS, read_json, this_machine
from teachers.config import set_dotted
from teachers.data.formats.shards import atomic_write_bytes, atomic_write_json

PIPELINE_DIR = "ablate"


def eval_splits(paths: dict[str, Path]) -> list[tuple[str, str, int]]:
    """``(name, shard set, limit)`` every model is evaluated on; the report split last."""
    out = [("val", str(paths["val"]), 0)]
    if "test" in paths:
        out.append(("test", str(paths["test"]), 0))
    return out


def member_ids(cfg: AblationConfig, paths: dict[str, Path]) -> tuple[dict[str, Any], list[str]]:
    """The members' base config values (no data paths) and their ids, in grid order."""
    base, members = _members(cfg, paths)
    return base, [m.member_id for m in members]


def _members(cfg: AblationConfig, paths: dict[str, Path]) -> tuple[dict[str, Any], list[Any]]:
    """The members' base config values (no data paths) and their specs, in grid order."""
    from teachers.ensemble.members import grid_members

    base = copy.deepcopy(cfg.base)
    for key, value in cfg.ensemble.overrides.items():
        set_dotted(base, key, value)
    with_data = copy.deepcopy(base)
    set_dotted(with_data, "data.train", str(paths["train"]))
    set_dotted(with_data, "data.val", str(paths["val"]))
    members = grid_members(with_data, list(cfg.ensemble.seeds), list(cfg.ensemble.lrs),
                           cfg.ensemble.members)
    return base, members


def _write_resolved(out: Path, name: str, config: Any) -> str:
    """Write ``out/resolved/<name>.json``: the full config a stage trains; return its path.

    Every field is written, defaults included, so a field changed or added to
    :class:`~teachers.train.config.TrainConfig` since the last run changes this stage
    input's fingerprint and the runner trains the stage again instead of skipping it.
    """
    path = out / "resolved" / f"{name}.json"
    _write_if_changed(path, json.dumps(config.to_dict(), indent=2, sort_keys=True) + "\n")
    return str(path)


def _draws(cfg: AblationConfig, ids: Sequence[str]) -> list[tuple[str, int, int, int]]:
    """``(split, N, J, offset)`` of every teacher-target set (train J study, report N study)."""
    wanted = [("train", cfg.ensemble.members, j, 0) for j in sorted(set(cfg.teacher_numbers))]
    wanted += [(cfg.report_split, n, cfg.ttc_j, off) for n in sorted(set(cfg.member_numbers))
               for off in cfg.member_offsets(n)]
    return wanted


class _Dumper(yaml.SafeDumper):
    """Plain YAML: a list used twice is written twice, not as an anchor and alias."""

    def ignore_aliases(self, data: Any) -> bool:
        """Never write an alias."""
        return True


def _write_if_changed(path: Path, text: str) -> None:
    if not path.exists() or path.read_text() != text:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, text.encode())


def ablation_pipeline(cfg: AblationConfig, workdir: Path) -> Path:
    """Write the study's pipeline file (and the configs it names) under ``workdir/ablate``.

    Returns:
        The pipeline file, for :func:`teachers.pipeline.runner.load_pipeline`.
    """
    out = workdir / PIPELINE_DIR
    paths = data_paths(cfg, workdir)
    split_args = [a for name, path, _ in eval_splits(paths) for a in ("--split", f"{name}={path}")]
    data_inputs = [str(p) for p in paths.values()]
    report = str(paths[cfg.report_split])
    stages: list[dict[str, Any]] = []
    d = cfg.data
    if not (d.train and d.val):
        stages.append({
            "name": "data-import-{split}", "sweep": {"split": list(paths)},
            "run": ["data", "import", "commonroad", d.commonroad, "--split", "{split}",
                    "--val-fraction", repr(d.val_fraction), "--test-fraction",
                    repr(d.test_fraction), "--split-seed", str(d.split_seed), "--workers",
                    str(d.workers), "--out", "{workdir}/data/{split}-full"],
            "inputs": [d.commonroad], "outputs": ["{workdir}/data/{split}-full"]})
    limits = {"train": d.train_scenarios, "val": d.val_scenarios, "test": d.test_scenarios}
    for split in paths:
        if limits[split]:
            source = (Path(getattr(d, split)) if d.train and d.val else
                      workdir / "data" / f"{split}-full")
            stages.append({"name": f"data-subset-{split}",
                           "run": ["ablate", "subset", str(source), "--count",
                                   str(limits[split]), "--out", str(paths[split])],
                           "inputs": [str(source)], "outputs": [str(paths[split])]})

    base, specs = _members(cfg, paths)
    ids = [m.member_id for m in specs]
    resolved = {m.member_id: _write_resolved(out, m.member_id, m.config) for m in specs}
    member_config = out / "member.json"
    _write_if_changed(member_config, json.dumps(base, indent=2, sort_keys=True) + "\n")
    ens = "{workdir}/ensemble"
    grid = ["ensemble-train", "--config", str(member_config), "--members",
            str(cfg.ensemble.members), "--seeds", ",".join(map(str, cfg.ensemble.seeds)),
            "--lrs", ",".join(map(repr, cfg.ensemble.lrs)), "--train", str(paths["train"]),
            "--val", str(paths["val"]), "--out", ens, "--jobs", "1"]
    grid_inputs = [str(member_config), str(paths["train"]), str(paths["val"])]
    checkpoints = [f"{ens}/{mid}/best.pt" for mid in ids]
    if cfg.batch_seeds:  # batched jobs of at most MEMBER_BATCH members, one thread each
        for part in range(0, len(ids), MEMBER_BATCH):
            chunk = range(part, min(part + MEMBER_BATCH, len(ids)))
            stages.append({"name": f"ensemble-members-{part}",
                           "run": [*grid, *(a for i in chunk for a in ("--member-index",
                                                                        str(i))),
                                   "--overwrite"],
                           "inputs": [*grid_inputs, *(resolved[ids[i]] for i in chunk)],
                           "outputs": [checkpoints[i] for i in chunk]})
    else:
        stages.append({"name": "ensemble-member-{index}",
                       "sweep": [{"index": i, "member": mid, "resolved": resolved[mid]}
                                 for i, mid in enumerate(ids)],
                       "run": [*grid, "--member-index", "{index}", "--overwrite"],
                       "inputs": [*grid_inputs, "{resolved}"],
                       "outputs": [f"{ens}/{{member}}/best.pt"]})
    stages.append({"name": "ensemble-record", "run": grid,
                   "inputs": [*grid_inputs, *checkpoints],
                   "outputs": [f"{ens}/ensemble.json"]})
    predicted = {"train": str(paths["train"]), cfg.report_split: report}
    stages.append({"sweep": [{"split": s, "shards": p} for s, p in predicted.items()],
                   "stages": [{
                       "name": "ensemble-predict-{split}-{member}", "sweep": {"member": ids},
                       "run": ["predict", "--ensemble", ens, "--shards", "{shards}", "--out",
                               "{workdir}/predictions/{split}", "--members", "{member}",
                               "--jobs", "1", "--overwrite"],
                       "inputs": [f"{ens}/ensemble.json", f"{ens}/{{member}}/best.pt",
                                  "{shards}"],
                       "outputs": ["{workdir}/predictions/{split}/{member}"]}]})
    for split, count, num_targets, offset in _draws(cfg, ids):
        chosen = [ids[(offset + k) % len(ids)] for k in range(count)]
        inputs = [f"{{workdir}}/predictions/{split}/{mid}" for mid in chosen]
        pred_dir = f"{{workdir}}/predictions/{split}"
        if count < len(ids):
            draw = f"-o{offset}" if offset else ""
            pred_dir = f"{{workdir}}/predictions/{split}-first{count}{draw}"
            stages.append({"name": f"ensemble-draw-{split}-first{count}{draw}",
                           "run": ["ablate", "link-members", "--predictions",
                                   f"{{workdir}}/predictions/{split}", "--members",
                                   ",".join(chosen), "--out", pred_dir],
                           "inputs": inputs, "outputs": [pred_dir]})
            inputs = [pred_dir, *inputs]
        target = targets_dir(Path("{workdir}"), split, count, num_targets, offset)
        stages.append({"name": f"ensemble-cluster-{target.name}",
                       "run": ["cluster", "--predictions", pred_dir, "--J", str(num_targets),
                               "--restarts", str(cfg.cluster_restarts), "--out", str(target),
                               "--overwrite"],
                       "inputs": inputs, "outputs": [str(target)]})
    stages.append({"name": "eval-member-{member}", "sweep": {"member": ids},
                   "run": ["ablate", "eval-member", f"{ens}/{{member}}", *split_args,
                           "--calibrate-on", "val"],
                   "inputs": [f"{ens}/{{member}}/best.pt", *data_inputs[1:]],
                   "outputs": [f"{ens}/{{member}}/result.json"]})
    features = json.dumps(cfg.base.get("features", {}), sort_keys=True)
    stages.append({"name": "eval-baselines",
                   "run": ["ablate", "eval-baselines", "--out", "{workdir}/baselines",
                           "--features", features, "--max-shift", str(cfg.max_shift),
                           "--inconsistency-scenarios", str(cfg.inconsistency_scenarios),
                           *split_args],
                   "inputs": data_inputs,
                   "outputs": [f"{{workdir}}/baselines/{sub}/result.json"
                               for sub in BASELINE_DIRS.values()]})
    teachers = [targets_dir(Path("{workdir}"), cfg.report_split, n, cfg.ttc_j, off).name
                for n in sorted(set(cfg.member_numbers)) for off in cfg.member_offsets(n)]
    stages.append({"name": "eval-teacher-{targets}", "sweep": {"targets": teachers},
                   "run": ["ablate", "eval-teacher", "{workdir}/targets/{targets}",
                           "--shards", report, "--features", features],
                   "inputs": ["{workdir}/targets/{targets}", report],
                   "outputs": ["{workdir}/targets/{targets}.result.json"]})
    from teachers.train.config import train_config_from_dict

    runs, _ = plan_runs(cfg, workdir, paths["train"], paths["val"])
    ordered = run_order(runs, cfg)
    resolved_runs = [train_config_from_dict(copy.deepcopy(run.values)) for run in ordered]
    points = []
    for run, run_cfg in zip(ordered, resolved_runs, strict=True):
        config = out / "runs" / f"{run.run_id}.json"
        _write_if_changed(config, json.dumps(run.values, indent=2, sort_keys=True) + "\n")
        points.append({"run": run.run_id, "config": str(config),
                       "resolved": _write_resolved(out, f"run-{run.run_id}", run_cfg),
                       "targets": run.values.get("data", {}).get("targets", ""),
                       "trained": ""})
    if cfg.batch_seeds:
        stages += _batch_stages(ordered, resolved_runs, points, data_inputs)
    stages.append({"name": "run-{run}", "sweep": points,
                   "run": ["ablate", "run-one", "--config", "{config}", "--out",
                           "{workdir}/runs/{run}", "--max-shift", str(cfg.max_shift),
                           "--inconsistency-scenarios", str(cfg.inconsistency_scenarios),
                           *split_args, "--calibrate-on", "val"],
                   "inputs": ["{config}", "{resolved}", *data_inputs, "{targets}",
                              "{trained}"],
                   "outputs": ["{workdir}/runs/{run}/result.json"]})
    stages += diagnosis_stages(cfg, workdir, [run.run_id for run in runs])
    spec = {"name": f"ablate: {cfg.name}", "workdir": str(workdir), "stages": stages}
    return _write_pipeline(out / "pipeline.yaml", spec)


def _batch_stages(runs: Sequence[Any], configs: Sequence[Any], points: list[dict[str, Any]],
                  data_inputs: Sequence[str]) -> list[dict[str, Any]]:
    """``train-batch-{run}`` stages: the runs that differ only in seed, trained as one batch.

    Groups are :func:`~teachers.ensemble.batched.batch_groups` of the runs' ``configs`` (in
    ``runs`` order, each named by its first run); a group of one run trains in its
    ``run-{run}`` stage as before (a batch of one would train beside a ghost copy). Each batched
    run's ``run-{run}`` stage gets the run's ``best.pt`` as an input (``points[i]["trained"]``,
    set here), so it evaluates what the batch trained.
    """
    from teachers.ensemble.batched import batch_groups

    stages = []
    for group in batch_groups(configs):
        if len(group) < 2:
            continue
        run_args: list[str] = []
        for i in group:
            run_args += ["--config", points[i]["config"], "--out",
                         f"{{workdir}}/runs/{runs[i].run_id}"]
            points[i]["trained"] = f"{{workdir}}/runs/{runs[i].run_id}/best.pt"
        targets = sorted({points[i]["targets"] for i in group} - {""})
        stages.append({"name": f"train-batch-{runs[group[0]].run_id}",
                       "run": ["ablate", "train-batch", *run_args],
                       "inputs": [*(points[i]["config"] for i in group),
                                  *(points[i]["resolved"] for i in group), *data_inputs,
                                  *targets],
                       "outputs": [points[i]["trained"] for i in group]})
    return stages


def _write_pipeline(path: Path, spec: dict[str, Any]) -> Path:
    header = ("# Generated by `teachers ablate` from the ablation config; run it with\n"
              f"#   teachers pipeline run {path} --jobs 2\n"
              "# then write the report with `teachers ablate report CONFIG`.\n")
    text = yaml.dump(spec, Dumper=_Dumper, sort_keys=False, width=96, default_flow_style=None,
                     allow_unicode=True)
    _write_if_changed(path, header + text)
    return path


def diagnosis_stages(cfg: AblationConfig, workdir: Path, run_ids: Sequence[str]
                     ) -> list[dict[str, Any]]:
    """The stages of the outside rows and the fit check (none where both are off).

    Args:
        cfg: The study.
        workdir: Its work directory.
        run_ids: The planned runs the fit check may evaluate (those of the diagnosis rows
            among them are).
    """
    paths = data_paths(cfg, workdir)
    features = json.dumps(cfg.base.get("features", {}), sort_keys=True)
    val, train = str(paths["val"]), str(paths["train"])
    subset = str(fit_check_train(cfg, workdir))
    fit = cfg.fit_check_scenarios > 0
    stages: list[dict[str, Any]] = []
    if fit:
        stages.append({"name": "diagnosis-subset-train",
                       "run": ["ablate", "subset", train, "--count",
                               str(cfg.fit_check_scenarios), "--out", subset],
                       "inputs": [train], "outputs": [subset]})
    for label, sets in cfg.outside_rows.items():
        # val first (the jobs' rule), then the report split, then the fit check's train
        names: list[str] = [s for s in ("val", "test") if s in sets and s in paths]
        names += ["train"] if fit and "train" in sets else []
        for index in range(len(sets["val"])):
            out = outside_dir(workdir, label, index)
            args: list[str] = []
            for name in names:
                args += ["--split", f"{name}={subset if name == 'train' else paths[name]}",
                         "--predictions", f"{name}={sets[name][index]}"]
            args += ["--ids-from", f"train={train}"] if "train" in names else []
            shards = [subset if n == "train" else str(paths[n]) for n in names]
            stages.append({
                "name": f"diagnosis-outside-{out.parent.name}-{out.name}",
                "run": ["ablate", "eval-outside", "--out", str(out), "--features", features,
                        *args],
                "inputs": [*(sets[n][index] for n in names), *shards,
                           *([train] if "train" in names else [])],
                "outputs": [str(out / "result.json")]})
    if not fit:
        return stages
    folder = fit_check_dir(workdir)
    split_args = ["--split", f"val={val}", "--split", f"train={subset}"]
    stages.append({"name": "diagnosis-fit-baselines",
                   "run": ["ablate", "eval-baselines", "--out", str(folder / "baselines"),
                           "--features", features, *split_args],
                   "inputs": [val, subset],
                   "outputs": [str(folder / "baselines" / sub / "result.json")
                               for sub in BASELINE_DIRS.values()]})
    _, run_index = plan_runs(cfg, workdir, paths["train"], paths["val"])
    wanted = [r for r in diagnosis_run_ids(cfg, run_index) if r in set(run_ids)]
    if wanted:
        runs = "{workdir}/runs/{run}"
        stages.append({"name": "diagnosis-fit-{run}", "sweep": {"run": wanted},
                       "run": ["ablate", "fit-check", runs, "--out",
                               str(fit_check_path(workdir, "{run}")), *split_args],
                       "inputs": [f"{runs}/result.json", f"{runs}/best.pt", val, subset],
                       "outputs": [str(fit_check_path(workdir, "{run}"))]})
    return stages


def diagnosis_pipeline(cfg: AblationConfig, workdir: Path) -> Path:
    """The diagnosis stages alone, for the runs finished under ``workdir`` (trains nothing).

    Writes ``WORKDIR/ablate/diagnosis.yaml``; its stages are the full pipeline's (same names
    and records), so a later ``teachers ablate CONFIG`` finds them up to date.
    """
    paths = data_paths(cfg, workdir)
    runs, _ = plan_runs(cfg, workdir, paths["train"], paths["val"])
    finished = [run.run_id for run in runs
                if (workdir / "runs" / run.run_id / "result.json").is_file()]
    spec = {"name": f"ablate diagnosis: {cfg.name}", "workdir": str(workdir),
            "stages": diagnosis_stages(cfg, workdir, finished)}
    return _write_pipeline(workdir / PIPELINE_DIR / "diagnosis.yaml", spec)


@contextlib.contextmanager
def _store_cache_in_workers() -> Iterator[None]:
    """The pipeline's worker processes start with the store cache on (its environment variable).

    Every stage a worker runs then finds the shard sets and feature stores its earlier stages
    built (:mod:`teachers.data.view.store_cache`), ``teachers predict`` of one member included;
    the variable is restored afterwards.
    """
    from unittest import mock

    from teachers.data.view import store_cache

    with mock.patch.dict(os.environ, {store_cache.ENV_VAR: "1"}):
        yield


def run_diagnosis(cfg: AblationConfig, workdir: Path, jobs: int = 2,
                  echo: Callable[[str], None] = print, report: Path | None = None,
                  figure: Path | None = None) -> str:
    """Evaluate the outside rows and the fit check of a finished study, then report.

    Runs :func:`diagnosis_pipeline`'s stages that are not up to date (nothing is trained and
    the driver's state file is left as it is).

    Returns:
        The report's Markdown.
    """
    from teachers.pipeline.runner import load_pipeline, run_pipeline

    pipeline = load_pipeline(diagnosis_pipeline(cfg, workdir))
    echo(f"pipeline: {pipeline.workdir / PIPELINE_DIR / 'diagnosis.yaml'}, "
         f"{len(pipeline.stages)} stages on {jobs} jobs")
    with _store_cache_in_workers():
        run_pipeline(pipeline, echo=echo, jobs=jobs)
    return write_outputs(cfg, workdir, report, figure)


def _step(name: str) -> str:
    return next((step for prefix, step in STEPS if name.startswith(prefix)), "other")


def _counts(paths: dict[str, Path], cfg: AblationConfig, workdir: Path) -> dict[str, int]:
    from teachers.data.formats.shards import read_manifest

    d = cfg.data
    counts = {}
    for split, used in paths.items():
        full = (Path(getattr(d, split)) if d.train and d.val else
                workdir / "data" / f"{split}-full")
        for name, path in ((f"{split}_full", full), (split, used)):
            manifest = read_manifest(path)
            counts[name] = int(manifest["num_rows"]) if manifest else 0
    return counts


def run_ablation(cfg: AblationConfig, workdir: Path, jobs: int = 2,
                 echo: Callable[[str], None] = print, command: str = "",
                 report: Path | None = None, figure: Path | None = None) -> str:
    """Generate the study's pipeline, run what is not done (``jobs`` stages at once), report.

    The state file (``ablate-state.json``: command, sessions, step times, data paths and
    counts, members, the machine) is kept here for the report; what ran and what is current
    is the runner's alone.

    Returns:
        The report's Markdown.
    """
    from teachers.pipeline.runner import load_pipeline, run_pipeline

    workdir.mkdir(parents=True, exist_ok=True)
    state_path = workdir / STATE_NAME
    state = read_json(state_path) or {}
    state.pop("finished_at", None)
    paths = data_paths(cfg, workdir)
    _, ids = member_ids(cfg, paths)
    state.update({"command": command or state.get("command", ""), "jobs": jobs,
                  "sessions": [*state.get("sessions", []), {"start": time.time()}],
                  "train": str(paths["train"]), "val": str(paths["val"]),
                  "test": str(paths.get("test", "")), "report_split": cfg.report_split,
                  "members": ids, "machine": dataclasses.asdict(this_machine())})
    # written now too, so a session cut off (killed, out of time) still tells the report
    # its data paths, members and command
    atomic_write_json(state_path, state)
    spans: dict[str, list[float]] = {}

    def on_done(stage: Any, started: float, seconds: float) -> None:
        span = spans.setdefault(_step(stage.name), [started, started + seconds])
        span[0], span[1] = min(span[0], started), max(span[1], started + seconds)

    pipeline = load_pipeline(ablation_pipeline(cfg, workdir))
    echo(f"pipeline: {pipeline.workdir / PIPELINE_DIR / 'pipeline.yaml'}, "
         f"{len(pipeline.stages)} stages on {jobs} jobs")
    interrupted = True
    try:
        with _store_cache_in_workers():
            run_pipeline(pipeline, echo=echo, jobs=jobs, on_done=on_done)
        interrupted = False
    finally:
        steps = dict(state.get("steps_s", {}))
        for step in STEP_NAMES:
            # The runs step of an interrupted session is left out (as before the runner).
            if step in spans and not (interrupted and step == "runs"):
                steps[step] = steps.get(step, 0.0) + spans[step][1] - spans[step][0]
        state.update({"steps_s": steps, "counts": _counts(paths, cfg, workdir)})
        state["sessions"][-1]["end"] = time.time()
        atomic_write_json(state_path, state)
    return write_outputs(cfg, workdir, report, figure)


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command as typed (``teachers ...``), for the report."""
    args = list(sys.argv if argv is None else argv)
    return "teachers " + " ".join(shlex.quote(a) for a in args[1:])

