r"""Self-distillation: the simple forecaster taught by an ensemble of itself.

The product's path for a model that is not MISC, with the model as its own teacher:

1. train ``N`` members (seeds x learning rates) on train, without targets;
2. dump each member's forecasts of the train split (``predict.dump_predictions``, the plain
   layout) and import each as a member (``teachers predictions import --format plain``);
3. cluster them into ``J`` targets per train scenario (``teachers cluster --J 6``);
4. train students with those targets, and baselines without (the same seeds and recipe: the
   members of the students' learning rate are those baselines, so none is trained twice);
5. score both on val and test, with Welch's test of student against baseline over the seeds
   (``teachers.ablate.statistics``), next to the ensemble itself (its ``J`` targets of the
   val and test scenarios as a ``J``-mode forecast) and constant velocity (both by
   ``teachers evaluate --baseline cv --targets``).

Every epoch is chosen on val (``brier_min_fde_6``); test is read once per run.

    python -m examples.simple_forecaster.self_distill \
        --out runs/examples/simple-forecaster/self-distill-cv

Every step is kept when finished (a run's ``result.json`` of the same config and targets, a
dump of the same checkpoint and shards, an import or a target set of the same inputs, an
evaluation of the same shards and targets), so an interrupted study continues where it stopped.
Layout under ``--out``::

    members/s{seed}-lr{lr}/   the members (runs of examples.simple_forecaster.train)
    baselines/s{seed}/        baselines, only for student seeds no member has at the student lr
    students/s{seed}/         students, trained with targets/train
    dumps/{split}/{member}.parquet, pred/{split}/{member}/, targets/{split}/
    eval/{split}/             teachers evaluate: constant velocity, its fan, the ensemble
    results.json, results.md
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from examples.simple_forecaster.predict import FRAMES, dump_predictions
from examples.simple_forecaster.study import METRICS, run_or_reuse
from examples.simple_forecaster.train import TrainConfig
from teachers.ablate.statistics import (
    format_p,
    mean_std,
    relative_change_pct,
    side_of,
    welch_test,
)
from teachers.cluster.config import ClusterConfig
from teachers.cluster.stage import cluster_targets
from teachers.data.formats.shards import atomic_write_bytes, atomic_write_json, set_digest
from teachers.data.tools.import_predictions import ImportFormat, import_predictions
from teachers.errors import ConfigError, InvalidValueError

SPLITS = ("train", "val", "test")
#: Row names of the evaluation tables (the first two are ``teachers evaluate``'s).
CV_ROWS = ("constant velocity", "constant-velocity fan")
ENSEMBLE_ROW = "own ensemble (targets as forecast)"
BASELINE, STUDENT = "baseline (no targets)", "student (own-ensemble targets)"


@dataclass(frozen=True)
class SelfDistillConfig:
    """One self-distillation study.

    Attributes:
        train: Scenario shard set the members and students train on (and the targets are of).
        val: Scenario shard set that picks every epoch (and the constant-velocity fan).
        test: Scenario shard set each chosen epoch is evaluated on once.
        out: Study directory (layout in the module docstring).
        cache_dir: Where ``data.load_inputs`` caches built inputs, or None.
        member_seeds: Seeds of the members.
        member_lrs: Learning rates of the members; the ensemble is seeds x lrs.
        student_seeds: Seeds of the students and of the baselines.
        student_lr: Learning rate of the students and baselines.
        num_targets: ``J``, targets per scenario.
        teacher_weight: Factor on the teacher terms of the students' loss (1: the paper's).
        epochs: Epochs of every run.
        batch_size: Batch size of every run.
        hidden_dim: Width of every model.
        cv_offsets: Every model's trajectories are offsets from the constant-velocity path
            (the default since 2026-12-24, chosen on NGSIM val).
        frame: Frame of the dumps (``world`` or ``focal``; the targets do not depend on it).
        ensemble_splits: Splits on which the ensemble and constant velocity are evaluated.
        cluster_seed: Seed of the k-means seeding.
    """

    train: Path
    val: Path
    test: Path
    out: Path
    cache_dir: Path | None = None
    member_seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    member_lrs: tuple[float, ...] = (2e-3, 1e-3)
    student_seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    student_lr: float = 2e-3
    num_targets: int = 6
    teacher_weight: float = 1.0
    epochs: int = 20
    batch_size: int = 64
    hidden_dim: int = 128
    cv_offsets: bool = True
    frame: str = "world"
    ensemble_splits: tuple[str, ...] = field(default=("val", "test"))
    cluster_seed: int = 0

    def __post_init__(self) -> None:
        if not self.member_seeds or not self.member_lrs or not self.student_seeds:
            raise ConfigError("member_seeds, member_lrs and student_seeds need one value each "
                              "at least")
        for name in ("member_seeds", "member_lrs", "student_seeds"):
            values = getattr(self, name)
            if len(set(values)) != len(values):
                raise ConfigError(f"{name}={values}: a value is given twice")
        if self.frame not in FRAMES:
            raise ConfigError(f"frame={self.frame!r}: expected one of {list(FRAMES)}")
        unknown = [s for s in self.ensemble_splits if s not in SPLITS]
        if unknown:
            raise ConfigError(f"ensemble_splits={self.ensemble_splits}: expected splits of "
                              f"{list(SPLITS)}")
        if self.num_targets < 1 or self.teacher_weight < 0:
            raise ConfigError("num_targets must be >= 1 and teacher_weight >= 0")

    def shards(self, split: str) -> Path:
        """The scenario shard set of ``split``."""
        return {"train": self.train, "val": self.val, "test": self.test}[split]

    def run_config(self, out: Path, seed: int, lr: float, targets: Path | None = None
                   ) -> TrainConfig:
        """One run of the study's recipe (a member or baseline without ``targets``)."""
        return TrainConfig(train=self.train, val=self.val, test=self.test, targets=targets,
                           out=out, cache_dir=self.cache_dir, seed=seed, epochs=self.epochs,
                           batch_size=self.batch_size, lr=lr,
                           teacher_weight=self.teacher_weight if targets else 1.0,
                           hidden_dim=self.hidden_dim, cv_offsets=self.cv_offsets)


