"""References: steps, random steps, sines, ramps; constant and previewed goals; specs."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from core.experiments.references import (
    RampReference,
    SineReference,
    StepReference,
    make_reference,
    random_steps,
)


def test_steps_hold_each_target_and_mark_segments() -> None:
    ref = StepReference([[0.1, 0.2], [-0.3, 0.4]], hold_s=2.0)
    assert ref.duration == 4.0
    assert ref.segments().tolist() == [0.0, 2.0]
    q = ref.angles(np.array([0.0, 1.99, 2.0, 3.9, 10.0]))
    assert q.tolist() == [[0.1, 0.2], [0.1, 0.2], [-0.3, 0.4], [-0.3, 0.4], [-0.3, 0.4]]


def test_random_steps_are_seeded_bounded_and_jump() -> None:
    a, b = random_steps(10, 1.0, seed=5, bound=0.8), random_steps(10, 1.0, seed=5, bound=0.8)
    assert np.array_equal(a.targets, b.targets)
    assert not np.array_equal(a.targets, random_steps(10, 1.0, seed=6, bound=0.8).targets)
    assert np.all(np.abs(a.targets) <= 0.8)
    assert np.all(np.linalg.norm(np.diff(a.targets, axis=0), axis=1) >= 0.3)


def test_sine_velocity_is_its_derivative() -> None:
    ref = SineReference((0.5, 0.3), (0.2, 0.5), 10.0, phase=(0.0, 1.0))
    t = np.linspace(0, 10, 101)
    h = 1e-6
    num = (ref.angles(t + h) - ref.angles(t - h)) / (2 * h)
    assert np.allclose(ref.velocities(t), num, atol=1e-5)


def test_ramp_is_a_continuous_triangle_within_its_amplitude() -> None:
    ref = RampReference((0.6, 0.4), (8.0, 4.0), 16.0)
    t = np.linspace(0, 16, 16001)
    q = ref.angles(t)
    assert np.allclose(q[0], 0.0)
    assert np.all(np.abs(q) <= np.array([0.6, 0.4]) + 1e-12)
    assert np.max(np.abs(np.diff(q, axis=0))) < 1e-3  # no jumps
    assert q[:, 0].max() == pytest.approx(0.6, abs=1e-3) and q[:, 0].min() == pytest.approx(-0.6, abs=1e-3)


def test_constant_goal_and_previewed_goal() -> None:
    ref = SineReference((0.5, 0.5), (0.25, 0.25), 8.0)
    g = ref.goal(1.0, horizon=5, dt=0.02)
    assert g.shape == (8,) and np.allclose(g[6:], ref.angles(np.array([1.0]))[0]) and np.all(g[:6] == 0)
    gp = ref.goal(1.0, horizon=5, dt=0.02, preview=True)
    assert gp.shape == (5, 8)
    ts = 1.0 + 0.02 * np.arange(1, 6)
    assert np.allclose(gp[:, 6:], ref.angles(ts)) and np.allclose(gp[:, 4:6], ref.velocities(ts))


def test_specs_build_references_and_reject_bad_input() -> None:
    r = make_reference({"kind": "steps", "targets": [[0.1, 0.2]], "hold_s": 3})
    assert isinstance(r, StepReference) and r.duration == 3.0
    r = make_reference({"kind": "random_steps", "n": 3, "seed": 1})
    assert isinstance(r, StepReference) and len(r.targets) == 3
    assert isinstance(make_reference({"kind": "sine"}), SineReference)
    assert isinstance(make_reference({"kind": "ramp", "duration": 5}), RampReference)
    with pytest.raises(ValidationError):
        make_reference({"kind": "steps", "targets": []})
    with pytest.raises(ValidationError):
        make_reference({"kind": "wiggle"})
    with pytest.raises(ValidationError):
        make_reference({"kind": "steps", "targets": [[9.0, 0.0]]})
