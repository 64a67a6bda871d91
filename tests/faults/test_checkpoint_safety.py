"""A shared checkpoint cannot run code: files holding more than tensors and plain data are
refused with a CheckpointError before any of their pickle runs (issue 15, item 11)."""

from __future__ import annotations

import math
import os
import shutil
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


def _model_state(config: dict) -> dict:
    """The weights of a fresh model of ``config`` (a training config as a dict)."""
    from teachers.models.misc import MISCModel
    from teachers.train.config import train_config_from_dict

    return MISCModel(train_config_from_dict(config).model).state_dict()


def _real_state() -> dict:
    """A checkpoint state of a tiny real model (its config and its weights)."""
    from teachers.train.config import train_config_from_dict

    cfg = train_config_from_dict({"model": {"hidden_dim": 8, "num_heads": 2}})
    return {"config": cfg.to_dict(), "model": _model_state(cfg.to_dict())}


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
    elif change == "huge-feature-buffers":  # weights fit; the feature store would ask 146 TiB
        state["config"]["features"]["max_agents"] = 10**12
    elif change == "missing-weight":
        state["model"].pop(next(iter(state["model"])))
    elif change in ("nan-weights", "inf-weights"):
        name = sorted(state["model"])[-1]
        state["model"][name] = state["model"][name].clone()
        state["model"][name].view(-1)[0] = math.nan if change == "nan-weights" else math.inf
    elif change == "other-k":  # weights of a K=8 model under a K=6 config
        state["model"] = _model_state({"model": {"hidden_dim": 8, "num_heads": 2,
                                                 "num_modes": 8}})
    return state


@pytest.mark.parametrize(("change", "fragments"), [
    ("config-string", ("mapping 'config'", "str")),
    ("config-list", ("mapping 'config'", "list")),
    ("model-int", ("mapping 'model'", "int")),
    ("huge-hidden-dim", ("weights do not fit", "of another shape", "200000")),
    ("unknown-config-key", ("not a training config", "wings")),
    ("missing-weight", ("weights do not fit", "1 missing")),
    ("huge-feature-buffers", ("not a training config", "max_agents x", "at most 1,000,000")),
    ("nan-weights", ("1 weight tensor(s) hold NaN or inf", "expected finite weights")),
    ("inf-weights", ("hold NaN or inf",)),
    ("other-k", ("weights do not fit", "of another shape", "for the config")),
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


# ------------------------------------------------------------------ resuming from a checkpoint


@pytest.fixture(scope="module")
def two_epoch_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    """A finished 2-epoch run of a tiny model on 8 synthetic scenarios, and its config."""
    from teachers.train.config import load_train_config
    from teachers.train.loop import train
    from tests.train.conftest import TINY

    root = tmp_path_factory.mktemp("resume")
    shards = write_synthetic(root / "train", 8, 0)
    cfg = load_train_config(None, [*TINY, f"data.train={shards}"])
    train(cfg, root / "run")
    return root / "run", cfg


def _resume_with(change: str, state: dict) -> dict:
    """An epoch checkpoint's state with one change (see RESUME_CASES)."""
    if change == "other-k":
        # The weights of a K=8 model: its heads have other shapes than the run's K=6 model.
        state["model"] = _model_state({**state["config"], "model": {
            **state["config"]["model"], "num_modes": 8}})
    elif change == "nan-weights":
        name = sorted(state["model"])[0]
        state["model"][name] = torch.full_like(state["model"][name], math.nan)
    elif change == "unknown-config-key":
        state["config"]["model"]["wings"] = 2
    elif change == "other-config-value":
        state["config"]["optim"]["lr"] = 0.5
    elif change == "no-history":
        del state["history"]
    elif change == "best-string":
        state["best"] = "low"
    elif change == "optimizer-other-groups":
        state["optimizer"] = {"state": {}, "param_groups": []}
    return state


#: change -> fragments of the CheckpointError (which also names the checkpoint). Each one was
#: a traceback (KeyError, RuntimeError of load_state_dict, ValueError of the optimizer) or a
#: silent resume from NaN weights or another run's config before the checks of resume_run.
RESUME_CASES = {
    "nan-weights": ("hold NaN or inf", "expected finite weights"),
    "other-k": ("weights do not fit", "of another shape"),
    "unknown-config-key": ("its config is not its run's config", "model.wings"),
    "other-config-value": ("its config is not its run's config", "optim.lr"),
    "no-history": ("expected an entry 'history' of type list", "NoneType"),
    "best-string": ("expected an entry 'best'", "str"),
    "optimizer-other-groups": ("optimizer state does not fit", "parameter groups"),
}


@pytest.mark.parametrize("change", sorted(RESUME_CASES), ids=str)
def test_resume_from_a_bad_epoch_checkpoint_names_it(
        tmp_path: Path, two_epoch_run: tuple[Path, object], change: str) -> None:
    from teachers.train.checkpoint import load_checkpoint
    from teachers.train.loop import train

    source, cfg = two_epoch_run
    run = tmp_path / "run"
    shutil.copytree(source, run)
    (run / "checkpoints" / "epoch-001.pt").unlink()  # a run killed in its second epoch
    path = run / "checkpoints" / "epoch-000.pt"
    save_checkpoint(path, _resume_with(change, load_checkpoint(path)))
    with pytest.raises(CheckpointError) as info:
        train(cfg, run, resume=True)  # type: ignore[arg-type]
    message = str(info.value)
    assert message.startswith(f"{path}: "), message
    for fragment in RESUME_CASES[change]:
        assert fragment in message, (fragment, message)
    assert not (run / "checkpoints" / "epoch-001.pt").exists()


def test_resume_from_a_good_epoch_checkpoint_still_works(
        tmp_path: Path, two_epoch_run: tuple[Path, object]) -> None:
    from teachers.train.loop import train

    source, cfg = two_epoch_run
    run = tmp_path / "run"
    shutil.copytree(source, run)
    (run / "checkpoints" / "epoch-001.pt").unlink()
    train(cfg, run, resume=True)  # type: ignore[arg-type]
    assert (run / "checkpoints" / "epoch-001.pt").read_bytes() == \
        (source / "checkpoints" / "epoch-001.pt").read_bytes()
