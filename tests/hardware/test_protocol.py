"""The UDP protocol v1: round trips, and every kind of bad message rejected with its reason and counted."""

from __future__ import annotations

import contextlib
import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.hardware.protocol import (
    MAX_DATAGRAM,
    PROTOCOL_VERSION,
    CommandMsg,
    Decoder,
    HeartbeatMsg,
    HelloMsg,
    ProtocolError,
    StateMsg,
    decode,
    encode,
)

pressure = st.floats(-50, 600, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
rate = st.floats(-100, 100, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    seq=st.integers(0, 2**40),
    t=st.floats(0, 1e9, allow_nan=False),
    p=st.tuples(pressure, pressure, pressure, pressure),
    q=st.tuples(angle, angle),
    dq=st.none() | st.tuples(rate, rate),
)
def test_state_round_trips_exactly(seq: int, t: float, p: tuple, q: tuple, dq: tuple | None) -> None:
    msg = StateMsg(seq=seq, t=t, p=p, q=q, dq=dq)
    assert decode(encode(msg)) == msg


@settings(max_examples=40, deadline=None)
@given(
    seq=st.integers(0, 2**40),
    p=st.tuples(*(st.floats(8, 400, allow_nan=False),) * 4),
    state_seq=st.integers(-1, 2**40),
    estop=st.booleans(),
)
def test_command_round_trips_exactly(seq: int, p: tuple, state_seq: int, estop: bool) -> None:
    msg = CommandMsg(seq=seq, p_ref=p, state_seq=state_seq, estop=estop, reason="x" if estop else "")
    assert decode(encode(msg)) == msg


def test_hello_and_heartbeat_round_trip() -> None:
    for msg in (HelloMsg(role="robot", name="r", session="s", rate_hz=400.0), HeartbeatMsg(seq=3, t=1.5)):
        assert decode(encode(msg)) == msg


def _state(**over: object) -> bytes:
    body: dict[str, object] = {
        "v": PROTOCOL_VERSION,
        "type": "state",
        "seq": 1,
        "t": 0.5,
        "p": [8, 8, 8, 8],
        "q": [0, 0],
    }
    body.update(over)
    return json.dumps({k: v for k, v in body.items() if v is not ...}).encode()


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"\xff\xfe not utf-8", "malformed"),
        (b"{not json", "malformed"),
        (b"[1, 2, 3]", "malformed"),
        (b"x" * (MAX_DATAGRAM + 1), "too_large"),
        (_state(v=0), "version"),
        (_state(v=2), "version"),
        (_state(v="1"), "version"),
        (_state(v=...), "version"),
        (_state(type="telemetry"), "unknown_type"),
        (_state(p=[8, 8, 8]), "invalid_field"),
        (_state(p=[8, 8, 8, "8"]), "invalid_field"),
        (_state(q=None), "invalid_field"),
        (_state(seq=1.5), "invalid_field"),
        (_state(seq=True), "invalid_field"),
        (_state(seq=-5), "invalid_field"),
        (b'{"v":1,"type":"state","seq":1,"t":0.5,"p":[NaN,8,8,8],"q":[0,0]}', "non_finite"),
        (b'{"v":1,"type":"state","seq":1,"t":Infinity,"p":[8,8,8,8],"q":[0,0]}', "non_finite"),
        (_state(p=[8, 8, 8, 1e6]), "out_of_range"),
        (_state(q=[0, 4.0]), "out_of_range"),
        (_state(t=-1.0), "out_of_range"),
        (b'{"v":1,"type":"command","seq":1,"p_ref":[8,8,8,401]}', "out_of_range"),
        (b'{"v":1,"type":"command","seq":1,"p_ref":[8,8,8,7.9]}', "out_of_range"),
        (b'{"v":1,"type":"command","seq":1,"p_ref":[8,8,8,8],"estop":"yes"}', "invalid_field"),
        (b'{"v":1,"type":"hello","role":"admin"}', "invalid_field"),
    ],
)
def test_bad_messages_are_rejected_with_their_reason(data: bytes, reason: str) -> None:
    with pytest.raises(ProtocolError) as info:
        decode(data)
    assert info.value.reason == reason


def test_decoder_counts_rejections_and_stale_and_lost_sequence_numbers() -> None:
    dec = Decoder()
    good = [encode(StateMsg(seq=s, t=s * 0.0025, p=(8, 8, 8, 8), q=(0, 0))) for s in (1, 2, 5, 6)]
    for data in (good[0], good[1], b"garbage", _state(v=0), good[2], good[1], good[3]):
        with contextlib.suppress(ProtocolError):
            dec.decode(data)
    st_ = dec.stats()
    assert st_["accepted"] == {"state": 4}
    assert st_["rejected"] == {"malformed": 1, "version": 1, "stale": 1}
    assert st_["lost"] == 2  # 3 and 4 never came


def test_decoder_accepts_a_restarted_sequence() -> None:
    dec = Decoder()
    dec.decode(encode(StateMsg(seq=5000, t=10.0, p=(8, 8, 8, 8), q=(0, 0))))
    dec.decode(encode(StateMsg(seq=0, t=0.0, p=(8, 8, 8, 8), q=(0, 0))))
    assert dec.restarts == 1 and dec.stats()["rejected_total"] == 0


def test_estop_commands_bypass_the_sequence_check() -> None:
    dec = Decoder()
    dec.decode(encode(CommandMsg(seq=10, p_ref=(100, 8, 8, 8))))
    msg = dec.decode(encode(CommandMsg(seq=0, p_ref=(8, 8, 8, 8), estop=True, reason="stop")))
    assert isinstance(msg, CommandMsg) and msg.estop


def test_encode_refuses_non_finite_numbers() -> None:
    with pytest.raises(ValueError):
        encode(StateMsg(seq=1, t=0.0, p=(float("nan"), 8, 8, 8), q=(0, 0)))
