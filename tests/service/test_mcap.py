"""A real experiment, recorded by the CLI in the service's database, exported as MCAP by the CLI (by id and by
directory) and by ``GET /experiments/{id}/mcap``; every file is read back with the ``mcap`` reader and every
topic's message count and time range checked."""

from __future__ import annotations

import io
import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from app.cli.main import cli
from tests.service.conftest import TOKEN, Server

runner = CliRunner()
CONTROL_DT = 0.02
HORIZON = 3
STEP_TOPICS = ("/state", "/command", "/reference", "/plan", "/timing", "/metrics", "/tf", "/scene")


def _topics(data: bytes) -> dict[str, list[int]]:
    """Log times (ns) per topic, read with the mcap reader (the summary's counts must agree)."""
    reader = make_reader(io.BytesIO(data))
    out: dict[str, list[int]] = {}
    for _schema, channel, msg in reader.iter_messages(log_time_order=True):
        json.loads(msg.data)  # every message is JSON
        out.setdefault(channel.topic, []).append(msg.log_time)
    summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    assert counts == {t: len(v) for t, v in out.items()}
    return out


def _check(topics: dict[str, list[int]], n: int, epoch_ns: int = 0) -> None:
    assert set(topics) == {*STEP_TOPICS, "/metrics/summary"}
    end = epoch_ns + round((n - 1) * CONTROL_DT * 1e9)
    for topic in STEP_TOPICS:
        times = topics[topic]
        assert len(times) == n and times[0] == epoch_ns and times[-1] == end, topic
    assert topics["/metrics/summary"] == [end]


@pytest.fixture(scope="module")
def recorded(server: Server, dlmpc_dir: Path) -> dict[str, Any]:
    """One closed-loop run (rig, the paper's N_sim, population 16, 1 s) recorded in the service's database."""
    args = ["experiment", "--plant", '{"plant": "rig"}', "--model", "dlmpc:surrogate", "--dlmpc-dir",
            str(dlmpc_dir), "--duration", "1",
            "--controller", json.dumps({"population": 16, "horizon": HORIZON, "control_dt": CONTROL_DT}),
            "--reference", '{"kind": "steps", "targets": [[0.3, -0.2]], "hold_s": 1.0}',
            "--seed", "3", "--data-dir", str(server.data_dir)]  # fmt: skip
    with server.db() as con:
        before = {r[0] for r in con.execute("SELECT id FROM experiments")}
    result = runner.invoke(cli, args)
    assert result.exit_code == 0, result.output
    metrics = json.loads(result.stdout.strip().splitlines()[-1])
    with server.db() as con:
        rows = con.execute("SELECT id, artifact_dir FROM experiments WHERE origin = 'cli'").fetchall()
    ((rid, art),) = [r for r in rows if r[0] not in before]  # the shared server's jobs may add records too
    return {"id": int(rid), "dir": server.data_dir / art, "n": int(metrics["n_steps"])}


def test_the_cli_exports_a_recorded_experiment_by_id_and_by_directory(
    server: Server, recorded: dict[str, Any], tmp_path: Path
) -> None:
    n = recorded["n"]
    assert n == 50
    by_id = tmp_path / "by-id.mcap"
    r = runner.invoke(cli, ["export", "mcap", "--experiment", str(recorded["id"]), "--out", str(by_id),
                            "--data-dir", str(server.data_dir)])  # fmt: skip
    assert r.exit_code == 0, r.output
    line = json.loads(r.stdout.strip().splitlines()[-1])
    assert line["topics"]["/state"]["messages"] == n and line["bytes"] == by_id.stat().st_size
    _check(_topics(by_id.read_bytes()), n)
    # the run kept its whole predicted path (plan.npy): /plan over the horizon, the tip path in /scene
    reader = make_reader(io.BytesIO(by_id.read_bytes()))
    plan = [json.loads(m.data) for _s, _c, m in reader.iter_messages(topics=["/plan"])]
    assert all(len(p["u"]) == len(p["v"]) == HORIZON + 1 for p in plan) and plan[0]["dt"] == 0.02
    scene = next(json.loads(m.data) for _s, _c, m in reader.iter_messages(topics=["/scene"]))
    assert [e["id"] for e in scene["entities"]] == ["body", "plan"]
    by_dir = tmp_path / "by-dir.mcap"
    r = runner.invoke(cli, ["export", "mcap", "--experiment", str(recorded["dir"]), "--out", str(by_dir)])
    assert r.exit_code == 0, r.output
    _check(_topics(by_dir.read_bytes()), n)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--experiment", "999999"], "--experiment: experiment 999999 not found"),
        (["--experiment", "no-such-thing"], "--experiment: 'no-such-thing' is neither"),
    ],
)
def test_the_cli_rejects_a_bad_source_with_one_line(
    server: Server, tmp_path: Path, args: list[str], needle: str
) -> None:
    r = runner.invoke(cli, ["export", "mcap", *args, "--out", str(tmp_path / "x.mcap"),
                            "--data-dir", str(server.data_dir)])  # fmt: skip
    assert r.exit_code == 2 and needle in r.output and len(r.output.strip().splitlines()) == 1


def test_the_api_streams_the_experiment_as_an_mcap_download(
    server: Server, api: httpx.Client, recorded: dict[str, Any]
) -> None:
    rid, n = recorded["id"], recorded["n"]
    r = api.get(f"/experiments/{rid}/mcap")
    assert r.status_code == 200, r.text
    assert r.headers["content-disposition"] == f'attachment; filename="experiment-{rid}.mcap"'
    _check(_topics(r.content), n)
    meta = {m.name: m.metadata for m in make_reader(io.BytesIO(r.content)).iter_metadata()}
    assert meta["softmpc"]["source"] == f"experiment {rid}" and meta["softmpc"]["epoch_ns"] == "0"
    # wall-clock log times start at the record's start time
    started = datetime.fromisoformat(meta["softmpc"]["started_at"])
    wall = api.get(f"/experiments/{rid}/mcap", params={"wall_clock": "true"})
    assert wall.status_code == 200
    epoch = (started - datetime(1970, 1, 1, tzinfo=UTC)) // (started.resolution) * 1000
    _check(_topics(wall.content), n, epoch_ns=epoch)
    # authenticated like every /api/v1 route; unknown records are a 404 problem
    anon = httpx.get(f"{server.url}/api/v1/experiments/{rid}/mcap", timeout=30)
    assert anon.status_code == 401 and anon.headers["content-type"].startswith("application/problem+json")
    missing = api.get("/experiments/999999/mcap")
    assert missing.status_code == 404 and "999999" in missing.json()["detail"]


def test_the_experiment_page_links_the_download(server: Server, recorded: dict[str, Any]) -> None:
    rid = recorded["id"]
    cookies = {"softmpc_token": TOKEN}  # the dashboard's session cookie authenticates the download too
    page = httpx.get(f"{server.url}/experiments/{rid}", cookies=cookies, timeout=30)
    assert (
        page.status_code == 200 and f'id="download-mcap" href="/api/v1/experiments/{rid}/mcap"' in page.text
    )
    r = httpx.get(f"{server.url}/api/v1/experiments/{rid}/mcap", cookies=cookies, timeout=30)
    assert r.status_code == 200 and r.content.startswith(b"\x89MCAP0\r\n")
