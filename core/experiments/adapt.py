"""``softmpc reproduce --adapt``: the combined model on a drifting rig, frozen, adapting online, and retrained offline.

Three closed-loop experiments on the same drifting rig (:data:`DEFAULT_DRIFT` unless given), reference and seeds:

- ``frozen``: N_sim + N_err as trained offline on the rig before the drift (the paper's frozen model);
- ``adaptive``: the same model, refit online while it runs (:mod:`core.learning.refit`: a rolling window of the
  measured steps plus a replay of the original data, a worker process, the validation gate, hot swaps);
- ``offline``: N_sim + an N_err trained offline (the preset's schedule, from scratch) on data of the drifted rig
  (:meth:`~core.plants.rig.drift.DriftConfig.settled`: every drift at full magnitude) — what a lab would do after
  noticing the drift, and the bar the online refit is measured against.

Reported (``adapt.json``, ``adapt.md``): Table 2's figures of the three over the whole run, the mean tracking error
after the drift (t ≥ the drift's end) and during it, every refit candidate with its gate decision, the swap times,
and for each swap the next second's mean tracking error of the adaptive run beside the frozen run's.
"""

from __future__ import annotations

import itertools
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from core.data.format import Dataset, Run
from core.experiments.parts import json_default
from core.experiments.presets import get_preset
from core.experiments.references import RandomStepsSpec, make_reference
from core.learning.refit import GATE_HORIZON_S, RefitConfig
from core.plants.registry import PlantContext
from core.plants.rig.drift import DriftConfig
from core.progress import ProgressCallback, ProgressEvent, sub_callback
from core.state import DT_MODEL
from core.version import code_revision

#: The documented drift profile (docs/learning.md): from 6 s to 12 s the bellows stiffen by 60 %, the rest
#: configuration creeps by (+0.25, −0.15) rad and chamber 2 starts to leak (0.5 /s); at 9 s a 0.6 kg payload.
#: (Until 22 Dec 2026: 40 %, (+0.15, −0.10) rad, 0.3 /s, 0.4 kg — a drift the frozen model hardly felt.)
DEFAULT_DRIFT = DriftConfig(
    stiffness={"start_s": 6.0, "duration_s": 6.0, "scale": 1.6},
    rest_offset={"start_s": 6.0, "duration_s": 6.0, "delta": (0.25, -0.15)},
    leak={"start_s": 6.0, "duration_s": 6.0, "chamber": 2, "rate": 0.5},
    payload={"start_s": 9.0, "duration_s": 0.0, "mass_kg": 0.6},
)
#: The online refit of the documented runs: RefitConfig's defaults, the best measured (replay 0.25 of the original
#: data, a 25 s window, 4 epochs per stage, half-way candidates: better on both rigs measured, and safer swaps;
#: docs/learning.md).
DEFAULT_REFIT = RefitConfig()
#: Reference of the three runs: 60 random steps held 2 s (120 s: 108 s after the drift), targets in ±0.8 rad; twice
#: the steps of the earlier 30 × 4 s, so each refit window holds twice the transients (docs/learning.md, 24 Dec:
#: the offline and reduction goals met in five of six runs, three seeds × two rigs, with it; mostly missed on 30 × 4 s).
DEFAULT_STEPS: dict[str, Any] = {"n": 60, "hold_s": 2.0, "bound": 0.8}
ROLES = ("frozen", "adaptive", "offline")
#: Each run's span of the experiment's progress, in the order the runs are announced (the progress never goes
#: back): parallel (the adaptive run here, the two others in processes beside it) or one after another.
RUN_SPANS: dict[bool, dict[str, tuple[float, float]]] = {
    True: {"adaptive": (0.55, 0.85), "frozen": (0.85, 0.92), "offline": (0.92, 0.99)},
    False: {"frozen": (0.55, 0.68), "adaptive": (0.68, 0.87), "offline": (0.87, 0.99)},
}


def adapt_refit(refit: RefitConfig | dict[str, Any] | None) -> RefitConfig:
    """The online refit of the adaptation experiment: None gives ``DEFAULT_REFIT``; a dict holds RefitConfig
    fields, the others at RefitConfig's defaults, which are ``DEFAULT_REFIT`` (``{"swap_settled_s": 1.0}`` is the
    documented refit with settled swaps; a field that conflicts with a default names itself); a RefitConfig is
    taken as it is. Raises pydantic's ValidationError."""
    if refit is None:
        return DEFAULT_REFIT
    return refit if isinstance(refit, RefitConfig) else RefitConfig.model_validate(refit)


def _stage(progress: ProgressCallback | None, frac: float, msg: str) -> None:
    if progress is not None:
        progress(ProgressEvent(frac, msg))


def _views(runs: list[Run]) -> list[Run]:
    return [r.at_rate(DT_MODEL) if r.dt < DT_MODEL * 0.99 else r for r in runs]


def _dataset(path: Path, spec: dict[str, Any], runs: int, seconds: float, seed: int,
             progress: ProgressCallback | None) -> Dataset:  # fmt: skip
    """The dataset saved at ``path``, or a new one of ``spec`` saved there."""
    from core.data.format import load_dataset, save_dataset
    from core.experiments.parts import make_dataset

    if (path / "metadata.json").exists():
        return load_dataset(path)
    ds = make_dataset(spec, runs, seconds, seed, progress)
    save_dataset(ds, path)
    return ds


