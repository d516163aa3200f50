"""The DESIGN.md metrics against values computed by hand (no model, no JAX)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from ddid_jax.errors import InputError
from ddid_jax.evaluation import metrics as M

MASS = 50.0
G = 10.0
BW = MASS * G  # 500 N


def _chi(rows):
    """rows[t][foot] = (fx, fy, fz, cop_x, cop_z, tau_y)."""
    return np.asarray(rows, dtype=float)


Z = (0, 0, 0, 0, 0, 0)
GT = _chi(
    [
        [(10, 500, 0, 0.1, 0.2, 1.0), Z],
        [(0, 300, 0, 0.0, 0.0, 0.0), (0, 300, 0, 0.5, 0.1, 2.0)],
        [Z, (20, 600, -10, 1.0, 0.0, -1.0)],
    ]
)
EST = _chi(
    [
        [(13, 504, 0, 0.13, 0.24, 2.0), Z],  # |dF| = 5, |dcop| = 5 cm, dtau = 1
        [(0, 306, 8, 0.0, 0.0, 0.0), (0, 300, 0, 0.5, 0.1, 2.0)],  # |dF| = 10
        [Z, (500, 0, 0, 9.0, 9.0, 50.0)],  # left foot here is not scored
    ]
)
MASK = np.array([[True, True], [True, True], [True, False]])


def test_grf_err():
    # mean of (5, 0, 10, 0, 0) N over the 5 scored foot-frames, / 50 kg
    assert M.grf_err_n_per_kg(EST, GT, MASK, MASS) == pytest.approx(3.0 / 50.0, rel=1e-12)


def test_vgrf_rmse():
    # vertical errors (4, 0, 6, 0, 0) N: RMS sqrt(52 / 5), in % of 500 N
    assert M.vgrf_rmse_pct_bw(EST, GT, MASK, BW) == pytest.approx(100 * math.sqrt(10.4) / 500, rel=1e-12)


def test_cop_err_only_where_the_plate_foot_is_loaded():
    # loaded above 5 % BW (25 N): (t0, r) 5 cm, (t1, r) 0, (t1, l) 0
    assert M.cop_err_cm(EST, GT, MASK, BW) == pytest.approx(5.0 / 3.0, rel=1e-9)
    # raising the load threshold above 300 N keeps only (t0, r)
    assert M.cop_err_cm(EST, GT, MASK, BW, min_load_bw=0.7) == pytest.approx(5.0, rel=1e-9)
    assert math.isnan(M.cop_err_cm(EST, GT, MASK, BW, min_load_bw=2.0))


def test_free_moment_rmse():
    # errors (1, 0, 0, 0, 0) N m: RMS sqrt(1/5), / 50 kg
    assert M.free_moment_rmse_n_m_per_kg(EST, GT, MASK, MASS) == pytest.approx(math.sqrt(0.2) / 50, rel=1e-12)


def test_friction_violation_frac():
    chi = np.zeros((3, 2, 6))
    chi[0, 0, :3] = (0, 0, 0)  # no contact: not counted
    chi[0, 1, :3] = (8, 10, 0)  # on the cone (mu = 0.8): inside within the tolerance
    chi[1, 0, :3] = (8.1, 10, 0)  # outside
    chi[1, 1, :3] = (0, -1, 0)  # pulling on the floor
    chi[2, 0, :3] = (3, 10, 4)  # |F_h| = 5 < 8: inside
    chi[2, 1, :3] = (100, 1, 0)  # outside but not scored
    mask = np.array([[True, True], [True, True], [True, False]])
    assert M.friction_violation_frac(chi, mask) == pytest.approx(2 / 4)
    assert M.friction_violation_frac(chi, mask, mu=0.9) == pytest.approx(1 / 4)
    assert math.isnan(M.friction_violation_frac(np.zeros((2, 2, 6)), np.ones((2, 2), bool)))


NAMES = ("hip_flexion_r", "knee_angle_r", "lumbar_extension")
TAU_GT = np.zeros((4, 3))
TAU_EST = np.array([[1.0, 2, 0], [1, 0, 3], [0, 2, 0], [100, 100, 100]])
TAU_MASK = np.array([[True, True], [True, True], [True, True], [True, False]])  # frame 3 out


def test_tau_rmse_pooled_hka_and_per_joint():
    assert M.tau_rmse_n_m_per_kg(TAU_EST, TAU_GT, TAU_MASK, 2.0) == pytest.approx(math.sqrt(19 / 9) / 2, rel=1e-12)
    hka = M.hka_columns(NAMES)
    assert hka == [0, 1]
    assert M.tau_rmse_n_m_per_kg(TAU_EST, TAU_GT, TAU_MASK, 2.0, hka) == pytest.approx(
        math.sqrt(10 / 6) / 2, rel=1e-12
    )
    per = M.tau_rmse_per_joint(TAU_EST, TAU_GT, TAU_MASK, 2.0, NAMES)
    assert per == pytest.approx(
        {"hip_flexion_r": math.sqrt(2 / 3) / 2, "knee_angle_r": math.sqrt(8 / 3) / 2, "lumbar_extension": 0.5 * math.sqrt(3)}
    )


def _model(kinds=("rotational",) * 3 + ("translational",) * 3):
    return SimpleNamespace(
        coordinate_names=("pelvis_tilt", "pelvis_list", "pelvis_rotation", "pelvis_tx", "pelvis_ty", "pelvis_tz") + NAMES,
        coordinate_kinds=tuple(kinds) + ("rotational",) * 3,
        root_index=(0, 1, 2, 3, 4, 5),
        actuated_index=(6, 7, 8),
        gravity=np.array([0.0, -G, 0.0]),
    )


def test_root_residual_uses_the_translational_rows():
    r = np.array([[100.0, 100, 100, 3, 4, 0], [7, 7, 7, 0, 0, 12], [0, 0, 0, 1000, 0, 0]])
    mask = np.array([[True, True], [True, True], [False, True]])
    expected = 100 * math.sqrt((25 + 144) / 2) / 500
    rows = M.root_force_rows(_model())
    assert rows == [3, 4, 5]
    assert M.root_residual_pct_bw(r, mask, rows, BW) == pytest.approx(expected, rel=1e-12)
    # translations first: the force rows move with the coordinate kinds
    flipped = _model(("translational",) * 3 + ("rotational",) * 3)
    assert M.root_force_rows(flipped) == [0, 1, 2]
    assert M.root_residual_pct_bw(r[:, [3, 4, 5, 0, 1, 2]], mask, [0, 1, 2], BW) == pytest.approx(expected)


def test_score_trial_combines_the_metrics():
    T = 3
    tau_est = TAU_EST[:T]
    tau_gt = TAU_GT[:T]
    root = np.zeros((T, 6))
    root[:, 4] = [5.0, 0.0, 50.0]  # frame 2 has one foot unscored -> left out
    out = M.score_trial(EST, tau_est, GT, tau_gt, MASK, MASS, _model(), root, 0.3, compile_seconds=2.5)
    assert set(M.METRIC_KEYS) <= set(out)
    assert out["grf_err_n_per_kg"] == pytest.approx(0.06)
    assert out["vgrf_rmse_pct_bw"] == pytest.approx(100 * math.sqrt(10.4) / 500)
    assert out["cop_err_cm"] == pytest.approx(5 / 3)
    assert out["free_moment_rmse_n_m_per_kg"] == pytest.approx(math.sqrt(0.2) / 50)
    # frames 0 and 1 are scored: tau errors (1, 2, 0), (1, 0, 3)
    assert out["tau_rmse_n_m_per_kg"] == pytest.approx(math.sqrt(15 / 6) / MASS)
    assert out["tau_hka_rmse_n_m_per_kg"] == pytest.approx(math.sqrt(6 / 4) / MASS)
    assert out["tau_rmse_per_joint"]["lumbar_extension"] == pytest.approx(math.sqrt(9 / 2) / MASS)
    assert out["root_residual_pct_bw"] == pytest.approx(100 * math.sqrt(25 / 2) / BW)
    assert out["friction_violation_frac"] == 0.0
    assert out["seconds_per_frame"] == pytest.approx(0.1)
    assert out["compile_s"] == 2.5
    assert (out["frames"], out["scored_frames"], out["scored_foot_frames"]) == (3, 2, 5)
    # both scored frames load a foot: the support-frame residual is the same here ...
    assert out["root_residual_support_pct_bw"] == pytest.approx(out["root_residual_pct_bw"])
    # ... and leaves out a scored frame in which the estimate loads no foot (flight)
    flight = EST.copy()
    flight[1] = 0.0
    out = M.score_trial(flight, tau_est, GT, tau_gt, MASK, MASS, _model(), root, 0.3)
    assert out["root_residual_support_pct_bw"] == pytest.approx(100 * 5.0 / BW)


def test_medians_beside_the_means():
    """Each error metric's median over the same frames: here most scored foot-frames are exact."""
    T = 3
    root = np.zeros((T, 6))
    root[:, 4] = [5.0, 0.0, 50.0]
    out = M.score_trial(EST, TAU_EST[:T], GT, TAU_GT[:T], MASK, MASS, _model(), root, 0.3)
    assert set(M.MEDIAN_KEYS) <= set(out)
    assert "friction_violation_frac_median" not in out and "seconds_per_frame_median" not in out
    # loaded scored foot-frames' |dF| = (5, 10, 0) (the unloaded ones are left out); COP (5, 0, 0) cm
    assert out["grf_err_n_per_kg_median"] == pytest.approx(5.0 / MASS)
    assert out["cop_err_cm_median"] == 0.0
    assert out["vgrf_rmse_pct_bw_median"] == pytest.approx(100 * 4.0 / BW)  # |dFy| = (4, 6, 0)
    # per-frame torque RMS of the two scored frames: sqrt(5/3), sqrt(10/3)
    assert out["tau_rmse_n_m_per_kg_median"] == pytest.approx(0.5 * (math.sqrt(5 / 3) + math.sqrt(10 / 3)) / MASS)
    assert out["root_residual_pct_bw_median"] == pytest.approx(100 * 2.5 / BW)
    # a wild frame carries the mean, not the median
    n = 51
    gt = np.tile(GT[:1], (n, 1, 1))
    est = gt.copy()
    est[:, 0, 3] += 0.01  # 1 cm everywhere ...
    est[7, 0, 3] += 1.45  # ... and 146 cm once
    mask = np.ones((n, 2), bool)
    tau = np.zeros((n, 3))
    out = M.score_trial(est, tau, gt, tau, mask, MASS, _model(), np.zeros((n, 6)), 0.3)
    assert out["cop_err_cm"] == pytest.approx((50 * 1.0 + 146.0) / n)
    assert out["cop_err_cm_median"] == pytest.approx(1.0)


