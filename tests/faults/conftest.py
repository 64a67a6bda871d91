"""Fixtures of the fault suite: tiny real pipeline inputs made once, the kill budget, the tally.

``TEACHERS_FAULT_KILLS`` sets the number of SIGKILLs spread over the kill-suite stages (unset:
the bounded CI subset, :data:`CI_KILLS`). The session prints a tally of kills and malformed
inputs at the end and, where ``TEACHERS_FAULT_REPORT`` names a file, writes it there as JSON.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from tests.faults.killer import cli, fast_env, run_once

#: Kills per full run of the kill suite when TEACHERS_FAULT_KILLS is unset (CI subset).
CI_KILLS = 14
#: Overrides that make a MISC model tiny (as tests/train/conftest.py's TINY).
TINY = [
    "model.hidden_dim=16", "model.num_heads=2", "model.grid_channels=8",
    "model.grid_extent_m=16.0", "model.voxel_size_m=4.0", "features.max_agents=4",
    "features.max_lanes=8", "optim.batch_size=8", "num_threads=1",
]


def tiny_sets() -> list[str]:
    """TINY as repeated ``--set KEY=VALUE`` options."""
    return [arg for item in TINY for arg in ("--set", item)]


#: Small real NGSIM files (2 and 6 windows with the default window).
NGSIM_FILES = ("USA_US101-1_2_T-1.xml", "USA_Peach-4_6_T-1.xml")


def pytest_configure(config: pytest.Config) -> None:
    """Register the suite's marker."""
    config.addinivalue_line("markers", "kills: SIGKILL-and-resume runs of the real CLI")


@dataclass
class Tally:
    """Counts reported at the end of the session."""

    kills_tried: int = 0
    kills_survived: int = 0
    attempts: int = 0
    stages: dict[str, dict[str, Any]] = field(default_factory=dict)
    bad_inputs_tried: int = 0
    bad_inputs_handled: int = 0
    determinism: str = "not run"


_TALLY = Tally()


@pytest.fixture(scope="session")
def tally() -> Tally:
    """The session's counters."""
    return _TALLY


def pytest_terminal_summary(terminalreporter: Any) -> None:
    """Print (and optionally write) the fault tally."""
    t = _TALLY
    if not (t.attempts or t.bad_inputs_tried or t.determinism != "not run"):
        return
    mid = sum(int(s.get("kills_mid_write", 0)) for s in t.stages.values())
    lines = [f"kills: {t.kills_tried} tried ({t.attempts} runs started, {mid} after the first "
             f"output file), {t.kills_survived} survived",
             f"malformed inputs: {t.bad_inputs_tried} tried, {t.bad_inputs_handled} handled",
             f"determinism: {t.determinism}"]
    lines += [f"  {name}: {s}" for name, s in sorted(t.stages.items())]
    terminalreporter.write_sep("-", "fault suite tally")
    for line in lines:
        terminalreporter.write_line(line)
    target = os.environ.get("TEACHERS_FAULT_REPORT")
    if target:
        Path(target).write_text(json.dumps(t.__dict__, indent=2, sort_keys=True) + "\n")


