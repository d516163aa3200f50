"""The motion editor (Eq. 23) on a short synthetic walk, checked outside the editor.

One 1 s, 100 fps walk of the 44-DOF body (the synthetic library's generator; prior: the embedded
library) is edited with a 10 kg load at the right calcaneus: the editing objective's gradients are
checked against finite differences (``jax.test_util.check_grads``, with respect to the motion,
the friction coefficient, gravity and the segment masses), and the edited motion is judged by the
host MuJoCo inverse dynamics under the edited masses (``motion_validity``): small root residual,
every point force in the pyramid, COP on the foot, planted feet still, and the mean vertical GRF
raised by the load's weight.
"""

from __future__ import annotations

import numpy as np
import pytest

import ddid_jax

ddid_jax.configure()

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from jax.test_util import check_grads  # noqa: E402

from ddid_jax.contact import friction_basis  # noqa: E402
from ddid_jax.edit import editor as ed  # noqa: E402
from ddid_jax.edit.run import momentum_balance  # noqa: E402
from ddid_jax.edit.validity import motion_validity  # noqa: E402
from ddid_jax.model.skeleton import skeleton44  # noqa: E402
from ddid_jax.synth.walking import walk  # noqa: E402

pytestmark = pytest.mark.xdist_group(name="editor")

KG = 10.0


@pytest.fixture(scope="module")
def case():
    model = skeleton44(1.75, 70.0)
    mot = walk(model, duration_s=1.0)
    prior = ddid_jax.default_prior().data(model)
    edit = ed.Edit(added_mass=(ed.AddedMass("calcn_r", KG),))
    result = ed.edit_motion(model, mot.time, mot.q, mot.contact, prior, edit, height_m=1.75,
                            config=ed.EditConfig(outer_steps=8))
    return model, mot, prior, result


class _Captured(Exception):
    pass


@pytest.fixture(scope="module")
def problem(case, request):
    """The first window's data and start, captured from edit_motion (no solve)."""
    model, mot, prior, _ = case
    got = {}

    def capture(y0, data, **_):
        got["y0"], got["data"] = y0, data
        raise _Captured

    mp = pytest.MonkeyPatch()
    mp.setattr(ed, "solve_window", capture)
    try:
        with pytest.raises(_Captured):
            ed.edit_motion(model, mot.time[:20], mot.q[:20], mot.contact[:20], prior, ed.Edit(mu=0.5), height_m=1.75)
    finally:
        mp.undo()
    return got["y0"], got["data"]


def test_validity_of_the_heavy_foot_edit(case):
    model, mot, _, r = case
    assert r.model.mass == pytest.approx(model.mass + KG)
    v = motion_validity(r.model, r.time, r.q, r.chi[..., :3], r.chi[..., 3:5], r.chi[..., 5], r.contact,
                        mu=r.edit.mu, input_q=r.input_q, point_forces=r.point_forces, velocity=r.velocity)
    assert r.velocity == "central"
    assert v["root_residual_force_pct_bw_mean"] <= 1.0, v
    assert v["root_residual_force_pct_bw_max"] <= 3.0, v
    assert v["cone_violation_frac"] == 0.0
    assert v["cop_outside_frac"] == 0.0
    assert v["slip_mm_per_frame"] <= 2.0 and v["float_mm"] <= 5.0 and v["penetration_mm"] <= 5.0, v
    # the contact carries the load's weight: Newton's law over the clip under the edited masses, and
    # against the input motion under the unedited body, a rise of about the load's weight
    out = momentum_balance(r.model, r.time, r.q, r.chi[..., 1].sum(1))
    assert abs(out["balance_error_pct"]) <= 2.0, out
    before = momentum_balance(model, r.time, r.input_q, np.zeros(r.time.shape))
    rise = out["vertical_grf_n"] - before["expected_vertical_grf_n"]
    # the load's own momentum: the clip starts and ends as the input does (keep_ends), so the rest
    # of the body's change of momentum is the input's; the load moves with the foot
    xpos, _ = ed._body_frames(r.model, r.q)
    foot = xpos[:, r.model.body_id("calcn_r"), r.model.up_axis]
    dt = r.time[1] - r.time[0]
    speed = (foot[2:] - foot[:-2]) / (2 * dt)
    load = KG * 9.80665 + KG * (speed[-1] - speed[0]) / (r.time[-2] - r.time[1])
    assert rise == pytest.approx(load, rel=0.1), (rise, load, out, before)
    # the edit keeps the motion (a heavier foot needs other torques, not another walk)
    assert v["joint_change_deg_rms"] < 2.0 and v["root_change_cm_rms"] < 2.0, v
    assert np.isfinite(r.tau).all()
    assert r.stats[0]["energy"]["physical"] < r.stats[0]["energy_start"]["physical"]


def test_energies_fall_and_the_result_is_reported(case):
    _, _, _, r = case
    log = r.stats[0]["outer"]
    assert log and log[0]["accepted"]
    assert sum(r.stats[0]["energy"].values()) < sum(r.stats[0]["energy_start"].values())


def test_editing_objective_gradients(problem):
    y0, data = problem
    y0 = jnp.asarray(y0)
    nc = data.model.nc
    q0 = y0[:, :nc]

    def energy(q, mu, g, masses):
        model = data.model.with_gravity(g).with_body_masses(masses)
        d = eqx.tree_at(lambda x: (x.model, x.clip.basis), data, (model, friction_basis(mu)))
        y = y0.at[:, :nc].set(q)
        return sum(ed.energies(y, d).values())

    args = (q0, jnp.asarray(0.5), jnp.asarray(data.model.gravity), jnp.asarray(data.model.body_masses))
    check_grads(energy, args, order=1, modes=["rev"], eps=1e-6, atol=1e-3, rtol=2e-3)


