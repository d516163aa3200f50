"""ddid_jax.evaluation.plausibility: absurd estimates are flagged per frame with the reason;
plausible ones are not."""

from __future__ import annotations

import numpy as np

from ddid_jax.evaluation.plausibility import check_estimate

MASS, G = 70.0, 9.80665
BW = MASS * G


def _walk(T=50):
    force = np.zeros((T, 2, 3))
    force[:, 0, 1] = BW * (0.6 + 0.4 * np.sin(np.linspace(0, np.pi, T)))
    force[:, 1, 1] = BW * 0.4
    force[:, :, 0] = 0.1 * force[:, :, 1]
    torques = np.full((T, 4), 60.0)
    root = np.zeros((T, 6))
    root[:, 3:] = 0.01 * BW
    return force, torques, root


def check(force, torques, root, kinds=("rotational",) * 4):
    return check_estimate(force, torques, root, mass_kg=MASS, gravity=G, coordinate_kinds=kinds,
                          root_force_rows=(3, 4, 5))


def test_plausible_walk_passes():
    out = check(*_walk())
    assert out.n_failed == 0 and out.reasons == ()


def test_each_absurdity_is_flagged_with_its_frames():
    force, torques, root = _walk()
    force[10:13, 0, 1] = 30 * BW  # 30 body weights
    torques[20, 2] = 142.0 * MASS  # 142 N m/kg
    root[30:32, 4] = 0.8 * BW  # most of the body weight missing with the feet loaded
    force[40, 1, 1] = -0.2 * BW  # pulling on the ground
    torques[45, 0] = np.nan
    out = check(force, torques, root)
    assert set(np.flatnonzero(out.failed)) == {10, 11, 12, 20, 30, 31, 40, 45}
    text = " | ".join(out.reasons)
    assert "vertical force above 6 body weights in 3 frame(s) (10-12)" in text
    assert "joint torque above 8 N m/kg in 1 frame(s) (20)" in text
    assert "root residual above 50 % of body weight" in text and "(30-31)" in text
    assert "pulls on the ground" in text and "non-finite" in text


def test_flight_root_residual_is_not_judged():
    force, torques, root = _walk()
    force[5:8] = 0.0  # flight: no contact can supply the root rows
    root[5:8, 4] = BW
    assert check(force, torques, root).n_failed == 0


def test_translational_coordinates_have_their_own_bound():
    force, torques, root = _walk()
    torques[:, 3] = 20.0 * MASS  # 20 N/kg on a translational coordinate: plausible
    kinds = ("rotational", "rotational", "rotational", "translational")
    assert check(force, torques, root, kinds).n_failed == 0
    torques[3, 3] = 40.0 * MASS
    assert list(np.flatnonzero(check(force, torques, root, kinds).failed)) == [3]


def test_every_method_is_checked_in_run_method():
    """The one solve path marks absurd frames failed, with the reason, whatever the method."""
    from ddid_jax.evaluation.protocols import Estimate, Method, SolveInput, run_method
    from ddid_jax.model.skeleton import skeleton44

    model = skeleton44(1.75, MASS)
    T, na = 20, len(model.actuated_index)
    chi = np.zeros((T, 2, 6))
    chi[:, :, 1] = 0.5 * BW
    chi[5, 0, 1] = 30 * BW  # the bug of issue 21: 30 body weights, "successful"
    absurd = Method("absurd", False, lambda x: Estimate(chi=chi, tau=np.zeros((T, na)), root_residual=np.zeros((T, 6))), "")
    x = SolveInput(name="t", model=model, q=np.zeros((T, model.nc)), qd=np.zeros((T, model.nc)),
                   qdd=np.zeros((T, model.nc)), fps=100.0, contact=np.ones((T, 2), bool), cop_height=np.zeros(2),
                   mass_kg=MASS, height_m=1.75)
    est = run_method(absurd, x)
    assert list(np.flatnonzero(est.failed_frames)) == [5]
    assert est.frame_status[5].startswith("implausible: total vertical force above 6 body weights")
    assert est.failure_reasons and est.to_dict()["failure_reasons"] == list(est.failure_reasons)
