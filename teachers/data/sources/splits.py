"""Train/val/test assignment of file groups, stratified by site and balanced by windows.

A *group* is a set of source files that must stay in one split (files of one recording, joined
by the vehicles they share, :mod:`teachers.data.sources.overlap`). Each site (a road, a city)
contributes to every split in the stated fractions where it has enough groups: per site, the
groups are taken in a seeded random order and each goes to the split that is furthest below
its share of the site's windows. The assignment depends only on the groups, their sites and
weights and the seed, never on which split is being imported.

A site of few, unequal groups can meet its fractions in many ways that hold very different
traffic (one split of cars waiting at a light, another of free flow). :func:`assign_balanced`
draws several such assignments from one seed and keeps the one whose splits look most alike
on what is *observed* (site shares, focal speed at the last history step, share of slow
windows), never on a future or a model's error: re-randomisation on covariates (Morgan and
Rubin, 2012).
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from teachers.errors import ConfigError, InvalidValueError


class Split(enum.Enum):
    """Which files an import converts."""

    ALL = "all"
    TRAIN = "train"
    VAL = "val"
    TEST = "test"


#: Order in which ties between equally short splits are broken.
_TIE_ORDER = (Split.TRAIN, Split.VAL, Split.TEST)


def assign_stratified(site_of_group: Sequence[str], weight_of_group: Sequence[float],
                      val_fraction: float, test_fraction: float, seed: int) -> list[Split]:
    """Split groups per site so that each split gets its share of every site's weight.

    Args:
        site_of_group: ``G`` site names, one per group.
        weight_of_group: ``G`` weights (windows a group gives), >= 0.
        val_fraction: Share of each site's weight for validation, in [0, 1].
        test_fraction: Share for test, in [0, 1 - val_fraction].
        seed: Seed of the per-site group order.

    Returns:
        ``G`` splits. Within a site, groups are visited from the largest octave of weight
        down, in a seeded permutation within an octave; each goes to the split of nonzero
        fraction whose weight stays furthest below
        ``fraction * site weight`` with half the group counted (ties: train, val, test). A
        site of many groups of similar weight so reaches every split near its fraction; a
        site of one or two groups, or one dominated by a single group, cannot, and the
        make-up printed by the import says so.

    Raises:
        ConfigError: Fractions outside their ranges.
        InvalidValueError: Mismatched lengths or a negative or non-finite weight.
    """
    if not (0.0 <= val_fraction <= 1.0 and 0.0 <= test_fraction <= 1.0 - val_fraction):
        raise ConfigError(f"split fractions: val={val_fraction}, test={test_fraction}, "
                          "expected val in [0, 1] and test in [0, 1 - val]")
    weights = np.asarray(weight_of_group, np.float64)
    if weights.shape != (len(site_of_group),):
        raise InvalidValueError(f"assign_stratified: {len(site_of_group)} sites but weights "
                                f"of shape {weights.shape}")
    if not (np.isfinite(weights).all() and (weights >= 0).all()):
        raise InvalidValueError("assign_stratified: weights must be finite and >= 0")
    share = {Split.TRAIN: 1.0 - val_fraction - test_fraction, Split.VAL: val_fraction,
             Split.TEST: test_fraction}
    out: list[Split] = [Split.TRAIN] * len(site_of_group)
    rng = np.random.default_rng(seed)
    for site in sorted(set(site_of_group)):
        members = [g for g, s in enumerate(site_of_group) if s == site]
        rank = rng.permutation(len(members)).tolist()
        # Larger groups first (by octave of weight), in seeded order among similar ones: a
        # group too large for val or test then lands in train before the small ones fill them.
        order = [g for _, _, g in sorted(
            (-int(np.log2(float(weights[g]) + 1.0)), rank[i], g) for i, g in enumerate(members))]
        total = float(weights[members].sum())
        filled = dict.fromkeys(_TIE_ORDER, 0.0)
        for g in order:
            weight = float(weights[g])
            # The split this group brings closest to its target: the largest deficit once half
            # the group is counted (a group larger than a split's whole target goes elsewhere).
            best = max((s for s in _TIE_ORDER if share[s] > 0),
                       key=lambda s: (share[s] * total - filled[s] - weight / 2.0,
                                      -_TIE_ORDER.index(s)))
            out[g] = best
            filled[best] += weight
    return out


#: A window is slow when its focal speed at the last history step is under this, m/s.
SLOW_SPEED_MPS = 2.0


@dataclass(frozen=True)
class Balance:
    """How alike the splits of one assignment are (:func:`split_imbalance`).

    Attributes:
        score: The largest, over splits of nonzero fraction, of the sum of the four terms
            below (0: every split is a miniature of the whole; ``inf`` where such a split is
            empty).
        size: Per split, ``|windows share - fraction| / fraction``.
        site: Per split, total variation distance between its site shares and the whole's.
        slow: Per split, ``|slow share - the whole's slow share|`` (speed < 2 m/s).
        speed: Per split, ``|mean speed - the whole's| / max(the whole's, 1 m/s)``.
    """

    score: float
    size: dict[Split, float]
    site: dict[Split, float]
    slow: dict[Split, float]
    speed: dict[Split, float]


def split_imbalance(splits: Sequence[Split], site_of_group: Sequence[str],
                    speeds_of_group: Sequence[np.ndarray], val_fraction: float,
                    test_fraction: float) -> Balance:
    """How far each split's make-up is from the whole's, on observed covariates only.

    Args:
        splits: ``G`` splits, one per group.
        site_of_group: ``G`` site names.
        speeds_of_group: ``G`` arrays ``[n_g]`` of the focal speed at the last history step
            of each window of the group, m/s (``n_g`` is the group's weight).
        val_fraction: Target share of val.
        test_fraction: Target share of test.

    Returns:
        The balance (see :class:`Balance`).
    """
    share = {Split.TRAIN: 1.0 - val_fraction - test_fraction, Split.VAL: val_fraction,
             Split.TEST: test_fraction}
    speeds = [np.asarray(v, np.float64).reshape(-1) for v in speeds_of_group]
    every = np.concatenate(speeds) if speeds else np.zeros(0)
    total = float(every.size)
    size: dict[Split, float] = {}
    site: dict[Split, float] = {}
    slow: dict[Split, float] = {}
    speed: dict[Split, float] = {}
    if total == 0:
        return Balance(float("inf"), size, site, slow, speed)
    sites = sorted(set(site_of_group))
    whole_sites = np.array([sum(v.size for v, g in zip(speeds, site_of_group, strict=True)
                                if g == name) for name in sites], np.float64) / total
    whole_slow = float((every < SLOW_SPEED_MPS).mean())
    whole_mean = float(every.mean())
    score = 0.0
    for split in _TIE_ORDER:
        if share[split] <= 0:
            continue
        rows = [g for g, s in enumerate(splits) if s is split]
        mine = np.concatenate([speeds[g] for g in rows]) if rows else np.zeros(0)
        if mine.size == 0:
            return Balance(float("inf"), size, site, slow, speed)
        size[split] = abs(mine.size / total - share[split]) / share[split]
        counts = np.array([sum(speeds[g].size for g in rows if site_of_group[g] == name)
                           for name in sites], np.float64) / mine.size
        site[split] = 0.5 * float(np.abs(counts - whole_sites).sum())
        slow[split] = abs(float((mine < SLOW_SPEED_MPS).mean()) - whole_slow)
        speed[split] = abs(float(mine.mean()) - whole_mean) / max(whole_mean, 1.0)
        score = max(score, size[split] + site[split] + slow[split] + speed[split])
    return Balance(score, size, site, slow, speed)


def draw_seed(seed: int, draw: int) -> int:
    """Seed of draw ``draw`` of :func:`assign_balanced` (draw 0 is ``seed`` itself)."""
    if draw == 0:
        return seed
    return int(np.random.SeedSequence([seed, draw]).generate_state(1, np.uint32)[0])


def assign_balanced(site_of_group: Sequence[str], speeds_of_group: Sequence[np.ndarray],
                    val_fraction: float, test_fraction: float, seed: int, draws: int = 64
                    ) -> tuple[list[Split], int, Balance]:
    """The most alike of ``draws`` stratified assignments (re-randomisation on covariates).

    Args:
        site_of_group: ``G`` site names.
        speeds_of_group: ``G`` arrays of per-window focal speeds at the last history step, m/s;
            a group's weight is its window count.
        val_fraction: Share of each site's windows for validation.
        test_fraction: Share for test.
        seed: Seed of the draws; draw ``d`` is :func:`assign_stratified` at
            :func:`draw_seed` ``(seed, d)``, so ``draws=1`` is ``assign_stratified(seed)``.
        draws: Assignments tried, >= 1.

    Returns:
        The assignment of the lowest :func:`split_imbalance` score (the first such draw on
        ties), the draw it came from and its balance.

    Raises:
        ConfigError: ``draws`` < 1 or fractions outside their ranges.
        InvalidValueError: Mismatched lengths or non-finite speeds.
    """
    if draws < 1:
        raise ConfigError(f"split draws={draws}, expected >= 1")
    if len(speeds_of_group) != len(site_of_group):
        raise InvalidValueError(f"assign_balanced: {len(site_of_group)} sites but "
                                f"{len(speeds_of_group)} speed arrays")
    speeds = [np.asarray(v, np.float64).reshape(-1) for v in speeds_of_group]
    if not all(np.isfinite(v).all() for v in speeds):
        raise InvalidValueError("assign_balanced: speeds must be finite")
    weights = [float(v.size) for v in speeds]
    best: tuple[list[Split], int, Balance] | None = None
    for draw in range(draws):
        out = assign_stratified(site_of_group, weights, val_fraction, test_fraction,
                                draw_seed(seed, draw))
        balance = split_imbalance(out, site_of_group, speeds, val_fraction, test_fraction)
        if best is None or balance.score < best[2].score:
            best = (out, draw, balance)
    assert best is not None
    return best
