"""Hardening (issue 16, items 4, 5, 7): cross-site requests and foreign Hosts in no-token mode, token failures
rate limited, short tokens refused beyond loopback, no token in the access log, bounded event streams and
simulations. Each against a real service (uvicorn in its own process)."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from pydantic import ValidationError

from app.settings import MIN_TOKEN_LENGTH, Settings
from tests.service.conftest import ROOT, Server, wait_for

LONG_TOKEN = "hardening-token-0123456789abcdef"


@pytest.fixture(scope="module")
def open_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """No token (loopback), jobs paused: a job stays queued until cancelled; at most 2 event streams."""
    srv = Server(tmp_path_factory.mktemp("open"), jobs_paused="true", max_event_streams=2).start()
    yield srv
    srv.stop()


def _queued_job(c: httpx.Client) -> int:
    r = c.post("/jobs", json={"kind": "sleep", "seconds": 1, "steps": 1})
    assert r.status_code == 202, r.text
    return int(r.json()["id"])


def test_cross_site_posts_are_refused_without_a_token(open_server: Server) -> None:
    evil = {"Origin": "http://evil.example"}
    form = {"content-type": "application/x-www-form-urlencoded"}
    with open_server.client() as c:
        job = _queued_job(c)
        # the attack of the issue: a cross-site form cancels the job, triggers the e-stop
        r = c.post(f"/jobs/{job}/cancel", content=b"x=1", headers={**form, **evil})
        assert r.status_code == 403, r.text
        assert r.headers["content-type"].startswith("application/problem+json")
        assert c.post("/estop", content=b"x=1", headers={**form, **evil}).status_code == 403
        assert c.post(f"/jobs/{job}/cancel", headers=evil).status_code == 403  # no body, still cross-site
        assert c.post(f"/jobs/{job}/cancel", headers={"Origin": "null"}).status_code == 403
        assert c.post(f"/jobs/{job}/cancel", headers={"Sec-Fetch-Site": "cross-site"}).status_code == 403
        # a non-JSON body is refused even without an Origin (a form, text/plain: what a page can send)
        assert c.post(f"/jobs/{job}/cancel", content=b"x=1", headers=form).status_code == 415
        assert (
            c.post(f"/jobs/{job}/cancel", content=b"{}", headers={"content-type": "text/plain"}).status_code
            == 415
        )
        assert c.post("/jobs", content=b'{"kind": "sleep"}', headers={"content-type": ""}).status_code == 415
        assert c.get(f"/jobs/{job}").json()["status"] == "queued"  # nothing of the above reached the job
        # the dashboard's own calls: same origin, JSON or no body at all
        same = {"Origin": open_server.url}
        assert (
            c.post("/jobs", json={"kind": "sleep", "seconds": 1, "steps": 1}, headers=same).status_code == 202
        )
        assert c.post(f"/jobs/{job}/cancel", headers=same).status_code == 202
        assert c.get(f"/jobs/{job}").json()["status"] == "cancelled"


def test_a_foreign_host_is_refused(open_server: Server) -> None:
    for path in ("/api/v1/jobs", "/", "/healthz"):
        r = httpx.get(f"{open_server.url}{path}", headers={"Host": "attacker.example"})
        assert r.status_code == 421, (path, r.status_code)
        r = httpx.get(f"{open_server.url}{path}", headers={"Host": f"localhost:{open_server.port}"})
        assert r.status_code == 200, (path, r.status_code)


def test_event_streams_are_capped(open_server: Server) -> None:
    with open_server.client() as c, httpx.Client(base_url=c.base_url, timeout=30) as streams:
        job = _queued_job(c)
        url = f"/jobs/{job}/events"
        first = streams.stream("GET", url)
        second = streams.stream("GET", url)
        a, b = first.__enter__(), second.__enter__()
        try:
            assert a.status_code == 200 and b.status_code == 200
            r = c.get(url)
            assert r.status_code == 429 and int(r.headers["retry-after"]) > 0, r.text
            assert c.get("/jobs").status_code == 200  # the rest of the API still answers
        finally:
            first.__exit__(None, None, None)
        # the closed stream's place is free again (the server notices the disconnect at its next poll)
        wait_for(lambda: _stream_status(c, url) == 200, what="a free stream place")
        second.__exit__(None, None, None)
        assert c.post(f"/jobs/{job}/cancel").status_code == 202


def _stream_status(c: httpx.Client, url: str) -> int:
    with c.stream("GET", url) as r:
        return r.status_code


def test_rig_simulation_cost_is_bounded(open_server: Server) -> None:
    with open_server.client() as c:
        body = {"plant": "rig", "u": [300, 100, 250, 150], "dt": 0.001, "steps": 10_000}
        r = c.post("/simulate", json=body)
        assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body.steps", r.text
        r = c.post("/simulate", json={**body, "dt": 0.02, "steps": 10})
        assert r.status_code == 200 and len(r.json()["x"]) == 11


def test_short_tokens_beyond_loopback_are_served_with_a_warning(tmp_path: Path) -> None:
    """A token under MIN_TOKEN_LENGTH on a public bind is a warning (the start-up log and /readyz), not a refusal:
    the lab's Docker check serves with SOFTMPC_API_TOKEN=test on 0.0.0.0. No token beyond loopback is refused."""
    short = Settings(host="0.0.0.0", api_token="s3cret", data_dir=tmp_path)
    assert len(short.warnings) == 1
    assert "SOFTMPC_API_TOKEN" in short.warnings[0] and f"under {MIN_TOKEN_LENGTH}" in short.warnings[0]
    assert Settings(host="0.0.0.0", api_token=LONG_TOKEN, data_dir=tmp_path).warnings == []
    assert Settings(host="127.0.0.1", api_token="s3cret", data_dir=tmp_path).warnings == []
    with pytest.raises(ValidationError, match="SOFTMPC_API_TOKEN is required"):
        Settings(host="0.0.0.0", api_token=None, data_dir=tmp_path)
    srv = Server(tmp_path / "short", api_token="test", host="0.0.0.0", jobs_paused="true").start()
    try:
        ready = httpx.get(f"{srv.url}/readyz", timeout=30).json()
        assert ready["status"] == "ok" and len(ready["warnings"]) == 1
        assert "SOFTMPC_API_TOKEN is 4 characters" in ready["warnings"][0]
        assert "settings: SOFTMPC_API_TOKEN is 4 characters" in srv.log.read_text()
        bad = httpx.get(f"{srv.url}/api/v1/jobs", headers={"Authorization": "Bearer tesT"}, timeout=30)
        assert bad.status_code == 401
        ok = httpx.get(f"{srv.url}/api/v1/jobs", headers={"Authorization": "Bearer test"}, timeout=30)
        assert ok.status_code == 200
    finally:
        srv.stop()


