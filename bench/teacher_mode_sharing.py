r"""How often do teacher targets share a nearest mode? The case one-to-one assignment changes.

Under the paper's rule each teacher target pulls the mode nearest to it (FDE), so two teachers
nearest the same mode pull that mode twice and leave other modes without a teacher;
``loss.teacher_assignment: hungarian`` gives every teacher its own mode. This measures, for
every member of an ensemble as a stand-in for a model's modes, on the windows of one split:

* the share of windows where at least two present teachers have the same nearest mode;
* the mean number of modes that no teacher picks;
* the mean confidence of the teachers that share their nearest mode with another one.

Members are read from ``teachers predict`` shards (``PRED``) and the teachers from
``teachers cluster`` shards of the same windows (``TARGETS``), both in the focal agent frame.

    python bench/teacher_mode_sharing.py --predictions runs/demo/predictions/train \
        --targets runs/demo/targets/train --name demo

Several ``--predictions/--targets/--name`` triples print one row each.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from teachers.cluster.stage import read_cluster_inputs
from teachers.data.formats.targets_arrow import load_targets, num_targets_of


def nearest_mode_sharing(mode_end_xy_m: np.ndarray, teacher_end_xy_m: np.ndarray,
                         teacher_mask: np.ndarray, teacher_conf: np.ndarray
                         ) -> dict[str, np.ndarray]:
    """Per window: whether teachers share a nearest mode, and what they leave unpicked.

    Args:
        mode_end_xy_m: ``[S, K, 2]`` modes' end points, metres.
        teacher_end_xy_m: ``[S, J, 2]`` teachers' end points, same frame, metres.
        teacher_mask: ``[S, J]`` bool, present teachers.
        teacher_conf: ``[S, J]`` confidences.

    Returns:
        ``shared [S]`` bool (two present teachers with one nearest mode), ``unpicked [S]`` int
        (modes no present teacher is nearest to), ``shared_conf [S]`` (summed confidence of
        the teachers whose nearest mode another teacher has too).
    """
    dist = np.linalg.norm(teacher_end_xy_m[:, :, None] - mode_end_xy_m[:, None], axis=-1)
    nearest = dist.argmin(axis=-1)  # [S, J]
    num_modes = mode_end_xy_m.shape[1]
    counts = np.zeros((nearest.shape[0], num_modes), dtype=np.int64)
    rows = np.repeat(np.arange(nearest.shape[0]), nearest.shape[1])
    np.add.at(counts, (rows, nearest.reshape(-1)), teacher_mask.reshape(-1).astype(np.int64))
    per_teacher = np.take_along_axis(counts, nearest, axis=1)  # [S, J]
    sharing = teacher_mask & (per_teacher >= 2)
    return {"shared": sharing.any(axis=1), "unpicked": (counts == 0).sum(axis=1),
            "shared_conf": (teacher_conf * sharing).sum(axis=1)}


def measure(pred_dir: Path, targets_dir: Path, num_modes: int) -> dict[str, float]:
    """Means over members and windows of :func:`nearest_mode_sharing`."""
    num_targets = num_targets_of(targets_dir)
    shared, unpicked, shared_conf, windows = [], [], [], 0
    for ids, traj, _ in read_cluster_inputs(pred_dir):
        s, p, t, _ = traj.shape
        if p % num_modes:
            sys.exit(f"{pred_dir}: {p} modes per window is not a multiple of --modes {num_modes}")
        targets = load_targets(targets_dir, ids, t, num_targets)
        ends = traj[:, :, -1].reshape(s, p // num_modes, num_modes, 2)
        for member in range(ends.shape[1]):
            out = nearest_mode_sharing(ends[:, member], targets.teacher_xy_m[:, :, -1],
                                       targets.teacher_mask, targets.teacher_conf)
            shared.append(out["shared"])
            unpicked.append(out["unpicked"])
            shared_conf.append(out["shared_conf"])
        windows += s
    return {"windows": float(windows), "shared": float(np.concatenate(shared).mean()),
            "unpicked": float(np.concatenate(unpicked).mean()),
            "shared_conf": float(np.concatenate(shared_conf).mean())}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--predictions", type=Path, action="append", required=True)
    parser.add_argument("--targets", type=Path, action="append", required=True)
    parser.add_argument("--name", action="append", required=True)
    parser.add_argument("--modes", type=int, default=6, help="K of every member")
    args = parser.parse_args()
    if not len(args.predictions) == len(args.targets) == len(args.name):
        sys.exit("give one --targets and one --name per --predictions")
    print(f"`python bench/teacher_mode_sharing.py {' '.join(sys.argv[1:])}`; per member and "
          "window, means over both\n")
    print("| set | windows | windows where teachers share a nearest mode | modes no teacher "
          "picks | confidence of the sharing teachers |\n|---|---|---|---|---|")
    for name, pred, targets in zip(args.name, args.predictions, args.targets, strict=True):
        row = measure(pred, targets, args.modes)
        print(f"| {name} | {row['windows']:.0f} | {row['shared']:.1%} | {row['unpicked']:.2f} | "
              f"{row['shared_conf']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
