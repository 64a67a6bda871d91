import pytest
import torch

from teachers.errors import ConfigError
from teachers.models import devices
from teachers.models.config import ModelConfig
from teachers.models.devices import autocast, check_amp, member_devices
from teachers.models.misc import MISCModel
from teachers.models.testing import make_synthetic_batch
from teachers.train.config import LossConfig
from teachers.train.objective import MISCObjective


@pytest.mark.parametrize(
    ("device", "count", "visible", "expected"),
    [
        ("cpu", 3, 0, ["cpu"] * 3),
        ("cuda", 5, 2, ["cuda:0", "cuda:1", "cuda:0", "cuda:1", "cuda:0"]),
        ("cuda", 2, 4, ["cuda:0", "cuda:1"]),
        ("cuda", 3, 1, ["cuda:0"] * 3),
        ("cuda:1", 2, 2, ["cuda:1", "cuda:1"]),
    ],
    ids=["cpu", "round-robin", "fewer-members", "one-gpu", "pinned"],
)
def test_member_devices(device: str, count: int, visible: int, expected: list[str]) -> None:
    assert member_devices(device, count, cuda_count=visible) == expected


@pytest.mark.parametrize(("device", "visible", "match"),
                         [("cuda", 0, "no CUDA device"), ("cuda:2", 2, "N < 2"),
                          ("cuda:x", 1, "cuda:N")], ids=["none", "past-the-end", "malformed"])
def test_member_devices_refuses(device: str, visible: int, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        member_devices(device, 1, cuda_count=visible)


def test_member_devices_asks_torch_by_default(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 3)
    assert member_devices("cuda", 4) == ["cuda:0", "cuda:1", "cuda:2", "cuda:0"]


def test_amp_on_the_cpu_is_bfloat16_autocast_close_to_float32() -> None:
    with autocast("cpu", True):
        assert torch.is_autocast_enabled("cpu")
        assert (torch.ones(2, 2) @ torch.ones(2, 2)).dtype == torch.bfloat16
    with autocast("cpu", False):
        assert not torch.is_autocast_enabled("cpu")
        assert (torch.ones(2, 2) @ torch.ones(2, 2)).dtype == torch.float32
    cfg = ModelConfig(hidden_dim=16, num_heads=2, grid_channels=8)
    torch.manual_seed(0)
    model = MISCModel(cfg)
    batch = make_synthetic_batch(3, 4, 5, cfg.history_steps, cfg.future_steps, cfg.lane_points,
                                 seed=0)
    loss = LossConfig(temporal=True, spatial=True)
    plain = MISCObjective(model, loss, 1)(batch, generator=torch.Generator().manual_seed(1))
    amp = MISCObjective(model, loss, 1, amp=True)(batch,
                                                  generator=torch.Generator().manual_seed(1))
    assert plain.keys() == amp.keys()
    assert not torch.equal(plain["total"], amp["total"])  # it did run in bfloat16
    for key in plain:
        assert amp[key].dtype == torch.float32, key
        # bfloat16 keeps 8 bits of mantissa: a few parts in a thousand per op, not more.
        assert torch.allclose(amp[key], plain[key], rtol=0.05, atol=0.05), key


def test_amp_is_refused_on_a_cpu_without_native_bfloat16(
        monkeypatch: pytest.MonkeyPatch) -> None:
    check_amp("cpu", False)
    check_amp("cuda:0", True)  # the GPU decides there
    monkeypatch.setattr(devices, "cpu_has_native_bf16", lambda: True)
    check_amp("cpu", True)
    monkeypatch.setattr(devices, "cpu_has_native_bf16", lambda: False)
    with pytest.raises(ConfigError, match="amp=true on the CPU needs native bfloat16"):
        check_amp("cpu", True)
    check_amp("cpu", False)


def test_cpu_has_native_bf16_reads_the_cpu(monkeypatch: pytest.MonkeyPatch) -> None:
    for avx512_bf16, amx, expected in [(False, False, False), (True, False, True),
                                      (False, True, True), (True, True, True)]:
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda v=avx512_bf16: v)
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda v=amx: v)
        assert devices.cpu_has_native_bf16() is expected
    monkeypatch.delattr(torch.cpu, "_is_avx512_bf16_supported")
    monkeypatch.delattr(torch.cpu, "_is_amx_tile_supported")
    assert devices.cpu_has_native_bf16() is False  # a torch without the probes: refuse