@pytest.fixture(scope="module")
def logged_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """A token server whose access log is on (the shared fixture logs warnings only)."""
    srv = Server(tmp_path_factory.mktemp("logged"), api_token=LONG_TOKEN)
    srv.data_dir.mkdir(parents=True, exist_ok=True)
    srv.proc = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "--factory", "app.main:create_app", "--host", "127.0.0.1",
         "--port", str(srv.port), "--log-level", "info"],
        cwd=ROOT, env=srv.env, stdout=srv.log.open("ab"), stderr=subprocess.STDOUT,
    )  # fmt: skip
    wait_for(lambda: _ready(srv), timeout=60, what="the service")
    yield srv
    srv.stop()


def _ready(srv: Server) -> bool:
    assert srv.proc is not None and srv.proc.poll() is None, srv.log.read_text()[-2000:]
    try:
        return httpx.get(f"{srv.url}/readyz", timeout=2).status_code == 200
    except httpx.HTTPError:
        return False


def test_token_query_values_never_reach_the_access_log(logged_server: Server) -> None:
    assert httpx.get(f"{logged_server.url}/viser/?token={LONG_TOKEN}").status_code in (200, 503)
    assert httpx.get(f"{logged_server.url}/api/v1/jobs?limit=1&token={LONG_TOKEN}").status_code == 401
    wait_for(
        lambda: logged_server.log.read_text().count("token=[redacted]") >= 2, what="the access log lines"
    )
    assert LONG_TOKEN not in logged_server.log.read_text()


def test_wrong_tokens_are_rate_limited(logged_server: Server) -> None:
    from app.api.deps import MAX_FAILURES

    good = {"Authorization": f"Bearer {LONG_TOKEN}"}
    with httpx.Client(base_url=f"{logged_server.url}/api/v1", timeout=10) as c:
        assert c.get("/jobs", headers=good).status_code == 200
        assert c.get("/jobs").status_code == 401  # no token presented: not a failed guess
        for i in range(MAX_FAILURES):
            r = c.get("/jobs", headers={"Authorization": f"Bearer guess-{i}"})
            assert r.status_code == 401, (i, r.status_code)
        r = c.get("/jobs", headers={"Authorization": "Bearer one-more-guess"})
        assert r.status_code == 429 and int(r.headers["retry-after"]) > 0, r.text
        assert c.get("/jobs", headers=good).status_code == 429  # locked out, right token or not
        # the dashboard's login counts into the same limiter
        r = httpx.post(f"{logged_server.url}/login", data={"token": "guess", "next": "/"})
        assert r.status_code == 429
    assert httpx.get(f"{logged_server.url}/healthz").status_code == 200  # probes need no token
