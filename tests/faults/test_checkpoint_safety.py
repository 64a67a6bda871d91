"""A shared checkpoint cannot run code: files holding more than tensors and plain data are
refused with a CheckpointError before any of their pickle runs (issue 15, item 11)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from teachers.errors import CheckpointError
from teachers.train.checkpoint import load_checkpoint, save_checkpoint
from tests.train.conftest import write_synthetic


class _Payload:
    """Unpickles as ``os.system(command)``: what a malicious checkpoint would carry."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return os.system, (self.command,)


def _malicious(path: Path, marker: Path) -> Path:
    torch.save({"model": {"w": torch.zeros(2)}, "config": {},
                "extra": _Payload(f"touch {marker}")}, path)
    return path


def test_malicious_checkpoint_is_refused_and_nothing_runs(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    path = _malicious(tmp_path / "bad.pt", marker)
    with pytest.raises(CheckpointError, match="refused"):
        load_checkpoint(path)
    assert not marker.exists()


def test_cli_evaluate_refuses_it_with_one_named_error(tmp_path: Path) -> None:
    from teachers.cli.main import cli

    marker = tmp_path / "ran"
    path = _malicious(tmp_path / "bad.pt", marker)
    shards = write_synthetic(tmp_path / "shards", 4, 0)
    result = CliRunner().invoke(cli, ["evaluate", "--checkpoint", str(path), "--shards",
                                      str(shards), "--out", str(tmp_path / "out")])
    assert result.exit_code != 0
    assert isinstance(result.exception, CheckpointError)
    assert "refused" in str(result.exception) and str(path) in str(result.exception)
    assert not marker.exists()


def test_plain_checkpoints_still_round_trip(tmp_path: Path) -> None:
    state = {"epoch": 3, "model": {"w": torch.arange(4.0)}, "best": 1.5,
             "history": [{"epoch": 0, "val_min_fde_6": 2.0}],
             "config": {"model": {"scorer": "joint", "temporal_strides": [1, 2]}},
             "optimizer": {"state": {0: {"step": torch.tensor(3.0)}},
                           "param_groups": [{"lr": 1e-3, "betas": (0.9, 0.999)}]}}
    save_checkpoint(tmp_path / "ok.pt", state)
    back = load_checkpoint(tmp_path / "ok.pt")
    assert back["history"] == state["history"] and back["config"] == state["config"]
    assert torch.equal(back["model"]["w"], state["model"]["w"])
