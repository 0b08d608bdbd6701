"""Measurements of the hardware path against the emulator in a separate process (``softmpc bench hardware``):

* latency from the emulator publishing a state to the arrival of the command that answers it (median, p99),
  with the controller loop paced at ``control_dt`` and computing nothing (so it is the link plus the age of the
  newest state when the loop samples it, up to one state period);
* the watchdog's reaction time: from the last state that arrived to the vent command leaving, after the emulator
  is killed (SIGKILL);
* the e-stop's delivery time: from :func:`core.hardware.estop.trigger_estop` being called to the emulator
  receiving the safe command (both clocks are the machine's CLOCK_MONOTONIC).
"""

from __future__ import annotations

import multiprocessing as mp
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from core.hardware.emulator import EmulatorConfig, RobotEmulator
from core.hardware.estop import trigger_estop
from core.hardware.plant import HardwareConfig, HardwarePlant
from core.hardware.safety import SafetyConfig, SafetyStop
from core.hardware.transport import Ros2Config, UdpConfig
from core.plants.analytical import AnalyticalPlant


def _serve(config: dict[str, Any], conn: Any) -> None:  # pragma: no cover - runs in the child process
    em = RobotEmulator(AnalyticalPlant(record=False), EmulatorConfig.model_validate(config))
    address = em.start()
    conn.send({"address": address, "t0": em.t0})
    try:
        while not conn.poll(0.05):
            pass
        conn.recv()
        conn.send({"stats": em.stats(), "received": em.received, "t0": em.t0})
    finally:
        em.stop()


class _Emulator:
    """The emulator in a spawned process (the analytical plant), reachable as a lab would reach a robot."""

    def __init__(self, transport: UdpConfig | Ros2Config, **kw: Any) -> None:
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        cfg = EmulatorConfig(transport=transport, **kw).model_dump(mode="json")
        self.proc = ctx.Process(target=_serve, args=(cfg, child), daemon=True)
        self.proc.start()
        if not self.conn.poll(60):
            self.proc.kill()
            raise RuntimeError("the emulator did not start")
        ready = self.conn.recv()
        self.address, self.t0 = ready["address"], ready["t0"]
        self.lab = (
            transport
            if isinstance(transport, Ros2Config)
            else UdpConfig(host="127.0.0.1", port=int(self.address["port"]), local_host="127.0.0.1")
        )

    def finish(self) -> dict[str, Any]:
        self.conn.send("stop")
        out: dict[str, Any] = self.conn.recv() if self.conn.poll(10) else {}
        self.proc.join(5)
        return out

    def kill(self) -> None:
        self.proc.kill()
        self.proc.join(5)


def _summary_ms(v: np.ndarray) -> dict[str, float]:
    if len(v) == 0:
        return {"n": 0}
    return {
        "n": len(v),
        "median_ms": float(np.median(v) * 1e3),
        "p99_ms": float(np.percentile(v, 99) * 1e3),
        "max_ms": float(np.max(v) * 1e3),
    }


def _robot(kind: str, domain_id: int) -> UdpConfig | Ros2Config:
    if kind == "udp":
        return UdpConfig(host="127.0.0.1", port=0)
    return Ros2Config(domain_id=domain_id, namespace=f"bench{domain_id}", network_interface="lo")


