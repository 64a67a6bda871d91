"""bench/summarize_study.py: each run's best epoch, as best.pt keeps it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench.summarize_study import best_epochs

CURVE = [1.0, 2.0, 3.0, 1.8, 1.5, 1.6]  # an early dip at epoch 1, the late best at epoch 5


def _run(study: Path, name: str, curve: list[float], config: dict) -> None:
    run = study / "runs" / name
    run.mkdir(parents=True)
    rows = ["epoch,val_brier_min_fde_6", *(f"{e},{v}" for e, v in enumerate(curve))]
    (run / "metrics.csv").write_text("\n".join(rows) + "\n")
    (run / "config.json").write_text(json.dumps(config))


@pytest.mark.parametrize(("config", "want"), [
    ({"optim": {"epochs": 6}}, (1, 6)),
    ({"optim": {"epochs": 6}, "select_from_fraction": 0.5}, (5, 6)),
    ({"optim": {"epochs": 6}, "select_from_fraction": 0.9}, (6, 6)),
    ({"optim": {"epochs": 12}, "select_from_fraction": 0.5}, None),  # not there yet
], ids=["every-epoch", "second-half", "last-only", "unfinished-before-the-window"])
def test_best_epoch_follows_the_runs_selection_window(tmp_path: Path, config: dict,
                                                      want: tuple[int, int] | None) -> None:
    _run(tmp_path, "v-s0", CURVE, config)
    got = best_epochs(tmp_path, "brier_min_fde_6")
    assert got == ({} if want is None else {"v": [want]})
