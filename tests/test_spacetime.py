"""Spacetime optimisation baseline (ddid_jax.baselines.spacetime) on a real treadmill walk.

The checks are independent of the solver's own bookkeeping: the optimised motion and contact are
fed to the host inverse dynamics (MuJoCo C, :func:`ddid_jax.dynamics.host.generalized_forces`),
whose root rows must vanish (physics constraints) and whose actuated rows must be the reported
torques; the forces must lie in the friction cone and the COPs on the support polygon.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import real_trial
from ddid_jax import contact as C
from ddid_jax.baselines.spacetime import SpacetimeConfig, knot_differences, solve_spacetime
from ddid_jax.errors import InputError
from ddid_jax.dynamics import host

TRIAL = "OpenSimGait2354_Walk/subject01/walk1"
G = 9.80665

pytestmark = [pytest.mark.shared, pytest.mark.xdist_group(name="gait2354")]


@pytest.fixture(scope="module")
def setup():
    model, trial = real_trial("gait2354", TRIAL)
    contact = C.labels_from_forces(trial.chi)
    res = solve_spacetime(model, trial.q, trial.qd, trial.qdd, trial.fps, contact, trial.cop_height)
    return model, trial, contact, res


def test_knot_differences_are_the_papers_schemes():
    h = 0.01
    t = np.arange(-1, 11) * h
    x = (1.0 + 2.0 * t + 3.0 * t**2)[:, None]  # knots at frames -1..10
    dq, dqd, dqdd = knot_differences(x, h)
    tt = t[1:-1, None]
    np.testing.assert_allclose(dq, 1.0 + 2.0 * tt + 3.0 * tt**2)
    np.testing.assert_allclose(dqd, 2.0 + 6.0 * tt - 3.0 * h, rtol=1e-9)  # backward difference
    np.testing.assert_allclose(dqdd, 6.0, rtol=1e-6)  # central difference: exact on a quadratic


def test_physics_constraints_hold_on_the_optimised_motion(setup):
    model, trial, contact, res = setup
    bw = model.mass * G
    cop3 = np.stack([res.chi[..., 3], np.broadcast_to(trial.cop_height, res.chi.shape[:2]), res.chi[..., 4]], -1)
    gen = host.generalized_forces(model, res.q, res.qd, res.qdd, res.chi[..., :3], cop3, res.chi[..., 5])
    root = gen[:, list(model.root_index)]
    force_rows = [i for i, j in enumerate(model.root_index) if model.coordinate_kinds[j] == "translational"]
    # the SQP converged: the root rows of the exact dynamics are ~0 (< 0.05 % of body weight)
    assert np.sqrt(np.mean(root[:, force_rows] ** 2)) < 5e-4 * bw
    np.testing.assert_allclose(res.own_root_residual, root, atol=1e-6 * bw)
    # the reported torques are the inverse dynamics of the optimised motion with the contact
    np.testing.assert_allclose(res.tau, gen[:, list(model.actuated_index)], atol=1e-6 * bw)
    # the input's own root residual is reported with the same contact
    gen_in = host.generalized_forces(model, trial.q, trial.qd, trial.qdd, res.chi[..., :3], cop3, res.chi[..., 5])
    np.testing.assert_allclose(res.root_residual, gen_in[:, list(model.root_index)], atol=1e-6 * bw)


def test_contact_is_valid_and_the_motion_barely_changes(setup):
    model, trial, contact, res = setup
    f = res.point_forces  # (T, 2, M, 3)
    fn, ft = f[..., 1], np.hypot(f[..., 0], f[..., 2])
    assert (fn >= -1e-9).all() and (ft <= 0.8 * fn + 1e-9).all()  # friction cone, mu = 0.8
    np.testing.assert_array_equal(res.chi[~contact][:, [0, 1, 2, 5]], 0.0)  # unlabelled feet carry nothing
    pts = host.foot_frames(model, res.q, res.qd, res.qdd).points  # (T, 2, M, 3)
    for k in range(2):
        on = contact[:, k]
        x, z = res.chi[on, k, 3], res.chi[on, k, 4]
        px, pz = pts[on, k, :, 0], pts[on, k, :, 2]
        # the COP is a convex combination of the floor points: inside their bounding box
        assert (x >= px.min(1) - 1e-9).all() and (x <= px.max(1) + 1e-9).all()
        assert (z >= pz.min(1) - 1e-9).all() and (z <= pz.max(1) + 1e-9).all()
    rot = np.array([k != "translational" for k in model.coordinate_kinds])
    dev = res.q - trial.q
    assert np.degrees(np.abs(dev[:, rot]).max()) < 2.0
    assert np.abs(dev[:, ~rot]).max() < 0.02


def test_estimate_is_close_to_the_plates(setup):
    model, trial, contact, res = setup
    from ddid_jax.baselines import solve_ko_badler

    def err(chi):  # mean force error over labelled foot-frames against the raw plates, N/kg
        return np.linalg.norm(chi[..., :3] - trial.chi[..., :3], axis=-1)[contact].mean() / model.mass

    kb = solve_ko_badler(model, trial.q, trial.qd, trial.qdd, contact, trial.cop_height)
    # measured: spacetime 0.70, Ko & Badler 1.53 N/kg on this walk
    assert err(res.chi) < 0.85 * err(np.asarray(kb.chi)), (err(res.chi), err(np.asarray(kb.chi)))


def test_windows_agree_with_the_whole_clip(setup):
    model, trial, contact, res = setup
    cfg = SpacetimeConfig()
    win = solve_spacetime(model, trial.q, trial.qd, trial.qdd, trial.fps, contact, trial.cop_height, config=cfg, window=80)
    bw = model.mass * G
    mid = slice(30, 90)
    assert np.abs(win.own_root_residual[:, 3:]).max() < 5e-3 * bw
    diff = np.abs(win.chi[mid, :, 1] - res.chi[mid, :, 1]).mean()
    assert diff < 0.05 * bw, diff / bw


def test_bad_input_is_refused(setup):
    model, trial, contact, _ = setup
    with pytest.raises(InputError, match="fps"):
        solve_spacetime(model, trial.q, trial.qd, trial.qdd, 0.0, contact, trial.cop_height)
    with pytest.raises(InputError, match="3 frames"):
        solve_spacetime(model, trial.q[:2], trial.qd[:2], trial.qdd[:2], trial.fps, contact[:2], trial.cop_height)
    with pytest.raises(InputError, match="contact"):
        solve_spacetime(model, trial.q, trial.qd, trial.qdd, trial.fps, contact[:5], trial.cop_height)
    bad = trial.q.copy()
    bad[4, 1] = np.inf
    with pytest.raises(InputError, match="not finite"):
        solve_spacetime(model, bad, trial.qd, trial.qdd, trial.fps, contact, trial.cop_height)