def _error_model(path: Path, data: Dataset, base: Any, preset: str, seed: int, device: str,
                 progress: ProgressCallback | None) -> Any:  # fmt: skip
    """The combined model saved at ``path``, or N_err trained on ``data`` over ``base`` and saved there."""
    from core.learning.bundle import save_bundle
    from core.learning.loader import BundleModelRef, load_model
    from core.learning.train import train_error

    if (path / "metadata.json").exists():
        return load_model(BundleModelRef(path=str(path)), device=device)
    tr = train_error(data, base, preset=preset, seed=seed, device=device, progress=progress)
    save_bundle(tr.model, path, {**tr.metadata, "metrics": tr.metrics})
    return tr.model.to(device).eval()


def after_drift_errors(res: Any, drift: DriftConfig) -> dict[str, float]:
    """Mean tracking error (rad, true angles) during the drift and after it (t ≥ its end), and before it."""
    err = np.linalg.norm(res.ref - res.q, axis=1)
    starts = drift.resolved_starts()
    t0, t1 = (min(starts.values()) if starts else 0.0), drift.end_s()
    out = {}
    for key, sel in (("before_drift", res.t < t0), ("during_drift", (res.t >= t0) & (res.t < t1)),
                     ("after_drift", res.t >= t1)):  # fmt: skip
        out[f"mean_error_{key}"] = float(err[sel].mean()) if sel.any() else float("nan")
    return out


