"""precision="auto": bfloat16 only where the hardware has it natively and a probe finds it faster at equal quality;
what the planner records is what ran."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from core.control import NEMPC, NEMPCConfig
from core.control import precision as prec
from core.state import default_x0

EPYC = """processor\t: 0
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC 7B13
flags\t\t: fpu sse sse2 avx fma avx2 bmi2
processor\t: 1
model name\t: AMD EPYC 7B13
flags\t\t: fpu sse sse2 avx fma avx2 bmi2
"""
SAPPHIRE = """processor\t: 0
model name\t: Intel(R) Xeon(R) Platinum 8480+
flags\t\t: fpu avx2 fma avx512f avx512_bf16 amx_bf16 amx_tile amx_int8
"""


class AutocastSpy:
    """A toy one-step model (dt 0.02 s) that records whether each step ran under CPU bfloat16 autocast."""

    dt = 0.02

    def __init__(self) -> None:
        self.autocast: list[bool] = []

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        self.autocast.append(torch.is_autocast_enabled("cpu"))
        return torch.cat([u, x[:, 4:]], -1)


def _flags(monkeypatch: pytest.MonkeyPatch, text: str, tmp_path: Path) -> None:
    """Make the capability reader read ``text`` as /proc/cpuinfo."""
    f = tmp_path / "cpuinfo"
    f.write_text(text)
    monkeypatch.setattr(prec, "_cpuinfo", lambda: prec.read_cpuinfo(f))


def _never(p: str) -> tuple[float, torch.Tensor]:
    raise AssertionError(f"probed {p} on a CPU without native bfloat16")


def test_cpuinfo_is_read_and_an_unreadable_one_is_unknown(tmp_path: Path) -> None:
    f = tmp_path / "cpuinfo"
    f.write_text(SAPPHIRE)
    model, flags = prec.read_cpuinfo(f)
    assert model == "Intel(R) Xeon(R) Platinum 8480+"
    assert {"amx_bf16", "avx512_bf16", "amx_tile"} <= flags and "sse" not in flags
    assert prec.read_cpuinfo(tmp_path / "missing") == ("unknown", frozenset())


def test_auto_is_float32_on_a_cpu_without_native_bfloat16(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    _flags(monkeypatch, EPYC, tmp_path)
    assert not prec.native_bfloat16("cpu")
    assert prec.resolve_precision("auto", "cpu", _never) == "float32"  # not even probed
    info = prec.cpu_info()
    assert info["cpu_model"] == "AMD EPYC 7B13" and info["bf16_native"] is False
    assert info["cpu_flags"] == {
        "avx2": True,
        "fma": True,
        "avx512f": False,
        "avx512_bf16": False,
        "amx_bf16": False,
        "amx_tile": False,
    }
    # the explicit choices are taken as given, bfloat16 forced even where it is emulated
    assert prec.resolve_precision("bfloat16", "cpu", _never) == "bfloat16"
    assert prec.resolve_precision("float32", "cpu", _never) == "float32"
    with pytest.raises(ValueError, match="precision"):
        prec.resolve_precision("float16", "cpu")


def test_auto_is_bfloat16_where_native_and_faster_at_equal_quality(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    _flags(monkeypatch, SAPPHIRE, tmp_path)
    assert prec.native_bfloat16("cpu")
    x = torch.linspace(-1, 300, 80).reshape(10, 8)

    def probe(times: dict[str, float], x16: torch.Tensor) -> Callable[[str], tuple[float, torch.Tensor]]:
        return lambda p: (times[p], x if p == "float32" else x16)

    assert prec.resolve_precision("auto", "cpu", probe({"float32": 2.0, "bfloat16": 1.0}, x)) == "bfloat16"
    # slower: float32
    assert prec.resolve_precision("auto", "cpu", probe({"float32": 1.0, "bfloat16": 2.0}, x)) == "float32"
    # faster but not the same next states (beyond 2 % of the state's scale): float32
    off = x + 0.05 * (x.abs().max() + 1)
    assert prec.resolve_precision("auto", "cpu", probe({"float32": 2.0, "bfloat16": 1.0}, off)) == "float32"
    nan = x.clone()
    nan[0, 0] = float("nan")
    assert prec.resolve_precision("auto", "cpu", probe({"float32": 2.0, "bfloat16": 1.0}, nan)) == "float32"
    # no probe: the safe choice
    assert prec.resolve_precision("auto", "cpu") == "float32"


def test_the_planner_records_the_precision_that_ran(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    x0, goal = default_x0(), np.zeros(8)
    _flags(monkeypatch, EPYC, tmp_path)
    spy = AutocastSpy()
    ctrl = NEMPC(spy, NEMPCConfig(population=16, horizon=3, precision="auto"))
    assert ctrl.precision == "float32" and ctrl.config.precision == "float32"
    ctrl.step(x0, goal)
    assert spy.autocast and not any(spy.autocast)

    _flags(monkeypatch, SAPPHIRE, tmp_path)
    calls: list[str] = []

    def fake_probe(model: object, device: torch.device, rows: int) -> object:
        assert model is spy and rows == 16  # the planner's own model at its own batch

        def run(p: str) -> tuple[float, torch.Tensor]:
            calls.append(p)
            return (1.0 if p == "bfloat16" else 2.0), torch.zeros(rows, 8)

        return run

    monkeypatch.setattr(prec, "rollout_probe", fake_probe)
    spy = AutocastSpy()
    ctrl = NEMPC(spy, NEMPCConfig(population=16, horizon=3, precision="auto"))
    assert sorted(calls) == ["bfloat16", "float32"]
    assert ctrl.precision == "bfloat16" and ctrl.config.precision == "bfloat16"  # what a record dumps
    ctrl.step(x0, goal)
    assert spy.autocast and all(spy.autocast)


def test_the_real_probe_times_and_returns_next_states() -> None:
    spy = AutocastSpy()
    run = prec.rollout_probe(spy, torch.device("cpu"), rows=12, steps=2, repeats=2)
    t, x = run("bfloat16")
    assert t >= 0 and x.shape == (12, 8) and x.dtype == torch.float32
    assert spy.autocast == [True] * 6  # (1 warm-up + 2 timed) calls × 2 steps, all under autocast
    _, x32 = run("float32")
    assert torch.equal(x, x32)  # a fixed, seeded probe input


def test_config_takes_auto_and_keeps_float32_the_default() -> None:
    assert NEMPCConfig().precision == "float32"
    assert NEMPCConfig(precision="auto").precision == "auto"
    with pytest.raises(ValidationError, match="precision"):
        NEMPCConfig(precision="float16")  # type: ignore[arg-type]
