"""Ensemble training cost against N: separate member jobs vs one batched model, same run.

N members of the NGSIM ablation config (``pipelines/ablations/ngsim.yaml``: its ``base`` plus
the ensemble's overrides, the seed x lr grid seeds 0-4 x lr 2e-3, 1e-3) are trained twice for
every N in --members: as today's separate path (one job per member, each building its own
features: ``train_ensemble(..., batched=False)``) and batched (one process, one feature store,
one vmapped forward: the default). Both through :func:`teachers.ensemble.members.train_ensemble`
on the serial backend (``--jobs J`` for loky). It prints wall seconds and the ratio to one
member alone (the mean of the two N=1 runs, which take the same path), the same at another
model width, and the members' best val minFDE6 (mean +- std over members) of both paths at
the largest N.

    .venv/bin/python bench/bench_ensemble_train.py [--train DIR --val DIR] [--epochs 1]
        [--train-scenarios 320] [--val-scenarios 160] [--members 1,2,5,10] [--widths 32,64]
        [--device cpu|cuda] [--set model.backbone=mlp --set model.motion_input=velocity]

``--device cuda`` trains every member there (``TrainConfig.device``; ``cuda`` spreads members
or batched groups over the visible GPUs round robin).

Without --train/--val it imports 20 NGSIM CommonRoad files (every 7th of
../shared/data/ngsim-commonroad, alternately into train and val) first.
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from teachers.ensemble.members import MemberSummary, grid_members, train_ensemble
from teachers.parallel import Backend, ParallelConfig

ROOT = Path(__file__).resolve().parents[1]
ABLATION = ROOT / "pipelines/ablations/ngsim.yaml"
NGSIM = ROOT.parent / "shared/data/ngsim-commonroad"


def import_ngsim(out: Path, count: int) -> tuple[Path, Path]:
    """Import ``count`` NGSIM files (every 7th), alternately into train and val shard sets."""
    files = sorted(NGSIM.glob("*.xml"))[::7][:count]
    teachers = str(Path(sys.executable).parent / "teachers")
    for name, part in (("train", files[0::2]), ("val", files[1::2])):
        subprocess.run([teachers, "data", "import", "commonroad", *map(str, part), "--out",
                        str(out / name), "--workers", "2"], check=True,
                       env={**os.environ, "TEACHERS_NO_PROGRESS": "1"}, stdout=subprocess.DEVNULL)
    return out / "train", out / "val"


def base_values(args: argparse.Namespace, hidden_dim: int) -> dict[str, Any]:
    """The ablation's member config, sized by the command line."""
    ablation = yaml.safe_load(ABLATION.read_text())
    values = copy.deepcopy(ablation["base"])
    for key, value in ablation["ensemble"]["overrides"].items():
        section, leaf = key.split(".")
        values.setdefault(section, {})[leaf] = value
    values["model"]["hidden_dim"] = hidden_dim
    for item in args.set:
        key, sep, raw = item.partition("=")
        section, _, leaf = key.partition(".")
        if not sep or not leaf:
            sys.exit(f"--set {item!r}: expected SECTION.KEY=VALUE")
        values.setdefault(section, {})[leaf] = yaml.safe_load(raw)
    values["device"] = args.device
    values["optim"]["epochs"] = args.epochs
    values["data"] = {"train": str(args.train.resolve()), "val": str(args.val.resolve()),
                      "max_train_scenarios": args.train_scenarios,
                      "max_val_scenarios": args.val_scenarios}
    return values


def run(values: dict[str, Any], count: int, out: Path, batched: bool,
        parallel: ParallelConfig) -> tuple[float, list[MemberSummary]]:
    """Train the first ``count`` members of the ablation grid; wall seconds and summaries."""
    ablation = yaml.safe_load(ABLATION.read_text())["ensemble"]
    members = grid_members(values, ablation["seeds"], ablation["lrs"], count)
    started = time.perf_counter()
    summaries = train_ensemble(members, out, parallel, batched=batched)
    return time.perf_counter() - started, summaries


def spread(summaries: list[MemberSummary]) -> str:
    """Mean +- standard deviation of the members' best val minFDE6."""
    values = [s.best_val_min_fde_6 for s in summaries if not math.isnan(s.best_val_min_fde_6)]
    if len(values) < 2:
        return f"{values[0]:.4f}" if values else "-"
    return f"{statistics.mean(values):.4f} +- {statistics.stdev(values):.4f}"