def adapt(
    preset: str = "quick",
    out: str | Path = "out/adapt",
    seed: int = 0,
    device: str = "cpu",
    rig: dict[str, Any] | None = None,
    progress: ProgressCallback | None = None,
    *,
    drift: DriftConfig | dict[str, Any] | None = None,
    refit: RefitConfig | dict[str, Any] | None = None,
    steps: dict[str, Any] | None = None,
    surrogate_bundle: str | Path | None = None,
    combined_bundle: str | Path | None = None,
    threads: int | None = 1,
    context: PlantContext | None = None,
    parallel: bool = True,
    mode: str = "simulated",
    planning: str = "sync",
    max_plan_age_s: float | None = None,
    delay_compensation: bool = False,
) -> dict[str, Any]:
    """Run the three experiments (module docstring) and return the content of ``out/adapt.json``.

    rig: RigConfig overrides of the robot (its ``drift`` is replaced by ``drift``); refit: a RefitConfig, or
    RefitConfig fields over ``DEFAULT_REFIT`` (:func:`adapt_refit`); surrogate_bundle /
    combined_bundle: reuse this N_sim / this pre-drift combined model (its training data is regenerated with the
    same seed when not under ``out/datasets``); steps: RandomStepsSpec fields of the reference; parallel: run the
    frozen and the offline experiment in two spawned processes beside the adaptive one (the same results: each
    run is seeded and simulated).

    mode ``"realtime"``: the three runs step the rig on the wall clock (``planning``, ``max_plan_age_s`` and
    ``delay_compensation`` as in :class:`~core.experiments.spec.ExperimentSpec`), **one after another** (two
    real-time loops beside each other would share the cores they are timed on, so ``parallel`` is not used), the
    refit's answers are taken when they arrive (``latency_s`` is set to None, and recorded so) and no swap is
    forked (paired branches need simulated time): the swap goal is read literally and against the chance level,
    as on a robot. Not reproducible to the digit (the swaps fall where the worker's answers arrive)."""
    import torch

    from core.experiments.parts import rig_spec
    from core.learning.bundle import save_bundle
    from core.learning.data import split_runs
    from core.learning.loader import BundleModelRef, load_model
    from core.learning.refit import first_original_error

    p = get_preset(preset)
    d = (
        drift
        if isinstance(drift, DriftConfig)
        else (DriftConfig.model_validate(drift) if drift else DEFAULT_DRIFT)
    )
    rc = adapt_refit(refit)
    if mode not in ("simulated", "realtime"):
        raise ValueError(f"mode: {mode!r} is not simulated or realtime")
    if planning not in ("sync", "async"):
        raise ValueError(f"planning: {planning!r} is not sync or async")
    loop: dict[str, Any] = {}
    if mode == "realtime":  # answers taken when they arrive; the runs one after another (docstring)
        rc = RefitConfig.model_validate({**rc.model_dump(), "latency_s": None})
        parallel = False
        # the rig steps in its own process, as a robot runs beside its controller (as reproduce's real time)
        loop = {"mode": mode, "planning": planning, "max_plan_age_s": max_plan_age_s,
                "delay_compensation": delay_compensation, "plant_process": True}  # fmt: skip
    elif planning != "sync" or max_plan_age_s is not None or delay_compensation:
        raise ValueError("planning: async planning (and its options) runs in real time (mode = realtime)")
    if (rig or {}).get("plant", "rig") != "rig":
        raise ValueError("rig: the adaptation experiment drifts the virtual rig (plant = rig)")
    spec0 = rig_spec({**(rig or {}), "drift": None})
    spec_drifting = {**spec0, "drift": d.model_dump(mode="json")}
    spec_settled = {**spec0, "drift": d.settled().model_dump(mode="json")}
    out = Path(out)
    (out / "timeseries").mkdir(parents=True, exist_ok=True)
    old_threads = torch.get_num_threads()
    if threads is not None and device == "cpu":
        torch.set_num_threads(threads)
    t_all = time.perf_counter()
    wall: dict[str, float] = {}
    try:
        # 1. N_sim, the pre-drift N_err (with its data: the replay and the gate's original validation set)
        t0 = time.perf_counter()
        if surrogate_bundle is not None:
            sim = load_model(BundleModelRef(path=str(surrogate_bundle)), device=device)
        else:
            from core.learning.train import train_surrogate

            _stage(progress, 0.0, "datasets: analytical")
            n_a, d_a = p.datasets["analytical"]
            ds_a = _dataset(out / "datasets" / "analytical", {"plant": "analytical"}, n_a, d_a, seed, None)
            _stage(progress, 0.05, "training N_sim")
            tr = train_surrogate(ds_a, preset=preset, seed=seed, device=device,
                                 progress=sub_callback(progress, 0.05, 0.2))  # fmt: skip
            save_bundle(tr.model, out / "models" / "surrogate", {**tr.metadata, "metrics": tr.metrics})
            sim = tr.model
        n_r, d_r = p.datasets["rig"]
        _stage(progress, 0.2, "datasets: the rig before the drift")
        ds_r = _dataset(
            out / "datasets" / "rig", spec0, n_r, d_r, seed + 1, sub_callback(progress, 0.2, 0.25)
        )
        _stage(progress, 0.25, "training N_err before the drift")
        comb_path = Path(combined_bundle) if combined_bundle is not None else out / "models" / "combined"
        frozen = _error_model(comb_path, ds_r, sim, preset, seed, device, sub_callback(progress, 0.25, 0.35))
        _stage(progress, 0.35, "datasets: the drifted rig")
        ds_d = _dataset(out / "datasets" / "rig_drifted", spec_settled, n_r, d_r, seed + 2,
                        sub_callback(progress, 0.35, 0.4))  # fmt: skip
        _stage(progress, 0.4, "training N_err on the drifted rig (offline)")
        offline = _error_model(out / "models" / "combined_drifted", ds_d, sim, preset, seed, device,
                               sub_callback(progress, 0.4, 0.55))  # fmt: skip
        wall["models_s"] = time.perf_counter() - t0

        # the original training / validation split, as train_error made it
        runs = list(ds_r.runs)
        sp = split_runs(runs, p.error.val_fraction, mode=p.error.split, seed=seed)
        orig_train, orig_val = _views(sp.train), _views(sp.val)
        first = first_original_error(frozen, orig_val, rc.gate_horizon_s)

        # 2. the three runs on the drifting rig
        ref = RandomStepsSpec(**{**DEFAULT_STEPS, **(steps or {}), "seed": seed})
        results: dict[str, Any] = {}
        metrics: dict[str, Any] = {}
        adapter_log: list[dict[str, Any]] = []
        forks: list[dict[str, Any]] = []
        pids: dict[str, int] = {}
        spans = RUN_SPANS[parallel]
        bundles = {"frozen": comb_path, "adaptive": comb_path, "offline": out / "models" / "combined_drifted"}
        pool = None
        futures: dict[str, Any] = {}
        if parallel:  # the frozen and the offline run in two more processes while the adaptive one runs here
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            pool = ProcessPoolExecutor(max_workers=2, mp_context=mp.get_context("spawn"))
            for role in ("frozen", "offline"):
                futures[role] = pool.submit(_role_process, role, spec_drifting, str(bundles[role]),
                                            ref.model_dump(mode="json"), preset, seed, device)  # fmt: skip
        try:
            for role in ("adaptive", "frozen", "offline") if parallel else ROLES:
                t1 = time.perf_counter()
                _stage(progress, spans[role][0], f"experiment {role}")
                if role in futures:
                    res, wall_role = futures[role].result()
                else:
                    res = _one(role, spec_drifting, frozen if role != "offline" else offline, ref, p, seed,
                               device, bundles[role], context, sub_callback(progress, *spans[role]), orig_train,
                               orig_val, rc, first, out, comb_path, wall, adapter_log, pids, forks,
                               offline, loop)  # fmt: skip
                    wall_role = time.perf_counter() - t1
                res.write_csv(out / "timeseries" / f"adapt_{role}.csv")
                from core.data.mcap import save_plan

                save_plan(res.plan, out / "timeseries", f"adapt_{role}.plan.npy")
                (out / "timeseries" / f"adapt_{role}.events.json").write_text(
                    json.dumps(res.meta.get("events", []), default=str)
                )
                results[role] = res
                metrics[role] = {**res.metrics, **after_drift_errors(res, d), "wall_s": wall_role}
                if loop:  # real time: how much of the reference ran, why a run ended early (as reproduce's)
                    ran = float(res.t[-1]) + p.control_dt if len(res.t) else 0.0
                    duration = make_reference(ref).duration
                    metrics[role].update(completed_fraction=min(1.0, ran / duration) if duration else 1.0,
                                         safety_stop=res.meta.get("safety_stop"),
                                         plant_clock=res.meta.get("wall_clock"))  # fmt: skip
                wall[f"{role}_s"] = wall_role
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
        summary = _summary(results, metrics, adapter_log, d, rc, forks)
        result = {
            "preset": preset, "seed": seed, "device": device, "mode": mode, "loop": loop or None, "rig": spec0,
            "drift": d.model_dump(mode="json"), "drift_starts": d.resolved_starts(), "drift_end_s": d.end_s(), "refit": rc.model_dump(mode="json"),
            "reference": ref.model_dump(mode="json"), "experiments": metrics, "refits": adapter_log,
            "first_model_original_error": first, "pids": pids, **summary,
            "wall": {**wall, "total_s": time.perf_counter() - t_all}, "code_revision": code_revision(),
        }  # fmt: skip
        (out / "adapt.json").write_text(json.dumps(result, indent=2, default=json_default))
        (out / "adapt.md").write_text(adapt_markdown(result))
        _stage(progress, 1.0, f"done in {time.perf_counter() - t_all:.0f} s")
        return result
    finally:
        torch.set_num_threads(old_threads)


