r"""Which epoch should a run keep? Selection rules scored on val vehicles they did not see.

A run keeps as ``best.pt`` the epoch of lowest val brier-minFDE6 over its whole schedule. When
the val curve is noisy, that minimum can be a dip early in training: a model that is worse
everywhere else. This probe asks, on val only, whether another rule keeps better epochs. It
splits the val windows into two halves by focal vehicle (the scenario id without its last
``/``-part, e.g. ``USA_Lanker-2_19_T-1/230`` of ``USA_Lanker-2_19_T-1/230/10``; every window of
a vehicle falls in one half), evaluates every epoch checkpoint of each run on both halves, lets
each rule choose an epoch on one half and scores that epoch on the other, both ways round. Per
run the two folds are averaged; rules are compared with a paired t-test over runs.

Rules (:func:`choose_epoch`): ``best`` (today's: lowest metric over every epoch), ``last``
(the last epoch) and ``late`` (lowest metric over the second half of the schedule).

    python bench/checkpoint_selection.py --shards runs/ablate-ngsim/data/val-full \
        --cache runs/checkpoint-selection runs/ablate-ngsim/runs/t3-*-s*

Rule for the next run of pipelines/ablations/ngsim.yaml (written 2026-12-25, before this probe
first ran on it): over the runs of its rows with 5 seeds, the ablation takes the rule of lowest
mean held-out brier-minFDE6 among those that beat ``best`` on held-out brier-minFDE6 or minFDE6
(paired p < 0.05) and are worse (p < 0.05) on neither; none: ``best`` stays.

Per-epoch metrics of each run are cached under ``--cache`` (one JSON per run, written
atomically), so a rerun after a crash only evaluates the runs it has not finished.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from scipy import stats

from teachers.data.formats.shards import atomic_write_json
from teachers.metrics.displacement import reported_metrics

RULES = ("best", "last", "late")
METRICS = ("brier_min_fde_6", "min_fde_6", "min_fde_1")


def vehicle_halves(scenario_ids: Sequence[str], seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Two halves of the windows, every focal vehicle in one of them.

    Args:
        scenario_ids: ``[S]`` ids of the form ``<recording>/<track>/<start>``; the part before
            the last ``/`` names the vehicle (an id without ``/`` is its own vehicle).
        seed: Seed of the vehicles' order.

    Returns:
        ``(idx_a, idx_b)``, sorted window indices. Vehicles are dealt in a seeded order, each to
        the half that holds fewer windows so far, so the halves differ by at most one vehicle's
        windows.

    Raises:
        ValueError: Fewer than two vehicles.
    """
    groups: dict[str, list[int]] = {}
    for i, sid in enumerate(scenario_ids):
        groups.setdefault(sid.rsplit("/", 1)[0], []).append(i)
    if len(groups) < 2:
        raise ValueError(f"vehicle_halves: need at least 2 vehicles, got {len(groups)}")
    names = sorted(groups)
    order = np.random.default_rng(seed).permutation(len(names))
    halves: tuple[list[int], list[int]] = ([], [])
    for j in order:
        smaller = halves[0] if len(halves[0]) <= len(halves[1]) else halves[1]
        smaller.extend(groups[names[j]])
    return np.array(sorted(halves[0])), np.array(sorted(halves[1]))


def choose_epoch(curve: np.ndarray, rule: str) -> int:
    """The 0-based epoch a rule keeps, given one metric per epoch (lower is better).

    Args:
        curve: ``[E]`` the metric after each epoch (E >= 1).
        rule: ``best`` (argmin over every epoch, the first on ties), ``last`` (E - 1) or
            ``late`` (argmin over epochs ``E // 2 .. E - 1``).

    Raises:
        ValueError: Unknown rule or an empty curve.
    """
    curve = np.asarray(curve, dtype=float)
    if curve.ndim != 1 or curve.size == 0:
        raise ValueError(f"choose_epoch: expected a non-empty [E] curve, got {curve.shape}")
    if rule == "best":
        return int(np.argmin(curve))
    if rule == "last":
        return curve.size - 1
    if rule == "late":
        start = curve.size // 2
        return start + int(np.argmin(curve[start:]))
    raise ValueError(f"choose_epoch: unknown rule {rule!r}; expected one of {RULES}")


