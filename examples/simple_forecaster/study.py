"""The study: the simple forecaster over seeds, without and with teacher targets, on test.

Each run picks its epoch on val (``brier_min_fde_6``) and is evaluated on test once. The
table gives mean ± std over seeds per variant and the difference (with - without) ± its
standard error ``sqrt(se_a^2 + se_b^2)`` (``se = std / sqrt(n)``); a difference holds only
beyond twice that, otherwise it is "within noise".

    python -m examples.simple_forecaster.study --out runs/examples/simple-forecaster/study

A finished run (its ``result.json`` with the same config) is kept, so an interrupted study
continues where it stopped.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from examples.simple_forecaster.train import TrainConfig, config_record, targets_digest, train_run

METRICS = (("min_ade_6", "minADE6"), ("min_fde_6", "minFDE6"), ("min_fde_1", "minFDE1"),
           ("mr_6", "MR6"), ("brier_min_fde_6", "brier-minFDE6"))


def compare(without: list[float], with_targets: list[float]) -> dict[str, float | str]:
    """Means, stds and the difference ``with - without`` with its verdict (lower is better).

    Returns:
        ``mean_a``, ``std_a``, ``mean_b``, ``std_b``, ``diff``, ``se_diff`` and ``verdict``:
        ``"better"`` / ``"worse"`` where ``|diff| > 2 se_diff``, else ``"within noise"``.
    """
    a, b = np.asarray(without, float), np.asarray(with_targets, float)
    std_a = float(a.std(ddof=1)) if len(a) > 1 else math.nan
    std_b = float(b.std(ddof=1)) if len(b) > 1 else math.nan
    diff = float(b.mean() - a.mean())
    se_diff = math.sqrt(std_a ** 2 / len(a) + std_b ** 2 / len(b))
    verdict = "within noise"
    if math.isfinite(se_diff) and abs(diff) > 2 * se_diff:
        verdict = "better" if diff < 0 else "worse"
    return {"mean_a": float(a.mean()), "std_a": std_a, "mean_b": float(b.mean()),
            "std_b": std_b, "diff": diff, "se_diff": se_diff, "verdict": verdict}


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=True
                              ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return f"load average {os.getloadavg()}"


def run_or_reuse(cfg: TrainConfig) -> dict[str, Any]:
    """The run's result: read back if finished with the same config, else trained now."""
    assert cfg.out is not None
    done = cfg.out / "result.json"
    want = config_record(cfg)
    if done.is_file():
        result = json.loads(done.read_text())
        if result.get("config") == want and \
                result.get("targets_manifest_sha256") == targets_digest(cfg.targets):
            return dict(result)
    return train_run(cfg)


def variant_name(weight: float | None) -> str:
    """A variant's label: ``without`` (no targets) or ``with targets`` at a teacher weight."""
    if weight is None:
        return "without"
    return "with targets" if weight == 1.0 else f"with targets, weight {weight:g}"


def choose_on_val(runs: list[dict[str, Any]], variants: list[str],
                  metric: str = "brier_min_fde_6") -> str:
    """The variant with the lowest mean val ``metric`` over its seeds (ties: the first)."""
    means = {v: float(np.mean([r["val"][metric] for r in runs if r["variant"] == v]))
             for v in variants}
    return min(variants, key=lambda v: means[v])


def _table(runs: list[dict[str, Any]], variants: list[str], split: str,
           timing: bool) -> list[str]:
    lines = ["| variant | " + " | ".join(label for _, label in METRICS)
             + (" | best epochs | wall s/run |" if timing else " |"),
             "|---|" + "---|" * (len(METRICS) + (2 if timing else 0))]
    for variant in variants:
        rows = [r for r in runs if r["variant"] == variant]
        cells = []
        for key, _ in METRICS:
            values = np.array([r[split][key] for r in rows])
            std = values.std(ddof=1) if len(values) > 1 else 0.0
            cells.append(f"{values.mean():.3f} ± {std:.3f}")
        extra = ""
        if timing:
            epochs = ", ".join(str(r["best_epoch"]) for r in rows)
            extra = f" | {epochs} | {np.mean([r['wall_s'] for r in rows]):.0f}"
        lines.append(f"| {variant} | " + " | ".join(cells) + extra + " |")
    return lines


