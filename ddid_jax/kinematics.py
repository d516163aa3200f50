"""Signal processing of generalized coordinates: (T, C) arrays, one column per coordinate.

* :func:`lowpass_filtfilt` reproduces what OpenSim's ``InverseDynamicsTool`` does to the
  coordinates before inverse dynamics (``Storage::pad`` + ``Storage::lowpassIIR``).
* :func:`butterworth_filtfilt` is a generic zero-lag Butterworth filter: scipy's ``butter`` +
  ``sosfiltfilt``, written out (:func:`butterworth_sos`, :func:`sosfiltfilt`) so that no process
  pays for importing ``scipy.signal``.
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
from scipy import interpolate

from ddid_jax.errors import InputError

__all__ = [
    "spline_matched_samples",
    "lowpass_filtfilt",
    "opensim_lowpass_iir",
    "opensim_pad",
    "butterworth_filtfilt",
    "butterworth_sos",
    "sosfiltfilt",
    "finite_differences",
    "VELOCITY_SCHEMES",
    "check_velocity_scheme",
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
    # scipy's lfiltic + lfilter (den[0] == 1), written out in their order of operations so that
    # no scipy.signal import is needed (tests/test_kinematics.py checks it against them)
    y = np.empty_like(x)
    y[:3] = x[:3]
    if x.shape[0] > SCIPY_FILTER_SAMPLES:  # the same numbers from scipy's compiled loop
        from scipy import signal

        zi = np.stack([signal.lfiltic(num, den, y=x[2::-1, c], x=x[2::-1, c]) for c in range(x.shape[1])], axis=1)
        y[3:], _ = signal.lfilter(num, den, x[3:], axis=0, zi=zi)
        return y
    if den[0] != 1.0:
        raise ValueError("the IIR pass expects a normalised denominator (den[0] == 1)")
    b, a = [float(c) for c in num], [float(c) for c in den]
    order = len(a) - 1
    past = x[2::-1]  # x[2], x[1], x[0]: the past inputs and (copied) outputs of frame 3
    z = []
    for m in range(order):  # lfiltic: zi[m] = sum b[m+1:] x[:M-m] - sum a[m+1:] y[:N-m]
        acc = b[m + 1] * past[0]
        for j in range(1, order - m):
            acc = acc + b[m + 1 + j] * past[j]
        sub = a[m + 1] * past[0]
        for j in range(1, order - m):
            sub = sub + a[m + 1 + j] * past[j]
        z.append(acc - sub)
    for t in range(3, x.shape[0]):  # lfilter, direct form II transposed
        xn = x[t]
        yn = z[0] + b[0] * xn
        for n in range(order - 1):
            z[n] = z[n + 1] + xn * b[n + 1] - yn * a[n + 1]
        z[order - 1] = xn * b[order] - yn * a[order]
        y[t] = yn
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
    sos = butterworth_sos(order, cutoff_hz, fs)
    default = 3 * (2 * len(sos) + 1)
    pl = min(default if padlen is None else padlen, a.shape[0] - 1) if padtype else None
    y = sosfiltfilt(sos, a, padtype=padtype, padlen=pl)
    return y[:, 0].copy() if squeeze else np.ascontiguousarray(y)


# ----------------------------------------------------------------------------------------
# Butterworth design and zero-phase filtering without scipy.signal
# ----------------------------------------------------------------------------------------
# scipy.signal's import pulls in scipy.stats (0.5-0.7 s of every ``ddid`` process); the few
# functions the package filters with are written out here, step for step as scipy 1.x computes
# them (tests/test_kinematics.py checks them against scipy.signal to rounding).


def _poly(roots: np.ndarray) -> np.ndarray:
    """``np.poly`` of 1-D roots (real coefficients when the roots come in conjugate pairs)."""
    return np.atleast_1d(np.poly(roots))


def _cplxreal(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The complex roots with positive imaginary part (one of each conjugate pair) and the real
    roots, each sorted as scipy's ``_cplxreal`` sorts them."""
    z = np.atleast_1d(z)
    if z.size == 0:
        return z, z
    tol = 100 * np.finfo((1.0 * z).dtype).eps
    z = z[np.lexsort((abs(z.imag), z.real))]
    real = abs(z.imag) <= tol * abs(z)
    zr = z[real].real
    if len(zr) == len(z):
        return np.array([]), zr
    z = z[~real]
    zp, zn = z[z.imag > 0], z[z.imag < 0]
    if len(zp) != len(zn):
        raise ValueError("complex roots without their conjugates")
    same_real = np.diff(zp.real) <= tol * abs(zp[:-1])
    diffs = np.diff(np.concatenate(([0], same_real, [0])))
    for start, stop in zip(np.nonzero(diffs > 0)[0], np.nonzero(diffs < 0)[0] + 1):
        for chunk in (zp[start:stop], zn[start:stop]):
            chunk[...] = chunk[np.lexsort([abs(chunk.imag)])]
    return (zp + zn.conj()) / 2, zr


