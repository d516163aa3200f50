"""Tests of ddid_jax.kinematics against OpenSim itself and against analytic signals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ddid_jax.errors import InputError
from ddid_jax.io.tables import read_table
from ddid_jax.kinematics import (
    butterworth_filtfilt,
    check_uniform,
    derivatives,
    finite_differences,
    lowpass_filtfilt,
    opensim_lowpass_iir,
    opensim_pad,
    resample_uniform,
    spline_derivatives,
    true_runs,
)

DATA = Path(__file__).parents[1] / ".." / "shared" / "data"
# Same-arithmetic tolerance: our filter vs OpenSim's C++ on identical samples.
EXACT = 1e-12
# Direct-form loop vs scipy's transposed form: near Nyquist (poles close to z = -1) the two
# round differently, by a few 1e-12 relative.
PORT = 1e-10



def _opensim():
    """Import opensim (skip when absent) without letting it write opensim.log into the cwd."""
    opensim = pytest.importorskip("opensim", reason="opensim python package not installed")
    opensim.Logger.removeFileSink()
    opensim.Logger.setLevelString("error")
    return opensim

def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"shared data file {path} is absent (needs ../shared/data next to the repo)")
    return path


def _signals(T: int = 73, fs: float = 60.0, C: int = 3) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    t = np.arange(T) / fs
    x = np.cumsum(rng.normal(size=(T, C)), axis=0) + 5 * np.sin(2 * np.pi * 1.5 * t)[:, None]
    return t, x


def _lowpass_iir_loop(T: float, fc: float, sig: np.ndarray) -> np.ndarray:
    """Line-by-line port of Signal::LowpassIIR (OpenSim/Common/Signal.cpp)."""
    N = len(sig)
    fs = 1 / T
    if fc >= 0.5 * fs:
        fc = 0.49 * fs
    wc = 2 * np.pi * fc
    wa = np.tan(wc * T / 2.0)
    wa2, wa3 = wa * wa, wa * wa * wa
    denom = (wa + 1) * (wa * wa + wa + 1.0)
    a = [wa3 / denom, 3 * wa3 / denom, 3 * wa3 / denom, wa3 / denom]
    b = [1, (3 * wa3 + 2 * wa2 - 2 * wa - 3) / denom, (3 * wa3 - 2 * wa2 - 2 * wa + 3) / denom,
         (wa - 1) * (wa2 - wa + 1) / denom]
    sigf = np.zeros(N)
    sigf[:4] = sig[:4]
    for i in range(3, N):
        sigf[i] = a[0] * sig[i] + a[1] * sig[i - 1] + a[2] * sig[i - 2] + a[3] * sig[i - 3] \
            - b[1] * sigf[i - 1] - b[2] * sigf[i - 2] - b[3] * sigf[i - 3]
    sigr = sigf[::-1].copy()
    sigf[:4] = sigr[:4]
    for i in range(3, N):
        sigf[i] = a[0] * sigr[i] + a[1] * sigr[i - 1] + a[2] * sigr[i - 2] + a[3] * sigr[i - 3] \
            - b[1] * sigf[i - 1] - b[2] * sigf[i - 2] - b[3] * sigf[i - 3]
    return sigf[::-1].copy()


def _pad_loop(aPad: int, sig: np.ndarray) -> np.ndarray:
    """Line-by-line port of Signal::Pad."""
    aN = len(sig)
    s = np.zeros(aN + 2 * aPad)
    for i in range(aPad):
        s[i] = 2.0 * sig[0] - sig[aPad - i]
    s[aPad : aPad + aN] = sig
    for i, j in zip(range(aPad + aN, 2 * aPad + aN), range(aN - 2, -10**9, -1)):
        s[i] = 2.0 * sig[aN - 1] - sig[j]
    return s


def test_filter_matches_direct_port_of_opensim_source() -> None:
    _, x = _signals()
    for fc in (6.0, 12.0, 29.9, 45.0):  # 45 >= fs/2 is clamped to 0.49 fs
        for c in range(x.shape[1]):
            ref = _lowpass_iir_loop(1 / 60.0, fc, _pad_loop(36, x[:, c]))[36:109]
            assert np.abs(lowpass_filtfilt(x[:, c], 60.0, fc) - ref).max() < PORT * np.abs(ref).max()
    assert np.array_equal(opensim_pad(x, 5), np.stack([_pad_loop(5, x[:, c]) for c in range(3)], axis=1))
    y = opensim_lowpass_iir(x, 60.0, 6.0)
    assert np.abs(y[:, 0] - _lowpass_iir_loop(1 / 60.0, 6.0, x[:, 0])).max() < EXACT * np.abs(y).max()


def _storage(opensim, t: np.ndarray, x: np.ndarray):
    sto = opensim.Storage()
    labels = opensim.ArrayStr()
    labels.append("time")
    for c in range(x.shape[1]):
        labels.append(f"c{c}")
    sto.setColumnLabels(labels)
    for i in range(t.shape[0]):
        v = opensim.Vector(x.shape[1], 0.0)
        for c in range(x.shape[1]):
            v.set(c, float(x[i, c]))
        sto.append(float(t[i]), v)
    return sto


def _columns(opensim, sto) -> tuple[np.ndarray, np.ndarray]:
    tc = opensim.ArrayDouble()
    sto.getTimeColumn(tc)
    t = np.array([tc.get(i) for i in range(tc.getSize())])
    cols = []
    for c in range(sto.getSmallestNumberOfStates()):
        a = opensim.ArrayDouble()
        sto.getDataColumn(c, a)
        cols.append([a.get(i) for i in range(a.getSize())])
    return t, np.array(cols).T


@pytest.mark.opensim
def test_filter_matches_opensim_storage_pad_lowpass() -> None:
    opensim = _opensim()
    t, x = _signals()
    for fc in (6.0, 15.0):
        sto = _storage(opensim, t, x)
        sto.pad(sto.getSize() // 2)
        sto.lowpassIIR(fc)
        tp, yp = _columns(opensim, sto)
        pad = t.shape[0] // 2
        assert np.allclose(tp[pad : pad + t.shape[0]], t, atol=1e-12)
        ref = yp[pad : pad + t.shape[0]]
        assert np.abs(lowpass_filtfilt(x, 60.0, fc) - ref).max() < EXACT * np.abs(ref).max()


@pytest.mark.opensim
@pytest.mark.shared
@pytest.mark.parametrize(
    "rel, fc, tol",
    [
        ("Hamner2013_AddBiomechanics/subject01/run200_ik.mot", 10.0, EXACT),
        # 8-decimal 60 Hz times: OpenSim re-samples at the smallest step (see lowpass_filtfilt).
        ("OpenSimGait2354_Walk/subject01/subject01_walk1_ik.mot", 6.0, 1e-6),
    ],
)
def test_filter_matches_opensim_on_real_ik(rel: str, fc: float, tol: float) -> None:
    opensim = _opensim()
    path = _need(DATA / rel)
    tab = read_table(path)
    sto = opensim.Storage(str(path))
    sto.pad(sto.getSize() // 2)
    sto.lowpassIIR(fc)
    tp, yp = _columns(opensim, sto)
    ref = np.stack([np.interp(tab.time, tp, yp[:, c]) for c in range(yp.shape[1])], axis=1)
    ours = lowpass_filtfilt(tab.data, 1.0 / np.mean(np.diff(tab.time)), fc)
    scale = np.abs(tab.data).max()
    assert np.abs(ours - ref).max() < tol * scale


def test_butterworth_gain_at_cutoff() -> None:
    fs, fc = 200.0, 10.0
    t = np.arange(4000) / fs
    for order in (2, 4):
        y = butterworth_filtfilt(np.sin(2 * np.pi * fc * t), fs, fc, order=order)
        assert np.abs(y[1000:3000]).max() == pytest.approx(0.5, rel=2e-3)  # |H|^2 at fc
    # the OpenSim filter has the same -6 dB point
    y = lowpass_filtfilt(np.sin(2 * np.pi * fc * t), fs, fc)
    assert np.abs(y[1000:3000]).max() == pytest.approx(0.5, rel=2e-3)
    with pytest.raises(InputError, match="half the sampling rate"):
        butterworth_filtfilt(t, fs, 150.0)


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5, 8])
def test_butterworth_without_scipy_signal_is_scipys(order: int) -> None:
    """The package's Butterworth design and zero-phase filter (written out so that a process
    need not import scipy.signal) give scipy's numbers, for every padding, short and long."""
    from scipy import signal

    from ddid_jax import kinematics as K

    for fs, fc in ((100.0, 6.0), (1000.0, 20.0), (60.0, 29.0), (250.0, 0.5)):
        np.testing.assert_allclose(K.butterworth_sos(order, fc, fs),
                                   signal.butter(order, fc, btype="low", fs=fs, output="sos"), rtol=1e-14, atol=0)
    rng = np.random.default_rng(order)
    sos = signal.butter(order, 6.0, fs=100.0, output="sos")
    for n in (40, 700, K.SCIPY_FILTER_SAMPLES + 10):
        x = np.cumsum(rng.standard_normal((n, 3)), 0)
        for padtype, padlen in (("odd", None), ("odd", 5), ("even", None), ("constant", n - 1), (None, None)):
            want = signal.sosfiltfilt(sos, x, axis=0, padtype=padtype, padlen=padlen)
            np.testing.assert_allclose(K.sosfiltfilt(sos, x, padtype=padtype, padlen=padlen), want,
                                       rtol=0, atol=1e-12 * np.abs(want).max(), err_msg=f"{padtype} {padlen} n={n}")
    with pytest.raises(InputError, match="positive integer"):
        K.butterworth_sos(0, 6.0, 100.0)