def _one(role: str, spec: dict[str, Any], model: Any, ref: RandomStepsSpec, p: Any, seed: int, device: str,
         bundle: Path, context: PlantContext | None, progress: ProgressCallback | None, orig_train: list[Run],
         orig_val: list[Run], rc: RefitConfig, first: float, out: Path, comb_path: Path, wall: dict[str, float],
         adapter_log: list[dict[str, Any]], pids: dict[str, int], forks: list[dict[str, Any]],
         offline: Any = None, loop: dict[str, Any] | None = None) -> Any:  # fmt: skip
    """One of the three runs in this process (the adaptive one with its refit worker and adapter, and each swap's
    paired next second appended to ``forks``: :func:`paired_next_second`, simulated time only); ``loop``: the
    real-time options of :func:`adapt` (``{}``: simulated time)."""
    import os

    from core.experiments.parts import _experiment
    from core.learning.bundle import save_bundle
    from core.learning.refit import OnlineAdapter, RefitWorker

    if role != "adaptive":
        return _run(
            role, spec, model, ref, p, seed, device, bundle, context, progress, _experiment, loop=loop
        )
    from core.experiments.control import RunControl

    control = RunControl()
    worker = RefitWorker(orig_train, orig_val, rc, base_config=p.error, first_original=first)
    adapter = OnlineAdapter(control, model, worker, rc, p.control_dt, reference=make_reference(ref))
    control.add_row_sink(adapter.on_row)
    if not loop:  # the runner forks a swap in simulated time only
        control.add_fork_sink(lambda point: forks.append(paired_next_second(point, model, offline)))
    try:
        res = _run(role, spec, model, ref, p, seed, device, bundle, context, progress, _experiment, control,
                   loop=loop)  # fmt: skip
    finally:
        adapter.close()
        worker.close()
    adapter_log.extend(adapter.history)
    pids.update({"control": os.getpid(), **{f"refit_{h['number']}": h["pid"] for h in adapter.history}})
    for h in adapter.history:
        if h["decision"]["accepted"]:  # (a rollback swaps an earlier model back in: nothing new to save)
            save_bundle(adapter.candidates[h["number"] - 1], out / "models" / f"refit_{h['number']}",
                        {"kind": "combined", "parent": str(comb_path), "refit": h})  # fmt: skip
    wall["adaptive_waited_s"] = adapter.waited_s
    return res


#: Seconds after a swap that the swap goal scores (the run's and the branches').
NEXT_S = 1.0


#: Seed of the ``frozen_reseeded`` branch's planner draws: this + the swap's row (draw j of ``swap_draws`` and
#: ``frozen_draws``: j × this + the row).
RESEED = 1_000_003
#: Planner draws per model in the paired swap check's expected next second (the run's own draws and this − 1 more).
PAIRED_DRAWS = 4
#: The paired check's longer window (s): each draw's next two seconds too, which hold a reference step's transient
#: wherever in a 2 s hold the swap fell (so a swap deferred to a settled moment is still scored over a transient).
LONG_S = 2.0


def paired_next_second(
    point: Any, frozen: Any, offline: Any = None, seconds: float = NEXT_S, draws: int = PAIRED_DRAWS,
    long_s: float = LONG_S,
) -> dict[str, Any]:  # fmt: skip
    """The swap goal from the same state: the next ``seconds`` (s) after a swap's step, stepped from copies of the
    run just before it (:class:`~core.experiments.control.ForkPoint`: the same plant state, sensor noise and
    planner draws) — with the model swapped in (``swap``, which must repeat the run itself), with the model it
    replaces (``kept``), with the run's first model ``frozen`` (``frozen``), with ``frozen`` again but other
    planner draws (``frozen_reseeded``, seed :data:`RESEED` + the row: how far two runs of one model part in a
    second from one state) and, if given, with the model retrained offline on the drifted rig (``offline``).
    With ``draws`` > 1 the swapped-in and the frozen model also run with ``draws`` − 1 further planner draws each
    (seeds j × :data:`RESEED` + the row, j = 1, 2, ...): ``swap_draws`` and ``frozen_draws`` list each model's
    ``draws`` seconds, the run's own draws first (so ``frozen_draws[1]`` is ``frozen_reseeded``), and their means
    compare what each model does from that state in expectation rather than in one draw of a chaotic closed loop.
    Each branch runs max(``seconds``, ``long_s``) s; its first ``seconds`` are the figures above (the same as a
    branch of ``seconds``: the steps are deterministic), and ``swap_draws_long`` / ``frozen_draws_long`` are the
    draws' means over all ``long_s``. Returns ``{"step", "t", "model_version", <branch>: mean tracking error
    (rad, true angles) over those seconds, "swap_draws", "frozen_draws", "long_s", "swap_draws_long",
    "frozen_draws_long"}``."""
    from core.experiments.control import run_branch

    n = max(1, round(seconds / point.control_dt))

    def both(model: Any, reseed: int | None = None) -> tuple[float, float]:
        b = run_branch(point, model, max(seconds, long_s), reseed=reseed)
        e = np.linalg.norm(b["ref"] - b["q"], axis=1)
        return float(e[:n].mean()), float(e.mean())

    seeds = [None, *(j * RESEED + point.k for j in range(1, max(draws, 2)))]  # the run's own draws first
    swap = [both(point.model, r) for r in seeds[:draws]]
    frozen_d = [both(frozen, r) for r in seeds]
    out: dict[str, Any] = {"step": point.k, "t": point.t, "model_version": point.version, "swap": swap[0][0],
                           "kept": both(None)[0], "frozen": frozen_d[0][0],
                           "frozen_reseeded": frozen_d[1][0]}  # fmt: skip
    if offline is not None:
        out["offline"] = both(offline)[0]
    if draws > 1:
        out["swap_draws"], out["frozen_draws"] = [a for a, _ in swap], [a for a, _ in frozen_d]
        out["long_s"] = max(seconds, long_s)
        out["swap_draws_long"], out["frozen_draws_long"] = [b for _, b in swap], [b for _, b in frozen_d]
    return out


