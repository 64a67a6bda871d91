r"""What the study's store cache saves per run: a run's evaluation and its training stores.

Every run of ``teachers ablate`` reads and cuts the same shard sets: its training store (train
and val) and, to evaluate it, val, the report split and the report split shifted by
s = 1..max_shift. The study's jobs keep them in the pipeline worker's memory
(:mod:`teachers.data.view.store_cache`); this times one run's share of that work with the
cache off (what every run paid before) and on, after a first run filled it (what every later
run of the same worker pays), in one process, and checks that both give the same result.

    .venv/bin/python bench/bench_store_cache.py --train runs/ablate-ngsim/data/train-full \
        --val runs/ablate-ngsim/data/val-full --test runs/ablate-ngsim/data/test-full

It trains a one-epoch model of ``--config`` first (default: the NGSIM study's goal +
refinement config) to have a checkpoint to evaluate; ``--max-shift`` as the study's (5).
Then a third row: ``teachers predict`` of one member on ``--train``, as the study's
``ensemble-predict-*`` stages run it (one member per command), alone (cache off) and after
another member's command filled the cache with the shards' features (two one-epoch members
of the same config; same bytes checked).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from teachers.ablate.jobs import _evaluate_model  # noqa: E402
from teachers.data.view import store_cache  # noqa: E402
from teachers.train.config import load_train_config  # noqa: E402
from teachers.train.loop import load_stores, train  # noqa: E402


def timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    """``(seconds, fn())``."""
    started = time.perf_counter()
    value = fn()
    return time.perf_counter() - started, value


def same_result(a: Any, b: Any) -> bool:
    """An evaluation's JSON, or the stores of ``load_stores``, equal value for value."""
    if isinstance(a, dict):
        return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    return all(x.scenario_ids == y.scenario_ids and x.arrays.keys() == y.arrays.keys()
               and all(np.array_equal(x.arrays[k], y.arrays[k]) for k in x.arrays)
               for x, y in zip(a, b, strict=True) if x is not None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--train", type=Path, required=True)
    parser.add_argument("--val", type=Path, required=True)
    parser.add_argument("--test", type=Path, required=True)
    parser.add_argument("--config", type=Path,
                        default=REPO / "pipelines" / "studies" / "ngsim-e24-goal-ref.yaml")
    parser.add_argument("--max-shift", type=int, default=5)
    args = parser.parse_args()
    os.environ["TEACHERS_NO_PROGRESS"] = "1"
    torch.set_num_threads(1)
    overrides = [f"data.train={args.train}", f"data.val={args.val}", "optim.epochs=1",
                 "num_threads=1"]
    cfg = load_train_config(args.config, overrides)
    splits = [("val", str(args.val), 0), ("test", str(args.test), 0)]
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        train(cfg, run)
        checkpoint = run / "best.pt"
        rows = []
        for what, work in (("training stores (train + val)", lambda: load_stores(cfg)),
                           (f"evaluation (val, test, test at s = 1..{args.max_shift})",
                            lambda: _evaluate_model(checkpoint, splits, args.max_shift, 0,
                                                    "val"))):
            store_cache.enable(False)
            off_s, off = timed(work)
            store_cache.enable()
            fill_s, _ = timed(work)
            on_s, on = timed(work)
            store_cache.enable(False)
            rows.append((what, off_s, fill_s, on_s, same_result(off, on)))
        rows.append(_predict_row(args.config, overrides, cfg.optim.lr, args.train, Path(tmp)))
    print(f"load average {os.getloadavg()[0]:.2f}; 1 torch thread")
    print(f"{'work of one run':52s} {'cache off s':>11s} {'fill s':>8s} {'hit s':>8s} "
          f"{'hit / off':>9s}  same")
    for what, off_s, fill_s, on_s, same in rows:
        print(f"{what:52s} {off_s:11.2f} {fill_s:8.2f} {on_s:8.2f} {on_s / off_s:8.2f}x  "
              f"{'yes' if same else 'NO'}")


def _predict_row(config: Path, overrides: list[str], lr: float, shards: Path, tmp: Path,
                 ) -> tuple[str, float, float, float, bool]:
    """``teachers predict`` of the second member: cache off, and after the first member's."""
    from teachers.ensemble.members import grid_members, load_base_values, train_ensemble
    from teachers.ensemble.predict import predict_ensemble
    from teachers.parallel import Backend, ParallelConfig

    serial = ParallelConfig(Backend.SERIAL)
    base = load_base_values(config, overrides)
    members = grid_members(base, [0, 1], [lr])
    train_ensemble(members, tmp / "ENS", serial)
    ids = [m.member_id for m in members]

    def predict(member: str, out: str) -> Any:
        predict_ensemble(tmp / "ENS", shards, tmp / out, members=[member], parallel=serial)
        return {p.name: p.read_bytes() for p in sorted((tmp / out / member).glob("*.parquet"))}

    store_cache.enable(False)
    off_s, off = timed(lambda: predict(ids[1], "PRED-OFF"))
    store_cache.enable()
    fill_s, _ = timed(lambda: predict(ids[0], "PRED-ON"))
    on_s, on = timed(lambda: predict(ids[1], "PRED-ON"))
    store_cache.enable(False)
    return (f"predict one member of {len(ids)} on train", off_s, fill_s, on_s, off == on)


if __name__ == "__main__":
    main()
