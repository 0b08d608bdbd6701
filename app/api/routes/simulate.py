"""``POST /simulate``: open-loop simulation with the contract of ``softmpc simulate``.

Same inputs (plant, params overrides, x0, u held or one 4-vector per step, dt, steps, seed, truth) and the
same output ``{"t", "x", "state_names", "units"}`` (x: steps + 1 rows, x0 first). The plant is built as the
CLI builds it (core.plants). The API runs synchronously, so it is bounded tighter than the CLI: at most
10 000 steps and 10 simulated seconds per request (longer runs: a dataset job). A learned plant is addressed by a model record
(``model_id``), never by a server path.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, ValidationError, model_validator
from starlette.concurrency import run_in_threadpool

from app.api.deps import DbDep, SettingsDep
from app.api.errors import ApiError, api_router
from app.api.routes.records import artifact_root, get_record
from app.api.schemas import RecordId, Seed, Strict
from core.state import P_MAX, P_MIN, STATE_NAMES, STATE_UNITS, default_x0

router = api_router(tags=["simulate"])
MAX_STEPS = 10_000
MAX_SIM_S = 10.0
Pressure = Annotated[float, Field(ge=P_MIN, le=P_MAX)]
Command = Annotated[list[Pressure], Field(min_length=4, max_length=4)]


class SimulateRequest(Strict):
    plant: Literal["analytical", "rig", "learned"]
    params: dict[str, Any] = Field(default_factory=dict, max_length=64,
                                   description="JointParams (analytical) or RigConfig (rig) overrides")  # fmt: skip
    model_id: RecordId | None = Field(None, description="Model record to run as the plant (plant = learned)")
    x0: Annotated[list[float], Field(min_length=8, max_length=8)] | None = Field(
        None, description="Initial state [kPa×4, rad/s×2, rad×2]; default 8 kPa, at rest, straight"
    )
    u: Command | Annotated[list[Command], Field(min_length=1, max_length=MAX_STEPS)] = Field(
        description="A 4-vector (kPa) held for all steps, or one 4-vector per step"
    )
    dt: float = Field(gt=0, le=10, description="Output step (s)")
    steps: int = Field(ge=1, le=MAX_STEPS)
    seed: Seed = 0
    truth: bool = Field(False, description="Report the rig's true state instead of its sensors")

    @model_validator(mode="after")
    def _check(self) -> SimulateRequest:
        if self.steps * self.dt > MAX_SIM_S:
            raise ValueError(f"steps: steps × dt must be at most {MAX_SIM_S:g} simulated seconds")
        if self.u and isinstance(self.u[0], list) and len(self.u) != self.steps:
            raise ValueError(f"u: a list of commands needs one 4-vector per step ({self.steps})")
        if self.x0 is not None:
            if any(p < 0 or p > 600 for p in self.x0[:4]):
                raise ValueError("x0: pressures must lie in 0–600 kPa")
            if any(abs(a) > math.pi for a in self.x0[6:]):
                raise ValueError("x0: angles must lie within ±π rad")
            if any(abs(v) > 1e3 for v in self.x0[4:6]):
                raise ValueError("x0: velocities must lie within ±1000 rad/s")
        if self.plant == "learned" and self.model_id is None:
            raise ValueError("model_id: required for plant = learned")
        if self.plant != "learned" and self.model_id is not None:
            raise ValueError("model_id: only for plant = learned")
        if self.plant == "learned" and self.params:
            raise ValueError("params: a learned plant takes model_id (and seed), no params")
        return self


class SimulateResponse(Strict):
    t: list[float]
    x: list[list[float]]
    state_names: list[str]
    units: list[str]


def _plant(req: SimulateRequest, bundle: str | None) -> Any:
    try:
        if req.plant == "analytical":
            from core.physics.params import JointParams
            from core.plants.analytical import AnalyticalPlant

            n_sub = max(1, math.ceil(req.dt / 1e-3 - 1e-9))
            return AnalyticalPlant(JointParams(**req.params), dt=req.dt / n_sub, record=False)
        from core.plants.factory import make_plant

        if req.plant == "rig":
            return make_plant({"plant": "rig", **req.params, "seed": req.seed})
        plant = make_plant({"plant": "learned", "bundle": bundle, "seed": req.seed})
        if abs(plant.dt - req.dt) > 1e-9:
            raise ApiError(422, f"must equal the learned model's step ({plant.dt:g} s)", field="body.dt")
        return plant
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err.get("loc", ()))
        raise ApiError(422, str(err.get("msg")), field=f"body.params.{loc}") from None
    except (TypeError, ValueError) as exc:
        raise ApiError(422, str(exc), field="body.params") from None


def run_simulation(req: SimulateRequest, bundle: str | None = None) -> dict[str, Any]:
    """Simulate ``req`` (the contract of ``softmpc simulate``); raises ApiError naming a bad field."""
    u = np.asarray(req.u, dtype=np.float64)
    cmds = u if u.ndim == 2 else np.tile(u, (req.steps, 1))
    x_init = default_x0() if req.x0 is None else np.asarray(req.x0, dtype=np.float64)
    plant = _plant(req, bundle)
    try:
        plant.reset(x_init, seed=req.seed)
        use_truth = req.truth and plant.ground_truth() is not None
        xs = [[float(v) for v in x_init]]
        ts = [0.0]
        for i in range(req.steps):
            s = plant.step(cmds[i], req.dt)
            x = plant.ground_truth() if use_truth else s.x
            xs.append([float(v) if math.isfinite(float(v)) else 0.0 for v in x])
            ts.append(round((i + 1) * req.dt, 12))
    finally:
        plant.close()
    return {"t": ts, "x": xs, "state_names": list(STATE_NAMES), "units": list(STATE_UNITS)}


@router.post("/simulate", response_model=SimulateResponse, summary="Open-loop simulation (softmpc simulate)")
async def simulate(req: SimulateRequest, db: DbDep, settings: SettingsDep) -> dict[str, Any]:
    bundle = None
    if req.model_id is not None:
        with db.read() as s:
            rec = get_record(s, "model", req.model_id)
            root = artifact_root(settings, rec)
            if root is None or rec.status != "succeeded":
                raise ApiError(422, f"model {req.model_id} has no bundle", field="body.model_id")
            bundle = str(root)
    return await run_in_threadpool(run_simulation, req, bundle)
