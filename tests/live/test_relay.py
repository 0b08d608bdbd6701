"""The service's /viser relay (HTTP + WebSocket) in front of a real viser server, with a real closed loop streaming."""

from __future__ import annotations

import asyncio
import os
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import viser
import websockets
from fastapi import FastAPI
from websockets.typing import Subprotocol

from app.live.publisher import ENV_ADDRESS, FramePublisher
from core.physics import kinematics as kin

from .conftest import decode_window, running_service, short_run, tip_positions
from .test_end_to_end import CAMERA

PROTOCOL = Subprotocol(f"viser-v{viser.__version__}")


def ws_url(base: str) -> str:
    return base.replace("http://", "ws://") + "/viser"


def test_http_relay_serves_the_client_without_gzip(service: tuple[FastAPI, str]) -> None:
    _, base = service
    r = httpx.get(f"{base}/viser/", headers={"accept-encoding": "gzip"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert r.headers.get("content-encoding", "identity") == "identity"
    assert b'<div id="root">' in r.content
    r = httpx.get(f"{base}/viser?x=1", follow_redirects=False)
    assert r.status_code == 307 and r.headers["location"] == "/viser/?x=1"
    assert httpx.get(f"{base}/viser/no-such-file.js").status_code == 404


def test_viser_port_read_back_and_receiver_address_published(service: tuple[FastAPI, str]) -> None:
    app, base = service
    view = app.state.live
    assert view is not None and view.port > 0  # asked for port 0: the bound port is read back from viser
    assert os.environ[ENV_ADDRESS] == view.receiver_address
    with socket.create_connection(("127.0.0.1", view.port), timeout=2):
        pass
    assert httpx.get(f"{base}/readyz").json()["checks"]["live"] == "ok"


async def _collect_tips(
    base: str, finished: Callable[[list[tuple[float, ...]]], bool], timeout_s: float
) -> list[tuple[float, ...]]:
    """Tips drawn on a raw viser client until ``finished(tips)`` holds (the view has drawn the end), or timeout."""
    tips: list[tuple[float, ...]] = []
    async with websockets.connect(ws_url(base), subprotocols=[PROTOCOL], max_size=None) as ws:
        assert ws.subprotocol == PROTOCOL
        # A browser announces its camera: viser then counts it as a client (with its own view).
        await ws.send(CAMERA)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not finished(tips):
            try:
                data = await asyncio.wait_for(ws.recv(), 0.5)
            except TimeoutError:
                continue
            assert isinstance(data, bytes)
            tips.extend(tip_positions(decode_window(data)))
    return tips


def test_websocket_relay_streams_pose_updates_of_a_running_experiment(service: tuple[FastAPI, str]) -> None:
    app, base = service
    view = app.state.live
    done = threading.Event()
    result: dict[str, Any] = {}

    def experiment() -> None:
        time.sleep(0.5)  # let the client connect first
        pub = FramePublisher(view.receiver_address, "relay-run", label="relay test")
        try:
            result["r"] = short_run(pub, duration_s=0.3)
        finally:
            pub.close()
            done.set()

    def finished(tips: list[tuple[float, ...]]) -> bool:
        # Done once the experiment ended and the view drew its last measured pose (however busy the machine).
        if not done.is_set() or "r" not in result or not tips:
            return False
        want = kin.tip_position(result["r"].x_meas[-1, 6:8], 0.21)
        return bool(np.allclose(tips[-1], want, atol=1e-6))

    worker = threading.Thread(target=experiment)
    worker.start()
    tips = asyncio.run(_collect_tips(base, finished, timeout_s=90))
    worker.join()
    r = result["r"]
    distinct = {tuple(np.round(p, 6)) for p in tips}
    assert len(distinct) >= 3, tips  # the pose moved while frames streamed
    # The last pose drawn is the PCC tip of the last measured state.
    q = r.x_meas[-1, 6:8]
    np.testing.assert_allclose(tips[-1], kin.tip_position(q, 0.21), atol=1e-6)
    deadline = time.monotonic() + 20  # the selector is rebuilt on the view's render ticks
    while "live: relay-run relay test (finished)" not in view.choices() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert "live: relay-run relay test (finished)" in view.choices()


def test_live_off_means_no_view(tmp_path: Path) -> None:
    with running_service(tmp_path, live=False) as (app, base):
        assert app.state.live is None
        assert httpx.get(f"{base}/viser/").status_code == 503


def test_shutdown_frees_the_viser_port(tmp_path: Path) -> None:
    with running_service(tmp_path) as (app, _):
        port = app.state.live.port
        address = app.state.live.receiver_address
    assert ENV_ADDRESS not in os.environ or os.environ[ENV_ADDRESS] != address
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", port), timeout=2).close()


def test_token_is_checked_on_http_and_websocket(tmp_path: Path) -> None:
    token = "s3cret-token"
    with running_service(tmp_path, api_token=token) as (_, base):
        assert httpx.get(f"{base}/viser/").status_code == 401
        assert httpx.get(f"{base}/viser/", headers={"authorization": "Bearer wrong"}).status_code == 401
        assert httpx.get(f"{base}/viser/", headers={"authorization": f"Bearer {token}"}).status_code == 200
        r = httpx.get(f"{base}/viser/?token={token}")
        assert r.status_code == 200 and r.cookies.get("softmpc_token") == token  # for the client's WebSocket
        assert httpx.get(f"{base}/viser/", cookies={"softmpc_token": token}).status_code == 200

        async def ws(headers: dict[str, str]) -> str | None:
            async with websockets.connect(
                ws_url(base), subprotocols=[PROTOCOL], additional_headers=headers, max_size=None
            ) as conn:
                await asyncio.wait_for(conn.recv(), 10)  # the scene's initial messages
                return conn.subprotocol

        with pytest.raises(websockets.exceptions.InvalidStatus):
            asyncio.run(ws({}))
        with pytest.raises(websockets.exceptions.InvalidStatus):
            asyncio.run(ws({"cookie": "softmpc_token=wrong"}))
        assert asyncio.run(ws({"cookie": f"softmpc_token={token}"})) == PROTOCOL
        assert asyncio.run(ws({"authorization": f"Bearer {token}"})) == PROTOCOL