def member_name(seed: int, lr: float) -> str:
    """``s0-lr0.002``: a member's directory and member id."""
    return f"s{seed}-lr{lr:g}"


def compare_seeds(student: list[float], baseline: list[float]) -> dict[str, Any]:
    """Student against baseline on one metric over seeds (lower is better).

    Args:
        student: ``[n_s]`` the metric of every student seed.
        baseline: ``[n_b]`` the metric of every baseline seed.

    Returns:
        Means, sample standard deviations and counts of both sides, ``diff`` (student -
        baseline), ``change_pct`` (relative to the baseline), Welch's two-sided ``p`` and its
        ``dof`` (NaN with fewer than two seeds a side or no spread) and the ``verdict``
        (``better`` / ``worse`` at p < 0.05, else ``within noise``).
    """
    m_s, sd_s, n_s = mean_std(student)
    m_b, sd_b, n_b = mean_std(baseline)
    p, dof = welch_test(student, baseline)
    change = relative_change_pct(m_s, m_b)
    return {"student_mean": m_s, "student_sd": sd_s, "n_student": n_s, "baseline_mean": m_b,
            "baseline_sd": sd_b, "n_baseline": n_b, "diff": m_s - m_b, "change_pct": change,
            "p": p, "dof": dof, "verdict": side_of(change, p)}


def _row(result: dict[str, Any], variant: str, seed: int, lr: float, run_dir: Path
         ) -> dict[str, Any]:
    return {"variant": variant, "seed": seed, "lr": lr, "best_epoch": result["best_epoch"],
            "val": result["val"], "test": result["test"], "wall_s": result["wall_s"],
            "dir": str(run_dir)}


