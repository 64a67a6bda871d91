"""Summarise a seeded study: choose on val, report on test, verdicts beyond twice the SE.

Reads ``STUDY/eval/{val,test}/<variant>-s<seed>/metrics.json`` (written by ``teachers
evaluate --name <variant>-s<seed>``, as pipelines/studies/*.yaml do), groups the runs by
variant, and prints two Markdown tables:

1. val: every variant, mean ± std over seeds, with brier-minFDE6 - minFDE6, the cost of the
   probability given to the best mode (0 for a certain, right score; 0.69 for uniform over six);
2. test: only the variant chosen on val (lowest mean ``--select`` metric) and the
   ``--baseline`` variant, with the difference and its verdict. A difference counts only beyond
   twice its standard error (independent seeds: sqrt(se_a^2 + se_b^2)); otherwise it is "within
   noise".

    python bench/summarize_study.py runs/study-cls-temperature --baseline t5.0

``--keep-cut METRIC:FROM:TO:FRACTION`` restricts the choice to the variants that keep at least
FRACTION of the cut in METRIC from variant FROM to variant TO on val (mean over seeds), as the
temporal-weight study chooses its weight: the lowest brier-minFDE6 among the weights that keep
half of weight 1's cut in inconsistency (``inconsistency_s1:w0:w1:0.5``).

``--with STUDY:VARIANT`` also reads one variant from another study's directory: a baseline
trained there with the same command, so that it is not trained twice (repeatable).

``--variants A,B,...`` reads only those variants: a study run in rounds, each choosing among
its own variants (pipelines/studies/demo-student.yaml).

``--keep-if-cuts METRIC:GUARD`` keeps, of the variants other than the baseline, those that cut
METRIC against the baseline on val (lower mean, Welch two-sided p < 0.05) without costing GUARD
(not higher with p < 0.05), and chooses the lowest mean ``--select`` among them (the baseline
where none is left); it prints every variant's difference from the baseline with its Welch p.
The temporal-consistency variants study keeps its variant so
(``inconsistency_s1:min_fde_6``, pipelines/studies/tc-variants.yaml).

With ``--val-only`` (a study that chooses nothing, e.g. whether a speed option changes what is
learnt, or one that chooses on val alone) it prints the val table, the variant val picks, each
variant's difference from the baseline with its verdict, each run's best epoch (whether it lies
in the last fifth of its schedule) and the training samples/s of the runs' ``timing.csv``, and
reads no test runs.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from teachers.train.config import first_selectable_epoch

METRICS = ("min_fde_1", "min_fde_6", "brier_min_fde_6", "mr_6")
#: Shown too where every run has them (``teachers evaluate --max-shift 1`` writes the
#: inconsistency; evaluate writes the mode spread since teachers/metrics/modes.py).
OPTIONAL = ("inconsistency_s1", "mode_spread_m")
_RUN = re.compile(r"^(?P<variant>.+)-s(?P<seed>\d+)$")


def read_split(study: Path, split: str) -> dict[str, dict[int, dict[str, float]]]:
    """Variant -> seed -> metrics row, from ``study/eval/<split>/*/metrics.json``."""
    out: dict[str, dict[int, dict[str, float]]] = {}
    for path in sorted((study / "eval" / split).glob("*/metrics.json")):
        rows = json.loads(path.read_text())["rows"]
        for name, row in rows.items():
            match = _RUN.match(name)
            if match is None:
                raise SystemExit(f"{path}: row {name!r} is not named <variant>-s<seed>")
            row = dict(row)
            row["margin"] = row["brier_min_fde_6"] - row["min_fde_6"]
            out.setdefault(match["variant"], {})[int(match["seed"])] = row
    return out


def stale_runs(study: Path) -> dict[str, list[str]]:
    """Runs under ``study/runs`` whose recorded config today's code resolves differently.

    A field added to the TrainConfig since a run was trained (or a default changed) makes
    the run's numbers describe other code: run -> the differing dotted keys.
    """
    from teachers.config import differing_keys
    from teachers.train.checkpoint import legacy_config
    from teachers.train.config import train_config_from_dict

    out = {}
    for path in sorted((study / "runs").glob("*/config.json")):
        recorded = json.loads(path.read_text())
        today = train_config_from_dict(legacy_config(dict(recorded))).to_dict()
        differing = differing_keys(recorded, today)
        if differing:
            out[path.parent.name] = differing
    return out