def test_opensim_iir_pass_without_scipy_signal_is_scipys() -> None:
    """OpenSim's recursive pass (written out) is scipy's lfiltic + lfilter, short and long."""
    from scipy import signal

    from ddid_jax import kinematics as K

    rng = np.random.default_rng(5)
    for (fs, fc), n in zip(((100.0, 6.0), (1000.0, 20.0), (60.0, 29.0)), (50, 900, K.SCIPY_FILTER_SAMPLES + 7)):
        num, den = K._opensim_iir_coefficients(fs, fc)
        x = np.cumsum(rng.standard_normal((n, 4)), 0)
        want = np.empty_like(x)
        want[:3] = x[:3]
        zi = np.stack([signal.lfiltic(num, den, y=x[2::-1, c], x=x[2::-1, c]) for c in range(4)], axis=1)
        want[3:], _ = signal.lfilter(num, den, x[3:], axis=0, zi=zi)
        np.testing.assert_allclose(K._iir_pass(num, den, x), want, rtol=0, atol=1e-12 * np.abs(want).max())


def test_finite_differences_on_sine() -> None:
    w = 2 * np.pi * 1.2
    errs = []
    for fs in (100.0, 200.0):
        t = np.arange(int(fs)) / fs
        q = np.stack([np.sin(w * t), np.cos(w * t)], axis=1)
        qd, qdd = finite_differences(q, 1 / fs)
        # backward difference = exact derivative at t - dt/2, to O(dt^2)
        assert np.abs(qd[1:, 0] - w * np.cos(w * (t[1:] - 0.5 / fs))).max() < 2 * w**3 / fs**2
        err = np.abs(qdd[1:-1, 0] + w**2 * np.sin(w * t[1:-1])).max()
        errs.append(err)
        assert err < w**4 / fs**2 / 6
        assert np.array_equal(qd[0], qd[1]) and np.array_equal(qdd[0], qdd[1]) and np.array_equal(qdd[-1], qdd[-2])
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.05)  # second order


