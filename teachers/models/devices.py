"""Where models run: members spread over the visible GPUs, and CUDA mixed precision.

``device="cuda"`` (no index) means every visible GPU: members (or batched groups of members)
take ``cuda:0 .. cuda:n-1`` round robin, in member order, instead of all landing on
``cuda:0``. An explicit ``cuda:N`` or ``cpu`` puts every member there.

Mixed precision (``amp``) is bfloat16 autocast, no loss scaling needed, on CUDA and on a CPU
with native bfloat16 arithmetic (AVX512-BF16 or AMX). On such a CPU the training step of the
point backbone is bound by memory traffic of the ``[B, points, C]`` activations, which
bfloat16 halves (bench/bench_train.py prints the ratio). A CPU without it would emulate
bfloat16, which is expected to be slower than float32 (not measured here: every CPU of these
sessions had it), so ``amp`` there is refused (:class:`ConfigError`).
Without ``amp`` nothing changes: float32 throughout.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

from teachers.errors import ConfigError

__all__ = ["autocast", "check_amp", "cpu_has_native_bf16", "member_devices"]


def member_devices(device: str, count: int, cuda_count: int | None = None) -> list[str]:
    """The device of each of ``count`` members (or batched groups), in order.

    Args:
        device: ``cpu``, ``cuda`` (every visible GPU, round robin) or ``cuda:N``.
        count: Members (or groups) to place.
        cuda_count: Visible GPUs; None asks :func:`torch.cuda.device_count` (tests pass it).

    Returns:
        ``count`` device strings: ``cuda:i`` for ``i = member % cuda_count`` when ``device`` is
        ``cuda``, else ``device`` for every member.

    Raises:
        ConfigError: A CUDA device is asked for and none is visible, or ``cuda:N`` names a GPU
            that is not there.
    """
    if not device.startswith("cuda"):
        return [device] * count
    visible = torch.cuda.device_count() if cuda_count is None else cuda_count
    if visible < 1:
        raise ConfigError(f"device {device!r} requested but no CUDA device is visible")
    if device == "cuda":
        return [f"cuda:{i % visible}" for i in range(count)]
    index = device.partition(":")[2]
    if not index.isdigit() or int(index) >= visible:
        raise ConfigError(f"device {device!r}: expected cuda or cuda:N with N < {visible} "
                          "(the visible GPUs)")
    return [device] * count


def cpu_has_native_bf16() -> bool:
    """Whether this CPU computes bfloat16 natively (AVX512-BF16 or AMX tiles)."""
    cpu = torch.cpu
    checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(bool(getattr(cpu, name, lambda: False)()) for name in checks)


def check_amp(device: torch.device | str, amp: bool) -> None:
    """Refuse ``amp`` on a CPU that would emulate bfloat16 (slower than float32).

    Raises:
        ConfigError: ``amp`` with a CPU ``device`` and no native bfloat16 on this CPU.
    """
    if amp and torch.device(device).type == "cpu" and not cpu_has_native_bf16():
        raise ConfigError("amp=true on the CPU needs native bfloat16 (AVX512-BF16 or AMX), "
                          "which this CPU lacks: bfloat16 would be emulated, slower than "
                          "float32; set amp=false (or run on CUDA)")


@contextlib.contextmanager
def autocast(device: torch.device | str, enabled: bool) -> Iterator[None]:
    """bfloat16 autocast on ``device`` (CUDA or CPU) when ``enabled``; nothing otherwise.

    Callers check the CPU with :func:`check_amp` first, and cast what leaves the region
    (trajectories, scores) back to float32.
    """
    kind = torch.device(device).type
    if enabled and kind in ("cuda", "cpu"):
        with torch.autocast(kind, dtype=torch.bfloat16):
            yield
    else:
        yield
