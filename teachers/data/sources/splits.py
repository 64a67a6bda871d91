"""Train/val/test assignment of file groups, stratified by site and balanced by windows.

A *group* is a set of source files that must stay in one split (files of one recording, joined
by the vehicles they share, :mod:`teachers.data.sources.overlap`). Each site (a road, a city)
contributes to every split in the stated fractions where it has enough groups: per site, the
groups are taken in a seeded random order and each goes to the split that is furthest below
its share of the site's windows. The assignment depends only on the groups, their sites and
weights and the seed, never on which split is being imported.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence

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
