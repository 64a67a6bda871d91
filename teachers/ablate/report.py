"""The report: read every finished result under the work directory, render Markdown + plots.

Pure in the sense that nothing is recomputed: :func:`collect` reads the result files the
study's stages wrote, :func:`render_report` turns them into the Markdown of ``RESULTS.md``.
"""

from __future__ import annotations

import copy
import json
import math
import os
import platform
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from teachers.ablate.config import AblationConfig
from teachers.ablate.jobs import RESULT_NAME
from teachers.ablate.plan import Row, plan_runs, recipes, tables, targets_dir
from teachers.data.formats.shards import atomic_write_bytes

STATE_NAME = "ablate-state.json"


@dataclass(frozen=True)
class Outcome:
    """What the study measured, as read back from the work directory.

    Attributes:
        runs: Run id -> result (only finished runs).
        index: (recipe, seed) -> run id.
        members: Member id -> result (only evaluated members).
        teachers: N -> results of the report split's teacher targets (J = ``ttc_j``), one per
            draw
            of N members.
        state: The driver's state file (command, counts, wall times).
    """

    runs: dict[str, dict[str, Any]]
    index: dict[tuple[str, int], str]
    members: dict[str, dict[str, Any]]
    teachers: dict[int, list[dict[str, Any]]]
    state: dict[str, Any]


def read_json(path: Path) -> dict[str, Any] | None:
    """A JSON file's object with ``finished_at`` (its mtime) added; None if absent."""
    if not path.exists():
        return None
    data = dict(json.loads(path.read_text()))
    data.setdefault("finished_at", path.stat().st_mtime)
    return data


def collect(cfg: AblationConfig, workdir: Path) -> Outcome:
    """Read every finished result under ``workdir`` (nothing is recomputed)."""
    state = read_json(workdir / STATE_NAME) or {}
    train = Path(state.get("train", workdir / "data" / "train"))
    val = Path(state.get("val", workdir / "data" / "val"))
    split = cfg.report_split
    runs_plan, index = plan_runs(cfg, workdir, train, val)
    runs = {}
    for run in runs_plan:
        result = _on_split(read_json(workdir / "runs" / run.run_id / RESULT_NAME), split)
        # A TTC run trained before its teacher targets were augmented with the scene is void.
        if result is not None and (result.get("teacher_xy_augmented") or not run.targets_j):
            runs[run.run_id] = result
    members = {}
    for mid in state.get("members", []):
        result = _on_split(read_json(workdir / "ensemble" / mid / RESULT_NAME), split)
        if result is not None:
            members[mid] = result
    teachers: dict[int, list[dict[str, Any]]] = {}
    for num in cfg.member_numbers:
        for offset in cfg.member_offsets(num):
            path = targets_dir(workdir, split, num, cfg.ttc_j, offset)
            result = read_json(path.parent / f"{path.name}.result.json")
            if result is not None and "num_intersection" in result:
                teachers.setdefault(num, []).append(result)
    return Outcome(runs, index, members, teachers, state)


def stale_runs(cfg: AblationConfig, workdir: Path) -> list[str]:
    """Finished runs whose recorded config hash differs from the plan's config for them.

    Such a run was trained with a config that no longer matches (a field added or changed
    since): re-running the study retrains it. The report still renders it; callers say so.
    """
    from teachers.data.formats.shards import config_hash
    from teachers.train.config import train_config_from_dict

    state = read_json(workdir / STATE_NAME) or {}
    train = Path(state.get("train", workdir / "data" / "train"))
    val = Path(state.get("val", workdir / "data" / "val"))
    stale = []
    for run in plan_runs(cfg, workdir, train, val)[0]:
        result = read_json(workdir / "runs" / run.run_id / RESULT_NAME)
        want = config_hash(train_config_from_dict(dict(run.values)).to_dict())
        if result is not None and result.get("config_hash") != want:
            stale.append(run.run_id)
    return stale


def _on_split(result: dict[str, Any] | None, split: str) -> dict[str, Any] | None:
    """A result with ``metrics`` (and ``intersection``) of ``split``, ``val_metrics`` of val.

    Results evaluated before the split protocol (no ``splits``) count as not finished.
    """
    if result is None or split not in result.get("splits", {}):
        return None
    chosen = result["splits"][split]
    return {**result, "metrics": chosen["metrics"],
            "intersection": chosen.get("intersection", {}),
            "num_intersection": chosen.get("num_intersection", 0),
            "val_metrics": result["splits"]["val"]["metrics"]}


def write_outputs(cfg: AblationConfig, workdir: Path, report: Path | None = None,
                  figure: Path | None = None) -> str:
    """Write the report and the Fig. 4 plot from what finished under ``workdir``."""
    outcome = collect(cfg, workdir)
    report = report or Path(cfg.report)
    figure = figure or Path(cfg.figure)
    plotted = plot_inconsistency(outcome, cfg, figure)
    plot_curves(outcome, cfg, figure.with_name("training_curves.png"))
    text = render_report(cfg, outcome, figure if plotted else None, report)
    report.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(report, text.encode())
    return text


# ---------------------------------------------------------------------------------------------
# Report (pure: outcome -> Markdown)

_METRICS_34 = (("min_ade_1", "minADE1"), ("min_fde_1", "minFDE1"), ("mr_1", "MR1"),
               ("min_ade_6", "minADE6"), ("min_fde_6", "minFDE6"), ("mr_6", "MR6"),
               ("brier_min_fde_6", "brier-minFDE6"), ("brier_margin_6", "brier−minFDE6"))