def test_central_velocity_differences_on_sine() -> None:
    """``velocity="central"``: the exact derivative at t itself to O(dt^2) (the backward one is
    half a frame late), the same accelerations, one-sided differences at the ends; and the
    editor's JAX differences are the same numbers for both schemes."""
    from ddid_jax.edit.editor import differences

    w = 2 * np.pi * 1.2
    fs = 100.0
    t = np.arange(100) / fs
    q = np.stack([np.sin(w * t), np.cos(w * t)], axis=1)
    qd_b, qdd_b = finite_differences(q, 1 / fs)
    qd_c, qdd_c = finite_differences(q, 1 / fs, velocity="central")
    assert np.abs(qd_c[1:-1, 0] - w * np.cos(w * t[1:-1])).max() < w**3 / fs**2 / 6
    assert np.abs(qd_b[1:-1, 0] - w * np.cos(w * t[1:-1])).max() > 10 * w**3 / fs**2 / 6
    np.testing.assert_array_equal(qdd_c, qdd_b)
    np.testing.assert_allclose(qd_c[0], (q[1] - q[0]) * fs, rtol=1e-13)
    np.testing.assert_allclose(qd_c[-1], (q[-1] - q[-2]) * fs, rtol=1e-13)
    # the central velocity is the backward one plus dt / 2 times the acceleration
    np.testing.assert_allclose(qd_c[1:-1], qd_b[1:-1] + 0.5 / fs * qdd_b[1:-1], rtol=0, atol=1e-12)
    for scheme, (qd, qdd) in (("backward", (qd_b, qdd_b)), ("central", (qd_c, qdd_c))):
        jd, jdd = differences(q, 1 / fs, scheme)
        np.testing.assert_allclose(np.asarray(jd), qd, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(jdd), qdd, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(derivatives(t, q, "central")[0], qd_c)
    # a window padded by repeating its last frame: with its validity mask, the real frames get the
    # unpadded clip's differences (its end convention at the last real frame)
    padded = np.concatenate([q, np.repeat(q[-1:], 4, 0)])
    valid = np.r_[np.ones(len(q)), np.zeros(4)]
    for scheme, (qd, qdd) in (("backward", (qd_b, qdd_b)), ("central", (qd_c, qdd_c))):
        jd, jdd = differences(padded, 1 / fs, scheme, valid)
        np.testing.assert_allclose(np.asarray(jd)[: len(q)], qd, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(jdd)[: len(q)], qdd, rtol=0, atol=1e-9)
    with pytest.raises(InputError, match="velocity scheme"):
        finite_differences(q, 1 / fs, velocity="forward")


def test_spline_derivatives_on_sine() -> None:
    w = 2 * np.pi * 1.2
    t = np.arange(120) / 100.0
    qd, qdd = spline_derivatives(t, np.sin(w * t))
    inner = slice(10, -10)
    assert np.abs(qd[inner] - w * np.cos(w * t[inner])).max() < 1e-6 * w
    assert np.abs(qdd[inner] + w**2 * np.sin(w * t[inner])).max() < 1e-5 * w**2
    qd2, qdd2 = derivatives(t, np.sin(w * t)[:, None], "spline")
    assert qd2.shape == (120, 1) and np.allclose(qd2[:, 0], qd)


@pytest.mark.opensim
def test_spline_matches_opensim_gcvsplineset() -> None:
    opensim = _opensim()
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(0, 1, 60))  # non-uniform on purpose
    q = np.sin(2 * np.pi * 1.3 * t) + 0.01 * rng.normal(size=60)
    sto = _storage(opensim, t, q[:, None])
    splines = opensim.GCVSplineSet(5, sto)  # keep the set alive: get() returns a borrowed pointer
    spl = splines.get("c0")
    # the derivative orders as a Python list, not opensim.StdVectorInt: once ezc3d (SWIG too) has
    # been imported in the process, SWIG's shared type table can reject opensim's own vector type
    d1 = np.array([spl.calcDerivative([0], opensim.Vector(1, float(x))) for x in t])
    d2 = np.array([spl.calcDerivative([0, 0], opensim.Vector(1, float(x))) for x in t])
    qd, qdd = spline_derivatives(t, q)
    assert np.abs(qd - d1).max() < 1e-9 * np.abs(d1).max()
    assert np.abs(qdd - d2).max() < 1e-9 * np.abs(d2).max()


