"""Model bundles: a directory with the weights and a metadata JSON, loadable without the training code's config.

    DIR/metadata.json   schema_version, kind (surrogate | combined | hybrid), id, dt, state/input names and
                        units, architecture (net configs, each with its ``history`` k), state_history (the
                        model's k: the last k states it takes, oldest first), guards, normalisation statistics, training config,
                        seed, dataset (id, hash, plant), split, metrics, history, versions, base (for a
                        combined or hybrid bundle: the base surrogate's id/path, or the analytical parameters)
    DIR/weights.pt      the StepModel's state dict (``sim.*`` and/or ``err.*``; normalisation buffers inside)

A combined bundle holds its frozen surrogate's weights too (so it loads on its own) and references the base
bundle by id and path. :func:`load_bundle` also accepts the directory of the paper's published networks
(``model_simulated.pth`` [+ ``model_error.pth``]) and returns a :class:`~core.learning.dlmpc.DlmpcModel`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from pathlib import Path
from typing import Any

import torch
from pydantic import TypeAdapter
from torch import nn

from core.learning.config import GuardConfig, NetConfig, PaperNetConfig, PublicNetConfig
from core.learning.dlmpc import ERR_FILE, SIM_FILE, DlmpcModel, PublicNet, load_dlmpc
from core.learning.networks import PaperNet, StepModel, build_net, normalisation_of
from core.state import DT_MODEL, INPUT_NAMES, INPUT_UNITS, STATE_NAMES, STATE_UNITS

BUNDLE_SCHEMA = 1
META_FILE = "metadata.json"
WEIGHTS_FILE = "weights.pt"
_NET_ADAPTER: TypeAdapter[NetConfig] = TypeAdapter(NetConfig)


def net_config_of(net: nn.Module) -> PaperNetConfig | PublicNetConfig:
    """The config that rebuilds ``net`` (a PaperNet or PublicNet)."""
    if isinstance(net, PaperNet):
        return net.cfg
    if isinstance(net, PublicNet):
        drops = [m for m in net.modules() if isinstance(m, nn.Dropout)]
        first = net.linear[0]
        assert isinstance(first, nn.Linear)
        return PublicNetConfig(hidden=first.out_features, dropout=float(drops[0].p) if drops else 0.0)
    raise TypeError(f"cannot describe a {type(net).__name__}")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    h.update(path.read_bytes())
    return h.hexdigest()


def _jsonable(o: Any) -> Any:
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_jsonable(v) for v in o]
    if isinstance(o, float | int | str | bool) or o is None:
        return o
    if hasattr(o, "item"):
        return o.item()
    if hasattr(o, "model_dump"):
        return o.model_dump(mode="json")
    return str(o)


def save_bundle(model: StepModel, out: str | Path, metadata: dict[str, Any] | None = None) -> Path:
    """Write ``model`` (a StepModel) and ``metadata`` (e.g. ``TrainResult.metadata`` plus ``metrics`` and
    ``history``) to directory ``out``. The architecture, guards, normalisation, dt and names are taken from the
    model itself, so they are always the ones used. Returns the directory."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    torch.save(state, out / WEIGHTS_FILE)
    digest = _sha256(out / WEIGHTS_FILE)
    meta: dict[str, Any] = dict(_jsonable(metadata or {}))
    arch: dict[str, Any] = {}
    norm: dict[str, Any] = {}
    for part in ("sim", "err"):
        net = getattr(model, part)
        if net is not None:
            arch[part] = net_config_of(net).model_dump(mode="json")
            norm[part] = normalisation_of(net)
    meta.update(
        {
            "schema_version": BUNDLE_SCHEMA,
            "kind": model.kind,
            "id": digest[:16],
            "weights_sha256": digest,
            "dt": float(model.dt),
            "state_names": list(STATE_NAMES),
            "state_units": list(STATE_UNITS),
            "input_names": list(INPUT_NAMES),
            "input_units": list(INPUT_UNITS),
            "architecture": arch,
            "state_history": model.history,
            "guards": model.guards.model_dump(mode="json"),
            "normalisation": norm,
        }
    )
    if model.kind == "hybrid":
        base = dict(meta.get("base") or {})
        base.setdefault("kind", "analytical")
        if not isinstance(base.get("params"), dict):
            params = getattr(model.analytical, "params", None)
            if not hasattr(params, "model_dump"):
                raise ValueError("save_bundle: a hybrid's base has no JointParams (`.params`) to record")
            base["params"] = params.model_dump(mode="json")  # type: ignore[union-attr]
        meta["base"] = base
    (out / META_FILE).write_text(json.dumps(meta, indent=2))
    return out


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The metadata of a bundle directory."""
    p = Path(path) / META_FILE
    if not p.is_file():
        raise FileNotFoundError(f"not a model bundle (no {META_FILE}): {path}")
    meta: dict[str, Any] = json.loads(p.read_text())
    return meta


def _analytical_from(base: dict[str, Any]) -> Any:
    """The batched analytical model for a hybrid bundle (imported lazily: the physics package)."""
    from core.physics.model import AnalyticalStepModel
    from core.physics.params import JointParams

    if not isinstance(base.get("params"), dict):
        raise ValueError("bundle: a hybrid bundle needs base.params (the analytical model's JointParams)")
    params = JointParams(**base["params"])
    return AnalyticalStepModel(params, dt=DT_MODEL)


def load_bundle(
    path: str | Path, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32
) -> StepModel | DlmpcModel:
    """Load a bundle directory as a one-step model in eval mode on ``device`` / ``dtype``.

    The result has ``.dt`` (0.02 s), ``.step(x: (B, 8), u: (B, 4)) -> (B, 8)`` (no grad) and a differentiable
    ``forward(x, u) -> dx``; a bundle's metadata is at ``model.bundle_info`` (a StepModel attribute).
    """
    path = Path(path)
    if not (path / META_FILE).is_file() and (path / SIM_FILE).is_file():
        return load_dlmpc(path, with_error=(path / ERR_FILE).is_file(), device=device, dtype=dtype)
    meta = read_metadata(path)
    if meta.get("schema_version") != BUNDLE_SCHEMA:
        raise ValueError(f"bundle schema_version {meta.get('schema_version')} != {BUNDLE_SCHEMA}: {path}")
    arch = meta["architecture"]
    sim = build_net(_NET_ADAPTER.validate_python(arch["sim"])) if "sim" in arch else None
    err = build_net(_NET_ADAPTER.validate_python(arch["err"])) if "err" in arch else None
    analytical = _analytical_from(meta.get("base") or {}) if sim is None else None
    model = StepModel(
        sim,
        err,
        analytical=analytical,
        guards=GuardConfig.model_validate(meta["guards"]),
        freeze_base=err is not None,
    )
    state = torch.load(path / WEIGHTS_FILE, map_location="cpu", weights_only=True)
    model.load_state_dict(state)
    model = model.to(device=device, dtype=dtype).eval()
    for p in model.parameters():
        p.requires_grad_(False)
    model.bundle_info = {"path": str(path.resolve()), **{k: meta[k] for k in ("id", "kind") if k in meta}}
    model.metadata = meta
    return model


def base_reference(model: StepModel, path: str | Path | None) -> dict[str, Any]:
    """A combined bundle's reference to its base surrogate: {"kind", "id", "path"}."""
    info = dict(getattr(model, "bundle_info", {}) or {})
    if path is not None:
        info["path"] = str(Path(path).resolve())
        with contextlib.suppress(FileNotFoundError):
            info["id"] = read_metadata(path).get("id")
    info.setdefault("kind", "surrogate")
    return info
