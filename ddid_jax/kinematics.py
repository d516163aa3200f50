"""Signal processing of generalized coordinates: (T, C) arrays, one column per coordinate.

* :func:`lowpass_filtfilt` reproduces what OpenSim's ``InverseDynamicsTool`` does to the
  coordinates before inverse dynamics (``Storage::pad`` + ``Storage::lowpassIIR``).
* :func:`butterworth_filtfilt` is a generic zero-lag Butterworth filter (scipy).
* :func:`finite_differences` is the paper's scheme, :func:`spline_derivatives` the
  interpolating quintic spline that OpenSim's ID tool differentiates; :func:`derivatives`
  selects one of them.
* :func:`resample_uniform` puts non-uniform or high-rate kinematics on a uniform grid.
* :func:`true_runs` gives the contiguous runs of a per-frame mask (contact bouts, gaps).

All functions are numpy/scipy, run on the host, and validate their inputs.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from scipy import interpolate, signal

from ddid_jax.errors import InputError

__all__ = [
    "lowpass_filtfilt",
    "opensim_lowpass_iir",
    "opensim_pad",
    "butterworth_filtfilt",
    "finite_differences",
    "natural_quintic_spline",
    "spline_derivatives",
    "derivatives",
    "resample_uniform",
    "check_uniform",
    "true_runs",
]


def _as_2d(x: np.ndarray, name: str = "x") -> tuple[np.ndarray, bool]:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        return a[:, None], True
    if a.ndim != 2:
        raise InputError(f"{name} must be a (T,) or (T, C) array, got shape {a.shape}")
    return a, False


def check_uniform(t: np.ndarray, rtol: float = 1e-3) -> float:
    """Return the mean time step of ``t`` and check that every step is within ``rtol`` of it.

    Raises:
        InputError: fewer than 2 samples, non-increasing or non-uniform time (naming the
            first offending frame).
    """
    tt = np.asarray(t, dtype=np.float64).reshape(-1)
    if tt.shape[0] < 2:
        raise InputError(f"need at least 2 time samples, got {tt.shape[0]}")
    d = np.diff(tt)
    dt = float((tt[-1] - tt[0]) / (tt.shape[0] - 1))
    if (d <= 0).any():
        i = int(np.argmax(d <= 0)) + 1
        raise InputError(f"time is not increasing at frame {i} (t={tt[i]:.6g})")
    dev = np.abs(d - dt) > rtol * dt
    if dev.any():
        i = int(np.argmax(dev))
        raise InputError(
            f"time is not uniform: step {d[i]:.6g} s at frame {i} (t={tt[i]:.6g}) differs from the "
            f"mean {dt:.6g} s; call resample_uniform first"
        )
    return dt


def true_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The contiguous runs of True of a 1-D mask as half-open ``(start, stop)`` frame ranges.

    ``true_runs([0, 1, 1, 0, 1]) == [(1, 3), (4, 5)]``; an all-False mask has no runs.
    """
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 1:
        raise InputError(f"true_runs needs a 1-D mask, got shape {m.shape}")
    edges = np.flatnonzero(np.diff(np.concatenate([[False], m, [False]]).astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[0::2], edges[1::2])]


# ----------------------------------------------------------------------------------------
# OpenSim's filter
# ----------------------------------------------------------------------------------------


def opensim_pad(x: np.ndarray, pad: int) -> np.ndarray:
    """``Signal::Pad``: prepend/append ``pad`` points reflected AND negated about the end values.

    ``s[i] = 2 x[0] - x[pad - i]`` before the signal and ``2 x[N-1] - x[N-2-k]`` after it
    (odd reflection about the end points, which keeps value and slope continuous; the end
    sample itself is not repeated). This equals ``numpy.pad(x, pad, mode="reflect",
    reflect_type="odd")`` along axis 0. OpenSim requires ``0 <= pad <= N``; so do we.
    """
    a = np.asarray(x, dtype=np.float64)
    n = a.shape[0]
    if pad < 0 or (pad > 0 and pad > n - 1):
        # numpy's reflect needs pad <= N-1; OpenSim allows pad == N but then reads x[-1]
        # (out of bounds, undefined). Storage::pad(N/2) never gets there for N >= 2.
        raise InputError(f"pad size {pad} must be between 0 and {n - 1} for a signal of {n} points")
    if pad == 0:
        return a.copy()
    widths = [(pad, pad)] + [(0, 0)] * (a.ndim - 1)
    return np.pad(a, widths, mode="reflect", reflect_type="odd")


