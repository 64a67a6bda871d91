import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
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
    docs = yaml.safe_load_all((ROOT / "pipelines/batch/k8s-job.yaml").read_text())
    job = next(d for d in docs if d["metadata"]["name"] == "teachers-final")
    container = job["spec"]["template"]["spec"]["containers"][0]
    assert container["args"][:2] == ["pipeline", "run"]
    spec = load_pipeline(ROOT / container["args"][2])
    for stage in spec.stages:
        for arg in stage.run:
            if arg.startswith("pipelines/"):
                assert (ROOT / arg).exists(), arg


def test_kubernetes_manifests_validate_offline() -> None:
    """pipelines/batch/k8s-job.yaml against the Kubernetes 1.31 schema (strict), and its wiring."""
    import copy

    import kubernetes_validate
    import yaml

    docs = list(yaml.safe_load_all((ROOT / "pipelines" / "batch" / "k8s-job.yaml").read_text()))
    for doc in docs:
        kubernetes_validate.validate(doc, "1.31.0", strict=True)
    by_name = {d["metadata"]["name"]: d for d in docs}
    claim = next(d for d in docs if d["kind"] == "PersistentVolumeClaim")["metadata"]["name"]
    for doc in docs:
        if doc["kind"] == "Job":
            volumes = doc["spec"]["template"]["spec"]["volumes"]
            assert [v["persistentVolumeClaim"]["claimName"] for v in volumes] == [claim]
    members = by_name["teachers-members"]["spec"]
    container = members["template"]["spec"]["containers"][0]
    assert members["completionMode"] == "Indexed"
    assert container["args"][-2:] == ["--member-index", "$(MEMBER_INDEX)"]
    env = {e["name"]: e for e in container["env"]}
    assert "job-completion-index" in env["MEMBER_INDEX"]["valueFrom"]["fieldRef"]["fieldPath"]
    assert str(members["completions"]) == container["args"][container["args"].index(
        "--members") + 1]
    # the check can fail: a misspelt field is refused
    broken = copy.deepcopy(by_name["teachers-members"])
    broken["spec"]["completionsMode"] = "Indexed"
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(broken, "1.31.0", strict=True)
