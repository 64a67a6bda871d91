"""One static HTML page per run: ``DIR/index.html`` and its images under ``DIR/img/``.

Sections, each from the run's own files (:mod:`teachers.report.inputs`):

1. the evaluation table (members, student, teachers as predictions), best value per column;
   on WOMD data (``womd_*`` keys in ``metrics.json``) also the official Waymo Open Motion
   metrics (soft mAP, mAP, miss rate; overall and at 3, 5 and 8 s), higher mAP best;
2. training curves of every run;
3. calibration of the mode scores (reliability, best-mode probability, brier - minFDE6);
4. minFDE1/6 by manoeuvre, junction and history speed;
5. a gallery: the worst scenarios by the student's minFDE6, random ones, and those where the
   teachers disagree most, all on one scale;
6. the teachers: spread, k-means inertia, ground truth within 2 m of a target or member mode;
7. Fig. 4, temporal inconsistency against the shift s.

Nothing on the page depends on the clock, the host or the order files were listed in, so the
same inputs give the same ``index.html`` and the same PNG bytes. The page loads no script,
font or style from elsewhere; its one inline script writes, once the page has loaded, how many
of its images decoded into ``data-images-ok`` / ``data-images-broken`` of the ``<html>``
element (what the browser test reads).
"""

from __future__ import annotations

import html
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from string import Template
from typing import Any

import numpy as np

from teachers.data.formats.shards import atomic_write_bytes, make_output_dir
from teachers.metrics import scoring
from teachers.metrics.displacement import fde
from teachers.metrics.horizons import horizon_caption
from teachers.metrics.names import (
    BRIER_MARGIN_6,
    BRIER_MIN_FDE_6_CAL,
    MODE_SPREAD,
    MODE_SPREAD_LATERAL,
    SCORE_TEMPERATURE,
    TABLE_COLUMNS,
    WOMD_MAP,
    WOMD_METRICS,
    WOMD_MISS_RATE,
    WOMD_OVERLAP_RATE,
    WOMD_SOFT_MAP,
    inconsistency_key,
    womd_key,
)
from teachers.metrics.subsets import near_intersection
from teachers.report import breakdown, calibration, figures, spread
from teachers.report.inputs import ModelOutputs, ReportInputs

#: Scenarios per gallery row.
GALLERY_SIZE = 6
#: Bins of the reliability diagram.
RELIABILITY_BINS = 10
#: Columns of the evaluation table, in order, with their headers.
COLUMNS = {**{key: label for key, label in TABLE_COLUMNS if key != BRIER_MARGIN_6},
           BRIER_MIN_FDE_6_CAL: "brier-minFDE6, T from val", SCORE_TEMPERATURE: "score T",
           MODE_SPREAD: "mode spread", MODE_SPREAD_LATERAL: "lateral spread"}
#: Columns without a "best" value (not set in bold).
UNRANKED = frozenset({SCORE_TEMPERATURE, MODE_SPREAD, MODE_SPREAD_LATERAL})
_SHIFT_KEY = re.compile(r"^inconsistency_s(\d+)$")
#: Headers of the official WOMD metrics (:data:`WOMD_METRICS`); higher mAP is better.
WOMD_LABELS = {WOMD_SOFT_MAP: "soft mAP", WOMD_MAP: "mAP", WOMD_MISS_RATE: "MR (WOMD)",
               WOMD_OVERLAP_RATE: "overlap rate"}
#: The WOMD metrics where higher is better.
_HIGHER_BETTER = frozenset({WOMD_SOFT_MAP, WOMD_MAP})
_WOMD_HORIZON_KEY = re.compile(r"^(womd_soft_map|womd_map|womd_mr|womd_overlap_rate)"
                               r"@([0-9.]+)s$")

