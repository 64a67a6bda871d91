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


def _real_state() -> dict:
    """A checkpoint state of a tiny real model (its config and its weights)."""
    from teachers.models.misc import MISCModel
    from teachers.train.config import train_config_from_dict

    cfg = train_config_from_dict({"model": {"hidden_dim": 8, "num_heads": 2}})
    return {"config": cfg.to_dict(), "model": MISCModel(cfg.model).state_dict()}


def _with(change: str) -> dict:
    state = _real_state()
    if change == "config-string":
        state["config"] = "hidden_dim=8"
    elif change == "config-list":
        state["config"] = [1, 2]
    elif change == "model-int":
        state["model"] = 3
    elif change == "huge-hidden-dim":  # asks for a 160 GB model: refused by shapes alone
        state["config"]["model"]["hidden_dim"] = 200_000
    elif change == "unknown-config-key":
        state["config"]["model"]["wings"] = 2
    elif change == "missing-weight":
        state["model"].pop(next(iter(state["model"])))
    return state


@pytest.mark.parametrize(("change", "fragments"), [
    ("config-string", ("mapping 'config'", "str")),
    ("config-list", ("mapping 'config'", "list")),
    ("model-int", ("mapping 'model'", "int")),
    ("huge-hidden-dim", ("weights do not fit", "of another shape", "200000")),
    ("unknown-config-key", ("not a training config", "wings")),
    ("missing-weight", ("weights do not fit", "1 missing")),
], ids=lambda v: v if isinstance(v, str) else "")
def test_bad_checkpoint_contents_are_one_named_error(tmp_path: Path, change: str,
                                                     fragments: tuple[str, ...]) -> None:
    from teachers.errors import CheckpointError
    from teachers.train.checkpoint import model_from_checkpoint

    path = tmp_path / "bad.pt"
    save_checkpoint(path, _with(change))
    with pytest.raises(CheckpointError) as info:
        model_from_checkpoint(path)
    message = str(info.value)
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message, (fragment, message)
    model, _ = model_from_checkpoint(_saved(tmp_path / "ok.pt", _real_state()))
    assert sum(p.numel() for p in model.parameters()) > 0


def _saved(path: Path, state: dict) -> Path:
    save_checkpoint(path, state)
    return path