def _role_process(role: str, spec: dict[str, Any], bundle: str, ref: dict[str, Any], preset: str, seed: int,
                  device: str) -> tuple[Any, float]:  # fmt: skip
    """The frozen or the offline run in a process of its own: (result, wall s)."""
    import torch

    from core.experiments.parts import _experiment
    from core.learning.loader import BundleModelRef, load_model

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    model = load_model(BundleModelRef(path=str(bundle)), device=device)
    res = _run(role, spec, model, RandomStepsSpec(**ref), get_preset(preset), seed, device, Path(bundle), None,
               None, _experiment)  # fmt: skip
    return res, time.perf_counter() - t0


def _run(role: str, spec: dict[str, Any], model: Any, ref: RandomStepsSpec, p: Any, seed: int, device: str,
         bundle: Path, context: PlantContext | None, progress: ProgressCallback | None, experiment: Any,
         control: Any = None, loop: dict[str, Any] | None = None) -> Any:  # fmt: skip
    from core.experiments.run import run_experiment
    from core.experiments.spec import ExperimentSpec

    if control is None:
        return experiment(f"adapt_{role}", spec, model, ref, p, seed, device, progress=progress,
                          model_ref={"kind": "bundle", "path": str(bundle)}, context=context,
                          loop=loop or None)  # fmt: skip
    es = ExperimentSpec.model_validate({"plant": spec, "model": {"kind": "bundle", "path": str(bundle)},
                                        "planner": p.planner_for(seed).model_dump(), "reference": ref.model_dump(),
                                        "seed": seed, **(loop or {})})  # fmt: skip
    return run_experiment(es, model=model, device=device, progress=progress, name=f"adapt_{role}",
                          context=context, control=control)  # fmt: skip


def drift_stretches(results: dict[str, Any], t_end: float, width_s: float = 12.0) -> dict[str, Any]:
    """Mean tracking error (rad, true angles) of each run per stretch of ``width_s`` after the drift's end
    ``t_end`` (s), and over the first and the second half of the time after it: ``{"edges": [s, …], role:
    [mean per stretch], "first_half": {role: mean}, "second_half": {role: mean}, "half_s": s}``."""
    t_last = min(float(results[r].t[-1]) for r in ROLES)
    n = max(1, int(np.ceil((t_last - t_end) / width_s - 1e-9)))
    edges = [t_end + i * width_s for i in range(n)] + [t_last + 1e-9]
    half = t_end + (t_last - t_end) / 2.0
    out: dict[str, Any] = {"edges": [round(e, 6) for e in edges], "half_s": half, "first_half": {},
                           "second_half": {}}  # fmt: skip
    for role in ROLES:
        res = results[role]
        err = np.linalg.norm(res.ref - res.q, axis=1)
        out[role] = [float(err[(res.t >= a) & (res.t < b)].mean()) for a, b in itertools.pairwise(edges)]
        out["first_half"][role] = float(err[(res.t >= t_end) & (res.t < half)].mean())
        out["second_half"][role] = float(err[res.t >= half].mean())
    return out


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else float("nan")


def _worst(swaps: list[dict[str, Any]], key: str) -> float:
    return max((float(s[key]) for s in swaps if key in s), default=float("nan"))