def test_score_trial_rejects_bad_shapes():
    root = np.zeros((3, 6))
    with pytest.raises(InputError, match="actuated"):
        M.score_trial(EST, np.zeros((3, 9)), GT, np.zeros((3, 9)), MASK, MASS, _model(), root, 1.0)
    with pytest.raises(InputError, match="mask"):
        M.score_trial(EST, TAU_EST[:3], GT, TAU_GT[:3], MASK.astype(int), MASS, _model(), root, 1.0)
    with pytest.raises(InputError, match=r"\(T, 2, 6\)"):
        M.grf_err_n_per_kg(EST[..., :5], GT, MASK, MASS)
    with pytest.raises(InputError, match="mass_kg"):
        M.grf_err_n_per_kg(EST, GT, MASK, 0.0)


def test_external_coronal_moment_adduction_positive_both_sides():
    """Standing, weight passing medial to each hip: an adduction moment, positive on both sides;
    the value is the vertical force times the lateral lever arm, whatever the heading."""
    from ddid_jax.evaluation.metrics import external_coronal_moment

    for psi in (0.0, 0.7):
        c, s = np.cos(psi), np.sin(psi)
        lateral = np.array([s, 0.0, c])  # +Z (the subject's right) rotated by the heading
        hip = np.stack([0.1 * lateral, -0.1 * lateral])[None] + np.array([0.0, 0.9, 0.0])  # r, l
        cop = np.stack([0.02 * lateral, -0.02 * lateral])  # medial of each hip by 8 cm
        chi = np.zeros((1, 2, 6))
        chi[0, :, 1] = 400.0
        chi[0, :, 3], chi[0, :, 4] = cop[:, 0], cop[:, 2]
        m = external_coronal_moment(chi, hip, np.array([[c, s]]), np.zeros(2))
        np.testing.assert_allclose(m, [[0.08 * 400.0, 0.08 * 400.0]], rtol=1e-12)
        # the COP lateral of the hip: abduction, negative
        chi[0, :, 3], chi[0, :, 4] = 2 * hip[0, :, 0], 2 * hip[0, :, 2]
        assert np.all(external_coronal_moment(chi, hip, np.array([[c, s]]), np.zeros(2)) < 0)


