"""Smooth curves the motion generators are made of: C2 blends, quintic Hermite paths and
truncated Fourier series through key points.

Every coordinate of a generated motion must be C2 in time (positions, velocities and
accelerations continuous), since the spacetime optimiser differentiates it twice. The three
building blocks here are C2 by construction: the quintic smootherstep ``6u^5 - 15u^4 + 10u^3``
(first and second derivatives zero at both ends), piecewise quintics matching value, velocity
and acceleration at every knot, and periodic curves truncated to a few harmonics.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
from scipy.interpolate import CubicSpline

from ddid_jax.errors import InputError

STRIDE_SAMPLES = 128
"""Samples per period on which a periodic curve is fitted (:func:`periodic_curve`)."""


def smootherstep(u):
    """Quintic smootherstep ``6u^5 - 15u^4 + 10u^3`` of ``u`` clipped to [0, 1] (C2)."""
    u = np.clip(np.asarray(u, float), 0.0, 1.0)
    return u * u * u * (u * (6.0 * u - 15.0) + 10.0)


def hermite_path(knots: Sequence[tuple[float, float, float, float]]) -> Callable[[np.ndarray], np.ndarray]:
    """C2 piecewise-quintic curve through ``(time, value, velocity, acceleration)`` knots.

    Between consecutive knots the unique quintic matching both ends; before the first knot and
    after the last the curve continues as the quadratic of that knot (constant when velocity and
    acceleration are zero)."""
    k = np.asarray(knots, float)
    if k.ndim != 2 or k.shape[1] != 4 or k.shape[0] < 1 or np.any(np.diff(k[:, 0]) <= 0):
        raise InputError("hermite_path: knots must be (time, value, velocity, acceleration) with increasing times")
    coefs = []
    for (t0, p0, v0, a0), (t1, p1, v1, a1) in zip(k[:-1], k[1:]):
        h = t1 - t0
        # quintic in s = (t - t0): c0..c5 with c0=p0, c1=v0, c2=a0/2
        A = np.array([[h**3, h**4, h**5], [3 * h**2, 4 * h**3, 5 * h**4], [6 * h, 12 * h**2, 20 * h**3]])
        b = np.array([p1 - p0 - v0 * h - 0.5 * a0 * h * h, v1 - v0 - a0 * h, a1 - a0])
        c3, c4, c5 = np.linalg.solve(A, b)
        coefs.append((t0, np.array([p0, v0, 0.5 * a0, c3, c4, c5])))

    def f(t):
        t = np.asarray(t, float)
        out = np.empty_like(t)
        t0, p0, v0, a0 = k[0]
        m = t <= t0
        out[m] = p0 + v0 * (t[m] - t0) + 0.5 * a0 * (t[m] - t0) ** 2
        for i, (ta, c) in enumerate(coefs):
            tb = k[i + 1, 0]
            m = (t > ta) & (t <= tb)
            s = t[m] - ta
            out[m] = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))))
        t1, p1, v1, a1 = k[-1]
        m = t > t1
        out[m] = p1 + v1 * (t[m] - t1) + 0.5 * a1 * (t[m] - t1) ** 2
        return out

    return f


def periodic_curve(points: tuple[tuple[float, float], ...] | np.ndarray, harmonics: int, scale: float = 1.0):
    """A smooth 1-periodic function of the phase through ``(percent, value)`` key points (a
    periodic cubic spline sampled at :data:`STRIDE_SAMPLES` points, truncated to ``harmonics``
    harmonics), or through ``STRIDE_SAMPLES`` samples over one period; ``scale`` multiplies its
    deviation from the mean (the swing amplitude)."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim == 2 and pts.shape[1] == 2:
        spline = CubicSpline(pts[:, 0] / 100.0, pts[:, 1], bc_type="periodic")
        samples = spline(np.arange(STRIDE_SAMPLES) / STRIDE_SAMPLES)
    else:
        samples = pts  # already STRIDE_SAMPLES samples over one stride
    coef = np.fft.rfft(samples) / samples.size
    coef[harmonics + 1 :] = 0.0
    coef[1:] *= scale

    def curve(phase: np.ndarray) -> np.ndarray:
        k = np.arange(harmonics + 1)
        arg = 2.0 * np.pi * np.outer(np.asarray(phase, float), k)
        w = np.where(k == 0, 1.0, 2.0)
        c = coef[: harmonics + 1]
        return (np.cos(arg) * (w * c.real) - np.sin(arg) * (w * c.imag)).sum(1)

    return curve


__all__ = ["STRIDE_SAMPLES", "hermite_path", "periodic_curve", "smootherstep"]
