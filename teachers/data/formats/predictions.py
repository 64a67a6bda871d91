"""Prediction types: one member's K trajectories and scores per scenario, and all members'.

:class:`Predictions` holds one member's forecasts of ``S`` scenarios in each scenario's focal
agent frame, validated when constructed (finite trajectories, scores that sum to 1 within
:data:`SCORE_SUM_ATOL`); :func:`stack_members` stacks members of the same scenarios into an
:class:`EnsembleChunk`, the cluster stage's input. Members of different K cluster together.
Their Parquet form, prediction shards, is :mod:`teachers.data.formats.predictions_arrow`.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from teachers.errors import PredictionShardError

#: Tolerance on the sum of a member's scores for one scenario.
SCORE_SUM_ATOL = 1e-3


@dataclass(frozen=True, eq=False)
class Predictions:
    """One member's predictions for ``S`` scenarios, validated when constructed.

    Attributes:
        member_id: The member.
        scenario_ids: ``S`` scenario ids, unique.
        pred_xy_m: ``[S, K, T, 2]`` float32, focal agent frame, metres, finite.
        probs: ``[S, K]`` float32, non-negative, rows sum to 1 (within ``SCORE_SUM_ATOL``).
        origin_xy_m: ``[S, 2]`` float64 frame origins in the source frame.
        rotation_rad: ``[S]`` float64 frame rotations.

    Raises:
        PredictionShardError: From :meth:`validate`.
    """

    member_id: str
    scenario_ids: list[str]
    pred_xy_m: np.ndarray
    probs: np.ndarray
    origin_xy_m: np.ndarray
    rotation_rad: np.ndarray

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check shapes, finiteness and scores; messages name the scenario and mode.

        Raises:
            PredictionShardError: Shapes that disagree, duplicate scenario ids, NaN/inf
                trajectories, negative or non-finite scores, scores not summing to 1.
        """
        s = len(self.scenario_ids)
        xy, probs = self.pred_xy_m, self.probs
        if xy.ndim != 4 or xy.shape[0] != s or xy.shape[-1] != 2:
            raise PredictionShardError(f"member {self.member_id}: pred_xy_m has shape "
                                       f"{xy.shape}, expected [S={s}, K, T, 2]")
        k = xy.shape[1]
        for name, arr, shape in (("probs", probs, (s, k)), ("origin_xy_m", self.origin_xy_m,
                                 (s, 2)), ("rotation_rad", self.rotation_rad, (s,))):
            if arr.shape != shape:
                raise PredictionShardError(f"member {self.member_id}: {name} has shape "
                                           f"{arr.shape}, expected {list(shape)}")
        dup = first_duplicate(self.scenario_ids)
        if dup is not None:
            raise PredictionShardError(f"scenario {dup} rows are split or duplicated")
        finite = np.isfinite(xy).all(axis=(2, 3))
        if not finite.all():
            i, m = (int(v[0]) for v in np.nonzero(~finite))
            raise PredictionShardError(f"scenario {self.scenario_ids[i]} mode {m} trajectory "
                                       "holds NaN or inf")
        good = (np.isfinite(probs) & (probs >= 0)).all(axis=1)
        if not good.all():
            bad = self.scenario_ids[int(np.flatnonzero(~good)[0])]
            raise PredictionShardError(f"scenario {bad} has a negative or non-finite score")
        off = first_unnormalised(probs)
        if off is not None:
            raise PredictionShardError(f"scenario {self.scenario_ids[off[0]]} scores sum to "
                                       f"{off[1]:.4f}, expected 1")


@dataclass(frozen=True, eq=False)
class EnsembleChunk:
    """All members' predictions for ``S`` scenarios, ``N`` members, up to ``K`` modes each.

    Members may predict different numbers of modes ``K_n`` (other backbones, imported
    submissions): ``K`` is the largest, and a member's modes ``K_n .. K-1`` are padding
    (``mode_present`` False, trajectory and probability 0), which the cluster stage drops.

    Attributes:
        scenario_ids: ``S`` scenario ids.
        member_ids: ``N`` member ids, sorted.
        pred_xy_m: ``[S, N, K, T, 2]`` float32, focal agent frame, metres (0 where absent).
        probs: ``[S, N, K]`` float32 (0 where absent).
        present: ``[S, N]`` bool, whether member n predicted scenario s.
        origin_xy_m: ``[S, 2]`` float64.
        rotation_rad: ``[S]`` float64.
        mode_present: ``[N, K]`` bool, whether member n has mode k (all True for equal K).
    """

    scenario_ids: list[str]
    member_ids: list[str]
    pred_xy_m: np.ndarray
    probs: np.ndarray
    present: np.ndarray
    origin_xy_m: np.ndarray
    rotation_rad: np.ndarray
    mode_present: np.ndarray

    @property
    def member_modes(self) -> dict[str, int]:
        """Member id -> its number of modes ``K_n``."""
        return {m: int(n) for m, n in zip(self.member_ids, self.mode_present.sum(axis=1),
                                          strict=True)}

    def pooled(self) -> tuple[np.ndarray, np.ndarray]:
        """Every member's real modes side by side, padding dropped.

        Returns:
            ``[S, P, T, 2]`` trajectories and ``[S, P]`` probabilities, ``P = sum_n K_n``,
            member by member (for equal K exactly ``pred_xy_m`` and ``probs`` reshaped).
        """
        s, n, k, t, _ = self.pred_xy_m.shape
        keep = self.mode_present.reshape(-1)
        xy, probs = self.pred_xy_m.reshape(s, n * k, t, 2), self.probs.reshape(s, n * k)
        if keep.all():
            return xy, probs
        return xy[:, keep], probs[:, keep]


