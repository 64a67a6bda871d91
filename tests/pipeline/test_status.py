import os
from pathlib import Path

import pytest
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.errors import PipelineRecordError
from teachers.pipeline.runner import load_pipeline, run_pipeline
from teachers.pipeline.status import StageStatus, format_status, pipeline_status


def _states(statuses: list[StageStatus]) -> dict[str, str]:
    return {s.name: s.state for s in statuses}


def test_to_run_done_changed(tmp_path: Path, pipeline_file: Path) -> None:
    work = tmp_path / "work"
    spec = load_pipeline(pipeline_file, work)
    assert _states(pipeline_status(spec)) == {"train": "to run", "evaluate": "to run"}
    assert not work.exists() or not any(work.iterdir())  # nothing written before a run
    run_pipeline(spec, echo=lambda _: None)
    done = pipeline_status(spec)
    assert _states(done) == {"train": "done", "evaluate": "done"}
    assert all(s.seconds is not None and s.seconds > 0 for s in done)
    # Another setting changes the train stage's command; evaluate reads the run folder,
    # which is as recorded until train runs again.
    more = load_pipeline(pipeline_file, work, {"epochs": "2"})
    assert _states(pipeline_status(more)) == {"train": "changed", "evaluate": "done"}
    # A lost output: its stage is no longer done.
    (work / "report/metrics.json").unlink()
    assert _states(pipeline_status(spec)) == {"train": "done", "evaluate": "changed"}


def test_started_from_temporary_log(tmp_path: Path, pipeline_file: Path) -> None:
    work = tmp_path / "work"
    spec = load_pipeline(pipeline_file, work)
    logs = work / "logs"
    logs.mkdir(parents=True)
    older = logs / ".train.log.aaaa.tmp"
    older.write_text("killed long ago\n")
    os.utime(older, (1000.0, 1000.0))
    newest = logs / ".train.log.bbbb.tmp"
    newest.write_text("building features\nepoch 1/3 ━━ 10%\repoch 1/3 ━━━━ 50%\n\n")
    os.utime(newest, (5000.0, 5000.0))
    train, evaluate = pipeline_status(spec, now=5090.0)
    assert train == StageStatus("train", "started", idle_s=90.0, last_line="epoch 1/3 ━━━━ 50%",
                                log=newest)
    assert evaluate.state == "to run"
    text = format_status(spec, [train, evaluate])
    assert "log written 90 s ago: epoch 1/3 ━━━━ 50%" in text
    assert text.rstrip().endswith("0 done, 1 started, 0 changed, 1 to run of 2 stages; "
                                  "the done ones ran 0 s")


def test_started_training_shows_its_run_log(tmp_path: Path, pipeline_file: Path) -> None:
    # A training stage run by the pipeline writes its epochs to RUN/train.log, not its stage
    # log: the newer of the two is shown.
    work = tmp_path / "work"
    spec = load_pipeline(pipeline_file, work)
    (work / "logs").mkdir(parents=True)
    temp = work / "logs/.train.log.cccc.tmp"
    temp.write_text("")
    os.utime(temp, (5000.0, 5000.0))
    (work / "run").mkdir()
    run_log = work / "run/train.log"
    run_log.write_text("run: epoch 0: val_min_fde_6=1.2\nrun: epoch 1: val_min_fde_6=1.1\n")
    os.utime(run_log, (5030.0, 5030.0))
    train = pipeline_status(spec, now=5040.0)[0]
    assert (train.state, train.idle_s, train.log) == ("started", 10.0, run_log)
    assert train.last_line == "run: epoch 1: val_min_fde_6=1.1"
    assert f"log ({run_log}) written 10 s ago: run: epoch 1" in format_status(spec, [train])
    # A run log older than the temporary log (an earlier run's) is not the one shown.
    os.utime(run_log, (4000.0, 4000.0))
    assert pipeline_status(spec, now=5040.0)[0].log == temp


def test_done_wins_over_a_leftover_temporary_log(tmp_path: Path, pipeline_file: Path) -> None:
    work = tmp_path / "work"
    spec = load_pipeline(pipeline_file, work)
    run_pipeline(spec, echo=lambda _: None)
    (work / "logs/.train.log.zzzz.tmp").write_text("a run killed before the one that ended\n")
    assert _states(pipeline_status(spec))["train"] == "done"


def test_bad_record_is_named(tmp_path: Path, pipeline_file: Path) -> None:
    work = tmp_path / "work"
    spec = load_pipeline(pipeline_file, work)
    (work / ".pipeline").mkdir(parents=True)
    (work / ".pipeline/train.json").write_text("[1, 2]")
    with pytest.raises(PipelineRecordError, match="train"):
        pipeline_status(spec)


@pytest.mark.parametrize(
    ("seconds", "shown"),
    [(3.4, "ran 3 s"), (119.0, "ran 119 s"), (150.0, "ran 2.5 min")],
)
def test_format_durations(tmp_path: Path, pipeline_file: Path, seconds: float,
                          shown: str) -> None:
    spec = load_pipeline(pipeline_file, tmp_path / "work")
    text = format_status(spec, [StageStatus("train", "done", seconds),
                                StageStatus("evaluate", "changed")])
    assert f"train     done     {shown}" in text
    assert f"1 done, 0 started, 1 changed, 0 to run of 2 stages; the done ones {shown}" in text


def test_cli(tmp_path: Path, pipeline_file: Path) -> None:
    work = tmp_path / "w"
    runner = CliRunner()
    before = runner.invoke(cli, ["pipeline", "status", str(pipeline_file), "--workdir",
                                 str(work)], catch_exceptions=False)
    assert before.exit_code == 0, before.output
    assert "0 done, 0 started, 0 changed, 2 to run of 2 stages" in before.output
    run = runner.invoke(cli, ["pipeline", "run", str(pipeline_file), "--workdir", str(work)],
                        catch_exceptions=False)
    assert run.exit_code == 0, run.output
    after = runner.invoke(cli, ["pipeline", "status", str(pipeline_file), "--workdir",
                                str(work)], catch_exceptions=False)
    assert "2 done, 0 started, 0 changed, 0 to run of 2 stages" in after.output
    changed = runner.invoke(cli, ["pipeline", "status", str(pipeline_file), "--workdir",
                                  str(work), "--var", "epochs=2"], catch_exceptions=False)
    assert "1 done, 0 started, 1 changed, 0 to run" in changed.output
    bad = runner.invoke(cli, ["pipeline", "status", str(pipeline_file), "--var", "epochs"])
    assert bad.exit_code != 0 and "KEY=VALUE" in bad.output