def ensemble_targets(cfg: SelfDistillConfig, split: str, members: list[str]) -> Path:
    """The members' forecasts of ``split``, imported and clustered into ``J`` targets.

    Raises:
        InvalidValueError: ``pred/{split}`` holds a member that is not one of ``members``
            (from another member grid in the same ``out``), which cluster would pool.
    """
    shards = cfg.shards(split)
    pred_dir = cfg.out / "pred" / split
    for name in members:
        dump = cfg.out / "dumps" / split / f"{name}.parquet"
        dump_predictions(cfg.out / "members" / name, shards, dump, cfg.frame, cfg.cache_dir)
        import_predictions(dump, ImportFormat.PLAIN, shards, pred_dir, name, overwrite=True)
    extra = sorted(p.name for p in pred_dir.iterdir()
                   if p.is_dir() and not p.name.startswith(".") and p.name not in members)
    if extra:
        raise InvalidValueError(f"{pred_dir}: holds members {extra} that are not of this "
                                f"study's grid {members}; remove them or choose another --out")
    targets = cfg.out / "targets" / split
    cluster_targets(pred_dir, targets, ClusterConfig(num_targets=cfg.num_targets,
                                                     seed=cfg.cluster_seed), overwrite=True)
    return targets


def evaluate_split(cfg: SelfDistillConfig, split: str, targets: Path) -> dict[str, Any]:
    """``teachers evaluate --baseline cv --baseline-val VAL --targets TARGETS`` on ``split``.

    Kept where ``eval/{split}`` holds a report of the same shards and targets.

    Returns:
        The report's ``metrics.json`` (``rows``: constant velocity, its fan chosen on val,
        the ensemble).
    """
    from teachers.evaluate import evaluate_checkpoints

    out = cfg.out / "eval" / split
    key = {"shards": set_digest(cfg.shards(split)), "val": set_digest(cfg.val),
           "targets": set_digest(targets)}
    done = out / "key.json"
    if done.is_file() and (out / "metrics.json").is_file() and \
            json.loads(done.read_text()) == key:
        return dict(json.loads((out / "metrics.json").read_text()))
    evaluate_checkpoints([], cfg.shards(split), out, max_shift=0, targets=[targets],
                         names=[ENSEMBLE_ROW], baseline=True, baseline_val=cfg.val)
    atomic_write_json(done, key)
    return dict(json.loads((out / "metrics.json").read_text()))


def run_study(cfg: SelfDistillConfig, command: str = "") -> dict[str, Any]:
    """Every step of the module docstring; writes ``results.json`` and ``results.md``.

    Returns:
        The summary written to ``results.json``.
    """
    started, load_start = time.time(), os.getloadavg()
    members: list[dict[str, Any]] = []
    names: list[str] = []
    by_seed_lr: dict[tuple[int, float], dict[str, Any]] = {}
    for lr in cfg.member_lrs:
        for seed in cfg.member_seeds:
            name = member_name(seed, lr)
            run_dir = cfg.out / "members" / name
            result = run_or_reuse(cfg.run_config(run_dir, seed, lr))
            _log(f"member {name}", result)
            row = {"name": name, **_row(result, "member", seed, lr, run_dir)}
            members.append(row)
            names.append(name)
            by_seed_lr[(seed, lr)] = row
    targets = {"train": ensemble_targets(cfg, "train", names)}
    runs: list[dict[str, Any]] = []
    for seed in cfg.student_seeds:
        if (seed, cfg.student_lr) in by_seed_lr:
            runs.append({**by_seed_lr[(seed, cfg.student_lr)], "variant": BASELINE})
        else:
            run_dir = cfg.out / "baselines" / f"s{seed}"
            result = run_or_reuse(cfg.run_config(run_dir, seed, cfg.student_lr))
            _log(f"baseline s{seed}", result)
            runs.append(_row(result, BASELINE, seed, cfg.student_lr, run_dir))
        run_dir = cfg.out / "students" / f"s{seed}"
        result = run_or_reuse(cfg.run_config(run_dir, seed, cfg.student_lr, targets["train"]))
        _log(f"student s{seed}", result)
        runs.append(_row(result, STUDENT, seed, cfg.student_lr, run_dir))
    comparison = {split: {key: compare_seeds(
        [r[split][key] for r in runs if r["variant"] == STUDENT],
        [r[split][key] for r in runs if r["variant"] == BASELINE]) for key, _ in METRICS}
        for split in ("val", "test")}
    evaluation: dict[str, Any] = {}
    for split in cfg.ensemble_splits:
        if split not in targets:
            targets[split] = ensemble_targets(cfg, split, names)
        report = evaluate_split(cfg, split, targets[split])
        evaluation[split] = {"num_scenarios": report["num_scenarios"], "rows": report["rows"],
                             "baseline": report.get("baseline", {})}
    summary: dict[str, Any] = {
        "command": command,
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()},
        "num_members": len(members), "members": members,
        "targets": {split: str(path) for split, path in targets.items()},
        "select_metric": "brier_min_fde_6",
        "num_windows": {"val": int(runs[0]["val"]["num_scenarios"]),
                        "test": int(runs[0]["test"]["num_scenarios"])},
        "runs": runs, "comparison": comparison, "evaluation": evaluation,
        "load_average_start": list(load_start), "load_average_end": list(os.getloadavg()),
        "wall_s": time.time() - started,
    }
    cfg.out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(cfg.out / "results.json", summary)
    atomic_write_bytes(cfg.out / "results.md", markdown(summary).encode())
    return summary


