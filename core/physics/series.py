"""Smooth functions of the squared bend angle s = φ² used by the joint's kinematics and dynamics.

Each function f(s) has an exact power series in s (built here from the Taylor series of sin and cos with exact
rational arithmetic) and a closed form in φ. Below a switch angle the series is used (no cancellation, no
singularity at φ = 0, no nudging), above it the closed form. Both branches are evaluated branch-free, so the
code is batched and differentiable; it works on numpy arrays and torch tensors alike.

Functions (the ``FUNCS`` order), with ' = d/ds:
    S  = sin φ/φ               E  = (1 − cos φ)/φ²        F  = (φ − sin φ)/φ³
    Es = E'                    Fs = F'
    Bm = M_t/m (the transverse mass term; M = B I + G q qᵀ with B = m·Bm, G = m·Gm)
    Bs = Bm'                   Gm = (M_r − M_t)/(m s)     Gs = Gm'
Bm, Bs, Gm and Gs depend on h and r: each is h²·(…) + r²·(…).
"""

from __future__ import annotations

import functools
import math
from fractions import Fraction
from typing import Any

import numpy as np
import torch

#: Number of series terms in s (through s^(N_TERMS-1), i.e. φ^(2·N_TERMS−2)).
N_TERMS = 14
#: Switch angles (rad): the series below, the closed form above. With 14 terms the series is exact to ≈1e-15
#: (float64) up to φ = 2, where the closed form still loses up to ≈1e-12 near 1 rad (its derivatives cancel as
#: 1/φ⁸…1/φ¹⁰); so the series serves the whole workspace and the closed form takes over past 2 rad.
#: Tests check both branches against the quadrature (the closed form with a forced low switch).
PHI_SWITCH = {torch.float64: 2.0, torch.float32: 2.0}
FUNCS = ("S", "E", "F", "Es", "Fs", "Bm", "Bs", "Gm", "Gs")
#: Functions of the geometry alone (their series is stored in the first slot and not scaled by h²).
GEOMETRIC = frozenset({"S", "E", "F", "Es", "Fs"})

_N = N_TERMS + 4  # extra terms, consumed by the shifts below


def _fact(n: int) -> int:
    return math.factorial(n)


def _sinc_coeffs(scale: int = 1) -> list[Fraction]:
    """sin(aφ)/(aφ) in powers of s = φ², a² = scale."""
    return [Fraction((-scale) ** k, _fact(2 * k + 1)) for k in range(_N)]


def _shift(c: list[Fraction], n: int) -> list[Fraction]:
    """Divide a series by s^n (its first n coefficients must vanish)."""
    if any(x != 0 for x in c[:n]):
        raise ArithmeticError("series not divisible")
    return c[n:] + [Fraction(0)] * n


def _deriv(c: list[Fraction]) -> list[Fraction]:
    return [c[k + 1] * (k + 1) for k in range(len(c) - 1)] + [Fraction(0)]


def _add(*terms: tuple[Fraction | int, list[Fraction]]) -> list[Fraction]:
    out = [Fraction(0)] * _N
    for w, c in terms:
        for i, x in enumerate(c):
            out[i] += Fraction(w) * x
    return out


@functools.cache
def series_coefficients() -> dict[str, tuple[list[Fraction], list[Fraction]]]:
    """Exact coefficients {name: (h² part, r² part)} in powers of s (GEOMETRIC ones: (the series, 0))."""
    zero = [Fraction(0)] * _N
    sinc = _sinc_coeffs()
    sinc2 = _sinc_coeffs(4)
    e = [Fraction((-1) ** k, _fact(2 * k + 2)) for k in range(_N)]
    f = [Fraction((-1) ** k, _fact(2 * k + 3)) for k in range(_N)]
    # N_r/φ⁵ with N_r = φ³/3 + 2φ + 2φ cos φ − 4 sin φ
    nr = [Fraction(0)] * _N
    for k in range(2, _N + 2):
        nr[k - 2] = Fraction(2 * (-1) ** k, _fact(2 * k)) - Fraction(4 * (-1) ** k, _fact(2 * k + 1))
    # A = 3/2 − 2 sin φ/φ + sin 2φ/(4φ);  Bq = 1/2 − sin 2φ/(4φ)   (sin 2φ/(4φ) = sinc2/2)
    one = [Fraction(1)] + [Fraction(0)] * (_N - 1)
    a = _add((Fraction(3, 2), one), (-2, sinc), (Fraction(1, 2), sinc2))
    bq = _add((Fraction(1, 2), one), (Fraction(-1, 2), sinc2))
    # M_t/m = h² A/s² + r² (A/(2s) + Bq/(4s));  M_r/m = h² N_r/φ⁵ + r²/12
    mt_h = _shift(a, 2)
    mt_r = _add((Fraction(1, 2), _shift(a, 1)), (Fraction(1, 4), _shift(bq, 1)))
    mr_h = nr
    mr_r = [Fraction(1, 12)] + [Fraction(0)] * (_N - 1)
    g_h = _shift(_add((1, mr_h), (-1, mt_h)), 1)
    g_r = _shift(_add((1, mr_r), (-1, mt_r)), 1)
    return {
        "S": (sinc, zero),
        "E": (e, zero),
        "F": (f, zero),
        "Es": (_deriv(e), zero),
        "Fs": (_deriv(f), zero),
        "Bm": (mt_h, mt_r),
        "Bs": (_deriv(mt_h), _deriv(mt_r)),
        "Gm": (g_h, g_r),
        "Gs": (_deriv(g_h), _deriv(g_r)),
    }


