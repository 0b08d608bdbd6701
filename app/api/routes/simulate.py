"""``POST /simulate``: open-loop simulation with the contract of ``softmpc simulate``.

Same inputs (plant, params overrides, x0, u held or one 4-vector per step, dt, steps, seed, truth) and the
same output ``{"t", "x", "state_names", "units"}`` (x: steps + 1 rows, x0 first). The plant is built as the
CLI builds it (core.plants). The API answers while it waits, so it is bounded tighter than the CLI: at most
10 000 steps and 10 simulated seconds per request, 5 for the rig (whose 1 ms physics with valves, hysteresis
and sensing costs about four times the analytical model's per simulated second; longer runs: a dataset job).
The simulation runs in a worker thread, never on the event loop, one at a time per service
(:data:`MAX_RUNNING`), with at most :data:`MAX_WAITING` more waiting their turn; beyond that a request gets 429
with ``Retry-After``. A learned plant is addressed by a model record (``model_id``), never by a server path.
"""

from __future__ import annotations

import asyncio
import math
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import Request
from pydantic import Field, ValidationError, model_validator
from starlette.concurrency import run_in_threadpool

from app.api.deps import DbDep, SettingsDep
from app.api.errors import ApiError, api_router
from app.api.routes.records import artifact_root, get_record
from app.api.schemas import RecordId, Seed, Strict
from core.state import P_MAX, P_MIN, default_x0

router = api_router(tags=["simulate"])
MAX_STEPS = 10_000
MAX_SIM_S = 10.0
#: The rig's bound on simulated seconds (its cost per simulated second is about 4× the analytical model's).
MAX_RIG_SIM_S = 5.0
#: Simulations running at once per service, and requests allowed to wait for their turn (429 beyond).
MAX_RUNNING = 1
MAX_WAITING = 4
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
        if self.plant == "rig" and self.steps * self.dt > MAX_RIG_SIM_S:
            raise ValueError(
                f"steps: steps × dt must be at most {MAX_RIG_SIM_S:g} simulated seconds on the rig"
            )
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


def run_simulation(req: SimulateRequest, bundle: str | None = None) -> dict[str, Any]:
    """Simulate ``req`` (the contract of ``softmpc simulate``); raises ApiError naming a bad field."""
    import core.experiments.spec  # noqa: F401 - registers every plant kind (the learned plant, the robot)
    from core.plants.simulate import make_simulation_plant, simulate_open_loop

    u = np.asarray(req.u, dtype=np.float64)
    cmds = u if u.ndim == 2 else np.tile(u, (req.steps, 1))
    x_init = default_x0() if req.x0 is None else np.asarray(req.x0, dtype=np.float64)
    params = dict(req.params) if req.plant != "learned" else {}
    try:
        plant = make_simulation_plant(req.plant, params, req.dt, req.seed, bundle=bundle)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err.get("loc", ()))
        raise ApiError(422, str(err.get("msg")), field=f"body.params.{loc}") from None
    except (TypeError, ValueError) as exc:
        msg = str(exc)
        if msg.startswith("dt:"):
            raise ApiError(422, msg[3:].strip(), field="body.dt") from None
        raise ApiError(422, msg, field="body.params") from None
    result = simulate_open_loop(plant, x_init, cmds, req.dt, seed=req.seed, truth=req.truth)
    result["x"] = [[v if math.isfinite(v) else 0.0 for v in row] for row in result["x"]]
    return result


class _Gate:
    """At most MAX_RUNNING simulations at once and MAX_WAITING waiting (per event loop, i.e. per service)."""

    def __init__(self) -> None:
        self.running = asyncio.Semaphore(MAX_RUNNING)
        self.admitted = 0


def _gate(request: Request) -> _Gate:
    gate: _Gate | None = getattr(request.app.state, "simulate_gate", None)
    if gate is None:
        gate = request.app.state.simulate_gate = _Gate()
    return gate


@router.post("/simulate", response_model=SimulateResponse, summary="Open-loop simulation (softmpc simulate)")
async def simulate(
    req: SimulateRequest, db: DbDep, settings: SettingsDep, request: Request
) -> dict[str, Any]:
    bundle = None
    if req.model_id is not None:
        with db.read() as s:
            rec = get_record(s, "model", req.model_id)
            root = artifact_root(settings, rec)
            if root is None or rec.status != "succeeded":
                raise ApiError(422, f"model {req.model_id} has no bundle", field="body.model_id")
            bundle = str(root)
    gate = _gate(request)
    if gate.admitted >= MAX_RUNNING + MAX_WAITING:
        raise ApiError(429, "too many simulations at once; retry shortly", headers={"Retry-After": "2"})
    gate.admitted += 1
    try:
        async with gate.running:
            return await run_in_threadpool(run_simulation, req, bundle)
    finally:
        gate.admitted -= 1
