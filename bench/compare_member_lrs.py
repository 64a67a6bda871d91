"""An ensemble's members grouped by learning rate: each member's best val metric, Welch p.

Reads every member run directory under ENSEMBLE (``config.json`` and ``metrics.csv`` as
``teachers ensemble-train`` writes them), takes each member's best epoch by ``--metric``
(lower is better; the epoch its ``best.pt`` holds when the metric is the run's
``select_metric``), groups the members by ``optim.lr`` and prints one row per learning rate
(members, mean ± std, the best epochs) and Welch's two-sided p of each group against the
first (the largest learning rate). Val only: nothing here reads test::

    python bench/compare_member_lrs.py runs/ablate-ngsim/ensemble
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from teachers.ablate.statistics import format_p, mean_std, welch_test
from teachers.report.inputs import read_curves


def member_best(run_dir: Path, metric: str) -> tuple[float, float, int, int] | None:
    """``(lr, best metric, its epoch from 1, epochs done)`` of a member.

    None before its first epoch; the first epoch on ties, as ``best.pt`` keeps it.
    """
    config = run_dir / "config.json"
    if not (run_dir / "metrics.csv").exists() or not config.exists():
        return None
    values = [v for v in read_curves(run_dir, "member").columns.get(metric, ())
              if not math.isnan(v)]
    if not values:
        return None
    lr = float(json.loads(config.read_text())["optim"]["lr"])
    return lr, min(values), values.index(min(values)) + 1, len(values)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ensemble", type=Path)
    parser.add_argument("--metric", default="val_brier_min_fde_6")
    parser.add_argument("--epochs", type=int, default=0,
                        help="count only members that finished this many epochs (0: all)")
    args = parser.parse_args()
    groups: dict[float, list[tuple[str, float, int]]] = {}
    for run_dir in sorted(p for p in args.ensemble.iterdir() if p.is_dir()):
        found = member_best(run_dir, args.metric)
        if found is None or (args.epochs and found[3] < args.epochs):
            continue
        groups.setdefault(found[0], []).append((run_dir.name, found[1], found[2]))
    if not groups:
        raise SystemExit(f"{args.ensemble}: no member with {args.metric} in its metrics.csv")
    lrs = sorted(groups, reverse=True)
    ref = [v for _, v, _ in groups[lrs[0]]]
    print(f"| lr | members | {args.metric} | best epochs (from 1) | vs lr {lrs[0]:g} |")
    print("|---|---|---|---|---|")
    for lr in lrs:
        values = [v for _, v, _ in groups[lr]]
        mean, std, n = mean_std(values)
        epochs = ", ".join(str(e) for _, _, e in groups[lr])
        if lr == lrs[0]:
            versus = "—"
        else:
            p, _ = welch_test(values, ref)
            versus = f"{mean - mean_std(ref)[0]:+.3f} ({format_p(p)}, Welch)"
        print(f"| {lr:g} | {n} | {mean:.3f} ± {std:.3f} | {epochs} | {versus} |")


if __name__ == "__main__":
    main()
