"""``softmpc bench nempc``: the CPU it ran on, the roofline at the model's own shape, bfloat16 only where native."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import torch
from typer.testing import CliRunner

from app.cli.main import cli
from core.control import precision as prec
from core.experiments.bench import BF16_SKIPPED, ShapeGemm, bench_nempc_suite, hidden_shape
from core.learning.dlmpc import load_dlmpc

runner = CliRunner()
SMALL = ["--population", "32", "--horizon", "2", "--model", "combined", "--repeats", "2", "--threads", "1"]
AVX2_ONLY = "processor\t: 0\nmodel name\t: AMD EPYC 7B13\nflags\t\t: fpu avx fma avx2\n"
AMX = "processor\t: 0\nmodel name\t: Intel(R) Xeon(R) Platinum 8480+\nflags\t\t: avx2 fma avx512f avx512_bf16 amx_bf16 amx_tile\n"


def _cpu(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, text: str) -> None:
    f = tmp_path / "cpuinfo"
    f.write_text(text)
    monkeypatch.setattr(prec, "_cpuinfo", lambda: prec.read_cpuinfo(f))


def test_the_json_names_the_cpu_and_skips_emulated_bfloat16(
    dlmpc_dir: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    _cpu(monkeypatch, tmp_path, AVX2_ONLY)
    result = runner.invoke(cli, ["bench", "nempc", *SMALL, "--dlmpc-dir", str(dlmpc_dir), "--json"])
    assert result.exit_code == 0, result.output
    r = json.loads(result.stdout.strip().splitlines()[-1])
    assert r["cpu_model"] == "AMD EPYC 7B13" and r["device_name"] == "AMD EPYC 7B13"
    assert r["cpu_flags"] == {f: f in ("avx2", "fma") for f in prec.RELEVANT_FLAGS}
    assert r["bf16_native"] is False and r["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert r["torch_version"] == torch.__version__ and r["threads"] == 1
    # float32 only, and the reason bfloat16 is not there
    assert list(r["runs"]) == ["float32"] and r["bfloat16_skipped"] == BF16_SKIPPED
    assert r["dtype"] == "float32" and r["precision"] == "float32"
    # the roofline: the GEMM at the model's hidden shape (P × 505 @ 505 × 505), the faster kernel per repeat
    assert r["gemm_shape"] == [32, 505, 505] and r["gemm_shapes"] == [[32, 505, 505], [32, 512, 512]]
    kernels = ["mm", "onednn"] if torch.backends.mkldnn.is_available() else ["mm"]
    assert sorted(r["gemm_gflops_by_kernel"]) == sorted(f"{k} {n}" for k in kernels for n in (505, 512))
    assert r["gemm_gflops"] >= max(r["gemm_gflops_by_kernel"].values()) * (1 - 1e-9)
    # the fused path's hidden product: the kernel "auto" picked here (the packed path needs oneDNN)
    assert r["fused"] is True
    assert r["fused_kernel"] in (("onednn", "mm") if torch.backends.mkldnn.is_available() else (None,))
    lo, hi = r["roofline_ratio_range"]
    assert 0 < lo <= r["roofline_ratio"] <= hi
    assert r["gemm_gflops_square"] > 0
    # the text form says it in words
    text = runner.invoke(cli, ["bench", "nempc", *SMALL, "--dlmpc-dir", str(dlmpc_dir)])
    assert text.exit_code == 0, text.output
    assert text.stdout.strip().splitlines()[-1] == BF16_SKIPPED
    assert "avx512_bf16=False" in text.stdout and "gemm_shape                   32 × 505 × 505" in text.stdout
    assert "gemm_shapes                  32 × 505 × 505, 32 × 512 × 512" in text.stdout


def test_bfloat16_runs_where_native_and_when_forced(
    dlmpc_dir: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    common: dict[str, Any] = {
        "population": 16,
        "horizon": 1,
        "repeats": 1,
        "threads": 1,
        "dlmpc_dir": dlmpc_dir,
        "square": None,
    }
    _cpu(monkeypatch, tmp_path, AMX)
    r = bench_nempc_suite(**common)
    assert list(r["runs"]) == ["float32", "bfloat16"] and r["bfloat16_skipped"] is None
    assert r["runs"]["bfloat16"]["precision"] == "bfloat16" and r["runs"]["bfloat16"]["roofline_ratio"] > 0
    assert r["precision"] == "float32" and r["bf16_native"] is True
    _cpu(monkeypatch, tmp_path, AVX2_ONLY)
    forced = bench_nempc_suite("bfloat16", **common)  # asked for: runs even where it is emulated
    assert list(forced["runs"]) == ["bfloat16"] and forced["precision"] == "bfloat16"
    assert forced["bfloat16_skipped"] is None and forced["gemm_gflops_square"] is None


def test_the_gemm_is_timed_at_the_model_shape(dlmpc_dir: Path) -> None:
    assert hidden_shape(load_dlmpc(dlmpc_dir, with_error=True)) == (505, 505)
    assert hidden_shape(object()) is None
    onednn = torch.backends.mkldnn.is_available()
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        g = ShapeGemm(24, 505, 505, torch.device("cpu"), torch.float32, calls=1)
        assert g.flop == 2 * 24 * 505 * 505
        t = g.time()
        assert set(t) == set(g.kernels) and all(v > 0 for v in t.values())
        assert ("onednn" in t) == onednn and "onednn_pair" not in t  # one thread: no pair
        # two threads: also two products side by side, one thread each, the way the fused path runs its nets
        torch.set_num_threads(2)
        pair = ShapeGemm(24, 505, 505, torch.device("cpu"), torch.float32, calls=1)
        assert ("onednn_pair" in pair.kernels) == onednn and ("mm_pair" in pair.kernels) == onednn
        assert all(v > 0 for v in pair.time().values())
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