def largest_gap(separate: list[MemberSummary], batched: list[MemberSummary]) -> float:
    """Largest |batched - separate| best val minFDE6 of one member, metres."""
    return max(abs(a.best_val_min_fde_6 - b.best_val_min_fde_6)
               for a, b in zip(separate, batched, strict=True))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--train", type=Path)
    parser.add_argument("--val", type=Path)
    parser.add_argument("--files", type=int, default=20, help="NGSIM files to import")
    parser.add_argument("--epochs", type=int, default=1)
    parser.add_argument("--train-scenarios", type=int, default=320)
    parser.add_argument("--val-scenarios", type=int, default=160)
    parser.add_argument("--members", default="1,2,5,10")
    parser.add_argument("--widths", default="32,64", help="hidden_dim: first is the curve's")
    parser.add_argument("--jobs", type=int, default=1, help="loky jobs (1: serial backend)")
    parser.add_argument("--workdir", type=Path)
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (every member)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="Override the member config (e.g. model.backbone=mlp; repeatable).")
    args = parser.parse_args()
    os.environ["TEACHERS_NO_PROGRESS"] = "1"
    work = args.workdir or Path(tempfile.mkdtemp(prefix="bench-ensemble-"))
    if args.train is None or args.val is None:
        args.train, args.val = import_ngsim(work / "data", args.files)
    counts = [int(n) for n in args.members.split(",")]
    widths = [int(w) for w in args.widths.split(",")]
    parallel = ParallelConfig(Backend.SERIAL) if args.jobs == 1 else \
        ParallelConfig(Backend.LOKY, n_jobs=args.jobs)
    load = os.getloadavg()
    print(f"NGSIM {args.train} / {args.val}: {args.train_scenarios} train / "
          f"{args.val_scenarios} val scenarios, {args.epochs} epoch(s), "
          f"{base_values(args, widths[0])['model'].get('backbone', 'tpcn')} "
          f"{' '.join(args.set)}, "
          f"{'serial' if args.jobs == 1 else f'loky x{args.jobs}'}, 1 torch thread per job, "
          f"device {args.device}; "
          f"load average before {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on "
          f"{os.cpu_count()} cores", flush=True)
    # Warm-up (imports, file cache), so that the first row is not the one that pays for it.
    run(base_values(args, widths[0]), 1, work / "warm-up", False, parallel)
    rows: list[tuple[int, int, float, float]] = []
    last: dict[int, tuple[list[MemberSummary], list[MemberSummary]]] = {}
    plan = [(widths[0], n) for n in counts] + [(w, n) for w in widths[1:]
                                               for n in (counts[0], counts[-1])]
    for width, count in plan:
        values = base_values(args, width)
        tag = f"h{width}-n{count}"
        separate_s, separate = run(values, count, work / f"sep-{tag}", False, parallel)
        batched_s, batched = run(values, count, work / f"bat-{tag}", True, parallel)
        rows.append((width, count, separate_s, batched_s))
        last[width] = (separate, batched)
        print(f"  hidden {width} N={count}: separate {separate_s:.1f} s, batched "
              f"{batched_s:.1f} s", flush=True)
    print()
    print(f"{'hidden':>6} {'N':>3} {'separate s':>11} {'batched s':>10} "
          f"{'separate / one':>15} {'batched / one':>14}")
    for width, count, separate_s, batched_s in rows:
        # One member alone takes the same path either way (a lone fresh member trains as a
        # separate job): both N=1 runs measure it, their mean is the baseline.
        one = next((s + b) / 2 for w, n, s, b in rows if w == width and n == counts[0]) / \
            counts[0]
        print(f"{width:>6} {count:>3} {separate_s:>11.1f} {batched_s:>10.1f} "
              f"{separate_s / one:>14.2f}x {batched_s / one:>13.2f}x")
    print()
    for width, (separate, batched) in last.items():
        print(f"hidden {width}, N={len(separate)}: best val minFDE6 (m, mean +- std over "
              f"members) separate {spread(separate)}, batched {spread(batched)}; largest "
              f"|batched - separate| of one member {largest_gap(separate, batched):.2g} m")
    load = os.getloadavg()
    print(f"load average after {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; runs in {work}")


if __name__ == "__main__":
    main()