@functools.cache
def coefficient_matrix(h: float, r: float) -> np.ndarray:
    """(N_TERMS, len(FUNCS)) float64 coefficients for the given geometry, highest power first (for Horner)."""
    co = series_coefficients()
    wh = {f: (1.0 if f in GEOMETRIC else h * h) for f in FUNCS}
    mat = np.array(
        [[float(co[f][0][k]) * wh[f] + float(co[f][1][k]) * r * r for f in FUNCS] for k in range(N_TERMS)]
    )
    return np.ascontiguousarray(mat[::-1])


def _closed_form(phi: Any, h: float, r: float, xp: Any) -> list[Any]:
    """The closed forms, in FUNCS order, at bend angles ``phi`` (no zero entries)."""
    sn, c = xp.sin(phi), xp.cos(phi)
    s2, c2 = xp.sin(2 * phi), xp.cos(2 * phi)
    p2 = phi * phi
    p3 = p2 * phi
    p4 = p2 * p2
    p5 = p4 * phi
    p6 = p5 * phi
    inv2p = 0.5 / phi
    big_s = sn / phi
    e = (1 - c) / p2
    e_p = sn / p2 - 2 * (1 - c) / p3
    f = (phi - sn) / p3
    f_p = (1 - c) / p3 - 3 * (phi - sn) / p4
    nr = p3 / 3 + 2 * phi + 2 * phi * c - 4 * sn
    nr_p = p2 + 2 - 2 * c - 2 * phi * sn
    hh, rr = h * h, r * r
    mr = hh * nr / p5 + rr / 12
    mr_p = hh * (nr_p / p5 - 5 * nr / p6)
    a = 1.5 - 2 * big_s + s2 / (4 * phi)
    a_p = -2 * (phi * c - sn) / p2 + (2 * phi * c2 - s2) / (4 * p2)
    bq = 0.5 - s2 / (4 * phi)
    bq_p = -(2 * phi * c2 - s2) / (4 * p2)
    mt = hh * a / p4 + (rr / 2) * a / p2 + (rr / 4) * bq / p2
    mt_p = (
        hh * (a_p / p4 - 4 * a / p5)
        + (rr / 2) * (a_p / p2 - 2 * a / p3)
        + (rr / 4) * (bq_p / p2 - 2 * bq / p3)
    )
    g = (mr - mt) / p2
    g_p = (mr_p - mt_p) / p2 - 2 * (mr - mt) / p3
    return [big_s, e, f, e_p * inv2p, f_p * inv2p, mt, mt_p * inv2p, g, g_p * inv2p]


def smooth_functions(s: Any, h: float, r: float, phi_switch: float | None = None) -> Any:
    """All FUNCS at squared bend angles ``s`` (any shape, numpy or torch): returns shape ``s.shape + (9,)``.

    ``phi_switch`` overrides the dtype's default switch angle (tests use it to compare the branches).
    """
    is_torch = isinstance(s, torch.Tensor)
    xp: Any = torch if is_torch else np
    if phi_switch is None:
        phi_switch = PHI_SWITCH[s.dtype] if is_torch else PHI_SWITCH[torch.float64]
    s_sw = phi_switch * phi_switch
    coef_np = coefficient_matrix(float(h), float(r))
    coef: Any = torch.as_tensor(coef_np, dtype=s.dtype, device=s.device) if is_torch else coef_np
    se = s[..., None]
    acc = coef[0] + 0 * se
    for k in range(1, N_TERMS):
        acc = acc * se + coef[k]
    phi = xp.sqrt(s.clip(min=s_sw))
    closed = xp.stack(_closed_form(phi, h, r, xp), -1)
    return xp.where(se < s_sw, acc, closed)
