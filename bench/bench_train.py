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
"""

from __future__ import annotations

import argparse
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
from teachers.train.config import LossConfig
from teachers.train.objective import MISCObjective


def simulated_shards() -> Path:
    """A fresh shard set of 120 s of SUMO traffic (seed 0) in a temporary directory."""
    out = Path(tempfile.mkdtemp()) / "sim"
    convert(SumoAdapter(SumoConfig(seed=0, duration_s=120.0)), out)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--shards", type=Path)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--backbone", default="tpcn", choices=["tpcn", "vectornet"])
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit(f"--device {args.device}: CUDA is not available here")
    on_cuda = device.type == "cuda"
    if args.shards is None:
        args.shards = simulated_shards()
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
    best: dict[str, float] = {}
    # Round-robin over configurations, best of --rounds, so load changes hit all alike.
    for _ in range(args.rounds):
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
            if on_cuda:
                torch.cuda.synchronize(device)
            rate = samples / (time.perf_counter() - started)
            best[name] = max(best.get(name, 0.0), rate)
    base = best[rows[0][0]]
    for name, _, _ in rows:
        print(f"{name:40s} {best[name]:10.1f} {base / best[name]:16.2f}x")
    print(f"\n{'faster variant':40s} {'samples/s':>10s} {'speed-up vs its float32 row':>28s}")
    for name, like, _, _ in fast:
        print(f"{name:40s} {best[name]:10.1f} {best[name] / best[like]:27.2f}x")
    print(f"load average {os.getloadavg()[0]:.2f}")

if __name__ == "__main__":
    main()
