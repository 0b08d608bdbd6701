"""A real service (``softmpc serve`` on a free port, temporary data directory) and Debian's chromium.

Never ``playwright install``: the browser is /usr/bin/chromium (``make browser``). Outside CI a missing browser
skips these tests; in CI (``CI`` set) it fails them.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest

CHROMIUM = Path(os.environ.get("SOFTMPC_CHROMIUM", "/usr/bin/chromium"))
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
#: A laptop screen.
VIEWPORT = {"width": 1366, "height": 768}
#: Every test service runs with a token, as a deployment beyond loopback must: the pages and their API calls
#: are exercised through the login cookie.
TOKEN = "browser-test-token"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Service:
    url: str
    data_dir: Path
    process: subprocess.Popen[bytes]
    log: Path
    token: str = TOKEN

    def api(self, method: str, path: str, **kw: Any) -> httpx.Response:
        headers = {"Authorization": f"Bearer {self.token}", **kw.pop("headers", {})}
        return httpx.request(method, f"{self.url}{path}", timeout=30, headers=headers, **kw)


def _start(tmp: Path, env_extra: dict[str, str]) -> Service:
    port = _free_port()
    data = tmp / "data"
    data.mkdir(parents=True, exist_ok=True)
    log = tmp / "serve.log"
    env = {
        **os.environ,
        "SOFTMPC_DATA_DIR": str(data),
        "SOFTMPC_HOST": "127.0.0.1",
        "SOFTMPC_PORT": str(port),
        "SOFTMPC_VISER_PORT": "0",
        "SOFTMPC_WORKERS": "2",
        "SOFTMPC_DEVICE": "cpu",
        "SOFTMPC_API_TOKEN": TOKEN,
        **env_extra,
    }
    softmpc = Path(sys.executable).with_name("softmpc")
    cmd = [str(softmpc), "serve"] if softmpc.exists() else [sys.executable, "-m", "app.cli.main", "serve"]
    with log.open("wb") as out:
        proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 90  # a cold first start (torch imports) can be slow on a busy machine
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"softmpc serve exited with {proc.returncode}:\n{log.read_text()[-3000:]}")
        try:
            if httpx.get(f"{url}/readyz", timeout=2).status_code == 200:
                return Service(url, data, proc, log)
        except httpx.HTTPError:
            pass
        time.sleep(0.3)
    _stop(proc)
    raise RuntimeError(f"softmpc serve not ready after 90 s:\n{log.read_text()[-3000:]}")


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


@pytest.fixture(scope="session")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    """The lab on a free port with an empty data directory, the token ``TOKEN`` and the live view."""
    svc = _start(tmp_path_factory.mktemp("svc"), {})
    yield svc
    _stop(svc.process)


def wait_ready(page: Any, timeout_ms: float = 60_000) -> None:
    """Wait until the page's module has run its ``init`` (main.js sets ``<body data-ready="true">``): before
    that, a form's own checks and a list's handlers are not attached yet."""
    page.locator('body[data-ready="true"]').wait_for(state="attached", timeout=timeout_ms)


def new_context(browser: Any, svc: Service, *, logged_in: bool = True) -> Any:
    """A browser context on ``svc``; ``logged_in``: with the session cookie that /login sets."""
    from app.web.auth import SESSION_COOKIE

    context = browser.new_context(viewport=VIEWPORT, base_url=svc.url)
    if logged_in:
        context.add_cookies(
            [
                {
                    "name": SESSION_COOKIE,
                    "value": svc.token,
                    "url": svc.url,
                    "httpOnly": True,
                    "sameSite": "Strict",
                }
            ]
        )
    return context


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    # Module scope, not session: Playwright's sync API keeps an asyncio loop running in the main thread while
    # it is open, which would break every later test that calls asyncio.run().
    if not CHROMIUM.exists() or shutil.which(str(CHROMIUM)) is None:
        msg = f"{CHROMIUM} missing: run `make browser` (apt-get install chromium)"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        yield b
        b.close()


@dataclass
class Watched:
    """A page with what went wrong on it: console errors, page errors and requests to other origins."""

    page: Any
    origin: str
    errors: list[str] = field(default_factory=list)
    foreign: list[str] = field(default_factory=list)
    failed: list[tuple[int, str]] = field(default_factory=list)

    def problems(self, allow: frozenset[int] = frozenset()) -> list[str]:
        """Everything that went wrong, except HTTP answers with a status in ``allow`` (e.g. an expected 422)."""
        return (
            self.errors
            + [f"request outside the service: {u}" for u in self.foreign]
            + [f"HTTP {code} for {url}" for code, url in self.failed if code not in allow]
        )


@pytest.fixture
def page(browser: Any, service: Service) -> Iterator[Watched]:
    context = new_context(browser, service)
    pg = context.new_page()
    pg.set_default_timeout(20_000)
    w = Watched(pg, service.url)

    def on_console(msg: Any) -> None:
        # A failed HTTP answer is logged as "Failed to load resource"; those are judged by status below.
        if msg.type == "error" and not msg.text.startswith("Failed to load resource"):
            w.errors.append(f"console: {msg.text}")

    def on_request(req: Any) -> None:
        url = req.url
        if not (url.startswith(service.url) or url.startswith(("data:", "blob:", "about:"))):
            w.foreign.append(url)

    pg.on("console", on_console)
    pg.on("pageerror", lambda exc: w.errors.append(f"page error: {exc}"))
    pg.on("request", on_request)
    pg.on("response", lambda r: w.failed.append((r.status, r.url)) if r.status >= 400 else None)
    yield w
    context.close()


@pytest.fixture(scope="session")
def shots(artifacts_dir: Path) -> Path:
    """Screenshots of the dashboard's pages: test-artifacts/dashboard/."""
    d = artifacts_dir / "dashboard"
    d.mkdir(parents=True, exist_ok=True)
    return d
