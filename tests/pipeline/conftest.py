"""A tiny two-stage pipeline (train 1 epoch, evaluate) on synthetic shards."""

from pathlib import Path

import pytest

from ..train.conftest import TINY, write_synthetic

PIPELINE = """
name: tiny
vars: {epochs: 1}
stages:
  - name: train
    run: [train, --train, "{data}/train", --val, "{data}/val", --epochs, "{epochs}",
          --out, "{workdir}/run", --resume, --overwrite, SETS]
    inputs: ["{data}/train", "{data}/val"]
    outputs: ["{workdir}/run"]
  - name: evaluate
    run: [evaluate, --checkpoint, "{workdir}/run/best.pt", --shards, "{data}/val",
          --max-shift, "1", --out, "{workdir}/report"]
    inputs: ["{workdir}/run"]
    outputs: ["{workdir}/report/metrics.json"]
summary: ["{workdir}/report/metrics.md"]
"""


@pytest.fixture()
def pipeline_file(tmp_path: Path) -> Path:
    data = tmp_path / "data"
    write_synthetic(data / "train", 16, 0)
    write_synthetic(data / "val", 8, 1)
    sets = ", ".join(f"--set, {item}" for item in TINY)
    path = tmp_path / "tiny.yaml"
    path.write_text(PIPELINE.replace("SETS", sets).replace("vars: {epochs: 1}",
                                                           f"vars: {{epochs: 1, data: {data}}}"))
    return path
