"""Whole runs described in YAML: stages of ``teachers`` commands, skipped when up to date.

The file format (stages, vars, sweeps, dependencies) is in :mod:`teachers.pipeline.spec`.

Each stage runs ``python -m teachers <run...>`` in a subprocess (its output is shown and kept
in ``{workdir}/logs/<stage>.log``); with ``jobs`` > 1, up to that many stages whose
dependencies are done run at once, each in one of ``jobs`` reusable worker processes
(:mod:`teachers.pipeline.worker`; output in the log file only), started in file order. After
a stage succeeds, ``{workdir}/.pipeline/<stage>.json`` records the fingerprint of its command
and inputs and of its outputs. A stage is skipped when its command+inputs fingerprint and its
outputs' fingerprint both match the record; otherwise it runs again, and since every stage
command is itself resumable (atomic shards, ``--resume`` for training), re-running after a
crash finishes the work instead of starting over. A failed stage stops new starts; the
running ones finish (and are recorded) before the error is raised.

Fingerprints: a shard-set directory (one with ``manifest.json``) is its manifest's sha256; any
other directory is the sha256 of its files' relative paths and contents, leaving out logs,
``timing.csv`` and the runner's own records; a file is its sha256.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from teachers.data.formats.shards import atomic_write_json, file_sha256
from teachers.errors import TeachersError
from teachers.pipeline.spec import Pipeline, Stage, dependencies, load_pipeline

__all__ = ["Pipeline", "Stage", "StageFailedError", "fingerprint", "load_pipeline",
           "run_pipeline", "stage_is_current"]

_IGNORED_NAMES = {"timing.csv", ".pipeline", "logs"}
_IGNORED_SUFFIXES = (".log", ".tmp")
#: Lines of a failed stage's log shown when its output was not streamed.
_TAIL_LINES = 20


class StageFailedError(TeachersError):
    """A pipeline stage's command exited with a non-zero status."""


def fingerprint(path: Path) -> str:
    """Content fingerprint of a file or directory (see the module docstring)."""
    if not path.exists():
        return "missing"
    if path.is_file():
        return file_sha256(path)
    manifest = path / "manifest.json"
    if manifest.exists():
        return "manifest:" + file_sha256(manifest)
    digest = hashlib.sha256()
    for root, dirs, files in os.walk(path):
        dirs[:] = sorted(d for d in dirs if d not in _IGNORED_NAMES)
        for name in sorted(files):
            if name in _IGNORED_NAMES or name.endswith(_IGNORED_SUFFIXES):
                continue
            full = Path(root) / name
            digest.update(str(full.relative_to(path)).encode() + b"\0")
            digest.update(file_sha256(full).encode())
    return digest.hexdigest()


def _stage_key(stage: Stage) -> str:
    payload = {"run": stage.run, "inputs": {p: fingerprint(Path(p)) for p in stage.inputs}}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def _outputs_key(stage: Stage) -> dict[str, str]:
    return {p: fingerprint(Path(p)) for p in stage.outputs}


def stage_is_current(stage: Stage, record_dir: Path) -> bool:
    """Whether the stage's record matches its current command, inputs and outputs."""
    record = record_dir / f"{stage.name}.json"
    if not record.exists():
        return False
    old = json.loads(record.read_text())
    return bool(old.get("key") == _stage_key(stage) and old.get("outputs") == _outputs_key(stage)
                and all(v != "missing" for v in old.get("outputs", {}).values()))


def _environment() -> dict[str, str]:
    return {**os.environ, "TEACHERS_NO_PROGRESS": os.environ.get("TEACHERS_NO_PROGRESS", "1")}


def _run_streamed(stage: Stage, log_path: Path, echo: Callable[[str], Any]) -> int:
    """Run a stage in a fresh subprocess, its output echoed and logged; its exit status."""
    with open(log_path, "w") as log:
        proc = subprocess.Popen([sys.executable, "-m", "teachers", *stage.run],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                env=_environment())
        assert proc.stdout is not None
        for line in proc.stdout:
            log.write(line)
            log.flush()
            echo(f"    {line.rstrip()}")
        return proc.wait()


