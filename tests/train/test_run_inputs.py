"""A run remembers what it was trained on: inputs remade at the same path make it stale."""

import json
import os
import shutil
from pathlib import Path

import pytest
import torch

from teachers.errors import CheckpointError
from teachers.train.checkpoint import load_checkpoint
from teachers.train.config import load_train_config
from teachers.train.loop import train
from teachers.train.run_dir import INPUTS_NAME, changed_inputs, run_config_matches, run_inputs

from .conftest import TINY, write_synthetic


def _sets(root: Path) -> dict[str, Path]:
    """Three stand-in shard sets (a manifest each) and a run directory with one checkpoint."""
    sets = {}
    for key in ("train", "val", "targets"):
        (root / key).mkdir(parents=True)
        (root / key / "manifest.json").write_text(json.dumps({"set": key}))
        sets[key] = root / key
    (root / "run" / "checkpoints").mkdir(parents=True)
    return sets


def _config(sets: dict[str, Path]):
    return load_train_config(None, [*TINY, *(f"data.{k}={v}" for k, v in sets.items())])


def _age(path: Path, seconds: float) -> None:
    """Set ``path``'s mtime ``seconds`` before now."""
    when = path.stat().st_mtime - seconds
    os.utime(path, (when, when))


# (case, what happens to the run and its inputs after it trained, the inputs that changed)
CASES = [
    ("no checkpoint yet: nothing trained", "no-checkpoint", []),
    ("recorded, nothing remade", "recorded", []),
    ("recorded, targets remade with other bytes", "recorded+targets-other", ["targets"]),
    ("recorded, targets remade with the same bytes", "recorded+targets-same", []),
    ("recorded, train and val remade", "recorded+train-other+val-other", ["train", "val"]),
    ("recorded, targets set removed", "recorded+targets-gone", ["targets"]),
    ("unreadable record", "recorded+corrupt", ["train", "val", "targets"]),
    ("no record, inputs older than the first epoch", "legacy", []),
    ("no record, targets newer than the first epoch", "legacy+targets-newer", ["targets"]),
]


@pytest.mark.parametrize(("case", "steps", "changed"), CASES, ids=[c[0] for c in CASES])
def test_changed_inputs_table(tmp_path: Path, case: str, steps: str,
                              changed: list[str]) -> None:
    sets = _sets(tmp_path)
    cfg = _config(sets)
    run = tmp_path / "run"
    (run / "config.json").write_text(json.dumps(cfg.to_dict()))
    first = steps.split("+")[0]
    if first != "no-checkpoint":
        (run / "checkpoints" / "epoch-000.pt").write_bytes(b"")
    if first == "recorded":
        (run / INPUTS_NAME).write_text(json.dumps(run_inputs(cfg)))
    if first == "legacy":  # trained an hour after its inputs were written
        for path in sets.values():
            _age(path / "manifest.json", 3600)
    for step in steps.split("+")[1:]:
        if step == "corrupt":
            (run / INPUTS_NAME).write_text("{not json")
            continue
        key, how = step.split("-")
        manifest = sets[key] / "manifest.json"
        if how == "other":
            manifest.write_text(json.dumps({"set": key, "remade": True}))
        elif how == "same":
            manifest.write_text(manifest.read_text())
        elif how == "gone":
            shutil.rmtree(sets[key])
        elif how == "newer":
            os.utime(manifest, None)
            _age(run / "checkpoints" / "epoch-000.pt", 60)
    assert changed_inputs(run, cfg) == changed
    assert run_config_matches(run, cfg) == (not changed)


def test_remade_training_shards_are_refused_on_resume_and_retrained_with_overwrite(
        tmp_path: Path) -> None:
    train_dir = write_synthetic(tmp_path / "train", 16, 0)
    val_dir = write_synthetic(tmp_path / "val", 8, 1)
    cfg = load_train_config(None, [*TINY, "optim.epochs=1", f"data.train={train_dir}",
                                   f"data.val={val_dir}"])
    run = tmp_path / "run"
    first = train(cfg, run)
    assert json.loads((run / INPUTS_NAME).read_text()) == run_inputs(cfg)
    before = load_checkpoint(first.best_checkpoint)["model"]

    # The same path, the same bytes: still the same run, a resume keeps it.
    shutil.rmtree(train_dir)
    write_synthetic(train_dir, 16, 0)
    assert run_config_matches(run, cfg)
    train(cfg, run, resume=True)

    # The same path, other scenarios: the run no longer answers for these inputs.
    shutil.rmtree(train_dir)
    write_synthetic(train_dir, 16, 5)
    assert not run_config_matches(run, cfg)
    with pytest.raises(CheckpointError, match=r"inputs remade since it trained \(train "):
        train(cfg, run, resume=True)
    again = train(cfg, run, resume=True, overwrite=True)
    fresh = train(cfg, tmp_path / "fresh")
    after = load_checkpoint(again.best_checkpoint)["model"]
    assert all(torch.equal(after[k], load_checkpoint(fresh.best_checkpoint)["model"][k])
               for k in after)
    assert not all(torch.equal(after[k], before[k]) for k in after)
    assert run_config_matches(run, cfg)
