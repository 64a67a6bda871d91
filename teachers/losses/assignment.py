"""Least-cost one-to-one assignment of ``K`` modes, in tensor operations (vmap-able).

:func:`scipy.optimize.linear_sum_assignment` solves one ``K x K`` problem per call on NumPy
arrays, so it cannot run under :func:`torch.func.vmap` (batched ensemble members). For the
handful of modes a forecaster has, every permutation can be scored at once instead: the cost
of permutation ``p`` is ``sum_i cost[i, p(i)]``, and the least of the ``K!`` totals is the
optimum, exactly (``K = 6``: 720 permutations, a ``[..., 720, 6]`` gather per call).

Totals are summed in float64, as SciPy solves in float64; ties go to the permutation that comes
first in :func:`itertools.permutations` order (lexicographic). SciPy may break an exact tie
another way, so the two agree on the assignment wherever the optimum is unique and on its
total always.
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np
import torch
from torch import Tensor

from teachers.errors import LossInputError

__all__ = ["MAX_ENUMERATED_MODES", "assignment_by_enumeration"]

#: The largest ``K`` solved by enumeration (``8! = 40,320`` permutations per problem).
MAX_ENUMERATED_MODES = 8


@functools.cache
def _permutations(num_modes: int) -> np.ndarray:
    """``[K!, K]`` int64: every permutation of ``0..K-1``, in itertools order."""
    return np.array(list(itertools.permutations(range(num_modes))), dtype=np.int64).reshape(
        math.factorial(num_modes), num_modes)


def assignment_by_enumeration(cost: Tensor) -> Tensor:
    """Columns of the least-total-cost one-to-one assignment of each ``K x K`` problem.

    Pure tensor operations (no data-dependent Python), so it runs under
    :func:`torch.func.vmap`; no gradient flows (the result is an index).

    Args:
        cost: ``[..., K, K]`` float costs (row ``i`` to column ``j``), finite;
            ``1 <= K <= MAX_ENUMERATED_MODES``.

    Returns:
        ``[..., K]`` int64: ``cols[..., i]`` is the column assigned to row ``i`` (a
        permutation of ``0..K-1``), as ``linear_sum_assignment(cost)[1]``.

    Raises:
        LossInputError: A cost that is not ``[..., K, K]`` or ``K`` outside
            ``1..MAX_ENUMERATED_MODES``.
    """
    if cost.dim() < 2 or cost.shape[-1] != cost.shape[-2]:
        raise LossInputError(f"assignment_by_enumeration: expected cost [..., K, K], got "
                             f"{tuple(cost.shape)}")
    num_modes = cost.shape[-1]
    if not 1 <= num_modes <= MAX_ENUMERATED_MODES:
        raise LossInputError(f"assignment_by_enumeration: K = {num_modes} modes, expected "
                             f"1..{MAX_ENUMERATED_MODES} (K! permutations are scored)")
    perms = torch.as_tensor(_permutations(num_modes), device=cost.device)  # [P, K]
    rows = torch.arange(num_modes, device=cost.device)
    picked = cost.detach().double()[..., rows, perms]  # [..., P, K]: cost[i, p(i)]
    best = picked.sum(dim=-1).argmin(dim=-1)  # [...]
    return perms[best]
