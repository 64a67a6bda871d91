"""What the score temperature fitted on val does to each variant's brier-minFDE6.

Reads one ``metrics.json`` of ``teachers evaluate --calibrate-on VAL`` whose checkpoint rows
are named ``<variant>-s<seed>`` (``--name``), groups them by variant and prints, for the
evaluated split, a Markdown table of mean ± std over seeds: minFDE6, brier-minFDE6 as the
model's probabilities give it and with them tempered (``_cal``), both margins (brier-minFDE6 -
minFDE6), the temperatures, and the change with its two-sided p (paired t-test over seeds:
each seed's model is scored both ways). The other rows (constant velocity, its fan, target
sets, rows not named by seed such as ensemble members) are listed below, one by one.

    python bench/summarize_calibration.py runs/score-temperature/ngsim/metrics.json
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

import numpy as np
from scipy import stats

from teachers.ablate.statistics import mean_std
from teachers.metrics.paired import format_p

_RUN = re.compile(r"^(?P<variant>.+)-s(?P<seed>\d+)$")
FIT_KEY = "score_temperature"


def _mean_sd(values: list[float]) -> str:
    mean, sd, count = mean_std(values)
    return f"{mean:.3f}" + (f" ± {sd:.3f}" if count > 1 else "")


def paired_p(before: list[float], after: list[float]) -> float:
    """Two-sided p of a paired t-test over seeds (NaN below two seeds or with no spread)."""
    if len(before) < 2:
        return math.nan
    diff = np.asarray(after) - np.asarray(before)
    if np.allclose(diff, diff[0]):
        return 0.0 if diff[0] != 0 else 1.0
    return float(stats.ttest_rel(after, before).pvalue)


def group_rows(rows: dict[str, dict[str, float]]) -> tuple[dict[str, list[dict[str, float]]],
                                                             list[str]]:
    """Variant -> its seeds' rows (those with a fitted temperature); other row names."""
    groups: dict[str, list[dict[str, float]]] = {}
    others = []
    for name, row in rows.items():
        match = _RUN.match(name)
        if FIT_KEY in row and match:
            groups.setdefault(match["variant"], []).append(row)
        else:
            others.append(name)
    return groups, others


def render(report: dict, source: str) -> str:
    """The Markdown page of one calibrated evaluation."""
    groups, others = group_rows(report["rows"])
    if not groups:
        raise SystemExit(f"{source}: no row has a {FIT_KEY}: run teachers evaluate with "
                         "--calibrate-on and --name <variant>-s<seed>")
    lines = [f"Split evaluated: `{report.get('shards', '?')}`; temperatures fitted on "
             f"`{report.get('calibration', {}).get('shards', '?')}`; metres, mean ± std over "
             "seeds; p: paired t-test over seeds of brier_cal - brier.", "",
             "| variant | seeds | min_fde_6 | brier_min_fde_6 | brier_min_fde_6_cal | change | p | "
             "margin | margin_cal | temperature |", "|---|---|---|---|---|---|---|---|---|---|"]
    for variant, seeds in groups.items():
        fde6 = [r["min_fde_6"] for r in seeds]
        raw = [r["brier_min_fde_6"] for r in seeds]
        cal = [r["brier_min_fde_6_cal"] for r in seeds]
        change = float(np.mean(cal) - np.mean(raw))
        p = paired_p(raw, cal)
        p_text = format_p(p)
        lines.append(
            f"| {variant} | {len(seeds)} | {_mean_sd(fde6)} | {_mean_sd(raw)} | {_mean_sd(cal)} "
            f"| {change:+.3f} | {p_text} | {_mean_sd(list(np.subtract(raw, fde6)))} | "
            f"{_mean_sd(list(np.subtract(cal, fde6)))} | "
            f"{_mean_sd([r[FIT_KEY] for r in seeds])} |")
    if others:
        lines += ["", "The other rows, one by one:", "",
                  "| row | min_fde_1 | min_fde_6 | brier_min_fde_6 | brier_min_fde_6_cal | "
                  "temperature |", "|---|---|---|---|---|---|"]
        for name in others:
            row = report["rows"][name]
            cells = [f"{row[k]:.3f}" if k in row else "" for k in
                     ("min_fde_1", "min_fde_6", "brier_min_fde_6", "brier_min_fde_6_cal",
                      FIT_KEY)]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("metrics", type=Path, help="metrics.json of teachers evaluate "
                        "--calibrate-on")
    args = parser.parse_args(argv)
    try:
        report = json.loads(args.metrics.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise SystemExit(f"{args.metrics}: cannot read the evaluation: {err}") from err
    sys.stdout.write(render(report, str(args.metrics)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
