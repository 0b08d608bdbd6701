"""Typed configurations of the learned models and their training, and the presets smoke / quick / paper.

Every field is used exactly as recorded: a bundle's metadata holds ``model_dump()`` of these objects, and
:func:`core.learning.networks.build_net` / :mod:`core.learning.train` read nothing else.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictInt, model_validator

from core.state import Q_LIMIT

#: Bounds on every size a training may be given (per field below); they hold presets and requests alike, so that
#: no override can make one training unbounded in memory or time. Widths, depths, batch and epoch counts:
MAX_WIDTH = 2048
MAX_LAYERS = 8
MAX_BATCH = 8192
MAX_EPOCHS = 1000
MAX_HORIZON = 1000
MAX_STAGES = 16
MAX_WINDOWS = 10_000_000
#: Most epochs of all stages together.
MAX_TOTAL_EPOCHS = 5000


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


Width = Annotated[StrictInt, Field(ge=1, le=MAX_WIDTH)]
Layers = Annotated[StrictInt, Field(ge=1, le=MAX_LAYERS)]


class PaperNetConfig(_Strict):
    """The paper's architecture (section 2.2, Table 1): N_x and N_u in parallel, concatenated, then N_out.

    N_x: 8 → ``x_layers`` hidden layers of ``x_hidden`` → ``x_hidden`` (o_x); N_u likewise for the input;
    N_out: concat(o_x, o_u) → ``out_layers`` hidden layers of ``out_hidden`` → 8. Dropout after every hidden
    activation. ``history`` = k > 1 feeds the last k states to N_x (beyond the paper, its proposed remedy for
    hysteresis; 1 = the paper): N_x's input is the 8·k standardised states ``[x_{t−k+1}, …, x_{t−1}, x_t]``,
    oldest first, spaced at the model's dt (0.02 s), each slot standardised with the same (8,) statistics.
    """

    arch: Literal["paper"] = "paper"
    x_hidden: Width = 256
    x_layers: Layers = 2
    u_hidden: Width = 256
    u_layers: Layers = 2
    out_hidden: Width = 512
    out_layers: Layers = 2
    activation: Literal["leaky_relu", "relu", "tanh", "elu", "silu"] = "leaky_relu"
    negative_slope: float = Field(0.01, ge=0.0, le=1.0)
    dropout: float = Field(0.0, ge=0.0, lt=1.0)
    history: StrictInt = Field(1, ge=1, le=10)


class PublicNetConfig(_Strict):
    """The public implementation's single path: 12 → ``hidden`` → ``hidden`` → 8 (LeakyReLU 0.01, one dropout)."""

    arch: Literal["public"] = "public"
    hidden: Width = 505
    dropout: float = Field(0.0, ge=0.0, lt=1.0)


NetConfig = Annotated[PaperNetConfig | PublicNetConfig, Field(discriminator="arch")]


class GuardConfig(_Strict):
    """Physical output guards (beyond the paper): the predicted next state is projected into the box
    pressures ∈ [pressure_min, pressure_max] kPa, angles ∈ [−angle_limit, angle_limit] rad."""

    enabled: bool = True
    pressure_min: float = Field(0.0, ge=0.0, le=1000.0)
    pressure_max: float = Field(500.0, ge=0.0, le=1000.0)
    angle_limit: float = Field(Q_LIMIT, gt=0.0, le=3.2)


class Stage(_Strict):
    """One stage of the rollout curriculum: rollouts of ``horizon`` steps (0.02 s each) for ≤ ``epochs`` epochs."""

    horizon: StrictInt = Field(ge=1, le=MAX_HORIZON)
    epochs: StrictInt = Field(ge=1, le=MAX_EPOCHS)


class AugmentConfig(_Strict):
    """Synthetic windows for N_sim (beyond the paper): rollouts of the analytical model from states off its own
    trajectories, so that the surrogate also matches the physics where the rig goes (offsets, lagging pressures).

    A pool of ``pool`` windows of the longest stage's horizon is simulated once; ``fraction`` of every training
    batch is drawn from it. Start states: pressures uniform in [8, 400] kPa, velocities normal with std
    ``velocity_std`` rad/s, angles uniform in ±``angle_max`` rad; commands uniform in [8, 400] kPa, each chamber
    switching with probability ``switch_prob`` per 0.02 s step.
    """

    fraction: float = Field(0.3, gt=0.0, lt=1.0)
    pool: StrictInt = Field(16384, ge=1, le=1_000_000)
    velocity_std: float = Field(2.0, ge=0.0, le=100.0)
    angle_max: float = Field(1.5, gt=0.0, le=3.2)
    switch_prob: float = Field(0.04, ge=0.0, le=1.0)