_PAGE = Template("""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>$title</title>
<style>
body { font-family: sans-serif; margin: 1.5em auto; max-width: 1180px; color: #222;
       line-height: 1.4; padding: 0 1em; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 2em;
     border-bottom: 1px solid #ccc; } h3 { font-size: 1.0em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
td.best { font-weight: bold; background: #e3f4e3; }
tr.student td:first-child { color: #2ca02c; } tr.teachers td:first-child { color: #6a0dad; }
img { max-width: 100%; height: auto; }
.gallery { display: grid; grid-template-columns: repeat(3, 1fr); gap: 0.5em; }
.gallery figure { margin: 0; } .gallery figcaption { font-size: 0.8em; }
.note { color: #555; font-size: 0.9em; }
nav a { margin-right: 1em; }
</style>
</head>
<body>
<h1>$title</h1>
<p class="note">$subtitle</p>
<nav>$nav</nav>
$sections
<script>
window.addEventListener("load", function () {
  var images = Array.prototype.slice.call(document.images);
  var broken = images.filter(function (img) { return !(img.complete && img.naturalWidth > 0); });
  document.documentElement.setAttribute("data-images-ok", String(images.length - broken.length));
  document.documentElement.setAttribute("data-images-broken",
    broken.map(function (img) { return img.getAttribute("src"); }).join(" "));
});
</script>
</body>
</html>
""")


@dataclass(frozen=True)
class Section:
    """One section of the page: an anchor, a heading and its HTML body."""

    anchor: str
    title: str
    body: str


def _esc(text: object) -> str:
    return html.escape(str(text), quote=True)


