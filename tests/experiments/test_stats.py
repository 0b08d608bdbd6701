"""95 % intervals over a few runs (core.experiments.stats): never below zero for a non-negative statistic, none when
n < 3, seeded and reproducible, and about as wide as they must be to cover."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.experiments.batch import aggregate
from core.experiments.fanout import _finite, aggregate_markdown, aggregate_rows
from core.experiments.stats import (
    MIN_N,
    TOO_FEW,
    bootstrap_mean_interval,
    expanded_tail,
    summarize,
    t95,
)


def test_the_issue_case_two_runs_get_no_interval_and_say_why() -> None:
    # issue 16, 8b: mean error 0.82 over n = 2 gave the t-interval [−1.45, 3.09]
    for nonneg in (None, True, False):
        s = summarize([0.0, 1.64], nonnegative=nonneg)
        assert s["n"] == 2 and math.isclose(s["mean"], 0.82) and math.isfinite(s["std"])
        assert all(math.isnan(x) for x in s["ci95"]) and s["ci_method"] is None and s["ci_note"] == TOO_FEW
    assert MIN_N == 3 and "n < 3" in TOO_FEW
    # strict JSON: the missing bounds are null, the note is there
    s = json.loads(json.dumps(_finite(summarize([0.5]))))
    assert s["ci95"] == [None, None] and s["std"] is None and s["ci_note"] == TOO_FEW
    assert summarize([])["n"] == 0 and summarize([float("nan"), None, "x", True])["n"] == 0


def test_a_non_negative_statistic_never_gets_a_negative_bound() -> None:
    vals = [0.05, 0.1, 2.5]  # skewed, as error magnitudes over a few robots are
    mean, std = float(np.mean(vals)), float(np.std(vals, ddof=1))
    assert mean - t95(2) * std / math.sqrt(3) < 0  # what the t-interval said
    s = summarize(vals)
    assert s["ci_method"] == "bootstrap" and s["ci_note"] is None
    lo, hi = s["ci95"]
    # n = 3: the expanded tail (≈7e-8) puts the bounds at the extreme resample means, the smallest and largest value
    assert expanded_tail(3) < 1e-6
    assert lo == pytest.approx(min(vals), rel=1e-12) and hi == pytest.approx(max(vals), rel=1e-12)
    assert s["ci_seed"] == 0 and s["ci_resamples"] == 10_000


@given(st.lists(st.floats(0.0, 1e3, allow_nan=False), min_size=3, max_size=30), st.integers(0, 2**31 - 1))
@settings(max_examples=60, deadline=None)
def test_bootstrap_bounds_lie_within_the_values_and_are_seeded(values: list[float], seed: int) -> None:
    s = summarize(values, seed=seed, resamples=500)
    lo, hi = s["ci95"]
    assert s["ci_method"] == "bootstrap"
    assert 0.0 <= min(values) <= lo <= hi <= max(values)
    assert min(values) - 1e-9 <= s["mean"] <= max(values) + 1e-9
    again = summarize(values, seed=seed, resamples=500)
    assert again == s  # the same seed, the same interval
    assert s["ci_seed"] == seed


def test_signed_statistics_keep_the_student_t_interval() -> None:
    s = summarize([0.5, 0.75, 0.5], nonnegative=False)
    # mean 0.583333, std 0.144338, half-width t_{0.975,2} · std/√3 = 0.358583
    assert s["ci_method"] == "t" and math.isclose(s["ci95"][1] - s["mean"], 0.3585834, rel_tol=1e-5)
    assert math.isclose(s["mean"] - s["ci95"][0], 0.3585834, rel_tol=1e-5)
    inferred = summarize([-0.2, 0.1, 0.4])  # a negative value: a signed statistic
    assert inferred["ci_method"] == "t" and inferred["ci95"][0] < -0.2
    with pytest.raises(ValueError, match="values"):
        summarize([-0.2, 0.1, 0.4], nonnegative=True)


def test_bad_arguments_name_what_is_wrong() -> None:
    with pytest.raises(ValueError, match="values"):
        bootstrap_mean_interval([1.0])
    with pytest.raises(ValueError, match="values"):
        bootstrap_mean_interval([1.0, math.inf])
    with pytest.raises(ValueError, match="resamples"):
        bootstrap_mean_interval([1.0, 2.0], resamples=10)
    with pytest.raises(ValueError, match="df"):
        t95(0)
    with pytest.raises(ValueError, match="n"):
        expanded_tail(1)


def test_expanded_tail_widens_small_samples_and_tends_to_two_and_a_half_percent() -> None:
    tails = [expanded_tail(n) for n in (3, 5, 10, 30, 1000)]
    assert tails == sorted(tails)
    assert math.isclose(expanded_tail(10), 0.0086, abs_tol=2e-4)
    assert 0.024 < expanded_tail(1000) <= 0.025


def test_bootstrap_interval_covers_the_true_mean_about_95_percent_of_the_time() -> None:
    # 400 seeded samples of n = 8 error magnitudes (log-normal, mean exp(σ²/2)): bounded by work, deterministic
    rng = np.random.default_rng(20261217)
    sigma = 0.6
    true_mean = math.exp(sigma**2 / 2)
    hits = 0
    for k in range(400):
        x = rng.lognormal(0.0, sigma, 8)
        lo, hi = bootstrap_mean_interval(x, seed=k, resamples=1000)
        assert lo >= 0
        hits += lo <= true_mean <= hi
    assert 0.86 <= hits / 400 <= 0.99, hits


def test_batch_and_fanout_aggregates_use_it() -> None:
    rows = [{"g": "a", "itae": v} for v in (0.1, 0.3, 2.0, 0.2)] + [
        {"g": "b", "itae": 1.0},
        {"g": "b", "itae": 3.0},
    ]
    table = {r["g"]: r["itae"] for r in aggregate(rows, ["g"], ["itae"])}
    assert table["a"]["ci_method"] == "bootstrap" and table["a"]["ci95"][0] >= 0.1
    assert table["b"]["ci_note"] == TOO_FEW
    combos = [
        {"seed": s, "instance_seed": None, "dir": f"seed-{s}", "total_s": 1.0,
         "experiments": {"rig_surrogate": {"mean_error": a, "median_error": a, "itae": a},
                         "rig_combined": {"mean_error": b, "median_error": b, "itae": b}}}
        for s, (a, b) in enumerate([(0.9, 0.1), (0.8, 0.85)])
    ]  # fmt: skip
    agg = aggregate_rows(combos)
    assert agg["experiments"]["rig_combined"]["mean_error"]["ci_note"] == TOO_FEW
    assert agg["improvement"]["itae"]["ci_note"] == TOO_FEW
    three = aggregate_rows([*combos, {**combos[0], "seed": 2}])
    assert three["experiments"]["rig_combined"]["itae"]["ci_method"] == "bootstrap"
    assert three["improvement"]["itae"]["ci_method"] == "t"  # a signed statistic
    md = aggregate_markdown(
        {"n": 2, "preset": "smoke", "seeds": [0, 1], "instances": [None], "combinations": combos, **agg}
    )
    assert f"| rig_combined | itae | 2 | 0.475 | 0.5303 | {TOO_FEW} |" in md
