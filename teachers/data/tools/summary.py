"""Summary statistics and a scenario plot for people looking at shard sets."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from teachers.data.formats.scenario import Scenario
from teachers.errors import InputFormatError


def _stats(values: Sequence[float]) -> dict[str, float]:
    arr = np.asarray(values, np.float64)
    if arr.size == 0:
        return {"mean": float("nan"), "min": float("nan"), "max": float("nan")}
    return {"mean": float(arr.mean()), "min": float(arr.min()), "max": float(arr.max())}


def summarize_scenarios(scenarios: Iterable[Scenario]) -> dict[str, Any]:
    """Counts and statistics of a set of scenarios.

    Returns:
        A dict with ``num_scenarios``, per-dataset counts, object-type counts, and mean/min/max
        of agents, lanes, steps, focal speed (m/s) at the last observed step and focal future
        path length (m) per scenario.
    """
    datasets: Counter[str] = Counter()
    types: Counter[str] = Counter()
    windows: Counter[str] = Counter()
    agents, lanes, steps, speed, path, inter = [], [], [], [], [], []
    for sc in scenarios:
        datasets[sc.dataset] += 1
        types.update(sc.object_types)
        windows[f"M={sc.history_steps} T={sc.future_steps} @ {sc.sample_rate_hz:g} Hz"] += 1
        agents.append(sc.num_agents)
        lanes.append(sc.lanes.num_lanes)
        steps.append(sc.num_steps)
        e, f = sc.history_steps - 1, sc.focal_index
        speed.append(float(np.linalg.norm(sc.velocity_mps[f, e])))
        fut = sc.xy_m[f, e:e + sc.future_steps + 1]
        ok = sc.valid[f, e:e + sc.future_steps + 1]
        seg = np.linalg.norm(np.diff(fut, axis=0), axis=1)[ok[1:] & ok[:-1]]
        path.append(float(seg.sum()))
        inter.append(bool(sc.lanes.is_intersection.any()))
    return {
        "num_scenarios": sum(datasets.values()),
        "datasets": dict(sorted(datasets.items())),
        "windows": dict(sorted(windows.items())),
        "object_types": dict(sorted(types.items())),
        "agents_per_scenario": _stats(agents),
        "lanes_per_scenario": _stats(lanes),
        "steps_per_scenario": _stats(steps),
        "focal_speed_mps": _stats(speed),
        "focal_future_path_m": _stats(path),
        "with_intersection_lanes": float(np.mean(inter)) if inter else float("nan"),
    }


def plot_scenario(scenario: Scenario, out_path: Path, extra: dict[str, Any] | None = None) -> None:
    """Draw lanes, every agent's history, the focal history and future to a PNG.

    Args:
        scenario: The scenario.
        out_path: PNG path (written atomically).
        extra: Optional overlays, all in the scenario's source frame, metres:
            ``members_xy`` ``[N, K, T, 2]`` every ensemble member's modes (faint);
            ``teacher_xy_m`` ``[J, T, 2]`` with ``teacher_conf`` ``[J]`` (bold, labelled);
            ``pred_xy`` ``[K, T, 2]`` with ``pred_prob`` ``[K]`` the student (dashed).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from teachers.data.formats.shards import atomic_write_bytes

    e, f = scenario.history_steps - 1, scenario.focal_index
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    for i, line in enumerate(scenario.lanes.centerlines_m):
        color = "#d9a441" if scenario.lanes.is_intersection[i] else "#b0b0b0"
        ax.plot(line[:, 0], line[:, 1], color=color, lw=1.0, zorder=1)
        if len(line) >= 2:
            mid = len(line) // 2
            d = line[min(mid + 1, len(line) - 1)] - line[mid - 1]
            ax.annotate("", xy=line[mid - 1] + d, xytext=line[mid - 1],
                        arrowprops={"arrowstyle": "->", "color": color, "lw": 0.8})
    for a in range(scenario.num_agents):
        ok = scenario.valid[a, : e + 1]
        if a == f or not ok.any():
            continue
        pts = scenario.xy_m[a, : e + 1][ok]
        ax.plot(pts[:, 0], pts[:, 1], color="#5a7fa8", lw=1.0, alpha=0.7, zorder=2)
        ax.scatter(pts[-1:, 0], pts[-1:, 1], color="#5a7fa8", s=10, zorder=2)
    hist = scenario.xy_m[f, : e + 1][scenario.valid[f, : e + 1]]
    fut_end = e + 1 + scenario.future_steps
    fut = scenario.xy_m[f, e:fut_end][scenario.valid[f, e:fut_end]]
    ax.plot(hist[:, 0], hist[:, 1], color="#e6a100", lw=2.5, label="focal history", zorder=4)
    ax.plot(fut[:, 0], fut[:, 1], color="#d62728", lw=2.5, label="ground truth", zorder=4)
    extra = extra or {}
    if "members_xy" in extra:
        members = np.asarray(extra["members_xy"])
        colors = plt.get_cmap("tab10")
        for n, modes in enumerate(members):
            for k, traj in enumerate(modes):
                ax.plot(traj[:, 0], traj[:, 1], color=colors(n % 10), lw=0.8, alpha=0.35,
                        label=f"member {n}" if k == 0 and n < 3 else None, zorder=3)
    if "teacher_xy_m" in extra:
        conf = np.asarray(extra.get("teacher_conf", np.ones(len(extra["teacher_xy_m"]))))
        for j, traj in enumerate(np.asarray(extra["teacher_xy_m"])):
            ax.plot(traj[:, 0], traj[:, 1], color="#6a0dad", lw=1.0 + 4.0 * float(conf[j]),
                    label="teacher targets" if j == 0 else None, zorder=6)
            ax.annotate(f"{float(conf[j]):.2f}", traj[-1], fontsize=9, color="#6a0dad",
                        fontweight="bold")
    if "pred_xy" in extra:
        probs = extra.get("pred_prob")
        for k, traj in enumerate(np.asarray(extra["pred_xy"])):
            label = "prediction" if k == 0 else None
            ax.plot(traj[:, 0], traj[:, 1], "--", color="#2ca02c", lw=1.5, label=label, zorder=5)
            if probs is not None:
                ax.annotate(f"{float(probs[k]):.2f}", traj[-1], fontsize=8, color="#2ca02c")
    centre = scenario.xy_m[f, e]
    radius = max(30.0, float(np.abs(fut - centre).max()) + 10.0) if len(fut) else 30.0
    ax.set_xlim(centre[0] - radius, centre[0] + radius)
    ax.set_ylim(centre[1] - radius, centre[1] + radius)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{scenario.dataset}: {scenario.scenario_id}", fontsize=9)
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.2)
    import io

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(out_path, buffer.getvalue())


def find_scenario(scenarios: Iterable[Scenario], scenario_id: str, where: str) -> Scenario:
    """The scenario with ``scenario_id``, or an error naming the shard set.

    ``scenario_id="auto"`` picks the first scenario whose future turns left or right (per its
    source ids, as simulated scenarios record), else the first scenario.
    """
    first = None
    for sc in scenarios:
        first = first or sc
        if scenario_id == "auto" and sc.source_ids.get("turn") in ("left", "right"):
            return sc
        if sc.scenario_id == scenario_id:
            return sc
    if scenario_id == "auto" and first is not None:
        return first
    raise InputFormatError(f"{where}: no scenario with id {scenario_id!r}")
