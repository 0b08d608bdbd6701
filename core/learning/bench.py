"""Speed of the learned models: inference (a NEMPC population rolled out with ``.step``) and training (rollout
forward + backward), in samples·steps per second, each architecture against the paper-size net in the same run."""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any

import torch

from core.learning.config import SMALL_NET, PaperNetConfig, PublicNetConfig
from core.learning.networks import StepModel, build_net, rollout, rollout_step
from core.learning.train import rollout_loss


def _median_time(fn: Any, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _inputs(b: int, n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    x0 = torch.rand(b, 8, generator=gen) * torch.tensor([400, 400, 400, 400, 4, 4, 1.5, 1.5])
    u = 8 + torch.rand(b, n, 4, generator=gen) * 392
    return x0, u


def bench_model(
    model: Any, population: int, steps: int, repeats: int, *, train_batch: int = 128, train_horizon: int = 20
) -> dict[str, float]:
    """Median times and samples·steps/s for inference and (if the model has parameters) one training step."""
    gen = torch.Generator().manual_seed(0)
    x0, u = _inputs(population, steps, gen)
    t_inf = _median_time(lambda: rollout_step(model, x0, u), repeats)
    out = {
        "inference_s": t_inf,
        "inference_sample_steps_per_s": population * steps / t_inf,
        "inference_ms_per_step": 1e3 * t_inf / steps,
    }
    params = [p for p in model.parameters() if p.requires_grad] if isinstance(model, torch.nn.Module) else []
    if params and isinstance(model, StepModel):
        xt, ut = _inputs(train_batch, train_horizon, gen)
        target = torch.cat([xt[:, None], rollout_step(model, xt, ut)], 1) + 0.01
        scale = model.loss_scale
        opt = torch.optim.Adam(params, lr=1e-6)
        model.train()

        def train_step() -> None:
            loss = rollout_loss(rollout(model, xt, ut), target, scale)
            opt.zero_grad()
            loss.backward()
            opt.step()

        t_tr = _median_time(train_step, max(3, repeats // 4))
        model.eval()
        out["train_step_s"] = t_tr
        out["train_sample_steps_per_s"] = train_batch * train_horizon / t_tr
    return out


def bench_models(
    bundle: str | Path | None = None,
    population: int = 1500,
    steps: int = 5,
    repeats: int = 20,
    *,
    train_batch: int = 128,
    train_horizon: int = 20,
) -> dict[str, Any]:
    """Quick-size, paper-size and public nets (random weights, same cost as trained ones), plus ``bundle``."""
    from core.learning.bundle import load_bundle

    torch.manual_seed(0)
    models: dict[str, Any] = {
        "paper 256/512": StepModel(sim=build_net(PaperNetConfig())).eval(),
        "quick 128/256": StepModel(sim=build_net(SMALL_NET)).eval(),
        "public 505": StepModel(sim=build_net(PublicNetConfig())).eval(),
    }
    if bundle is not None:
        models[f"bundle {Path(bundle).name}"] = load_bundle(bundle)
    res: dict[str, Any] = {
        "population": population,
        "steps": steps,
        "threads": torch.get_num_threads(),
        "train_batch": train_batch,
        "train_horizon": train_horizon,
        "models": {
            k: bench_model(
                m, population, steps, repeats, train_batch=train_batch, train_horizon=train_horizon
            )
            for k, m in models.items()
        },
    }
    base = res["models"]["paper 256/512"]
    for r in res["models"].values():
        r["inference_speedup_vs_paper"] = base["inference_s"] / r["inference_s"]
        if "train_step_s" in r:
            r["train_speedup_vs_paper"] = base["train_step_s"] / r["train_step_s"]
    return res
