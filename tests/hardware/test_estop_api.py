"""The REST e-stop: POST /api/v1/estop reaches a hardware run in this process's registry and vents the robot."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from core.hardware.safety import SafetyStop
from tests.hardware.conftest import hardware, wait_for


def _client(tmp_path: Path, token: str | None = None) -> TestClient:
    settings = Settings(data_dir=tmp_path / "data", live=False, api_token=token)
    # no lifespan: the e-stop needs no database
    return TestClient(create_app(settings), base_url="http://127.0.0.1")


def test_rest_estop_vents_the_robot_and_stops_the_run(tmp_path: Path, emulator, monkeypatch) -> None:
    registry = tmp_path / "data" / "hardware"
    em, transport = emulator("udp", "rest")
    plant = hardware(transport, registry, watchdog_s=1.0)
    client = _client(tmp_path)
    stops: list[SafetyStop] = []

    def worker() -> None:
        try:
            while True:
                plant.step(np.array([200.0, 8.0, 8.0, 8.0]), 0.02)
        except SafetyStop as exc:
            stops.append(exc)

    try:
        plant.reset()
        listed = client.get("/api/v1/hardware")
        assert listed.status_code == 200 and [r["name"] for r in listed.json()] == ["robot"]
        th = threading.Thread(target=worker)
        th.start()
        assert wait_for(lambda: any(r["p_ref"][0] == 200.0 for r in em.received))
        resp = client.post("/api/v1/estop", json={"reason": "operator pressed stop"})
        th.join(5.0)
    finally:
        plant.close()
    assert resp.status_code == 200
    runs = resp.json()["runs"]
    assert len(runs) == 1 and runs[0]["acknowledged"] and runs[0]["direct"]
    assert stops and stops[0].event.kind == "estop" and stops[0].event.reason == "operator pressed stop"
    assert em.estopped_at is not None and np.allclose(em.u, 8.0)
    # the plant left the registry when it closed
    assert client.get("/api/v1/hardware").json() == []


def test_rest_estop_with_nothing_running_reports_no_runs(tmp_path: Path) -> None:
    resp = _client(tmp_path).post("/api/v1/estop")
    assert resp.status_code == 200 and resp.json()["runs"] == []


@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer wrong"}])
def test_rest_estop_requires_the_token_when_one_is_configured(tmp_path: Path, headers: dict) -> None:
    client = _client(tmp_path, token="s3cret")
    assert client.post("/api/v1/estop", headers=headers).status_code == 401
    ok = client.post("/api/v1/estop", headers={"Authorization": "Bearer s3cret"})
    assert ok.status_code == 200
