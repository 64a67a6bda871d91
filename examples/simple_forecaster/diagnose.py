"""Train-split metrics of the teacher targets and of finished runs, to read the study by.

The targets exist for the train split only, so the comparison is made there: the J targets
as a J-mode forecast (their confidences as probabilities) against each run's ``best.pt``.

    python -m examples.simple_forecaster.diagnose runs/examples/simple-forecaster/study/*-s0
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from examples.simple_forecaster.data import InputConfig, load_inputs, load_teacher_arrays
from examples.simple_forecaster.model import ModelConfig, SimpleForecaster
from examples.simple_forecaster.train import evaluate
from teachers.metrics.displacement import summarize

KEYS = ("min_ade_6", "min_fde_6", "min_fde_1", "mr_6", "brier_min_fde_6")


def main(argv: list[str] | None = None) -> None:
    """Print one line of train metrics for the targets and for every run directory given."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, nargs="*")
    p.add_argument("--train", type=Path, default=Path("runs/ablate-ngsim/data/train-full"))
    p.add_argument("--targets", type=Path,
                   default=Path("runs/ablate-ngsim/targets/train-N10-J6"))
    p.add_argument("--cache-dir", type=Path, default=Path("runs/examples/simple-forecaster/cache"))
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    train = load_inputs(a.train, InputConfig(), a.cache_dir)
    teach = load_teacher_arrays(a.targets, train)
    probs = np.where(teach["teacher_mask"], teach["teacher_conf"], 0.0).astype(np.float64)
    rows = {"teacher targets": summarize(teach["teacher_xy_m"].astype(np.float64),
                                         train.future_xy_m.astype(np.float64),
                                         probs / probs.sum(axis=1, keepdims=True),
                                         train.future_valid)}
    for run in a.runs:
        state = torch.load(run / "best.pt", weights_only=True)
        model = SimpleForecaster(ModelConfig(**state["model_config"]))
        model.load_state_dict(state["model"])
        rows[run.name] = evaluate(model, train)
    print(f"train split ({len(train)} windows) | " + " | ".join(KEYS))
    for name, metrics in rows.items():
        print(f"{name} | " + " | ".join(f"{metrics[k]:.3f}" for k in KEYS))


if __name__ == "__main__":
    main()
