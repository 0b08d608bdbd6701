"""The control channel of a running experiment job: the service asks, the job's worker applies and answers.

A request is one JSON file ``<artifact dir>/control/<n>.json`` (written to a temporary name, then renamed, so a
reader never sees half of it; ``n`` from a per-directory counter under a file lock). The worker's
:class:`ControlServer` thread looks for new requests every ``poll_s`` (0.05 s), applies each to the run's
:class:`~core.experiments.control.RunControl` (the change itself takes effect between two controller steps),
and answers with ``<n>.reply.json``: ``{"ok": true, "state": {...}}`` or ``{"ok": false, "field": ..., "error":
...}``. It also keeps ``state.json``: the current planner config, versions, pause and pace. The loop never reads
files: only this thread does.

A request body (every key optional, at least one):

- ``planner``: planner spec fields to change (``planner`` switches the kind), validated against the running one;
- ``paused``: true / false (simulated runs);
- ``realtime_factor``: plant time per wall time (simulated runs), or null for as fast as it computes;
- ``model_id``: a finished model record to hot-swap into the planner (loaded on this thread, off the loop).
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from core.experiments.control import RunControl

CONTROL_DIR = "control"
log = logging.getLogger(__name__)


def control_dir(artifact_dir: Path) -> Path:
    return artifact_dir / CONTROL_DIR


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, default=str))
    os.replace(tmp, path)


def send_request(
    artifact_dir: Path, body: dict[str, Any], *, timeout_s: float = 10.0
) -> dict[str, Any] | None:
    """Queue ``body`` for the running job whose artifacts are in ``artifact_dir`` and wait for its reply (None if
    none came within ``timeout_s``: the job is not running a control server)."""
    d = control_dir(artifact_dir)
    d.mkdir(parents=True, exist_ok=True)
    with open(d / ".lock", "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        n = 1 + max((int(p.stem) for p in d.glob("*.json") if p.stem.isdigit()), default=0)
        _write_json(d / f"{n}.json", body)
    reply = d / f"{n}.reply.json"
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if reply.exists():
            return json.loads(reply.read_text())  # type: ignore[no-any-return]
        time.sleep(0.02)
    return None


def read_state(artifact_dir: Path) -> dict[str, Any] | None:
    """The running job's control state (None: no control server has written one)."""
    p = control_dir(artifact_dir) / "state.json"
    try:
        return json.loads(p.read_text())  # type: ignore[no-any-return]
    except (OSError, ValueError):
        return None


class ControlServer:
    """The worker's side: a daemon thread applying requests to ``control`` (see the module docstring).

    load_model: ``model_id -> (model, label)`` for ``model_id`` requests (ValueError naming the field if it
    cannot)."""

    def __init__(
        self,
        control: RunControl,
        artifact_dir: Path,
        *,
        load_model: Callable[[int], tuple[Any, str]] | None = None,
        poll_s: float = 0.05,
    ) -> None:
        self.control, self.dir = control, control_dir(artifact_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.load_model, self.poll_s = load_model, poll_s
        self._done = threading.Event()
        self._seen: set[str] = {p.name for p in self.dir.glob("*.json") if p.stem.isdigit()}
        self._thread = threading.Thread(target=self._run, name="control-channel", daemon=True)

    def start(self) -> ControlServer:
        self._thread.start()
        return self

    def close(self) -> None:
        self._done.set()
        self._thread.join(timeout=5.0)
        self.write_state(running=False)

    def state(self) -> dict[str, Any]:
        c = self.control
        cfg = c.config
        return {
            "planner": None if cfg is None else cfg.model_dump(mode="json"),
            "settings_version": c.settings_version,
            "model_version": c.model_version,
            "requested_settings_version": c.requested_versions[0],
            "requested_model_version": c.requested_versions[1],
            "paused": c.paused,
            "realtime_factor": c.realtime_factor,
            "events": c.events[-50:],
        }

    def write_state(self, *, running: bool = True) -> None:
        _write_json(self.dir / "state.json", {**self.state(), "running": running})

    def _run(self) -> None:
        while not self._done.wait(self.poll_s):
            for path in sorted(self.dir.glob("*.json"), key=lambda p: int(p.stem) if p.stem.isdigit() else 0):
                if not path.stem.isdigit() or path.name in self._seen:
                    continue
                self._seen.add(path.name)
                _write_json(path.with_name(f"{path.stem}.reply.json"), self.handle(path))
            if self.control.config is not None:
                self.write_state()

    def handle(self, path: Path) -> dict[str, Any]:
        """Apply one request file; the reply."""
        try:
            body = json.loads(path.read_text())
            if not isinstance(body, dict):
                raise _Refused("body", "a JSON object")
            self.apply(body)
        except _Refused as exc:
            return {"ok": False, "field": exc.field, "error": exc.msg}
        except ValueError as exc:
            return {"ok": False, "field": "body", "error": str(exc)}
        except Exception:  # answered, never raised into the worker; the details go to the job's log only
            log.exception("control request %s failed", path.name)
            return {
                "ok": False,
                "field": "body",
                "error": "the change could not be applied (see the job's log)",
            }
        return {"ok": True, "state": self.state()}

    def apply(self, body: dict[str, Any]) -> None:
        """Check every part of ``body`` before any takes effect (a refused request changes nothing)."""
        c = self.control
        source = str(body.get("source", "api"))
        unknown = set(body) - {"planner", "paused", "realtime_factor", "model_id", "source"}
        if unknown:
            raise _Refused(sorted(unknown)[0], "unknown field")
        rtf = body.get("realtime_factor")
        if rtf is not None and not (isinstance(rtf, int | float) and 0 < rtf <= 1000):
            raise _Refused("realtime_factor", f"{rtf!r} is not a number in (0, 1000]")
        paused = body.get("paused")
        if paused is not None and not isinstance(paused, bool):
            raise _Refused("paused", "true or false")
        model = None
        if body.get("model_id") is not None:
            mid = body["model_id"]
            if self.load_model is None or not isinstance(mid, int) or isinstance(mid, bool):
                raise _Refused("model_id", "a finished model record's id")
            try:
                model = self.load_model(mid)
            except (ValueError, OSError) as exc:
                raise _Refused("model_id", str(exc)) from None
        if body.get("planner") is not None:
            if not isinstance(body["planner"], dict):
                raise _Refused("planner", "an object of planner fields")
            try:
                c.update_planner(dict(body["planner"]), source=source)
            except ValidationError as exc:
                err = exc.errors()[0]
                loc = ".".join(str(p) for p in err["loc"] if p not in PLANNER_TAGS)
                raise _Refused(f"planner.{loc}" if loc else "planner", err["msg"]) from None
            except ValueError as exc:
                name, _, msg = str(exc).partition(": ")
                raise _Refused(f"planner.{name}" if msg else "planner", msg or name) from None
        if model is not None:
            try:
                c.swap_model(model[0], label=model[1], record_id=body["model_id"], source=source)
            except ValueError as exc:
                raise _Refused("model_id", str(exc)) from None
        if paused is not None:
            c.pause() if paused else c.resume()
        if "realtime_factor" in body:
            c.set_realtime_factor(rtf)


#: The planner spec's union tags (not fields) that pydantic puts into error locations.
PLANNER_TAGS = {"nempc", "mppi", "cem", "ps"}


class _Refused(Exception):
    def __init__(self, field: str, msg: str) -> None:
        super().__init__(f"{field}: {msg}")
        self.field, self.msg = field, msg
