"""Contact states, labels, friction pyramid and contact points (ddid_jax.contact)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from jax.test_util import check_grads

from conftest import DATA, load_case
from ddid_jax import contact as C
from ddid_jax.errors import InputError

TRIAL = "OpenSimGait2354_Walk/subject01/walk1"
#: Per-frame agreement of kinematic with force-plate labels that this treadmill walk must reach
#: (0.955 measured when the options were chosen; 0.93-0.99 on the 10 development trials).
MIN_AGREEMENT = 0.93
#: Contact point positions (m) and velocities (m/s) against MuJoCo's C kinematics.
POS_TOL_M = 1e-10
VEL_TOL_M_S = 1e-6


# ------------------------------------------------------------------------------------------------
# Pure functions
# ------------------------------------------------------------------------------------------------
def test_primitive_codes_round_trip():
    contact = np.array([[False, False], [True, False], [False, True], [True, True]])
    codes = C.primitive_codes(contact)
    assert codes.tolist() == [C.FLIGHT, C.RIGHT, C.LEFT, C.DOUBLE] == [0, 1, 2, 3]
    assert [C.PRIMITIVES[k] for k in codes] == ["flight", "right", "left", "double"]
    np.testing.assert_array_equal(C.contact_from_codes(codes), contact)
    np.testing.assert_array_equal(np.asarray(C.primitive_codes(jnp.asarray(contact))), codes)
    with pytest.raises(InputError, match=r"\(T, 2\)"):
        C.primitive_codes(contact[:, :1])


def test_labels_from_forces_threshold():
    chi = np.zeros((3, 2, 6))
    chi[:, 0, 1] = [20.0, 20.001, 500.0]
    chi[:, 1, 1] = [-5.0, 19.0, 21.0]
    np.testing.assert_array_equal(
        C.labels_from_forces(chi), [[False, False], [True, False], [True, True]]
    )
    np.testing.assert_array_equal(C.labels_from_forces(chi, threshold_n=100.0)[:, 0], [False, False, True])
    with pytest.raises(InputError, match=r"\(T, 2, 6\)"):
        C.labels_from_forces(chi[..., :3])


@pytest.mark.parametrize("mu", [0.8, 0.2, 0.05])
def test_friction_basis_spans_the_inscribed_pyramid(mu):
    B = np.asarray(C.friction_basis(mu))
    assert B.shape == (4, 3)
    np.testing.assert_allclose(np.linalg.norm(B, axis=1), 1.0, atol=1e-15)
    # every edge lies on the cone |F_h| = mu F_v, Y up, along +X, +Z, -X, -Z
    np.testing.assert_allclose(np.linalg.norm(B[:, [0, 2]], axis=1), mu * B[:, 1], atol=1e-15)
    np.testing.assert_allclose(B[:, [0, 2]] / B[:, 1:2], mu * np.array([[1, 0], [0, 1], [-1, 0], [0, -1]]), atol=1e-15)
    # non-negative combinations stay inside the cone; the pyramid's face midpoints are strictly inside
    w = np.random.default_rng(0).uniform(0, 1, (200, 4))
    f = w @ B
    assert (np.linalg.norm(f[:, [0, 2]], axis=1) <= mu * f[:, 1] + 1e-12).all()
    mid = 0.5 * (B[0] + B[1])
    assert np.linalg.norm(mid[[0, 2]]) < mu * mid[1]


def test_friction_basis_is_differentiable_in_mu():
    check_grads(lambda mu: C.friction_basis(mu), (0.8,), order=2, modes=["fwd", "rev"])


def test_point_forces_wrench_by_hand():
    points = jnp.array([[0.1, 0.0, 0.0], [0.0, 0.0, 0.2]])
    forces = jnp.array([[0.0, 100.0, 10.0], [5.0, 50.0, 0.0]])
    cop = jnp.array([0.0, 0.0, 0.0])
    force, tau = C.point_forces_wrench(points, forces, cop)
    np.testing.assert_allclose(force, [5.0, 150.0, 10.0])
    # (r x f)_y = r_z f_x - r_x f_z: point 1: 0 - 0.1 * 10 = -1; point 2: 0.2 * 5 - 0 = 1
    assert float(tau) == pytest.approx(0.0, abs=1e-14)
    _, tau2 = C.point_forces_wrench(points, forces, jnp.array([0.0, 0.0, 0.1]))
    # COP moved 0.1 along +z: r1 = (0.1, 0, -0.1) gives -1, r2 = (0, 0, 0.1) gives 0.5
    assert float(tau2) == pytest.approx((-0.1 * 0.0 - 0.1 * 10.0) + (0.1 * 5.0 - 0.0), abs=1e-14)


def test_hysteresis_and_bout_lengths():
    enter = np.array([0, 0, 1, 1, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0], bool)
    stay = np.array([0, 1, 1, 1, 1, 1, 0, 1, 1, 0, 1, 1, 1, 0, 1, 1], bool)
    # stay runs [1, 6) with enter -> contact; [7, 9) no enter -> not; [10, 13) with enter -> contact
    out = C._hysteresis(enter, stay, min_contact=1, min_gap=1)
    np.testing.assert_array_equal(out, [0, 1, 1, 1, 1, 1, 0, 0, 0, 0, 1, 1, 1, 0, 0, 0])
    # gaps shorter than 5 frames are filled (not at the trial's ends), bouts shorter than 6 dropped
    out = C._hysteresis(enter, stay, min_contact=1, min_gap=5)
    np.testing.assert_array_equal(out, [0] + [1] * 12 + [0, 0, 0])
    out = C._hysteresis(enter, stay, min_contact=4, min_gap=1)
    np.testing.assert_array_equal(out, [0, 1, 1, 1, 1, 1] + [0] * 10)


def test_options_are_checked():
    with pytest.raises(InputError, match="height_on"):
        C.KinematicContactOptions(height_on=0.05, height_off=0.03)
    with pytest.raises(InputError, match="speed_on"):
        C.KinematicContactOptions(speed_on=0.0)


# ------------------------------------------------------------------------------------------------
# On a real trial (../shared/data)
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def walk():
    if not DATA.is_dir():
        pytest.skip(f"../shared/data not found at {DATA}")
    from ddid_jax.io.importer import discover_trials, import_trial

    model = load_case("gait2354")
    files = next(t for t in discover_trials(DATA)[0] if t.name == TRIAL)
    trial, _ = import_trial(files, model)
    return model, trial


@pytest.mark.shared
def test_contact_points_against_mujoco_c(walk):
    model, trial = walk
    q, qd = trial.q[::10], trial.qd[::10]
    # the host kinematics (MuJoCo C) the labels use, and the differentiable JAX one (jvp of MJX
    # kinematics) that the editor differentiates: the same points and velocities
    pos, vel = C._point_kinematics_sequence(model, trial.q, trial.qd)
    pos, vel = pos[::10], vel[::10]
    jax_pos, jax_vel = jax.jit(jax.vmap(lambda a, b: C.contact_point_kinematics(model, a, b)))(jnp.asarray(q[::5]), jnp.asarray(qd[::5]))
    np.testing.assert_allclose(np.asarray(jax_pos), pos[::5], rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(jax_vel), vel[::5], rtol=0, atol=1e-9)
    qpos_fn = jax.jit(jax.vmap(model.cmap.qpos))
    h = 1e-6
    mj, d = model.mj_model, mujoco.MjData(model.mj_model)

    def points(qq):
        out = []
        for qp in np.asarray(qpos_fn(jnp.asarray(qq))):
            d.qpos[:] = qp
            mujoco.mj_kinematics(mj, d)
            out.append(
                [[d.xpos[b] + d.xmat[b].reshape(3, 3) @ np.asarray(p) for b, p in f.contact_points] for f in model.feet]
            )
        return np.asarray(out)

    np.testing.assert_allclose(pos, points(q), atol=POS_TOL_M)
    fd = (points(q + h * qd) - points(q - h * qd)) / (2 * h)
    np.testing.assert_allclose(vel, fd, atol=VEL_TOL_M_S)
    assert pos.shape == (len(q), 2, len(model.feet[0].contact_points), 3)


@pytest.mark.shared
def test_kinematic_labels_agree_with_the_plates(walk):
    model, trial = walk
    detail = C.kinematic_contact_detail(model, trial.q, trial.qd, trial.fps)
    plates = C.labels_from_forces(trial.chi)
    agreement = C.label_agreement(detail.contact, plates, trial.measured)
    assert agreement >= MIN_AGREEMENT, agreement
    # a treadmill: the support surface moves backward at the belt speed (about 1.1 m/s)
    assert -1.3 < detail.surface_velocity[0] < -0.9 and detail.surface_velocity[1] == 0.0
    # both feet have stance and swing; every walking primitive but flight appears
    codes = set(C.primitive_codes(detail.contact).tolist())
    assert {C.RIGHT, C.LEFT, C.DOUBLE} <= codes
    np.testing.assert_array_equal(
        C.labels_from_kinematics(model, trial.q, trial.qd, trial.fps, surface_velocity=detail.surface_velocity),
        detail.contact,
    )
    with pytest.raises(InputError, match=r"\(T, 23\)"):
        C.labels_from_kinematics(model, trial.q[:, :5], trial.qd, trial.fps)