def _opensim_iir_coefficients(fs: float, cutoff_hz: float) -> tuple[np.ndarray, np.ndarray]:
    if cutoff_hz >= 0.5 * fs:  # Signal::LowpassIIR clamps (and logs a warning)
        cutoff_hz = 0.49 * fs
    wa = np.tan(2.0 * np.pi * cutoff_hz / fs / 2.0)
    wa2, wa3 = wa * wa, wa * wa * wa
    denom = (wa + 1.0) * (wa2 + wa + 1.0)
    num = np.array([wa3, 3 * wa3, 3 * wa3, wa3]) / denom
    den = np.array(
        [1.0, (3 * wa3 + 2 * wa2 - 2 * wa - 3) / denom, (3 * wa3 - 2 * wa2 - 2 * wa + 3) / denom,
         (wa - 1) * (wa2 - wa + 1) / denom]
    )
    return num, den


def _iir_pass(num: np.ndarray, den: np.ndarray, x: np.ndarray) -> np.ndarray:
    # OpenSim: y[0..2] = x[0..2]; y[i] = sum_k num[k] x[i-k] - sum_k den[k] y[i-k] for i >= 3.
    y = np.empty_like(x)
    y[:3] = x[:3]
    zi = np.stack(
        [signal.lfiltic(num, den, y=x[2::-1, c], x=x[2::-1, c]) for c in range(x.shape[1])], axis=1
    )
    y[3:], _ = signal.lfilter(num, den, x[3:], axis=0, zi=zi)
    return y


def opensim_lowpass_iir(x: np.ndarray, fs: float, cutoff_hz: float) -> np.ndarray:
    """``Signal::LowpassIIR`` without padding: the exact recursive filter OpenSim applies.

    A 3rd-order Butterworth low-pass (bilinear transform with frequency pre-warping,
    ``wa = tan(pi fc / fs)``), run forward, then over the reversed output, then reversed
    back (zero lag, effective 6th order, -6 dB at ``fc``). Each pass starts by copying the
    first three input samples to the output, as OpenSim does (no steady-state initial
    conditions). ``fc >= fs/2`` is clamped to ``0.49 fs`` like OpenSim.
    """
    a, squeeze = _as_2d(x)
    if a.shape[0] < 4:
        raise InputError(f"need at least 4 samples to filter, got {a.shape[0]}")
    if not (fs > 0 and cutoff_hz > 0):
        raise InputError(f"sampling rate ({fs}) and cutoff ({cutoff_hz}) must be positive")
    num, den = _opensim_iir_coefficients(float(fs), float(cutoff_hz))
    y = _iir_pass(num, den, a)
    y = _iir_pass(num, den, y[::-1].copy())[::-1]
    return y[:, 0].copy() if squeeze else np.ascontiguousarray(y)


def lowpass_filtfilt(x: np.ndarray, fs: float, cutoff_hz: float) -> np.ndarray:
    """Low-pass the coordinates exactly as OpenSim's ``InverseDynamicsTool`` does.

    The ID tool (``lowpass_cutoff_frequency_for_coordinates >= 0``) calls
    ``Storage::pad(size/2)`` then ``Storage::lowpassIIR(fc)`` on the coordinate storage
    (before converting degrees to radians; the filter is linear so the order does not
    matter). This function does the same on uniformly sampled ``x``:

    1. pad ``T // 2`` samples at each end by odd reflection about the end values
       (``Signal::Pad``, see :func:`opensim_pad`);
    2. apply ``Signal::LowpassIIR`` (see :func:`opensim_lowpass_iir`): a 3rd-order
       Butterworth forward, then backward, each pass seeded by copying its first three
       inputs; cutoff clamped to ``0.49 fs`` when ``fc >= fs/2``;
    3. return the original ``T`` frames (OpenSim keeps the padded storage but only
       evaluates it at the original times).

    Differences from OpenSim: ``Storage::lowpassIIR`` re-samples with a quintic spline at
    the *smallest* time step when ``mean step - min step > 1e-16`` s. Time columns printed
    with 8 decimals (60 Hz IK files) trip this test, and OpenSim then filters a re-sampled
    copy with a step a few 1e-9 s shorter. The effect on the result is of order
    (step error / step), about 1e-7 relative. Here ``fs`` is taken as given.

    Args:
        x: (T,) or (T, C) uniformly sampled coordinates.
        fs: sampling rate in Hz.
        cutoff_hz: cutoff frequency in Hz.

    Returns:
        Filtered array, same shape as ``x``.
    """
    a, squeeze = _as_2d(x)
    n = a.shape[0]
    if n < 4:
        raise InputError(f"need at least 4 frames to low-pass filter, got {n}")
    pad = n // 2
    y = opensim_lowpass_iir(opensim_pad(a, pad), fs, cutoff_hz)[pad : pad + n]
    return y[:, 0].copy() if squeeze else np.ascontiguousarray(y)


