from pathlib import Path

import pytest
from click.testing import CliRunner

from teachers.cli.main import cli
from teachers.errors import ConfigError
from teachers.pipeline.runner import StageFailedError, fingerprint, load_pipeline, run_pipeline


def test_runs_then_skips_then_reruns_what_changed(tmp_path: Path, pipeline_file: Path) -> None:
    lines: list[str] = []
    spec = load_pipeline(pipeline_file, tmp_path / "work")
    assert run_pipeline(spec, echo=lines.append) == ["train", "evaluate"]
    report = (tmp_path / "work/report/metrics.json").read_bytes()
    assert run_pipeline(spec, echo=lines.append) == []
    assert any("up to date" in line for line in lines)
    # A lost output makes its stage (only) run again, with the same result.
    (tmp_path / "work/report/metrics.json").unlink()
    assert run_pipeline(spec, echo=lines.append) == ["evaluate"]
    assert (tmp_path / "work/report/metrics.json").read_bytes() == report
    # Another setting re-runs the stage and everything downstream of its outputs.
    more = load_pipeline(pipeline_file, tmp_path / "work", {"epochs": "2"})
    assert run_pipeline(more, echo=lines.append) == ["train", "evaluate"]


def test_cli_prints_summary(tmp_path: Path, pipeline_file: Path) -> None:
    result = CliRunner().invoke(cli, ["pipeline", "run", str(pipeline_file), "--workdir",
                                      str(tmp_path / "w")], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "min_fde_6" in result.output


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("stages: []\n", "non-empty"),
        ("stages:\n  - {name: a, run: [x, '{nope}']}\n", "nope"),
        ("stages:\n  - {name: a, run: [x]}\n  - {name: a, run: [y]}\n", "duplicated"),
        ("stages:\n  - {name: a, run: [x], when: 1}\n", "unknown keys"),
        ("colour: red\nstages:\n  - {name: a, run: [x]}\n", "unknown keys"),
    ],
    ids=["empty", "placeholder", "duplicate", "stage-key", "top-key"],
)
def test_bad_pipeline_files(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "p.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=needle):
        load_pipeline(path)


def test_failed_stage_names_its_log(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    path.write_text("stages:\n  - {name: bad, run: [data, inspect, /no/such/dir]}\n")
    with pytest.raises(StageFailedError, match="bad.log"):
        run_pipeline(load_pipeline(path, tmp_path / "w"), echo=lambda _: None)
    assert fingerprint(tmp_path / "missing") == "missing"
