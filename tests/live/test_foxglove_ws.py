"""The live view as a Foxglove WebSocket stream (app/live/foxglove_ws.py), read by a client written from the
Foxglove WebSocket protocol (ws-protocol's spec: the subprotocol, serverInfo, advertise, subscribe, and binary
message data frames ``0x01 | uint32 subscription | uint64 log time ns | payload``), not from our server code."""

from __future__ import annotations

import json
import struct
import time
from typing import Any

import jsonschema
import pytest
from websockets.sync.client import connect

from app.live.foxglove_ws import LIVE_TOPICS, FoxgloveLive
from app.live.receiver import FrameReceiver
from core.data.mcap import SCHEMAS

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


class Client:
    """A minimal Foxglove WebSocket client: the channels advertised, every channel subscribed, messages decoded."""

    def __init__(self, url: str) -> None:
        self.ws = connect(url, subprotocols=SUBPROTOCOLS)  # type: ignore[list-item]
        self.info: dict[str, Any] = {}
        self.channels: dict[int, dict[str, Any]] = {}
        deadline = time.monotonic() + 10
        while (not self.info or len(self.channels) < len(LIVE_TOPICS)) and time.monotonic() < deadline:
            msg = json.loads(self.ws.recv(timeout=10))
            if msg["op"] == "serverInfo":
                self.info = msg
            elif msg["op"] == "advertise":
                self.channels.update({c["id"]: c for c in msg["channels"]})
        self.by_sub = dict(enumerate(self.channels.values(), start=1))
        subs = [{"id": sid, "channelId": c["id"]} for sid, c in self.by_sub.items()]
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        time.sleep(0.3)  # the server applies the subscription before the test logs

    def messages(self, n: int, timeout: float = 10.0) -> list[tuple[str, int, dict[str, Any]]]:
        """The next ``n`` message data frames as (topic, log time ns, decoded JSON payload)."""
        out: list[tuple[str, int, dict[str, Any]]] = []
        deadline = time.monotonic() + timeout
        while len(out) < n and time.monotonic() < deadline:
            data = self.ws.recv(timeout=max(0.01, deadline - time.monotonic()))
            if isinstance(data, str):
                continue  # control-plane text (status, advertise of a later channel)
            op, sub, log_ns = struct.unpack_from("<BIQ", data)
            assert op == 0x01, f"unexpected binary opcode {op}"
            out.append((self.by_sub[sub]["topic"], log_ns, json.loads(data[13:])))
        return out

    def drain(self, quiet_s: float = 0.5) -> list[tuple[str, int, dict[str, Any]]]:
        """Every message data frame until none came for ``quiet_s``."""
        out: list[tuple[str, int, dict[str, Any]]] = []
        while True:
            try:
                out += self.messages(1, timeout=quiet_s)
            except TimeoutError:
                return out

    def close(self) -> None:
        self.ws.close()


def frame(t: float, u: float = 0.3) -> dict[str, Any]:
    return {
        "t": t,
        "x_meas": [10.0, 20.0, 30.0, 40.0, 0.1, 0.2, u, -0.1],
        "x_true": [11.0, 21.0, 31.0, 41.0, 0.1, 0.2, u + 0.01, -0.11],
        "ref": [0.2, 0.1],
        "u": [100.0, 8.0, 8.0, 200.0],
        "plan": [[u, -0.1], [u + 0.01, -0.09], [u + 0.02, -0.08]],
        "metrics": {"mean_error": 0.12, "step_time_ms": 15.0, "plan_age_ms": 30.0, "latency_ms": 31.0,
                    "deadline_misses": 2.0, "cost": 3.5, "model_version": 1.0, "planner": "nempc"},
    }  # fmt: skip


def datagram(eid: str, seq: int, fr: dict[str, Any] | None, kind: str = "frame") -> dict[str, Any]:
    return {"v": 1, "kind": kind, "experiment_id": eid, "job_id": f"job-{eid}", "label": eid, "seq": seq,
            "frame": fr}  # fmt: skip


@pytest.fixture
def stream() -> Any:
    receiver = FrameReceiver(secret="")
    bridge = FoxgloveLive(receiver, port=0).start()
    client = Client(bridge.url)
    yield receiver, bridge, client
    client.close()
    bridge.stop()
    receiver.close()


def test_every_topic_is_advertised_with_the_export_schemas(stream: Any) -> None:
    _, _, client = stream
    assert client.ws.subprotocol in SUBPROTOCOLS
    assert client.info["name"] == "softmpc"
    # data only: nothing a client could publish, call or set
    assert not set(client.info.get("capabilities", [])) & {"clientPublish", "services", "parameters"}
    topics = {c["topic"]: c for c in client.channels.values()}
    assert set(topics) == set(LIVE_TOPICS)
    for topic, c in topics.items():
        assert c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema"
        assert c["schemaName"] == LIVE_TOPICS[topic]
        body = json.loads(c["schema"])
        assert {k: v for k, v in body.items() if k != "$schema"} == SCHEMAS[c["schemaName"]]


