"""Choose the teachers' aggregation (k-means or NMS) on val, from one ``teachers evaluate``.

Reads ``EVAL/metrics.json`` of ``teachers evaluate --targets T1 --targets T2 ... --shards VAL``
(the teacher-target sets of the same val predictions, one per aggregation, as
``pipelines/studies/womd-aggregation.yaml`` writes them), and prints one Markdown row per
target set: its method and parameters (from its manifest), minFDE6, brier-minFDE6 and, on
WOMD, the official mAP, soft mAP and miss rate; then the one chosen by
:func:`teachers.cluster.choice.choose_aggregation` (the highest val mAP on WOMD, else the lowest
val brier-minFDE6).

    python bench/choose_aggregation.py runs/womd-aggregation/eval/val/metrics.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from teachers.cluster.choice import choose_aggregation
from teachers.data.formats.shards import read_manifest
from teachers.metrics.names import (
    BRIER_MIN_FDE_6,
    MIN_FDE_6,
    WOMD_MAP,
    WOMD_MISS_RATE,
    WOMD_SOFT_MAP,
)

COLUMNS = ((MIN_FDE_6, "minFDE6"), (BRIER_MIN_FDE_6, "brier-minFDE6"), (WOMD_MAP, "mAP"),
           (WOMD_SOFT_MAP, "soft mAP"), (WOMD_MISS_RATE, "MR (WOMD)"))


def method_of(targets: Path) -> str:
    """``kmeans`` or ``nms 2.5 m, fill heaviest``: the target set's method, from its manifest."""
    config: dict[str, Any] = (read_manifest(targets) or {}).get("config", {})
    method = str(config.get("method", "?"))
    if method == "nms":
        return f"nms {config.get('nms_threshold_m')} m, fill {config.get('nms_fill', 'none')}"
    return method


def target_rows(report: dict[str, Any]) -> dict[str, tuple[str, dict[str, float]]]:
    """Row name -> (method, metrics) of every target set of the report, in order.

    Rows are found by evaluate's own name for a target set, ``ensemble (<dir name>)``, or,
    where the report was written with ``--name``, as the last rows (one per target set).
    """
    rows, targets = report["rows"], [Path(t) for t in report.get("targets", [])]
    names = [f"ensemble ({t.name})" for t in targets]
    if not all(n in rows for n in names):
        names = list(rows)[-len(targets):] if targets else []
    return {n: (method_of(t), rows[n]) for n, t in zip(names, targets, strict=True)}


def _cell(row: dict[str, float], key: str) -> str:
    value = row.get(key, math.nan)
    return "—" if math.isnan(value) else f"{value:.3f}"


def main(argv: list[str] | None = None) -> int:
    """Print the table and the choice; 2 where the report has fewer than two target sets."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("metrics", type=Path, help="metrics.json of teachers evaluate on val")
    args = parser.parse_args(argv)
    report = json.loads(args.metrics.read_text())
    found = target_rows(report)
    if len(found) < 2:
        print(f"{args.metrics}: {len(found)} target sets evaluated, expected two or more "
              "(one per aggregation)", file=sys.stderr)
        return 2
    shown = [(key, label) for key, label in COLUMNS
             if any(key in row for _, row in found.values())]
    print(f"val: {report.get('shards')} ({report.get('num_scenarios')} scenarios)\n")
    print("| teachers | method | " + " | ".join(label for _, label in shown) + " |")
    print("|---|---|" + "---|" * len(shown))
    for name, (method, row) in found.items():
        print(f"| {name} | {method} | " + " | ".join(_cell(row, k) for k, _ in shown) + " |")
    choice = choose_aggregation({name: row for name, (_, row) in found.items()})
    rule = "highest val mAP" if choice.higher_is_better else "lowest val brier-minFDE6"
    tied = [n for n, (_, row) in found.items()
            if n != choice.name and float(row[choice.metric]) == choice.value]
    print(f"\nchosen: {choice.name} ({found[choice.name][0]}), {rule}: {choice.value:.3f}"
          + (f" (tied with {', '.join(tied)}: the first row is kept)" if tied else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
