"""CLI commands of the hardware area: ``softmpc robot-emulator``, ``softmpc robot-check``, ``softmpc robot-estop``."""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path
from typing import Any

import typer
from pydantic import ValidationError

from app.cli.common import fail, parse_json


class SafetyStopped(RuntimeError):
    """The safety layer stopped a collection (the record fails with this as its error; the data stays)."""


def _transport(
    transport: str, host: str, port: int, domain_id: int, namespace: str, interface: str | None
) -> Any:
    from core.hardware.transport import Ros2Config, UdpConfig

    try:
        if transport == "udp":
            return UdpConfig(host=host, port=port)
        if transport == "ros2":
            return Ros2Config(domain_id=domain_id, namespace=namespace, network_interface=interface or None)
    except ValidationError as exc:
        err = exc.errors()[0]
        fail(f"--{err['loc'][0]}: {err['msg']}".replace("_", "-"))
    fail(f"--transport: {transport!r} is not 'udp' or 'ros2'")


def make_plant_from_spec(spec: dict[str, Any]) -> Any:
    """A plant for the emulator (any kind but "hardware"): :func:`core.experiments.spec.build_plant`; a learned
    plant's ``{"kind": "paper"}`` model loads from the paper's networks beside the checkout."""
    from app.cli.control import DEFAULT_DLMPC
    from core.experiments.spec import PlantContext, build_plant

    if spec.get("plant") == "hardware":
        raise ValueError("the emulator serves a simulated plant, not 'hardware'")
    return build_plant(spec, PlantContext(paper_dir=DEFAULT_DLMPC))


