r"""Does a score temperature help a model on windows it was not fitted on? Val only.

Splits a shard set's windows (val) into two seeded halves, fits the score temperature on each
half (:func:`teachers.metrics.temperature.fit_score_temperature`) and scores the other half
with it, so the decision to temper (``teachers evaluate --calibrate-on``) is made without the
test split. Prints per checkpoint the brier-minFDE6 of both halves without and with the
temperature of the other half, and both temperatures.

    python bench/temperature_holdout.py --shards runs/demo/data/val \\
        runs/demo/ensemble/*/best.pt runs/demo/student/best.pt
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teachers.metrics.displacement import brier_min_fde
from teachers.metrics.temperature import fit_score_temperature, temper_probs


@dataclass(frozen=True)
class Holdout:
    """Two-half result of one model.

    Attributes:
        raw: Mean brier-minFDE6 over both halves, probabilities as they come.
        tempered: The same, each half tempered by the temperature fitted on the other.
        temperatures: ``(T fitted on half A, T fitted on half B)``.
    """

    raw: float
    tempered: float
    temperatures: tuple[float, float]


def holdout(pred_xy: np.ndarray, gt_xy: np.ndarray, probs: np.ndarray,
            valid_mask: np.ndarray | None = None, seed: int = 0, top_k: int = 6) -> Holdout:
    """Fit on one seeded half of the windows, score the other, both ways round.

    Args:
        pred_xy: ``[S, K, T, 2]`` predictions, metres (S >= 2).
        gt_xy: ``[S, T, 2]`` ground truth, metres.
        probs: ``[S, K]`` mode probabilities.
        valid_mask: ``[S, T]`` bool, every final step valid, or None.
        seed: Seed of the split.
        top_k: Modes scored by brier-minFDE (6: brier-minFDE6).

    Returns:
        The :class:`Holdout`; means are over all S windows.
    """
    num = pred_xy.shape[0]
    if num < 2:
        raise SystemExit(f"holdout: need at least 2 windows, got {num}")
    order = np.random.default_rng(seed).permutation(num)
    halves = (order[: num // 2], order[num // 2:])
    mask = np.ones(gt_xy.shape[:2], bool) if valid_mask is None else np.asarray(valid_mask)

    def fit(idx: np.ndarray) -> float:
        return fit_score_temperature(pred_xy[idx], gt_xy[idx], probs[idx], mask[idx],
                                     top_k).temperature

    def brier(idx: np.ndarray, temperature: float) -> np.ndarray:
        return brier_min_fde(pred_xy[idx], gt_xy[idx], temper_probs(probs[idx], temperature),
                             top_k, valid_mask=mask[idx])

    t_a, t_b = fit(halves[0]), fit(halves[1])
    raw = np.concatenate([brier(halves[0], 1.0), brier(halves[1], 1.0)])
    tempered = np.concatenate([brier(halves[0], t_b), brier(halves[1], t_a)])
    return Holdout(float(raw.mean()), float(tempered.mean()), (t_a, t_b))


def main(argv: list[str] | None = None) -> int:
    from teachers.data.formats.shards import load_scenarios
    from teachers.data.view.dataset import build_feature_store
    from teachers.metrics.scoring import has_final_step
    from teachers.models.inference import predict_store
    from teachers.train.checkpoint import model_from_checkpoint

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--shards", type=Path, required=True, help="val shards")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    scenarios = load_scenarios(args.shards)
    lines = [f"Windows of `{args.shards}` in two halves (seed {args.seed}), each tempered by "
             "the temperature fitted on the other; brier-minFDE6, mean over all windows.", "",
             "| checkpoint | windows | raw | tempered | change | T fitted on A / B |",
             "|---|---|---|---|---|---|"]
    for path in args.checkpoints:
        model, cfg = model_from_checkpoint(path, "cpu")
        store = build_feature_store(scenarios, cfg.features, total=len(scenarios))
        pred, probs = predict_store(model, store)
        keep = has_final_step(store.arrays["future_valid"])
        result = holdout(pred[keep], store.arrays["future_xy_m"][keep], probs[keep],
                         store.arrays["future_valid"][keep], args.seed)
        name = path.parent.name if path.name == "best.pt" else path.stem
        lines.append(f"| {name} | {int(keep.sum())} | {result.raw:.3f} | {result.tempered:.3f} "
                     f"| {result.tempered - result.raw:+.3f} | {result.temperatures[0]:.2f} / "
                     f"{result.temperatures[1]:.2f} |")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