def _nearest_idx(fro: np.ndarray, to: complex, which: str) -> int:
    order = np.argsort(np.abs(fro - to))
    if which == "any":
        return int(order[0])
    mask = np.isreal(fro[order])
    if which == "complex":
        mask = ~mask
    return int(order[np.nonzero(mask)[0][0]])


def _section(z, p, k: float) -> np.ndarray:
    sos = np.zeros(6)
    b, a = k * _poly(np.asarray(z)), _poly(np.asarray(p))
    sos[3 - len(b):3] = b
    sos[6 - len(a):6] = a
    return sos


def _zpk2sos(z: np.ndarray, p: np.ndarray, k: float) -> np.ndarray:
    """scipy's ``zpk2sos(z, p, k)`` for a digital filter (pairing "nearest")."""
    p = np.concatenate((p, np.zeros(max(len(z) - len(p), 0))))
    z = np.concatenate((z, np.zeros(max(len(p) - len(z), 0))))
    n_sections = (max(len(p), len(z)) + 1) // 2
    if len(p) % 2 == 1:
        p, z = np.concatenate((p, [0.0])), np.concatenate((z, [0.0]))
    z, p = np.concatenate(_cplxreal(z)), np.concatenate(_cplxreal(p))
    k = float(np.real(k))

    def worst(q):  # nearest the unit circle
        return int(np.argmin(np.abs(1 - np.abs(q))))

    sos = np.zeros((n_sections, 6))
    for si in range(n_sections - 1, -1, -1):  # the worst poles last
        i = worst(p)
        p1 = p[i]
        p = np.delete(p, i)
        if np.isreal(p1) and np.isreal(p).sum() == 0:
            j = _nearest_idx(z, p1, "real")
            z1 = z[j]
            z = np.delete(z, j)
            sos[si] = _section([z1, 0], [p1, 0], 1)
        elif len(p) + 1 == len(z) and not np.isreal(p1) and np.isreal(p).sum() == 1 and np.isreal(z).sum() == 1:
            j = _nearest_idx(z, p1, "complex")
            z1 = z[j]
            z = np.delete(z, j)
            sos[si] = _section([z1, z1.conj()], [p1, p1.conj()], 1)
        else:
            if np.isreal(p1):
                real_idx = np.flatnonzero(np.isreal(p))
                j = real_idx[worst(p[real_idx])]
                p2 = p[j]
                p = np.delete(p, j)
            else:
                p2 = p1.conj()
            if len(z) > 0:
                j = _nearest_idx(z, p1, "any")
                z1 = z[j]
                z = np.delete(z, j)
                if not np.isreal(z1):
                    sos[si] = _section([z1, z1.conj()], [p1, p2], 1)
                elif len(z) > 0:
                    j = _nearest_idx(z, p1, "real")
                    z2 = z[j]
                    z = np.delete(z, j)
                    sos[si] = _section([z1, z2], [p1, p2], 1)
                else:
                    sos[si] = _section([z1], [p1, p2], 1)
            else:
                sos[si] = _section([], [p1, p2], 1)
    sos[0][:3] *= k
    return sos