class TrainConfig(_Strict):
    """Hyper-parameters of one training (Algorithm 1 for N_sim, Algorithm 2 for N_err).

    An epoch draws ``windows_per_epoch`` training windows (all of them when None) without replacement; the
    validation loss is the rollout loss at the stage's horizon over ``val_windows`` fixed validation windows.
    Early stopping: a stage ends when the validation loss has not improved for ``patience`` epochs; its best
    checkpoint is kept and the next stage starts from it.
    """

    name: str = Field("custom", max_length=64)
    net: NetConfig = Field(default_factory=PaperNetConfig)
    guards: GuardConfig = Field(default_factory=GuardConfig)
    stages: tuple[Stage, ...] = Field((Stage(horizon=100, epochs=30),), max_length=MAX_STAGES)
    lr: float = Field(1.89e-4, gt=0.0, le=1.0)
    lr_decay: float = Field(1.0, gt=0.0, le=1.0)
    batch_size: StrictInt = Field(128, ge=1, le=MAX_BATCH)
    windows_per_epoch: StrictInt | None = Field(None, ge=1, le=MAX_WINDOWS)
    window_stride: StrictInt = Field(1, ge=1, le=10_000)
    phases: StrictInt = Field(1, ge=1, le=20)
    val_fraction: float = Field(0.3, gt=0.0, lt=1.0)
    split: Literal["runs", "blocks"] = "runs"
    val_windows: StrictInt = Field(512, ge=1, le=1_000_000)
    patience: StrictInt = Field(5, ge=1, le=MAX_EPOCHS)
    grad_clip: float | None = Field(1.0, gt=0.0, le=1e6)
    cosine_weight: float = Field(1.0, ge=0.0, le=1e3)
    state_source: Literal["measured", "true"] = "measured"
    max_runs: StrictInt | None = Field(None, ge=1, le=100_000)
    max_seconds_per_run: float | None = Field(None, gt=0.0, le=36_000.0)
    zero_init_output: bool = False
    final_eval: bool = True
    augment: AugmentConfig | None = None

    @model_validator(mode="after")
    def _check(self) -> TrainConfig:
        if not self.stages:
            raise ValueError("stages: at least one stage")
        total = sum(st.epochs for st in self.stages) * self.phases
        if total > MAX_TOTAL_EPOCHS:
            raise ValueError(
                f"stages: epochs × phases must be at most {MAX_TOTAL_EPOCHS} in all (got {total})"
            )
        if self.guards.pressure_min > self.guards.pressure_max:
            raise ValueError("guards: pressure_min must be at most pressure_max")
        return self

    @property
    def max_horizon(self) -> int:
        return max(s.horizon for s in self.stages)


SMALL_NET = PaperNetConfig(x_hidden=128, u_hidden=128, out_hidden=256)
CURRICULUM_QUICK = (
    Stage(horizon=5, epochs=6),
    Stage(horizon=10, epochs=6),
    Stage(horizon=20, epochs=8),
    Stage(horizon=30, epochs=8),
)

