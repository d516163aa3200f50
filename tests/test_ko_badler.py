"""Ko & Badler single-frame inverse dynamics (ddid_jax.baselines.ko_badler).

Every reference here is computed on the host with MuJoCo's C engine (``mj_inverse``,
``mj_jac``, ``mj_fullM``) through the model's coordinate map, independently of the MJX code
under test. All calls of ``solve_ko_badler`` use one clip length, so it compiles once.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from conftest import real_trial
from ddid_jax import contact as C
from ddid_jax.baselines import ankle_body_ids, solve_ko_badler
from ddid_jax.errors import InputError

TRIAL = "OpenSimGait2354_Walk/subject01/walk1"
#: MJX against MuJoCo C on generalized forces of ~1e3 N (N, N m); measured ~2e-13.
GEN_TOL = 1e-8
#: Contact recovered in single support: force (N), COP (m), free moment (N m).
FORCE_TOL_N = 1e-8
COP_TOL_M = 1e-12
MOMENT_TOL_N_M = 1e-9

pytestmark = [pytest.mark.shared, pytest.mark.xdist_group(name="gait2354")]


class HostDynamics:
    """Coordinate-level inverse dynamics with MuJoCo C (J^T (M qacc + bias - J_c^T w))."""

    def __init__(self, model, q, qd, qdd):
        self.model = model
        cm = model.cmap
        lift = jax.jit(jax.vmap(cm.lift))
        self.qpos, self.qvel, self.qacc = (np.asarray(a) for a in lift(*(jnp.asarray(x) for x in (q, qd, qdd))))
        self.J = np.asarray(jax.jit(jax.vmap(cm.jacobian))(jnp.asarray(q)))  # (T, nv, nc)
        self.d = mujoco.MjData(model.mj_model)

    def frame(self, t, qacc=None):
        m, d = self.model.mj_model, self.d
        d.qpos[:], d.qvel[:] = self.qpos[t], self.qvel[t]
        d.qacc[:] = self.qacc[t] if qacc is None else qacc
        mujoco.mj_inverse(m, d)
        return d

    def point(self, d, bp):
        b, p = bp
        return d.xpos[b] + d.xmat[b].reshape(3, 3) @ np.asarray(p)

    def generalized(self, t, force=None, cop=None, free_moment=None, qacc=None):
        m = self.model.mj_model
        d = self.frame(t, qacc)
        qfrc = d.qfrc_inverse.copy()
        if force is not None:
            for k, foot in enumerate(self.model.feet):
                jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
                mujoco.mj_jac(m, d, jacp, jacr, np.asarray(cop[k], float), foot.body_id)
                qfrc -= jacp.T @ force[k] + jacr.T @ np.array([0.0, free_moment[k], 0.0])
        return self.J[t].T @ qfrc

    def consistent_qdd(self, t, qdd, force, cop, free_moment):
        """``qdd`` with its root part changed so that the root rows of Eq. 3 vanish."""
        m = self.model.mj_model
        root = list(self.model.root_index)
        g0 = self.generalized(t, force, cop, free_moment)
        M = np.zeros((m.nv, m.nv))
        if hasattr(self.d, "qM"):  # MuJoCo < 4: mj_fullM(m, dst, qM)
            mujoco.mj_fullM(m, M, self.d.qM)
        else:  # MuJoCo >= 4: mj_fullM(m, d, dst)
            mujoco.mj_fullM(m, self.d, M)
        A = (self.J[t].T @ M @ self.J[t][:, root])[root]
        delta = np.linalg.solve(A, -g0[root])
        out = qdd.copy()
        out[root] += delta
        return out


@pytest.fixture(scope="module")
def setup():
    model, trial = real_trial("gait2354", TRIAL)
    host = HostDynamics(model, trial.q, trial.qd, trial.qdd)
    return model, trial, host


@pytest.fixture(scope="module")
def synthetic(setup):
    """The trial's poses and rates with root accelerations made consistent with a known
    right-foot contact (left foot unloaded)."""
    model, trial, host = setup
    T = trial.q.shape[0]
    bw = model.mass * 9.80665
    h = trial.cop_height
    qdd = trial.qdd.copy()
    truth = np.zeros((T, 2, 6))
    for t in range(T):
        d = host.frame(t)
        pts = np.array([host.point(d, bp) for bp in model.feet[0].contact_points])
        # a COP well inside the right foot's support polygon (a convex combination of its points)
        w = np.full(len(pts), 0.5 / len(pts))
        w[(t // 10) % len(pts)] += 0.5
        inner = w @ pts
        force = np.array([[0.08 * np.sin(0.1 * t), 1.0 + 0.2 * np.cos(0.05 * t), -0.03], [0, 0, 0]]) * bw
        cop = np.array([[inner[0], h[0], inner[2]], [0.0, h[1], 0.0]])
        tz = np.array([2.0 * np.sin(0.07 * t), 0.0])
        qdd[t] = host.consistent_qdd(t, trial.qdd[t], force, cop, tz)
        truth[t] = np.concatenate([force, cop[:, [0]], cop[:, [2]], tz[:, None]], axis=1)
    synth_host = HostDynamics(model, trial.q, trial.qd, qdd)
    # the construction really is consistent (root rows of the host ID vanish)
    t = T // 2
    g = synth_host.generalized(t, truth[t, :, :3], np.stack([truth[t, :, 3], h, truth[t, :, 4]], 1), truth[t, :, 5])
    assert np.abs(g[list(model.root_index)]).max() < GEN_TOL
    return qdd, truth, synth_host


def _cop3(chi, h):
    return np.stack([chi[..., 3], np.broadcast_to(h, chi.shape[:-1]), chi[..., 4]], axis=-1)


def test_single_support_recovers_the_contact_exactly(setup, synthetic):
    model, trial, _ = setup
    qdd, truth, host = synthetic
    T = trial.q.shape[0]
    contact = np.tile([True, False], (T, 1))
    res = solve_ko_badler(model, trial.q, trial.qd, qdd, contact, trial.cop_height)
    chi = np.asarray(res.chi)
    np.testing.assert_allclose(chi[:, 0, :3], truth[:, 0, :3], atol=FORCE_TOL_N)
    np.testing.assert_allclose(chi[:, 0, 3:5], truth[:, 0, 3:5], atol=COP_TOL_M)
    np.testing.assert_allclose(chi[:, 0, 5], truth[:, 0, 5], atol=MOMENT_TOL_N_M)
    np.testing.assert_array_equal(chi[:, 1, [0, 1, 2, 5]], 0.0)
    np.testing.assert_allclose(np.asarray(res.root_residual), 0.0, atol=GEN_TOL)
    np.testing.assert_array_equal(np.asarray(res.share), np.tile([1.0, 0.0], (T, 1)))
    # joint torques = inverse dynamics with the recovered contact (MuJoCo C reference)
    for t in range(0, T, 15):
        ref = host.generalized(t, chi[t, :, :3], _cop3(chi[t], trial.cop_height), chi[t, :, 5])
        np.testing.assert_allclose(np.asarray(res.tau[t]), ref[list(model.actuated_index)], atol=GEN_TOL)


def test_double_support_split_by_ankle_distance(setup, synthetic):
    model, trial, _ = setup
    qdd, truth, host = synthetic
    T = trial.q.shape[0]
    # unbounded (the original): the second foot's COP may leave its polygon, but the total
    # wrench is reproduced exactly
    res = solve_ko_badler(model, trial.q, trial.qd, qdd, np.ones((T, 2), bool), trial.cop_height, bound_cop=False)
    chi, share = np.asarray(res.chi), np.asarray(res.share)
    np.testing.assert_allclose(np.asarray(res.root_residual), 0.0, atol=GEN_TOL)
    np.testing.assert_allclose(chi[:, :, :3].sum(axis=1), truth[:, 0, :3], atol=FORCE_TOL_N)
    ankles = ankle_body_ids(model)
    assert [model.body_names[b] for b in ankles] == ["talus_r", "talus_l"]
    for t in range(0, T, 10):
        d = host.frame(t)
        com = d.subtree_com[0]
        dist = [np.linalg.norm((d.xpos[b] - com)[[0, 2]]) for b in ankles]
        assert share[t, 0] == pytest.approx(dist[1] / (dist[0] + dist[1]), abs=1e-12)  # closer foot carries more
        np.testing.assert_allclose(chi[t, :, :3], share[t][:, None] * truth[t, 0, :3], atol=FORCE_TOL_N)
        # free moments split like the force; the COPs stay on their own foot
        assert chi[t, 0, 5] * share[t, 1] == pytest.approx(chi[t, 1, 5] * share[t, 0], abs=1e-9)
        ref = host.generalized(t, chi[t, :, :3], _cop3(chi[t], trial.cop_height), chi[t, :, 5])
        np.testing.assert_allclose(np.asarray(res.tau[t]), ref[list(model.actuated_index)], atol=GEN_TOL)


def test_the_cop_stays_on_the_foot(setup, synthetic):
    """A contact whose COP lies outside the foot: bounded, the COP is moved onto the support
    polygon and the moment it cannot carry is left at the root; unbounded (``bound_cop=False``),
    the original recovers the COP off the foot and leaves no root residual."""
    model, trial, host = setup
    T = trial.q.shape[0]
    bw = model.mass * 9.80665
    h = trial.cop_height
    t = T // 3
    d = host.frame(t)
    pts = np.array([host.point(d, bp) for bp in model.feet[0].contact_points])
    far = pts.mean(0) + np.array([0.0, 0.0, 0.25])  # 25 cm beside the foot
    force = np.array([[0.02, 0.6, 0.0], [0, 0, 0]]) * bw
    cop = np.array([[far[0], h[0], far[2]], [0.0, h[1], 0.0]])
    qdd = trial.qdd.copy()
    qdd[t] = host.consistent_qdd(t, trial.qdd[t], force, cop, np.zeros(2))
    contact = np.tile([True, False], (T, 1))
    free = solve_ko_badler(model, trial.q, trial.qd, qdd, contact, h, bound_cop=False)
    np.testing.assert_allclose(np.asarray(free.chi)[t, 0, 3:5], [far[0], far[2]], atol=1e-9)
    np.testing.assert_allclose(np.asarray(free.root_residual)[t], 0.0, atol=GEN_TOL)
    res = solve_ko_badler(model, trial.q, trial.qd, qdd, contact, h)
    chi = np.asarray(res.chi)[t]
    assert C.distance_outside_polygon(chi[0, 3:5], pts[:, [0, 2]]) < 1e-12
    np.testing.assert_allclose(chi[0, :3], force[0], atol=FORCE_TOL_N)  # the force is the motion's
    rr = np.asarray(res.root_residual)[t]
    assert np.abs(rr).max() > 10.0  # N m: the moment the foot cannot carry
    # torques and root residual = inverse dynamics with that contact (MuJoCo C reference)
    synth = type(host)(model, trial.q, trial.qd, qdd)
    ref = synth.generalized(t, chi[:, :3], _cop3(chi, h), chi[:, 5])
    np.testing.assert_allclose(rr, ref[list(model.root_index)], atol=GEN_TOL)
    np.testing.assert_allclose(np.asarray(res.tau[t]), ref[list(model.actuated_index)], atol=GEN_TOL)


def test_real_walk_contact_frames_are_consistent_and_flight_is_free(setup):
    model, trial, host = setup
    T = trial.q.shape[0]
    contact = C.labels_from_forces(trial.chi)
    res = solve_ko_badler(model, trial.q, trial.qd, trial.qdd, contact, trial.cop_height)
    rr = np.asarray(res.root_residual)
    assert contact.any(axis=1).all()  # treadmill walk: never in flight
    # every loaded foot's COP on its support polygon; where the unbounded balance put it there
    # too, the root rows vanish
    free = np.asarray(solve_ko_badler(model, trial.q, trial.qd, trial.qdd, contact, trial.cop_height,
                                      bound_cop=False).chi)
    chi = np.asarray(res.chi)
    kept = np.ones(T, bool)
    for t in range(T):
        d = host.frame(t)
        for k, foot in enumerate(model.feet):
            if contact[t, k]:
                pts = np.array([host.point(d, bp) for bp in foot.contact_points])[:, [0, 2]]
                assert C.distance_outside_polygon(chi[t, k, 3:5], pts) < 1e-9, (t, k)
                kept[t] &= C.distance_outside_polygon(free[t, k, 3:5], pts) < 1e-9
    assert kept.any()
    np.testing.assert_allclose(rr[kept], 0.0, atol=GEN_TOL)
    # the estimate is close to the plates where one foot carries the body (single support)
    single = contact.sum(axis=1) == 1
    est, gt = np.asarray(res.chi), trial.chi
    err = np.linalg.norm(est[..., :3] - gt[..., :3], axis=-1)[single].mean() / model.mass
    assert err < 2.0, err  # N/kg; kinematics vs plates disagree by ~0.3-0.8 N/kg in walking
    # flight everywhere: no contact, the root rows are those of inverse dynamics without contact
    res0 = solve_ko_badler(model, trial.q, trial.qd, trial.qdd, np.zeros((T, 2), bool), trial.cop_height)
    np.testing.assert_array_equal(np.asarray(res0.chi)[..., [0, 1, 2, 5]], 0.0)
    for t in (0, T // 2):
        free = host.generalized(t)
        np.testing.assert_allclose(np.asarray(res0.root_residual[t]), free[list(model.root_index)], atol=GEN_TOL)


def test_inputs_are_checked_before_tracing(setup):
    model, trial, _ = setup
    T = trial.q.shape[0]
    ok = np.ones((T, 2), bool)
    with pytest.raises(InputError, match="contact"):
        solve_ko_badler(model, trial.q, trial.qd, trial.qdd, ok.astype(int), trial.cop_height)
    with pytest.raises(InputError, match=r"\(T, 23\)"):
        solve_ko_badler(model, trial.q[:, :3], trial.qd, trial.qdd, ok, trial.cop_height)
    with pytest.raises(InputError, match="cop_height"):
        solve_ko_badler(model, trial.q, trial.qd, trial.qdd, ok, [0.0])
    bad = trial.qdd.copy()
    bad[3, 2] = np.nan
    with pytest.raises(InputError, match="qdd"):
        solve_ko_badler(model, trial.q, trial.qd, bad, ok, trial.cop_height)
