"""Presets and configs: the paper's Table 1 settings, and every recorded hyper-parameter is the one used."""

from __future__ import annotations

import pytest
import torch
from pydantic import ValidationError
from torch import nn

from core.learning.config import ERROR_PRESETS, SURROGATE_PRESETS, PaperNetConfig, TrainConfig, resolve_config
from core.learning.networks import PaperNet, build_net


def test_paper_presets_follow_table_1() -> None:
    sim, err = SURROGATE_PRESETS["paper"], ERROR_PRESETS["paper"]
    assert sim.lr == 1.89e-4 and err.lr == 7.99e-4
    assert sim.max_horizon == 100 and err.max_horizon == 100
    assert sim.val_fraction == 0.3 and err.val_fraction == 0.2
    for cfg in (sim, err):
        net = cfg.net
        assert isinstance(net, PaperNetConfig)
        assert (net.x_hidden, net.u_hidden, net.out_hidden) == (256, 256, 512)
        assert (net.x_layers, net.u_layers, net.out_layers) == (2, 2, 2)
        assert net.activation == "leaky_relu" and net.dropout == 0.396
    n_params = sum(p.numel() for p in build_net(sim.net).parameters())
    assert 0.75e6 < n_params < 0.85e6  # ≈0.8 M (learning.md)


@pytest.mark.parametrize(("xl", "ol", "xh", "oh"), [(1, 1, 8, 16), (3, 2, 16, 8), (2, 4, 4, 4)])
def test_the_built_network_has_the_configured_depth_and_widths(xl: int, ol: int, xh: int, oh: int) -> None:
    cfg = PaperNetConfig(
        x_layers=xl, u_layers=xl, out_layers=ol, x_hidden=xh, u_hidden=xh, out_hidden=oh, dropout=0.1
    )
    net = PaperNet(cfg)
    lin_x = [m for m in net.n_x if isinstance(m, nn.Linear)]
    lin_out = [m for m in net.n_out if isinstance(m, nn.Linear)]
    assert len(lin_x) == xl + 1 and len(lin_out) == ol + 1
    assert all(m.out_features == xh for m in lin_x) and lin_x[0].in_features == 8
    assert [m.out_features for m in lin_out] == [oh] * ol + [8]
    assert sum(isinstance(m, nn.Dropout) and m.p == 0.1 for m in net.modules()) == 2 * xl + ol
    assert net(torch.zeros(3, 8), torch.zeros(3, 4)).shape == (3, 8)


def test_overrides_are_validated_and_recorded() -> None:
    cfg = resolve_config("quick", SURROGATE_PRESETS, {"lr": 5e-4, "stages": [{"horizon": 7, "epochs": 2}]})
    assert cfg.lr == 5e-4 and cfg.max_horizon == 7
    assert cfg.model_dump(mode="json")["stages"] == [{"horizon": 7, "epochs": 2}]
    with pytest.raises(ValidationError):
        resolve_config("quick", SURROGATE_PRESETS, {"lr": -1})
    with pytest.raises(ValidationError):
        TrainConfig(unknown_field=1)  # type: ignore[call-arg]
    with pytest.raises(ValidationError):
        PaperNetConfig(history=11)  # the state-history input takes at most the last 10 states
    with pytest.raises(ValueError, match="preset"):
        resolve_config("huge", SURROGATE_PRESETS)


def test_augment_is_refused_for_the_error_network() -> None:
    from core.learning.train import train_error

    with pytest.raises(ValueError, match="augment"):
        train_error([], None, preset="smoke", overrides={"augment": {"fraction": 0.2}})
