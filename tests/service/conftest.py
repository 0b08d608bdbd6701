"""A real service for the tests: uvicorn in its own process on a free port, a temporary data directory, real
spawned workers and a real SQLite file."""

from __future__ import annotations

import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

ROOT = Path(__file__).resolve().parents[2]
TERMINAL = {"succeeded", "failed", "cancelled", "lost"}
#: The shared server's API token.
TOKEN = "test-token-1f3a"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Server:
    """``python -m uvicorn --factory app.main:create_app`` with SOFTMPC_* settings from ``env``."""

    def __init__(self, data_dir: Path, **env: Any) -> None:
        self.data_dir = data_dir
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = {
            **os.environ,
            "SOFTMPC_DATA_DIR": str(data_dir),
            "SOFTMPC_LIVE": "false",
            "SOFTMPC_DEVICE": "cpu",
            "SOFTMPC_WORKERS": "2",
            "SOFTMPC_HEARTBEAT_S": "0.5",
            "SOFTMPC_LEASE_S": "15",
            **{f"SOFTMPC_{k.upper()}": str(v) for k, v in env.items()},
        }
        if "api_token" not in env:
            self.env.pop("SOFTMPC_API_TOKEN", None)
        self.proc: subprocess.Popen[bytes] | None = None
        self.log = data_dir / f"server-{self.port}.log"

    def start(self, timeout: float = 180.0) -> Server:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        logf = self.log.open("ab")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "--factory", "app.main:create_app", "--host", "127.0.0.1",
             "--port", str(self.port), "--log-level", "warning"],
            cwd=ROOT, env=self.env, stdout=logf, stderr=subprocess.STDOUT,
        )  # fmt: skip
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"service exited with {self.proc.returncode}:\n{self.log.read_text()[-3000:]}"
                )
            try:
                if httpx.get(f"{self.url}/readyz", timeout=2).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"service not ready after {timeout} s:\n{self.log.read_text()[-3000:]}")

    def stop(self) -> int | None:
        """Ctrl-C (SIGINT); SIGKILL if it has not exited after 30 s. Returns the exit code (-9: it hung)."""
        rc = None
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                rc = self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                rc = self.proc.wait()
        self.proc = None
        return rc

    def kill(self) -> None:
        assert self.proc is not None
        self.proc.kill()
        self.proc.wait()
        self.proc = None

    @property
    def headers(self) -> dict[str, str]:
        """The Authorization header when the server has a token."""
        token = self.env.get("SOFTMPC_API_TOKEN")
        return {"Authorization": f"Bearer {token}"} if token else {}

    def client(self, **kw: Any) -> httpx.Client:
        return httpx.Client(base_url=f"{self.url}/api/v1", timeout=30, headers=self.headers, **kw)

    def db(self) -> sqlite3.Connection:
        return sqlite3.connect(self.data_dir / "softmpc.db", timeout=15)


def wait_job(
    c: httpx.Client, job_id: int, statuses: set[str] = TERMINAL, timeout: float = 90.0
) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        job = c.get(f"/jobs/{job_id}").json()
        if job["status"] in statuses:
            return job
        if time.monotonic() > deadline:
            raise AssertionError(f"job {job_id} still {job['status']} after {timeout} s: {job}")
        time.sleep(0.1)


def wait_for(predicate: Any, timeout: float = 30.0, what: str = "condition") -> Any:
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """One shared service (2 workers, a token) for the tests that do not restart or kill it."""
    srv = Server(tmp_path_factory.mktemp("service-data"), api_token=TOKEN).start()
    yield srv
    srv.stop()


@pytest.fixture
def api(server: Server) -> Iterator[httpx.Client]:
    with server.client() as c:
        yield c