def stats(values: Sequence[float]) -> tuple[float, float, float]:
    """Mean, sample standard deviation and standard error of the mean."""
    n = len(values)
    mean = sum(values) / n
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else 0.0
    return mean, std, std / math.sqrt(n)


#: Metrics with no better direction: a change is "lower" or "higher", never better or worse.
UNRANKED = ("mode_spread_m", "mode_spread_lateral_m")


def verdict(diff: float, p: float | None, metric: str) -> str:
    """Welch's verdict on ``diff = variant - baseline`` (lower is better unless unranked).

    ``better``/``worse`` (``lower``/``higher`` for an UNRANKED metric) only at p < ALPHA,
    else ``within noise``; ``untested`` where there is no test (fewer than 2 runs a side).
    """
    from teachers.ablate.statistics import ALPHA

    if p is None or math.isnan(p):
        return "untested"
    if p >= ALPHA:
        return "within noise"
    if metric in UNRANKED:
        return "lower" if diff < 0 else "higher"
    return "better" if diff < 0 else "worse"


def train_rates(study: Path) -> dict[str, list[float]]:
    """Variant -> each run's mean training samples/s over its epochs (``runs/*/timing.csv``)."""
    out: dict[str, list[float]] = {}
    for path in sorted((study / "runs").glob("*/timing.csv")):
        match = _RUN.match(path.parent.name)
        lines = path.read_text().splitlines()
        if match is None or len(lines) < 2:
            continue
        col = lines[0].split(",").index("train_samples_per_s")
        rates = [float(line.split(",")[col]) for line in lines[1:]]
        out.setdefault(match["variant"], []).append(sum(rates) / len(rates))
    return out


def best_epochs(study: Path, select: str) -> dict[str, list[tuple[int, int]]]:
    """Variant -> each run's ``(best epoch, epochs)``, 1-based, seed order.

    The best epoch is the one of the lowest ``val_<select>`` in ``runs/*/metrics.csv`` (the
    first on ties, as ``best.pt`` keeps it) among the epochs the run may keep
    (``config.json``'s ``select_from_fraction``); ``epochs`` is the run's schedule
    (``config.json``'s ``optim.epochs``), so an unfinished run is not read as a short one.
    """
    found = []
    for path in (study / "runs").glob("*/metrics.csv"):
        match = _RUN.match(path.parent.name)
        if match is not None:
            found.append((match["variant"], int(match["seed"]), path))
    out: dict[str, list[tuple[int, int]]] = {}
    for variant, _, path in sorted(found):
        config = path.parent / "config.json"
        lines = path.read_text().splitlines()
        if len(lines) < 2 or not config.is_file():
            continue
        header = lines[0].split(",")
        if f"val_{select}" not in header:
            continue
        col = header.index(f"val_{select}")
        values = [float(line.split(",")[col]) for line in lines[1:]]
        values_cfg = json.loads(config.read_text())
        epochs = int(values_cfg["optim"]["epochs"])
        first = first_selectable_epoch(float(values_cfg.get("select_from_fraction", 0.0)),
                                       epochs)
        if len(values) <= first:
            continue
        kept = values[first:]
        out.setdefault(variant, []).append((first + kept.index(min(kept)) + 1, epochs))
    return out


def in_last_fifth(epoch: int, epochs: int) -> bool:
    """Whether 1-based ``epoch`` lies in the last fifth of ``epochs`` (``epoch > 0.8 epochs``)."""
    return epoch > 0.8 * epochs


def welch_difference(split: dict[str, dict[int, dict[str, float]]], variant: str,
                     baseline: str, col: str) -> tuple[float, float]:
    """``mean(variant) - mean(baseline)`` of ``col`` over seeds and Welch's two-sided p."""
    from teachers.ablate.statistics import welch_test

    new_values = [r[col] for r in split[variant].values()]
    ref_values = [r[col] for r in split[baseline].values()]
    return stats(new_values)[0] - stats(ref_values)[0], welch_test(new_values, ref_values)[0]