def _values(outcome: Outcome, recipe: str, seeds: Sequence[int]) -> list[dict[str, Any]]:
    out = []
    for seed in seeds:
        run_id = outcome.index.get((recipe, seed))
        if run_id and run_id in outcome.runs:
            out.append(outcome.runs[run_id])
    return out


def _stats(results: Sequence[Mapping[str, Any]], metric: str,
           key: str = "metrics") -> tuple[float, float, int]:
    """Mean, sample std and count of ``metric`` over results (``key``: which metrics)."""
    vals = [float(r[key][metric]) for r in results if metric in r.get(key, {})]
    if not vals:
        return math.nan, math.nan, 0
    return float(np.mean(vals)), float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0, \
        len(vals)


def _fmt(mean: float, std: float, count: int) -> str:
    if count == 0 or math.isnan(mean):
        return "—"
    return f"{mean:.3f} ± {std:.3f}" if count > 1 else f"{mean:.3f}"


def _rel(value: float, ref: float) -> str:
    if math.isnan(value) or math.isnan(ref) or ref == 0:
        return "—"
    return f"{100.0 * (value - ref) / ref:+.1f}%"


def _row_seeds(cfg: AblationConfig, recipe: str) -> Sequence[int]:
    return cfg.seeds if recipes(cfg)[recipe].headline else cfg.seeds[:1]


