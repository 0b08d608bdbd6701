"""Earlier request shapes (``plant: "rig"`` with ``rig`` / ``hardware`` beside it, ``model_id``, ``nempc``) mapped
onto the experiment spec, so that scripts written against them keep working (docs/glossary.md)."""

from __future__ import annotations

from typing import Any

from core.experiments.spec import BundleModelRef, ExperimentSpec, LearnedPlantSpec


def legacy_plant(data: Any, default: str | None = "rig") -> Any:
    """Earlier bodies named the plant ``plant: "rig"`` with ``rig`` / ``hardware`` options beside it; map them
    onto the plant spec (``plant: {"plant": "rig", ...}``) so scripts keep working. A plant spec passes."""
    if not isinstance(data, dict):
        return data
    data = dict(data)
    plant = data.get("plant", default)
    rig, hardware = data.pop("rig", None), data.pop("hardware", None)
    if isinstance(plant, str) or plant is None:
        if plant is None and hardware is not None:
            plant = "hardware"
        if plant is None and rig is not None:
            plant = "rig"
        if plant is None:
            return data
        if hardware is not None and plant != "hardware":
            raise ValueError("hardware: only with plant = hardware")
        if rig is not None and plant != "rig":
            raise ValueError("rig: only with plant = rig")
        if plant == "hardware" and hardware is None:
            raise ValueError("hardware: required for plant = hardware (the robot's transport and safety)")
        extra = hardware if plant == "hardware" else rig
        if extra is not None and not isinstance(extra, dict):
            raise ValueError(f"{'hardware' if plant == 'hardware' else 'rig'}: must be an object")
        data["plant"] = {"plant": plant, **(extra or {})}
    elif rig is not None or hardware is not None:
        raise ValueError("rig: give the plant spec in 'plant' only")
    return data


def legacy_model(data: dict[str, Any]) -> dict[str, Any]:
    """``model_id: N`` (earlier bodies) is ``model: {"kind": "record", "id": N}``; ``nempc`` is ``planner``."""
    if "model_id" in data:
        model_id = data.pop("model_id")
        if model_id is not None:
            if data.get("model") is not None:
                raise ValueError("model_id: give model or model_id, not both")
            data["model"] = {"kind": "record", "id": model_id}
    if "nempc" in data:
        nempc = data.pop("nempc")
        if data.get("planner") is not None:
            raise ValueError("nempc: give planner or nempc, not both")
        if nempc is not None:
            data["planner"] = {"planner": "nempc", **nempc} if isinstance(nempc, dict) else nempc
    if data.get("model") is None:
        data.pop("model", None)
    if data.get("planner") is None:
        data.pop("planner", None)
    return data


def no_server_paths(spec: ExperimentSpec) -> None:
    for ref, where in ((spec.model, "model"),) + (
        ((spec.plant.model, "plant.model"),) if isinstance(spec.plant, LearnedPlantSpec) else ()
    ):
        if isinstance(ref, BundleModelRef):
            raise ValueError(
                f"{where}.path: a request never names a server path: give a recorded model "
                '({"kind": "record", "id": N}) or the paper\'s networks ({"kind": "paper"})'
            )
