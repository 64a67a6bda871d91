"""Every pipeline and training config shipped under pipelines/studies parses."""

from pathlib import Path

import pytest

from teachers.config import load_config_file
from teachers.pipeline.runner import load_pipeline
from teachers.train.config import train_config_from_dict

ROOT = Path(__file__).resolve().parents[2]
STUDIES = sorted((ROOT / "pipelines" / "studies").glob("*.yaml"))


@pytest.mark.parametrize("path", STUDIES, ids=[p.name for p in STUDIES])
def test_study_files_load(path: Path) -> None:
    raw = load_config_file(path)
    if "stages" in raw:
        pipeline = load_pipeline(path)
        assert pipeline.stages
        # every stage's {placeholder} is substituted
        assert not any("{" in arg for stage in pipeline.stages for arg in stage.run)
        for stage in pipeline.stages:
            if stage.run[0] == "train":
                config = stage.run[stage.run.index("--config") + 1]
                train_config_from_dict(load_config_file(ROOT / config))
    else:
        train_config_from_dict(raw)


def test_studies_are_found() -> None:
    assert {p.name for p in STUDIES} >= {"cls-temperature.yaml", "teacher-cls.yaml",
                                          "ngsim-goal-ref.yaml", "ngsim-ttc.yaml"}
