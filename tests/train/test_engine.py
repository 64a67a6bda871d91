"""The epoch loop: what it asks of a stepper and what it records, for one run or several."""

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pytest

from teachers.train.checkpoint import load_checkpoint
from teachers.train.config import TrainConfig, load_train_config
from teachers.train.engine import MemberRun, lr_factor, resume_run, run_epochs
from teachers.train.loop import init_model, new_optimizer
from teachers.train.run_dir import epoch_checkpoint, epoch_checkpoints

from .conftest import TINY


class ScriptedStepper:
    """A stepper that trains nothing: loss ``total = 10 * member + step``, calls logged."""

    def __init__(self, runs: Sequence[MemberRun], configs: Sequence[TrainConfig]) -> None:
        self.runs, self.configs = runs, configs
        self.progress_label = ""
        self.checkpoint_extra: Mapping[str, Any] = {"scripted": True}
        self.calls: list[tuple[Any, ...]] = []

    def begin_epoch(self, epoch: int) -> None:
        self.calls.append(("begin", epoch))

    def step(self, step: int, lrs: Sequence[float]) -> list[dict[str, float]]:
        self.calls.append(("step", step, list(lrs)))
        return [{"total": 10.0 * n + step} for n in range(len(self.configs))]

    def end_epoch(self, lrs: Sequence[float]) -> None:
        self.calls.append(("end", list(lrs)))
        for run, lr in zip(self.runs, lrs, strict=False):
            for group in run.optimizer.param_groups:
                group["lr"] = lr


def _cfg(*extra: str) -> TrainConfig:
    return load_train_config(None, [*TINY, *extra])


def _runs(root: Path, configs: Sequence[TrainConfig], count: int) -> list[MemberRun]:
    runs = []
    for n, cfg in enumerate(configs[:count]):
        model = init_model(cfg)
        runs.append(MemberRun(root / f"m{n}", cfg, model, new_optimizer(model, cfg)))
    return runs


@pytest.mark.parametrize(("train_size", "steps"), [(32, 4), (33, 4), (5, 1)],
                         ids=["even", "remainder-dropped", "at-least-one"])
def test_steps_per_epoch(tmp_path: Path, train_size: int, steps: int) -> None:
    """``max(1, train_size // batch_size)`` steps per epoch (batch size 8), two epochs."""
    cfg = _cfg()
    runs = _runs(tmp_path, [cfg], 1)
    stepper = ScriptedStepper(runs, [cfg])
    run_epochs(stepper, runs, 0, train_size, None)
    assert [c[1] for c in stepper.calls if c[0] == "step"] == list(range(steps)) * 2


def test_rows_are_epoch_means_at_the_last_steps_lr(tmp_path: Path) -> None:
    cfgs = [_cfg("seed=0"), _cfg("seed=1", "optim.lr=0.0005")]
    runs = _runs(tmp_path, cfgs, 2)
    stepper = ScriptedStepper(runs, cfgs)
    run_epochs(stepper, runs, 0, 32, None)
    assert [c[0] for c in stepper.calls] == ["begin", *["step"] * 4, "end"] * 2
    for epoch in range(2):
        for step in range(4):
            lrs = stepper.calls[epoch * 6 + 1 + step][2]
            assert lrs == [c.optim.lr * lr_factor(epoch + step / 4, c) for c in cfgs]
    for n, run in enumerate(runs):
        rows = list(csv.DictReader((run.run_dir / "metrics.csv").open()))
        assert [float(r["train_total"]) for r in rows] == [10.0 * n + 1.5] * 2
        last_lr = cfgs[n].optim.lr * lr_factor(1 + 3 / 4, cfgs[n])
        assert math.isclose(float(rows[-1]["lr"]), last_lr, rel_tol=1e-5)
        state = load_checkpoint(epoch_checkpoint(run.run_dir, 1))
        assert state["scripted"] is True and state["epoch"] == 1
        assert [e for e, _ in epoch_checkpoints(run.run_dir)] == [0, 1]
        # Without validation the score is train_total: epoch 0 is as good, so best.pt is it.
        assert load_checkpoint(run.run_dir / "best.pt")["epoch"] == 0


def test_a_stepper_may_train_more_models_than_are_recorded(tmp_path: Path) -> None:
    """The batched ghost: the stepper's second model is trained, never recorded."""
    cfg = _cfg()
    runs = _runs(tmp_path, [cfg, cfg], 1)
    run_epochs(ScriptedStepper(runs, [cfg, cfg]), runs, 0, 16, None)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m0"]
    rows = list(csv.DictReader((tmp_path / "m0" / "metrics.csv").open()))
    assert [float(r["train_total"]) for r in rows] == [0.5, 0.5]


def test_resumed_run_goes_on_from_its_checkpoint(tmp_path: Path) -> None:
    cfg = _cfg()
    whole = _runs(tmp_path / "whole", [cfg], 1)
    run_epochs(ScriptedStepper(whole, [cfg]), whole, 0, 16, None)
    part = _runs(tmp_path / "part", [cfg], 1)
    run_epochs(ScriptedStepper(part, [cfg]), part, 0, 16, None)
    epoch_checkpoint(part[0].run_dir, 1).unlink()
    again = _runs(tmp_path / "part", [cfg], 1)
    resume_run(again[0], epoch_checkpoint(part[0].run_dir, 0))
    stepper = ScriptedStepper(again, [cfg])
    run_epochs(stepper, again, 1, 16, None)
    assert stepper.calls[0] == ("begin", 1)
    assert again[0].history == whole[0].history
    assert (tmp_path / "part" / "m0" / "metrics.csv").read_bytes() == \
        (tmp_path / "whole" / "m0" / "metrics.csv").read_bytes()


@pytest.mark.parametrize(("extra", "best_epoch"),
                         [([], 0), (["select_from_fraction=0.5"], 4),
                          (["select_from_fraction=0.8"], 4), (["select_from_fraction=0.9"], 5)],
                         ids=["every-epoch", "second-half", "last-two", "last-only"])
def test_best_checkpoint_comes_from_the_selectable_epochs(tmp_path: Path, extra: list[str],
                                                          best_epoch: int) -> None:
    """An early dip (epoch 0) is kept only when every epoch may be chosen."""
    cfg = _cfg("optim.epochs=6", *extra)
    runs = _runs(tmp_path, [cfg], 1)
    scores = iter([1.0, 2.0, 3.0, 1.8, 1.5, 1.6])
    run_epochs(ScriptedStepper(runs, [cfg]), runs, 0, 8,
               lambda model: {"brier_min_fde_6": next(scores)})
    assert load_checkpoint(runs[0].run_dir / "best.pt")["epoch"] == best_epoch
    assert len(list(csv.DictReader((runs[0].run_dir / "metrics.csv").open()))) == 6