def butterworth_sos(order: int, cutoff_hz: float, fs: float) -> np.ndarray:
    """Second-order sections ``(n, 6)`` of a digital Butterworth low-pass of ``order`` with its
    -3 dB point at ``cutoff_hz`` for sampling rate ``fs``: ``scipy.signal.butter(order,
    cutoff_hz, fs=fs, output="sos")`` (analog prototype, pre-warped bilinear transform)."""
    if int(order) != order or order < 1:
        raise InputError(f"filter order must be a positive integer, got {order}")
    if not 0 < cutoff_hz < 0.5 * fs:
        raise InputError(f"cutoff {cutoff_hz} Hz must be between 0 and half the sampling rate {fs} Hz")
    n = int(order)
    wn = cutoff_hz / (fs / 2)
    m = np.arange(-n + 1, n, 2, dtype=np.float64)
    p = -np.exp(1j * np.pi * m / (2 * n))  # analog prototype poles (no zeros, gain 1)
    warped = 2 * 2.0 * np.tan(np.pi * wn / 2.0)
    p, k = warped * p, warped**n
    fs2 = 2.0 * 2.0
    p_z = (fs2 + p) / (fs2 - p)
    z_z = -np.ones(n)
    k_z = k * np.real(1.0 / np.prod(fs2 - p))
    return _zpk2sos(z_z, p_z, k_z)


def _sosfilt_zi(sos: np.ndarray) -> np.ndarray:
    """Steady-state initial conditions ``(n, 2)`` of a unit step (scipy's ``sosfilt_zi``)."""
    zi = np.empty((sos.shape[0], 2))
    scale = 1.0
    for s, (b, a) in enumerate(zip(sos[:, :3], sos[:, 3:])):
        b, a = b / a[0], a / a[0]
        companion = np.zeros((2, 2))
        companion[0] = -a[1:]
        companion[1, 0] = 1.0
        zi[s] = scale * np.linalg.solve(np.eye(2) - companion.T, b[1:] - a[1:] * b[0])
        scale *= b.sum() / a.sum()
    return zi