def _metric_table(cfg: AblationConfig, outcome: Outcome, rows: list[Row],
                  flag_names: Sequence[str], reference: str | None,
                  metrics: Sequence[tuple[str, str]] = _METRICS_34,
                  key: str = "metrics") -> list[str]:
    first = "matching" if list(flag_names) == ["similarity"] else "row"
    head = [first, *flag_names, *(m[1] for m in metrics), "ΔminFDE1", "ΔminFDE6", "seeds",
            "wall s/run"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    ref = _values(outcome, reference, _row_seeds(cfg, reference)) if reference else []
    ref1, ref6 = _stats(ref, "min_fde_1", key)[0], _stats(ref, "min_fde_6", key)[0]
    for row in rows:
        seeds = _row_seeds(cfg, row.recipe)
        results = _values(outcome, row.recipe, seeds)
        if not results:
            cells = ["not finished"] + ["—"] * (len(metrics) + 1) + [f"0/{len(seeds)}", "—"]
        else:
            cells = [_fmt(*_stats(results, m, key)) for m, _ in metrics]
            cells += [_rel(_stats(results, "min_fde_1", key)[0], ref1),
                      _rel(_stats(results, "min_fde_6", key)[0], ref6)]
            wall = np.mean([r.get("train_s", 0.0) + r.get("eval_s", 0.0) for r in results])
            cells += [f"{len(results)}/{len(seeds)}", f"{wall:.0f}"]
        lines.append("| " + " | ".join([row.label, *row.flags, *cells]) + " |")
    return lines


def _check(ok: bool | None) -> str:
    return "**reproduces**" if ok else ("**does not reproduce**" if ok is not None
                                        else "**not measured** (runs missing)")


def _improvement(value: float, ref: float) -> float:
    return (ref - value) / ref if ref and not (math.isnan(value) or math.isnan(ref)) \
        else math.nan


#: Metric that picks the best member, on the val split (the official ranking metric).
MEMBER_SELECT_METRIC = "brier_min_fde_6"


def _best_member(outcome: Outcome) -> tuple[str, dict[str, Any]] | None:
    """The member with the lowest val brier-minFDE6 (chosen on val, reported on test)."""
    if not outcome.members:
        return None
    mid = min(outcome.members,
              key=lambda m: outcome.members[m]["val_metrics"][MEMBER_SELECT_METRIC])
    return mid, outcome.members[mid]


def _teacher_stats(outcome: Outcome, num: int, metric: str,
                   key: str = "metrics") -> tuple[float, float, int]:
    return _stats(outcome.teachers.get(num, []), metric, key)


def _curve(outcome: Outcome, cfg: AblationConfig, recipe: str,
           ) -> tuple[list[int], list[float], list[float]]:
    results = _values(outcome, recipe, _row_seeds(cfg, recipe))
    shifts, means, stds = [], [], []
    for s in range(1, cfg.max_shift + 1):
        vals = [float(r["inconsistency"][str(s)]) for r in results
                if str(s) in r.get("inconsistency", {})]
        if vals:
            shifts.append(s)
            means.append(float(np.mean(vals)))
            stds.append(float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0)
    return shifts, means, stds


#: Fig. 4 curves: recipe -> legend (without / with temporal consistency).
_FIG4 = (("t3-goal-ref", "goal + ref., no temporal consistency"),
         ("t3-temporal", "goal + ref. + temporal consistency"),
         ("t3-ttc", "TTC alone (no temporal consistency)"),
         ("t3-misc", "full MISC (temporal + spatial + TTC)"))


def _save_figure(fig: Any, ax: Any, path: Path) -> None:
    """Grid, legend, tight layout; write ``path`` (creating its folder) and close."""
    import matplotlib.pyplot as plt

    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def plot_inconsistency(outcome: Outcome, cfg: AblationConfig, path: Path) -> bool:
    """Fig. 4: inconsistency (m) against s, with and without temporal consistency.

    Returns:
        Whether a curve was drawn (False: no finished run has one; no file written).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = [(label, *_curve(outcome, cfg, recipe)) for recipe, label in _FIG4]
    curves = [c for c in curves if c[1]]
    if not curves:
        return False
    fig, ax = plt.subplots(figsize=(5.5, 3.8), dpi=120)
    for (label, shifts, means, stds), style in zip(curves, ("o--", "o-", "s--", "s-"),
                                                   strict=False):
        ax.errorbar(shifts, means, yerr=stds, fmt=style, capsize=3, label=label)
    ax.set_xlabel("time shift s (frames)")
    ax.set_ylabel("temporal inconsistency, L2 (m)")
    ax.set_title(f"{cfg.name}\ninconsistency vs shift, mean ± std over seeds", fontsize=9)
    ax.set_xticks(range(1, cfg.max_shift + 1))
    ax.set_ylim(bottom=0)
    _save_figure(fig, ax, path)
    return True


def plot_curves(outcome: Outcome, cfg: AblationConfig, path: Path) -> bool:
    """Val brier-minFDE6 per epoch of the Table 3 rows (mean over seeds), best epochs marked.

    Returns:
        Whether a curve was drawn (False: no finished run has one; no file written).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    drawn = False
    fig, ax = plt.subplots(figsize=(6.0, 3.8), dpi=120)
    for row in tables(cfg)["table3"]:
        results = _values(outcome, row.recipe, _row_seeds(cfg, row.recipe))
        series = [r["curves"]["val_brier_min_fde_6"] for r in results
                  if r.get("curves", {}).get("val_brier_min_fde_6")]
        if not series:
            continue
        length = min(len(x) for x in series)
        mean = np.mean([x[:length] for x in series], axis=0)
        epochs = np.arange(1, length + 1)
        (line,) = ax.plot(epochs, mean, "-", label=f"{row.label} ({len(series)} seeds)")
        best = [int(r["best_epoch"]) for r in results if "best_epoch" in r]
        ax.plot([b + 1 for b in best if b < length], [mean[b] for b in best if b < length],
                "o", color=line.get_color(), ms=4)
        drawn = True
    if not drawn:
        plt.close(fig)
        return False
    ax.set_xlabel("epoch")
    ax.set_ylabel("val brier-minFDE6")
    ax.set_title(f"{cfg.name}: training curves (dots: best epochs)", fontsize=9)
    _save_figure(fig, ax, path)
    return True


def _intersection_count(outcome: Outcome) -> str:
    counts = {(int(r.get("num_intersection", 0)), int(r["metrics"].get("num_scenarios", 0)))
              for r in outcome.runs.values()}
    if not counts:
        return "? (no run finished)"
    inter, total = max(counts)
    return f"{inter} ({100.0 * inter / max(total, 1):.0f}%)"


def _best_epochs(cfg: AblationConfig, outcome: Outcome) -> str:
    parts = []
    for row in tables(cfg)["table3"]:
        results = _values(outcome, row.recipe, _row_seeds(cfg, row.recipe))
        best = [str(int(r["best_epoch"]) + 1) for r in results if "best_epoch" in r]
        if best:
            parts.append(f"{row.label}: {', '.join(best)}")
    epochs = cfg.base.get("optim", {}).get("epochs", 10)
    return (f"Best epochs (1-based, of {epochs}) per seed: " + "; ".join(parts) + "."
            if parts else "")


def _hardware(state: Mapping[str, Any]) -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import torch

    return (f"{os.cpu_count()} CPU cores visible ({cpu}), shared with other work; "
            f"{state.get('jobs', '?')} concurrent jobs with 1 torch thread each; no GPU; "
            f"torch {torch.__version__}, Python {platform.python_version()}")


def render_report(cfg: AblationConfig, outcome: Outcome, figure: Path | None,
                  report_path: Path) -> str:
    """The Markdown report of a (possibly partial) study."""
    st = outcome.state
    counts = st.get("counts", {})
    from teachers.train.config import train_config_from_dict

    base = cfg.base
    model = base.get("model", {})
    resolved = train_config_from_dict(copy.deepcopy(base))  # the base with today's defaults
    feats = base.get("features", {})
    tb = tables(cfg)
    split = cfg.report_split
    planned, _ = plan_runs(cfg, Path(cfg.workdir), Path("train"), Path("val"))
    done = len(outcome.runs)
    spans = current_step_spans(Path(cfg.workdir))
    if spans:
        steps = {step: spans[step][1] - spans[step][0] for _, step in STEPS if step in spans}
        total_s = max(e for _, e in spans.values()) - min(b for b, _ in spans.values())
        timing = (f"- Wall time: {total_s / 60:.1f} min from the first start to the last end of "
                  "the stages whose outputs are current (the runner's records; work redone since, "
                  "such as a stale run retrained, is not counted; steps: ")
    else:
        steps = st.get("steps_s", {})
        total_s = _elapsed_s(st, outcome)
        timing = (f"- Wall time: {total_s / 60:.1f} min from the first start to the last result "
                  f"written, over {len(st.get('sessions', []))} session(s) of the driver (a "
                  "re-run keeps finished runs and resumes interrupted ones; step times are "
                  "summed over sessions, the runs step of an interrupted session excluded; "
                  "steps: ")
    lines = [f"# Ablations on recorded traffic: {cfg.name}", "",
             "Generated by `teachers ablate` from the results under the work directory; every "
             "number below was measured by that run (nothing is copied from the paper). "
             "Rows marked *not finished* did not complete in the time given.", "",
             "## Setup", "",
             f"- Command: `{st.get('command', '?')}`",
             f"- Data: {_source(cfg)}; " + ", ".join(
                 f"{counts.get(s, '?')} {s} windows (of {counts.get(s + '_full', '?')})"
                 for s in ("train", "val", "test") if s in counts or s != "test")
             + f"; {feats.get('history_steps', 20)} observed / "
             f"{feats.get('future_steps', 30)} predicted steps at 10 Hz.",
             f"- **Protocol: every table is on the {split} split.** "
             + ("The test recording groups are never used for a choice: the best epoch of "
                "every run is picked by the trainer's `select_metric` on val, the best member "
                "by val brier-minFDE6, J, N and every hyper-parameter are fixed in the config "
                "before any run." if split == "test" else
                "There is no test split: the best epochs were chosen on these same windows, "
                "which flatters every row."),
             f"- Model: backbone `{model.get('backbone', 'tpcn')}`"
             + (f" (Table 5: `{cfg.other_backbone}`)" if cfg.other_backbone else "")
             + f", hidden_dim {resolved.model.hidden_dim}, K={resolved.model.num_modes} "
             f"modes, mode scorer `{resolved.model.scorer.value}`"
             + (f" with the constant-velocity prior at {resolved.model.kinematic_prior_m:g} m"
                if resolved.model.kinematic_prior_m > 0 else "")
             + f", classification loss `{resolved.loss.cls_loss.value}` to softmin targets at "
             f"{resolved.loss.cls_temperature_m:g} m; "
             f"{resolved.optim.epochs} epochs, batch {resolved.optim.batch_size}, "
             f"lr {resolved.optim.lr}; best epoch by val `{resolved.select_metric.value}`.",
             f"- Seeds: every row of Tables 3, 4 and the J study over seeds {list(cfg.seeds)}, "
             "shown as mean ± sample std"
             + (f"; Table 5 is one run at seed {cfg.seeds[0]}." if cfg.other_backbone else "."),
             f"- Teachers: {cfg.ensemble.members} members (seeds {list(cfg.ensemble.seeds)} x "
             f"lrs {list(cfg.ensemble.lrs)}, first {cfg.ensemble.members}; overrides "
             f"{dict(cfg.ensemble.overrides) or 'none'}), weighted k-means (J as stated; TTC "
             f"rows use J={cfg.ttc_j} from all members); the N study takes "
             f"{cfg.member_draws} draws of N members (rotated) per N."
             + (f" Every row with teacher targets also sets {dict(cfg.ttc_overrides)}."
                if cfg.ttc_overrides else ""),
             f"- Hardware: {_hardware(st)}.",
             *(["- Augmentation and TTC: the trainer's flip/scale augmentation did not act on "
                "the teacher targets (`teachers.data.view.dataset.XY_KEYS` lacks `teacher_xy_m`), "
                "so a mirrored scene kept unmirrored teachers; the TTC runs here were trained "
                "with the key added by the driver (`teachers.ablate._augment_teacher_targets`)."]
               if any(r.get("augment_patched") for r in outcome.runs.values()) else []),
             timing
             + (", ".join(f"{k} {v / 60:.1f} min" for k, v in steps.items()) or "none")
             + f"); {done}/{len(planned)} training "
             "runs finished. Per-row wall time (train + evaluate, per run, one core each, "
             f"{st.get('jobs', '?')} runs at a time) is in the tables.",
             f"- Metrics on the {split} windows: minADE/minFDE (m) of the most probable mode "
             "(K=1) and the best of six (K=6), miss rate (FDE > 2 m), brier-minFDE6, and "
             "brier−minFDE6 = mean (1 − p_best)² (0.69 when the scores are uniform over six "
             "modes, 0.25 at p_best = 0.5); Δ = relative change of minFDE against the table's "
             "reference row (negative is better).",
             f"- Intersection windows: the focal agent's last observed position or ground-truth "
             f"future within 5 m of a junction lane (2018b maps carry no lanelet types: "
             f"junction lanes are derived from the lane graph, forks, merges and crossing "
             f"centerlines); {_intersection_count(outcome)} of the {split} windows.",
             ""]
    if cfg.notes:
        lines += ["## Choices made before this run (on val)", "",
                  *(f"- {note}" for note in cfg.notes), ""]
    lines += ["## Table 3: components", "",
              "Reference row: baseline (no goal, no refinement).", ""]
    lines += _metric_table(cfg, outcome, tb["table3"],
                           ["Goal", "Ref.", "Temp.", "Spatial", "TTC"], "t3-baseline")
    lines += ["", "### Table 3 on the intersection windows alone", ""]
    lines += _metric_table(cfg, outcome, tb["table3"],
                           ["Goal", "Ref.", "Temp.", "Spatial", "TTC"], "t3-baseline",
                           key="intersection")
    lines += ["", "## Table 4: matching strategy x similarity of the temporal consistency", "",
              "Goal + refinement + temporal + spatial, no TTC. Reference row: "
              "Table 3 \"+ refinement\" (no consistency).", ""]
    lines += _metric_table(cfg, outcome, tb["table4"], ["similarity"], "t3-goal-ref")
    lines += ["", "## Teacher number J", "",
              f"TTC alone (goal + refinement + TTC), targets of all {cfg.ensemble.members} "
              "members clustered at J. Reference row: Table 3 \"+ refinement\" "
              "(no TTC).", ""]
    lines += _metric_table(cfg, outcome, tb["tableJ"], ["J"], "t3-goal-ref")
    lines += ["", "### Teacher number J on the intersection windows alone", ""]
    lines += _metric_table(cfg, outcome, tb["tableJ"], ["J"], "t3-goal-ref",
                           key="intersection")
    lines += ["", "## Ensemble size N (teachers used directly as predictions)", "",
              f"N members clustered at J={cfg.ttc_j} on the {split} windows, evaluated with "
              "`targets_as_predictions`; mean ± std over the draws of N members. Reference "
              "row: the smallest N.", ""]
    lines += _teacher_table(cfg, outcome)
    lines += ["", "### Ensemble size N on the intersection windows alone", ""]
    lines += _teacher_table(cfg, outcome, key="intersection")
    if cfg.other_backbone:
        lines += ["", f"## Table 5: plug-ins on the second backbone ({cfg.other_backbone})",
                  "", "The goal + refinement head on the other backbone, without constraints, "
                  "with Dual Consistency Constraints (temporal + spatial), and with TTC alone; "
                  "one seed. Reference row: that backbone without constraints.", ""]
        lines += _metric_table(cfg, outcome, tb["table5"], ["backbone", "consistency", "TTC"],
                               f"t5-{cfg.other_backbone}-base")
    lines += ["", "## Ensemble vs its best member vs the student", ""]
    lines += _ensemble_table(cfg, outcome)
    curves = figure.with_name("training_curves.png") if figure is not None else None
    lines += ["", "## Training curves", "",
              "Val brier-minFDE6 per epoch (mean over seeds) of the Table 3 rows; the marked "
              "epoch of each run is its best.pt. " + _best_epochs(cfg, outcome), ""]
    if curves is not None and curves.exists():
        rel = os.path.relpath(curves.resolve(), report_path.resolve().parent)
        lines += [f"![training curves]({rel})", ""]
    lines += ["", "## Fig. 4: temporal inconsistency against the shift s", ""]
    if figure is not None:
        rel = os.path.relpath(figure.resolve(), report_path.resolve().parent)
        lines += [f"![temporal inconsistency vs s]({rel})", ""]
    lines += _fig4_table(cfg, outcome)
    lines += ["", "## Where the paper's effects reproduce", ""]
    lines += _verdict(cfg, outcome)
    lines += _void_runs(Path(cfg.workdir))
    return "\n".join(lines) + "\n"


def _void_runs(workdir: Path) -> list[str]:
    """Runs set aside under ``workdir/void-*`` (trained with a known bug), for the record."""
    found = []
    for path in sorted(workdir.glob("void-*/*/" + RESULT_NAME)):
        m = json.loads(path.read_text())["metrics"]
        found.append(f"- `{path.parent.parent.name}/{path.parent.name}`: minFDE1 "
                     f"{m['min_fde_1']:.3f}, minFDE6 {m['min_fde_6']:.3f}, brier-minFDE6 "
                     f"{m['brier_min_fde_6']:.3f}")
    if not found:
        return []
    return ["", "## Void runs (not in the tables)", "",
            "Trained before the teacher targets were augmented with their scene (see Setup); "
            "kept to show the size of that bug's effect:", "", *found]


#: Report step of each stage-name prefix.
STEPS = (("data-", "data"), ("ensemble-", "ensemble"), ("eval-", "ensemble-eval"),
         ("run-", "runs"))


def current_step_spans(workdir: Path) -> dict[str, tuple[float, float]]:
    """Step -> (first start, last end) over the stages whose outputs are current.

    Read from the runner's records (``workdir/.pipeline/<stage>.json``, rewritten each time a
    stage runs), so work that was since redone (a stale run retrained) does not count.
    """
    spans: dict[str, tuple[float, float]] = {}
    for path in sorted((workdir / ".pipeline").glob("*.json")):
        record = read_json(path) or {}
        if "started" not in record or "seconds" not in record:
            continue
        step = next((step for prefix, step in STEPS if path.stem.startswith(prefix)), None)
        if step is None:
            continue
        start, end = float(record["started"]), float(record["started"]) + float(record["seconds"])
        old = spans.get(step, (start, end))
        spans[step] = (min(old[0], start), max(old[1], end))
    return spans


def _elapsed_s(state: Mapping[str, Any], outcome: Outcome) -> float:
    """Seconds from the first session's start to the last result written (or step ended)."""
    sessions = state.get("sessions", [])
    if not sessions:
        return math.nan
    ends = [float(s.get("end", s["start"])) for s in sessions]
    ends += [float(r["finished_at"]) for r in outcome.runs.values() if "finished_at" in r]
    ends += [float(r["finished_at"]) for r in outcome.members.values() if "finished_at" in r]
    return max(ends) - float(sessions[0]["start"])


def _source(cfg: AblationConfig) -> str:
    if cfg.data.train and cfg.data.val:
        sets = [cfg.data.train, cfg.data.val] + ([cfg.data.test] if cfg.data.test else [])
        return "ready shard sets " + " / ".join(f"`{x}`" for x in sets)
    d = cfg.data
    test = f", {d.test_fraction:g} test" if d.test_fraction else ""
    return (f"CommonRoad recordings `{d.commonroad}` (NGSIM), split by recording group "
            f"({d.val_fraction:g} of the groups val{test}, the rest train; split seed "
            f"{d.split_seed})")


def _teacher_table(cfg: AblationConfig, outcome: Outcome, key: str = "metrics") -> list[str]:
    metrics = _METRICS_34
    head = ["N", *(m[1] for m in metrics), "ΔminFDE1", "ΔminFDE6", "draws"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    first = min(cfg.member_numbers)
    ref1 = _teacher_stats(outcome, first, "min_fde_1", key)[0]
    ref6 = _teacher_stats(outcome, first, "min_fde_6", key)[0]
    for num in sorted(set(cfg.member_numbers)):
        planned = len(cfg.member_offsets(num))
        if not outcome.teachers.get(num):
            lines.append(f"| {num} | not finished |" + " — |" * (len(metrics) + 1)
                         + f" 0/{planned} |")
            continue
        cells = [_fmt(*_teacher_stats(outcome, num, k, key)) for k, _ in metrics]
        cells += [_rel(_teacher_stats(outcome, num, "min_fde_1", key)[0], ref1),
                  _rel(_teacher_stats(outcome, num, "min_fde_6", key)[0], ref6),
                  f"{len(outcome.teachers[num])}/{planned}"]
        lines.append(f"| {num} | " + " | ".join(cells) + " |")
    return lines


def _ensemble_table(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    metrics = _METRICS_34
    head = ["model", *(m[1] for m in metrics), "ΔminFDE6 vs best member"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    best = _best_member(outcome)
    ref6 = best[1]["metrics"]["min_fde_6"] if best else math.nan
    rows: list[tuple[str, list[dict[str, Any]]]] = []
    rows.append((f"best member ({best[0]}, chosen on val)" if best else "best member",
                 [best[1]] if best else []))
    rows.append((f"all {len(outcome.members)} members (mean ± std)",
                 list(outcome.members.values())))
    top = max(cfg.member_numbers)
    rows.append((f"ensemble (N={top} teachers, J={cfg.ttc_j}, as predictions)",
                 outcome.teachers.get(top, [])))
    student = _values(outcome, "t3-misc", cfg.seeds)
    rows.append((f"student: full MISC ({len(student)} seeds)", student))
    for name, results in rows:
        if not results:
            lines.append(f"| {name} | not finished |" + " — |" * len(metrics))
            continue
        cells = [_fmt(*_stats(results, k)) for k, _ in metrics]
        lines.append(f"| {name} | " + " | ".join(cells)
                     + f" | {_rel(_stats(results, 'min_fde_6')[0], ref6)} |")
    lines += ["", f"Members ({cfg.report_split}, minFDE6; val brier-minFDE6 in brackets, the "
              "metric that picks the best member): " + (", ".join(
                  f"{mid} {r['metrics']['min_fde_6']:.3f} "
                  f"[{r['val_metrics'][MEMBER_SELECT_METRIC]:.3f}]"
                  for mid, r in sorted(outcome.members.items())) or "none finished") + "."]
    return lines


def _fig4_table(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    head = ["row", *(f"s={s}" for s in range(1, cfg.max_shift + 1))]
    lines = ["Average L2 (m) between overlapping waypoints of the predictions for a window and "
             "the window shifted by s frames, per matched mode; mean ± std over seeds.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for recipe, label in _FIG4:
        shifts, means, stds = _curve(outcome, cfg, recipe)
        got = dict(zip(shifts, zip(means, stds, strict=True), strict=True))
        n = len(_values(outcome, recipe, _row_seeds(cfg, recipe)))
        cells = [_fmt(got[s][0], got[s][1], n) if s in got else "—"
                 for s in range(1, cfg.max_shift + 1)]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def _significant(new: Sequence[Mapping[str, Any]], ref: Sequence[Mapping[str, Any]],
                 metric: str, ref_std: float | None = None) -> tuple[float, float]:
    """``(ref mean - new mean, its standard error)``; lower metric values are better.

    The standard error is ``sqrt(s_new^2 / n_new + s_ref^2 / n_ref)``; a single run takes
    ``ref_std`` (the seed spread of its kind, e.g. over the members) as its std when given,
    else counts as 0 (and the verdict says how many runs it rests on).
    """
    m_new, s_new, n_new = _stats(new, metric)
    m_ref, s_ref, n_ref = _stats(ref, metric)
    if n_ref == 1 and ref_std is not None:
        s_ref = ref_std
    se = math.sqrt((s_new ** 2 / n_new if n_new else 0.0) + (s_ref ** 2 / n_ref if n_ref else 0.0))
    return m_ref - m_new, se


def _judge(gain: float, goal: float, diff: float, se: float) -> str:
    """The verdict of one comparison: the target met beyond twice the standard error."""
    if math.isnan(gain):
        return _check(None)
    if se > 0 and abs(diff) <= 2 * se:
        return "**within noise** (|difference| <= 2 SE)"
    if gain >= goal:
        return "**reproduces**" if se > 0 else "**reproduces** (single runs, no error bar)"
    return "**does not reproduce**"


def _verdict(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    t = cfg.targets
    seeds = cfg.seeds
    split = cfg.report_split
    base = _values(outcome, "t3-baseline", seeds)
    misc = _values(outcome, "t3-misc", seeds)
    lines = [f"Issue targets on the {split} split (relative improvements, means over seeds; a "
             "target reproduces only where it is met and the difference exceeds twice its "
             "standard error):", ""]
    member_std = {m: _stats(list(outcome.members.values()), m)[1]
                  for m in ("min_fde_6", "min_fde_1", "brier_min_fde_6")}

    def target(label: str, new: list[dict[str, Any]], ref: list[dict[str, Any]],
               metric: str, goal: float, ref_std: float | None = None) -> None:
        if not new or not ref:
            lines.append(f"- {label}: {_check(None)}.")
            return
        m_new, s_new, n_new = _stats(new, metric)
        m_ref, s_ref, n_ref = _stats(ref, metric)
        gain = _improvement(m_new, m_ref)
        diff, se = _significant(new, ref, metric, ref_std)
        lines.append(f"- {label}: measured {100 * gain:.1f}% (target >= {100 * goal:.0f}%; "
                     f"{metric} {m_ref:.3f} ± {s_ref:.3f} (n={n_ref}) -> {m_new:.3f} ± "
                     f"{s_new:.3f} (n={n_new}); difference {diff:.3f} ± {se:.3f} SE): "
                     f"{_judge(gain, goal, diff, se)}.")

    margin_rows = [r for r in (*tables(cfg)["table3"][1:], *tables(cfg)["tableJ"])]
    worst = []
    for row in margin_rows:
        results = _values(outcome, row.recipe, _row_seeds(cfg, row.recipe))
        mean = _stats(results, "brier_margin_6")[0]
        if not math.isnan(mean):
            worst.append((mean, row.label))
    if worst:
        top = max(worst)
        ok = top[0] <= t["brier_margin_max"]
        lines.append(f"- brier−minFDE6 <= {t['brier_margin_max']:.2f} for every goal/refinement "
                     f"row: the largest is {top[0]:.3f} ({top[1]}), the smallest "
                     f"{min(worst)[0]:.3f} ({min(worst)[1]}): "
                     + ("**met**" if ok else "**not met**") + ".")
    else:
        lines.append(f"- brier−minFDE6 of the goal/refinement rows: {_check(None)}.")
    target("Full MISC vs baseline, minFDE6", misc, base, "min_fde_6", t["misc_min_fde_6"])
    target("Full MISC vs baseline, minFDE1", misc, base, "min_fde_1", t["misc_min_fde_1"])
    no_t = _curve(outcome, cfg, "t3-goal-ref")
    with_t = _curve(outcome, cfg, "t3-temporal")
    if no_t[0] and with_t[0] and no_t[0][0] == 1 and with_t[0][0] == 1:
        gain = _improvement(with_t[1][0], no_t[1][0])
        n_no = len(_values(outcome, "t3-goal-ref", seeds))
        n_with = len(_values(outcome, "t3-temporal", seeds))
        se = math.sqrt(no_t[2][0] ** 2 / max(n_no, 1) + with_t[2][0] ** 2 / max(n_with, 1))
        diff = no_t[1][0] - with_t[1][0]
        lines.append(f"- Temporal inconsistency at s=1, + temporal vs + refinement: measured "
                     f"{abs(100 * gain):.1f}% {'lower' if gain >= 0 else 'higher'} "
                     f"(target >= {100 * t['inconsistency_s1']:.0f}% lower; "
                     f"{no_t[1][0]:.3f} ± {no_t[2][0]:.3f} m -> {with_t[1][0]:.3f} ± "
                     f"{with_t[2][0]:.3f} m): "
                     f"{_judge(gain, t['inconsistency_s1'], diff, se)}.")
    else:
        lines.append(f"- Temporal inconsistency at s=1: {_check(None)}.")
    best = _best_member(outcome)
    top_n = max(cfg.member_numbers)
    teachers = outcome.teachers.get(top_n, [])
    best_list = [best[1]] if best else []
    for metric in ("min_fde_6", "brier_min_fde_6"):
        target(f"{top_n}-member teachers vs the best member (chosen on val), {metric}",
               teachers, best_list, metric,
               t["ensemble_min_fde_6"] if metric == "min_fde_6" else 0.0, member_std[metric])
    for metric in ("min_fde_6", "min_fde_1", "brier_min_fde_6"):
        target(f"Student (full MISC) vs the best member (chosen on val), {metric}", misc,
               best_list, metric, t["student_vs_best_member"], member_std[metric])
    lines += ["", "The paper's other qualitative claims, checked on minFDE6 (K=6) and minFDE1:",
              ""]
    lines += _qualitative(cfg, outcome)
    return lines


def _direction(new: Sequence[Mapping[str, Any]], ref: Sequence[Mapping[str, Any]],
               metric: str) -> tuple[str, float, float]:
    """``("better" | "worse" | "within noise", diff, se)`` of ``new`` against ``ref``.

    ``diff`` is ref mean - new mean (lower metric values are better); a side wins only beyond
    twice the standard error. With no spread at all (single runs) the sign decides.
    """
    diff, se = _significant(new, ref, metric)
    if math.isnan(diff) or (se > 0 and abs(diff) <= 2 * se) or diff == 0:
        return "within noise", diff, se
    return ("better" if diff > 0 else "worse"), diff, se


def claim_verdict(directions: Mapping[str, str]) -> str:
    """One claim's verdict from its per-metric directions (``better``/``worse``/noise).

    Every metric better beyond 2 SE: reproduces; some better and none worse: partly; none
    beyond 2 SE either way: within noise; some worse and none better: does not reproduce;
    better on some and worse on others: mixed.
    """
    better = [m for m, d in directions.items() if d == "better"]
    worse = [m for m, d in directions.items() if d == "worse"]
    if better and worse:
        return f"**mixed** (better on {', '.join(better)}, worse on {', '.join(worse)})"
    if better:
        return "**reproduces**" if len(better) == len(directions) else \
            f"**partly** (better on {', '.join(better)} only; the rest within noise)"
    if worse:
        return f"**does not reproduce** (worse on {', '.join(worse)})"
    return "**within noise** (|difference| <= 2 SE on every metric)"


def _qualitative(cfg: AblationConfig, outcome: Outcome) -> list[str]:
    lines = []

    def runs(recipe: str) -> list[dict[str, Any]]:
        return _values(outcome, recipe, _row_seeds(cfg, recipe))

    def claim(text: str, better: str, worse: str) -> None:
        new, ref = runs(better), runs(worse)
        if not new or not ref:
            lines.append(f"- {text}: {_check(None)}.")
            return
        parts, directions = [], {}
        for metric, label in (("min_fde_6", "minFDE6"), ("min_fde_1", "minFDE1")):
            direction, diff, se = _direction(new, ref, metric)
            directions[label] = direction
            m_new, m_ref = _stats(new, metric)[0], _stats(ref, metric)[0]
            parts.append(f"{label} {m_ref:.3f} -> {m_new:.3f} ({_rel(m_new, m_ref)}, "
                         f"difference {diff:.3f} ± {se:.3f} SE)")
        lines.append(f"- {text}: {', '.join(parts)}: {claim_verdict(directions)}.")

    claim("Goal prediction helps (baseline -> + goal)", "t3-goal", "t3-baseline")
    claim("Refinement helps (+ goal -> + refinement)", "t3-goal-ref", "t3-goal")
    claim("Temporal consistency helps (+ refinement -> + temporal)", "t3-temporal",
          "t3-goal-ref")
    claim("Spatial consistency helps (+ temporal -> + spatial)", "t3-spatial", "t3-temporal")
    claim("TTC alone helps (+ refinement -> TTC alone)", "t3-ttc", "t3-goal-ref")
    claim("TTC on top of consistency helps (+ spatial -> full MISC)", "t3-misc", "t3-spatial")
    bb = cfg.other_backbone
    if bb:
        claim(f"Consistency as a plug-in on {bb}", f"t5-{bb}-consistency", f"t5-{bb}-base")
        claim(f"TTC as a plug-in on {bb}", f"t5-{bb}-ttc", f"t5-{bb}-base")
    t4 = {f"{m}/{s}": runs(f"t4-{m}-{s}") for m in cfg.matchings for s in cfg.similarities}
    planned = len(cfg.matchings) * len(cfg.similarities)
    t4 = {k: v for k, v in t4.items() if v}
    if len(t4) < 2:
        lines.append(f"- Table 4, paper's best is bidirectional/FDE: {_check(None)}.")
    else:
        means = {k: _stats(v, "min_fde_6")[0] for k, v in t4.items()}
        best = min(means, key=lambda k: means[k])
        spread = max(means.values()) - min(means.values())
        paper = "bidirectional/fde"
        if paper not in t4:
            verdict = _check(None)
        elif best == paper:
            second = min((k for k in means if k != paper), key=lambda k: means[k])
            direction = _direction(t4[paper], t4[second], "min_fde_6")[0]
            verdict = "**reproduces**" if direction == "better" else \
                f"**within noise** (the best, within 2 SE of {second})"
        else:
            direction = _direction(t4[paper], t4[best], "min_fde_6")[0]
            verdict = "**does not reproduce**" if direction == "worse" else \
                f"**within noise** (within 2 SE of the best, {best})"
        lines.append(f"- Table 4, paper's best is bidirectional/FDE: the best here is {best} "
                     f"(minFDE6 {means[best]:.3f}; spread over the {len(t4)} of {planned} "
                     f"variants measured {spread:.3f} m, means over seeds): {verdict}.")
    js = [(j, runs(f"j{j}-ttc")) for j in sorted(cfg.teacher_numbers)]
    js = [(j, v) for j, v in js if v]
    if len(js) > 1:
        direction, diff, se = _direction(js[-1][1], js[0][1], "min_fde_6")
        lines.append("- More teacher targets are better (minFDE6 " + ", ".join(
            f"J={j}: {_stats(v, 'min_fde_6')[0]:.3f}" for j, v in js)
            + f"; J={js[-1][0]} against J={js[0][0]}: difference {diff:.3f} ± {se:.3f} SE): "
            + claim_verdict({"minFDE6": direction}) + ".")
    ns = [(n, outcome.teachers[n]) for n in sorted(cfg.member_numbers) if outcome.teachers.get(n)]
    if len(ns) > 1:
        direction, diff, se = _direction(ns[-1][1], ns[0][1], "min_fde_6")
        lines.append("- Larger ensembles give better teachers (minFDE6 " + ", ".join(
            f"N={n}: {_stats(v, 'min_fde_6')[0]:.3f}" for n, v in ns)
            + f"; N={ns[-1][0]} against N={ns[0][0]}, over {len(ns[0][1])} and "
            f"{len(ns[-1][1])} draws: difference {diff:.3f} ± {se:.3f} SE): "
            + claim_verdict({"minFDE6": direction}) + ".")
    lines += ["", "Each claim compares the two rows' means over seeds: a metric counts as "
              "better or worse only where the difference exceeds twice its standard error "
              "(sqrt(s_a^2/n_a + s_b^2/n_b)), otherwise it is within noise."]
    return lines