def butterworth_filtfilt(
    x: np.ndarray,
    fs: float,
    cutoff_hz: float,
    order: int = 4,
    padtype: Literal["odd", "even", "constant"] | None = "odd",
    padlen: int | None = None,
) -> np.ndarray:
    """Zero-lag Butterworth low-pass (``scipy.signal.butter`` + ``sosfiltfilt``) along axis 0.

    ``order`` is the order of one pass (effective order ``2 * order``). Unlike OpenSim's
    filter, scipy initialises each pass at steady state (``sosfilt_zi``) and pads by
    ``padlen`` samples (default ``3 * (2 * len(sos) + 1)``, shortened to ``T - 1``).
    """
    a, squeeze = _as_2d(x)
    if not (0 < cutoff_hz < 0.5 * fs):
        raise InputError(f"cutoff {cutoff_hz} Hz must be between 0 and half the sampling rate {fs} Hz")
    sos = signal.butter(order, cutoff_hz, btype="low", fs=fs, output="sos")
    default = 3 * (2 * len(sos) + 1)
    pl = min(default if padlen is None else padlen, a.shape[0] - 1) if padtype else None
    y = signal.sosfiltfilt(sos, a, axis=0, padtype=padtype, padlen=pl)
    return y[:, 0].copy() if squeeze else np.ascontiguousarray(y)


# ----------------------------------------------------------------------------------------
# Derivatives
# ----------------------------------------------------------------------------------------


