"""The report's figures: matplotlib (Agg) from computed arrays to PNG bytes.

Every figure is drawn under fixed rc settings and saved without the ``Software`` metadata
entry, so the same numbers give the same bytes. Colours follow ``teachers plot``: teacher
targets purple, the student green, the ground truth red, members from the rest of ``tab10``.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from teachers.data.formats.scenario import Scenario
from teachers.data.view.features import to_frame
from teachers.metrics.names import BRIER_MIN_FDE_6, MIN_FDE_1, MIN_FDE_6

TEACHER_COLOR = "#6a0dad"
STUDENT_COLOR = "#2ca02c"
TRUTH_COLOR = "#d62728"
HISTORY_COLOR = "#e6a100"
AGENT_COLOR = "#5a7fa8"
#: tab10 without the student's green, the teachers' purple and the ground truth's red.
MEMBER_COLORS = ("#1f77b4", "#ff7f0e", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
_RC: dict[str, Any] = {"svg.hashsalt": "teachers-report", "font.size": 8.0, "axes.titlesize": 9.0,
       "figure.dpi": 100.0, "savefig.dpi": 100.0, "path.simplify": True}


#: The trivial baselines (constant velocity, its fan) in every figure: grey.
BASELINE_COLOR = "#7f7f7f"


def model_color(role: str, index: int) -> str:
    """The colour of a model: a member's by its index, the teachers' and the student's fixed."""
    if role == "teachers":
        return TEACHER_COLOR
    if role == "student":
        return STUDENT_COLOR
    if role == "baseline":
        return BASELINE_COLOR
    return MEMBER_COLORS[index % len(MEMBER_COLORS)]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig: Any) -> bytes:
    """The figure as PNG bytes with fixed metadata; closes it."""
    plt = _pyplot()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", metadata={"Software": None})
    plt.close(fig)
    return buffer.getvalue()


def _figure(rows: int, cols: int, width_in: float, height_in: float) -> tuple[Any, Any]:
    plt = _pyplot()
    fig, axes = plt.subplots(rows, cols, figsize=(width_in, height_in), squeeze=False,
                             layout="constrained")
    return fig, axes


def draw(make: Any, *args: Any, **kwargs: Any) -> bytes:
    """Run a figure function under the report's fixed rc settings; return its PNG bytes."""
    import matplotlib

    with matplotlib.rc_context(_RC):  # type: ignore[arg-type]
        return _png(make(*args, **kwargs))


@dataclass(frozen=True)
class CurvePanel:
    """One panel of :func:`training_curves`.

    Attributes:
        column: The ``metrics.csv`` column drawn (e.g. ``val_brier_min_fde_6``).
        title: The panel's title.
        ylabel: Its y axis label.
    """

    column: str
    title: str
    ylabel: str


def curve_panels(curves: Sequence[Any]) -> list[CurvePanel]:
    """The default panels: every train loss term, then val minFDE1/6 and brier-minFDE6."""
    columns = sorted({c for run in curves for c in run.columns if c.startswith("train_")})
    columns += [c for c in (f"val_{key}" for key in (MIN_FDE_1, MIN_FDE_6, BRIER_MIN_FDE_6))
                if any(c in run.columns for run in curves)]
    return [CurvePanel(c, c.replace("_", " "), "m" if c.startswith("val_") else "loss")
            for c in columns]


