"""Training throughput (samples/s) on the CPU: baseline vs temporal consistency and friends.

The paper says temporal consistency nearly doubles training cost (two passes); we aim for at
most 1.5x. Two kinds of sharing: the map is encoded once for both windows, and by default the
shifted window's prediction is the target (no gradient), so it costs a forward pass only. This
runs the same batches through each configuration in one process (round-robin, best of
--rounds) and prints samples/s and the cost relative to the baseline, including both-windows-
learn with and without the shared map encoding. The last rows train under ``amp`` (bfloat16
autocast, ``TrainConfig.amp``) where this CPU has native bfloat16 (skipped otherwise), and
with AdamW's fused kernel, with the speed-up over the float32 row they repeat.

    .venv/bin/python bench/bench_train.py [--shards DIR] [--steps 20] [--threads 2]
        [--device cpu|cuda[:N]]

``--device cuda`` trains on the GPU (the batches are augmented on the CPU and copied over, as
the training loop does; the clock stops after the device has finished); run it beside a
``--device cpu --threads 2`` run on the same machine to compare (``bench/device_check.sh``).

Without --shards it simulates 120 s of SUMO grid traffic first (about 10 s).

``--models STUDY`` compares model configurations instead: the variants of a study's train
stages (seed 0 of ``pipelines/studies/model-config.yaml``: each its ``--config`` plus its
``--set`` overrides, features and loss included), the first one (today's model) the baseline.
It prints samples/s, parameters (backbone in brackets), the cost against the baseline and the
load average before and after; ``--val-from DIR`` adds each variant's mean val minFDE6 over
the seeds whose ``DIR/eval/val/<variant>-s<seed>/metrics.json`` exist (the study's workdir).

    nice -n 15 .venv/bin/python bench/bench_train.py --models pipelines/studies/model-config.yaml \
        --shards ../study/runs/ablate-ngsim/data/train-full --threads 1 --steps 10
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from teachers.data.formats.shards import load_scenarios
from teachers.data.sources.base import convert
from teachers.data.sources.sumo.adapter import SumoAdapter, SumoConfig
from teachers.data.view.dataset import augment_batch, build_feature_store, collate_indices
from teachers.data.view.features import FeatureConfig
from teachers.models.config import BackboneKind, ModelConfig
from teachers.models.devices import cpu_has_native_bf16
from teachers.models.misc import MISCModel
from teachers.pipeline.spec import load_pipeline
from teachers.train.config import LossConfig, TrainConfig, load_train_config
from teachers.train.objective import MISCObjective


def simulated_shards() -> Path:
    """A fresh shard set of 120 s of SUMO traffic (seed 0) in a temporary directory."""
    out = Path(tempfile.mkdtemp()) / "sim"
    convert(SumoAdapter(SumoConfig(seed=0, duration_s=120.0)), out)
    return out


def study_variants(study: Path) -> list[tuple[str, TrainConfig]]:
    """``(variant, config)`` of each ``train-<variant>-s0`` stage of a study, in file order."""
    out = []
    for stage in load_pipeline(study).stages:
        if not (stage.name.startswith("train-") and stage.name.endswith("-s0")):
            continue
        args = list(stage.run)
        config = Path(args[args.index("--config") + 1])
        sets = [args[i + 1] for i, a in enumerate(args) if a == "--set"]
        out.append((stage.name[len("train-"):-len("-s0")], load_train_config(config, sets)))
    if not out:
        raise SystemExit(f"{study}: no train-<variant>-s0 stages")
    return out


def val_min_fde_6(study_dir: Path | None, variant: str) -> str:
    """Mean val minFDE6 over the variant's evaluated seeds, e.g. ``0.912 (3 seeds)``."""
    if study_dir is None:
        return ""
    paths = sorted((study_dir / "eval" / "val").glob(f"{variant}-s*/metrics.json"))
    values = [row["min_fde_6"] for path in paths
              for name, row in json.loads(path.read_text())["rows"].items()
              if name.rsplit("-s", 1)[0] == variant]
    return f"{sum(values) / len(values):.3f} ({len(values)} seeds)" if values else "-"


def time_steps(setups: list, batches: list, device: torch.device, rounds: int,
               ) -> dict[str, float]:
    """Best samples/s of each ``(name, objective, optimizer, generator)`` over ``rounds``.

    Round-robin over the setups, so that load changes hit all alike.
    """
    best: dict[str, float] = {}
    for _ in range(rounds):
        for name, objective, opt, gen in setups:
            started = time.perf_counter()
            samples = 0
            for batch in batches:
                moved = {k: v.to(device) for k, v in augment_batch(batch, gen).items()}
                losses = objective(moved, generator=gen)
                opt.zero_grad()
                losses["total"].backward()
                opt.step()
                samples += batch["agent_xy_m"].shape[0]
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            rate = samples / (time.perf_counter() - started)
            best[name] = max(best.get(name, 0.0), rate)
    return best


