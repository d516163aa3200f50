"""Contact reconciliation (Eq. 5) on a real trial (Gait2354 walk1 from ../shared/data).

One model and one clip length for every test, so that the clip solver is compiled once
(``solve_clip``, ~40 s on 2 CPU cores) and the single-frame solver once (the loop reference).
The synthetic case reuses the real kinematics with a contact made consistent by construction.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

from ddid_jax import dynamics
from ddid_jax.errors import InputError
from ddid_jax.preprocess import reconcile as rc

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
TRIAL = "OpenSimGait2354_Walk/subject01/walk1"
pytestmark = [
    pytest.mark.shared,
    pytest.mark.xdist_group(name="reconcile"),
    pytest.mark.skipif(not DATA.is_dir(), reason=f"../shared/data not found at {DATA}"),
]

#: Root force residual of the consistent configuration, % of body weight (RMS).
CONSISTENT_FORCE_PCT_BW = 1.0
#: Synthetic consistent case: recovered force / COP / free moment (single support), N, m, N m.
RECOVER_FORCE_N = 1e-3
RECOVER_COP_M = 1e-6
RECOVER_TAU_N_M = 1e-3
#: vmap vs loop agreement (same solver, same data).
VMAP_LOOP_TOL = 1e-9
#: Enforces every root row (the synthetic single-support solution is then unique).
ALL_ROWS_HARD = dataclasses.replace(rc.CONSISTENT, w_root=1e8, w_root_force=1e8)


@pytest.fixture(scope="module")
def case():
    from ddid_jax.io.importer import discover_trials, import_trial
    from ddid_jax.model.osim import load_osim

    found, _ = discover_trials(DATA)
    files = next((f for f in found if f.name == TRIAL), None)
    if files is None:
        pytest.skip(f"{TRIAL} not in {DATA}")
    model = load_osim(files.model)
    trial, _ = import_trial(files, model)
    return model, trial


def _clip(trial, chi, loaded, init="plates"):
    f = chi[..., :3] * loaded[..., None]
    c = np.where(loaded[..., None], chi[..., 3:5], 0.0)
    t = chi[..., 5] * loaded
    f0, t0 = f, t
    if init == "insole":
        f0 = np.zeros_like(f)
        f0[..., 1] = f[..., 1]
        t0 = np.zeros_like(t)
    a = jnp.asarray
    return rc.ClipInput(
        q=a(trial.q), qd=a(trial.qd), qdd=a(trial.qdd), force_init=a(f0), cop_init=a(c), tau_init=a(t0),
        force_meas=a(f), cop_meas=a(c), tau_meas=a(t), cop_height=a(np.asarray(trial.cop_height, float)),
        loaded=a(loaded.astype(float)),
    )


def _solve(model, clip, config):
    return rc.solve_clip(model, clip, rc.make_weights(model, config), config.max_steps, config.rtol, config.atol)


@pytest.fixture(scope="module")
def measured_run(case):
    model, trial = case
    out = _solve(model, _clip(trial, trial.chi, trial.contact), rc.CONSISTENT)
    return jax.tree_util.tree_map(np.asarray, out)


def _consistent_chi(trial, problem, loaded, root):
    """A contact that makes every root row zero (numpy, from the exact bilinear model).

    Force: the measured split plus half (double support) or all (single) of the missing total;
    the last loaded foot's COP offset and free moment then solve the 3 moment rows.
    """
    root = np.asarray(root)
    chi = np.array(trial.chi, dtype=float)
    chi[~loaded] = 0.0
    for t in range(chi.shape[0]):
        feet = np.flatnonzero(loaded[t])
        if feet.size == 0:
            continue
        base = problem.base[t, root]
        jf, jr = problem.jac_force[t][:, root], problem.jac_rot[t][:, root]
        # translational root rows are world forces: sum of F = base[3:]
        missing = base[3:] - chi[t, feet, :3].sum(0)
        chi[t, feet, :3] += missing / feet.size
        k = feet[-1]
        # moment rows: base[:3] = sum_f jf F_f + jr (delta_f x F_f + tau_f up); unknowns of foot k
        rhs = base[:3].copy()
        for f in feet:
            rhs -= jf[f, :3] @ chi[t, f, :3]
            if f != k:  # other feet keep their measured COP (delta = 0) and free moment
                rhs -= jr[f, :3] @ np.array([0.0, chi[t, f, 5], 0.0])
        fx, fy, fz = chi[t, k, :3]
        # delta x F with delta = (dx, 0, dz): (-dz fy, dz fx - dx fz, dx fy); + tau * e_y
        a = jr[k, :3] @ np.array([[0.0, -fy, 0.0], [-fz, fx, 1.0], [fy, 0.0, 0.0]])
        dx, dz, tau = np.linalg.solve(a, rhs)
        chi[t, k, 3] += dx
        chi[t, k, 4] += dz
        chi[t, k, 5] = tau
    return chi


def test_tau_matches_inverse_dynamics(case, measured_run):
    """The bilinear contact model equals MJX inverse dynamics with the reconciled wrench."""
    model, trial = case
    sol, before, after = measured_run.solution, measured_run.before, measured_run.after
    frames = np.array([5, 40, 90])
    idj = eqx.filter_jit(jax.vmap(lambda q, qd, qdd, w: dynamics.inverse_dynamics(model, q, qd, qdd, w).generalized))
    h = np.broadcast_to(trial.cop_height, (frames.size, 2))
    cop3 = np.stack([sol.cop[frames, :, 0], h, sol.cop[frames, :, 1]], -1)
    chi = trial.chi[frames] * trial.contact[frames][..., None]
    mcop = np.stack([chi[..., 3], h, chi[..., 4]], -1)
    args = (jnp.asarray(trial.q[frames]), jnp.asarray(trial.qd[frames]), jnp.asarray(trial.qdd[frames]))
    ref_after = np.asarray(idj(*args, dynamics.FootWrench(jnp.asarray(sol.force[frames]), jnp.asarray(cop3), jnp.asarray(sol.tau[frames]))))
    ref_before = np.asarray(idj(*args, dynamics.FootWrench(jnp.asarray(chi[..., :3]), jnp.asarray(mcop), jnp.asarray(chi[..., 5]))))
    scale = np.abs(ref_after).max()
    np.testing.assert_allclose(after[frames], ref_after, atol=1e-9 * scale)
    np.testing.assert_allclose(before[frames], ref_before, atol=1e-9 * scale)


def test_recovers_consistent_contact(case, measured_run):
    """measured = consistent + noise -> reconciled = consistent (single support), residual ~ 0."""
    model, trial = case
    loaded = np.asarray(trial.contact)
    truth = _consistent_chi(trial, measured_run.problem, loaded, model.root_index)
    rng = np.random.default_rng(0)
    noise = np.concatenate(
        [rng.normal(0, 20.0, (*truth.shape[:2], 3)), rng.normal(0, 0.01, (*truth.shape[:2], 2)),
         rng.normal(0, 2.0, (*truth.shape[:2], 1))], axis=-1,
    )
    noisy = truth + noise * loaded[..., None]
    bw = model.mass * 9.80665
    root = np.asarray(model.root_index)

    # 1) every root row enforced: unique in single support -> recovers the truth
    out = jax.tree_util.tree_map(np.asarray, _solve(model, _clip(trial, noisy, loaded), ALL_ROWS_HARD))
    single = loaded.sum(1) == 1
    assert single.sum() > 20
    s = out.solution
    lf = loaded & single[:, None]
    assert not s.failed[single].any()
    np.testing.assert_allclose(s.force[lf], truth[lf][:, :3], atol=RECOVER_FORCE_N)
    np.testing.assert_allclose(s.cop[lf], truth[lf][:, 3:5], atol=RECOVER_COP_M)
    np.testing.assert_allclose(s.tau[lf], truth[lf][:, 5], atol=RECOVER_TAU_N_M)
    any_loaded = loaded.any(1)
    assert np.abs(out.after[any_loaded][:, root]).max() < 1e-4 * bw
    # the truth itself is consistent, the noisy input is not
    assert np.abs(out.before[any_loaded][:, root[3:]]).max() > 0.02 * bw

    # 2) the default (root forces hard, moments soft): total force exact, COP stays near measured
    out = jax.tree_util.tree_map(np.asarray, _solve(model, _clip(trial, noisy, loaded), rc.CONSISTENT))
    assert np.sqrt(np.mean(out.after[any_loaded][:, root[3:]] ** 2)) < 1e-4 * bw
    np.testing.assert_allclose(out.solution.force[lf], truth[lf][:, :3], atol=0.01 * bw)


def test_vmap_equals_loop(case, measured_run):
    model, trial = case
    frames = [10, 55, 100]
    w = rc.make_weights(model, rc.CONSISTENT)
    solver = optx.LevenbergMarquardt(rtol=rc.CONSISTENT.rtol, atol=rc.CONSISTENT.atol)
    one = eqx.filter_jit(lambda p, w: rc.solve_frame(rc.root_rows(p, model.root_index), w, solver, rc.CONSISTENT.max_steps))
    for t in frames:
        p = jax.tree_util.tree_map(lambda x: jnp.asarray(x[t]), measured_run.problem)
        got = jax.tree_util.tree_map(np.asarray, one(p, w))
        want = measured_run.solution
        np.testing.assert_allclose(got.force, want.force[t], rtol=VMAP_LOOP_TOL, atol=VMAP_LOOP_TOL * 1e3)
        np.testing.assert_allclose(got.cop, want.cop[t], atol=VMAP_LOOP_TOL)
        np.testing.assert_allclose(got.tau, want.tau[t], rtol=VMAP_LOOP_TOL, atol=VMAP_LOOP_TOL * 1e3)
        assert bool(got.failed) == bool(want.failed[t])


def test_residual_after_not_above_before(case):
    model, trial = case
    for config in (rc.PAPER_SI, rc.CONSISTENT, rc.INSOLE_CONSISTENT):
        s = rc.reconcile_trial(model, trial, config).stats
        assert s.frames_reconciled == s.frames
        assert s.root_force_rms_pct_bw_after <= s.root_force_rms_pct_bw_before
        assert s.root_moment_rms_n_m_after <= s.root_moment_rms_n_m_before or config is not rc.PAPER_SI
    s = rc.reconcile_trial(model, trial, rc.CONSISTENT).stats
    assert s.root_force_rms_pct_bw_after < CONSISTENT_FORCE_PCT_BW < s.root_force_rms_pct_bw_before
    assert s.cop_inside_reconciled >= s.cop_inside_measured - 0.01
    # the paper's literal weights (w1 = w2) halve the vertical residual, no more
    lit = rc.reconcile_trial(model, trial, rc.PAPER_SI).stats
    assert lit.root_vertical_rms_pct_bw_after == pytest.approx(lit.root_vertical_rms_pct_bw_before / 2, rel=0.2)


def test_unloaded_feet_stay_zero(case, measured_run):
    _, trial = case
    un = ~np.asarray(trial.contact)
    s = measured_run.solution
    assert np.all(s.force[un] == 0.0) and np.all(s.tau[un] == 0.0)


def test_failures_are_data_not_nan(case):
    model, trial = case
    qdd = np.array(trial.qdd)
    qdd[7] = np.nan
    bad = dataclasses.replace(trial, qdd=qdd)
    clip = _clip(bad, trial.chi, trial.contact)
    out = jax.tree_util.tree_map(np.asarray, _solve(model, clip, rc.CONSISTENT))
    s = out.solution
    assert s.failed[7] and s.result[7] != 0
    assert np.all(np.isfinite(s.force)) and np.all(np.isfinite(s.cop)) and np.all(np.isfinite(s.tau))
    assert not s.failed[[6, 8]].any()
    # the host entry point refuses non-finite input with one sentence
    with pytest.raises(InputError, match="qdd"):
        rc.reconcile_trial(model, bad, rc.CONSISTENT)


#: Host (MuJoCo C) problems vs the MJX ones: same model, same frames (N, N m per N or per N m).
HOST_MJX_TOL = 1e-9


def test_host_problems_equal_mjx(case, measured_run):
    """The host builder (what reconcile_trial uses) gives the MJX per-frame problems."""
    model, trial = case
    clip = _clip(trial, trial.chi, trial.contact)
    hp = rc.host_problems(model, clip)
    mp = measured_run.problem
    for name in ("base", "jac_force", "jac_rot", "feet"):
        want = np.asarray(getattr(mp, name))
        np.testing.assert_allclose(getattr(hp, name), want, atol=HOST_MJX_TOL * max(1.0, np.abs(want).max()), err_msg=name)
    out = rc.solve_host(model, clip, rc.make_weights(model, rc.CONSISTENT), rc.CONSISTENT.max_steps,
                        rc.CONSISTENT.rtol, rc.CONSISTENT.atol)
    np.testing.assert_allclose(out.after, measured_run.after, atol=1e-6 * np.abs(measured_run.after).max())
    np.testing.assert_allclose(out.before, measured_run.before, atol=1e-9 * np.abs(measured_run.before).max())
    np.testing.assert_allclose(out.solution.force, measured_run.solution.force, atol=1e-4)
