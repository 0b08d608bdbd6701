"""Excitation signals and references: seeded, composable, evaluated on any time grid.

A signal is described by a JSON-able spec (``{"kind": ..., ...}``) and built with :func:`make_signal` (spec,
duration, seed). Calling it on times ``t: (N,)`` s gives values ``(N, channels)`` (kPa for pressure commands).
Kinds and their options (defaults in brackets):

- ``square``: random square wave per channel; levels uniform in [low 8, high 400], hold times uniform in
  [hold_min 0.1, hold_max 1.0] s, each channel switching independently (``sync`` [false]: all channels switch together).
  The paper's excitation (section 2.1). ``start`` [null]: the level before the first switch, drawn if null.
  ``extreme_prob`` [0]: the probability that a level is ``low`` or ``high`` instead (more steady-state extremes).
- ``steps``: ``times`` (s) and ``values`` (one row of ``channels`` numbers per time; the first holds from t = 0).
- ``sine``: offset [204] + amplitude [150] · sin(2π frequency [0.25] t + phase [0]); per-channel lists allowed.
- ``ramp``: from ``start`` to ``end`` over [t0, t1], held outside.
- ``triangle``: between low [8] and high [400] with ``period`` [4] s and ``phase`` [0] (fraction of a period).
- ``constant``: ``value``.
- ``sum``: the sum of ``parts``; ``sequence``: ``parts`` one after another, each with its ``duration``.
Every spec may carry ``channels`` [4] and ``clip`` [[8, 400]] (null: no clipping; the default clip is the safe
command range).

Bounds (checked before anything is built, so that a spec that is accepted can always be stored and served):
``sum`` / ``sequence`` nest at most :data:`MAX_DEPTH` levels, a spec has at most :data:`MAX_NODES` signals in all
and its JSON at most :data:`MAX_JSON_DEPTH` levels of objects and lists; numbers are finite; a kind takes only its
own fields; ``hold_min`` >= 1 ms; ``channels`` <= 64; ``steps`` and sequence parts are bounded in size and length
(:data:`MAX_STEPS_ROWS`, :data:`MAX_DURATION_S`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.state import P_MAX, P_MIN

SQUARE_DEFAULTS: dict[str, Any] = {
    "low": P_MIN,
    "high": P_MAX,
    "hold_min": 0.1,
    "hold_max": 1.0,
    "sync": False,
    "extreme_prob": 0.0,
}
KINDS = ("square", "steps", "sine", "ramp", "triangle", "constant", "sum", "sequence")
#: Most levels of ``sum`` / ``sequence`` nesting (a plain signal is level 1).
MAX_DEPTH = 8
#: Most signals (nodes) in one spec, all levels together.
MAX_NODES = 256
#: Most nested JSON objects / lists in one spec (each signal level takes two: its object and its ``parts``).
MAX_JSON_DEPTH = 2 * MAX_DEPTH + 4
#: Most rows of a ``steps`` signal.
MAX_STEPS_ROWS = 100_000
#: Longest duration of a signal or a sequence part (s).
MAX_DURATION_S = 36_000.0
MAX_CHANNELS = 64
#: Shortest square-wave hold (s): the simulation's own step.
MIN_HOLD_S = 1e-3
#: Most square-wave switches per channel (duration / hold_min).
MAX_SWITCHES = 4e6
_COMMON = {"kind", "channels", "clip", "duration"}
FIELDS: dict[str, set[str]] = {
    "square": set(SQUARE_DEFAULTS) | {"start"},
    "steps": {"times", "values"},
    "sine": {"offset", "amplitude", "frequency", "phase"},
    "ramp": {"start", "end", "t0", "t1"},
    "triangle": {"low", "high", "period", "phase"},
    "constant": {"value"},
    "sum": {"parts"},
    "sequence": {"parts"},
}


class SignalError(ValueError):
    """A bad signal spec; the message names the field."""


@dataclass
class Signal:
    """A built signal: ``signal(t)`` → (N, channels). ``spec`` is the full spec (defaults filled), ``seed`` its seed."""

    spec: dict[str, Any]
    seed: int
    channels: int
    fn: Callable[[np.ndarray], np.ndarray] = field(repr=False)

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        out = self.fn(tt)
        clip = self.spec.get("clip", [P_MIN, P_MAX])
        if clip is not None:
            out = np.clip(out, clip[0], clip[1])
        return out

    def describe(self) -> dict[str, Any]:
        return {"spec": self.spec, "seed": self.seed}


def check_spec(spec: Any) -> None:
    """Reject a spec that nests too deep, is too large or holds a non-finite number (SignalError naming the field).

    Iterative (never recursion), so an arbitrarily deep input is refused cheaply rather than crashing anything.
    """
    # (value, JSON depth, signal level, path, whether value is a signal spec)
    stack: list[tuple[Any, int, int, str, bool]] = [(spec, 1, 1, "signal", True)]
    nodes = 0
    while stack:
        value, depth, level, path, is_signal = stack.pop()
        if depth > MAX_JSON_DEPTH:
            raise SignalError(f"{path}: nested deeper than {MAX_JSON_DEPTH} levels")
        if isinstance(value, dict):
            if is_signal:
                nodes += 1
                if nodes > MAX_NODES:
                    raise SignalError(f"signal: more than {MAX_NODES} signals in one spec")
                if level > MAX_DEPTH:
                    raise SignalError(f"{path}: sum / sequence nested deeper than {MAX_DEPTH} levels")
            for k, v in value.items():
                if not isinstance(k, str):
                    raise SignalError(f"{path}: keys must be strings")
                if is_signal and k == "parts" and isinstance(v, list | tuple):
                    if len(v) > MAX_NODES:
                        raise SignalError(f"{path}.parts: at most {MAX_NODES} parts")
                    for i, p in enumerate(v):
                        stack.append((p, depth + 2, level + 1, f"{path}.parts[{i}]", True))
                else:
                    stack.append((v, depth + 1, level, f"{path}.{k}", False))
        elif isinstance(value, list | tuple):
            if len(value) > MAX_STEPS_ROWS:
                raise SignalError(f"{path}: at most {MAX_STEPS_ROWS} entries")
            for i, v in enumerate(value):
                stack.append((v, depth + 1, level, f"{path}[{i}]", False))
        elif isinstance(value, float) and not math.isfinite(value):
            raise SignalError(f"{path}: numbers must be finite")
        elif value is not None and not isinstance(value, bool | int | float | str):
            raise SignalError(f"{path}: expected JSON values")


def _vec(spec: dict[str, Any], key: str, default: Any, channels: int) -> np.ndarray:
    val = spec.get(key, default)
    arr = np.broadcast_to(np.asarray(val, dtype=np.float64), (channels,)) if np.ndim(val) <= 1 else None
    if arr is None or not np.all(np.isfinite(arr)):
        raise SignalError(f"signal.{key}: expected a number or {channels} numbers")
    if np.ndim(val) == 1 and len(val) != channels:
        raise SignalError(f"signal.{key}: expected {channels} values, got {len(val)}")
    return np.array(arr)


def _square(spec: dict[str, Any], duration: float, rng: np.random.Generator, ch: int) -> Callable:
    low, high = float(spec["low"]), float(spec["high"])
    hmin, hmax = float(spec["hold_min"]), float(spec["hold_max"])
    if not (low <= high):
        raise SignalError("signal.low: must be <= high")
    if not (MIN_HOLD_S <= hmin <= hmax):
        raise SignalError(f"signal.hold_min: need {MIN_HOLD_S:g} s <= hold_min <= hold_max")
    if duration / hmin > MAX_SWITCHES:
        raise SignalError(f"signal.hold_min: duration / hold_min must be at most {MAX_SWITCHES:g} switches")
    n_ch = 1 if spec.get("sync") else ch
    switch_times: list[np.ndarray] = []
    levels: list[np.ndarray] = []
    start = spec.get("start")
    for c in range(n_ch):
        n = int(np.ceil(duration / hmin)) + 2
        holds = rng.uniform(hmin, hmax, n)
        times = np.concatenate([[0.0], np.cumsum(holds)])
        times = times[: int(np.searchsorted(times, duration, side="right")) + 1]
        lv = rng.uniform(low, high, len(times))
        ext = rng.uniform(0, 1, len(times)) < float(spec["extreme_prob"])
        lv = np.where(ext, np.where(rng.uniform(0, 1, len(times)) < 0.5, low, high), lv)
        if start is not None:
            lv[0] = np.broadcast_to(np.asarray(start, dtype=float), (ch,))[c]
        switch_times.append(times)
        levels.append(lv)

    def fn(t: np.ndarray) -> np.ndarray:
        cols = []
        for c in range(ch):
            k = min(c, n_ch - 1)
            idx = np.clip(np.searchsorted(switch_times[k], t, side="right") - 1, 0, len(levels[k]) - 1)
            cols.append(levels[k][idx])
        return np.stack(cols, -1)

    return fn


def _build(spec: dict[str, Any], duration: float, rng: np.random.Generator, ch: int) -> tuple[Callable, dict]:
    if not isinstance(spec, dict):
        raise SignalError("signal: expected an object")
    kind = spec.get("kind", "square")
    if kind not in KINDS:
        raise SignalError(f"signal.kind: unknown kind {kind!r} (one of {', '.join(KINDS)})")
    full = dict(spec)
    full["kind"] = kind
    unknown = set(full) - FIELDS[kind] - _COMMON
    if unknown:
        raise SignalError(f"signal.{sorted(unknown)[0]}: unknown field for kind {kind!r}")
    if not (0 < duration <= MAX_DURATION_S):
        raise SignalError(f"signal.duration: must be in (0, {MAX_DURATION_S:g}] s")
    if kind == "square":
        full = {**SQUARE_DEFAULTS, **full}
        return _square(full, duration, rng, ch), full
    if kind == "constant":
        val = _vec(full, "value", (P_MIN + P_MAX) / 2, ch)
        return (lambda t: np.broadcast_to(val, (len(t), ch)).copy()), full
    if kind == "steps":
        times = np.asarray(full.get("times", [0.0]), dtype=float)
        values = np.asarray(full.get("values", [[P_MIN] * ch]), dtype=float)
        if values.ndim != 2 or values.shape != (len(times), ch):
            raise SignalError(f"signal.values: expected {len(times)} rows of {ch} numbers")
        if not np.all(np.isfinite(values)) or not np.all(np.diff(times) > 0):
            raise SignalError("signal.times: must be increasing, values finite")

        def steps(t: np.ndarray) -> np.ndarray:
            return values[np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1)]

        return steps, full
    if kind == "sine":
        off = _vec(full, "offset", 204.0, ch)
        amp = _vec(full, "amplitude", 150.0, ch)
        fr = _vec(full, "frequency", 0.25, ch)
        ph = _vec(full, "phase", 0.0, ch)
        return (lambda t: off + amp * np.sin(2 * np.pi * fr * t[:, None] + ph)), full
    if kind == "ramp":
        a = _vec(full, "start", P_MIN, ch)
        b = _vec(full, "end", P_MAX, ch)
        t0, t1 = float(full.get("t0", 0.0)), float(full.get("t1", duration))
        if not t1 > t0:
            raise SignalError("signal.t1: must be > t0")
        return (lambda t: a + (b - a) * np.clip((t[:, None] - t0) / (t1 - t0), 0, 1)), full
    if kind == "triangle":
        lo = _vec(full, "low", P_MIN, ch)
        hi = _vec(full, "high", P_MAX, ch)
        period = float(full.get("period", 4.0))
        ph = _vec(full, "phase", 0.0, ch)
        if not period > 0:
            raise SignalError("signal.period: must be > 0")

        def tri(t: np.ndarray) -> np.ndarray:
            frac = (t[:, None] / period + ph) % 1.0
            return lo + (hi - lo) * (1 - np.abs(2 * frac - 1))

        return tri, full
    parts = full.get("parts")
    if not isinstance(parts, list) or not parts:
        raise SignalError(f"signal.parts: {kind} needs a non-empty list of specs")
    built = []
    for p in parts:
        sub = dict(p)
        sub.setdefault("clip", None)
        try:
            dur = float(sub.get("duration", duration)) if kind == "sequence" else duration
        except (TypeError, ValueError):
            raise SignalError("signal.parts.duration: expected a number of seconds") from None
        fn, sp = _build(sub, dur, rng, ch)
        built.append((fn, sp, dur))
    full["parts"] = [b[1] for b in built]
    if kind == "sum":
        return (lambda t: sum(fn(t) for fn, _, _ in built)), full
    starts = np.cumsum([0.0] + [b[2] for b in built[:-1]])

    def seq(t: np.ndarray) -> np.ndarray:
        idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(built) - 1)
        out = np.empty((len(t), ch))
        for i, (fn, _, _) in enumerate(built):
            m = idx == i
            if m.any():
                out[m] = fn(t[m] - starts[i])
        return out

    return seq, full


def make_signal(
    spec: dict[str, Any] | None, duration_s: float, seed: int, *, channels: int | None = None
) -> Signal:
    """Build a signal over [0, duration_s] from ``spec`` (None: the default random square wave) and ``seed``."""
    check_spec(spec)
    spec = dict(spec) if spec is not None else {"kind": "square"}
    raw_ch = channels if channels is not None else spec.get("channels", 4)
    if isinstance(raw_ch, bool) or not isinstance(raw_ch, int) or not 1 <= raw_ch <= MAX_CHANNELS:
        raise SignalError(f"signal.channels: must be an integer in 1..{MAX_CHANNELS}")
    ch = raw_ch
    clip = spec.get("clip", [P_MIN, P_MAX])
    if clip is not None and (
        not isinstance(clip, list | tuple)
        or len(clip) != 2
        or not all(isinstance(c, int | float) and not isinstance(c, bool) for c in clip)
        or not clip[0] <= clip[1]
    ):
        raise SignalError("signal.clip: expected [low, high]")
    rng = np.random.default_rng(seed)
    fn, full = _build(spec, float(duration_s), rng, ch)
    full["channels"] = ch
    full["clip"] = clip
    return Signal(full, int(seed), ch, fn)


def square_wave(duration_s: float, seed: int, **options: Any) -> Signal:
    """Random square waves per chamber (see the module docstring for the options)."""
    return make_signal({"kind": "square", **options}, duration_s, seed)


def steps(times: list[float], values: list[list[float]], **options: Any) -> Signal:
    """Piecewise-constant steps (no randomness)."""
    return make_signal({"kind": "steps", "times": times, "values": values, **options}, times[-1], 0)