def register(cli: typer.Typer) -> None:
    """Add this area's commands to ``cli``."""

    @cli.command("robot-emulator")
    def robot_emulator(
        transport: str = typer.Option("udp", "--transport", help="udp or ros2"),
        plant: str = typer.Option(
            "rig", "--plant", help='analytical, rig, learned, or a JSON plant spec {"plant": ..., ...}'
        ),
        host: str = typer.Option("127.0.0.1", "--host", help="UDP: bind address"),
        port: int = typer.Option(47800, "--port", help="UDP: port (0: any free)"),
        domain_id: int = typer.Option(0, "--domain-id", help="ROS 2: ROS_DOMAIN_ID"),
        namespace: str = typer.Option("softmpc", "--namespace", help="ROS 2: topic namespace"),
        interface: str = typer.Option("", "--interface", help="ROS 2: network interface (lo: loopback only)"),
        rate: float = typer.Option(400.0, "--rate", help="State rate (Hz)"),
        jitter_ms: float = typer.Option(0.5, "--jitter-ms", help="± jitter of the state period (ms)"),
        loss: float = typer.Option(0.0, "--loss", help="Probability of dropping a state or a command"),
        latency_ms: float = typer.Option(0.0, "--latency-ms", help="Extra delay of every state (ms)"),
        command_latency_ms: float = typer.Option(
            0.0, "--command-latency-ms", help="Extra delay of commands (ms)"
        ),
        velocities: bool = typer.Option(True, "--velocities/--no-velocities", help="Send joint velocities"),
        seed: int = typer.Option(0, "--seed", help="Seed of the plant and of the jitter / loss draws"),
        duration: float = typer.Option(
            0.0, "--duration", help="Stop after this many seconds (0: until killed)"
        ),
        log: Path | None = typer.Option(None, "--log", help="JSONL log of states sent and commands received"),
        stats: Path | None = typer.Option(None, "--stats", help="Write statistics (JSON) here on exit"),
    ) -> None:
        """Serve a plant like the paper's robot: states at 400 Hz, pressure commands in, over UDP or ROS 2.

        Prints one JSON line with the address when ready, and the statistics when it stops (SIGTERM / Ctrl-C).
        """
        from core.hardware.emulator import EmulatorConfig, RobotEmulator

        spec = parse_json("--plant", plant) if plant.strip().startswith("{") else {"plant": plant}
        if not isinstance(spec, dict) or "plant" not in spec:
            fail('--plant: expected a name or a JSON object with "plant"')
        tcfg = _transport(transport, host, port, domain_id, namespace, interface)
        try:
            cfg = EmulatorConfig(
                transport=tcfg,
                rate_hz=rate,
                jitter_s=jitter_ms / 1e3,
                loss=loss,
                state_latency_s=latency_ms / 1e3,
                command_latency_s=command_latency_ms / 1e3,
                send_velocities=velocities,
                seed=seed,
                log_path=str(log) if log else None,
            )
        except ValidationError as exc:
            err = exc.errors()[0]
            fail(f"--{str(err['loc'][0]).replace('_s', '').replace('_', '-')}: {err['msg']}")
        try:
            the_plant = make_plant_from_spec(spec)
        except (ValueError, TypeError, KeyError, ValidationError) as exc:
            fail(f"--plant: {exc}")
        em = RobotEmulator(the_plant, cfg)
        try:
            address = em.open()
        except OSError as exc:
            fail(f"--port: cannot bind ({exc})")

        def _terminate(signum: int, frame: object) -> None:
            em._stop.set()

        signal.signal(signal.SIGTERM, _terminate)
        signal.signal(signal.SIGINT, _terminate)
        typer.echo(
            json.dumps({"ready": True, "address": address, "plant": the_plant.describe()}, default=str)
        )
        sys.stdout.flush()
        try:
            em.run(duration or None)
        finally:
            em.stop()
            out = em.stats()
            if stats is not None:
                stats.write_text(json.dumps(out, indent=2, default=str))
            typer.echo(json.dumps({"stats": out}, default=str))

    @cli.command("robot-check")
    def robot_check(
        transport: str = typer.Option("udp", "--transport", help="udp or ros2"),
        host: str = typer.Option("127.0.0.1", "--host", help="UDP: the robot's address"),
        port: int = typer.Option(47800, "--port", help="UDP: the robot's port"),
        domain_id: int = typer.Option(0, "--domain-id", help="ROS 2: ROS_DOMAIN_ID"),
        namespace: str = typer.Option("softmpc", "--namespace", help="ROS 2: topic namespace"),
        interface: str = typer.Option("", "--interface", help="ROS 2: network interface"),
        seconds: float = typer.Option(2.0, "--seconds", help="How long to listen (s)"),
        rate: float = typer.Option(400.0, "--rate", help="The robot's nominal state rate (Hz)"),
        timeout: float = typer.Option(5.0, "--timeout", help="Fail if no state arrives within this (s)"),
        watchdog_ms: float = typer.Option(
            100.0, "--watchdog-ms", help="Stop when no state for this long (ms)"
        ),
    ) -> None:
        """Connect to a robot, hold the safe pressure (8 kPa: nothing moves) and report what arrives.

        Exit 0 when states arrive at about the nominal rate with nothing rejected, 1 otherwise.
        """
        from core.hardware.plant import HardwareConfig, HardwareError, HardwarePlant
        from core.hardware.safety import SafetyConfig, SafetyStop

        if seconds <= 0:
            fail("--seconds: must be > 0")
        if not 0 < watchdog_ms <= 10_000:
            fail("--watchdog-ms: must be in (0, 10000]")
        tcfg = _transport(transport, host, port, domain_id, namespace, interface)
        plant = HardwarePlant(
            HardwareConfig(
                transport=tcfg,
                rate_hz=rate,
                connect_timeout_s=timeout,
                estop_listener=False,
                safety=SafetyConfig(watchdog_s=watchdog_ms / 1e3),
            )
        )
        report: dict[str, Any] = {"transport": tcfg.model_dump()}
        ok = True
        try:
            sample = plant.reset()
            report["first_state"] = sample.x.tolist()
            t_end = time.monotonic() + seconds
            n = 0
            while time.monotonic() < t_end:
                plant.step(plant.safety.safe_command, 0.02)
                n += 1
            st = plant.stats()
            achieved = st["states"] / max(plant.t, 1e-9)
            report.update(
                rate_hz=achieved,
                state_interval_s=st["state_interval_s"],
                link=st["link"],
                lab_latency_s=st["latency_s"],
                events=[e.to_dict() for e in plant.events],
            )
            ok = st["link"]["rejected_total"] == 0 and achieved > 0.8 * rate and not plant.events
        except HardwareError as exc:
            report["error"] = str(exc)
            ok = False
        except SafetyStop as exc:
            report["error"] = str(exc)
            report["events"] = [e.to_dict() for e in plant.events]
            ok = False
        finally:
            plant.close()
        report["ok"] = ok
        typer.echo(json.dumps(report, indent=2, default=str))
        raise typer.Exit(code=0 if ok else 1)

    @cli.command("robot-collect")
    def robot_collect(
        out: Path = typer.Option(..., "--out", help="Dataset directory to write"),
        transport: str = typer.Option("udp", "--transport", help="udp or ros2"),
        host: str = typer.Option("127.0.0.1", "--host", help="UDP: the robot's address"),
        port: int = typer.Option(47800, "--port", help="UDP: the robot's port"),
        domain_id: int = typer.Option(0, "--domain-id", help="ROS 2: ROS_DOMAIN_ID"),
        namespace: str = typer.Option("softmpc", "--namespace", help="ROS 2: topic namespace"),
        interface: str = typer.Option("", "--interface", help="ROS 2: network interface"),
        runs: int = typer.Option(2, "--runs", help="Number of runs"),
        duration: float = typer.Option(10.0, "--duration", help="Seconds per run"),
        seed: int = typer.Option(0, "--seed", help="Seed of the command signals"),
        signal_spec: str | None = typer.Option(
            None, "--signal", help="JSON signal spec (default: the rig's bounded random square waves)"
        ),
        safety: str | None = typer.Option(None, "--safety", help="JSON SafetyConfig overrides"),
        data_dir: Path | None = typer.Option(
            None, "--data-dir", help="records database and artifacts [env SOFTMPC_DATA_DIR, default ./var]"
        ),
    ) -> None:
        """Hardware data collection: square-wave commands to the robot, states resampled to 1 ms, saved as a
        dataset (usable for error-model training like rig data) and recorded in the database like every
        dataset (a safety stop keeps the data and marks the record failed). Exit 1 if the safety layer
        stopped it."""
        from core.data.format import save_dataset
        from core.hardware.collect import collect_dataset
        from core.hardware.plant import HardwareConfig, HardwareError, HardwarePlant
        from core.hardware.safety import SafetyConfig
        from core.progress import ProgressEvent

        if runs < 1:
            fail("--runs: must be >= 1")
        if not duration > 0:
            fail("--duration: must be > 0")
        sig = parse_json("--signal", signal_spec)
        if sig is not None and not isinstance(sig, dict):
            fail("--signal: expected a JSON object")
        overrides = parse_json("--safety", safety, {})
        try:
            safety_cfg = SafetyConfig(**overrides)
        except (ValidationError, TypeError) as exc:
            fail(f"--safety: {exc}".splitlines()[0])
        tcfg = _transport(transport, host, port, domain_id, namespace, interface)
        plant = HardwarePlant(HardwareConfig(transport=tcfg, safety=safety_cfg))

        def progress(ev: ProgressEvent) -> None:
            typer.echo(f"{ev.fraction * 100:5.1f} %  {ev.message}", err=True)

        from app.db.recording import record

        params = {
            "plant": "hardware",
            "runs": runs,
            "duration_s": duration,
            "seed": seed,
            "signal": sig,
            "hardware": {"transport": tcfg.model_dump(mode="json"), "safety": overrides},
        }
        summary: dict[str, Any] = {}
        try:
            with record("dataset", params=params, seed=seed, data_dir=data_dir, artifact_dir=out,
                        name=f"hardware-{transport}-seed{seed}", tags=["hardware"]) as rec:  # fmt: skip
                try:
                    ds = collect_dataset(plant, runs, duration, seed, signal=sig, progress=progress)
                except HardwareError as exc:
                    typer.echo(f"error: {exc}", err=True)
                    raise typer.Exit(code=1) from None
                finally:
                    plant.close()
                path = save_dataset(ds, rec.artifact_dir)
                stop = ds.metadata.get("safety_stop")
                rec.set(plant="hardware", runs=len(ds.runs), duration_s=duration)
                rec.set_metrics({"samples": ds.n_samples, "safety_stop": stop is not None})
                summary = {
                    "dataset": str(path),
                    "record_id": rec.id,
                    "runs": len(ds.runs),
                    "safety_stop": stop,
                }
                if stop is not None:  # the data stays; the record says the run did not finish as asked
                    raise SafetyStopped(json.dumps(stop, default=str))
        except SafetyStopped:
            typer.echo(json.dumps(summary, default=str))
            raise typer.Exit(code=1) from None
        typer.echo(json.dumps(summary, default=str))

    @cli.command("robot-estop")
    def robot_estop(
        reason: str = typer.Option("e-stop from the command line", "--reason"),
        registry: Path | None = typer.Option(
            None, "--registry", help="E-stop registry (default: the service's)"
        ),
    ) -> None:
        """E-stop every hardware run on this machine (vents each robot to its safe pressure)."""
        from core.hardware.estop import trigger_estop

        reports = trigger_estop(registry, reason)
        typer.echo(json.dumps({"stopped": reports}, indent=2))
        if not reports:
            typer.echo("no hardware run is registered", err=True)


