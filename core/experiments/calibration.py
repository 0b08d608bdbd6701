"""The calibration checks of reality-gap.md, measured on a rig and on the paper's real-robot networks.

- :func:`rig_pressure_times` / :func:`model_pressure_times`: time to 63 % of pressure steps on chamber 1 (fill
  200→400, 50→350; vent 200→30, 350→50 kPa), the other chambers held at 200 kPa; with ``together=True`` all four
  chambers step at once (the joint stays near rest and the shared supply feeds four chambers), the protocol of
  the fill over the whole range, :data:`FILL_OPERATING_POINTS` (50→250, 100→300, 200→400 kPa).
- :func:`steady_angles`: angles after holding commands for 4 s from 200 kPa at rest.
- :func:`open_loop_gap`: 2 s open-loop angle MAE of the analytical model from the rig's true state.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from core.physics.model import JointKernel, static_equilibrium
from core.physics.params import JointParams
from core.plants.rig.config import RigConfig, resolve
from core.plants.rig.sim import RigSim
from core.signals import make_signal
from core.state import DT_MODEL, clamp_pressure

PRESSURE_STEPS = ((200.0, 400.0), (50.0, 350.0), (200.0, 30.0), (350.0, 50.0))
#: Fill steps over the whole range, all four chambers together: the paper's real-robot networks reach 63 % in
#: ≈0.32 / 0.36 / 0.60 s (slow at the top: supply-limited).
FILL_OPERATING_POINTS = ((50.0, 250.0), (100.0, 300.0), (200.0, 400.0))

Steps = tuple[tuple[float, float], ...]


def _step_commands(steps: Steps, together: bool) -> tuple[np.ndarray, np.ndarray]:
    """(before, after) commands (n, 4) kPa: chamber 1 steps (others at 200 kPa), or all four when ``together``."""
    a = np.array([x for x, _ in steps], float)
    b = np.array([y for _, y in steps], float)
    u0 = np.full((len(steps), 4), 200.0)
    u1 = u0.copy()
    cols = slice(None) if together else slice(0, 1)
    u0[:, cols] = a[:, None]
    u1[:, cols] = b[:, None]
    return u0, u1


README_COMMANDS = ((300, 100, 250, 150), (100, 300, 150, 250), (30, 305, 200, 200), (200, 200, 200, 200))


def calibration_commands(n: int = 36, seed: int = 7) -> np.ndarray:
    """README's examples plus ``n`` random held commands in 30–360 kPa: (4 + n, 4)."""
    rng = np.random.default_rng(seed)
    return np.concatenate([np.array(README_COMMANDS, float), rng.uniform(30, 360, (n, 4))])


def _start(n: int) -> np.ndarray:
    x = np.zeros((n, 8))
    x[:, :4] = 200.0
    return x


def rig_pressure_times(
    config: RigConfig,
    hold_s: float = 3.0,
    window_s: float = 1.5,
    *,
    steps: Steps = PRESSURE_STEPS,
    together: bool = False,
) -> np.ndarray:
    """t63 (s) of ``steps`` on chamber 1 (others at 200 kPa, or all four stepping when ``together``): (n,)."""
    rp = resolve(config)
    sim = RigSim(rp, list(range(len(steps))))
    sim.reset(_start(len(steps)))
    dt = sim.dt
    u0, u1 = _step_commands(steps, together)
    sim.advance(np.repeat(u0[:, None], round(hold_s / dt), 1))
    p_start = sim.x[:, 0].copy()
    tr = sim.advance(np.repeat(u1[:, None], round(window_s / dt), 1))[:, :, 0]
    return _t63(tr, p_start, u1[:, 0], dt)


def _t63(tr: np.ndarray, p0: np.ndarray, p1: np.ndarray, dt: float) -> np.ndarray:
    frac = (tr - p0[:, None]) / (p1 - p0)[:, None]
    out = np.full(len(p0), np.nan)
    for i in range(len(p0)):
        idx = np.nonzero(frac[i] >= 1 - np.exp(-1))[0]
        if len(idx):
            j = idx[0]
            f0, f1 = frac[i, j - 1], frac[i, j]
            out[i] = dt * (j - 1 + (1 - np.exp(-1) - f0) / (f1 - f0))
    return out


@torch.no_grad()
def model_pressure_times(
    model: Any,
    hold_s: float = 3.0,
    window_s: float = 1.5,
    *,
    steps: Steps = PRESSURE_STEPS,
    together: bool = False,
) -> np.ndarray:
    """t63 (s) of ``steps`` for a one-step model (.dt, .step) — the paper's networks or ours — with the protocol
    of :func:`rig_pressure_times`: (n,)."""
    n = len(steps)
    x = torch.tensor(_start(n), dtype=torch.float32)
    c0, c1 = _step_commands(steps, together)
    u0, u1 = torch.tensor(c0, dtype=torch.float32), torch.tensor(c1, dtype=torch.float32)
    for _ in range(round(hold_s / model.dt)):
        x = model.step(x, u0)
    p0 = x[:, 0].double().numpy().copy()
    tr = []
    for _ in range(round(window_s / model.dt)):
        x = model.step(x, u1)
        tr.append(x[:, 0].double().numpy().copy())
    trace = np.concatenate([p0[:, None], np.stack(tr, 1)], 1)
    return _t63(trace, p0, c1[:, 0], model.dt)