def _num(value: float, digits: int = 3) -> str:
    return "" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]],
           row_classes: Sequence[str] | None = None,
           best: Sequence[Sequence[bool]] | None = None) -> str:
    """An HTML table; cells are already-escaped HTML."""
    out = ["<table>", "<tr>" + "".join(f"<th>{h}</th>" for h in header) + "</tr>"]
    for i, row in enumerate(rows):
        cls = f' class="{row_classes[i]}"' if row_classes else ""
        cells = []
        for j, cell in enumerate(row):
            mark = ' class="best"' if best and best[i][j] else ""
            cells.append(f"<td{mark}>{cell}</td>")
        out.append(f"<tr{cls}>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _img(src: str, alt: str) -> str:
    return f'<img src="{_esc(src)}" alt="{_esc(alt)}">'


class _Images:
    """PNG files of the page, written under ``DIR/img`` as they are made."""

    def __init__(self, out_dir: Path) -> None:
        self.dir = out_dir / "img"
        self.names: list[str] = []

    def add(self, name: str, png: bytes) -> str:
        atomic_write_bytes(self.dir / name, png)
        self.names.append(name)
        return f"img/{name}"

    def remove_stale(self) -> None:
        """Delete PNGs of an earlier report that this one did not write."""
        for path in sorted(self.dir.glob("*.png")):
            if path.name not in self.names:
                path.unlink()


def model_colors(inputs: ReportInputs) -> dict[str, str]:
    """Colour of every name on the page: members in order, the teachers, the student."""
    members: list[str] = []
    roles: dict[str, str] = {}
    names = [(n, r) for n, r in inputs.row_roles.items()] + \
        [(c.name, c.role) for c in inputs.curves] + [(m.name, m.role) for m in inputs.models]
    for name, role in names:
        roles.setdefault(name, role)
        if role == "member" and name not in members:
            members.append(name)
    return {name: figures.model_color(role, members.index(name) if name in members else 0)
            for name, role in roles.items()}


# ---------------------------------------------------------------------------------------------
# Per-scenario numbers


@dataclass(frozen=True, eq=False)
class Scored:
    """One model's per-scenario numbers on the scenarios with an observed final step.

    Every mode is picked by the scoring kernel (:mod:`teachers.metrics.scoring`), the one that
    ``teachers evaluate`` scores with; "top 6" is the top ``min(6, K)`` valid modes.

    Attributes:
        model: The model.
        probs: ``[S', K]`` its mode probabilities on those scenarios.
        mode_valid: ``[S', K]`` its real modes.
        fde_m: ``[S', K]`` FDE per mode, metres.
        min_fde_1_m: ``[S']`` FDE of the most probable mode, metres.
        min_fde_6_m: ``[S']`` minFDE over the six most probable modes, metres.
        best: ``[S']`` index of the lowest-FDE mode of all ``K`` (the reliability diagram's).
        best_prob: ``[S']`` its probability.
        best_6_prob: ``[S']`` the renormalised probability of the best of the top six.
        brier_penalty_6: ``[S']`` ``(1 - best_6_prob)^2``, brier-minFDE6 minus minFDE6.
        num_top_6: ``[S']`` valid modes among the top six.
    """

    model: ModelOutputs
    probs: np.ndarray
    mode_valid: np.ndarray
    fde_m: np.ndarray
    min_fde_1_m: np.ndarray
    min_fde_6_m: np.ndarray
    best: np.ndarray
    best_prob: np.ndarray
    best_6_prob: np.ndarray
    brier_penalty_6: np.ndarray
    num_top_6: np.ndarray


def score(model: ModelOutputs, gt_xy_m: np.ndarray, keep: np.ndarray) -> Scored:
    """Per-scenario FDE numbers of ``model`` on the scenarios ``keep`` ``[S]`` selects."""
    probs, valid = model.probs[keep], model.mode_valid[keep]
    fde_m = fde(model.pred_xy_m[keep], gt_xy_m[keep])
    rows, modes = np.arange(len(probs)), probs.shape[1]
    best = scoring.best_mode(fde_m, scoring.top_k_modes(probs, modes, valid), valid)
    top_1 = scoring.top_k_modes(probs, 1, valid)
    top_6 = scoring.top_k_modes(probs, min(6, modes), valid)
    best_6 = scoring.best_mode(fde_m, top_6, valid)
    best_6_prob, penalty_6 = scoring.brier_terms(probs, top_6, best_6, valid)
    return Scored(model, probs, valid, fde_m, fde_m[rows, top_1[:, 0]], fde_m[rows, best_6],
                  best, probs[rows, best], best_6_prob, penalty_6,
                  np.take_along_axis(valid, top_6, axis=1).sum(axis=1))


def scenario_groups(inputs: ReportInputs, keep: np.ndarray) -> dict[str, list[str | None]]:
    """Manoeuvre, junction and history-speed labels of the kept scenarios."""
    arrays = inputs.store.arrays
    steps = arrays["future_xy_m"].shape[1]
    turn, heading, speed = [], [], []
    for sc in inputs.scenarios:
        e, f = sc.history_steps - 1, sc.focal_index
        turn.append(sc.source_ids.get("turn"))
        end = e + steps
        ok = sc.valid[f, e] and sc.valid[f, end]
        change = float(sc.heading_rad[f, end] - sc.heading_rad[f, e]) if ok else 0.0
        heading.append(float(np.angle(np.exp(1j * change))))
        speed.append(float(np.linalg.norm(sc.velocity_mps[f, e])))
    lateral = arrays["future_xy_m"][:, -1, 1].astype(np.float64)
    kinds = breakdown.manoeuvres(turn, lateral, np.asarray(heading))
    path = np.concatenate([arrays["agent_xy_m"][:, 0, -1:], arrays["future_xy_m"]], axis=1)
    path_valid = np.concatenate([arrays["agent_valid"][:, 0, -1:], arrays["future_valid"]],
                                axis=1)
    junction = near_intersection(arrays["lane_xy_m"], arrays["lane_valid"],
                                 arrays["lane_is_intersection"], path, path_valid)
    index = np.flatnonzero(keep)
    speeds = breakdown.speed_bins(np.asarray(speed)[keep])
    return {"manoeuvre": [kinds[i] for i in index],
            "junction": ["near a junction" if junction[i] else "away from junctions"
                         for i in index],
            "history speed": list(speeds)}


# ---------------------------------------------------------------------------------------------
# Sections


def _horizon_note(evaluation: Mapping[str, Any]) -> str:
    """`` at a horizon of 3 s (30 steps at 10 Hz)`` from ``metrics.json``, where it says."""
    steps, rate = evaluation.get("horizon_steps"), evaluation.get("sample_rate_hz")
    if isinstance(steps, int) and isinstance(rate, int | float) and rate > 0:
        return f" at a horizon of {_esc(horizon_caption(steps, float(rate)))}"
    return ""


def table_section(inputs: ReportInputs) -> Section:
    """The evaluation table, best (lowest) displayed value per column in bold."""
    rows = inputs.evaluation["rows"]
    shifts = sorted({int(m.group(1)) for r in rows.values() for k in r
                     if (m := _SHIFT_KEY.match(k))})
    columns = {**{k: v for k, v in COLUMNS.items() if any(k in r for r in rows.values())},
               **{inconsistency_key(s): f"inconsistency s={s}" for s in shifts}}
    names = list(inputs.row_roles)
    cells = [[_num(rows[n].get(c, float("nan"))) for c in columns] for n in names]
    best = []
    for i in range(len(names)):
        marks = [False]
        for j, key in enumerate(columns):
            if key in UNRANKED:  # no value of a spread is the best one
                marks.append(False)
                continue
            shown = [float(cells[r][j]) for r in range(len(names)) if cells[r][j]]
            marks.append(bool(cells[i][j]) and bool(shown) and float(cells[i][j]) == min(shown))
        best.append(marks)
    role_label = {"baseline": "trivial baseline (no learning)", "member": "member",
                  "student": "student", "teachers": "teachers (targets as predictions)"}
    body_rows = [[_esc(n), *cells[i]] for i, n in enumerate(names)]
    header = ["model", *columns.values()]
    roles = [inputs.row_roles[n] for n in names]
    body = (f"<p>Split <strong>{_esc(inputs.split)}</strong> "
            f"({int(inputs.evaluation.get('num_scenarios', len(inputs.scenarios)))} "
            "scenarios), from <code>metrics.json</code> of <code>teachers evaluate</code>"
            f"{_horizon_note(inputs.evaluation)}; "
            "metres (MR: fraction), lower is better, the best value of each column in "
            "bold; mode spread: the mean distance between two modes' end points (lateral: "
            "across the focal heading), where neither lower nor higher is better.</p>\n"
            + _table(header, body_rows, roles, best) +
            "\n<p class=\"note\">Rows: " + ", ".join(
                f"{_esc(n)} = {role_label[r]}" for n, r in zip(names, roles, strict=True)) +
            ".</p>")
    return Section("table", "1. Members, teachers and the student",
                   body + womd_table(rows, names, roles))


def womd_table(rows: Mapping[str, Mapping[str, float]], names: Sequence[str],
               roles: Sequence[str]) -> str:
    """The official Waymo Open Motion metrics of the rows that have them, as HTML.

    Columns: soft mAP, mAP, miss rate and overlap rate averaged over the horizons, then at
    each horizon (``womd_map@3s`` ...); the best value per column in bold (the highest mAP, the
    lowest miss and overlap rates). Rows without any of them (the trivial baselines) are left
    out; the overlap rate's columns exist only where a row has it (scenarios with box sizes).

    Returns:
        The paragraph and table; "" where no row has a ``womd_*`` metric (every other dataset).
    """
    keep = [i for i, n in enumerate(names) if any(k.startswith("womd_") for k in rows[n])]
    if not keep:
        return ""
    horizons = sorted({float(m.group(2)) for i in keep for k in rows[names[i]]
                       if (m := _WOMD_HORIZON_KEY.match(k))})
    columns: dict[str, tuple[str, str]] = {}
    for label in [None, *(f"{h:g}s" for h in horizons)]:
        for metric in WOMD_METRICS:
            key = womd_key(metric, label)
            if any(key in rows[names[i]] for i in keep):
                columns[key] = (metric, WOMD_LABELS[metric] + (f" @{label}" if label else ""))
    cells = [[_num(rows[names[i]].get(c, float("nan"))) for c in columns] for i in keep]
    best = []
    for r in range(len(keep)):
        marks = [False]
        for j, (metric, _) in enumerate(columns.values()):
            shown = [float(row[j]) for row in cells if row[j]]
            pick = max if metric in _HIGHER_BETTER else min
            marks.append(bool(cells[r][j]) and float(cells[r][j]) == pick(shown))
        best.append(marks)
    body_rows = [[_esc(names[i]), *cells[r]] for r, i in enumerate(keep)]
    return ("\n<h3>Waymo Open Motion metrics</h3>\n<p>The challenge's official metrics "
            "(<code>teachers/metrics/womd.py</code>) of the same rows at 2 Hz: soft mAP and "
            "mAP (higher is better), the miss rate with speed-scaled lateral and "
            "longitudinal thresholds and, where the scenarios hold box sizes, the overlap "
            "rate (the share of objects whose most confident mode's box overlaps another "
            "object's recorded box; both lower is better), the mean over the object types "
            "present; without a horizon, the mean over the horizons. The best value of each "
            "column in bold. mAP rewards confidences that rank the right mode first, which "
            "minFDE does not see, so an aggregation of the teachers can win on one and lose "
            "on the other.</p>\n"
            + _table(["model", *(label for _, label in columns.values())], body_rows,
                     [roles[i] for i in keep], best))


def curves_section(inputs: ReportInputs, images: _Images, colors: Mapping[str, str]) -> Section:
    """Training curves from every run's ``metrics.csv``."""
    if not inputs.curves:
        return Section("curves", "2. Training curves",
                       "<p>No run directories given.</p>")
    src = images.add("training_curves.png", figures.draw(figures.training_curves,
                                                         inputs.curves, colors))
    runs = ", ".join(f"{_esc(c.name)} ({c.role}, {len(c.epochs)} epochs)" for c in inputs.curves)
    body = (f"<p>Per epoch, from each run's <code>metrics.csv</code>: the training loss terms "
            f"and the validation minFDE1, minFDE6 and brier-minFDE6. Runs: {runs}.</p>\n"
            + _img(src, "training curves"))
    return Section("curves", "2. Training curves", body)


def calibration_section(scored: Sequence[Scored], images: _Images,
                        colors: Mapping[str, str]) -> Section:
    """Reliability diagram, best-mode probability histogram, brier - minFDE6 per model."""
    if not scored:
        return Section("scores", "3. Do the scores mean anything",
                       "<p>No per-scenario predictions given.</p>")
    tables, rows = {}, []
    for s in scored:
        m = s.model
        table = calibration.reliability_table(s.probs, s.best, RELIABILITY_BINS, s.mode_valid)
        tables[m.name] = table
        uniform_penalty = (1.0 - 1.0 / s.num_top_6) ** 2  # equal scores over the top six
        rows.append([_esc(m.name), str(int(m.mode_valid.sum(axis=1).max())),
                     _num(float(s.min_fde_6_m.mean())), _num(float(s.brier_penalty_6.mean())),
                     _num(float((s.min_fde_6_m + s.brier_penalty_6).mean())),
                     _num(float(uniform_penalty.mean())), _num(float(s.best_6_prob.mean())),
                     _num(calibration.expected_calibration_error(table))])
    rel = images.add("reliability.png", figures.draw(figures.reliability, tables, colors))
    uniform = {s.model.name: 1.0 / float(s.model.mode_valid.sum(axis=1).mean()) for s in scored}
    hist = images.add("best_mode_probability.png", figures.draw(
        figures.best_mode_histogram, {s.model.name: s.best_prob for s in scored}, uniform,
        colors))
    header = ["model", "K", "minFDE6", "mean (1 - p_best)²", "brier-minFDE6",
              "(1 - 1/K)² (equal scores)", "mean p_best", "ECE"]
    body = ("<p>The best mode is the lowest-FDE one. The reliability diagram bins every mode by "
            "its predicted probability and shows how often a mode of that bin is the best one; "
            "a model whose scores mean something lies on the diagonal. brier-minFDE6 = minFDE6 "
            "+ mean (1 - p_best)², p_best the best mode's probability among the six most "
            "probable, renormalised: scores at chance cost (1 - 1/K)². ECE: the count-weighted "
            f"mean gap between bin probability and hit rate ({RELIABILITY_BINS} bins).</p>\n"
            + _table(header, rows) + "\n" + _img(rel, "reliability diagram") +
            _img(hist, "histogram of the best mode's probability"))
    return Section("scores", "3. Do the scores mean anything", body)


def breakdown_section(scored: Sequence[Scored], groups: Mapping[str, list[str | None]],
                      images: _Images, colors: Mapping[str, str]) -> Section:
    """minFDE1/6 per manoeuvre, junction and history-speed group, per model."""
    if not scored:
        return Section("failures", "4. Where it fails", "<p>No per-scenario predictions "
                       "given.</p>")
    orders = {"manoeuvre": list(breakdown.MANOEUVRES),
              "junction": ["near a junction", "away from junctions"],
              "history speed": breakdown.speed_bin_labels()}
    parts = ["<p>minFDE1 and minFDE6 (m) over the scenarios of each group. Manoeuvre: the turn "
             "recorded by the simulator (straight / left / right / u-turn, from the heading "
             "change over the future), a straight window whose ground-truth end lies "
             f"&ge; {breakdown.LANE_CHANGE_OFFSET_M:g} m to the side with a heading change "
             "&le; 10&deg; counted as a lane change; junction: the focal path passes within "
             "5 m of a junction lane; history speed: the focal speed at the last observed "
             "step.</p>"]
    for kind, labels in groups.items():
        names = [g for g, _, _ in breakdown.group_means(np.zeros(len(labels)), labels,
                                                        orders[kind])]
        if not names:
            parts.append(f"<h3>By {kind}</h3><p>No scenario records a {kind}.</p>")
            continue
        counts = {g: c for g, c, _ in breakdown.group_means(np.zeros(len(labels)), labels,
                                                             names)}
        values: dict[str, dict[str, list[float]]] = {"minFDE1": {}, "minFDE6": {}}
        rows = []
        for s in scored:
            for metric, per in (("minFDE1", s.min_fde_1_m), ("minFDE6", s.min_fde_6_m)):
                means = {g: v for g, _, v in breakdown.group_means(per, labels, names)}
                values[metric][s.model.name] = [means[g] for g in names]
        for g_index, g in enumerate(names):
            rows.append([_esc(g), str(counts[g])] + [
                f"{_num(values['minFDE1'][s.model.name][g_index], 2)} / "
                f"{_num(values['minFDE6'][s.model.name][g_index], 2)}" for s in scored])
        ticks = [f"{g} ({counts[g]})" for g in names]
        src = images.add(f"breakdown_{kind.replace(' ', '_')}.png", figures.draw(
            figures.grouped_bars, ticks, values, colors, f"by {kind}"))
        parts.append(f"<h3>By {kind}</h3>" + _table(
            [kind, "scenarios", *[f"{_esc(s.model.name)}<br>minFDE1 / 6" for s in scored]],
            rows) + _img(src, f"minFDE by {kind}"))
    return Section("failures", "4. Where it fails", "\n".join(parts))


def _pick(values: np.ndarray, count: int) -> list[int]:
    """Indices of the ``count`` largest values (ties: the earlier scenario first)."""
    return [int(i) for i in np.argsort(-values, kind="stable")[:count]]


def gallery_section(inputs: ReportInputs, scored: Sequence[Scored], keep: np.ndarray,
                    spread_m: np.ndarray | None, seed: int, images: _Images) -> Section:
    """Worst, random and most-disputed scenarios, drawn on one scale."""
    kept = np.flatnonzero(keep)
    by_role = {s.model.role: s for s in scored}
    ranker = by_role.get("student") or by_role.get("teachers") or (scored[0] if scored else None)
    rows: list[tuple[str, str, list[int]]] = []
    if ranker is not None:
        worst = [int(kept[i]) for i in _pick(ranker.min_fde_6_m, GALLERY_SIZE)]
        rows.append(("worst", f"The {len(worst)} worst scenarios by {ranker.model.name}'s "
                     "minFDE6", worst))
    rng = np.random.default_rng(seed)
    chosen = rng.choice(len(kept), size=min(GALLERY_SIZE, len(kept)), replace=False)
    rows.append(("random", f"{len(chosen)} random scenarios (seed {seed})",
                 sorted(int(kept[i]) for i in chosen)))
    if spread_m is not None:
        disputed = _pick(spread_m[kept], GALLERY_SIZE)
        rows.append(("disputed", f"The {len(disputed)} scenarios where the teachers disagree "
                     "most (largest spread of the targets)", [int(kept[i]) for i in disputed]))
    arrays = inputs.store.arrays
    overlays = {i: _overlays(inputs, i) for _, _, idx in rows for i in idx}
    centres, half = {}, 15.0
    for i, over in overlays.items():
        pts = np.concatenate([over["gt_xy"], over["history_xy"]] +
                             [np.asarray(over[k]).reshape(-1, 2)
                              for k in ("teacher_xy", "student_xy") if k in over])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centres[i] = (lo + hi) / 2
        half = max(half, float((hi - lo).max()) / 2 + 5.0)
    half = min(half, 150.0)
    parts = [f"<p>Each scenario in its focal agent frame (the vehicle at the origin heading "
             f"along +x), all panels {2 * half:.0f} m wide: lanes (junction lanes in yellow), "
             "other agents' histories (blue), the focal history (orange) and ground truth "
             "(red), every member's modes (faint), the teacher targets (purple, width and "
             "label: confidence) and the student (green dashed, width and label: mode "
             "probability).</p>"]
    for key, caption, indices in rows:
        parts.append(f"<h3>{_esc(caption)}</h3><div class=\"gallery\">")
        for rank, i in enumerate(indices):
            sc = inputs.scenarios[i]
            over = overlays[i]
            numbers = ", ".join(f"{_esc(s.model.name)} minFDE6 "
                                f"{s.min_fde_6_m[int(np.searchsorted(kept, i))]:.2f} m"
                                for s in scored if s.model.role != "member")
            src = images.add(f"gallery_{key}_{rank}.png", figures.draw(
                figures.scenario_panel, sc, arrays["origin_xy_m"][i],
                float(arrays["rotation_rad"][i]), over, centres[i], half, sc.scenario_id))
            parts.append(f"<figure>{_img(src, sc.scenario_id)}<figcaption>"
                         f"{_esc(sc.scenario_id)}{': ' + numbers if numbers else ''}"
                         "</figcaption></figure>")
        parts.append("</div>")
    return Section("gallery", "5. Gallery", "\n".join(parts))


def _overlays(inputs: ReportInputs, i: int) -> dict[str, Any]:
    """Focal-frame overlays of scenario ``i`` for :func:`figures.scenario_panel`."""
    arrays = inputs.store.arrays
    ok = arrays["future_valid"][i]
    hist_ok = arrays["agent_valid"][i, 0]
    out: dict[str, Any] = {"gt_xy": arrays["future_xy_m"][i][ok].astype(np.float64),
                           "history_xy": arrays["agent_xy_m"][i, 0][hist_ok].astype(np.float64)}
    members = [m.pred_xy_m[i] for m in inputs.models if m.role == "member"]
    if members:
        out["members_xy"] = np.stack(members)
    for m in inputs.models:
        valid = m.mode_valid[i]
        if m.role == "teachers":
            out["teacher_xy"], out["teacher_conf"] = m.pred_xy_m[i][valid], m.probs[i][valid]
        elif m.role == "student":
            out["student_xy"], out["student_prob"] = m.pred_xy_m[i], m.probs[i]
    return out


def teachers_section(inputs: ReportInputs, keep: np.ndarray, images: _Images,
                     ) -> tuple[Section, np.ndarray | None]:
    """Teacher spread, k-means inertia and ground-truth coverage; returns the spread too."""
    teachers = next((m for m in inputs.models if m.role == "teachers"), None)
    if teachers is None:
        return Section("teachers", "6. Teachers", "<p>No teacher targets given.</p>"), None
    spread_m = spread.target_spread_m(teachers.pred_xy_m, teachers.probs, teachers.mode_valid)
    members = [m for m in inputs.models if m.role == "member"]
    gt = inputs.store.arrays["future_xy_m"][keep]
    coverage = {"teacher target": float(spread.within_radius(
        teachers.pred_xy_m[keep], teachers.mode_valid[keep], gt).mean())}
    inertia = None
    rows = [["teacher spread (m)", *_summary(spread_m)]]
    if members:
        traj = np.concatenate([m.pred_xy_m for m in members], axis=1)
        weights = np.concatenate([m.probs for m in members], axis=1) / len(members)
        inertia = spread.kmeans_inertia_m2(traj, weights, teachers.pred_xy_m,
                                           teachers.mode_valid)
        rows.append(["k-means inertia (m²)", *_summary(inertia)])
        coverage["member mode"] = float(spread.within_radius(
            traj[keep], np.ones(traj[keep].shape[:2], bool), gt).mean())
    for m in inputs.models:
        if m.role == "student":
            coverage["student mode"] = float(spread.within_radius(
                m.pred_xy_m[keep], m.mode_valid[keep], gt).mean())
    src = images.add("teachers.png", figures.draw(figures.teacher_distributions,
                                                  spread_m, inertia, coverage))
    cover_rows = [[_esc(f"some {name}"), _num(value)] for name, value in coverage.items()]
    body = ("<p>Per scenario: the teachers' spread (confidence-weighted RMS distance of the "
            "target end points from their weighted mean) and the weighted k-means inertia of "
            "the members' trajectories around the targets (squared distance summed over the "
            "steps, weights = each member's scores over the members; the target shards carry "
            "no inertia, so it is computed here from the prediction and target shards).</p>\n"
            + _table(["per scenario", "mean", "median", "max"], rows) +
            "<p>How often the ground-truth end lies within "
            f"{spread.COVERAGE_RADIUS_M:g} m of the end of ...</p>\n" +
            _table(["candidate", "fraction of scenarios"], cover_rows) + "\n" +
            _img(src, "teacher spread, inertia and coverage"))
    return Section("teachers", "6. Teachers", body), spread_m


def _summary(values: np.ndarray) -> list[str]:
    return [_num(float(np.mean(values))), _num(float(np.median(values))),
            _num(float(np.max(values)))]


def inconsistency_section(inputs: ReportInputs, images: _Images,
                          colors: Mapping[str, str]) -> Section:
    """Fig. 4 from the evaluation's ``inconsistency_s*`` columns."""
    curves: dict[str, dict[int, float]] = {}
    for name in inputs.row_roles:
        row = inputs.evaluation["rows"][name]
        curve = {int(m.group(1)): float(v) for k, v in row.items()
                 if (m := _SHIFT_KEY.match(k))}
        if curve:
            curves[name] = curve
    if not curves:
        return Section("fig4", "7. Temporal inconsistency (Fig. 4)",
                       "<p>The evaluation ran without <code>--max-shift</code>.</p>")
    src = images.add("inconsistency.png", figures.draw(figures.inconsistency, curves, colors))
    body = ("<p>Average L2 distance (m) between the overlapping waypoints of the predictions "
            "for a window and the window shifted by s frames, per matched mode, as "
            "<code>teachers evaluate --max-shift</code> measured it.</p>\n"
            + _img(src, "temporal inconsistency against the shift"))
    return Section("fig4", "7. Temporal inconsistency (Fig. 4)", body)


# ---------------------------------------------------------------------------------------------
# The page


def render(inputs: ReportInputs, out_dir: Path, seed: int = 0) -> Path:
    """Write ``out_dir/index.html`` and ``out_dir/img/*.png``; return the page's path.

    Args:
        inputs: What the page shows.
        out_dir: Output directory (created; PNGs of an earlier report it no longer shows are
            removed from ``out_dir/img``).
        seed: Seed of the random gallery row.

    Raises:
        OutputPathError: ``out_dir`` cannot be created or written.
    """
    make_output_dir(out_dir)
    images = _Images(out_dir)
    colors = model_colors(inputs)
    keep = inputs.store.arrays["future_valid"][:, -1].astype(bool) if inputs.scenarios \
        else np.zeros(0, bool)
    gt = inputs.store.arrays["future_xy_m"] if inputs.scenarios else np.zeros((0, 1, 2))
    scored = [score(m, gt, keep) for m in inputs.models] if keep.any() else []
    groups = scenario_groups(inputs, keep) if keep.any() else {}
    teachers, spread_m = teachers_section(inputs, keep, images)
    sections = [table_section(inputs), curves_section(inputs, images, colors),
                calibration_section(scored, images, colors),
                breakdown_section(scored, groups, images, colors),
                gallery_section(inputs, scored, keep, spread_m, seed, images) if keep.any()
                else Section("gallery", "5. Gallery", "<p>No scenario to draw.</p>"),
                teachers, inconsistency_section(inputs, images, colors)]
    excluded = int((~keep).sum())
    subtitle = (f"Split {_esc(inputs.split)} ({_esc(inputs.shards)}): {len(inputs.scenarios)} "
                f"scenarios" + (f", {excluded} without an observed final step left out of the "
                                "per-scenario sections" if excluded else "") +
                "; models: " + (", ".join(f"{_esc(m.name)} ({m.role})" for m in inputs.models)
                                or "none with predictions") + ".")
    page = _PAGE.substitute(
        title=_esc(f"teachers report: {inputs.split}"), subtitle=subtitle,
        nav="".join(f'<a href="#{s.anchor}">{_esc(s.title)}</a>' for s in sections),
        sections="\n".join(f'<h2 id="{s.anchor}">{_esc(s.title)}</h2>\n{s.body}'
                           for s in sections))
    images.remove_stale()
    path = out_dir / "index.html"
    atomic_write_bytes(path, page.encode())
    return path