def markdown(summary: dict[str, Any]) -> str:
    """The study as Markdown: val for every variant, then test for the chosen one."""
    runs = summary["runs"]
    seeds = summary["seeds"]
    variants = summary["variants"]
    chosen = summary["chosen"]
    lines: list[str] = []
    if len(variants) > 2:
        lines += [f"Val split (`{summary['val']}`), mean ± std over seeds {seeds}, every "
                  "variant; the teacher weight is chosen here by mean "
                  f"{summary['select_metric']}: **{chosen}**.", "",
                  *_table(runs, variants, "val", False), ""]
    lines += [
        f"Test split (`{summary['test']}`, {summary['num_test']} windows), mean ± std over "
        f"seeds {seeds}; every epoch chosen on val (`{summary['val']}`) by "
        f"{summary['select_metric']}. Lower is better.",
        "",
        *_table(runs, ["without", chosen], "test", True),
    ]
    comparison = summary["comparison"]
    cells = []
    for key, _ in METRICS:
        c = comparison[key]
        rel = 100.0 * c["diff"] / c["mean_a"]
        cells.append(f"{c['diff']:+.3f} ± {c['se_diff']:.3f} ({rel:+.1f}%): **{c['verdict']}**")
    lines.append(f"| {chosen} − without (± se) | " + " | ".join(cells) + " | | |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    """Run every (variant, seed), then write ``results.json`` and ``results.md``."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    root = Path("runs/ablate-ngsim")
    p.add_argument("--train", type=Path, default=root / "data/train-full")
    p.add_argument("--val", type=Path, default=root / "data/val-full")
    p.add_argument("--test", type=Path, default=root / "data/test-full")
    p.add_argument("--targets", type=Path, default=root / "targets/train-N10-J6")
    p.add_argument("--seeds", default="0,1,2,3,4")
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--teacher-weights", default="1",
                   help="Teacher weights of the with-targets variants; with more than one, "
                        "the one with the lowest mean val brier-minFDE6 is read on test")
    p.add_argument("--out", type=Path, default=Path("runs/examples/simple-forecaster/study"))
    p.add_argument("--cache-dir", type=Path, default=Path("runs/examples/simple-forecaster/cache"))
    p.add_argument("--cv-offsets", action=argparse.BooleanOptionalAction, default=True,
                   help="trajectories as offsets from the constant-velocity path "
                        "(--no-cv-offsets: from the origin, as before 2026-12-24)")
    a = p.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    weights = [float(w) for w in a.teacher_weights.split(",")]
    started, load_start = time.time(), _uptime()
    runs: list[dict[str, Any]] = []
    for seed in seeds:
        for weight in [None, *weights]:
            variant = variant_name(weight)
            name = "without" if weight is None else "with-targets" if weight == 1.0 else \
                f"with-targets-w{weight:g}"
            cfg = TrainConfig(train=a.train, val=a.val, test=a.test,
                              targets=a.targets if weight is not None else None,
                              out=a.out / f"{name}-s{seed}", cache_dir=a.cache_dir, seed=seed,
                              epochs=a.epochs,
                              teacher_weight=1.0 if weight is None else weight,
                              cv_offsets=a.cv_offsets)
            result = run_or_reuse(cfg)
            print(f"{name}-s{seed}: best epoch {result['best_epoch']}, val brier-minFDE6 "
                  f"{result['val']['brier_min_fde_6']:.3f}"
                  + ("" if len(weights) > 1 else ", test " + ", ".join(
                      f"{label} {result['test'][key]:.3f}" for key, label in METRICS))
                  + f" ({result['wall_s']:.0f} s)", flush=True)
            runs.append({"variant": variant, "seed": seed, "best_epoch": result["best_epoch"],
                         "val": result["val"], "test": result["test"],
                         "wall_s": result["wall_s"], "dir": str(cfg.out)})
    with_targets = [variant_name(w) for w in weights]
    chosen = choose_on_val(runs, with_targets) if len(weights) > 1 else with_targets[0]
    comparison = {key: compare([r["test"][key] for r in runs if r["variant"] == "without"],
                               [r["test"][key] for r in runs if r["variant"] == chosen])
                  for key, _ in METRICS}
    summary: dict[str, Any] = {
        "command": " ".join([Path(sys.executable).name, "-m", "examples.simple_forecaster.study",
                             *(argv if argv is not None else sys.argv[1:])]),
        "train": str(a.train), "val": str(a.val), "test": str(a.test),
        "targets": str(a.targets), "seeds": seeds, "epochs": a.epochs,
        "select_metric": "brier_min_fde_6", "variants": ["without", *with_targets],
        "chosen": chosen,
        "num_test": runs[0]["test"]["num_scenarios"],
        "uptime_start": load_start, "uptime_end": _uptime(),
        "wall_s": time.time() - started, "runs": runs, "comparison": comparison,
    }
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "results.json").write_text(json.dumps(summary, indent=2) + "\n")
    table = markdown(summary)
    (a.out / "results.md").write_text(table)
    print(table)
    print(f"uptime at start: {load_start}\nuptime at end:   {summary['uptime_end']}")


if __name__ == "__main__":
    main()
