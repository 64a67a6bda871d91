"""Can anything tell which mode is right? A probe of a trained model's mode scores.

Freezes a checkpoint, takes its K trajectories and scene feature ``phi`` on two shard sets,
and fits a fresh 2-layer MLP scorer (per mode: trajectory, ``phi``, mode one-hot -> logit)
with cross-entropy to the same softmin targets the trainer uses. If even this scorer, trained
on the frozen outputs, cannot put more than about 1/K on the best mode of held-out scenes,
the scores are at chance because the model's modes are equally likely given what it sees,
not because the scorer is too weak. Prints one table: the model's own scores, the probe, the
mode prior (best-mode frequency on the fit set), the constant-velocity rule (softmin of each
mode's end distance to where the last observed velocity leads, at 1, 2 and 4 m; what
``model.kinematic_prior_m`` adds to the scores) and uniform scores.

    python bench/probe_mode_scores.py --checkpoint RUN/best.pt --fit TRAIN --eval VAL
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from torch import nn


def _outputs(model, cfg, shards: Path, limit: int):  # type: ignore[no-untyped-def]
    from teachers.data.view.dataset import collate_indices
    from teachers.losses.wta import softmin_targets
    from teachers.models.scorer import kinematic_prior_logits
    from teachers.train.loop import load_store

    store = load_store(str(shards), cfg, limit)
    parts = []
    for start in range(0, len(store), 256):
        batch = collate_indices(store, np.arange(start, min(start + 256, len(store))))
        with torch.no_grad():
            out = model(batch)
        rel = (out["traj_xy"] - out["anchor_xy"][:, None, None]) / cfg.model.position_scale_m
        q = softmin_targets(out["traj_xy"], batch["future_xy_m"], batch["future_valid"],
                            cfg.loss.cls_temperature_m)
        fde = torch.linalg.vector_norm(out["traj_xy"][:, :, -1]
                                       - batch["future_xy_m"][:, None, -1], dim=-1)
        # the constant-velocity rule, without the model's learned weight: prior logits at 1 m
        cv = kinematic_prior_logits(out["traj_xy"], out["hist_xy"], 1.0)
        parts.append((rel.flatten(2), out["phi"], q, fde, out["scores"].softmax(-1), cv))
    return [torch.cat(x) for x in zip(*parts, strict=True)]


def _row(name: str, probs: torch.Tensor, q: torch.Tensor, fde: torch.Tensor) -> str:
    best = fde.argmin(-1)
    rows = torch.arange(len(best))
    ce = float(-(q * probs.clamp_min(1e-12).log()).sum(-1).mean())
    p_best = float(probs[rows, best].mean())
    hit = float((probs.argmax(-1) == best).float().mean())
    margin = float(((1 - probs[rows, best]) ** 2).mean())
    fde1 = float(fde[rows, probs.argmax(-1)].mean())
    return f"| {name} | {ce:.3f} | {p_best:.3f} | {hit:.3f} | {margin:.3f} | {fde1:.3f} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--fit", type=Path, required=True, help="shard set the probe fits on")
    parser.add_argument("--eval", type=Path, required=True, help="held-out shard set")
    parser.add_argument("--fit-scenarios", type=int, default=4000)
    parser.add_argument("--eval-scenarios", type=int, default=0)
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from teachers.train.checkpoint import model_from_checkpoint

    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    model, cfg = model_from_checkpoint(args.checkpoint)
    fit = _outputs(model, cfg, args.fit, args.fit_scenarios)
    held = _outputs(model, cfg, args.eval, args.eval_scenarios)
    k = fit[0].shape[1]
    net = nn.Sequential(nn.Linear(fit[0].shape[2] + fit[1].shape[1] + k, 128), nn.ReLU(),
                        nn.Linear(128, 128), nn.ReLU(), nn.Linear(128, 1))

    def logits(data: list[torch.Tensor]) -> torch.Tensor:
        x = torch.cat([data[0], data[1][:, None].expand(-1, k, -1),
                       torch.eye(k).expand(len(data[0]), k, k)], -1)
        out: torch.Tensor = net(x).squeeze(-1)
        return out

    opt = torch.optim.Adam(net.parameters(), 1e-3, weight_decay=1e-4)
    for _ in range(args.epochs):
        perm = torch.randperm(len(fit[0]))
        for i in range(0, len(perm), 64):
            j = perm[i:i + 64]
            loss = -(fit[2][j] * logits([t[j] for t in fit]).log_softmax(-1)).sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    prior = torch.bincount(fit[3].argmin(-1), minlength=k).float()
    prior = (prior / prior.sum()).expand(len(held[0]), k)
    q, fde = held[2], held[3]
    entropy = float(-(q * q.clamp_min(1e-12).log()).sum(-1).mean())
    print(f"{args.checkpoint}: fit on {len(fit[0])} scenarios of {args.fit}, held-out "
          f"{len(q)} of {args.eval}; K={k}, softmin temperature {cfg.loss.cls_temperature_m} m;"
          f" entropy of the targets (the cross-entropy floor) {entropy:.3f}")
    print("| scores | cross-entropy | p(best mode) | top-1 is best | (1 - p_best)^2 | "
          "FDE of top-1 (m) |")
    print("|---|---|---|---|---|---|")
    with torch.no_grad():
        print(_row("the model's own", held[4], q, fde))
        print(_row("probe MLP on frozen outputs", logits(held).softmax(-1), q, fde))
    print(_row("mode prior (fit set)", prior, q, fde))
    for scale_m in (1.0, 2.0, 4.0):
        # logits at 1 m divided by the scale: -|end_k - cv_end| / scale_m, no fitting at all
        print(_row(f"constant-velocity rule, {scale_m:g} m", (held[5] / scale_m).softmax(-1), q,
                   fde))
    print(_row("uniform", torch.full_like(prior, 1.0 / k), q, fde))


if __name__ == "__main__":
    main()