#: Presets for the surrogate N_sim. ``paper``: Table 1 (256/512, dropout 0.396, lr 1.89e-4), n = 100, all data,
#: 70/30 split by runs. ``quick``: scaled down for 2 CPU cores (128/256 nets, no dropout, a curriculum
#: 5 → 10 → 20 → 30, sub-sampled epochs, 30 % synthetic off-trajectory windows). ``smoke``: seconds, for tests.
SURROGATE_PRESETS: dict[str, TrainConfig] = {
    "paper": TrainConfig(
        name="paper",
        net=PaperNetConfig(dropout=0.396),
        stages=(Stage(horizon=100, epochs=30),),
        lr=1.89e-4,
        batch_size=128,
        phases=20,
        val_fraction=0.3,
        val_windows=4096,
        patience=5,
    ),
    "quick": TrainConfig(
        name="quick",
        net=SMALL_NET,
        stages=CURRICULUM_QUICK,
        lr=1e-3,
        lr_decay=0.9,
        batch_size=128,
        windows_per_epoch=6144,
        window_stride=1,
        phases=4,
        val_fraction=0.25,
        val_windows=512,
        patience=3,
        augment=AugmentConfig(fraction=0.3, pool=16384),
    ),
    "smoke": TrainConfig(
        name="smoke",
        net=PaperNetConfig(x_hidden=32, u_hidden=32, out_hidden=64),
        stages=(Stage(horizon=3, epochs=2), Stage(horizon=6, epochs=2)),
        lr=2e-3,
        batch_size=64,
        windows_per_epoch=256,
        val_fraction=0.3,
        val_windows=64,
        patience=2,
    ),
}

#: Presets for the error network N_err (same architecture family as the base, zero-initialised output so that
#: training starts from N_sim). ``paper``: lr 7.99e-4, n = 100, 80/20 split.
ERROR_PRESETS: dict[str, TrainConfig] = {
    "paper": SURROGATE_PRESETS["paper"].model_copy(
        update={"lr": 7.99e-4, "val_fraction": 0.2, "zero_init_output": True}
    ),
    "quick": SURROGATE_PRESETS["quick"].model_copy(
        update={
            "lr": 2e-3,
            "lr_decay": 0.93,
            "val_fraction": 0.2,
            "zero_init_output": True,
            "augment": None,
            "phases": 8,
            "stages": (
                Stage(horizon=5, epochs=5),
                Stage(horizon=10, epochs=5),
                Stage(horizon=20, epochs=6),
                Stage(horizon=30, epochs=6),
            ),
        }
    ),
    "smoke": SURROGATE_PRESETS["smoke"].model_copy(update={"val_fraction": 0.3, "zero_init_output": True}),
}


def with_history(cfg: TrainConfig, history: int) -> TrainConfig:
    """``cfg`` with the net's state-history input set to ``history`` = k (the last k states; 1 = the paper).

    Only the paper's architecture takes a history: a PublicNet config with k > 1 is refused (``net.history``).
    """
    if isinstance(cfg.net, PublicNetConfig):
        if history != 1:
            raise ValueError("net.history: the public 12 → 505 → 505 → 8 network takes one state (history 1)")
        return cfg
    net = PaperNetConfig.model_validate({**cfg.net.model_dump(), "history": history})
    return cfg.model_copy(update={"net": net})


def resolve_config(
    preset: str | TrainConfig, presets: dict[str, TrainConfig], overrides: dict | None = None
) -> TrainConfig:
    """A preset name or a config, with ``overrides`` (field → value, validated) applied.

    The extra override key ``history`` (an int k) sets the net's state-history input (:func:`with_history`)
    after the other overrides, so ``{"history": 3}`` keeps the preset's net sizes. An object given for ``net``,
    ``guards`` or ``augment`` is merged into the preset's (``{"net": {"x_hidden": 64}}`` keeps the other sizes;
    a ``net`` of another ``arch`` replaces it). Every value is bounded (the ``MAX_*`` constants above).
    """
    if isinstance(preset, TrainConfig):
        cfg = preset
    elif preset in presets:
        cfg = presets[preset]
    else:
        raise ValueError(f"preset: {preset!r} is not one of {sorted(presets)}")
    overrides = dict(overrides or {})
    history = overrides.pop("history", None)
    if overrides:
        base = cfg.model_dump()
        for key in ("net", "guards", "augment"):
            given, current = overrides.get(key), base.get(key)
            same_arch = key != "net" or (
                isinstance(given, dict)
                and isinstance(current, dict)
                and given.get("arch", current.get("arch")) == current.get("arch")
            )
            if isinstance(given, dict) and isinstance(current, dict) and same_arch:
                overrides[key] = {**current, **given}
        cfg = TrainConfig.model_validate({**base, **overrides})
    if history is not None:
        if isinstance(history, bool) or not isinstance(history, int):
            raise ValueError(f"history: expected an integer k >= 1, got {history!r}")
        cfg = with_history(cfg, history)
    return cfg
