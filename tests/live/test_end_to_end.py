"""End to end through the service: an experiment job (a spawned worker) streams to the live view, a raw viser
WebSocket client behind the /viser relay sees the pose move, presses the view's stop button (which cancels the job
through the REST API), and then replays the stored experiment from the selector."""

from __future__ import annotations

import asyncio
import time
from typing import Any

import httpx
import msgspec
import numpy as np
import viser
import websockets
from fastapi import FastAPI
from websockets.typing import Subprotocol

from .conftest import decode_window, tip_positions

PROTOCOL = Subprotocol(f"viser-v{viser.__version__}")


def client_message(type_: str, **fields: Any) -> bytes:
    """A client → server viser message (plain msgpack of the message's fields and its type name)."""
    return msgspec.msgpack.encode({"type": type_, **fields})


CAMERA = client_message(
    "ViewerCameraMessage",
    wxyz=(1.0, 0.0, 0.0, 0.0),
    position=(0.4, -0.5, 0.4),
    fov=1.0,
    near=0.01,
    far=100.0,
    image_height=600,
    image_width=800,
    look_at=(0.0, 0.0, 0.1),
    up_direction=(0.0, 0.0, 1.0),
)


async def scenario(app: FastAPI, base: str) -> dict[str, Any]:
    view = app.state.live
    out: dict[str, Any] = {"tips": []}
    async with (
        httpx.AsyncClient(base_url=base, timeout=30) as api,
        websockets.connect(
            base.replace("http://", "ws://") + "/viser", subprotocols=[PROTOCOL], max_size=None
        ) as ws,
    ):
        await ws.send(CAMERA)  # a real client announces its camera: the server then knows it as a client

        async def pump(seconds: float, until: Any = None) -> None:
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline and not (until and until()):
                try:
                    data = await asyncio.wait_for(ws.recv(), 0.3)
                except TimeoutError:
                    continue
                out["tips"].extend(tip_positions(decode_window(data)))

        body = {
            "name": "live e2e",
            "plant": "analytical",
            "nempc": {"population": 32, "horizon": 5},
            "reference": {"kind": "steps", "targets": [[0.5, -0.3], [-0.3, 0.3]], "hold_s": 15.0},
            "duration_s": 30.0,
        }
        r = await api.post("/api/v1/experiments", json=body)
        assert r.status_code == 202, r.text
        rec = r.json()
        out["record"] = rec
        rid = str(rec["id"])

        def moving() -> bool:
            return len({tuple(np.round(p, 6)) for p in out["tips"]}) >= 4

        def listed_running() -> bool:
            # The selector is rebuilt on the view's render ticks: wait for the tick that lists the stream.
            return any(k.startswith(f"live: {rid} ") and k.endswith("(running)") for k in view.choices())

        await pump(120, lambda: moving() and listed_running())
        out["choices_running"] = view.choices()
        stream = view.receiver.get(rid)
        out["stream_job"] = stream.job_id if stream else None

        # Press "Stop experiment" the way the browser does: a GuiUpdateMessage for the button.
        await ws.send(
            client_message("GuiUpdateMessage", uuid=view.stop_button._impl.uuid, updates={"value": True})
        )
        job_id = rec["job_id"]
        status = None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            await pump(0.5)
            status = (await api.get(f"/api/v1/jobs/{job_id}")).json()["status"]
            if status in ("cancelled", "succeeded", "failed", "lost"):
                break
        out["job_status"] = status
        await pump(5, lambda: view.receiver.get(rid) is not None and view.receiver.get(rid).ended)
        out["stream_status"] = view.receiver.get(rid).status

        # Replay it: the record (cancelled, its steps saved) appears in the selector; choose it from the client.
        view._refresh_list(force=True)
        label = None
        deadline = time.monotonic() + 30
        while label is None and time.monotonic() < deadline:
            await pump(0.5)
            label = next((k for k in view.choices() if k.startswith(f"replay: {rid} ")), None)
        assert label is not None, view.choices()
        await ws.send(
            client_message("GuiUpdateMessage", uuid=view.selector._impl.uuid, updates={"value": label})
        )
        await pump(10, lambda: "Replaying" in view.replay_md.content)
        out["replay_md"] = view.replay_md.content
        out["slider_max"] = view.slider.max
    return out


def test_experiment_job_streams_stops_and_replays(service: tuple[FastAPI, str]) -> None:
    app, base = service
    out = asyncio.run(scenario(app, base))
    rid = str(out["record"]["id"])
    assert len({tuple(np.round(p, 6)) for p in out["tips"]}) >= 4  # the pose moved while the job ran
    assert any(k.startswith(f"live: {rid} ") and k.endswith("(running)") for k in out["choices_running"])
    assert out["stream_job"] == str(out["record"]["job_id"])
    assert out["job_status"] == "cancelled"  # the stop button went through POST /api/v1/jobs/{id}/cancel
    assert out["stream_status"] == "cancelled"
    assert "Replaying" in out["replay_md"] and 0 < out["slider_max"] < 30


def test_the_panels_estop_goes_through_the_rest_api(service: tuple[FastAPI, str]) -> None:
    """The viser panel's e-stop calls POST /api/v1/estop on the service, as the dashboard's button does."""
    app, _base = service
    live = app.state.live
    assert live.estop_button.label.startswith("E-stop")
    assert live.estop() == "E-stop sent: no hardware run is active."
    live.api_base = (
        "http://127.0.0.1:9"  # nothing listens there: the panel says it failed, it does not pretend
    )
    try:
        assert live.estop().startswith("E-stop failed")
    finally:
        live.api_base = _base
