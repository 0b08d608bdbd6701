"""95 % intervals of a mean over a few runs: a bootstrap for non-negative statistics, Student t for signed ones.

Errors, ITAE and times are never negative, yet a t-interval over two or three runs easily reaches below zero
(mean error 0.82 rad, t-interval [−1.45, 3.09] over n = 2): it says nothing. :func:`summarize` therefore gives

- ``nonnegative`` statistics an **expanded percentile bootstrap** interval of the mean (Hesterberg 2015): the
  percentile interval of ``resamples`` bootstrap means, its tail probability widened from 2.5 % to
  Φ(−√(n/(n−1)) · t_{0.975, n−1}) so that it covers about as often as a t-interval does at small n. Its bounds are
  means of the data, so they lie inside [min, max] of the values (never below zero); with n = 3 it spans the
  whole range of the values, with n = 10 its tails are 0.86 %, towards 2.5 % as n grows;
- signed statistics (an improvement 1 − combined/surrogate) the Student t interval mean ∓ t_{0.975, n−1}·s/√n;
- **no interval when n < 3** (:data:`MIN_N`): ``ci95`` is ``[nan, nan]`` (``null`` in JSON) and ``ci_note`` says
  why (:data:`TOO_FEW`).

The bootstrap draws are seeded (``seed``, default 0) and the seed and the number of resamples are recorded in the
result, so an interval is reproducible from its record. Pure Python and numpy; no engine, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

#: The fewest finite values an interval is given for.
MIN_N = 3
#: ``ci_note`` when there are fewer than :data:`MIN_N` values.
TOO_FEW = f"n < {MIN_N}: too few values for a 95 % interval"
#: Bootstrap resamples by default.
RESAMPLES = 10_000

#: Two-sided 95 % Student t quantiles t_{0.975, df} for df = 1..30 (beyond: 1.96).
_T95 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
    2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip


def t95(df: int) -> float:
    """t_{0.975, df} (df ≥ 1)."""
    if df < 1:
        raise ValueError("df: must be >= 1")
    return _T95[df - 1] if df <= len(_T95) else 1.96


def expanded_tail(n: int) -> float:
    """The one-sided tail probability of the expanded percentile bootstrap for n values (n ≥ 2):
    Φ(−√(n/(n−1)) · t_{0.975, n−1}); 0.025 as n → ∞."""
    if n < 2:
        raise ValueError("n: must be >= 2")
    z = math.sqrt(n / (n - 1)) * t95(n - 1)
    return 0.5 * math.erfc(z / math.sqrt(2.0))


def bootstrap_mean_interval(
    values: Iterable[float], *, seed: int = 0, resamples: int = RESAMPLES
) -> tuple[float, float]:
    """The expanded percentile bootstrap 95 % interval of the mean of ``values`` (n ≥ 2, finite), from
    ``resamples`` resamples drawn with ``numpy.random.default_rng(seed)``."""
    x = np.asarray(list(values), dtype=np.float64)
    n = len(x)
    if n < 2:
        raise ValueError("values: need at least 2 for a bootstrap")
    if not np.all(np.isfinite(x)):
        raise ValueError("values: must be finite")
    if resamples < 100:
        raise ValueError("resamples: must be >= 100")
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, n, size=(resamples, n))].mean(axis=1)
    tail = expanded_tail(n)
    # a resample mean of equal values may round an ulp past them: clip to the values' range
    lo, hi = np.clip(np.quantile(means, [tail, 1.0 - tail]), x.min(), x.max())
    return float(lo), float(hi)


def summarize(
    values: Iterable[Any],
    *,
    nonnegative: bool | None = None,
    seed: int = 0,
    resamples: int = RESAMPLES,
) -> dict[str, Any]:
    """n, mean, std (ddof 1) and ci95 of the finite numbers among ``values`` (others are left out; n counts the
    ones used), with ``ci_method`` ("bootstrap", "t" or None) and ``ci_note`` (None, or why there is no
    interval). ``nonnegative``: True — a non-negative statistic (bootstrap; a negative value is an error);
    False — a signed one (t); None — non-negative when every value is ≥ 0. n < 3: std as usual (NaN for
    n ≤ 1), interval [NaN, NaN] and ``ci_note`` = :data:`TOO_FEW`. A bootstrap records ``ci_seed`` and
    ``ci_resamples``."""
    vals = [float(v) for v in values if isinstance(v, int | float) and not isinstance(v, bool)]
    vals = [v for v in vals if math.isfinite(v)]
    n = len(vals)
    mean = sum(vals) / n if n else math.nan
    std = math.sqrt(sum((v - mean) ** 2 for v in vals) / (n - 1)) if n > 1 else math.nan
    out: dict[str, Any] = {"n": n, "mean": mean, "std": std}
    if nonnegative is None:
        nonnegative = all(v >= 0 for v in vals)
    elif nonnegative and any(v < 0 for v in vals):
        raise ValueError(f"values: a non-negative statistic has a negative value ({min(vals)})")
    if n < MIN_N:
        return {**out, "ci95": [math.nan, math.nan], "ci_method": None, "ci_note": TOO_FEW}
    if nonnegative:
        lo, hi = bootstrap_mean_interval(vals, seed=seed, resamples=resamples)
        return {
            **out,
            "ci95": [lo, hi],
            "ci_method": "bootstrap",
            "ci_note": None,
            "ci_seed": int(seed),
            "ci_resamples": int(resamples),
        }
    half = t95(n - 1) * std / math.sqrt(n)
    return {**out, "ci95": [mean - half, mean + half], "ci_method": "t", "ci_note": None}
