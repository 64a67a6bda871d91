"""One member's training step, profiled: samples/s and the top ops of the demo and NGSIM configs.

Two configurations, each trained the way :func:`teachers.train.loop.train` trains a member
(collate, augment, objective forward, backward, AdamW step; 1 thread unless ``--threads``):

- ``demo``: ``pipelines/train/member.yaml`` (the MLP backbone at h64 since 2026-12-24, 5 lane
  points per piece since 2026-12-25 (10 before: add ``--set features.lane_points=10 --set
  model.lane_points=10``), TPCN
  h64 before; no consistency terms);
- ``ngsim``: ``pipelines/studies/ngsim-goal-ref.yaml`` with ``loss.temporal=true`` and
  ``loss.spatial=true`` (VectorNet h32, joint scorer).

For each it prints samples/s (best of ``--rounds`` runs over the same ``--steps`` batches) and
a :mod:`torch.profiler` table of the ops with the most self CPU time over ``--profile-steps``
steps. Code changes cannot be compared in one run, so compare two runs close in time on the
same machine (note ``uptime``); ``PYTHONPATH`` picks the code under test::

    git worktree add /tmp/base HEAD
    PYTHONPATH=/tmp/base .venv/bin/python bench/bench_step_profile.py > before.txt
    .venv/bin/python bench/bench_step_profile.py > after.txt

``--compile`` wraps the objective in ``torch.compile`` (inductor, static shapes) and prints the
seconds its first two steps took (the compilation) beside samples/s, so one can see whether it
pays back within a run; ``--compile-target backbone`` compiles only the backbone's ``encode``
(where the ``[B, points, C]`` tensors live) and ``blocks`` each dual-representation block;
``--set amp=true`` trains under bfloat16 autocast.

Each configuration is timed with two optimizers in the same run, rounds interleaved: torch's
single-tensor AdamW (``foreach=False``, the CPU default and the training loop's optimizer
before 2026-12-25: the baseline, ratio 1.00) and :func:`teachers.train.loop.new_optimizer`
(``foreach=True``); the table says whether their weights after the timed steps are the same
bytes. The profile is of the latter.

Without ``--shards`` it simulates 120 s of SUMO grid traffic first (about 10 s), as
``bench/bench_train.py`` does.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from bench_train import simulated_shards
from torch.profiler import ProfilerActivity, profile

from teachers.data.formats.shards import load_scenarios
from teachers.data.view.dataset import augment_batch, build_feature_store, collate_indices
from teachers.train.config import TrainConfig, load_train_config
from teachers.train.objective import MISCObjective

REPO = Path(__file__).resolve().parents[1]
CONFIGS: dict[str, tuple[Path, list[str]]] = {
    "demo": (REPO / "pipelines" / "train" / "member.yaml", []),
    "ngsim": (REPO / "pipelines" / "studies" / "ngsim-goal-ref.yaml",
              ["loss.temporal=true", "loss.spatial=true"]),
}


def run_steps(objective: Callable[..., dict[str, torch.Tensor]], optimizer: torch.optim.Optimizer,
              batches: list[dict[str, torch.Tensor]], cfg: TrainConfig,
              generator: torch.Generator) -> float:
    """Train on ``batches`` once as the training loop does; returns the loss of the last step."""
    loss = 0.0
    for batch in batches:
        if cfg.augment.enabled:
            batch = augment_batch(batch, generator, cfg.augment.flip_prob,
                                  (cfg.augment.scale_min, cfg.augment.scale_max))
        losses = objective(batch, generator=generator)
        optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        optimizer.step()
        loss = float(losses["total"].detach())
    return loss


def bench(name: str, shards: Path, args: argparse.Namespace) -> None:
    """Samples/s of configuration ``name`` with each optimizer, and the op table."""
    path, overrides = CONFIGS[name]
    cfg = load_train_config(path, [*overrides, *args.set])
    scenarios = load_scenarios(shards)[: args.steps * cfg.optim.batch_size]
    store = build_feature_store(scenarios, cfg.features, total=len(scenarios))
    size = cfg.optim.batch_size
    batches = [collate_indices(store, np.arange(i, i + size))
               for i in range(0, len(store) - size + 1, size)][: args.steps]
    runs = {label: _StepRun(cfg, args, multi_tensor)
            for label, multi_tensor in (("single-tensor AdamW", False),
                                        ("new_optimizer (foreach)", True))}
    for run in runs.values():
        run.warm_up(batches)
    best = dict.fromkeys(runs, 0.0)
    last = dict.fromkeys(runs, 0.0)
    for _ in range(args.rounds):
        for label, run in runs.items():
            started = time.perf_counter()
            last[label] = run_steps(run.step_fn, run.optimizer, batches, cfg, run.generator)
            best[label] = max(best[label], len(batches) * size / (time.perf_counter() - started))
    single, multi = runs.values()
    same = all(torch.equal(p, q) for p, q in zip(single.model.parameters(),
                                                  multi.model.parameters(), strict=True))
    b = batches[0]
    print(f"== {name}: {path.relative_to(REPO)} {' '.join(overrides + args.set)}")
    print(f"   backbone {cfg.model.backbone.value} h{cfg.model.hidden_dim}, batch {size}, "
          f"agents {tuple(b['agent_xy_m'].shape)}, lanes {tuple(b['lane_xy_m'].shape)}, "
          f"{len(batches)} steps x {args.rounds} rounds, {torch.get_num_threads()} threads, "
          f"load {os.getloadavg()[0]:.2f}"
          f"{f', compiled: {args.compile_target}' if args.compile else ''}")
    print("   | optimizer | samples/s (best round) | ratio | last loss | first 2 steps s |")
    print("   |---|---|---|---|---|")
    base = best[next(iter(runs))]
    for label, run in runs.items():
        print(f"   | {label} | {best[label]:.1f} | {best[label] / base:.2f}x | "
              f"{last[label]:.6f} | {run.warm_s:.1f} |")
    print(f"   weights after the timed steps: {'the same bytes' if same else 'DIFFER'}")
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        run_steps(multi.step_fn, multi.optimizer, batches[: args.profile_steps], cfg,
                  multi.generator)
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=args.top))


class _StepRun:
    """One model, objective and optimizer from ``cfg.seed``, warmed up on two steps."""

    def __init__(self, cfg: TrainConfig, args: argparse.Namespace, multi_tensor: bool) -> None:
        from teachers.models.misc import MISCModel  # noqa: PLC0415 - after the seed
        from teachers.train.loop import new_optimizer  # noqa: PLC0415

        torch.manual_seed(cfg.seed)
        self.model = model = MISCModel(cfg.model)
        objective = MISCObjective(model, cfg.loss, cfg.features.shift_steps)
        self.optimizer: torch.optim.Optimizer = (
            new_optimizer(model, cfg) if multi_tensor else torch.optim.AdamW(
                model.parameters(), lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay,
                foreach=False))
        self.generator = torch.Generator().manual_seed(0)
        self.step_fn: Callable[..., dict[str, torch.Tensor]] = objective
        if args.compile and args.compile_target == "objective":
            self.step_fn = torch.compile(objective, dynamic=False)
        elif args.compile and args.compile_target == "backbone":
            backbone = model.backbone
            backbone.encode = torch.compile(backbone.encode,  # type: ignore[method-assign]
                                            dynamic=False)
        elif args.compile:
            blocks = getattr(model.backbone, "blocks", None)
            if blocks is None:
                raise SystemExit(f"--compile-target blocks: the {cfg.model.backbone.value} "
                                 "backbone has no blocks")
            for i, block in enumerate(blocks):
                blocks[i] = torch.compile(block, dynamic=False)
        self.warm_s = 0.0
        self.cfg = cfg

    def warm_up(self, batches: list[dict[str, torch.Tensor]]) -> None:
        """Two steps (and the compilation), timed into ``warm_s``."""
        started = time.perf_counter()
        run_steps(self.step_fn, self.optimizer, batches[:2], self.cfg, self.generator)
        self.warm_s = time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shards", type=Path)
    parser.add_argument("--configs", default="demo,ngsim")
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--profile-steps", type=int, default=3)
    parser.add_argument("--top", type=int, default=15)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--compile", action="store_true",
                        help="torch.compile (inductor, static shapes), see --compile-target")
    parser.add_argument("--compile-target", default="objective",
                        choices=["objective", "backbone", "blocks"])
    parser.add_argument("--set", action="append", default=[],
                        help="extra config override for every configuration, key=value")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.shards is None:
        args.shards = simulated_shards()
    for name in args.configs.split(","):
        bench(name, args.shards, args)


if __name__ == "__main__":
    main()
