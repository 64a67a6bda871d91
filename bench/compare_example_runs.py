"""Runs of examples/simple_forecaster against others, on val only: mean ± std, Welch p.

Each RUN is a directory that ``python -m examples.simple_forecaster.train --out RUN`` (or the
self-distillation driver) wrote; its ``result.json`` holds the val metrics of the epoch val
chose. Test is never read. Prints one Markdown row per metric: the runs of ``--new`` and of
``--ref`` (mean ± sample std over their seeds), the difference and Welch's two-sided p,
"better" / "worse" only at p < 0.05 (lower is better for every metric), else "within noise"::

    python bench/compare_example_runs.py \
        --new R/self-distill-cv/members/s{0,1,2,3,4}-lr0.002 \
        --ref R/self-distill/members/s{0,1,2,3,4}-lr0.002
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from teachers.ablate.statistics import format_p, mean_std, relative_change_pct, side_of, welch_test
from teachers.errors import InvalidValueError

METRICS = ("min_fde_1", "min_ade_1", "min_fde_6", "min_ade_6", "mr_6", "brier_min_fde_6")


def val_metrics(run: Path) -> dict[str, float]:
    """The val metrics of a finished run (``result.json``'s ``val``).

    Raises:
        InvalidValueError: No ``result.json`` (the run has not finished) or no ``val`` in it.
    """
    path = run / "result.json"
    if not path.is_file():
        raise InvalidValueError(f"{run}: no result.json (not a finished example run)")
    result: dict[str, Any] = json.loads(path.read_text())
    if not isinstance(result.get("val"), dict):
        raise InvalidValueError(f"{path}: no 'val' metrics")
    return {k: float(v) for k, v in result["val"].items()}


def compare(new: list[Path], ref: list[Path], metrics: tuple[str, ...] = METRICS
            ) -> list[dict[str, Any]]:
    """Per metric: both sides' mean, std and count, the difference, Welch's p, the verdict."""
    new_vals, ref_vals = [val_metrics(r) for r in new], [val_metrics(r) for r in ref]
    rows = []
    for key in metrics:
        a, b = [v[key] for v in new_vals], [v[key] for v in ref_vals]
        (m_a, s_a, n_a), (m_b, s_b, n_b) = mean_std(a), mean_std(b)
        p, _ = welch_test(a, b)
        rows.append({"metric": key, "new": (m_a, s_a, n_a), "ref": (m_b, s_b, n_b),
                     "diff": m_a - m_b, "p": p,
                     "verdict": side_of(relative_change_pct(m_a, m_b), p)})
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--new", type=Path, nargs="+", required=True)
    parser.add_argument("--ref", type=Path, nargs="+", required=True)
    args = parser.parse_args(argv)
    print("| metric (val) | new | ref | new - ref | Welch p | verdict |")
    print("|---|---|---|---|---|---|")
    for row in compare(args.new, args.ref):
        (m_a, s_a, n_a), (m_b, s_b, n_b) = row["new"], row["ref"]
        print(f"| {row['metric']} | {m_a:.3f} ± {s_a:.3f} (n={n_a}) | {m_b:.3f} ± {s_b:.3f} "
              f"(n={n_b}) | {row['diff']:+.3f} | {format_p(row['p'])} | {row['verdict']} |")


if __name__ == "__main__":
    main()