def _register_bench() -> None:
    from app.cli.common import bench

    @bench.command("hardware")
    def bench_hardware(
        transport: str = typer.Option("both", "--transport", help="udp, ros2 or both"),
        seconds: float = typer.Option(5.0, "--seconds", help="Length of the paced loop per transport (s)"),
        control_dt: float = typer.Option(0.01, "--control-dt", help="Control period (s)"),
        watchdog_ms: float = typer.Option(100.0, "--watchdog-ms", help="Watchdog timeout (ms)"),
    ) -> None:
        """Latency state → command (median, p99), watchdog reaction and e-stop delivery against the emulator."""
        from core.experiments.bench_hardware import bench_transport

        kinds = {"both": ["udp", "ros2"], "udp": ["udp"], "ros2": ["ros2"]}.get(transport)
        if kinds is None:
            fail(f"--transport: {transport!r} is not udp, ros2 or both")
        if not 0 < seconds <= 600 or not 0.001 <= control_dt <= 1.0:
            fail("--seconds: must be in (0, 600] and --control-dt in [0.001, 1]")
        results = [
            bench_transport(k, seconds=seconds, control_dt=control_dt, watchdog_s=watchdog_ms / 1e3)
            for k in kinds
        ]
        typer.echo(json.dumps(results, indent=2, default=str))


_register_bench()
