"""The paper's control figures from experiment results: 8 (simulation), 11 (rig steps), 12 (error histograms),
13 (sines and ramps, constant vs previewed goal)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from core.experiments.runner import ExperimentResult


def _tracking(ax_u: plt.Axes, ax_v: plt.Axes, res: ExperimentResult, label: str, ref: bool = True) -> None:
    if ref:
        ax_u.plot(res.t, res.ref[:, 0], "k--", lw=1, label="reference")
        ax_v.plot(res.t, res.ref[:, 1], "k--", lw=1, label="reference")
    ax_u.plot(res.t, res.q[:, 0], lw=1.2, label=label)
    ax_v.plot(res.t, res.q[:, 1], lw=1.2, label=label)
    ax_u.set_ylabel("θ = u (rad)")
    ax_v.set_ylabel("φ = v (rad)")
    ax_v.set_xlabel("t (s)")


def _figure(results: dict[str, ExperimentResult], names: list[str], title: str, path: Path) -> Path | None:
    present = [n for n in names if n in results]
    if not present:
        return None
    fig, (au, av) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for i, n in enumerate(present):
        _tracking(au, av, results[n], n, ref=i == 0)
    fig.suptitle(title)
    # Above the axes, not over the curves (a sine fills the whole plot).
    au.legend(fontsize=8, loc="lower left", bbox_to_anchor=(0.0, 1.01), ncol=len(present) + 1, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def write_figures(results: dict[str, ExperimentResult], out: str | Path) -> list[Path]:
    """Write figure8_sim.png, figure11_rig_steps.png, figure12_error_hist.png, figure13_sine.png,
    figure13_ramp.png (those whose experiments are present) into ``out``; return the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        _figure(
            results, ["sim_surrogate"], "Figure 8: analytical plant, NEMPC on N_sim", out / "figure8_sim.png"
        ),
        _figure(
            results,
            ["rig_surrogate", "rig_combined", "rig_hybrid"],
            "Figure 11: rig, NEMPC on N_sim vs N_sim + N_err",
            out / "figure11_rig_steps.png",
        ),
        _figure(
            results,
            ["rig_combined_sine", "rig_combined_sine_preview"],
            "Figure 13: sines, combined model (constant vs previewed goal)",
            out / "figure13_sine.png",
        ),
        _figure(
            results,
            ["rig_combined_ramp", "rig_combined_ramp_preview"],
            "Figure 13: ramps, combined model (constant vs previewed goal)",
            out / "figure13_ramp.png",
        ),
    ]
    hist = [n for n in ("rig_surrogate", "rig_combined") if n in results]
    if hist:
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
        for axis, ax in enumerate(axes):
            for n in hist:
                r = results[n]
                e = r.ref[:, axis] - r.q[:, axis]
                ax.hist(e, bins=60, range=(-1, 1), density=True, alpha=0.55, label=n)
            ax.set_xlabel(f"{'θ' if axis == 0 else 'φ'} error (rad)")
        axes[0].set_ylabel("density")
        axes[0].legend(fontsize=8)
        fig.suptitle("Figure 12: tracking error histograms on the rig")
        fig.tight_layout()
        p = out / "figure12_error_hist.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return [p for p in paths if p is not None]