def differences(split: dict[str, dict[int, dict[str, float]]], variant: str, baseline: str,
                cols: Sequence[str]) -> list[str]:
    """Markdown rows of ``variant - baseline`` per metric, with Welch's two-sided p and verdict."""
    from teachers.ablate.statistics import format_p

    lines = [f"| metric | {variant} - {baseline} | Welch p | verdict |", "|---|---|---|---|"]
    for col in cols:
        diff, p = welch_difference(split, variant, baseline, col)
        lines.append(f"| {col} | {diff:+.3f} | {format_p(p)} | {verdict(diff, p, col)} |")
    return lines


def keep_cut(val: dict[str, dict[int, dict[str, float]]], variants: Sequence[str],
             spec: str, select: str) -> tuple[list[str], str]:
    """The variants (in ``variants``' order) that keep ``FRACTION`` of the val cut, and the rule.

    ``spec`` is ``METRIC:FROM:TO:FRACTION``: the cut is ``mean(FROM) - mean(TO)`` of METRIC,
    and a variant is eligible when ``mean(FROM) - mean(variant) >= FRACTION * cut``.
    """
    try:
        metric, start, end, fraction_text = spec.split(":")
        fraction = float(fraction_text)
    except ValueError:
        sys.exit(f"--keep-cut {spec!r}: expected METRIC:FROM:TO:FRACTION")
    missing = [v for v in (start, end) if v not in val]
    if missing:
        sys.exit(f"--keep-cut {spec!r}: no val runs of {missing}")
    mean = {v: stats([r[metric] for r in val[v].values()])[0] for v in variants}
    cut = mean[start] - mean[end]
    eligible = [v for v in variants if mean[start] - mean[v] >= fraction * cut]
    if not eligible:
        sys.exit(f"--keep-cut {spec!r}: no variant keeps {fraction:g} of the cut {cut:.3f}")
    rule = (f"the lowest mean {select} among the variants that keep >= {fraction:g} of the "
            f"val cut in {metric} from {start} to {end} ({mean[start]:.3f} -> {mean[end]:.3f}; "
            f"eligible: {', '.join(sorted(eligible))})")
    return eligible, rule


def welch_rows(split: dict[str, dict[int, dict[str, float]]], variants: Sequence[str],
               baseline: str, cols: Sequence[str]) -> list[str]:
    """Markdown rows of every variant's ``variant - baseline`` per metric, with Welch's p."""
    from teachers.ablate.statistics import format_p

    lines = [f"| variant - {baseline} | " + " | ".join(cols) + " |",
             "|---|" + "---|" * len(cols)]
    for variant in (v for v in variants if v != baseline):
        cells = []
        for col in cols:
            diff, p = welch_difference(split, variant, baseline, col)
            cells.append(f"{diff:+.3f} ({format_p(p)})")
        lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    return lines


def keep_if_cuts(val: dict[str, dict[int, dict[str, float]]], variants: Sequence[str],
                 baseline: str, spec: str, select: str) -> tuple[list[str], str]:
    """The variants (in ``variants``' order) that cut METRIC without costing GUARD, and the rule.

    ``spec`` is ``METRIC:GUARD``. Against ``baseline`` on val, Welch's two-sided test: a
    variant cuts METRIC where its mean is lower with p < ALPHA, and costs GUARD where its mean
    is higher with p < ALPHA (p >= ALPHA, or no test, is no cost).
    """
    from teachers.ablate.statistics import ALPHA

    try:
        metric, guard = spec.split(":")
    except ValueError:
        sys.exit(f"--keep-if-cuts {spec!r}: expected METRIC:GUARD")
    lacking = sorted({f"{v}-s{seed}" for v in (*variants, baseline) for seed, row in val[v].items()
                      if metric not in row or guard not in row})
    if lacking:
        sys.exit(f"--keep-if-cuts {spec!r}: val runs without {metric} or {guard}: {lacking}")

    eligible = []
    for variant in (v for v in variants if v != baseline):
        cut, cut_p = welch_difference(val, variant, baseline, metric)
        cost, cost_p = welch_difference(val, variant, baseline, guard)
        if cut < 0 and cut_p < ALPHA and not (cost > 0 and cost_p < ALPHA):
            eligible.append(variant)
    rule = (f"the lowest mean {select} among the variants that cut {metric} against {baseline} "
            f"on val (lower, Welch p < {ALPHA:g}) without costing {guard} (higher with "
            f"p < {ALPHA:g}); eligible: "
            f"{', '.join(sorted(eligible)) or f'no variant, so the baseline {baseline} stays'}")
    return eligible or [baseline], rule


