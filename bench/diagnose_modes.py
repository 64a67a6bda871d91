"""Where each mode slot of a checkpoint ends, next to its goal: is the completion following it?

For every val window it runs the model once and prints one row per mode slot k: how often k is
the best mode (lowest FDE to the ground truth), its mean probability, where its refined
trajectory ends (mean ``x`` along the focal heading, mean ``|y|`` across it, metres, agent
frame), and the mean ``|y|`` of its stage-1 (completion) end and of its goal. A completion that
follows its goals ends about where they do; one that ignores them does not. Last line: the
ground truth's mean end, its share of windows ending over 1 m off the heading, and over those
the smallest lateral error of any mode.

    .venv/bin/python bench/diagnose_modes.py RUN/best.pt ../study/runs/ablate-ngsim/data/val-full
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from teachers.data.formats.shards import load_scenarios
from teachers.data.view.dataset import build_feature_store, collate_indices
from teachers.train.checkpoint import model_from_checkpoint


def mode_rows(final_end: np.ndarray, stage1_end: np.ndarray, goals: np.ndarray,
              probs: np.ndarray, gt_end: np.ndarray) -> list[dict[str, float]]:
    """Per mode slot: win share, mean probability, mean end ``x`` and ``|y|`` of each stage.

    Args:
        final_end: ``[S, K, 2]`` refined trajectory ends relative to the anchor, metres.
        stage1_end: ``[S, K, 2]`` completion trajectory ends, same frame.
        goals: ``[S, K, 2]`` goals, same frame.
        probs: ``[S, K]`` mode probabilities.
        gt_end: ``[S, 2]`` ground-truth ends, same frame.

    Returns:
        K dicts with ``win``, ``prob``, ``end_x_m``, ``end_abs_y_m``, ``stage1_abs_y_m``,
        ``goal_abs_y_m``.
    """
    win = np.linalg.norm(final_end - gt_end[:, None], axis=-1).argmin(axis=1)
    return [{"win": float(np.mean(win == k)), "prob": float(probs[:, k].mean()),
             "end_x_m": float(final_end[:, k, 0].mean()),
             "end_abs_y_m": float(np.abs(final_end[:, k, 1]).mean()),
             "stage1_abs_y_m": float(np.abs(stage1_end[:, k, 1]).mean()),
             "goal_abs_y_m": float(np.abs(goals[:, k, 1]).mean())}
            for k in range(final_end.shape[1])]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("shards", type=Path)
    args = parser.parse_args()
    model, cfg = model_from_checkpoint(args.checkpoint)
    model.eval()
    store = build_feature_store(load_scenarios(args.shards), cfg.features)
    keys = ("goals_xy", "traj_stage1_xy", "traj_xy", "anchor_xy")
    outs: dict[str, list[np.ndarray]] = {k: [] for k in (*keys, "probs")}
    with torch.no_grad():
        for start in range(0, len(store), 128):
            batch = collate_indices(store, np.arange(start, min(start + 128, len(store))))
            out = model(batch)
            for k in keys:
                outs[k].append(out[k].numpy())
            outs["probs"].append(torch.softmax(out["scores"], -1).numpy())
    o = {k: np.concatenate(v) for k, v in outs.items()}
    anchor = o["anchor_xy"]
    gt_end = store.arrays["future_xy_m"][:, -1] - anchor
    final_end = o["traj_xy"][:, :, -1] - anchor[:, None]
    rows = mode_rows(final_end, o["traj_stage1_xy"][:, :, -1] - anchor[:, None],
                     o["goals_xy"] - anchor[:, None], o["probs"], gt_end)
    print(f"{args.checkpoint} on {args.shards} ({len(store)} windows), metres, agent frame")
    print("| mode | best | prob | end x | end abs y | stage-1 abs y | goal abs y |")
    print("|---|---|---|---|---|---|---|")
    for slot, r in enumerate(rows):
        print(f"| {slot} | {r['win']:.3f} | {r['prob']:.3f} | {r['end_x_m']:.2f} | "
              f"{r['end_abs_y_m']:.3f} | {r['stage1_abs_y_m']:.3f} | {r['goal_abs_y_m']:.3f} |")
    off = np.abs(gt_end[:, 1]) > 1.0
    lateral_err = np.abs(final_end[:, :, 1] - gt_end[:, None, 1]).min(axis=1)
    gt_y = np.abs(gt_end[:, 1]).mean()
    print(f"ground truth: end x {gt_end[:, 0].mean():.2f}, abs y {gt_y:.2f}; "
          f"{off.mean():.3f} of windows end > 1 m off the heading, their smallest lateral "
          f"error of any mode {lateral_err[off].mean() if off.any() else float('nan'):.2f}")


if __name__ == "__main__":
    main()