def base_rate(
    results: dict[str, Any], t_end: float, margin: float, seconds: float = NEXT_S, every_s: float = 0.25
) -> dict[str, Any]:
    """How often *any* second after the drift tracks worse than the frozen run's same second by more than
    ``margin`` — in the adaptive and in the offline-retrained run, whether a swap came before it or not: the chance
    level the swap goal's literal reading (a swap's next second against the frozen run's) is read against. Every
    ``every_s`` (s) a window of ``seconds`` from ``t_end`` (s) on. Returns ``{role: {"fraction", "worst"}}``."""
    fr = results["frozen"]
    err_f = np.linalg.norm(fr.ref - fr.q, axis=1)
    t_last = min(float(results[r].t[-1]) for r in ROLES)
    starts = np.arange(t_end, t_last - seconds + 1e-9, every_s)
    out: dict[str, Any] = {"seconds": seconds, "every_s": every_s, "margin": margin}
    for role in ("adaptive", "offline"):
        res = results[role]
        err = np.linalg.norm(res.ref - res.q, axis=1)
        ratios = []
        for s0 in starts:
            a = err[(res.t >= s0 - 1e-9) & (res.t < s0 + seconds - 1e-9)]
            f = err_f[(fr.t >= s0 - 1e-9) & (fr.t < s0 + seconds - 1e-9)]
            if len(a) and len(f) and f.mean() > 0:
                ratios.append(float(a.mean() / f.mean()))
        r = np.array(ratios)
        out[role] = {"fraction": float((r > 1.0 + margin).mean()) if len(r) else float("nan"),
                     "worst": float(r.max()) if len(r) else float("nan"), "windows": len(r)}  # fmt: skip
    return out


def _summary(results: dict[str, Any], metrics: dict[str, Any], log: list[dict[str, Any]], d: DriftConfig,
             rc: RefitConfig, forks: list[dict[str, Any]] | None = None) -> dict[str, Any]:  # fmt: skip
    """The goals' figures: after-drift ratios, swap times, each swap's next second against the frozen run, and
    against the branches from the swap's own state (``forks``: :func:`paired_next_second`)."""
    by_step = {f["step"]: f for f in forks or []}
    after = {r: metrics[r]["mean_error_after_drift"] for r in ROLES}
    ad, fr = results["adaptive"], results["frozen"]
    err_a = np.linalg.norm(ad.ref - ad.q, axis=1)
    err_f = np.linalg.norm(fr.ref - fr.q, axis=1)
    swaps = []
    for ev in ad.meta.get("events", []):
        if ev.get("kind") != "model" or ev.get("step") is None:
            continue
        ts = float(ev["t"])
        sel_a = (ad.t >= ts - 1e-9) & (ad.t < ts + NEXT_S - 1e-9)
        sel_f = (fr.t >= ts - 1e-9) & (fr.t < ts + NEXT_S - 1e-9)
        a, f = float(err_a[sel_a].mean()), float(err_f[sel_f].mean())
        sw = {"t": ts, "step": ev["step"], "candidate": ev.get("candidate"), "model_version":
              ev.get("model_version"), "next_second_adaptive": a, "next_second_frozen": f,
              "next_second_ratio": _ratio(a, f)}  # fmt: skip
        fk = by_step.get(ev["step"])
        if fk is not None:
            sw["paired"] = {
                k: fk[k] for k in ("swap", "kept", "frozen", "frozen_reseeded", "offline") if k in fk
            }
            sw["paired_ratio"] = _ratio(fk["swap"], fk["frozen"])
            sw["paired_vs_kept"] = _ratio(fk["swap"], fk["kept"])
            if "frozen_reseeded" in fk:  # the closed loop's own spread: the frozen model, other planner draws
                sw["paired_spread"] = _ratio(fk["frozen_reseeded"], fk["frozen"])
            if "offline" in fk:  # what the model retrained offline on the drifted rig does in that second
                sw["paired_offline_ratio"] = _ratio(fk["offline"], fk["frozen"])
            if (
                "swap_draws" in fk
            ):  # the expected next second of each model from that state, over planner draws
                sw["paired_draws"] = {"swap": list(fk["swap_draws"]), "frozen": list(fk["frozen_draws"])}
                sw["paired_mean_ratio"] = _ratio(
                    float(np.mean(fk["swap_draws"])), float(np.mean(fk["frozen_draws"]))
                )
            if (
                "swap_draws_long" in fk
            ):  # the same over the longer window (a transient in it wherever the swap fell)
                sw["paired_long_s"] = fk["long_s"]
                sw["paired_draws_long"] = {
                    "swap": list(fk["swap_draws_long"]),
                    "frozen": list(fk["frozen_draws_long"]),
                }
                sw["paired_mean_ratio_long"] = _ratio(
                    float(np.mean(fk["swap_draws_long"])), float(np.mean(fk["frozen_draws_long"]))
                )
            sw["paired_check"] = abs(fk["swap"] - a)  # the swap branch repeats the run: 0 up to rounding
        swaps.append(sw)
    stretches = drift_stretches(results, d.end_s())
    late = stretches["second_half"]
    return {
        "after_drift": after,
        "stretches": stretches,
        "second_half_adaptive_vs_offline": late["adaptive"] / late["offline"] if late["offline"] > 0 else
        float("nan"),
        "second_half_adaptive_vs_frozen_reduction": 1.0 - late["adaptive"] / late["frozen"] if late["frozen"] > 0
        else float("nan"),
        "adaptive_vs_offline": after["adaptive"] / after["offline"] if after["offline"] > 0 else float("nan"),
        "adaptive_vs_frozen_reduction": 1.0 - after["adaptive"] / after["frozen"] if after["frozen"] > 0 else
        float("nan"),
        "swaps": swaps,
        "worst_next_second_ratio": max((s["next_second_ratio"] for s in swaps), default=float("nan")),
        "worst_paired_ratio": _worst(swaps, "paired_ratio"),
        "worst_paired_vs_kept": _worst(swaps, "paired_vs_kept"),
        "paired_over_margin": sum(1 for s in swaps if s.get("paired_ratio", 0.0) > 1.0 + rc.margin),
        "paired_spread_over_margin": sum(1 for s in swaps if s.get("paired_spread", 0.0) > 1.0 + rc.margin),
        "paired_offline_over_margin": sum(1 for s in swaps if s.get("paired_offline_ratio", 0.0) > 1.0 + rc.margin),
        "worst_paired_mean_ratio": _worst(swaps, "paired_mean_ratio"),
        "paired_mean_over_margin": sum(1 for s in swaps if s.get("paired_mean_ratio", 0.0) > 1.0 + rc.margin),
        "worst_paired_mean_ratio_long": _worst(swaps, "paired_mean_ratio_long"),
        "paired_mean_over_margin_long": sum(
            1 for s in swaps if s.get("paired_mean_ratio_long", 0.0) > 1.0 + rc.margin
        ),
        "paired_long_s": LONG_S,
        "deferred": [{k: h.get(k) for k in ("number", "t_answer", "t_swap", "deferred_s", "settled")}
                     for h in log if "t_swap" in h],
        "base_rate": base_rate(results, d.end_s(), rc.margin),
        "candidates": len(log),
        "accepted": sum(1 for h in log if h["decision"]["accepted"]),
        "recheck_rejected": sum(1 for h in log if (h.get("recheck") or {}).get("passed") is False),
    }  # fmt: skip