def kill_budget(stages: int) -> int:
    """Kills per stage: TEACHERS_FAULT_KILLS (or CI_KILLS) spread over ``stages`` stages."""
    raw = os.environ.get("TEACHERS_FAULT_KILLS", "")
    total = int(raw) if raw.strip() else CI_KILLS
    return max(1, -(-total // stages))


def run_ok(*args: str, cwd: Path) -> None:
    """Run ``teachers ARGS`` and fail the test with its stderr where it fails."""
    done = run_once(cli(*args), cwd, fast_env())
    if done.returncode != 0:
        pytest.fail(f"teachers {' '.join(args)} exited {done.returncode}:\n{done.stderr}")


@dataclass(frozen=True)
class PipelineInputs:
    """Outputs of one run of :func:`run_pipeline`, read-only for the tests that use them.

    Attributes:
        root: The fixture's directory; ``root/first`` holds the tree, ``root/run`` is where
            it was made (and where the determinism test makes it again).
        scenarios: Simulated scenario shard set (57 scenarios in 4 shards).
        ensemble: Finished 2-member tiny ensemble.
        predictions: Its prediction shards.
        targets: The teacher targets clustered from them.
    """

    root: Path
    scenarios: Path
    ensemble: Path
    predictions: Path
    targets: Path


def run_pipeline(root: Path) -> list[str]:
    """Simulate -> ensemble-train -> predict -> cluster -> train a student -> evaluate.

    Returns:
        The failure of the first stage that failed (empty: every stage ran).
    """
    root.mkdir(parents=True)
    sim, ens, pred = root / "sim", root / "ens", root / "pred"
    targets, student, report = root / "targets", root / "student", root / "eval"
    stages = [
        ["data", "simulate", "--seed", "2", "--duration", "20", "--network", "grid",
         "--shard-size", "16", "--out", str(sim)],
        ["ensemble-train", *tiny_sets(), "--train", str(sim), "--val", str(sim), "--epochs",
         "2", "--members", "2", "--backend", "serial", "--out", str(ens)],
        ["predict", "--ensemble", str(ens), "--shards", str(sim), "--batch-size", "8",
         "--backend", "serial", "--out", str(pred)],
        ["cluster", "--predictions", str(pred), "--J", "6", "--out", str(targets)],
        ["train", *tiny_sets(), "--train", str(sim), "--val", str(sim), "--targets",
         str(targets), "--epochs", "2", "--seed", "7", "--out", str(student)],
        ["evaluate", "--ensemble", str(ens), "--checkpoint", str(student / "best.pt"),
         "--targets", str(targets), "--shards", str(sim), "--max-shift", "2", "--out",
         str(report)],
    ]
    for args in stages:
        done = run_once(cli(*args), root, fast_env(), timeout_s=300)
        if done.returncode != 0:
            return [f"teachers {args[0]} exited {done.returncode}: {done.stderr[-2000:]}"]
    return []


def build_pipeline_inputs(tmp_path_factory: pytest.TempPathFactory) -> PipelineInputs:
    """The whole tiny pipeline, run through the real CLI, kept as ``root/first``.

    The session fixture ``pipeline_inputs`` (tests/conftest.py, shared by the fault and report
    suites, so that it runs once per session) calls this. Under pytest-xdist the workers share
    one run: the first worker to get the lock builds it in the directory that holds every
    worker's base temporary directory, and the others wait for it and read it (or its failure).
    """
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return _build_in(tmp_path_factory.mktemp("pipeline"))
    from filelock import FileLock  # noqa: PLC0415 - only xdist sessions share the run

    shared = tmp_path_factory.getbasetemp().parent
    root, failed = shared / "pipeline-shared", shared / "pipeline-shared.failed"
    with FileLock(str(shared / "pipeline-shared.lock")):
        if failed.exists():
            pytest.fail(failed.read_text())
        if not (root / "first").is_dir():
            try:
                return _build_in(root)
            except BaseException as error:  # recorded for the other workers, re-raised
                failed.write_text(f"the shared pipeline fixture failed: {error}")
                raise
    return _inputs(root)


def _build_in(root: Path) -> PipelineInputs:
    """Run :func:`run_pipeline` in ``root/run`` and keep a copy as ``root/first``."""
    failures = run_pipeline(root / "run")
    if failures:
        pytest.fail(failures[0])
    shutil.copytree(root / "run", root / "first")
    return _inputs(root)


def _inputs(root: Path) -> PipelineInputs:
    """The :class:`PipelineInputs` of a finished run kept in ``root/first``."""
    first = root / "first"
    return PipelineInputs(root, first / "sim", first / "ens", first / "pred", first / "targets")
