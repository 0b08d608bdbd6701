"""Fixtures of the live-view tests: a real service on loopback (uvicorn in a thread), viser message decoding and
short real closed-loop runs."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import msgspec
import pytest
import uvicorn
import zstandard
from fastapi import FastAPI

from app.live.replay import ApiCatalog, ArtifactCatalog
from app.main import create_app
from app.settings import Settings


@contextmanager
def running_service(data_dir: Path, **overrides: Any) -> Iterator[tuple[FastAPI, str]]:
    """The whole service (REST API, dashboard, live view) on a free loopback port: yields (app, base URL)."""
    kwargs: dict[str, Any] = {"port": 0, "viser_port": 0, "workers": 1, "live": True, **overrides}
    settings = Settings(data_dir=data_dir, **kwargs)
    app = create_app(settings)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning"))
    thread = threading.Thread(target=server.run, name="test-uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 90
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("the service did not start")
        time.sleep(0.05)
    port = server.servers[0].sockets[0].getsockname()[1]
    base = f"http://127.0.0.1:{port}"
    if app.state.live is not None:
        # settings.port was 0: tell the stop button and the replay catalog where the API is.
        app.state.live.api_base = base
        app.state.live.catalog = ApiCatalog(base, settings.api_token, ArtifactCatalog(settings.artifacts_dir))
    try:
        yield app, base
    finally:
        server.should_exit = True
        thread.join(timeout=20)


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[FastAPI, str]]:
    with running_service(tmp_path_factory.mktemp("live-service")) as s:
        yield s


def decode_window(data: bytes) -> list[dict[str, Any]]:
    """The messages of one viser WebSocket window (16-byte header, zstd msgpack, then raw binary buffers)."""
    n_inner = int.from_bytes(data[:8], "little")
    n_comp = int.from_bytes(data[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(data[16 : 16 + n_comp], max_output_size=n_inner)
    messages: list[dict[str, Any]] = msgspec.msgpack.decode(inner)["messages"]
    return messages


def tip_positions(messages: list[dict[str, Any]], name: str = "/joint/tip") -> list[tuple[float, ...]]:
    return [
        tuple(m["position"])
        for m in messages
        if m.get("type") == "SetPositionMessage" and m.get("name") == name
    ]


def short_run(
    on_frame: Any, duration_s: float = 0.3, population: int = 32, stop: threading.Event | None = None
) -> Any:
    """A real closed-loop run: NEMPC on the analytical model against the analytical plant, a step reference."""
    from core.control.config import NEMPCConfig
    from core.control.nempc import NEMPC
    from core.experiments.references import StepReference
    from core.experiments.runner import run_closed_loop
    from core.physics.model import AnalyticalStepModel
    from core.physics.params import JointParams
    from core.plants.analytical import AnalyticalPlant

    params = JointParams()
    controller = NEMPC(AnalyticalStepModel(params), NEMPCConfig(population=population, horizon=5))
    reference = StepReference([[0.5, -0.3]], hold_s=duration_s)
    return run_closed_loop(
        AnalyticalPlant(params),
        controller,
        reference,
        duration_s=duration_s,
        control_dt=0.01,
        on_frame=on_frame,
        stop=stop,
    )