def test_a_frame_arrives_on_every_topic_valid_and_in_si_units(stream: Any) -> None:
    receiver, bridge, client = stream
    before = time.time_ns()
    receiver.handle(datagram("e1", 1, frame(1.5)))
    got = client.drain()
    assert len(got) == len(
        LIVE_TOPICS
    )  # one message per topic (/events: the run is followed from this frame)
    by_topic = {t: (ns, m) for t, ns, m in got}
    assert {"/state", "/command", "/reference", "/plan", "/timing", "/metrics", "/tf", "/scene", "/events",
            "/extra"} <= set(by_topic)  # fmt: skip
    schemas = {c["topic"]: json.loads(c["schema"]) for c in client.channels.values()}
    for topic, (ns, msg) in by_topic.items():
        jsonschema.validate(msg, schemas[topic])
        assert before <= ns <= time.time_ns()  # logged at the wall-clock time the frame reached the service
    state = by_topic["/state"][1]
    assert state["t"] == 1.5 and state["measured"]["u"] == 0.3 and state["true"]["p1"] == 11.0
    assert by_topic["/command"][1]["pressures_kpa"] == [100.0, 8.0, 8.0, 200.0]
    assert by_topic["/plan"][1]["u"] == [0.3, 0.31, 0.32] and by_topic["/plan"][1]["v_end"] == -0.08
    timing = by_topic["/timing"][1]
    assert timing["step_time_ms"] == 15.0 and timing["plan_age_s"] == pytest.approx(0.030)
    assert timing["latency_s"] == pytest.approx(0.031)
    metrics = by_topic["/metrics"][1]
    # the run's running mean as the frame has it; the tracking error of this frame on the true angles
    assert metrics["mean_error"] == 0.12 and metrics["cost"] == 3.5 and metrics["model_version"] == 1.0
    assert metrics["tracking_error"] == pytest.approx(((0.31 - 0.2) ** 2 + (-0.11 - 0.1) ** 2) ** 0.5)
    assert by_topic["/extra"][1]["deadline_misses"] == 2.0
    follow = by_topic["/events"][1]
    assert follow["kind"] == "follow" and follow["detail"]["experiment_id"] == "e1"
    assert bridge.frames == 1


def test_it_follows_the_newest_running_experiment(stream: Any) -> None:
    receiver, bridge, client = stream
    receiver.handle(datagram("old", 1, frame(0.1, u=0.1)))
    client.drain()
    time.sleep(0.01)
    receiver.handle(datagram("new", 1, frame(0.1, u=0.5)))  # a newer run: followed from its first frame
    got = client.drain()
    assert [m["detail"]["experiment_id"] for t, _, m in got if t == "/events"] == ["new"]
    receiver.handle(datagram("old", 2, frame(0.2, u=0.2)))  # the older run goes on: not sent
    receiver.handle(datagram("new", 2, frame(0.2, u=0.6)))
    got = client.drain()
    assert [m["measured"]["u"] for t, _, m in got if t == "/state"] == [0.6]
    assert not [m for t, _, m in got if t == "/events"]
    receiver.handle(datagram("new", 3, None, kind="end"))  # the newer one ends: the older is followed again
    receiver.handle(datagram("old", 3, frame(0.3, u=0.3)))
    got = client.drain()
    assert [m["measured"]["u"] for t, _, m in got if t == "/state"] == [0.3]
    assert [m["detail"]["experiment_id"] for t, _, m in got if t == "/events"] == ["old"]
    assert bridge.following == "old" and bridge.frames == 4  # old 1, new 1, new 2, old 3


def test_a_frame_without_a_state_sends_nothing_and_the_receiver_goes_on(stream: Any) -> None:
    receiver, bridge, client = stream
    assert bridge.frames == 0
    receiver.handle(datagram("e1", 1, {"t": 0.1, "x_meas": [1, 2]}))  # a malformed state: no message
    receiver.handle(datagram("e1", 2, frame(0.2)))
    got = client.drain()
    states = [m for t, _, m in got if t == "/state"]
    assert len(states) == 1 and states[0]["t"] == 0.2 and bridge.frames == 1
    assert receiver.get("e1") is not None and receiver.get("e1").received == 2  # type: ignore[union-attr]


def test_the_setting_needs_the_live_view() -> None:
    from pydantic import ValidationError

    from app.settings import Settings

    with pytest.raises(ValidationError, match="SOFTMPC_FOXGLOVE_PORT"):
        Settings(live=False, foxglove_port=8765)
    with pytest.raises(ValidationError, match="foxglove_port"):
        Settings(foxglove_port=70000)
    assert Settings().foxglove_port is None  # off by default


def test_the_service_streams_a_running_experiment_to_foxglove(tmp_path: Any) -> None:
    """The real service (uvicorn, a spawned experiment worker, the signed UDP frames) with the stream on: a client
    sees the experiment's follow event and its states, time rising."""
    import httpx

    from .conftest import running_service

    with running_service(tmp_path, foxglove_port=0) as (app, base):
        bridge = app.state.foxglove
        assert bridge is not None and bridge.port
        client = Client(bridge.url)
        try:
            body = {"name": "foxglove e2e", "plant": "analytical", "nempc": {"population": 32, "horizon": 5},
                    "reference": {"kind": "steps", "targets": [[0.4, -0.2]], "hold_s": 4.0}, "duration_s": 4.0}  # fmt: skip
            r = httpx.post(f"{base}/api/v1/experiments", json=body, timeout=30)
            assert r.status_code == 202, r.text
            rid = str(r.json()["id"])
            got: list[tuple[str, int, dict[str, Any]]] = []
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and sum(t == "/state" for t, _, _ in got) < 20:
                got += client.drain(quiet_s=1.0)
        finally:
            client.close()
    follows = [m["detail"]["experiment_id"] for t, _, m in got if t == "/events" and m["kind"] == "follow"]
    assert follows == [rid]
    ts = [m["t"] for t, _, m in got if t == "/state"]
    assert len(ts) >= 20 and ts == sorted(ts) and ts[-1] > ts[0]
    log_ns = [ns for t, ns, _ in got if t == "/state"]
    assert log_ns == sorted(log_ns)