def first_unnormalised(probs: np.ndarray, atol: float = SCORE_SUM_ATOL
                       ) -> tuple[int, float] | None:
    """``(row, sum)`` of the first row of ``probs [S, K]`` not summing to 1 within ``atol``."""
    sums = probs.sum(axis=1)
    off = np.flatnonzero(np.abs(sums - 1) > atol)
    return (int(off[0]), float(sums[off[0]])) if len(off) else None


def first_duplicate(ids: list[str]) -> str | None:
    """The first id of ``ids`` that occurs more than once, or None."""
    if len(set(ids)) == len(ids):
        return None
    seen = Counter(ids)
    return next(x for x in ids if seen[x] > 1)


#: Largest disagreement of two members' frame origins (m) and rotations (rad) for a scenario.
FRAME_ATOL_M = 1e-6
FRAME_ATOL_RAD = 1e-9


def stack_members(preds: list[Predictions], allow_missing: bool = False,
                  where: str = "") -> EnsembleChunk:
    """Stack members' predictions of the same scenarios into one chunk.

    Members may predict different numbers of modes (padded, see :class:`EnsembleChunk`);
    they must agree on ``T`` and on each scenario's focal frame.

    Args:
        preds: One entry per member (any order; sorted by member id here).
        allow_missing: Accept scenarios some members did not predict (marked absent in
            ``present``); otherwise such a scenario is an error.
        where: Text naming the shard, for messages.

    Raises:
        PredictionShardError: Duplicate member ids, differing T, members whose frames of a
            scenario differ, or (without ``allow_missing``) a scenario missing from some
            member.
    """
    if not preds:
        raise PredictionShardError(f"{where}: no member predictions to stack")
    preds = sorted(preds, key=lambda p: p.member_id)
    member_ids = [p.member_id for p in preds]
    if len(set(member_ids)) != len(member_ids):
        raise PredictionShardError(f"{where}: member ids {member_ids} are not unique")
    shapes = {p.pred_xy_m.shape[2:] for p in preds if len(p.scenario_ids)}
    if len(shapes) > 1:
        raise PredictionShardError(f"{where}: members predict different [T, 2]: {shapes}")
    scenario_ids = list(dict.fromkeys(sid for p in preds for sid in p.scenario_ids))
    position = {sid: i for i, sid in enumerate(scenario_ids)}
    t, _ = shapes.pop() if shapes else (0, 2)
    modes = [p.pred_xy_m.shape[1] for p in preds]
    k = max(modes)
    s, n = len(scenario_ids), len(preds)
    pred_xy = np.zeros((s, n, k, t, 2), np.float32)
    probs = np.zeros((s, n, k), np.float32)
    present = np.zeros((s, n), bool)
    mode_present = np.arange(k)[None, :] < np.asarray(modes)[:, None]
    origin = np.zeros((s, 2), np.float64)
    rotation = np.zeros(s, np.float64)
    framed = np.zeros(s, bool)
    for j, p in enumerate(preds):
        rows = np.asarray([position[sid] for sid in p.scenario_ids], np.int64)
        kj = modes[j]
        pred_xy[rows, j, :kj], probs[rows, j, :kj], present[rows, j] = p.pred_xy_m, p.probs, True
        seen = rows[framed[rows]]
        if len(seen):
            _check_frames(origin[seen], rotation[seen], p, rows, framed, where)
        origin[rows], rotation[rows], framed[rows] = p.origin_xy_m, p.rotation_rad, True
    if not allow_missing and not present.all():
        i, j = (int(v[0]) for v in np.nonzero(~present))
        raise PredictionShardError(f"{where}: member {member_ids[j]} has no prediction for "
                                   f"scenario {scenario_ids[i]} (pass allow_missing to cluster "
                                   "the members that have one)")
    return EnsembleChunk(scenario_ids, member_ids, pred_xy, probs, present, origin, rotation,
                         mode_present)


def _check_frames(origin_xy_m: np.ndarray, rotation_rad: np.ndarray, pred: Predictions,
                  rows: np.ndarray, framed: np.ndarray, where: str) -> None:
    """Raise unless ``pred``'s frames agree with those stacked before it (``[R, 2]``, ``[R]``)."""
    mine = framed[rows]
    d_xy = np.abs(pred.origin_xy_m[mine] - origin_xy_m).max(axis=1)
    d_rot = np.abs(np.angle(np.exp(1j * (pred.rotation_rad[mine] - rotation_rad))))
    bad = (d_xy > FRAME_ATOL_M) | (d_rot > FRAME_ATOL_RAD)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        sid = [sid for sid, m in zip(pred.scenario_ids, mine, strict=True) if m][i]
        raise PredictionShardError(f"{where}: member {pred.member_id} predicts scenario {sid} "
                                   f"in another focal frame (origin off by {d_xy[i]:.3g} m, "
                                   f"rotation by {d_rot[i]:.3g} rad) than the members before "
                                   "it; every member must use the scenario's reference frame")