def training_curves(curves: Sequence[Any], colors: Mapping[str, str],
                    panels: Sequence[CurvePanel] | None = None,
                    marks: Mapping[str, Sequence[int]] | None = None,
                    panel_in: tuple[float, float] = (2.75, 2.4), per_row: int = 4) -> Any:
    """Curves per epoch, one line per run, one panel per column, ``per_row`` panels a row.

    Args:
        curves: One run each (``name``, ``role``, ``epochs``, ``columns``, as
            :class:`teachers.report.inputs.RunCurves`). ``role`` ``"student"``: a bold line with
            dots; ``"mean"`` (a mean over runs): a plain line; else a thin line with dots.
        colors: Run name -> colour.
        panels: The panels (default :func:`curve_panels`: train loss terms and val metrics).
        marks: Run name -> epochs (as in ``epochs``) to mark with a dot, e.g. best epochs.
        panel_in: Width and height of one panel, inches.
        per_row: Panels per row.
    """
    panels = curve_panels(curves) if panels is None else list(panels)
    rows = max(1, -(-len(panels) // per_row))
    fig, axes = _figure(rows, per_row, panel_in[0] * per_row, panel_in[1] * rows)
    for ax, panel in zip(axes.flat, panels, strict=False):
        for run in curves:
            if panel.column not in run.columns:
                continue
            student = run.role == "student"
            color = colors.get(run.name, "#444444")
            values = run.columns[panel.column]
            style = "o-" if student else ("-" if run.role == "mean" else ".-")
            ax.plot(run.epochs, values, style, color=color, lw=2.0 if student else 1.0,
                    ms=3, label=run.name)
            marked = [i for i, epoch in enumerate(run.epochs)
                      if epoch in (marks or {}).get(run.name, ())]
            if marked:
                ax.plot([run.epochs[i] for i in marked], [values[i] for i in marked], "o",
                        color=color, ms=4)
        ax.set_title(panel.title)
        ax.set_xlabel("epoch")
        ax.set_ylabel(panel.ylabel)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    if curves:
        axes.flat[0].legend(fontsize=6)
    return fig


def reliability(tables: Mapping[str, Mapping[str, np.ndarray]],
                colors: Mapping[str, str]) -> Any:
    """Reliability diagram: per model, mean predicted probability against hit rate per bin."""
    fig, axes = _figure(1, 1, 5.0, 4.2)
    ax = axes[0, 0]
    ax.plot([0, 1], [0, 1], ":", color="#888888", lw=1.0, label="calibrated")
    for name, table in tables.items():
        used = table["count"] > 0
        ax.plot(table["mean_prob"][used], table["hit_rate"][used], "o-", ms=3,
                color=colors.get(name, "#444444"), lw=1.2, label=name)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("predicted mode probability (bin mean)")
    ax.set_ylabel("fraction of modes that are the lowest-FDE mode")
    ax.set_title("reliability of the mode scores")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    return fig


def best_mode_histogram(best_prob: Mapping[str, np.ndarray], uniform: Mapping[str, float],
                        colors: Mapping[str, str]) -> Any:
    """Histogram of the probability given to the lowest-FDE mode, one outline per model."""
    fig, axes = _figure(1, 1, 5.0, 4.2)
    ax = axes[0, 0]
    bins = np.linspace(0.0, 1.0, 21)
    for name, values in best_prob.items():
        color = colors.get(name, "#444444")
        ax.hist(values, bins=bins, histtype="step", lw=1.4, color=color, label=name,
                weights=np.full(len(values), 1.0 / max(len(values), 1)))
        if name in uniform:
            ax.axvline(uniform[name], color=color, ls=":", lw=0.8)
    ax.set_xlabel("probability of the lowest-FDE mode (dotted: 1/K)")
    ax.set_ylabel("fraction of scenarios")
    ax.set_title("how much the best mode is believed")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    return fig


def grouped_bars(groups: Sequence[str], values: Mapping[str, Mapping[str, Sequence[float]]],
                 colors: Mapping[str, str], title: str) -> Any:
    """Bars of minFDE1 and minFDE6 per group, one bar per model.

    Args:
        groups: Group labels (x axis), e.g. ``"left (12)"``.
        values: Metric name -> model -> one value per group (NaN: no bar).
        colors: Model -> colour.
        title: Figure title.
    """
    fig, axes = _figure(1, len(values), 5.0 * len(values), 3.4)
    for ax, (metric, per_model) in zip(axes.flat, values.items(), strict=True):
        width = 0.8 / max(len(per_model), 1)
        x = np.arange(len(groups))
        for i, (name, series) in enumerate(per_model.items()):
            ax.bar(x + (i - (len(per_model) - 1) / 2) * width, series, width,
                   color=colors.get(name, "#444444"), label=name)
        ax.set_xticks(x, list(groups), rotation=20, ha="right")
        ax.set_ylabel(f"{metric} (m)")
        ax.set_title(f"{title}: {metric}")
        ax.grid(alpha=0.3, axis="y")
    axes.flat[0].legend(fontsize=6)
    return fig


def teacher_distributions(spread_m: np.ndarray, inertia_m2: np.ndarray | None,
                          coverage: Mapping[str, float]) -> Any:
    """Histograms of teacher spread and k-means inertia; within-2 m rates as bars."""
    panels = 3 if inertia_m2 is not None else 2
    fig, axes = _figure(1, panels, 4.0 * panels, 3.2)
    ax = axes[0, 0]
    ax.hist(spread_m, bins=20, color=TEACHER_COLOR, alpha=0.8)
    ax.set_xlabel("teacher spread: weighted RMS of target ends (m)")
    ax.set_ylabel("scenarios")
    ax.set_title("how far the teachers disagree")
    ax.grid(alpha=0.3)
    if inertia_m2 is not None:
        ax = axes[0, 1]
        ax.hist(inertia_m2, bins=20, color="#8c564b", alpha=0.8)
        ax.set_xlabel("k-means inertia of the members around the targets (m²)")
        ax.set_ylabel("scenarios")
        ax.set_title("how well J targets summarise the members")
        ax.grid(alpha=0.3)
    ax = axes[0, panels - 1]
    names = list(coverage)
    ax.bar(names, [coverage[n] for n in names],
           color=[TEACHER_COLOR if "teacher" in n else AGENT_COLOR for n in names])
    for i, name in enumerate(names):
        ax.annotate(f"{coverage[name]:.2f}", (i, coverage[name]), ha="center", va="bottom")
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("fraction of scenarios")
    ax.set_title("ground truth end within 2 m of some ...")
    ax.grid(alpha=0.3, axis="y")
    return fig


def inconsistency(curves: Mapping[str, Mapping[int, float]], colors: Mapping[str, str],
                  spread: Mapping[str, Mapping[int, float]] | None = None,
                  styles: Mapping[str, str] | None = None,
                  title: str = "Fig. 4: inconsistency against the shift") -> Any:
    """Fig. 4: temporal inconsistency (m) against the shift s, one line per model.

    Args:
        curves: Model -> shift s (frames) -> inconsistency, metres.
        colors: Model -> colour.
        spread: Model -> s -> its error bar (e.g. the std over seeds), metres; none drawn
            without it.
        styles: Model -> matplotlib format string (default ``"o-"``).
        title: The figure's title.
    """
    fig, axes = _figure(1, 1, 5.5, 3.8)
    ax = axes[0, 0]
    shifts: set[int] = set()
    for name, curve in curves.items():
        s = sorted(curve)
        shifts.update(s)
        color = colors.get(name, "#444444")
        style = (styles or {}).get(name, "o-")
        lw = 2.0 if color == STUDENT_COLOR else 1.2
        if spread is None:
            ax.plot(s, [curve[k] for k in s], style, ms=4, color=color, lw=lw, label=name)
        else:
            ax.errorbar(s, [curve[k] for k in s], yerr=[spread[name][k] for k in s],
                        fmt=style, ms=4, color=color, lw=lw, capsize=3, label=name)
    ax.set_xticks(sorted(shifts))
    ax.set_xlabel("time shift s (frames)")
    ax.set_ylabel("temporal inconsistency, L2 (m)")
    ax.set_ylim(bottom=0)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    return fig


def scenario_panel(scenario: Scenario, origin_xy_m: np.ndarray, rotation_rad: float,
                   overlays: Mapping[str, Any], centre_xy_m: np.ndarray, half_width_m: float,
                   title: str) -> Any:
    """One scenario as ``teachers plot`` draws it, in the focal agent frame.

    Args:
        scenario: The scenario (source frame).
        origin_xy_m: ``[2]`` focal frame origin in the source frame.
        rotation_rad: Focal frame rotation.
        overlays: In the focal frame, metres: ``members_xy`` ``[N, K, T, 2]``;
            ``teacher_xy`` ``[J, T, 2]`` with ``teacher_conf`` ``[J]``; ``student_xy``
            ``[K, T, 2]`` with ``student_prob`` ``[K]``; ``gt_xy`` ``[T', 2]`` (valid steps).
        centre_xy_m: ``[2]`` centre of the view, focal frame.
        half_width_m: Half the view's side, metres (the same for every panel of a page).
        title: Panel title.
    """
    fig, axes = _figure(1, 1, 4.2, 4.2)
    ax = axes[0, 0]
    e, f = scenario.history_steps - 1, scenario.focal_index
    for i, line in enumerate(scenario.lanes.centerlines_m):
        pts = to_frame(line, origin_xy_m, rotation_rad)
        junction = bool(scenario.lanes.is_intersection[i])
        ax.plot(pts[:, 0], pts[:, 1], color="#d9a441" if junction else "#b0b0b0", lw=0.9,
                zorder=1)
    xy = to_frame(scenario.xy_m, origin_xy_m, rotation_rad)
    for a in range(scenario.num_agents):
        ok = scenario.valid[a, : e + 1]
        if a == f or not ok.any():
            continue
        pts = xy[a, : e + 1][ok]
        ax.plot(pts[:, 0], pts[:, 1], color=AGENT_COLOR, lw=1.0, alpha=0.7, zorder=2)
        ax.scatter(pts[-1:, 0], pts[-1:, 1], color=AGENT_COLOR, s=8, zorder=2)
    hist = xy[f, : e + 1][scenario.valid[f, : e + 1]]
    ax.plot(hist[:, 0], hist[:, 1], color=HISTORY_COLOR, lw=2.5, label="history", zorder=4)
    members = np.asarray(overlays.get("members_xy", np.zeros((0, 0, 0, 2))))
    for n, modes in enumerate(members):
        for k, traj in enumerate(modes):
            ax.plot(traj[:, 0], traj[:, 1], color=model_color("member", n), lw=0.7, alpha=0.35,
                    label="members" if n == 0 and k == 0 else None, zorder=3)
    if "teacher_xy" in overlays:
        for j, (traj, conf) in enumerate(zip(overlays["teacher_xy"], overlays["teacher_conf"],
                                             strict=True)):
            ax.plot(traj[:, 0], traj[:, 1], color=TEACHER_COLOR, lw=0.8 + 6.0 * float(conf),
                    alpha=0.85, label="teachers (width: confidence)" if j == 0 else None,
                    zorder=6)
            ax.annotate(f"{float(conf):.2f}", traj[-1], fontsize=7, color=TEACHER_COLOR,
                        fontweight="bold", zorder=8)
    if "student_xy" in overlays:
        for k, (traj, prob) in enumerate(zip(overlays["student_xy"], overlays["student_prob"],
                                             strict=True)):
            ax.plot(traj[:, 0], traj[:, 1], "--", color=STUDENT_COLOR,
                    lw=0.8 + 4.0 * float(prob), label="student" if k == 0 else None, zorder=7)
            ax.annotate(f"{float(prob):.2f}", traj[-1], fontsize=6, color=STUDENT_COLOR,
                        zorder=8)
    gt = np.asarray(overlays["gt_xy"])
    ax.plot(gt[:, 0], gt[:, 1], color=TRUTH_COLOR, lw=2.5, label="ground truth", zorder=5)
    ax.set_xlim(centre_xy_m[0] - half_width_m, centre_xy_m[0] + half_width_m)
    ax.set_ylim(centre_xy_m[1] - half_width_m, centre_xy_m[1] + half_width_m)
    ax.set_aspect("equal")
    ax.set_xlabel("x along the last heading (m)")
    ax.set_ylabel("y, left of it (m)")
    ax.set_title(title, fontsize=7)
    ax.legend(loc="lower left", fontsize=6)
    ax.grid(alpha=0.2)
    return fig