def test_derivative_selector_and_errors() -> None:
    t = np.arange(10) / 10.0
    q = t**2
    qd, qdd = derivatives(t, q, "paper")
    assert np.allclose(qdd, 2.0)
    with pytest.raises(InputError, match="not uniform.*resample_uniform"):
        derivatives(np.r_[t[:5], t[5:] + 0.05], q, "paper")
    with pytest.raises(InputError, match="unknown derivative method"):
        derivatives(t, q, "magic")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="at least 3 frames"):
        finite_differences(q[:2], 0.1)
    with pytest.raises(InputError, match="not increasing"):
        spline_derivatives(t[::-1], q)
    assert check_uniform(t) == pytest.approx(0.1)


@pytest.mark.shared
def test_resample_rajagopal_1000hz_to_100hz() -> None:
    tab = read_table(_need(DATA / "Rajagopal2016_Walk/subject_walk/coordinates.sto"))
    t_new, x_new = resample_uniform(tab.time, tab.data, 100.0)
    assert t_new[0] == tab.time[0] and np.allclose(np.diff(t_new), 0.01)
    assert t_new[-1] <= tab.time[-1] and t_new.shape[0] == 135
    idx = np.searchsorted(tab.time, t_new - 1e-9)  # 100 Hz samples coincide with 1000 Hz ones
    assert np.abs(x_new - tab.data[idx]).max() < 1e-9


def test_resample_nonuniform_sine() -> None:
    rng = np.random.default_rng(2)
    t = np.sort(np.r_[0.0, rng.uniform(0, 2, 400), 2.0])
    x = np.sin(2 * np.pi * t)
    t_new, y = resample_uniform(t, x, 50.0)
    assert t_new.shape == (101,) and t_new[-1] == pytest.approx(2.0)
    assert np.abs(y - np.sin(2 * np.pi * t_new)).max() < 1e-6
    _, yl = resample_uniform(t, x, 50.0, kind="linear")
    assert np.abs(yl - np.sin(2 * np.pi * t_new)).max() < 1e-2


def test_true_runs() -> None:
    assert true_runs(np.array([0, 1, 1, 0, 1], bool)) == [(1, 3), (4, 5)]
    assert true_runs(np.ones(3, bool)) == [(0, 3)] and true_runs(np.zeros(3, bool)) == []
    assert true_runs(np.zeros(0, bool)) == []
    mask = np.random.default_rng(0).random(200) > 0.5
    back = np.zeros_like(mask)
    for a, b in true_runs(mask):
        assert mask[a:b].all() and not mask[a - 1 : a].any() and not mask[b : b + 1].any()
        back[a:b] = True
    np.testing.assert_array_equal(back, mask)
    with pytest.raises(InputError, match="1-D mask"):
        true_runs(np.zeros((2, 2), bool))