def held_out_scores(per_epoch: dict[str, dict[str, list[float]]], rule: str,
                    select: str = "brier_min_fde_6") -> dict[str, float]:
    """One run's metrics at the epoch a rule picks on one half, scored on the other.

    Args:
        per_epoch: ``{"a": {metric: [E]}, "b": {metric: [E]}}``, each half's metrics per epoch.
        rule: See :func:`choose_epoch`.
        select: The metric the rule reads.

    Returns:
        ``{metric: mean over the two folds}`` (choose on a, score on b; and the reverse), plus
        ``epoch_a`` / ``epoch_b``, the 0-based epochs chosen on each half.
    """
    out: dict[str, float] = {}
    picks = {h: choose_epoch(np.array(per_epoch[h][select]), rule) for h in ("a", "b")}
    for metric in per_epoch["a"]:
        scored = [per_epoch["b"][metric][picks["a"]], per_epoch["a"][metric][picks["b"]]]
        out[metric] = float(np.mean(scored))
    out["epoch_a"], out["epoch_b"] = float(picks["a"]), float(picks["b"])
    return out


def _epoch_metrics(run: Path, store: object, halves: tuple[np.ndarray, np.ndarray],
                   ) -> dict[str, dict[str, list[float]]]:
    from teachers.models.inference import predict_store
    from teachers.train.checkpoint import model_from_checkpoint

    ckpts = sorted((run / "checkpoints").glob("epoch-*.pt"))
    if not ckpts:
        raise SystemExit(f"{run}: no checkpoints/epoch-*.pt to choose from")
    arrays = store.arrays  # type: ignore[attr-defined]
    per: dict[str, dict[str, list[float]]] = {"a": {m: [] for m in METRICS},
                                               "b": {m: [] for m in METRICS}}
    for ckpt in ckpts:
        model, _ = model_from_checkpoint(ckpt)
        pred, probs = predict_store(model, store)  # type: ignore[arg-type]
        for half, idx in zip(("a", "b"), halves, strict=True):
            got = reported_metrics(pred[idx], arrays["future_xy_m"][idx], probs[idx],
                                   arrays["future_valid"][idx])
            for m in METRICS:
                per[half][m].append(float(got[m]))
    return per


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories (checkpoints/)")
    parser.add_argument("--shards", required=True, help="the val shard set")
    parser.add_argument("--cache", required=True, type=Path, help="per-run JSON cache")
    parser.add_argument("--seed", type=int, default=0, help="seed of the vehicle halves")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    from teachers.train.checkpoint import model_from_checkpoint
    from teachers.train.loop import load_store

    _, cfg = model_from_checkpoint(sorted((args.runs[0] / "checkpoints").glob("epoch-*.pt"))[0])
    store = load_store(args.shards, cfg, 0)
    halves = vehicle_halves(store.scenario_ids, args.seed)
    args.cache.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, dict[str, float]]] = {}
    for run in args.runs:
        cached = args.cache / f"{run.name}.json"
        key = {"shards": str(args.shards), "seed": args.seed, "halves": [len(h) for h in halves]}
        per = None
        if cached.exists():
            saved = json.loads(cached.read_text())
            if saved.get("key") == key:
                per = saved["per_epoch"]
        if per is None:
            per = _epoch_metrics(run, store, halves)
            atomic_write_json(cached, {"key": key, "per_epoch": per})
        results[run.name] = {rule: held_out_scores(per, rule) for rule in RULES}
        print(f"{run.name}: " + ", ".join(
            f"{r} epochs {int(v['epoch_a']) + 1}/{int(v['epoch_b']) + 1}"
            for r, v in results[run.name].items()), file=sys.stderr)

    names = sorted(results)
    print(f"Held-out val (choose the epoch on one half of the val vehicles, score it on the "
          f"other, both ways round; {len(halves[0])} / {len(halves[1])} windows, seed "
          f"{args.seed}); {len(names)} runs; mean over runs; p: paired t-test over runs "
          "against `best`.\n")
    print("| rule | " + " | ".join(METRICS) + " | epochs chosen (1-based, median) |")
    print("|---|" + "---|" * (len(METRICS) + 1))
    for rule in RULES:
        cells = []
        for m in METRICS:
            vals = np.array([results[n][rule][m] for n in names])
            base = np.array([results[n]["best"][m] for n in names])
            cell = f"{vals.mean():.3f}"
            if rule != "best" and len(names) >= 2 and np.any(vals != base):
                diff = vals - base
                p = stats.ttest_rel(vals, base).pvalue
                cell += f" ({diff.mean():+.3f}, {'p < 0.001' if p < 0.001 else f'p = {p:.3f}'})"
            cells.append(cell)
        epochs = [results[n][rule][e] + 1 for n in names for e in ("epoch_a", "epoch_b")]
        print(f"| {rule} | " + " | ".join(cells) + f" | {np.median(epochs):.0f} |")
    print("\nPer run, held-out brier-minFDE6 / minFDE6 (best, last, late):\n")
    for n in names:
        print(f"- {n}: " + "; ".join(
            f"{r} {results[n][r]['brier_min_fde_6']:.3f} / {results[n][r]['min_fde_6']:.3f}"
            for r in RULES))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