def _record(stage: Stage, record_dir: Path, started: float, seconds: float) -> None:
    atomic_write_json(record_dir / f"{stage.name}.json",
                      {"key": _stage_key(stage), "outputs": _outputs_key(stage),
                       "run": list(stage.run), "started": started, "seconds": seconds})


def run_pipeline(pipeline: Pipeline, force: bool = False, echo: Any = print, jobs: int = 1,
                 on_done: Callable[[Stage, float, float], None] | None = None) -> list[str]:
    """Run every stage that is not up to date, after the stages it depends on.

    Args:
        pipeline: The parsed pipeline.
        force: Run every stage even when up to date.
        echo: Where progress lines go.
        jobs: Stages run at once (1: one after the other in file order, output streamed).
        on_done: Called with (stage, start time.time(), seconds) after each stage that ran.

    Returns:
        Names of the stages that ran, in the order they finished.

    Raises:
        StageFailedError: A stage exited non-zero (its log file is named).
    """
    record_dir = pipeline.workdir / ".pipeline"
    log_dir = pipeline.workdir / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    stages = list(pipeline.stages)
    number = {s.name: i for i, s in enumerate(stages, start=1)}
    deps = dependencies(stages)

    def label(stage: Stage) -> str:
        return f"[{number[stage.name]}/{len(stages)}] {stage.name}"

    def finished(stage: Stage, code: int, started: float, seconds: float) -> None:
        log_path = log_dir / f"{stage.name}.log"
        if code != 0:
            if jobs > 1 and log_path.exists():
                for line in log_path.read_text().splitlines()[-_TAIL_LINES:]:
                    echo(f"    {line}")
            raise StageFailedError(f"stage {stage.name} failed with exit code {code}; "
                                   f"see {log_path}")
        _record(stage, record_dir, started, seconds)
        echo(f"{label(stage)}: done in {seconds:.1f} s")
        if on_done is not None:
            on_done(stage, started, seconds)

    ran: list[str] = []
    if jobs <= 1:
        for stage in stages:
            if not force and stage_is_current(stage, record_dir):
                echo(f"{label(stage)}: up to date, skipped")
                continue
            echo(f"{label(stage)}: teachers {' '.join(stage.run)}")
            started, t0 = time.time(), time.perf_counter()
            code = _run_streamed(stage, log_dir / f"{stage.name}.log", echo)
            finished(stage, code, started, time.perf_counter() - t0)
            ran.append(stage.name)
        return ran

    from teachers.pipeline.worker import run_in_worker

    done: set[str] = set()
    pending = list(stages)
    running: dict[Future[int], tuple[Stage, float, float]] = {}
    failure: StageFailedError | None = None
    os.environ.setdefault("TEACHERS_NO_PROGRESS", "1")  # inherited by the workers
    with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        while True:
            while failure is None and len(running) < jobs:
                ready = next((s for s in pending if deps[s.name] <= done), None)
                if ready is None:
                    break
                pending.remove(ready)
                if not force and stage_is_current(ready, record_dir):
                    echo(f"{label(ready)}: up to date, skipped")
                    done.add(ready.name)
                    continue
                echo(f"{label(ready)}: teachers {' '.join(ready.run)}")
                future = pool.submit(run_in_worker, list(ready.run),
                                     str(log_dir / f"{ready.name}.log"))
                running[future] = (ready, time.time(), time.perf_counter())
            if not running:
                break
            complete, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in complete:
                stage, started, t0 = running.pop(future)
                try:
                    code = future.result()
                except Exception as err:  # noqa: BLE001 - a dead worker fails its stage
                    echo(f"{label(stage)}: worker failed: {type(err).__name__}: {err}")
                    code = -1
                try:
                    finished(stage, code, started, time.perf_counter() - t0)
                except StageFailedError as err:
                    failure = failure or err
                    continue
                done.add(stage.name)
                ran.append(stage.name)
    if failure is not None:
        raise failure
    return ran