def rig_steady_angles(config: RigConfig, commands: np.ndarray, hold_s: float = 4.0) -> np.ndarray:
    """True angles (n, 2) after holding each command for ``hold_s`` from 200 kPa at rest."""
    rp = resolve(config)
    sim = RigSim(rp, list(range(len(commands))))
    sim.reset(_start(len(commands)))
    out = sim.advance(np.repeat(np.asarray(commands, float)[:, None], round(hold_s / sim.dt), 1))
    return out[:, -1, 6:8]


@torch.no_grad()
def model_steady_angles(model: Any, commands: np.ndarray, hold_s: float = 4.0) -> np.ndarray:
    """Angles (n, 2) of a one-step model after holding each command for ``hold_s`` from 200 kPa at rest."""
    x = torch.tensor(_start(len(commands)), dtype=torch.float32)
    u = torch.tensor(np.asarray(commands), dtype=torch.float32)
    for _ in range(round(hold_s / model.dt)):
        x = model.step(x, u)
    return x[:, 6:8].double().numpy()


def open_loop_gap(
    config: RigConfig, *, duration_s: float = 40.0, horizon_s: float = 2.0, seed: int = 3, runs: int = 2
) -> float:
    """Mean absolute angle error (rad) of the analytical model rolled out open loop for ``horizon_s`` from the
    rig's true state, on the rig's default random square waves (windows every horizon)."""
    from core.data.generate import DEFAULT_SIGNALS

    rp = resolve(config)
    sim = RigSim(rp, list(range(runs)))
    dt = sim.dt
    n = round(duration_s / dt)
    t = dt * np.arange(n)
    u = np.stack([make_signal(DEFAULT_SIGNALS["rig"], duration_s, seed + i)(t) for i in range(runs)])
    x = sim.advance(u)  # (R, n + 1, 8)
    ker = JointKernel(rp.joint)
    k = round(DT_MODEL / dt)
    h = round(horizon_s / DT_MODEL)
    starts = np.arange(round(2.0 / dt), n - h * k, h * k)  # skip the first 2 s
    xm = x[:, starts].reshape(-1, 8)
    errs = []
    for j in range(h):
        idx = starts + j * k
        uj = clamp_pressure(u[:, idx].reshape(-1, 4))
        for _ in range(k):  # the analytical model, RK4 at the rig's step, command held over 0.02 s
            xm = ker.rk4_step(xm, uj, dt)
        truth = x[:, idx + k, 6:8].reshape(-1, 2)
        errs.append(np.abs(xm[:, 6:8] - truth).mean())
    return float(np.mean(errs))


def analytical_steady_angles(config: RigConfig | None, commands: np.ndarray) -> np.ndarray:
    """The analytical model's static equilibrium (n, 2) under held commands (what a 4 s hold converges to)."""
    joint = resolve(config).joint if config is not None else JointParams()
    return static_equilibrium(np.asarray(commands, float), joint)


def calibration_report(config: RigConfig | None = None, dlmpc_dir: str | None = None) -> dict[str, Any]:
    """All checks for ``config`` (default rig), against the paper's real-robot networks when given."""
    config = config if config is not None else RigConfig()
    cmds = calibration_commands()
    rig_t = rig_pressure_times(config)
    rig_q = rig_steady_angles(config, cmds)
    ana_q = analytical_steady_angles(config, cmds)
    rig_all = rig_pressure_times(config, steps=FILL_OPERATING_POINTS, together=True)
    report: dict[str, Any] = {
        "fill_t63_s": rig_t[:2].round(3).tolist(),
        "vent_t63_s": rig_t[2:].round(3).tolist(),
        "fill_all_chambers_t63_s": rig_all.round(3).tolist(),
        "rest_offset_rad": float(np.linalg.norm(rig_q[3] - ana_q[3])),
        "rest_angles_rad": rig_q[3].round(3).tolist(),
        "steady_rms_vs_analytical_rad": float(np.sqrt(((rig_q - ana_q) ** 2).sum(-1).mean())),
        "open_loop_2s_mae_rad": open_loop_gap(config),
    }
    if dlmpc_dir is not None:
        from core.learning.loader import PaperModelRef, load_model

        net = load_model(PaperModelRef(net="combined"), paper_dir=Path(dlmpc_dir))
        net_q = model_steady_angles(net, cmds)
        report.update(
            {
                "net_fill_t63_s": model_pressure_times(net)[:2].round(3).tolist(),
                "net_vent_t63_s": model_pressure_times(net)[2:].round(3).tolist(),
                "net_fill_all_chambers_t63_s": model_pressure_times(
                    net, steps=FILL_OPERATING_POINTS, together=True
                )
                .round(3)
                .tolist(),
                "net_rest_angles_rad": net_q[3].round(3).tolist(),
                "steady_rms_vs_real_robot_net_rad": float(np.sqrt(((rig_q - net_q) ** 2).sum(-1).mean())),
                "analytical_rms_vs_real_robot_net_rad": float(np.sqrt(((ana_q - net_q) ** 2).sum(-1).mean())),
                "readme_examples": {
                    "commands": cmds[:4].tolist(),
                    "rig": rig_q[:4].round(2).tolist(),
                    "net": net_q[:4].round(2).tolist(),
                    "analytical": ana_q[:4].round(2).tolist(),
                },
            }
        )
    return report


