"""Hardening of the live view (issue 16, item 3): viser is reachable only through the authenticated relay, the
relay refuses cross-site WebSockets, and live frames must carry the service's secret (HMAC)."""

from __future__ import annotations

import asyncio
import json
import os
import socket
from collections.abc import Iterator

import httpx
import pytest
import viser
import websockets
from fastapi import FastAPI
from websockets.asyncio.client import connect
from websockets.typing import Origin, Subprotocol

from app.live.publisher import ENV_SECRET, FramePublisher, parse_address, sign, verify
from app.live.receiver import FrameReceiver

from .conftest import running_service

PROTOCOL = Subprotocol(f"viser-v{viser.__version__}")
TOKEN = "live-auth-token-4d2e"


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[FastAPI, str]]:
    with running_service(tmp_path_factory.mktemp("live-auth"), api_token=TOKEN) as s:
        yield s


async def _first_message(url: str, **kwargs: object) -> bytes:
    async with connect(url, subprotocols=[PROTOCOL], max_size=None, open_timeout=20, **kwargs) as ws:  # type: ignore[arg-type]
        data = await asyncio.wait_for(ws.recv(), 20)
        return data if isinstance(data, bytes) else data.encode()


def test_the_viser_port_answers_only_the_relay(service: tuple[FastAPI, str]) -> None:
    app, base = service
    port = app.state.live.port
    # a page or process on this machine, no secret: neither the client files nor the WebSocket (the buttons)
    assert httpx.get(f"http://127.0.0.1:{port}/").status_code == 403
    with pytest.raises(websockets.exceptions.InvalidStatus) as exc:
        asyncio.run(_first_message(f"ws://127.0.0.1:{port}"))
    assert exc.value.response.status_code == 403
    # a wrong secret is no better
    bad = {"x-softmpc-relay": "0" * 64}
    assert httpx.get(f"http://127.0.0.1:{port}/", headers=bad).status_code == 403
    # through the relay, with the token, the view works
    auth = {"Authorization": f"Bearer {TOKEN}"}
    r = httpx.get(f"{base}/viser/", headers=auth)
    assert r.status_code == 200 and b'<div id="root">' in r.content
    assert asyncio.run(_first_message(base.replace("http://", "ws://") + "/viser", additional_headers=auth))


def test_the_relay_refuses_a_cross_site_websocket(service: tuple[FastAPI, str]) -> None:
    _, base = service
    url = base.replace("http://", "ws://") + "/viser"
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with pytest.raises(websockets.exceptions.InvalidStatus):
        asyncio.run(_first_message(url, additional_headers=auth, origin=Origin("http://evil.example")))
    # the dashboard's own page (same origin) is served
    assert asyncio.run(_first_message(url, additional_headers=auth, origin=Origin(base)))


def test_live_frames_need_the_service_secret(service: tuple[FastAPI, str]) -> None:
    app, _ = service
    receiver: FrameReceiver = app.state.live.receiver
    assert receiver.secret and os.environ[ENV_SECRET] == receiver.secret  # what workers inherit
    host, port = parse_address(receiver.address)
    before = receiver.rejected
    hello = json.dumps({"v": 1, "kind": "hello", "experiment_id": "spoofed", "seq": 1}).encode()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(hello, (host, port))  # unsigned
        s.sendto(sign(hello, "not-the-secret"), (host, port))  # forged
    assert receiver.wait_for(lambda r: r.rejected >= before + 2, timeout=20)
    assert receiver.get("spoofed") is None
    # a worker's publisher signs with the inherited secret: its run appears
    with FramePublisher(receiver.address, "signed-run", label="signed") as pub:
        pub({"t": 0.0, "x_meas": [0.0] * 8})
    assert receiver.wait_for(lambda r: r.get("signed-run") is not None, timeout=20)


def test_sign_and_verify() -> None:
    payload = b'{"v": 1}'
    signed = sign(payload, "k")
    assert verify(signed, "k") == payload
    assert verify(signed, "other") is None and verify(payload, "k") is None
    assert verify(signed[:-1] + b"}", "k") == payload  # same bytes
    assert verify(signed[:-1] + b"]", "k") is None  # tampered payload
    receiver = FrameReceiver(secret="one")
    try:
        with FramePublisher(receiver.address, "wrong-key", secret="two") as pub:
            pub({"t": 0.0})
        assert receiver.wait_for(lambda r: r.rejected >= 2, timeout=20)  # hello, frame (and end)
        assert receiver.get("wrong-key") is None
    finally:
        receiver.close()