def _realtime_lines(r: dict[str, Any]) -> list[str]:
    """adapt.md's lines on the real-time loop (mode ``realtime``: the timing figures of docs/realtime.md)."""
    if r.get("mode", "simulated") != "realtime":
        return []
    loop = r.get("loop") or {}
    out = [f"Real time (the rig on the wall clock, planning {loop.get('planning', 'sync')}; the three runs one "
           "after another; refit answers taken when they arrived, no paired branches):", ""]  # fmt: skip
    for role in ROLES:
        m = r["experiments"][role]
        parts = [f"ran {100 * m.get('completed_fraction', float('nan')):.0f} % of the reference",
                 f"deadline misses {m.get('deadline_misses', float('nan')):.0f}",
                 f"ticks skipped {m.get('ticks_skipped', 0.0):.0f}"]  # fmt: skip
        if m.get("safety_stop"):
            parts.insert(1, f"**stopped early**: {m['safety_stop'].get('reason', '')}")
        for key, label in (("latency", "latency"), ("plan_age", "plan age")):
            if f"{key}_p99_ms" in m:
                parts.append(f"{label} median / p99 / max {m[f'{key}_median_ms']:.1f} / {m[f'{key}_p99_ms']:.1f} / "
                             f"{m[f'{key}_max_ms']:.1f} ms")  # fmt: skip
        out.append(f"- {role}: " + ", ".join(parts))
    return [*out, ""]


