"""Whole runs described in YAML: stages of ``teachers`` commands, skipped when up to date.

A pipeline file::

    name: demo
    workdir: runs/demo            # relative to the current directory; {workdir} in args
    vars: {seed: 0}               # substituted as {seed} in args
    stages:
      - name: sim-train
        run: [data, simulate, --seed, "{seed}", --out, "{workdir}/data/train"]
        inputs: []                # paths whose content the stage depends on
        outputs: ["{workdir}/data/train"]

Each stage runs ``python -m teachers <run...>`` in a subprocess (its output is shown and kept
in ``{workdir}/logs/<stage>.log``). After a stage succeeds, ``{workdir}/.pipeline/<stage>.json``
records the fingerprint of its command and inputs and of its outputs. A stage is skipped when
its command+inputs fingerprint and its outputs' fingerprint both match the record; otherwise it
runs again, and since every stage command is itself resumable (atomic shards, ``--resume`` for
training), re-running after a crash finishes the work instead of starting over.

Fingerprints: a shard-set directory (one with ``manifest.json``) is its manifest's sha256; any
other directory is the sha256 of its files' relative paths and contents, leaving out logs,
``timing.csv`` and the runner's own records; a file is its sha256.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from teachers.config import load_config_file
from teachers.data.shards import atomic_write_json, file_sha256
from teachers.errors import ConfigError, TeachersError

_IGNORED_NAMES = {"timing.csv", ".pipeline", "logs"}
_IGNORED_SUFFIXES = (".log", ".tmp")
_PLACEHOLDER = re.compile(r"\{([a-zA-Z_][a-zA-Z0-9_]*)\}")


class StageFailedError(TeachersError):
    """A pipeline stage's command exited with a non-zero status."""


@dataclass(frozen=True)
class Stage:
    """One stage of a pipeline.

    Attributes:
        name: Unique name (also the log and record file name).
        run: The ``teachers`` arguments, placeholders substituted.
        inputs: Paths the stage reads.
        outputs: Paths the stage writes.
    """

    name: str
    run: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]


@dataclass(frozen=True)
class Pipeline:
    """A parsed pipeline file.

    Attributes:
        name: Pipeline name.
        workdir: Directory the stages write under.
        stages: Stages in execution order.
        summary: Paths of result files to print at the end (tables, plots).
    """

    name: str
    workdir: Path
    stages: tuple[Stage, ...]
    summary: tuple[str, ...]


def _substitute(text: str, values: dict[str, str], where: str) -> str:
    def repl(match: re.Match[str]) -> str:
        key = match.group(1)
        if key not in values:
            raise ConfigError(f"{where}: unknown placeholder {{{key}}}; known: {sorted(values)}")
        return values[key]

    return _PLACEHOLDER.sub(repl, text)


def load_pipeline(path: Path, workdir: Path | None = None,
                  overrides: dict[str, str] | None = None) -> Pipeline:
    """Parse and check a pipeline file.

    Args:
        path: The YAML file.
        workdir: Override of its ``workdir``.
        overrides: Override of its ``vars``.

    Raises:
        ConfigError: Unknown keys, missing fields, duplicate stage names, unknown placeholders.
    """
    raw = load_config_file(path)
    unknown = sorted(set(raw) - {"name", "workdir", "vars", "stages", "summary"})
    if unknown:
        raise ConfigError(f"{path}: unknown keys {unknown}")
    if not isinstance(raw.get("stages"), list) or not raw["stages"]:
        raise ConfigError(f"{path}: needs a non-empty list 'stages'")
    values = {k: str(v) for k, v in (raw.get("vars") or {}).items()}
    values.update(overrides or {})
    wd = workdir or Path(str(raw.get("workdir", f"runs/{path.stem}")))
    values["workdir"] = str(wd)
    stages, names = [], set()
    for i, item in enumerate(raw["stages"]):
        where = f"{path}: stage {i}"
        if not isinstance(item, dict):
            raise ConfigError(f"{where}: expected a mapping")
        bad = sorted(set(item) - {"name", "run", "inputs", "outputs"})
        if bad:
            raise ConfigError(f"{where}: unknown keys {bad}")
        name = str(item.get("name", ""))
        if not name or name in names:
            raise ConfigError(f"{where}: stage name {name!r} missing or duplicated")
        names.add(name)
        if not isinstance(item.get("run"), list) or not item["run"]:
            raise ConfigError(f"{where} ({name}): 'run' must be a non-empty list of arguments")

        def subst(seq: Any, name: str = name, where: str = where) -> tuple[str, ...]:
            return tuple(_substitute(str(v), values, f"{where} ({name})") for v in (seq or []))

        stages.append(Stage(name, subst(item["run"]), subst(item.get("inputs")),
                            subst(item.get("outputs"))))
    summary = tuple(_substitute(str(v), values, f"{path}: summary")
                    for v in raw.get("summary") or [])
    return Pipeline(str(raw.get("name", path.stem)), wd, tuple(stages), summary)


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


def run_pipeline(pipeline: Pipeline, force: bool = False, echo: Any = print) -> list[str]:
    """Run every stage that is not up to date, in order.

    Args:
        pipeline: The parsed pipeline.
        force: Run every stage even when up to date.
        echo: Where progress lines go.

    Returns:
        Names of the stages that ran.

    Raises:
        StageFailedError: A stage exited non-zero (its log file is named).
    """
    record_dir = pipeline.workdir / ".pipeline"
    log_dir = pipeline.workdir / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    ran = []
    for index, stage in enumerate(pipeline.stages, start=1):
        label = f"[{index}/{len(pipeline.stages)}] {stage.name}"
        if not force and stage_is_current(stage, record_dir):
            echo(f"{label}: up to date, skipped")
            continue
        echo(f"{label}: teachers {' '.join(stage.run)}")
        started = time.perf_counter()
        log_path = log_dir / f"{stage.name}.log"
        env = {**os.environ, "TEACHERS_NO_PROGRESS": os.environ.get("TEACHERS_NO_PROGRESS",
                                                                       "1")}
        with open(log_path, "w") as log:
            proc = subprocess.Popen([sys.executable, "-m", "teachers", *stage.run],
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                    env=env)
            assert proc.stdout is not None
            for line in proc.stdout:
                log.write(line)
                log.flush()
                echo(f"    {line.rstrip()}")
            code = proc.wait()
        if code != 0:
            raise StageFailedError(f"stage {stage.name} failed with exit code {code}; "
                                   f"see {log_path}")
        atomic_write_json(record_dir / f"{stage.name}.json",
                          {"key": _stage_key(stage), "outputs": _outputs_key(stage),
                           "run": list(stage.run)})
        echo(f"{label}: done in {time.perf_counter() - started:.1f} s")
        ran.append(stage.name)
    return ran
