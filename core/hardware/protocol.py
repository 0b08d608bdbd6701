"""The softmpc UDP robot protocol, version 1: JSON messages, one per datagram (spec: docs/udp-protocol.md).

Every message is a JSON object with ``"v": 1`` and a ``"type"``:

* ``state`` (robot → controller): ``seq`` (int ≥ 0, increasing), ``t`` (s, robot clock), ``p`` (4 kPa),
  ``q`` (2 rad: u, v) and optionally ``dq`` (2 rad/s), ``p_applied`` (4 kPa, the command in effect),
  ``base_quat`` / ``tip_quat`` (4: w, x, y, z).
* ``command`` (controller → robot): ``seq``, ``p_ref`` (4 kPa in 8–400) and optionally ``state_seq`` (the state
  this command answers, for latency measurement), ``estop`` (bool: latch the safe command) and ``reason``.
* ``hello`` (both ways): ``role`` ("robot" | "controller"), ``name``, optional ``session`` and ``rate_hz``.
* ``heartbeat`` (both ways): ``seq``, ``t``.

Decoding validates structure, types and ranges and raises :class:`ProtocolError` with a short reason code;
:class:`Decoder` counts every accepted and rejected message by reason, so a driver never crashes on bad input.
"""

from __future__ import annotations

import json
import math
import threading
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Literal

from core.state import P_MAX, P_MIN

PROTOCOL_VERSION = 1
#: Largest datagram a sender may produce (bytes); larger input is rejected unread.
MAX_DATAGRAM = 1400
#: Plausibility bounds of a state (outside them the sensors or the link are broken, not the robot moving).
STATE_P_RANGE = (-50.0, 600.0)  # kPa
STATE_Q_RANGE = (-math.pi, math.pi)  # rad
STATE_DQ_RANGE = (-100.0, 100.0)  # rad/s
MAX_SEQ = 2**53
#: A sequence number this far below the last one (or 0) means the peer restarted.
RESTART_GAP = 1000

#: Reasons a message is rejected. "non_finite" and "out_of_range" states are a safety matter (they stop a run).
REJECT_REASONS = (
    "too_large",
    "malformed",
    "version",
    "unknown_type",
    "invalid_field",
    "non_finite",
    "out_of_range",
    "stale",
)


