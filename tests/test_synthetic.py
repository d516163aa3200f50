"""Tests of the plain synthetic walk and of the wrench a motion asks of the ground
(ddid_jax.synth.gait.synthesize_walk, ddid_jax.synth.validity.required_wrench).

Everything here runs on MuJoCo's C engine on the host (no MJX compile).
"""

from __future__ import annotations

import numpy as np
import pytest

from ddid_jax.kinematics import derivatives
from ddid_jax.model.skeleton import skeleton44
from ddid_jax.synth import STRIDE_LENGTH_PER_HEIGHT, required_wrench, synthesize_walk

NEWTON_TOL_BW = 0.01
"""Required force against mass x (COM acceleration - gravity), fraction of body weight (the COM
acceleration is a second difference of the COM positions at 100 fps)."""


@pytest.fixture(scope="module")
def model():
    return skeleton44(1.70, 65.0)


@pytest.fixture(scope="module")
def walk(model):
    t, q = synthesize_walk(model, 2.5, 100.0, 1.3, stride_scale=1.05, phase0=0.3)
    qd, qdd = derivatives(t, q, method="spline")
    return t, q, qd, qdd


def test_stride_scale_and_phase(model):
    speed, fps = 1.2, 100.0
    freq = speed / (STRIDE_LENGTH_PER_HEIGHT * 1.70)
    _, q0 = synthesize_walk(model, 1.0, fps, speed)
    _, q1 = synthesize_walk(model, 1.0, fps, speed, phase0=freq * 0.1)  # 10 frames ahead
    knee = model.coordinate_names.index("knee_angle_r")
    np.testing.assert_allclose(q1[:-10, knee], q0[10:, knee], atol=1e-12)
    _, q0 = synthesize_walk(model, 3.0, fps, speed)  # > 2 strides: the full range of the curves
    _, q2 = synthesize_walk(model, 3.0, fps, speed, stride_scale=1.1)
    hip = model.coordinate_names.index("hip_flexion_r")
    assert np.ptp(q2[:, hip]) == pytest.approx(1.1 * np.ptp(q0[:, hip]), rel=0.01)  # longer steps, larger hip excursion


def test_required_force_is_mass_times_com_acceleration(model, walk):
    """Newton on the whole body: the external force the motion asks for is m (a_com - g)."""
    t, q, qd, qdd = walk
    w = required_wrench(model, q, qd, qdd)
    a = np.gradient(np.gradient(w.com, t, axis=0), t, axis=0)
    expected = model.mass * (a - np.asarray(model.gravity))
    bw = model.mass * float(np.linalg.norm(model.gravity))
    inner = slice(5, -5)  # one-sided differences at the ends
    assert np.abs(w.force[inner] - expected[inner]).max() < NEWTON_TOL_BW * bw
    assert 0.4 < w.force[:, 1].min() / bw and w.force[:, 1].max() / bw < 1.7  # walking-like vertical load
