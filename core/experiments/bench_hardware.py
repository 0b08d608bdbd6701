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


class _SlowController:
    """A controller that computes for ``compute_s`` (sleeping, as torch's kernels release the GIL) and encodes its
    generation g in the pressures, p1 = p2 = 8 + g mod 390, p3 = p4 = 8 + (g div 390) mod 390 kPa (antagonists
    equal: no torque, the joint stays put), so the robot's log tells which generation each command came from."""

    def __init__(self, compute_s: float) -> None:
        self.compute_s, self.gen = compute_s, 0

    def reset(self, x0: np.ndarray | None = None) -> None:
        self.gen = 0

    def step(self, x_meas: np.ndarray, x_goal: np.ndarray) -> np.ndarray:
        self.gen += 1
        time.sleep(self.compute_s)
        lo, hi = 8.0 + self.gen % 390, 8.0 + (self.gen // 390) % 390
        return np.array([lo, lo, hi, hi])


def _generation(p_ref: Any) -> int:
    return round(p_ref[0] - 8.0) + 390 * round(p_ref[2] - 8.0)


def bench_realtime_loop(
    planning: str = "async",
    *,
    seconds: float = 8.0,
    control_dt: float = 0.02,
    compute_s: float = 0.039,
    max_plan_age_s: float = 0.5,
) -> dict[str, Any]:
    """The real-time loop against the emulator (UDP, separate process) with a controller slower than the period:
    the lab's figures (rows, ticks, deadline misses, latency, plan age, send jitter) next to the robot's log
    (commands received per second of the run, how many commands name the state their plan came from, and the
    latency of each plan's first command on both sides: the robot's contains the lab's plus the two link hops).
    """
    from core.experiments.references import StepReference
    from core.experiments.runner import run_closed_loop

    em = _Emulator(_robot("udp", 0))
    registry = Path(tempfile.mkdtemp(prefix="softmpc-bench-"))
    plant = HardwarePlant(
        HardwareConfig(
            transport=em.lab, registry_dir=str(registry), safety=SafetyConfig(watchdog_s=0.5, hold_limit_s=5)
        )
    )
    ctrl = _SlowController(compute_s)
    try:
        res = run_closed_loop(
            plant,
            ctrl,
            StepReference([[0.2, 0.0]], hold_s=seconds),
            duration_s=seconds,
            control_dt=control_dt,
            mode="realtime",
            planning=planning,  # type: ignore[arg-type]
            max_plan_age_s=max_plan_age_s,
        )
    finally:
        plant.close()
    got = em.finish()
    rec, t0 = got.get("received", []), got.get("t0", 0.0)
    assert res.state_seq is not None and res.latency_s is not None
    state_of = {_generation(u): int(s) for u, s in zip(res.u, res.state_seq, strict=True)}
    sends = [t for t, _, _ in plant.command_log]
    lo, hi = (sends[0], sends[-1]) if sends else (0.0, 0.0)
    run = [r for r in rec if not r["estop"] and lo <= r["t_recv"] + t0 <= hi + 0.05]
    named = [r for r in run if _generation(r["p_ref"]) in state_of]
    right = sum(1 for r in named if r["state_seq"] == state_of[_generation(r["p_ref"])])
    first: dict[int, dict[str, Any]] = {}
    for r in named:  # the first command of each generation (later ones: the same plan, older, or keepalives)
        first.setdefault(_generation(r["p_ref"]), r)
    lat = np.asarray([r["latency_s"] for r in first.values() if r["latency_s"] is not None])
    lab_first = np.unique(res.state_seq, return_index=True)[1]
    m = res.metrics
    return {
        "planning": planning,
        "control_dt_s": control_dt,
        "compute_s": compute_s,
        "seconds": seconds,
        "rows": len(res.t),
        "control_ticks": m.get("control_ticks"),
        "ticks_skipped": m.get("ticks_skipped"),
        "deadline_misses": m.get("deadline_misses"),
        "hw_deadline_misses": m.get("hw_deadline_misses"),
        "lab_latency_ms": _summary_ms(res.latency_s),
        "lab_latency_first_ms": _summary_ms(res.latency_s[lab_first]),
        "plan_age_ms": _summary_ms(res.plan_age_s if res.plan_age_s is not None else np.zeros(0)),
        "send_jitter_ms": _summary_ms(res.send_lag_s if res.send_lag_s is not None else np.zeros(0)),
        "robot_commands": len(run),
        "robot_commands_per_s": len(run) / max(hi - lo, 1e-9),
        "robot_named_right": f"{right}/{len(named)}",
        "robot_latency_first_ms": _summary_ms(lat),
        "safety_stop": res.meta.get("safety_stop"),
    }