class ProtocolError(ValueError):
    """A message that must be dropped. ``reason`` is one of :data:`REJECT_REASONS`; ``msg_type`` the message's
    ``"type"`` where it was readable (``""`` otherwise): only a bad ``state`` is a safety matter."""

    def __init__(self, reason: str, detail: str = "", msg_type: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail
        self.msg_type = msg_type

    @property
    def bad_state(self) -> bool:
        """A state of this protocol version that is non-finite or implausible: a broken sensor (stops a run)."""
        return self.msg_type == "state" and self.reason in ("non_finite", "out_of_range")


@dataclass(frozen=True)
class StateMsg:
    """A robot state. p: 4 kPa; q: (u, v) rad; dq: (du, dv) rad/s or None; t: robot clock (s)."""

    seq: int
    t: float
    p: tuple[float, float, float, float]
    q: tuple[float, float]
    dq: tuple[float, float] | None = None
    p_applied: tuple[float, float, float, float] | None = None
    base_quat: tuple[float, float, float, float] | None = None
    tip_quat: tuple[float, float, float, float] | None = None
    type: Literal["state"] = "state"


@dataclass(frozen=True)
class CommandMsg:
    """A pressure command. p_ref: 4 kPa (8–400); state_seq: the state it answers (or -1)."""

    seq: int
    p_ref: tuple[float, float, float, float]
    state_seq: int = -1
    estop: bool = False
    reason: str = ""
    type: Literal["command"] = "command"


@dataclass(frozen=True)
class HelloMsg:
    role: Literal["robot", "controller"]
    name: str = ""
    session: str = ""
    rate_hz: float | None = None
    type: Literal["hello"] = "hello"


@dataclass(frozen=True)
class HeartbeatMsg:
    seq: int
    t: float
    type: Literal["heartbeat"] = "heartbeat"


Message = StateMsg | CommandMsg | HelloMsg | HeartbeatMsg


# ---------------------------------------------------------------------------------------------- encoding


def _drop_none(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items() if v is not None}


def encode(msg: Message) -> bytes:
    """Serialise ``msg`` to one datagram (compact JSON, UTF-8). Non-finite numbers raise ValueError."""
    if isinstance(msg, StateMsg):
        body: dict[str, Any] = {
            "seq": msg.seq,
            "t": msg.t,
            "p": msg.p,
            "q": msg.q,
            "dq": msg.dq,
            "p_applied": msg.p_applied,
            "base_quat": msg.base_quat,
            "tip_quat": msg.tip_quat,
        }
    elif isinstance(msg, CommandMsg):
        body = {"seq": msg.seq, "p_ref": msg.p_ref, "state_seq": msg.state_seq}
        if msg.estop:
            body["estop"] = True
            body["reason"] = msg.reason
    elif isinstance(msg, HelloMsg):
        body = {"role": msg.role, "name": msg.name, "session": msg.session, "rate_hz": msg.rate_hz}
    else:
        body = {"seq": msg.seq, "t": msg.t}
    out = {"v": PROTOCOL_VERSION, "type": msg.type, **_drop_none(body)}
    data = json.dumps(out, separators=(",", ":"), allow_nan=False).encode()
    if len(data) > MAX_DATAGRAM:
        raise ValueError(f"message of {len(data)} bytes exceeds {MAX_DATAGRAM}")
    return data


# ---------------------------------------------------------------------------------------------- decoding


class _NonFinite(float):
    """What ``NaN`` / ``Infinity`` parse to (JSON has neither; Python's json would accept them): a marker, so that
    the message's version and type are read before it is rejected as ``non_finite``."""


def _mark_constant(name: str) -> float:
    return _NonFinite(float(name.replace("-Infinity", "-inf").replace("Infinity", "inf")))


def _has_non_finite(obj: Any) -> bool:
    if isinstance(obj, _NonFinite):
        return True
    if isinstance(obj, dict):
        return any(_has_non_finite(v) for v in obj.values())
    if isinstance(obj, list):
        return any(_has_non_finite(v) for v in obj)
    return False


def _int(obj: dict[str, Any], key: str, *, required: bool = True, default: int = -1) -> int:
    if key not in obj:
        if required:
            raise ProtocolError("invalid_field", f"{key} missing")
        return default
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise ProtocolError("invalid_field", f"{key} must be an integer")
    if not -1 <= v < MAX_SEQ:
        raise ProtocolError("invalid_field", f"{key} out of range")
    return v


def _num(v: Any, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ProtocolError("invalid_field", f"{key} must be a number")
    f = float(v)
    if not math.isfinite(f):
        raise ProtocolError("non_finite", key)
    return f


def _vec(obj: dict[str, Any], key: str, n: int, *, required: bool = True) -> tuple[float, ...] | None:
    if key not in obj or obj[key] is None:
        if required:
            raise ProtocolError("invalid_field", f"{key} missing")
        return None
    v = obj[key]
    if not isinstance(v, list) or len(v) != n:
        raise ProtocolError("invalid_field", f"{key} must be a list of {n} numbers")
    return tuple(_num(x, key) for x in v)


def _check_range(values: tuple[float, ...] | None, lo: float, hi: float, key: str) -> None:
    if values is not None and any(not lo <= x <= hi for x in values):
        raise ProtocolError("out_of_range", f"{key} outside [{lo:g}, {hi:g}]")


def validate_state(msg: StateMsg) -> StateMsg:
    """Raise :class:`ProtocolError` ("non_finite" / "out_of_range") if ``msg`` is not physically plausible."""
    for key, vals in (("t", (msg.t,)), ("p", msg.p), ("q", msg.q), ("dq", msg.dq)):
        if vals is not None and not all(math.isfinite(x) for x in vals):
            raise ProtocolError("non_finite", key)
    if msg.t < 0:
        raise ProtocolError("out_of_range", "t must be ≥ 0")
    _check_range(msg.p, *STATE_P_RANGE, "p")
    _check_range(msg.q, *STATE_Q_RANGE, "q")
    _check_range(msg.dq, *STATE_DQ_RANGE, "dq")
    return msg


def validate_command(msg: CommandMsg) -> CommandMsg:
    """Raise :class:`ProtocolError` if a command's pressures are non-finite or outside 8–400 kPa."""
    if not all(math.isfinite(x) for x in msg.p_ref):
        raise ProtocolError("non_finite", "p_ref")
    _check_range(msg.p_ref, P_MIN, P_MAX, "p_ref")
    return msg


def decode(data: bytes) -> Message:
    """Parse and validate one datagram; raise :class:`ProtocolError` with a reason code."""
    if len(data) > MAX_DATAGRAM:
        raise ProtocolError("too_large", f"{len(data)} bytes")
    try:
        obj = json.loads(data.decode("utf-8"), parse_constant=_mark_constant)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError, ValueError) as exc:
        raise ProtocolError("malformed", type(exc).__name__) from None
    if not isinstance(obj, dict):
        raise ProtocolError("malformed", "not a JSON object")
    kind = obj.get("type")
    tag = kind if isinstance(kind, str) and kind in ("state", "command", "hello", "heartbeat") else ""
    version = obj.get("v")
    if isinstance(version, bool) or not isinstance(version, int) or version != PROTOCOL_VERSION:
        raise ProtocolError("version", f"v={version!r}, this side speaks v={PROTOCOL_VERSION}", tag)
    try:
        return _decode_body(obj, kind)
    except ProtocolError as exc:
        exc.msg_type = tag
        raise


def _decode_body(obj: dict[str, Any], kind: Any) -> Message:
    if kind in ("state", "command", "hello", "heartbeat") and _has_non_finite(obj):
        raise ProtocolError("non_finite", f"NaN or Infinity in a {kind}")
    if kind == "state":
        p = _vec(obj, "p", 4)
        q = _vec(obj, "q", 2)
        assert p is not None and q is not None
        state = StateMsg(
            seq=_int(obj, "seq"),
            t=_num(obj.get("t"), "t"),
            p=(p[0], p[1], p[2], p[3]),
            q=(q[0], q[1]),
            dq=_pair(_vec(obj, "dq", 2, required=False)),
            p_applied=_quad(_vec(obj, "p_applied", 4, required=False)),
            base_quat=_quad(_vec(obj, "base_quat", 4, required=False)),
            tip_quat=_quad(_vec(obj, "tip_quat", 4, required=False)),
        )
        return validate_state(state)
    if kind == "command":
        p_ref = _quad(_vec(obj, "p_ref", 4))
        assert p_ref is not None
        estop = obj.get("estop", False)
        reason = obj.get("reason", "")
        if not isinstance(estop, bool) or not isinstance(reason, str):
            raise ProtocolError("invalid_field", "estop must be a bool and reason a string")
        cmd = CommandMsg(
            seq=_int(obj, "seq"),
            p_ref=p_ref,
            state_seq=_int(obj, "state_seq", required=False),
            estop=estop,
            reason=reason[:200],
        )
        return validate_command(cmd)
    if kind == "hello":
        role = obj.get("role")
        if role not in ("robot", "controller"):
            raise ProtocolError("invalid_field", "role must be 'robot' or 'controller'")
        name, session = obj.get("name", ""), obj.get("session", "")
        if not isinstance(name, str) or not isinstance(session, str):
            raise ProtocolError("invalid_field", "name and session must be strings")
        rate = obj.get("rate_hz")
        return HelloMsg(
            role=role,
            name=name[:100],
            session=session[:100],
            rate_hz=None if rate is None else _num(rate, "rate_hz"),
        )
    if kind == "heartbeat":
        return HeartbeatMsg(seq=_int(obj, "seq"), t=_num(obj.get("t"), "t"))
    raise ProtocolError("unknown_type", repr(kind)[:40])


def _pair(v: tuple[float, ...] | None) -> tuple[float, float] | None:
    return None if v is None else (v[0], v[1])


def _quad(v: tuple[float, ...] | None) -> tuple[float, float, float, float] | None:
    return None if v is None else (v[0], v[1], v[2], v[3])


@dataclass
class Decoder:
    """Decodes datagrams, counting accepted messages by type and rejected ones by reason; thread-safe.

    States whose ``seq`` does not increase are rejected as "stale"; gaps in ``seq`` are counted as lost.
    """

    accepted: Counter[str] = field(default_factory=Counter)
    rejected: Counter[str] = field(default_factory=Counter)
    lost: int = 0
    restarts: int = 0
    last_error: str = ""
    _last_seq: dict[str, int] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def decode(self, data: bytes) -> Message:
        """Decode ``data``; on a bad message count it and re-raise the :class:`ProtocolError`."""
        try:
            msg = decode(data)
            if isinstance(msg, StateMsg | CommandMsg) and not (isinstance(msg, CommandMsg) and msg.estop):
                self.check_sequence(msg.type, msg.seq)
        except ProtocolError as exc:
            self.reject(exc)
            raise
        with self._lock:
            self.accepted[msg.type] += 1
        return msg

    def check_sequence(self, stream: str, seq: int) -> None:
        """Reject a non-increasing ``seq`` on ``stream`` ("stale"); count skipped numbers as lost."""
        with self._lock:
            last = self._last_seq.get(stream)
            if last is not None and (seq == 0 or last - seq > RESTART_GAP):
                last = None  # the peer restarted: a new sequence begins
                self.restarts += 1
            if last is not None and seq <= last:
                raise ProtocolError("stale", f"{stream} seq {seq} ≤ {last}", stream)
            if last is not None:
                self.lost += seq - last - 1
            self._last_seq[stream] = seq

    def reset_sequence(self) -> None:
        """Forget the last sequence numbers (a robot restarted or a new session began)."""
        with self._lock:
            self._last_seq.clear()

    def reject(self, exc: ProtocolError) -> None:
        with self._lock:
            self.rejected[exc.reason] += 1
            self.last_error = str(exc)

    def stats(self) -> dict[str, Any]:
        with self._lock:
            return {
                "accepted": dict(self.accepted),
                "rejected": dict(self.rejected),
                "rejected_total": sum(self.rejected.values()),
                "lost": self.lost,
                "restarts": self.restarts,
                "last_error": self.last_error,
            }