def main() -> None:
    """``python -m core.experiments.calibration [DLMPC_DIR] [RIG_JSON]``: print the calibration report as JSON."""
    import json
    import sys

    dlmpc = sys.argv[1] if len(sys.argv) > 1 else None
    cfg = RigConfig(**json.loads(sys.argv[2])) if len(sys.argv) > 2 else None
    print(json.dumps(calibration_report(cfg, dlmpc), indent=1))


if __name__ == "__main__":
    main()


def calibration_figure(path: str, dlmpc_dir: str, config: RigConfig | None = None) -> str:
    """Write a PNG: pressure steps (rig, real-robot net, analytical) and steady angles (rig and analytical vs net)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from core.learning.loader import PaperModelRef, load_model
    from core.physics.model import AnalyticalStepModel

    config = config if config is not None else RigConfig(l5_sensing=False)
    net = load_model(PaperModelRef(net="combined"), paper_dir=Path(dlmpc_dir))
    rp = resolve(config)

    def step_traces(steps: Steps, together: bool) -> dict[str, np.ndarray]:
        """p1 after the step (1 ms for the rig, 0.02 s for the models) of each of ``steps``."""
        n = len(steps)
        c0, c1 = _step_commands(steps, together)
        sim = RigSim(rp, list(range(n)))
        sim.reset(_start(n))
        sim.advance(np.repeat(c0[:, None], 3000, 1))
        out = {"rig": sim.advance(np.repeat(c1[:, None], 1500, 1))[:, :, 0]}
        with torch.no_grad():
            for name, model in (("real-robot net", net), ("analytical", AnalyticalStepModel())):
                x = torch.tensor(_start(n), dtype=torch.float32)
                for _ in range(150):
                    x = model.step(x, torch.tensor(c0, dtype=torch.float32))
                tr = [x[:, 0].double().numpy().copy()]
                for _ in range(75):
                    x = model.step(x, torch.tensor(c1, dtype=torch.float32))
                    tr.append(x[:, 0].double().numpy().copy())
                out[name] = np.stack(tr, 1)
        return out

    panels = (
        (PRESSURE_STEPS, False, "chamber 1 steps (others 200 kPa)"),
        (FILL_OPERATING_POINTS, True, "all four chambers step"),
    )
    traces = [step_traces(steps, together) for steps, together, _ in panels]
    cmds = calibration_commands()
    rig_q = rig_steady_angles(config, cmds)
    net_q = model_steady_angles(net, cmds)
    ana_q = analytical_steady_angles(config, cmds)
    fig, axes = plt.subplots(1, 4, figsize=(20, 4.5))
    t_rig = 1e-3 * np.arange(1501)
    t_net = 0.02 * np.arange(76)
    for ax, (steps, _, title), tr in zip(axes[:2], panels, traces, strict=True):
        for i, (a, b) in enumerate(steps):
            col = f"C{i}"
            ax.plot(t_rig, tr["rig"][i], col, label=f"{a:g}→{b:g} rig")
            ax.plot(t_net, tr["real-robot net"][i], col, ls="--")
            ax.plot(t_net, tr["analytical"][i], col, ls=":")
        ax.set(
            xlabel="t after the step (s)", ylabel="p1 (kPa)", title=f"{title}: rig —, net --, analytical ··"
        )
        ax.legend(fontsize=7)
    for j, axis in enumerate(("u", "v")):
        ax = axes[2 + j]
        ax.scatter(net_q[:, j], rig_q[:, j], s=14, label="rig")
        ax.scatter(net_q[:, j], ana_q[:, j], s=14, marker="x", label="analytical")
        ax.plot([-1.7, 1.7], [-1.7, 1.7], "k:", lw=0.8)
        ax.set(
            xlabel=f"{axis} of the real-robot net (rad)",
            ylabel=f"{axis} (rad)",
            title=f"steady {axis} under 40 held commands",
        )
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