def _sosfilt(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> np.ndarray:
    """Direct-form II transposed sections along axis 0 of ``x (T, C)`` from state ``zi (n, 2, C)``,
    in scipy's order of operations."""
    coeffs = [tuple(float(c) for c in row) for row in sos]
    state = [[zi[s, 0].copy(), zi[s, 1].copy()] for s in range(len(coeffs))]
    y = np.empty_like(x)
    for t in range(x.shape[0]):
        cur = x[t]
        for (b0, b1, b2, _, a1, a2), z in zip(coeffs, state):
            new = b0 * cur + z[0]
            z[0] = b1 * cur - a1 * new + z[1]
            z[1] = b2 * cur - a2 * new
            cur = new
        y[t] = cur
    return y


def sosfiltfilt(
    sos: np.ndarray, x: np.ndarray, padtype: Literal["odd", "even", "constant"] | None = "odd", padlen: int | None = None
) -> np.ndarray:
    """Zero-phase filtering of ``x (T, C)`` along axis 0: scipy's ``sosfiltfilt(sos, x, axis=0,
    padtype=..., padlen=...)`` (the edges extended by ``padlen`` samples, each pass started at
    the steady state of its first sample)."""
    x = np.asarray(x, np.float64)
    sos = np.asarray(sos, np.float64)
    ntaps = 2 * sos.shape[0] + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    if padtype not in ("odd", "even", "constant", None):
        raise InputError(f"unknown padtype {padtype!r}")
    edge = 0 if padtype is None else (ntaps * 3 if padlen is None else int(padlen))
    if x.shape[0] <= edge:
        raise InputError(f"the signal must be longer than the filter's padding ({edge} samples), got {x.shape[0]}")
    if x.shape[0] + 2 * edge > SCIPY_FILTER_SAMPLES:  # the same result, from scipy's compiled loop
        from scipy import signal

        return np.ascontiguousarray(signal.sosfiltfilt(sos, x, axis=0, padtype=padtype, padlen=edge if padtype else None))
    if edge > 0:
        left, right = x[edge:0:-1], x[-2:-(edge + 2):-1]
        if padtype == "odd":
            left, right = 2 * x[:1] - left, 2 * x[-1:] - right
        elif padtype == "constant":
            left, right = np.repeat(x[:1], edge, 0), np.repeat(x[-1:], edge, 0)
        ext = np.concatenate([left, x, right], 0)
    else:
        ext = x
    zi = _sosfilt_zi(sos)[:, :, None]
    y = _sosfilt(sos, ext, zi * ext[0][None, None, :])
    y = _sosfilt(sos, y[::-1], zi * y[-1][None, None, :])[::-1]
    return y[edge:-edge] if edge > 0 else y


SCIPY_FILTER_SAMPLES = 5000
"""Signals longer than this (padding included) are filtered by ``scipy.signal.sosfiltfilt``:
the loop above costs about 40 us a sample in Python, scipy's import 0.5-0.7 s once. Both give
the same numbers (tests/test_kinematics.py)."""


# ----------------------------------------------------------------------------------------
# Derivatives
# ----------------------------------------------------------------------------------------


VELOCITY_SCHEMES: tuple[str, ...] = ("backward", "central")
"""The velocity differences :func:`finite_differences` and the editor know (the paper's first)."""


def check_velocity_scheme(velocity: str) -> str:
    """``velocity`` if it is one of :data:`VELOCITY_SCHEMES`, else an :class:`InputError`."""
    if velocity not in VELOCITY_SCHEMES:
        raise InputError(f"unknown velocity scheme {velocity!r}; use 'backward' (the paper's) or 'central'")
    return velocity


def finite_differences(
    q: np.ndarray, dt: float, velocity: Literal["backward", "central"] = "backward"
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's finite differences: backward-difference velocity, central acceleration.

    ``qd[t] = (q[t] - q[t-1]) / dt`` and ``qdd[t] = (q[t+1] - 2 q[t] + q[t-1]) / dt**2``.
    At the ends, where a neighbour is missing: ``qd[0] = qd[1]`` (the forward difference
    ``(q[1] - q[0]) / dt``), ``qdd[0] = qdd[1]`` and ``qdd[T-1] = qdd[T-2]``.

    ``velocity="central"``: ``qd[t] = (q[t+1] - q[t-1]) / (2 dt)`` instead (second order, and
    what a spline of the samples has: OpenSim's ID tool differentiates one), with the one-sided
    differences ``qd[0] = (q[1] - q[0]) / dt`` and ``qd[T-1] = (q[T-1] - q[T-2]) / dt`` at the
    ends. The backward velocity is the central one less ``dt / 2`` times the acceleration: half
    a frame late, which moves the velocity-dependent (Coriolis, centrifugal) torques.

    Args:
        q: (T,) or (T, C) coordinates on a uniform grid, T >= 3.
        dt: time step in s.
        velocity: ``"backward"`` (the paper's, default) or ``"central"``.

    Returns:
        ``(qd, qdd)`` with the shape of ``q``.
    """
    a, squeeze = _as_2d(q, "q")
    if a.shape[0] < 3:
        raise InputError(f"need at least 3 frames for finite differences, got {a.shape[0]}")
    if not dt > 0:
        raise InputError(f"time step must be positive, got {dt}")
    check_velocity_scheme(velocity)
    qd = np.empty_like(a)
    qd[1:] = np.diff(a, axis=0) / dt
    qd[0] = qd[1]
    if velocity == "central":
        qd[1:-1] = (a[2:] - a[:-2]) / (2.0 * dt)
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


SPLINE_MATCH_CHUNK = 1500
"""Frames per dense solve of :func:`spline_matched_samples` (longer motions go in overlapping
windows of this many frames)."""

SPLINE_MATCH_MARGIN = 100
"""Half the overlap of consecutive windows of :func:`spline_matched_samples`; they are blended
over the middle ``SPLINE_MATCH_MARGIN`` frames of it, at least half of this from either window's
end: a natural quintic spline's response to one sample decays by a factor of about 0.43 a sample
(the larger root of its recurrence), so a window's own ends move its accelerations there by
~1e-18 of the motion's."""


def _spline_second_derivative_matrix(t: np.ndarray) -> np.ndarray:
    """``D`` (T, T) with ``D @ q`` the second derivative at the samples of the natural quintic
    spline through ``q`` (:func:`natural_quintic_spline` is linear in ``q``)."""
    return natural_quintic_spline(t, np.eye(t.shape[0]))(t, 2)


def _min_norm_match(d2: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The least-norm ``delta`` with ``d2 @ delta = r`` (``d2`` (R, F) of full row rank)."""
    g = d2 @ d2.T
    g[np.diag_indices_from(g)] += 1e-12 * np.trace(g) / g.shape[0]
    lam = np.linalg.solve(g, r)
    return d2.T @ lam


def _smootherstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def _min_norm_match_rows(t: np.ndarray, q: np.ndarray, qdd: np.ndarray, lo: int, n: int, ends: int) -> np.ndarray:
    """:func:`_min_norm_match` on one window ``[lo, lo + len(t))`` of an ``n``-frame motion: the
    rows ``ends .. n - 1 - ends`` of the motion that fall in it."""
    d2 = _spline_second_derivative_matrix(t)
    rows = np.arange(t.shape[0])
    rows = rows[(rows + lo >= ends) & (rows + lo <= n - 1 - ends)]
    return _min_norm_match(d2[rows], qdd[rows] - d2[rows] @ q)


def spline_matched_samples(
    t: np.ndarray, q: np.ndarray, qdd: np.ndarray, ends: int = 1,
) -> np.ndarray:
    """Samples ``q~`` near ``q`` whose natural quintic spline (OpenSim's ID tool's
    ``GCVSplineSet(5, ...)``, :func:`natural_quintic_spline`) has the accelerations ``qdd`` at
    the samples ``ends .. T - 1 - ends``.

    What it is for: a motion whose torques were computed with other accelerations than the
    spline's (the editor's central differences of its unknown motion, the paper's scheme), written
    for OpenSim. OpenSim differentiates the spline of whatever samples it reads; where the motion's
    accelerations change within a few frames (heel strikes) the two schemes differ by several
    per cent of a torque's peak. The least change of the samples (in the 2-norm; typically
    micro-radians on measured motion) that gives the spline those accelerations lets OpenSim's
    inverse dynamics reproduce the torques. Velocities then are the spline's (within
    ``dt qdd / 2`` of backward differences; they enter the torques through the velocity-product
    terms only).

    Motions longer than :data:`SPLINE_MATCH_CHUNK` frames are solved in windows of that many
    frames overlapping by twice :data:`SPLINE_MATCH_MARGIN`, blended by C2 ramps.
    """
    tt = np.asarray(t, np.float64).reshape(-1)
    a, squeeze = _as_2d(q, "q")
    acc, _ = _as_2d(qdd, "qdd")
    n = tt.shape[0]
    if a.shape[0] != n or acc.shape != a.shape:
        raise InputError(f"t, q and qdd must have matching frames, got {tt.shape}, {a.shape}, {acc.shape}")
    if n < 6 + 2 * ends:
        raise InputError(f"need at least {6 + 2 * ends} frames to match a quintic spline, got {n}")
    if not (np.isfinite(a).all() and np.isfinite(acc).all()):
        raise InputError("q and qdd must be finite")
    if n <= SPLINE_MATCH_CHUNK:
        out = a + _min_norm_match_rows(tt, a, acc, 0, n, ends)
        return out[:, 0].copy() if squeeze else out
    # overlapping windows, blended with C2 ramps over the middle of each overlap, where both
    # windows' rows are SPLINE_MATCH_MARGIN / 2 or more from their own ends (so their splines
    # agree with the whole motion's there); the blend of two solutions that both meet the
    # accelerations meets them up to the ramp's derivatives times their (smooth) difference
    margin, size = SPLINE_MATCH_MARGIN, SPLINE_MATCH_CHUNK
    stride = size - 2 * margin
    starts = list(range(0, n - size, stride)) + [n - size]
    num = np.zeros_like(a)
    den = np.zeros((n, 1))
    idx = np.arange(n)
    for k, lo in enumerate(starts):
        hi = lo + size
        w = np.zeros(n)
        w[lo:hi] = 1.0
        if k > 0:
            w *= _smootherstep((idx - (lo + margin / 2)) / margin)
        if k < len(starts) - 1:
            w *= 1.0 - _smootherstep((idx - (hi - 1.5 * margin)) / margin)
        sol = a[lo:hi] + _min_norm_match_rows(tt[lo:hi], a[lo:hi], acc[lo:hi], lo, n, ends)
        num[lo:hi] += w[lo:hi, None] * sol
        den[lo:hi, 0] += w[lo:hi]
    out = num / den
    return out[:, 0].copy() if squeeze else out


def derivatives(
    t: np.ndarray, q: np.ndarray, method: Literal["paper", "central", "spline"] = "paper"
) -> tuple[np.ndarray, np.ndarray]:
    """``(qd, qdd)`` by :func:`finite_differences` (``"paper"``: backward velocity; ``"central"``:
    central velocity; both need uniform ``t``) or :func:`spline_derivatives` (``"spline"``,
    OpenSim's choice)."""
    if method == "paper":
        return finite_differences(q, check_uniform(t))
    if method == "central":
        return finite_differences(q, check_uniform(t), velocity="central")
    if method == "spline":
        return spline_derivatives(t, q)
    raise InputError(f"unknown derivative method {method!r}; use 'paper', 'central' or 'spline'")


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
