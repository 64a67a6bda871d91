r"""Train the simple forecaster once, with or without teacher targets, and test its best epoch.

Every epoch ends with the val metrics; the epoch with the lowest val ``select_metric`` is the
checkpoint, and only that checkpoint is evaluated on the test split, once.

    python -m examples.simple_forecaster.train \
        --train runs/ablate-ngsim/data/train-full --val runs/ablate-ngsim/data/val-full \
        --test runs/ablate-ngsim/data/test-full \
        [--targets runs/ablate-ngsim/targets/train-N10-J6] --seed 0 --out runs/examples/sf-s0

With ``--targets`` the loss is the example's own ground-truth loss plus
:func:`teachers.losses.teacher.teacher_target_loss` on the teachers, which is the paper's
``sum_{j=0..J} c_j L^j`` with ``c_0 = 1`` for the ground truth (``teacher_weight`` 1).
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from examples.simple_forecaster.data import (
    ForecastInputs,
    InputConfig,
    load_inputs,
    load_teacher_arrays,
)
from examples.simple_forecaster.loss import wta_loss
from examples.simple_forecaster.model import ModelConfig, SimpleForecaster
from teachers.data.formats.shards import set_digest
from teachers.losses.teacher import teacher_target_loss
from teachers.metrics.displacement import summarize

MODEL_INPUTS = ("hist_xy_m", "hist_vel_mps", "hist_valid", "lane_xy_m", "lane_dir",
                "lane_valid")
SELECT_METRICS = ("brier_min_fde_6", "min_fde_6", "min_fde_1", "min_ade_6")


@dataclass(frozen=True)
class TrainConfig:
    """One training run.

    Attributes:
        train: Scenario shard set to train on.
        val: Scenario shard set that picks the epoch.
        test: Scenario shard set the chosen epoch is evaluated on once, or None.
        targets: Teacher-target shard set of ``train``, or None (no teacher terms).
        out: Run directory (``metrics.csv``, ``best.pt``, ``result.json``), or None.
        cache_dir: Where the built inputs are cached, or None.
        seed: Seeds the initialisation and the batch order.
        epochs: Passes over ``train``.
        batch_size: Items per step.
        lr: Peak AdamW learning rate (cosine decay to 0 over the run).
        weight_decay: AdamW weight decay.
        teacher_weight: Multiplies the teacher terms (1: the paper's weighting).
        temperature_m: Softmin temperature of the score targets (own and teacher), metres.
        hidden_dim: Width of the model.
        cv_offsets: Trajectories as offsets from the constant-velocity path
            (:class:`~examples.simple_forecaster.model.ModelConfig`); chosen on NGSIM val
            (docs/studies/mlp-cv-offsets.md), so the default.
        select_metric: Val metric that picks the epoch (lower is better).
        train_limit: Train on the first ``train_limit`` scenarios only (0: all).
        max_steps: Stop after this many optimiser steps (0: no limit; tests).
        num_threads: torch intra-op threads.
    """

    train: Path
    val: Path
    test: Path | None = None
    targets: Path | None = None
    out: Path | None = None
    cache_dir: Path | None = None
    seed: int = 0
    epochs: int = 20
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    teacher_weight: float = 1.0
    temperature_m: float = 1.0
    hidden_dim: int = 128
    cv_offsets: bool = True
    select_metric: str = "brier_min_fde_6"
    train_limit: int = 0
    max_steps: int = 0
    num_threads: int = 1

    def __post_init__(self) -> None:
        if self.select_metric not in SELECT_METRICS:
            raise ValueError(f"select_metric={self.select_metric!r}, expected one of "
                             f"{SELECT_METRICS}")
        for name in ("epochs", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)} must be >= 1")
        if self.teacher_weight < 0 or self.temperature_m <= 0:
            raise ValueError("teacher_weight must be >= 0 and temperature_m > 0")


def batch_of(arrays: dict[str, np.ndarray], index: np.ndarray) -> dict[str, Tensor]:
    """Rows ``index`` of every array, as tensors."""
    return {name: torch.from_numpy(np.ascontiguousarray(value[index]))
            for name, value in arrays.items()}


def arrays_of(inputs: ForecastInputs) -> dict[str, np.ndarray]:
    """The per-scenario arrays a batch needs (model inputs and ground truth)."""
    return {name: getattr(inputs, name) for name in (*MODEL_INPUTS, "future_xy_m",
                                                     "future_valid")}


def loss_terms(model: SimpleForecaster, batch: dict[str, Tensor], teacher_weight: float = 1.0,
               temperature_m: float = 1.0) -> dict[str, Tensor]:
    """Loss of one batch: the own WTA terms, plus the teacher terms where the batch has them.

    Args:
        model: The forecaster.
        batch: Model inputs, ``future_xy_m`` / ``future_valid`` and optionally
            ``teacher_xy_m [B, J, T, 2]``, ``teacher_conf [B, J]``, ``teacher_mask [B, J]``.
        teacher_weight: Multiplies the teacher terms.
        temperature_m: Softmin temperature of the score targets, metres.

    Returns:
        ``total``, ``reg``, ``cls`` and, with teachers, ``teacher_reg``, ``teacher_cls``.
    """
    pred_xy, scores = model(*(batch[name] for name in MODEL_INPUTS))
    gt_xy, gt_valid = batch["future_xy_m"], batch["future_valid"]
    terms = wta_loss(pred_xy, scores, gt_xy, gt_valid, temperature_m)
    total = terms["reg"] + terms["cls"]
    if "teacher_xy_m" in batch:
        # The ground truth is already scored by wta_loss: mask it so that the call returns
        # the teachers' sum_j c_j L^j alone (its denominator: items with a present teacher).
        teach = teacher_target_loss(pred_xy, scores, gt_xy, torch.zeros_like(gt_valid),
                                    batch["teacher_xy_m"], batch["teacher_conf"],
                                    batch["teacher_mask"], temperature_m=temperature_m,
                                    cls_form="cross_entropy")
        terms["teacher_reg"], terms["teacher_cls"] = teach["reg"], teach["cls"]
        total = total + teacher_weight * (teach["reg"] + teach["cls"])
    terms["total"] = total
    return terms


@torch.no_grad()
def predict(model: SimpleForecaster, inputs: ForecastInputs, batch_size: int = 512
            ) -> tuple[np.ndarray, np.ndarray]:
    """``(pred_xy [S, K, T, 2], probs [S, K])`` of every scenario, float64."""
    model.eval()
    arrays = {name: getattr(inputs, name) for name in MODEL_INPUTS}
    preds, probs = [], []
    for start in range(0, len(inputs), batch_size):
        batch = batch_of(arrays, np.arange(start, min(start + batch_size, len(inputs))))
        pred_xy, scores = model(*(batch[name] for name in MODEL_INPUTS))
        preds.append(pred_xy.double().numpy())
        probs.append(torch.softmax(scores.double(), dim=1).numpy())
    model.train()
    return np.concatenate(preds), np.concatenate(probs)


def evaluate(model: SimpleForecaster, inputs: ForecastInputs) -> dict[str, float]:
    """minADE/minFDE/MR at 1 and 6 and brier-minFDE6 (``teachers.metrics.displacement``)."""
    pred_xy, probs = predict(model, inputs)
    return summarize(pred_xy, inputs.future_xy_m.astype(np.float64), probs,
                     inputs.future_valid, top_ks=(1, 6))


def train_run(cfg: TrainConfig, data: InputConfig | None = None) -> dict[str, object]:
    """Train, pick the epoch on val, evaluate it on test once.

    Returns:
        ``config``, ``best_epoch`` (1-based), ``val`` (of the best epoch), ``test`` (or None),
        ``epochs`` (per-epoch train loss and val metrics), ``steps``, ``wall_s``.
    """
    start = time.perf_counter()
    torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    data = data or InputConfig()
    train = load_inputs(cfg.train, data, cfg.cache_dir, cfg.train_limit)
    val = load_inputs(cfg.val, data, cfg.cache_dir)
    arrays = arrays_of(train)
    if cfg.targets is not None:
        arrays.update(load_teacher_arrays(cfg.targets, train))
    model = SimpleForecaster(ModelConfig(data.history_steps, data.future_steps,
                                         lane_points=data.lane_points,
                                         hidden_dim=cfg.hidden_dim,
                                         cv_offsets=cfg.cv_offsets))
    optim = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = -(-len(train) // cfg.batch_size)
    total_steps = cfg.epochs * steps_per_epoch
    if cfg.max_steps:
        total_steps = min(total_steps, cfg.max_steps)
    sched = torch.optim.lr_scheduler.LambdaLR(
        optim, lambda step: 0.5 * (1.0 + np.cos(np.pi * min(step, total_steps) / total_steps)))
    history: list[dict[str, float]] = []
    best: tuple[float, int, dict[str, Tensor]] | None = None
    step = 0
    for epoch in range(1, cfg.epochs + 1):
        order = rng.permutation(len(train))
        sums: dict[str, float] = {}
        count = 0
        for first in range(0, len(order), cfg.batch_size):
            terms = loss_terms(model, batch_of(arrays, order[first:first + cfg.batch_size]),
                               cfg.teacher_weight, cfg.temperature_m)
            optim.zero_grad(set_to_none=True)
            terms["total"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
            optim.step()
            sched.step()
            for name, value in terms.items():
                sums[name] = sums.get(name, 0.0) + float(value.detach())
            count += 1
            step += 1
            if step >= total_steps:
                break
        metrics = evaluate(model, val)
        row = {"epoch": epoch, **{f"train_{k}": v / count for k, v in sums.items()},
               **{f"val_{k}": float(v) for k, v in metrics.items()}}
        history.append(row)
        score = metrics[cfg.select_metric]
        if best is None or score < best[0]:
            best = (score, epoch, copy.deepcopy(model.state_dict()))
        if step >= total_steps:
            break
    assert best is not None
    model.load_state_dict(best[2])
    val_best = next(r for r in history if r["epoch"] == best[1])
    test = None
    if cfg.test is not None:
        test = evaluate(model, load_inputs(cfg.test, data, cfg.cache_dir))
    result: dict[str, object] = {
        "config": config_record(cfg),
        "targets_manifest_sha256": targets_digest(cfg.targets),
        "inputs": asdict(data),
        "best_epoch": best[1],
        "val": {k[4:]: v for k, v in val_best.items() if k.startswith("val_")},
        "test": test,
        "epochs": history,
        "steps": step,
        "num_train": len(train),
        "wall_s": time.perf_counter() - start,
    }
    if cfg.out is not None:
        _write_run(cfg.out, model, result)
    return result


def _write_run(out: Path, model: SimpleForecaster, result: dict[str, object]) -> None:
    """``best.pt``, ``metrics.csv`` (one row per epoch) and ``result.json`` under ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    torch.save({"model": model.state_dict(), "model_config": asdict(model.cfg)}, out / "best.pt")
    rows = result["epochs"]
    assert isinstance(rows, list)
    names = sorted({k for r in rows for k in r}, key=lambda k: (k != "epoch", k))
    with (out / "metrics.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=names)
        writer.writeheader()
        writer.writerows(rows)
    (out / "result.json").write_text(json.dumps(result, indent=2) + "\n")


def parse_args(argv: list[str] | None = None) -> TrainConfig:
    """The command line as a :class:`TrainConfig`."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--train", type=Path, required=True)
    p.add_argument("--val", type=Path, required=True)
    p.add_argument("--test", type=Path)
    p.add_argument("--targets", type=Path, help="teacher-target shards of --train")
    p.add_argument("--out", type=Path)
    p.add_argument("--cache-dir", type=Path, default=Path("runs/examples/simple-forecaster/cache"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--teacher-weight", type=float, default=1.0)
    p.add_argument("--temperature-m", type=float, default=1.0)
    p.add_argument("--hidden-dim", type=int, default=128)
    p.add_argument("--cv-offsets", action=argparse.BooleanOptionalAction, default=True,
                   help="trajectories as offsets from the constant-velocity path "
                        "(--no-cv-offsets: from the origin, as before 2026-12-24)")
    p.add_argument("--select-metric", choices=SELECT_METRICS, default="brier_min_fde_6")
    p.add_argument("--num-threads", type=int, default=1)
    a = p.parse_args(argv)
    return TrainConfig(train=a.train, val=a.val, test=a.test, targets=a.targets, out=a.out,
                       cache_dir=a.cache_dir, seed=a.seed, epochs=a.epochs,
                       batch_size=a.batch_size, lr=a.lr, teacher_weight=a.teacher_weight,
                       temperature_m=a.temperature_m, hidden_dim=a.hidden_dim,
                       cv_offsets=a.cv_offsets,
                       select_metric=a.select_metric, num_threads=a.num_threads)


def config_record(cfg: TrainConfig) -> dict[str, object]:
    """The config as ``result.json`` records it.

    Paths become strings; ``cv_offsets`` is kept only when set, so that runs made before the
    option existed (``--no-cv-offsets``) are still the same config.
    """
    record = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()}
    if not cfg.cv_offsets:
        del record["cv_offsets"]
    return record


def targets_digest(targets: Path | None) -> str | None:
    """sha256 of a teacher-target set's manifest, or of a single target file (None: none).

    Remade targets at the same path are other targets: a run trained on the old ones is not
    reused.
    """
    return None if targets is None else set_digest(targets)


def main(argv: list[str] | None = None) -> None:
    """Run :func:`train_run` from the command line and print the result's summary."""
    result = train_run(parse_args(argv))
    print(json.dumps({k: result[k] for k in ("best_epoch", "val", "test", "steps", "wall_s")},
                     indent=2))


if __name__ == "__main__":
    main()