def finite_differences(q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The paper's finite differences: backward-difference velocity, central acceleration.

    ``qd[t] = (q[t] - q[t-1]) / dt`` and ``qdd[t] = (q[t+1] - 2 q[t] + q[t-1]) / dt**2``.
    At the ends, where a neighbour is missing: ``qd[0] = qd[1]`` (the forward difference
    ``(q[1] - q[0]) / dt``), ``qdd[0] = qdd[1]`` and ``qdd[T-1] = qdd[T-2]``.

    Args:
        q: (T,) or (T, C) coordinates on a uniform grid, T >= 3.
        dt: time step in s.

    Returns:
        ``(qd, qdd)`` with the shape of ``q``.
    """
    a, squeeze = _as_2d(q, "q")
    if a.shape[0] < 3:
        raise InputError(f"need at least 3 frames for finite differences, got {a.shape[0]}")
    if not dt > 0:
        raise InputError(f"time step must be positive, got {dt}")
    qd = np.empty_like(a)
    qd[1:] = np.diff(a, axis=0) / dt
    qd[0] = qd[1]
    qdd = np.empty_like(a)
    qdd[1:-1] = (a[2:] - 2.0 * a[1:-1] + a[:-2]) / dt**2
    qdd[0] = qdd[1]
    qdd[-1] = qdd[-2]
    if squeeze:
        return qd[:, 0].copy(), qdd[:, 0].copy()
    return qd, qdd


def natural_quintic_spline(t: np.ndarray, q: np.ndarray) -> interpolate.BSpline:
    """The interpolating quintic spline through ``q(t)`` (along axis 0) with zero third and fourth
    derivatives at both ends: OpenSim's ``GCVSplineSet(5, ...)`` (see :func:`spline_derivatives`).

    ``t`` (T,) increasing, T >= 6; ``q`` (T, ...). The spline's ``(t, nu)`` call gives the
    ``nu``-th derivative.
    """
    if t.shape[0] < 6:
        raise InputError(f"need at least 6 frames for a quintic spline, got {t.shape[0]}")
    zero = np.zeros(q.shape[1:])
    natural = [(3, zero), (4, zero)]
    return interpolate.make_interp_spline(t, q, k=5, bc_type=(natural, natural), axis=0)


def spline_derivatives(t: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration from an interpolating natural quintic spline through ``q``.

    OpenSim's ID tool fits ``GCVSplineSet(5, coordinates)``: Woltring's GCVSPL natural
    spline of degree 5 with zero error variance, i.e. the quintic spline that
    interpolates every sample and whose 3rd and 4th derivatives vanish at both ends.
    This builds that spline with ``scipy.interpolate.make_interp_spline(k=5)`` and
    ``bc_type`` = third and fourth derivative zero at both ends (a plain
    ``make_interp_spline(k=5)`` would use not-a-knot ends instead, differing within a few
    samples of the ends). Checked against ``opensim.GCVSplineSet(5, storage)``: values,
    first and second derivatives agree to about 1e-13 relative (see the tests).

    Args:
        t: (T,) increasing times (need not be uniform), T >= 6.
        q: (T,) or (T, C) coordinates.

    Returns:
        ``(qd, qdd)`` at the sample times, shape of ``q``.
    """
    tt = np.asarray(t, dtype=np.float64).reshape(-1)
    a, squeeze = _as_2d(q, "q")
    if a.shape[0] != tt.shape[0]:
        raise InputError(f"t has {tt.shape[0]} samples but q has {a.shape[0]} rows")
    if (np.diff(tt) <= 0).any():
        i = int(np.argmax(np.diff(tt) <= 0)) + 1
        raise InputError(f"time is not increasing at frame {i} (t={tt[i]:.6g})")
    spl = natural_quintic_spline(tt, a)
    qd, qdd = spl.derivative(1)(tt), spl.derivative(2)(tt)
    if squeeze:
        return qd[:, 0].copy(), qdd[:, 0].copy()
    return qd, qdd


def derivatives(
    t: np.ndarray, q: np.ndarray, method: Literal["paper", "spline"] = "paper"
) -> tuple[np.ndarray, np.ndarray]:
    """``(qd, qdd)`` by :func:`finite_differences` (``"paper"``, needs uniform ``t``) or
    :func:`spline_derivatives` (``"spline"``, OpenSim's choice)."""
    if method == "paper":
        return finite_differences(q, check_uniform(t))
    if method == "spline":
        return spline_derivatives(t, q)
    raise InputError(f"unknown derivative method {method!r}; use 'paper' or 'spline'")


def resample_uniform(
    t: np.ndarray, x: np.ndarray, fps: float, kind: Literal["quintic", "linear"] = "quintic"
) -> tuple[np.ndarray, np.ndarray]:
    """Resample ``x(t)`` onto ``t[0] + k / fps`` for every k that stays within ``[t[0], t[-1]]``.

    ``"quintic"`` uses the natural interpolating quintic spline (what OpenSim's
    ``Storage::resample`` uses, GCVSpline degree 5), ``"linear"`` linear interpolation.
    No anti-aliasing is done: when going down in rate (1000 Hz coordinates to 100 Hz) low-
    pass first with a cutoff below ``fps / 2``.

    Args:
        t: (T,) increasing times.
        x: (T,) or (T, C) values.
        fps: new sampling rate in Hz.

    Returns:
        ``(t_new, x_new)``.
    """
    tt = np.asarray(t, dtype=np.float64).reshape(-1)
    a, squeeze = _as_2d(x)
    if a.shape[0] != tt.shape[0]:
        raise InputError(f"t has {tt.shape[0]} samples but x has {a.shape[0]} rows")
    if not fps > 0:
        raise InputError(f"fps must be positive, got {fps}")
    if (np.diff(tt) <= 0).any():
        i = int(np.argmax(np.diff(tt) <= 0)) + 1
        raise InputError(f"time is not increasing at frame {i} (t={tt[i]:.6g})")
    n = int(np.floor((tt[-1] - tt[0]) * fps + 1e-6)) + 1
    t_new = tt[0] + np.arange(n) / fps
    t_new[-1] = min(t_new[-1], tt[-1])
    if kind == "quintic":
        y = natural_quintic_spline(tt, a)(t_new)
    elif kind == "linear":
        y = np.stack([np.interp(t_new, tt, a[:, c]) for c in range(a.shape[1])], axis=1)
    else:
        raise InputError(f"unknown resampling kind {kind!r}; use 'quintic' or 'linear'")
    return t_new, (y[:, 0].copy() if squeeze else y)
