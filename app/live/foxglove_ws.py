"""The live view as a Foxglove WebSocket stream: open ``ws://<host>:<port>`` in Foxglove (or any client of the
Foxglove WebSocket protocol) and see the running experiment as it runs.

Off by default; ``SOFTMPC_FOXGLOVE_PORT`` (``Settings.foxglove_port``; 0: any free port) turns it on, next to the
viser view (``Settings.live`` must be on: the stream is fed by the same frame receiver). The server is the
``foxglove-sdk`` package's (its own thread, its own port, ``Settings.foxglove_host``, loopback by default).

**Topics and schemas** are those of an exported experiment (:mod:`core.data.mcap`, docs/export.md) without a
prefix — ``/state``, ``/command``, ``/reference``, ``/plan``, ``/timing``, ``/metrics``, ``/tf``, ``/scene``,
``/events`` and ``/extra`` — so one Foxglove layout shows a recorded file and the live stream. Every channel is
advertised when the server starts, before any run. Messages are JSON (``jsonschema`` schemas); each is logged at
the wall-clock time (ns) its frame reached the service, and carries the run's time ``t`` (s) too.

**Which run**: the newest running experiment, as the viser view follows by default; frames of an older run that is
still going are not sent. A change of run is an ``/events`` message of kind ``follow`` with the experiment id, job
id and label. Frames arrive at the publisher's rate (at most 60 a second, app/live/publisher.py), not every step.

**Security**: the stream carries data only (the server advertises no capability a client could publish, call a
service or set a parameter with) and has no authentication: the API token does not guard it. Keep it on loopback
(an SSH tunnel from the operator's machine: ``ssh -L 8765:127.0.0.1:8765 lab-host``); beyond loopback anyone who
reaches the port can watch the runs (a warning is logged at start).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from typing import Any

from app.live.receiver import FrameReceiver, LiveStream
from app.settings import LOOPBACK
from core.data.mcap import SCHEMAS, TOPICS, frame_messages, stamp

log = logging.getLogger(__name__)

#: The topics of the live stream (an exported experiment's, without the run's closing summary).
LIVE_TOPICS: dict[str, str] = {t: s for t, s in TOPICS.items() if t != "/metrics/summary"}


class FoxgloveLive:
    """The Foxglove WebSocket server fed by ``receiver`` (module docstring). ``port`` 0: any free port (read
    :attr:`port` after :meth:`start`)."""

    def __init__(self, receiver: FrameReceiver, host: str = "127.0.0.1", port: int = 8765) -> None:
        self.receiver, self.host, self.requested_port = receiver, host, port
        self.port: int | None = None
        self.server: Any = None
        self.following: str | None = None
        #: frames sent and messages logged since the start
        self.frames = 0
        self.messages = 0
        self._lock = threading.Lock()
        self._context: Any = None
        self._channels: dict[str, Any] = {}

    def start(self) -> FoxgloveLive:
        import foxglove

        self._context = foxglove.Context()
        for topic, schema in LIVE_TOPICS.items():
            body = {"$schema": "http://json-schema.org/draft-07/schema#", **SCHEMAS[schema]}
            self._channels[topic] = foxglove.Channel(
                topic,
                schema=foxglove.Schema(name=schema, encoding="jsonschema", data=json.dumps(body).encode()),
                message_encoding="json",
                context=self._context,
            )
        self.server = foxglove.start_server(
            name="softmpc", host=self.host, port=self.requested_port, context=self._context
        )
        self.port = int(self.server.port)
        self.receiver.listeners.append(self.on_frame)
        if self.host not in LOOPBACK:
            log.warning(
                "Foxglove live stream on %s:%d has no authentication: anyone who reaches it can watch the runs",
                self.host,
                self.port,
            )
        log.info("Foxglove live stream on ws://%s:%d", self.host, self.port)
        return self

    @property
    def url(self) -> str:
        """``ws://host:port`` (Foxglove: Open connection → Foxglove WebSocket)."""
        return f"ws://{self.host}:{self.port}"

    def stop(self) -> None:
        if self.on_frame in self.receiver.listeners:
            self.receiver.listeners.remove(self.on_frame)
        if self.server is not None:
            self.server.stop()
            self.server = None

    def _follows(self, stream: LiveStream) -> bool:
        """Whether ``stream``'s frame is sent: it is the followed run, or newer than it, or the followed one has
        ended or gone stale."""
        if stream.experiment_id == self.following:
            return True
        current = self.receiver.get(self.following) if self.following is not None else None
        return current is None or current.state() != "running" or stream.first_seen >= current.first_seen

    def on_frame(self, stream: LiveStream, frame: dict[str, Any]) -> None:
        """The receiver's listener: log ``frame`` of ``stream`` on the channels (module docstring)."""
        with self._lock:
            if not self._follows(stream):
                return
            log_ns = time.time_ns()
            messages = frame_messages(frame, log_ns)
            if not messages:  # no state in it: nothing to show
                return
            if stream.experiment_id != self.following:
                self.following = stream.experiment_id
                t = frame.get("t")
                self._log("/events", log_ns, {
                    "timestamp": stamp(log_ns),
                    "t": float(t) if isinstance(t, int | float) else 0.0, "kind": "follow",
                    "detail": {"experiment_id": stream.experiment_id, "job_id": stream.job_id,
                               "label": stream.label}})  # fmt: skip
            for topic, ns, msg in messages:
                self._log(topic, ns, msg)
            self.frames += 1

    def _log(self, topic: str, log_ns: int, msg: dict[str, Any]) -> None:
        self._channels[topic].log(msg, log_time=log_ns)
        self.messages += 1
