import subprocess
import sys
import tomllib
from pathlib import Path

import yaml

from teachers.pipeline.runner import load_pipeline

ROOT = Path(__file__).resolve().parents[1]


def test_readme_starts_with_the_two_commands_ci_runs_the_test_one() -> None:
    lines = [ln for ln in (ROOT / "README.md").read_text().splitlines() if ln.strip()]
    assert lines[2].startswith("make demo") and lines[3].startswith("make test")
    assert "make test" in (ROOT / ".ci/run").read_text()


def test_torch_is_pinned_exactly() -> None:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    assert "torch==2.13.0" in deps
    assert "torch==2.13.0" in (ROOT / "Makefile").read_text()


def test_dockerfile_lints_clean_and_ships_the_pipelines() -> None:
    hadolint = Path(sys.executable).parent / "hadolint"
    proc = subprocess.run([str(hadolint), str(ROOT / "Dockerfile")], capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    text = (ROOT / "Dockerfile").read_text()
    assert "COPY pipelines ./pipelines" in text and 'ENTRYPOINT ["teachers"]' in text


def test_batch_job_runs_an_existing_pipeline() -> None:
    job = yaml.safe_load((ROOT / "pipelines/batch/k8s-job.yaml").read_text())
    container = job["spec"]["template"]["spec"]["containers"][0]
    assert container["args"][:2] == ["pipeline", "run"]
    spec = load_pipeline(ROOT / container["args"][2])
    for stage in spec.stages:
        for arg in stage.run:
            if arg.startswith("pipelines/"):
                assert (ROOT / arg).exists(), arg