def adapt_markdown(r: dict[str, Any]) -> str:
    """Table 2 for the three models, the goals and the refits, in Markdown."""
    ex = r["experiments"]
    gate_s = float(r.get("refit", {}).get("gate_horizon_s", GATE_HORIZON_S))  # the gate's open-loop horizon
    lines = [
        f"# Adaptation on a drifting rig (preset {r['preset']}, seed {r['seed']}, rig "
        f"`{json.dumps({k: v for k, v in r['rig'].items() if v not in (None, {}, True) and k != 'dt_sim'})}`)",
        "",
        f"Drift: `{json.dumps({k: v for k, v in r['drift'].items() if v not in (None, 0, 0.0)})}`; "
        f"starts {r['drift_starts']}, full from t = {r['drift_end_s']:g} s.",
        "",
        *_realtime_lines(r),
        "| model | ITAE | mean error | median error | std | mean error before / during / after the drift | "
        "step time ms |",
        "|---|---|---|---|---|---|---|",
    ]
    labels = {"frozen": "N_sim + N_err, frozen", "adaptive": "N_sim + N_err, refit online",
              "offline": "N_sim + N_err retrained offline on the drifted rig"}  # fmt: skip
    for role in ROLES:
        m = ex[role]
        lines.append(
            f"| {labels[role]} | {m['itae']:.4f} | {m['mean_error']:.4f} | {m['median_error']:.4f} | "
            f"{m['std_error']:.4f} | {m['mean_error_before_drift']:.4f} / {m['mean_error_during_drift']:.4f} / "
            f"**{m['mean_error_after_drift']:.4f}** | {m.get('step_time_ms_median', float('nan')):.2f} |"
        )
    lines += [
        "",
        f"After the drift: adaptive / offline = **{r['adaptive_vs_offline']:.2f}** (goal ≤ 1.2); adaptive vs "
        f"frozen: **{100 * r['adaptive_vs_frozen_reduction']:.0f} %** lower (goal ≥ 30 %).",
        f"Refit candidates: {r['candidates']}, accepted: {r['accepted']}; worst next-second tracking after a swap, "
        f"adaptive / frozen: {r['worst_next_second_ratio']:.2f}.",
    ]
    br = r.get("base_rate") or {}
    if br:
        lines.append(
            f"Chance level: of all {br['seconds']:g} s windows after the drift (every {br['every_s']:g} s), "
            f"{100 * br['adaptive']['fraction']:.0f} % of the adaptive run's and "
            f"{100 * br['offline']['fraction']:.0f} % of the offline-retrained run's tracked worse than the frozen "
            f"run's same window by more than the gate's {100 * br['margin']:.0f} % margin (worst "
            f"{br['adaptive']['worst']:.2f} and {br['offline']['worst']:.2f} ×)."
        )
    if any("paired_ratio" in s for s in r["swaps"]):
        lines.append(
            f"From each swap's own state (paired branches: the same plant state, noise and planner draws), the "
            f"worst next second with the swapped-in model / with the frozen model: **{r['worst_paired_ratio']:.2f}**"
            f" (goal ≤ {1 + float(r.get('refit', {}).get('margin', 0.05)):.2f}); / with the model it replaced: "
            f"{r['worst_paired_vs_kept']:.2f}. Swaps whose next second, from their own state, was worse than the "
            f"frozen model's by more than the margin: {r.get('paired_over_margin', 'n/a')} of {len(r['swaps'])}; "
            f"seconds in which the frozen model itself, with other planner draws, was: "
            f"{r.get('paired_spread_over_margin', 'n/a')}; in which the offline-retrained model was: "
            f"{r.get('paired_offline_over_margin', 'n/a')}."
        )
        if "worst_paired_mean_ratio" in r and r["swaps"] and "paired_draws" in r["swaps"][0]:
            k = len(r["swaps"][0]["paired_draws"]["swap"])
            lines.append(
                f"In expectation over {k} planner draws of each model from each swap's state, the worst next second "
                f"with the swapped-in model / with the frozen model: **{r['worst_paired_mean_ratio']:.2f}**; swaps "
                f"over the margin: {r['paired_mean_over_margin']} of {len(r['swaps'])}."
            )
        if "worst_paired_mean_ratio_long" in r and r["swaps"] and "paired_draws_long" in r["swaps"][0]:
            lines.append(
                f"The same over the next {float(r['paired_long_s']):g} s (a reference step's transient in it "
                f"wherever the swap fell): worst **{r['worst_paired_mean_ratio_long']:.2f}**; swaps over the margin: "
                f"{r['paired_mean_over_margin_long']} of {len(r['swaps'])}."
            )
    if r.get("deferred"):
        dfs = [float(x["deferred_s"]) for x in r["deferred"]]
        lines.append(
            f"Swaps deferred to a settled moment of the reference (`swap_settled_s` "
            f"{r.get('refit', {}).get('swap_settled_s')}): {sum(1 for x in dfs if x > 1e-9)} of {len(dfs)}, by "
            f"{max(dfs):.2f} s at most; {sum(1 for x in r['deferred'] if not x['settled'])} swapped in unsettled "
            f"after waiting every_s."
        )
    lines.append("")
    st = r.get("stretches")
    if st:
        edges = st["edges"]
        lines += [
            f"Mean error per stretch after the drift (rad); second half (t ≥ {st['half_s']:.0f} s): adaptive / "
            f"offline = {r['second_half_adaptive_vs_offline']:.2f}, adaptive vs frozen "
            f"{100 * r['second_half_adaptive_vs_frozen_reduction']:.0f} % lower.",
            "",
            "| model | "
            + " | ".join(f"{a:.0f}–{b:.0f} s" for a, b in itertools.pairwise(edges))
            + " | first half | "
            "second half |",
            "|---|" + "---|" * (len(edges) + 1),
        ]
        for role in ROLES:
            lines.append(f"| {role} | " + " | ".join(f"{v:.3f}" for v in st[role]) + f" | "
                         f"{st['first_half'][role]:.3f} | {st['second_half'][role]:.3f} |")  # fmt: skip
        lines.append("")
    lines += [
        f"| candidate | requested at (s) | answered at (s) | recent {gate_s:g} s error: candidate / current (rad) | "
        "original-set error (bound) | decision | swap at (s) | next second adaptive / frozen run (rad) | "
        "from the swap's state: swapped in / replaced / frozen / frozen, other draws / offline model (rad) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    swaps = {s["candidate"]: s for s in r["swaps"]}
    for h in r["refits"]:
        dd = h["decision"]
        sw = swaps.get(h["number"])
        at = "" if sw is None else f"{sw['t']:.2f}"
        nxt = "" if sw is None else f"{sw['next_second_adaptive']:.4f} / {sw['next_second_frozen']:.4f}"
        pr_ = (sw or {}).get("paired")
        paired = (
            ""
            if not pr_
            else " / ".join(
                f"{pr_[k]:.4f}" if k in pr_ else "–"
                for k in ("swap", "kept", "frozen", "frozen_reseeded", "offline")
            )
        )
        verdict = "accepted" if dd["accepted"] else "rejected"
        rc_ = h.get("recheck")
        if rc_:
            verdict += (f" (recheck since the request: {rc_['candidate']:.4f} / {rc_['current']:.4f}, "
                        f"{'passed' if rc_['passed'] else 'failed'})")  # fmt: skip
        if h.get("rollback"):
            pr = h.get("probation") or {}
            verdict = (f"rollback (on probation {pr.get('current', float('nan')):.4f}, before it "
                       f"{pr.get('previous', float('nan')):.4f}); {verdict}")  # fmt: skip
        lines.append(
            f"| {h['number']} | {h['t_request']:.1f} | {h['t_answer']:.1f} | {dd['candidate_recent']:.4f} / "
            f"{dd['current_recent']:.4f} | {dd['candidate_original']:.4f} ({dd['original_bound']:.4f}) | "
            f"{verdict} | {at} | {nxt} | {paired} |"
        )
    return "\n".join(lines) + "\n"