def test_first_order_model_is_exact_at_its_point(problem):
    """The inner solves' model of the MJX quantities (``linearize_window``: ``jax.jacfwd`` of the
    inverse dynamics with the wrench maps' change folded in, MJX's point Jacobians for the
    positions) has, at its linearization point, the exact residuals and their exact derivative:
    the JVP of every term along a random direction of the motion, the contact and the subspace
    coefficients equals the JVP of the exact objective (MJX evaluated at the motion)."""
    y0, data = problem
    y0 = jnp.asarray(y0)
    rng = np.random.default_rng(3)
    y0 = y0 + 1e-3 * jnp.asarray(rng.normal(size=y0.shape))
    lin = ed.linearize_window(y0, data)
    t = jnp.asarray(rng.normal(size=y0.shape))
    exact = jax.jit(lambda y, t: jax.jvp(lambda x: ed.edit_residuals(x, data), (y,), (t,)))(y0, t)
    model = jax.jit(lambda y, t: jax.jvp(lambda x: ed.edit_residuals(x, data, lin), (y,), (t,)))(y0, t)
    for part, (a, b) in enumerate(zip(exact, model)):
        for k in a:
            scale = 1.0 + float(jnp.abs(a[k]).max(initial=0.0))
            np.testing.assert_allclose(np.asarray(b[k]), np.asarray(a[k]), rtol=0, atol=1e-8 * scale, err_msg=f"{k} {'value' if part == 0 else 'jvp'}")


def test_with_physics_rebuilds_the_windows_objective(problem):
    """``sensitivity.with_physics`` (the traceable path the implicit sensitivities differentiate)
    at the edit's own values gives the window's objective, term by term, and a heavier foot
    changes it."""
    from ddid_jax.edit import sensitivity as se
    from ddid_jax.model.skeleton import skeleton44

    y0, data = problem
    y0 = jnp.asarray(y0)
    base = skeleton44(1.75, 70.0)
    same = se.with_physics(data, base, mu=0.5)
    a, b = ed.energies(y0, data), ed.energies(y0, same)
    for k in a:
        assert float(b[k]) == pytest.approx(float(a[k]), rel=1e-12, abs=1e-12), k
    heavy = se.with_physics(data, base, mu=0.5, added_mass=(ed.AddedMass("calcn_r", 10.0),))
    assert float(heavy.model.total_mass) == pytest.approx(base.mass + 10.0)
    assert float(heavy.clip.weight_scale) == pytest.approx(float(data.clip.weight_scale) * (base.mass + 10.0) / base.mass)
    assert float(ed.energies(y0, heavy)["physical"]) != pytest.approx(float(a["physical"]))


def test_edit_result_file_reads_back_the_edited_body(case, tmp_path):
    """``write_edit_result`` stores the edited body (its gravity and the load's mass, centre of mass
    and inertia) with the motion and the accelerations its torques are of: ``read_result`` (what
    ``ddid export`` reads) gives them back exactly; the 44-DOF body has no .osim to export."""
    from ddid_jax.errors import InputError
    from ddid_jax.io.results import export_opensim, read_result
    from ddid_jax.kinematics import finite_differences
    from ddid_jax.edit.run import edit_summary, write_edit_result

    _, _, _, r = case
    path = write_edit_result(tmp_path / "edit.h5", r, edit_summary(r, "synthetic/walk"))
    back = read_result(path)
    assert back.kind == "ddid_jax.edit" and back.model.mass == pytest.approx(r.model.mass, rel=1e-14)
    for name in ("body_mass", "body_ipos", "body_inertia", "body_iquat"):
        np.testing.assert_array_equal(np.asarray(getattr(back.model.mjx_model, name)), np.asarray(getattr(r.model.mjx_model, name)))
    np.testing.assert_array_equal(np.asarray(back.model.gravity), np.asarray(r.model.gravity))
    np.testing.assert_array_equal(back.q, r.q)
    np.testing.assert_array_equal(back.qdd, finite_differences(r.q, float(r.time[1] - r.time[0]))[1])
    np.testing.assert_array_equal(back.estimate.tau, r.tau)
    np.testing.assert_array_equal(back.estimate.chi, r.chi)
    with pytest.raises(InputError, match=r"\.osim"):
        export_opensim(back, tmp_path / "osim")
    assert not (tmp_path / "osim").exists()


def test_dead_zone_frees_small_deviations_and_keeps_the_excess():
    """The planted-feet terms' tolerance (``EditConfig.floor_tolerance_m`` / ``slip_tolerance_m``):
    zero tolerance is the plain residual; within the tolerance next to nothing is left; beyond it
    the excess at full weight."""
    e = jnp.linspace(-0.02, 0.02, 41)
    np.testing.assert_array_equal(ed.dead_zone(e, 0.0), e)
    tol = 0.003
    r = np.asarray(ed.dead_zone(e, tol))
    inside, far = np.abs(np.asarray(e)) <= tol / 3, np.abs(np.asarray(e)) >= 5 * tol
    assert np.all(np.abs(r[inside]) <= 0.05 * tol)
    np.testing.assert_allclose(r[far], np.asarray(e)[far] - tol * np.sign(np.asarray(e)[far]), atol=1e-4 * tol)
    slope = np.asarray(jax.vmap(jax.grad(lambda x: ed.dead_zone(x, tol)))(e))
    assert np.all(slope >= 0) and np.all(slope <= 1) and slope[far].min() > 0.99
    assert np.isfinite(np.asarray(jax.grad(lambda x: ed.dead_zone(x, 0.0))(0.0)))
