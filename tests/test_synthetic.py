"""Tests of the synthetic walks and the demo database (ddid_jax.synthetic).

Everything here runs on MuJoCo's C engine on the host (no MJX compile): the ground truth must
satisfy Eq. 3 (root rows ~0) in every frame, its labels must agree with its own forces, the
weight-transfer split must be a partition of the required force, and the database must read back
through the prior's loader like a preprocessed one.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ddid_jax.contact import labels_from_forces, primitive_codes
from ddid_jax.kinematics import derivatives
from ddid_jax.model.skeleton import skeleton44
from ddid_jax.synthetic import (
    DOUBLE_SUPPORT_MIN_SHARE,
    STRIDE_LENGTH_PER_HEIGHT,
    WalkSpec,
    foot_contact,
    ground_truth,
    required_wrench,
    synthesize_walk,
    synthetic_trial,
    weight_transfer_share,
    write_synthetic_database,
)

ROOT_TOL_BW = 1e-9
"""Root residual of the ground truth, fraction of body weight (round-off of a 6 x 6 solve)."""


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


def test_contact_is_walking(model, walk):
    _, q, _, _ = walk
    c = foot_contact(model, q)
    codes = np.bincount(primitive_codes(c), minlength=4)
    assert codes[0] == 0  # never in flight
    frac_double = codes[3] / c.shape[0]
    assert 0.1 < frac_double < 0.4, codes
    # each foot alternates stance and swing: two or three stance bouts in 2.5 s (~2 strides)
    for k in range(2):
        starts = np.flatnonzero(np.diff(c[:, k].astype(int)) == 1)
        assert 1 <= starts.size <= 3


def test_weight_transfer_share():
    c = np.zeros((20, 2), bool)
    c[:8, 0] = True  # right stance, then double support 5..7 with the left leading
    c[5:, 1] = True
    s = weight_transfer_share(c)
    np.testing.assert_allclose(s.sum(1), 1.0)
    np.testing.assert_array_equal(s[:5], [[1.0, 0.0]] * 5)
    np.testing.assert_array_equal(s[8:], [[0.0, 1.0]] * 12)
    lead = s[5:8, 1]
    assert np.all(np.diff(lead) > 0) and lead[0] > DOUBLE_SUPPORT_MIN_SHARE * 0.99 and lead[-1] < 1 - DOUBLE_SUPPORT_MIN_SHARE * 0.99


def test_ground_truth_satisfies_newton_euler(model, walk):
    _, q, qd, qdd = walk
    c = foot_contact(model, q)
    gt = ground_truth(model, q, qd, qdd, c)
    bw = model.mass * 9.80665
    root = gt.generalized[:, list(model.root_index)]
    assert np.abs(root).max() < ROOT_TOL_BW * bw * 10  # N and N m (moments ~ 1 m lever)
    # the split reproduces the required force exactly and sits on the contact labels
    w = required_wrench(model, q, qd, qdd)
    np.testing.assert_allclose(gt.chi[..., :3].sum(1), w.force, atol=1e-9 * bw)
    np.testing.assert_array_equal(labels_from_forces(gt.chi), c)
    # walking-like loads, inside the friction cone with room to spare
    fy = gt.chi[..., 1]
    assert 0.4 < fy.sum(1).min() / bw and fy.sum(1).max() / bw < 1.7
    fh = np.linalg.norm(gt.chi[..., [0, 2]], axis=-1)
    assert np.all(fh[c] < 0.5 * fy[c])
    # unloaded feet carry nothing
    assert np.all(gt.chi[~c] == 0.0)


def test_double_support_moves_load_to_leading_foot(model, walk):
    _, q, qd, qdd = walk
    c = foot_contact(model, q)
    gt = ground_truth(model, q, qd, qdd, c)
    both = c.all(1)
    d = np.diff(np.concatenate([[0], both.astype(int), [0]]))
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
        if a == 0 or b == c.shape[0]:
            continue
        lead = int(np.flatnonzero(~c[a - 1])[0])
        share = gt.chi[a:b, lead, 1] / gt.chi[a:b, :, 1].sum(1)
        assert np.all(np.diff(share) > 0)


def test_database_reads_back_as_prior(tmp_path):
    from ddid_jax.io.database import MotionDatabase
    from ddid_jax.prior import PriorDatabase, shared_layout

    walks = (WalkSpec("a", "w1", 1.65, 60.0, 1.1), WalkSpec("b", "w1", 1.85, 85.0, 1.4, 0.95, 0.5))
    path = tmp_path / "syn.h5"
    models = write_synthetic_database(path, walks, duration_s=1.0)
    assert sorted(models) == ["SyntheticWalk/a", "SyntheticWalk/b"]
    with MotionDatabase(path) as db:
        tr = db.trial("SyntheticWalk/b/w1")
        assert db.subject("SyntheticWalk/b").mass_kg == pytest.approx(85.0)
        rebuilt = db.subject("SyntheticWalk/b").body_model()
    assert rebuilt.mjcf == models["SyntheticWalk/b"].mjcf
    assert tr.n_frames == 100 and tr.derived["tau"].shape == (100, 44)
    np.testing.assert_array_equal(tr.derived["chi_aligned"], tr.chi)
    pdb = PriorDatabase.from_database(path)
    assert all(r.usable.all() for r in pdb.trials)
    data = pdb.select(shared_layout(list(pdb.models.values())), keep=lambda r: r.subject == "SyntheticWalk/a")
    assert data.n_rows == 100 and math.isfinite(float(data.std.min()))


def test_synthetic_trial_matches_spec(model):
    spec = WalkSpec("x", "w", 1.70, 65.0, 1.2)
    tr = synthetic_trial(spec, model, duration_s=0.5)
    assert tr.name == "SyntheticWalk/x/w" and tr.subject == "SyntheticWalk/x" and tr.n_frames == 50
    assert tr.attrs["speed_m_s"] == 1.2 and tr.category == "walk"
