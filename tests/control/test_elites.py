"""The next-best members' predicted paths: NEMPC keeps them, the runner's live frames carry them."""

from __future__ import annotations

import numpy as np
import torch

from core.control import NEMPC, NEMPCConfig
from core.control.cost import trajectory_cost
from core.experiments.references import StepReference
from core.experiments.runner import FRAME_ELITES, run_closed_loop
from core.physics.model import AnalyticalStepModel
from core.plants.analytical import AnalyticalPlant
from core.state import default_x0
from tests.control.conftest import ToyJoint


def test_elite_paths_are_the_next_best_members_in_cost_order(toy: ToyJoint) -> None:
    ctrl = NEMPC(toy, NEMPCConfig(population=64, horizon=4, seed=2))
    assert ctrl.elite_angles() is None
    x0 = default_x0()
    x0[6:] = (0.1, -0.2)
    goal = np.zeros(8)
    goal[6:] = (0.3, 0.3)
    pop = ctrl.population.clone()
    ctrl.step(x0, goal)
    elites = ctrl.elite_angles(4)
    assert elites is not None and elites.shape == (4, 5, 2)
    assert np.allclose(elites[:, 0], x0[6:], atol=1e-6)  # every path starts at the measurement
    # Recompute every member's cost from the population that step rolled out: the paths are members 2..5 by cost.
    u_seq = torch.einsum("tk,nkc->ntc", ctrl.w_interp, pop)
    xs = [torch.as_tensor(x0, dtype=torch.float32).expand(64, 8)]
    for t in range(4):
        xs.append(toy.step(xs[-1], u_seq[:, t]))
    x = torch.stack(xs, 1)
    u_prev = torch.as_tensor(x0[:4], dtype=torch.float32).clamp(8, 400)
    g = torch.as_tensor(goal, dtype=torch.float32).expand(4, 8)
    cost = trajectory_cost(x, u_seq, u_prev, g, ctrl.q, ctrl.q_final, ctrl.r, x_lo=ctrl.x_lo, x_hi=ctrl.x_hi,
                           bound_weight=ctrl.config.bound_weight)  # fmt: skip
    order = torch.argsort(cost)
    np.testing.assert_allclose(elites, x[order[1:5], :, 6:8].numpy(), atol=1e-5)
    assert ctrl.elite_angles(100).shape[0] == 8  # at most MAX_ELITE_PATHS are kept


def test_live_frames_carry_the_elite_paths() -> None:
    frames: list[dict] = []
    ctrl = NEMPC(AnalyticalStepModel(), NEMPCConfig(population=32, horizon=5))
    run_closed_loop(AnalyticalPlant(), ctrl, StepReference([[0.4, -0.2]], hold_s=0.2), duration_s=0.2,
                    control_dt=0.02, on_frame=frames.append)  # fmt: skip
    assert frames
    last = frames[-1]
    assert np.asarray(last["elites"]).shape == (FRAME_ELITES, 6, 2)
    assert np.allclose(np.asarray(last["elites"])[:, 0], last["x_meas"][6:8], atol=1e-5)