def columns(*splits: dict[str, dict[int, dict[str, float]]]) -> tuple[str, ...]:
    """The metrics to show: :data:`METRICS`, the margin, and each optional one all runs have."""
    rows = [row for split in splits for runs in split.values() for row in runs.values()]
    return (*METRICS, "margin", *(k for k in OPTIONAL if all(k in row for row in rows)))


def table(split: dict[str, dict[int, dict[str, float]]], variants: Sequence[str],
          cols: Sequence[str]) -> list[str]:
    lines = ["| variant | seeds | " + " | ".join(cols) + " |", "|---|---|" + "---|" * len(cols)]
    for variant in variants:
        runs = split[variant]
        cells = []
        for col in cols:
            mean, std, _ = stats([runs[s][col] for s in sorted(runs)])
            cells.append(f"{mean:.3f} ± {std:.3f}")
        lines.append(f"| {variant} | {len(runs)} | " + " | ".join(cells) + " |")
    return lines


def merged_view(study: Path, borrowed: Sequence[str]) -> Path:
    """A temporary study directory of links: every run of ``study`` plus the borrowed ones.

    Each ``STUDY:VARIANT`` adds ``STUDY/runs/VARIANT-s*`` and ``STUDY/eval/*/VARIANT-s*``; a
    name that ``study`` already has is refused rather than shadowed.
    """
    import tempfile

    view = Path(tempfile.mkdtemp(prefix="summarize-"))
    sources: list[tuple[Path, str | None]] = [(study, None)]
    for spec in borrowed:
        other, _, variant = spec.rpartition(":")
        if not other or not variant:
            sys.exit(f"--with {spec!r}: expected STUDY:VARIANT")
        sources.append((Path(other), variant))
    for root, only in sources:
        pattern = "*" if only is None else f"{only}-s*"
        found = sorted(root.glob(f"runs/{pattern}")) + sorted(root.glob(f"eval/*/{pattern}"))
        if only is not None and not found:
            sys.exit(f"--with {root}:{only}: no runs/{pattern} or eval/*/{pattern} there")
        for path in found:
            link = view / path.relative_to(root)
            if link.exists():
                sys.exit(f"--with: {link.relative_to(view)} is in {study} already")
            link.parent.mkdir(parents=True, exist_ok=True)
            link.symlink_to(path.resolve())
    return view


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study", type=Path)
    parser.add_argument("--baseline", required=True, help="Variant the chosen one is judged "
                        "against (e.g. t5.0).")
    parser.add_argument("--select", default="brier_min_fde_6", choices=METRICS,
                        help="Val metric the variant is chosen by (lowest mean).")
    parser.add_argument("--min-seeds", type=int, default=3)
    parser.add_argument("--keep-cut", metavar="METRIC:FROM:TO:FRACTION",
                        help="Choose only among the variants that keep FRACTION of the val "
                        "cut in METRIC from FROM to TO.")
    parser.add_argument("--keep-if-cuts", metavar="METRIC:GUARD",
                        help="Choose only among the variants that cut METRIC against the "
                        "baseline on val (Welch p < 0.05) without costing GUARD (higher with "
                        "p < 0.05); the baseline where none does.")
    parser.add_argument("--variants", metavar="A,B,...",
                        help="Read only these variants (a study run in rounds: each round's "
                        "choice among its own variants).")
    parser.add_argument("--val-only", action="store_true",
                        help="Compare every variant with the baseline on val; read no test.")
    parser.add_argument("--with", dest="borrow", action="append", default=[],
                        metavar="STUDY:VARIANT", help="Also read VARIANT's runs and val/test "
                        "evaluations from the study directory STUDY (a baseline trained there "
                        "with the same command; repeatable).")
    args = parser.parse_args()
    named = f"{args.study}" + "".join(f" + {spec}" for spec in args.borrow)
    if args.borrow:
        args.study = merged_view(args.study, args.borrow)
    val = read_split(args.study, "val")
    test = {} if args.val_only else read_split(args.study, "test")
    if args.variants:
        keep = [v.strip() for v in args.variants.split(",") if v.strip()]
        missing = [v for v in keep if v not in val]
        if missing:
            sys.exit(f"{args.study}: --variants {missing} have no val runs")
        val = {v: val[v] for v in keep}
        test = {v: r for v, r in test.items() if v in keep}
    if args.baseline not in val:
        sys.exit(f"{args.study}: no val runs of the baseline {args.baseline!r}")
    short = {v: len(r) for v, r in val.items() if len(r) < args.min_seeds}
    if short:
        sys.exit(f"{args.study}: variants with fewer than {args.min_seeds} finished seeds on "
                 f"val: {short}")
    variants = sorted(val, key=lambda v: stats([r[args.select] for r in val[v].values()])[0])
    eligible, rule = variants, f"mean {args.select}"
    if args.keep_cut and args.keep_if_cuts:
        sys.exit("--keep-cut and --keep-if-cuts are two rules: give one")
    if args.keep_cut:
        eligible, rule = keep_cut(val, variants, args.keep_cut, args.select)
    if args.keep_if_cuts:
        eligible, rule = keep_if_cuts(val, variants, args.baseline, args.keep_if_cuts,
                                      args.select)
    chosen = eligible[0]
    print(f"Generated by `python bench/summarize_study.py {' '.join(sys.argv[1:])}` from the "
          f"finished runs' metrics.json (`teachers evaluate`); metres, MR a fraction, margin = "
          "brier-minFDE6 - minFDE6.\n")
    stale = stale_runs(args.study)
    if stale:
        keys = sorted({k for ks in stale.values() for k in ks})
        print(f"**Stale:** {len(stale)} of the runs were trained with a config that today's code "
              f"resolves differently (fields changed or added since: {', '.join(keys)}). The "
              "numbers below describe the code they were trained with, not today's; re-run the "
              "study (`teachers pipeline run FILE --force`) before drawing on them.\n")
        print(f"warning: {len(stale)} stale runs ({', '.join(keys)})", file=sys.stderr)
    print(f"## val ({named}): every variant, mean ± std over seeds\n")
    cols = columns(val, test)
    print("\n".join(table(val, variants, cols)))
    if args.keep_if_cuts:
        print(f"\n## val: each variant against the baseline {args.baseline} (mean difference, "
              "Welch two-sided p)\n")
        print("\n".join(welch_rows(val, variants, args.baseline, cols)))
        if args.val_only:
            print(f"\nKept on val by {rule}: **{chosen}**.")
    if args.val_only:
        if not args.keep_if_cuts:
            print(f"\nVal picks **{chosen}** (by {rule}).")
        for variant in (v for v in variants if v != args.baseline and not args.keep_if_cuts):
            print(f"\n{variant} against {args.baseline} on val:\n")
            print("\n".join(differences(val, variant, args.baseline, cols)))
        best = best_epochs(args.study, args.select)
        if best:
            print(f"\nBest epochs (1-based, the lowest val {args.select} of each run, seed "
                  "order; * = in the last fifth of the schedule, epoch > 0.8 x epochs):\n\n"
                  "| variant | best epoch / epochs | in the last fifth |\n|---|---|---|")
            for variant in variants:
                runs = best.get(variant, [])
                cells = ", ".join(f"{e}/{n}{'*' if in_last_fifth(e, n) else ''}"
                                  for e, n in runs)
                late = sum(in_last_fifth(e, n) for e, n in runs)
                print(f"| {variant} | {cells or '-'} | {late} of {len(runs)} |")
        rates = train_rates(args.study)
        if rates:
            print("\nTraining samples/s (timing.csv, mean over epochs; runs of one seed trained "
                  "side by side):\n\n| variant | runs | samples/s |\n|---|---|---|")
            for variant in sorted(v for v in rates if v in val):
                mean, std, _ = stats(rates[variant])
                print(f"| {variant} | {len(rates[variant])} | {mean:.1f} ± {std:.1f} |")
        return 0
    print(f"\nChosen on val by {rule}: **{chosen}**.\n")
    shown = [chosen] if chosen == args.baseline else [chosen, args.baseline]
    missing = [v for v in shown if set(test.get(v, {})) != set(val[v])]
    if missing:
        sys.exit(f"{args.study}: test runs missing for {missing}")
    print(f"## test: the variant chosen on val against the baseline {args.baseline}\n")
    print("\n".join(table(test, shown, cols)))
    if chosen != args.baseline:
        print()
        print("\n".join(differences(test, chosen, args.baseline, cols)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
