"""Frame publisher used inside experiment workers: never blocks, never slows the control loop.

``FramePublisher(address, experiment_id)`` is a callable for ``run_closed_loop(..., on_frame=...)``. Calling it
only appends the frame dict to a bounded deque (drop-oldest); a daemon thread wakes at most ``max_rate_hz``
times a second, takes the newest frame, encodes it as JSON and sends it as one UDP datagram on loopback to the
service's :class:`app.live.receiver.FrameReceiver`. No connection state: a missing or restarted service costs
nothing but lost frames.

Wire format (one JSON object per datagram, ``v`` = 1)::

    {"v": 1, "kind": "hello" | "frame" | "end", "experiment_id": str, "job_id": str | null, "label": str,
     "seq": int, "dropped": int, "sent": unix_time_s, "frame": {...} | null, "status": str | null}

The service sets ``SOFTMPC_LIVE_ADDRESS=host:port`` in its environment at start-up, so spawned workers inherit
it; :func:`publisher_from_env` returns a publisher for it (or ``None`` when the live view is off).

Authentication: the service also sets ``SOFTMPC_LIVE_SECRET`` (a random per-process secret, inherited by its
workers the same way). With a secret, each datagram is ``b"SMPC1"`` + HMAC-SHA256(secret, payload) (32 bytes) +
the JSON payload, and the service's receiver drops any datagram whose MAC does not match, so no other local
process can inject or spoof a run in the view. Without one (a bare receiver in a test or a tool) datagrams are
plain JSON.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import os
import socket
import threading
import time
from collections import deque
from collections.abc import Mapping
from typing import Any

#: Environment variable naming the receiver's UDP address, ``host:port``.
ENV_ADDRESS = "SOFTMPC_LIVE_ADDRESS"
#: Largest datagram we send (loopback allows 65 507 bytes of UDP payload).
MAX_DATAGRAM = 60_000
WIRE_VERSION = 1
#: Environment variable holding the shared secret of the service and its workers (hex).
ENV_SECRET = "SOFTMPC_LIVE_SECRET"
#: A signed datagram starts with this, then the 32-byte HMAC-SHA256 of the payload.
MAC_PREFIX = b"SMPC1"
MAC_BYTES = 32


def _key(secret: str | bytes) -> bytes:
    return secret.encode() if isinstance(secret, str) else secret


def sign(payload: bytes, secret: str | bytes) -> bytes:
    """``payload`` as a signed datagram (MAC_PREFIX + HMAC-SHA256(secret, payload) + payload)."""
    return MAC_PREFIX + hmac.new(_key(secret), payload, hashlib.sha256).digest() + payload


def verify(datagram: bytes, secret: str | bytes) -> bytes | None:
    """The payload of a datagram signed with ``secret``; None when it is unsigned or its MAC is wrong."""
    head = len(MAC_PREFIX) + MAC_BYTES
    if len(datagram) < head or not datagram.startswith(MAC_PREFIX):
        return None
    mac, payload = datagram[len(MAC_PREFIX) : head], datagram[head:]
    if not hmac.compare_digest(mac, hmac.new(_key(secret), payload, hashlib.sha256).digest()):
        return None
    return payload


def parse_address(address: str | tuple[str, int]) -> tuple[str, int]:
    """``"host:port"`` or ``(host, port)`` → ``(host, port)``; ValueError naming the problem otherwise."""
    if isinstance(address, tuple):
        host, port = address
    else:
        host, sep, port_s = address.rpartition(":")
        if not sep or not host:
            raise ValueError(f"live address {address!r}: expected host:port")
        try:
            port = int(port_s)
        except ValueError:
            raise ValueError(f"live address {address!r}: port is not an integer") from None
    if not 0 < int(port) < 65536:
        raise ValueError(f"live address port {port} out of range")
    return str(host), int(port)


def to_jsonable(value: Any) -> Any:
    """numpy arrays / torch tensors / numpy scalars → lists and floats; non-finite floats → None."""
    if hasattr(value, "tolist"):
        value = value.tolist()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    return value


def encode_message(message: dict[str, Any]) -> bytes:
    """One datagram for ``message``; drops elites, then shortens the plan, to stay under MAX_DATAGRAM."""
    msg = to_jsonable(message)

    def dump(m: dict[str, Any]) -> bytes:
        return json.dumps(m, separators=(",", ":"), allow_nan=False).encode()

    data = dump(msg)
    frame = msg.get("frame")
    if len(data) <= MAX_DATAGRAM or not isinstance(frame, dict):
        return data
    frame.pop("elites", None)
    data = dump(msg)
    while len(data) > MAX_DATAGRAM and isinstance(frame.get("plan"), list) and frame["plan"]:
        frame["plan"] = frame["plan"][: len(frame["plan"]) // 2]
        data = dump(msg)
    return data


class FramePublisher:
    """Publish control-loop frames of one experiment to the live view. Thread-safe, never blocks.

    ``address``: the receiver's ``"host:port"``; ``experiment_id``: the id the view lists (use the job's or the
    experiment record's id); ``job_id``: the job to cancel from the view's stop button (default: experiment_id);
    ``max_rate_hz``: most datagrams per second (the view draws at ≤ 60 Hz); ``queue_size``: frames kept
    between sends (oldest dropped); ``secret``: signs every datagram (default: ``$SOFTMPC_LIVE_SECRET``, unset:
    unsigned).
    """

    def __init__(
        self,
        address: str | tuple[str, int],
        experiment_id: str | int,
        *,
        job_id: str | int | None = None,
        label: str = "",
        max_rate_hz: float = 60.0,
        queue_size: int = 8,
        secret: str | bytes | None = None,
    ) -> None:
        if max_rate_hz <= 0:
            raise ValueError("max_rate_hz must be positive")
        self.address = parse_address(address)
        self.experiment_id = str(experiment_id)
        self.job_id = str(job_id) if job_id is not None else self.experiment_id
        self.label = label
        self.secret = secret if secret is not None else (os.environ.get(ENV_SECRET) or None)
        self.interval_s = 1.0 / max_rate_hz
        self._queue: deque[dict[str, Any]] = deque(maxlen=queue_size)
        self._stop = threading.Event()
        self._closed = False
        self.submitted = 0
        self.sent = 0
        self.dropped = 0
        self.errors = 0
        #: CPU time (s) the sender thread has spent (waking, encoding, sending): the streaming's whole cost
        #: besides the O(1) append in the loop's thread.
        self.sender_cpu_s = 0.0
        self._seq = 0
        self._sock = socket.socket(
            socket.AF_INET6 if ":" in self.address[0] else socket.AF_INET, socket.SOCK_DGRAM
        )
        self._sock.setblocking(False)
        self._send({"kind": "hello", "frame": None})
        self._thread = threading.Thread(
            target=self._run, name=f"live-publisher-{self.experiment_id}", daemon=True
        )
        self._thread.start()

    # The control loop's side: O(1), no locks besides the deque's own atomic append.
    def __call__(self, frame: dict[str, Any]) -> None:
        if self._closed:
            return
        self.submitted += 1
        self._queue.append(frame)

    def close(self, status: str = "finished") -> None:
        """Send what is pending and an end marker, stop the sender thread. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._flush()
        self._send({"kind": "end", "frame": None, "status": status})
        self._sock.close()

    def __enter__(self) -> FramePublisher:
        return self

    def __exit__(self, exc_type: object, *_: object) -> None:
        self.close("failed" if exc_type is not None else "finished")

    # The sender thread's side.
    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self._flush()
            self.sender_cpu_s = time.thread_time()

    def _flush(self) -> None:
        latest: dict[str, Any] | None = None
        n = 0
        while True:
            try:
                latest = self._queue.popleft()
            except IndexError:
                break
            n += 1
        if latest is None:
            return
        self.dropped += n - 1
        self._send({"kind": "frame", "frame": latest})

    def _send(self, body: dict[str, Any]) -> None:
        self._seq += 1
        message = {
            "v": WIRE_VERSION,
            "experiment_id": self.experiment_id,
            "job_id": self.job_id,
            "label": self.label,
            "seq": self._seq,
            "dropped": self.dropped,
            "sent": time.time(),
            "status": None,
            **body,
        }
        try:
            data = encode_message(message)
            self._sock.sendto(sign(data, self.secret) if self.secret else data, self.address)
            self.sent += 1
        except (OSError, ValueError, TypeError):
            # Nobody listening, buffer full, or an unencodable frame: lose this frame, never raise into the loop.
            self.errors += 1


def publisher_from_env(
    experiment_id: str | int, *, job_id: str | int | None = None, label: str = ""
) -> FramePublisher | None:
    """A publisher to ``$SOFTMPC_LIVE_ADDRESS`` (set by the service when the live view runs), else ``None``."""
    address = os.environ.get(ENV_ADDRESS)
    if not address:
        return None
    try:
        return FramePublisher(address, experiment_id, job_id=job_id, label=label)
    except (ValueError, OSError):
        return None
