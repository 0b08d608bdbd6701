"""Frames from a worker's FramePublisher to the service's FrameReceiver over loopback UDP."""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator

import numpy as np
import pytest

from app.live.publisher import MAX_DATAGRAM, FramePublisher, encode_message, parse_address, publisher_from_env
from app.live.receiver import FrameReceiver

from .conftest import short_run


@pytest.fixture
def receiver() -> Iterator[FrameReceiver]:
    r = FrameReceiver()
    yield r
    r.close()


def frame(t: float, u: float = 0.1, v: float = -0.2) -> dict[str, object]:
    return {
        "t": t,
        "x_meas": np.array([100.0, 8.0, 8.0, 200.0, 0.0, 0.0, u, v]),
        "x_true": None,
        "ref": [0.3, 0.0],
        "u": [100.0, 8.0, 8.0, 200.0],
        "plan": np.array([[u, v], [u + 0.01, v]]),
        "metrics": {"step_time_ms": 2.5, "mean_error": float("nan")},
    }


def test_frames_arrive_and_end(receiver: FrameReceiver) -> None:
    pub = FramePublisher(receiver.address, 7, label="demo", max_rate_hz=200)
    assert receiver.wait_for(lambda r: r.get("7") is not None, 5)  # the hello lists it before any frame
    pub(frame(0.0))
    assert receiver.wait_for(lambda r: r.get("7").received >= 1, 5)
    s = receiver.get("7")
    assert s is not None and s.label == "demo" and s.state() == "running"
    assert s.frame is not None and s.frame["x_meas"][6] == pytest.approx(0.1)
    assert s.frame["metrics"]["mean_error"] is None  # NaN is sent as null, never as invalid JSON
    for k in range(1, 5):
        pub(frame(0.01 * k, u=0.1 * k))
    pub.close()
    assert receiver.wait_for(lambda r: r.get("7").ended, 5)
    s = receiver.get("7")
    assert s.status == "finished" and s.state() == "finished"
    assert s.frame["x_meas"][6] == pytest.approx(0.4)  # the newest frame always gets through
    assert pub.sent == s.received + 2  # + hello + end: nothing lost on loopback
    assert s.lost == 0


def test_never_blocks_and_drops_oldest_without_a_listener() -> None:
    # Bind and close a socket to get a port nobody listens on.
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    pub = FramePublisher(("127.0.0.1", port), "x", queue_size=4, max_rate_hz=0.01)
    for k in range(1000):
        pub(frame(k * 0.01))
    assert len(pub._queue) == 4  # bounded: the oldest were dropped
    assert pub.submitted == 1000
    pub.close()
    pub(frame(99.0))  # after close: ignored, no error
    assert pub.submitted == 1000


def test_sender_coalesces_to_the_newest(receiver: FrameReceiver) -> None:
    pub = FramePublisher(receiver.address, "c", max_rate_hz=2, queue_size=64)
    for k in range(50):
        pub(frame(k * 0.01, u=k / 100))
    pub.close()
    assert receiver.wait_for(lambda r: r.get("c") is not None and r.get("c").ended, 5)
    s = receiver.get("c")
    assert s.received < 50 and s.frame["t"] == pytest.approx(0.49)
    assert s.dropped_by_sender == 50 - s.received


def test_large_plans_are_shortened_to_fit_a_datagram() -> None:
    msg = {
        "v": 1,
        "kind": "frame",
        "experiment_id": "e",
        "frame": {**frame(0.0), "plan": np.zeros((20000, 2))},
    }
    msg["frame"]["elites"] = [np.zeros((100, 2))] * 5
    data = encode_message(msg)
    assert len(data) <= MAX_DATAGRAM
    decoded = json.loads(data)
    assert "elites" not in decoded["frame"] and 0 < len(decoded["frame"]["plan"]) < 20000


def test_addresses_and_env(monkeypatch: pytest.MonkeyPatch, receiver: FrameReceiver) -> None:
    assert parse_address("127.0.0.1:9000") == ("127.0.0.1", 9000)
    for bad in ("9000", "host:x", "h:0", "h:70000"):
        with pytest.raises(ValueError):
            parse_address(bad)
    monkeypatch.delenv("SOFTMPC_LIVE_ADDRESS", raising=False)
    assert publisher_from_env(1) is None
    monkeypatch.setenv("SOFTMPC_LIVE_ADDRESS", receiver.address)
    pub = publisher_from_env(1, job_id=5)
    assert pub is not None and pub.job_id == "5"
    pub.close()
    assert receiver.wait_for(lambda r: r.get("1") is not None and r.get("1").ended, 5)
    assert receiver.get("1").job_id == "5"


def test_bad_datagrams_are_counted_not_fatal(receiver: FrameReceiver) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.sendto(b"not json", ("127.0.0.1", receiver.port))
    sock.sendto(json.dumps({"v": 99}).encode(), ("127.0.0.1", receiver.port))
    sock.close()
    assert receiver.wait_for(lambda r: r.bad == 2, 5)
    pub = FramePublisher(receiver.address, "ok")
    pub.close()
    assert receiver.wait_for(lambda r: r.get("ok") is not None, 5)


def test_a_real_closed_loop_streams_every_step(receiver: FrameReceiver) -> None:
    pub = FramePublisher(receiver.address, "run", max_rate_hz=1000, queue_size=256)
    result = short_run(pub, duration_s=0.1)
    pub.close()
    assert receiver.wait_for(lambda r: r.get("run") is not None and r.get("run").ended, 5)
    s = receiver.get("run")
    # The runner's own mailbox may coalesce too; every frame that reached us is a real step, the last included.
    assert 1 <= s.received <= len(result.t)
    assert s.frame["t"] == pytest.approx(result.t[-1])
    np.testing.assert_allclose(s.frame["x_meas"], result.x_meas[-1], atol=1e-9)
    h = s.history_arrays()
    assert np.all(np.diff(h[:, 0]) > 0) and np.allclose(h[:, 3:], [0.5, -0.3])