def compare_models(args: argparse.Namespace, device: torch.device) -> None:
    """The ``--models`` table: each study variant's training samples/s against the first."""
    variants = study_variants(args.models)
    features = variants[0][1].features
    scenarios = load_scenarios(args.shards)[: args.steps * args.batch_size]
    store = build_feature_store(scenarios, features, total=len(scenarios))
    batches = [collate_indices(store, np.arange(i, min(i + args.batch_size, len(store))))
               for i in range(0, len(store), args.batch_size)][: args.steps]
    setups, params = [], {}
    for name, cfg in variants:
        if cfg.features != features:
            raise SystemExit(f"{args.models}: variant {name} has other features than "
                             f"{variants[0][0]}; the rows must share their batches")
        torch.manual_seed(0)
        model = MISCModel(cfg.model).to(device)
        params[name] = (sum(p.numel() for p in model.parameters()),
                        sum(p.numel() for p in model.backbone.parameters()))
        objective = MISCObjective(model, cfg.loss, features.shift_steps)
        opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
        setups.append((name, objective, opt, torch.Generator().manual_seed(0)))
    load_before = os.getloadavg()
    best = time_steps(setups, batches, device, args.rounds)
    load_after = os.getloadavg()
    print(f"{len(batches)} batches of {args.batch_size} windows of {args.shards}, "
          f"{torch.get_num_threads()} torch threads, variants of {args.models} (seed 0), "
          f"best of {args.rounds} rounds")
    base_name = variants[0][0]
    val_col = "  val minFDE6" if args.val_from else ""
    print(f"{'variant':22s} {'samples/s':>10s} {'parameters (backbone)':>22s} "
          f"{'cost vs ' + base_name:>22s}{val_col}")
    for name, _ in variants:
        total, backbone = params[name]
        cost = best[base_name] / best[name]
        print(f"{name:22s} {best[name]:10.1f} {f'{total:,} ({backbone:,})':>22s} "
              f"{cost:21.2f}x  {val_min_fde_6(args.val_from, name)}")
    print("load average (1, 5, 15 min) before " + ", ".join(f"{v:.2f}" for v in load_before)
          + "; after " + ", ".join(f"{v:.2f}" for v in load_after))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--shards", type=Path)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--backbone", default="tpcn", choices=[b.value for b in BackboneKind])
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    parser.add_argument("--models", type=Path, metavar="STUDY",
                        help="Compare the model variants of this study file instead.")
    parser.add_argument("--val-from", type=Path, metavar="DIR",
                        help="With --models: the study's workdir, for its val minFDE6.")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit(f"--device {args.device}: CUDA is not available here")
    on_cuda = device.type == "cuda"
    if args.shards is None:
        args.shards = simulated_shards()
    if args.models is not None:
        compare_models(args, device)
        return
    scenarios = load_scenarios(args.shards)[: args.steps * args.batch_size]
    store = build_feature_store(scenarios, FeatureConfig(shift_steps=1), total=len(scenarios))
    batches = [collate_indices(store, np.arange(i, min(i + args.batch_size, len(store))))
               for i in range(0, len(store), args.batch_size)][: args.steps]
    model_cfg = ModelConfig(backbone=BackboneKind(args.backbone))
    rows = [
        ("baseline (WTA, goal, refinement)", True, LossConfig()),
        ("+ temporal (shifted = target, default)", True, LossConfig(temporal=True)),
        ("+ temporal, both windows learn", True,
         LossConfig(temporal=True, temporal_stop_grad=False)),
        ("+ temporal, both learn, map re-encoded", False,
         LossConfig(temporal=True, temporal_stop_grad=False)),
        ("+ spatial", True, LossConfig(spatial=True)),
        ("+ temporal + spatial (MISC)", True, LossConfig(temporal=True, spatial=True)),
    ]
    # (name, float32 row it speeds up, amp, fused AdamW)
    fast = [("baseline, fused AdamW", rows[0][0], False, True)]
    if on_cuda or cpu_has_native_bf16():
        fast += [("baseline, amp", rows[0][0], True, False),
                 ("baseline, amp + fused AdamW", rows[0][0], True, True),
                 ("MISC, amp + fused AdamW", rows[-1][0], True, True)]
    else:
        print("no native bfloat16 on this CPU: the amp rows are skipped")
    loss_of = {name: (share, loss) for name, share, loss in rows}
    where = (f"{torch.cuda.get_device_name(device)} ({device})" if on_cuda
             else f"cpu, {args.threads} threads")
    print(f"{len(batches)} batches of {args.batch_size} scenarios of {args.shards}, backbone "
          f"{args.backbone}, {where}")
    print(f"{'configuration':40s} {'samples/s':>10s} {'cost vs baseline':>17s}")
    setups = []
    plan = [(name, share, loss, False, False) for name, share, loss in rows]
    plan += [(name, *loss_of[like], amp, fused) for name, like, amp, fused in fast]
    for name, share, loss, amp, fused in plan:
        torch.manual_seed(0)
        model = MISCModel(model_cfg).to(device)
        objective = MISCObjective(model, loss, 1, share_map=share, amp=amp)
        opt = torch.optim.AdamW(model.parameters(), lr=1e-3, fused=fused or None)
        setups.append((name, objective, opt, torch.Generator().manual_seed(0)))
    best = time_steps(setups, batches, device, args.rounds)
    base = best[rows[0][0]]
    for name, _, _ in rows:
        print(f"{name:40s} {best[name]:10.1f} {base / best[name]:16.2f}x")
    print(f"\n{'faster variant':40s} {'samples/s':>10s} {'speed-up vs its float32 row':>28s}")
    for name, like, _, _ in fast:
        print(f"{name:40s} {best[name]:10.1f} {best[name] / best[like]:27.2f}x")
    print(f"load average {os.getloadavg()[0]:.2f}")

if __name__ == "__main__":
    main()
