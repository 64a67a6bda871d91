"""Kill suite: SIGKILL every stage of the real CLI at random moments, resume, compare bytes.

For each stage an uninterrupted reference run measures the stage's wall time; then, in a fresh
output directory, the same command is started and SIGKILLed (whole process group) after a
seeded random delay within that time, several times in a row, and finally run to completion.
Kills come in rounds (each from an empty output directory, up to 3 kills in a row, then a
run to completion): checked after every round, the final run succeeds and the output tree is
byte-identical to the reference (except ``timing.csv``, logs and hidden ``.*.tmp`` leftovers
of killed writers); throughout, no file under a final name is ever seen partial (watcher, see
:mod:`tests.faults.killer`).
Kills per stage: ``TEACHERS_FAULT_KILLS`` (total) / number of stages; see docs/FAULTS.md.
"""

from __future__ import annotations

import json
import random
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from tests.data.test_argoverse2 import SID, make_variants
from tests.faults.conftest import (
    NGSIM_FILES,
    PipelineInputs,
    Tally,
    kill_budget,
    tiny_sets,
)
from tests.faults.killer import cli, compare_trees, kill_loop, temp_leftovers, timed

pytestmark = pytest.mark.kills


@dataclass(frozen=True)
class Stage:
    """One stage under test.

    Attributes:
        name: Test id.
        prepare: ``(tmp_path, inputs, shared_data) -> argv builder``: makes the stage's inputs
            (once per test) and returns a function from an output directory to the argv.
    """

    name: str
    prepare: Callable[[Path, PipelineInputs, Path], Callable[[Path], list[str]]]


def _commonroad(tmp: Path, inputs: PipelineInputs, shared: Path) -> Callable[[Path], list[str]]:
    files = [str(shared / "ngsim-commonroad" / name) for name in NGSIM_FILES]
    return lambda out: cli("data", "import", "commonroad", *files, "--shard-size", "2",
                           "--out", str(out))


def _av2(tmp: Path, inputs: PipelineInputs, shared: Path) -> Callable[[Path], list[str]]:
    sample = shared / "av2-sample" / SID
    table = pq.read_table(sample / f"scenario_{SID}.parquet")
    map_obj = json.loads((sample / f"log_map_archive_{SID}.json").read_text())
    make_variants(tmp / "av2-in", table, map_obj, 12, seed=7)
    return lambda out: cli("data", "import", "av2", str(tmp / "av2-in"), "--shard-size", "3",
                           "--out", str(out))


def _simulate(tmp: Path, inputs: PipelineInputs, shared: Path) -> Callable[[Path], list[str]]:
    return lambda out: cli("data", "simulate", "--seed", "1", "--duration", "20", "--network",
                           "grid", "--shard-size", "4", "--out", str(out))


def _ensemble(tmp: Path, inputs: PipelineInputs, shared: Path) -> Callable[[Path], list[str]]:
    return lambda out: cli("ensemble-train", *tiny_sets(), "--train", str(inputs.scenarios),
                           "--val", str(inputs.scenarios), "--epochs", "3", "--members", "2",
                           "--backend", "serial", "--out", str(out))


def _predict(tmp: Path, inputs: PipelineInputs, shared: Path) -> Callable[[Path], list[str]]:
    return lambda out: cli("predict", "--ensemble", str(inputs.ensemble), "--shards",
                           str(inputs.scenarios), "--batch-size", "4", "--backend", "serial",
                           "--out", str(out))


def _cluster(tmp: Path, inputs: PipelineInputs, shared: Path) -> Callable[[Path], list[str]]:
    return lambda out: cli("cluster", "--predictions", str(inputs.predictions), "--J", "6",
                           "--chunk-size", "4", "--out", str(out))


def _train(tmp: Path, inputs: PipelineInputs, shared: Path) -> Callable[[Path], list[str]]:
    return lambda out: cli("train", *tiny_sets(), "--train", str(inputs.scenarios), "--val",
                           str(inputs.scenarios), "--epochs", "4", "--seed", "3", "--resume",
                           "--out", str(out))


STAGES = [
    Stage("import-commonroad", _commonroad),
    Stage("import-av2", _av2),
    Stage("simulate", _simulate),
    Stage("ensemble-train", _ensemble),
    Stage("predict", _predict),
    Stage("cluster", _cluster),
    Stage("train", _train),
]


@pytest.mark.parametrize("stage", STAGES, ids=[s.name for s in STAGES])
def test_killed_stage_resumes_to_identical_bytes(stage: Stage, pipeline_inputs: PipelineInputs,
                                                 shared_data: Path, tmp_path: Path,
                                                 tally: Tally) -> None:
    argv = stage.prepare(tmp_path, pipeline_inputs, shared_data)
    ref, out = tmp_path / "out-ref", tmp_path / "out-run"
    duration_s, done = timed(argv(ref), tmp_path)
    assert done.returncode == 0, done.stderr
    kills = kill_budget(len(STAGES))
    rng = random.Random(f"{stage.name}/{kills}")
    replace = (str(ref).encode(), str(out).encode())
    report = kill_loop(argv(out), tmp_path, [out], kills, duration_s, rng,
                       verify=lambda: compare_trees(ref, out, replace))
    tally.attempts += report.attempts
    tally.kills_tried += report.kills
    tally.kills_survived += report.kills_survived
    tally.stages[stage.name] = {
        "kills": report.kills, "survived": report.kills_survived, "rounds": report.rounds,
        "attempts": report.attempts, "kills_mid_write": report.kills_mid_write,
        "duration_s": round(duration_s, 2), "polls": report.polls,
        "temp_leftovers": len(temp_leftovers(out)),
        "delays_s": [round(d, 2) for d in report.delays_s]}
    assert not report.problems, report.problems[:10]
    assert report.final_rc == 0, report.final_stderr
    assert report.kills >= 1 and report.polls > 0


def test_train_killed_before_its_epoch_checkpoint_redoes_the_epoch(
        pipeline_inputs: PipelineInputs, tmp_path: Path) -> None:
    """The state a kill leaves after best.pt and metrics.csv, before the epoch checkpoint.

    The epoch checkpoint is written last and marks the epoch finished, so the resumed run
    redoes the last epoch and must end with the reference's bytes (best.pt included).
    """
    argv = _train(tmp_path, pipeline_inputs, Path())
    ref, out = tmp_path / "out-ref", tmp_path / "out-run"
    for target in (ref, out):
        _, done = timed(argv(target), tmp_path)
        assert done.returncode == 0, done.stderr
    (out / "checkpoints" / "epoch-003.pt").unlink()
    _, done = timed(argv(out), tmp_path)
    assert done.returncode == 0, done.stderr
    assert not compare_trees(ref, out)