def test_band_coverage_counts_each_component_of_the_loaded_scored_feet():
    T = 4
    gt = np.zeros((T, 2, 6))
    gt[:, 0, 1] = 600.0  # right foot loaded on the plate
    est = gt.copy()
    sd = np.zeros((T, 2, 6))
    sd[:, 0] = [10.0, 10.0, 10.0, 0.01, 0.01, 1.0]
    # vertical errors of 0.5, 1.5, 2.5, 5 standard deviations; fx inside, fz outside; COP x inside
    est[:, 0, 1] += np.array([0.5, 1.5, 2.5, 5.0]) * 10.0
    est[:, 0, 2] += 30.0
    est[:, 0, 4] += 0.05
    mask = np.ones((T, 2), bool)
    mask[3] = False  # frame 3 not scored
    loaded = np.zeros((T, 2), bool)
    loaded[:, 0] = True
    c68 = M.band_coverage(est, sd, gt, mask, loaded, 700.0, M.COVERAGE_LEVELS["coverage_68"])
    c95 = M.band_coverage(est, sd, gt, mask, loaded, 700.0, M.COVERAGE_LEVELS["coverage_95"])
    assert c68["vertical_force"] == pytest.approx(1 / 3) and c95["vertical_force"] == pytest.approx(2 / 3)
    assert c95["horizontal_force"] == 0.5 and c95["cop"] == 0.5 and c95["free_moment"] == 1.0
    assert M.band_coverage(est, sd, gt, mask, None, 700.0, 1.0) == c68  # loaded from the bands
    n = M.band_coverage(est, sd, gt, mask, loaded, 700.0, 1.0, counts=True)
    assert n == {"vertical_force": 3, "horizontal_force": 6, "cop": 6, "free_moment": 3}
    # torques: only the entries whose band is above 0 count, on frames where both feet are scored
    tau_gt = np.zeros((T, 2))
    tau_est = np.array([[0.5, 1e-9], [3.0, 0.0], [0.1, 0.0], [9.0, 0.0]])
    tau_sd = np.array([[1.0, 0.0]] * T)
    got = M.band_coverage(est, sd, gt, mask, loaded, 700.0, 1.96, tau_est=tau_est, tau_std=tau_sd, tau_gt=tau_gt)
    assert got["torque"] == pytest.approx(2 / 3)
    nan_sd = sd.copy()
    nan_sd[0] = np.nan  # frame 0 has no band: left out, not counted as a miss
    got = M.band_coverage(est, nan_sd, gt, mask, loaded, 700.0, M.COVERAGE_LEVELS["coverage_95"])
    assert got["vertical_force"] == pytest.approx(1 / 2)
    empty = M.band_coverage(est, sd, gt, np.zeros((T, 2), bool), loaded, 700.0, 1.0)
    assert all(math.isnan(v) for v in empty.values())
    with pytest.raises(InputError):
        M.band_coverage(est, sd[:2], gt, mask, loaded, 700.0, 1.0)