def _log(name: str, result: dict[str, Any]) -> None:
    print(f"{name}: best epoch {result['best_epoch']}, val brier-minFDE6 "
          f"{result['val']['brier_min_fde_6']:.3f}, test minFDE6 "
          f"{result['test']['min_fde_6']:.3f} ({result['wall_s']:.0f} s)", flush=True)


def _cell(values: list[float]) -> str:
    mean, sd, _ = mean_std(values)
    return f"{mean:.3f} ± {sd:.3f}"


def markdown(summary: dict[str, Any]) -> str:
    """The study as Markdown: students against baselines per split, then the details.

    The details: the per-seed rows, the members, and the ensemble next to constant velocity.
    """
    cfg, runs = summary["config"], summary["runs"]
    seeds = cfg["student_seeds"]
    labels = [label for _, label in METRICS]
    lines: list[str] = []
    for split in ("val", "test"):
        note = ("every epoch was chosen on this split, so these numbers flatter every run"
                if split == "val" else "each run's val-chosen epoch, read once")
        lines += [f"{split.capitalize()} split (`{cfg[split]}`, "
                  f"{summary['num_windows'][split]} windows), mean ± sd over seeds {seeds} "
                  f"({note}). Student: the MLP trained with the J = {cfg['num_targets']} "
                  f"targets of its own {summary['num_members']}-member ensemble at teacher "
                  f"weight {cfg['teacher_weight']:g}; baseline: the same recipe without "
                  "targets. Welch's two-sided p over seeds; lower is better.", "",
                  "| variant | " + " | ".join(labels) + " | best epochs |",
                  "|---|" + "---|" * (len(labels) + 1)]
        for variant in (BASELINE, STUDENT):
            rows = [r for r in runs if r["variant"] == variant]
            cells = [_cell([r[split][key] for r in rows]) for key, _ in METRICS]
            epochs = ", ".join(str(r["best_epoch"]) for r in rows)
            lines.append(f"| {variant} | " + " | ".join(cells) + f" | {epochs} |")
        cells = []
        for key, _ in METRICS:
            c = summary["comparison"][split][key]
            cells.append(f"{c['diff']:+.3f} ({c['change_pct']:+.1f}%, {format_p(c['p'])}): "
                         f"**{c['verdict']}**")
        lines += ["| student − baseline | " + " | ".join(cells) + " | |", ""]
    lines += [f"Per seed (val split `{cfg['val']}`, test split `{cfg['test']}`; epoch chosen "
              "on val):", "",
              "| variant | seed | lr | best epoch | val minFDE6 | val brier-minFDE6 | "
              "test minFDE6 | test brier-minFDE6 | wall s |", "|---|" + "---|" * 8]
    for r in sorted(runs, key=lambda r: (r["variant"] != BASELINE, r["seed"])):
        lines.append(f"| {r['variant']} | {r['seed']} | {r['lr']:g} | {r['best_epoch']} | "
                     f"{r['val']['min_fde_6']:.3f} | {r['val']['brier_min_fde_6']:.3f} | "
                     f"{r['test']['min_fde_6']:.3f} | {r['test']['brier_min_fde_6']:.3f} | "
                     f"{r['wall_s']:.0f} |")
    lines += ["", f"The {summary['num_members']} members, trained on `{cfg['train']}` without "
              f"targets (val split `{cfg['val']}`, test split `{cfg['test']}`); their "
              f"forecasts of the train split, clustered, are the students' targets "
              f"(`{summary['targets']['train']}`):", "",
              "| member | val minFDE6 | val brier-minFDE6 | test minFDE6 | test brier-minFDE6 |",
              "|---|---|---|---|---|"]
    for m in summary["members"]:
        lines.append(f"| {m['name']} | {m['val']['min_fde_6']:.3f} | "
                     f"{m['val']['brier_min_fde_6']:.3f} | {m['test']['min_fde_6']:.3f} | "
                     f"{m['test']['brier_min_fde_6']:.3f} |")
    for split, ev in summary["evaluation"].items():
        lines += ["", f"{split.capitalize()} split (`{cfg[split]}`, {ev['num_scenarios']} "
                  "windows), `teachers evaluate --baseline cv` (the fan chosen on val split "
                  f"`{cfg['val']}`) and the ensemble's J = {cfg['num_targets']} targets of "
                  "these scenarios as a J-mode forecast (confidences as probabilities); "
                  "constant velocity is one mode (K = 1), so it has no top-6 metrics:", "",
                  "| row | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
        for name, row in ev["rows"].items():
            lines.append(f"| {name} | " + " | ".join(
                f"{row[key]:.3f}" if key in row else "—" for key, _ in METRICS) + " |")
    return "\n".join(lines) + "\n"


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(","))


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(v) for v in text.split(","))