def bench_transport(
    kind: str,
    *,
    seconds: float = 5.0,
    control_dt: float = 0.01,
    watchdog_s: float = 0.1,
    domain_id: int = 201,
) -> dict[str, Any]:
    """Latency, watchdog reaction and e-stop delivery over one transport ("udp" or "ros2")."""
    out: dict[str, Any] = {"transport": kind, "control_dt_s": control_dt, "seconds": seconds}
    registry = Path(tempfile.mkdtemp(prefix="softmpc-bench-"))
    # 1. latency, then kill the robot: the watchdog
    em = _Emulator(_robot(kind, domain_id))
    plant = HardwarePlant(
        HardwareConfig(
            transport=em.lab,
            registry_dir=str(registry),
            safety=SafetyConfig(watchdog_s=0.5, hold_limit_s=5),
        )
    )
    try:
        plant.reset()
        n = round(seconds / control_dt)
        u = np.array([150.0, 60.0, 8.0, 100.0])
        try:
            for k in range(n):
                plant.measure()
                u = np.array([150.0 + 100.0 * np.sin(0.5 * k * control_dt), 60.0, 8.0, 100.0])
                plant.step(u, control_dt)
        except SafetyStop as exc:  # the machine stalled for over 0.5 s: say so, measure the rest anyway
            out["latency_phase_stop"] = exc.event.to_dict()
            plant.reset()
        lab = plant.stats()
        out["lab_latency"] = _summary_ms(np.asarray(plant._latencies))
        out["state_interval"] = _summary_ms(np.diff(plant.received()[:, 1]))
        out["deadline_misses"] = lab["deadline_misses"]
        out["states"] = lab["states"]
        plant.config.safety.watchdog_s = watchdog_s  # the setting under test (the supervisor reads it live)
        time.sleep(0.05)
        em.kill()
        t_kill = time.monotonic()
        try:
            while True:
                plant.step(u, control_dt)
        except SafetyStop as exc:
            ev = exc.event
        out["watchdog"] = {
            "kind": ev.kind,
            "watchdog_s": watchdog_s,
            "reaction_ms": ev.detail.get("silent_s", float("nan")) * 1e3,
            "after_kill_ms": (time.monotonic() - t_kill) * 1e3,
        }
    finally:
        plant.close()
    # 2. latency as the robot sees it, and the e-stop, on a fresh robot
    em = _Emulator(_robot(kind, domain_id + 1))
    plant = HardwarePlant(
        HardwareConfig(
            transport=em.lab, registry_dir=str(registry), safety=SafetyConfig(watchdog_s=0.5, hold_limit_s=5)
        )
    )
    busy_from: list[float] = []
    t_trigger = 0.0
    try:
        plant.reset()

        def worker() -> None:
            # a plain loop for `seconds` (the latency figures), then a controller that computes in pure Python
            # for 80 % of each period, holding the GIL as a slow controller would, when the e-stop comes
            try:
                k = 0
                t_end = time.monotonic() + seconds
                while True:
                    plant.measure()
                    if time.monotonic() > t_end:
                        if not busy_from:
                            busy_from.append(time.monotonic())
                        spin = time.monotonic() + 0.8 * control_dt
                        while time.monotonic() < spin:
                            pass
                    plant.step(np.array([150.0 + 50 * np.sin(0.01 * k), 60.0, 8.0, 100.0]), control_dt)
                    k += 1
            except SafetyStop:
                pass

        th = threading.Thread(target=worker, daemon=True)
        th.start()
        time.sleep(seconds + 1.0)
        t_trigger = time.monotonic()
        reports = trigger_estop(registry, "bench")
        th.join(5)
        time.sleep(0.1)
    finally:
        plant.close()
    res = em.finish()
    rec = res.get("received", [])
    t0 = res.get("t0", 0.0)
    cut = busy_from[0] if busy_from else t_trigger
    lat = np.asarray(
        [
            r["latency_s"]
            for r in rec
            if r["latency_s"] is not None and not r["estop"] and r["t_recv"] + t0 < cut
        ]
    )
    out["robot_latency"] = _summary_ms(lat)
    after = [r for r in rec if r["t_recv"] + t0 >= t_trigger]
    first_safe = next((r for r in after if max(r["p_ref"]) <= 8.0 + 1e-9), None)
    out["estop"] = {
        "worker": "busy: pure-Python compute for 80 % of every control period",
        "acknowledged": bool(reports and reports[0].get("acknowledged")),
        "delivery_ms": None if first_safe is None else (first_safe["t_recv"] + t0 - t_trigger) * 1e3,
        "ack_ms": reports[0].get("ack_s", float("nan")) * 1e3 if reports else None,
        # commands sent before the e-stop may still arrive after it was triggered; none may follow the safe one
        "non_safe_after_safe": 0
        if first_safe is None
        else sum(1 for r in after[after.index(first_safe) :] if max(r["p_ref"]) > 8.0 + 1e-9),
    }
    return out
