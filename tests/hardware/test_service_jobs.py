"""Hardware runs as service jobs: a dataset collected from the robot and a real-time experiment, over REST.

The robot is the UDP emulator on loopback; the service is the whole app on a free port with its spawned workers.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.live.conftest import running_service

TERMINAL = {"succeeded", "failed", "cancelled", "lost"}


def _wait(base: str, path: str, timeout_s: float = 180) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        rec = httpx.get(f"{base}{path}", timeout=10).json()
        if rec["status"] in TERMINAL or time.monotonic() > deadline:
            return rec
        time.sleep(0.5)


def _hardware(transport: Any, registry: Path) -> dict[str, Any]:
    # the test machine is shared: a looser watchdog than the 0.1 s default; the e-stop registry is the
    # service's own (<data dir>/hardware): a body never names a server path
    return {
        "transport": transport.model_dump(mode="json"),
        "safety": {"watchdog_s": 1.0, "hold_limit_s": 2.0},
    }


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Any:
    with running_service(tmp_path_factory.mktemp("hw-service"), live=False) as s:
        yield s


def test_a_dataset_job_collects_from_the_robot(service: Any, emulator: Any, registry: Path) -> None:
    _app, base = service
    _em, transport = emulator("udp", "svc_collect")
    body = {
        "plant": "hardware",
        "runs": 1,
        "duration_s": 1.0,
        "seed": 3,
        "hardware": _hardware(transport, registry),
    }
    r = httpx.post(f"{base}/api/v1/datasets", json=body, timeout=10)
    assert r.status_code == 202, r.text
    rec = _wait(base, r.headers["location"])
    assert rec["status"] == "succeeded", rec
    assert rec["plant"] == "hardware" and rec["metrics"]["runs"] == 1
    meta = httpx.get(f"{base}/api/v1/datasets/{rec['id']}/artifacts/metadata.json", timeout=10).json()
    assert meta["plant"]["kind"] == "hardware" and meta["seed"] == 3
    assert meta["link"]["states"] > 200  # the states came over the network


def test_a_hardware_experiment_runs_in_real_time(service: Any, emulator: Any, registry: Path) -> None:
    _app, base = service
    em, transport = emulator("udp", "svc_experiment")
    body = {
        "plant": "hardware",
        "hardware": _hardware(transport, registry),
        "nempc": {"population": 32, "control_dt": 0.02},
        "reference": {"kind": "steps", "targets": [[0.2, -0.1]], "hold_s": 1.0},
    }
    r = httpx.post(f"{base}/api/v1/experiments", json=body, timeout=10)
    assert r.status_code == 202, r.text
    rec = _wait(base, r.headers["location"])
    assert rec["status"] == "succeeded", rec
    m = rec["metrics"]
    result = httpx.get(f"{base}/api/v1/experiments/{rec['id']}/artifacts/result.json", timeout=10).json()
    assert "safety_stop" not in result["meta"], result["meta"]["safety_stop"]
    # 1 s at 50 Hz in wall-clock time: NEMPC over the (slow, RK4-in-torch) analytical model misses periods on
    # this CPU, and the deadline statistics must say so rather than the run silently stretching
    assert m["n_steps"] >= 2
    assert m["n_steps"] >= 45 or m["deadline_misses"] > 0 or m["hw_deadline_misses"] > 0
    for key in ("hw_latency_median_ms", "hw_latency_p99_ms", "hw_deadline_misses"):
        assert key in m  # the network path's statistics are recorded
    got = [r["p_ref"] for r in em.received]
    assert got and all(8 <= p <= 400 for cmd in got for p in cmd)  # what reached the robot was safe


def test_plant_hardware_needs_its_config_and_the_rig_does_not_take_it(service: Any) -> None:
    _app, base = service
    r = httpx.post(
        f"{base}/api/v1/datasets", json={"plant": "hardware", "runs": 1, "duration_s": 1}, timeout=10
    )
    assert r.status_code == 422 and "hardware" in r.json()["detail"]
    r = httpx.post(f"{base}/api/v1/experiments", json={"plant": "rig", "hardware": {"name": "x"}}, timeout=10)
    assert r.status_code == 422 and "hardware" in r.json()["detail"]


def test_a_pipeline_takes_the_robot_in_the_rigs_place(service: Any, registry: Path) -> None:
    """reproduce over the API with a robot: the record says so, as reproduce's rig spec (then it is cancelled)."""
    _app, base = service
    transport = {
        "kind": "udp",
        "host": "127.0.0.1",
        "port": 9,
    }  # nothing answers: the job is cancelled at once
    hw = {"transport": transport}
    r = httpx.post(f"{base}/api/v1/pipelines", json={"preset": "smoke", "hardware": hw}, timeout=10)
    assert r.status_code == 202, r.text
    rec = r.json()
    assert rec["params"]["plant"]["plant"] == "hardware"
    assert rec["params"]["plant"]["transport"]["port"] == 9 and "hardware" not in rec["params"]
    httpx.post(f"{base}/api/v1/jobs/{rec['job_id']}/cancel", timeout=10)
    assert _wait(base, f"/api/v1/jobs/{rec['job_id']}")["status"] in TERMINAL
    r = httpx.post(
        f"{base}/api/v1/pipelines",
        json={"preset": "smoke", "hardware": hw, "rig": {"instance_seed": 2}},
        timeout=10,
    )
    assert r.status_code == 422 and "hardware" in r.json()["detail"]
    bypass = {"transport": transport, "registry_dir": str(registry)}  # hiding a run from the e-stop: refused
    r = httpx.post(f"{base}/api/v1/pipelines", json={"preset": "smoke", "hardware": bypass}, timeout=10)
    assert r.status_code == 422 and "registry_dir" in r.text