def parse_args(argv: list[str] | None = None) -> SelfDistillConfig:
    """The command line as a :class:`SelfDistillConfig`."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    root = Path("runs/ablate-ngsim/data")
    p.add_argument("--train", type=Path, default=root / "train-full")
    p.add_argument("--val", type=Path, default=root / "val-full")
    p.add_argument("--test", type=Path, default=root / "test-full")
    p.add_argument("--out", type=Path,
                   default=Path("runs/examples/simple-forecaster/self-distill-cv"))
    p.add_argument("--cache-dir", type=Path, default=Path("runs/examples/simple-forecaster/cache"))
    p.add_argument("--member-seeds", type=_ints, default=(0, 1, 2, 3, 4))
    p.add_argument("--member-lrs", type=_floats, default=(2e-3, 1e-3))
    p.add_argument("--student-seeds", type=_ints, default=(0, 1, 2, 3, 4))
    p.add_argument("--student-lr", type=float, default=2e-3)
    p.add_argument("--J", "--num-targets", dest="num_targets", type=int, default=6)
    p.add_argument("--teacher-weight", type=float, default=1.0)
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--hidden-dim", type=int, default=128)
    p.add_argument("--cv-offsets", action=argparse.BooleanOptionalAction, default=True,
                   help="trajectories as offsets from the constant-velocity path "
                        "(--no-cv-offsets: from the origin, as before 2026-12-24)")
    p.add_argument("--frame", choices=FRAMES, default="world")
    p.add_argument("--ensemble-splits", type=lambda t: tuple(t.split(",")), default=("val", "test"))
    a = p.parse_args(argv)
    return SelfDistillConfig(**vars(a))


def main(argv: list[str] | None = None) -> None:
    """Run :func:`run_study` from the command line and print its Markdown."""
    args = argv if argv is not None else sys.argv[1:]
    summary = run_study(parse_args(args), " ".join(
        ["python", "-m", "examples.simple_forecaster.self_distill", *args]))
    print(markdown(summary))


if __name__ == "__main__":
    main()
