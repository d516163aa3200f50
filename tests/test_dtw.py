"""Tests of ddid_jax.preprocess.dtw: DTW warp recovery, averaging, cycle segmentation."""

from __future__ import annotations

import numpy as np
import pytest

from ddid_jax.errors import InputError
from ddid_jax.preprocess.dtw import average_cycles, dtw, register_cycles, segment_cycles, warp_to_reference


def _signal(s):
    return np.stack([np.sin(2 * np.pi * s) + 0.5 * np.sin(6 * np.pi * s), np.cos(2 * np.pi * s) ** 3], -1)


def test_dtw_recovers_a_known_warp():
    n = 101
    s = np.linspace(0, 1, n)
    warp = s + 0.12 * np.sin(np.pi * s) * np.cos(0.5 * np.pi * s)  # monotone, slope in [1/2, 2]
    assert np.all(np.diff(warp) > 0)
    ref = _signal(s)
    x = _signal(warp)  # x(i) = ref at phase warp(i)
    path, cost = dtw(x, ref)
    assert tuple(path[0]) == (0, 0) and tuple(path[-1]) == (n - 1, n - 1)
    assert np.all(np.diff(path, axis=0) >= 0)
    true_j = warp[path[:, 0]] * (n - 1)
    assert np.max(np.abs(path[:, 1] - true_j)) <= 2.0
    aligned = warp_to_reference(x, path, n)
    assert np.sqrt(np.mean((aligned - ref) ** 2)) < 0.03
    assert cost < dtw(x, ref[::-1].copy())[1]


def test_dtw_slope_constraint_rejects_incompatible_lengths():
    with pytest.raises(InputError):
        dtw(np.zeros(10), np.zeros(40))


def test_average_of_identical_cycles_is_the_cycle():
    s = np.linspace(0, 1, 101)
    c = _signal(s)
    cycles = np.stack([c] * 5)
    reg, _, paths = register_cycles(cycles, [0, 1])
    mean, sd, n = average_cycles(reg)
    np.testing.assert_allclose(mean, c, atol=1e-12)
    np.testing.assert_allclose(sd, 0.0, atol=1e-12)
    assert np.all(n == 5)
    for p in paths:
        np.testing.assert_array_equal(p[:, 0], p[:, 1])


def test_registration_undoes_phase_shifts():
    s = np.linspace(0, 1, 101)
    ref = _signal(s)
    rng = np.random.default_rng(0)
    cyc = []
    for a in rng.uniform(-0.1, 0.1, 6):
        w = s + a * np.sin(np.pi * s)
        cyc.append(_signal(w))
    cyc = np.stack(cyc)
    reg, _, _ = register_cycles(cyc, [0, 1])
    lin_sd = average_cycles(cyc)[1].mean()
    reg_sd = average_cycles(reg)[1].mean()
    assert reg_sd < 0.3 * lin_sd


def test_segment_cycles_on_a_synthetic_contact_sequence():
    c = np.zeros(700, dtype=bool)
    strikes = [20, 120, 221, 320, 420, 519, 620]
    for h in strikes:
        c[h : h + 60] = True
    c[180] = True  # a one-frame glitch in swing is not a heel strike
    assert segment_cycles(c) == list(zip(strikes[:-1], strikes[1:]))
    # a missed heel strike gives one double-length cycle, which is dropped
    c2 = c.copy()
    c2[320:380] = False
    assert segment_cycles(c2) == [(20, 120), (120, 221), (420, 519), (519, 620)]
    assert segment_cycles(np.zeros(50, dtype=bool)) == []
