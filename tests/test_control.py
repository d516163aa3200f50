"""Sampling-based control (``ddid_jax.control``): the simulatable body, SAMCON, ``ddid control``.

The body is the 44-DOF skeleton and the reference a walk of the embedded synthetic library (no
../shared needed); one test builds the simulatable bodies of the OpenSim models of the dev walks.
"""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

import ddid_jax

ddid_jax.configure()

from ddid_jax.api import Database, ground_truth, synthetic_database  # noqa: E402
from ddid_jax.baselines.ko_badler import solve_ko_badler  # noqa: E402
from ddid_jax.contact import contact_points_world  # noqa: E402
from ddid_jax.control.samcon import Reference, Rollouts, SamconConfig, samcon  # noqa: E402
from ddid_jax.control.sim import simulation_body  # noqa: E402
from ddid_jax.errors import InputError, ModelError  # noqa: E402
from ddid_jax.model.skeleton import skeleton44  # noqa: E402

pytestmark = pytest.mark.xdist_group(name="control")

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
WALK = "SyntheticValid/s1/walk_slow"


@pytest.fixture(scope="module")
def walk_db(tmp_path_factory):
    return synthetic_database(tmp_path_factory.mktemp("ctrl") / "walks.h5", motions=["walk"], duration_s=0.6)


@pytest.fixture(scope="module")
def walk(walk_db):
    with Database(walk_db) as d:
        return d.load_trial(WALK)


def _stance(model):
    """A standing pose of the skeleton with both feet flat on the floor at height 0, and the
    floor height under it."""
    q = model.default_q()
    pts = np.asarray(contact_points_world(model, q))
    q[list(model.coordinate_names).index("pelvis_ty")] -= float(pts[..., 1].min())
    return q


def test_standing_body_stays_up_with_gravity_feedforward():
    model = skeleton44(1.75, 70.0)
    q0 = _stance(model)
    pts = np.asarray(contact_points_world(model, q0))
    com_x = _com(model, q0)[0]
    assert pts[..., 0].min() < com_x < pts[..., 0].max(), "the stance pose must have its centre of mass over the feet"
    sim = simulation_body(model, floor_height=0.0)
    T = 4
    z = np.zeros((T, model.nc))
    kb = solve_ko_badler(model, np.repeat(q0[None], T, 0), z, z, np.ones((T, 2), bool), np.zeros(2))
    ff = np.asarray(kb.tau)[0]
    steps = int(round(2.0 / sim.mj.opt.timestep))
    ro = Rollouts(sim, threads=1)
    try:
        start = ro.state(*sim.state_of(q0, np.zeros_like(q0)))
        target = np.repeat(q0[None, sim.actuated], steps, 0)
        held = ro.split(ro.run(start[None], sim.controls(target, np.repeat(ff[None], steps, 0))[None])[0])[0]
        pd_only = ro.split(ro.run(start[None], sim.controls(target)[None])[0])[0]
    finally:
        ro.close()
    q_end = sim.coordinates(held[-1])
    iy = list(model.coordinate_names).index("pelvis_ty")
    assert abs(q_end[iy] - q0[iy]) < 0.02  # the pelvis stays within 2 cm of its height for 2 s
    held_dev = np.degrees(np.max(np.abs(q_end[sim.actuated] - q0[sim.actuated])))
    assert held_dev < 1.5
    # the feed-forward carries the weight: PD alone sags several times further (the test can fail)
    pd_dev = np.degrees(np.max(np.abs(sim.coordinates(pd_only[-1])[sim.actuated] - q0[sim.actuated])))
    assert pd_dev > 3 * held_dev


def _com(model, q):
    m = model.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = model.cmap.host_qpos(q[None])[0]
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    return d.subtree_com[0].copy()


def test_simulation_body_states_satisfy_its_constraints_and_map_coordinates(walk):
    sim = simulation_body(walk.model, floor_height=0.0)
    assert sim.na == len(walk.model.actuated_index) and sim.mj.nu == sim.na
    qpos, qvel = sim.state_of(walk.q[5], walk.qd[5])
    np.testing.assert_allclose(sim.coordinates(qpos), walk.q[5], atol=1e-12)
    np.testing.assert_allclose(sim.coordinate_velocities(qvel), walk.qd[5], atol=1e-12)
    # the PD law: force = kp (target - q) + kd (target_velocity - qd) + feed-forward
    d = mujoco.MjData(sim.mj)
    d.qpos[:], d.qvel[:] = qpos, qvel
    rng = np.random.default_rng(0)
    tgt, tv, ff = (rng.normal(size=sim.na) for _ in range(3))
    d.ctrl[:] = sim.controls(tgt, ff, tv)
    mujoco.mj_forward(sim.mj, d)
    a = sim.actuated
    expect = sim.kp * (tgt - walk.q[5, a]) + sim.kd * (tv - walk.qd[5, a]) + ff
    np.testing.assert_allclose(d.actuator_force, expect, rtol=1e-9, atol=1e-9)


def test_samcon_tracks_a_walk_deterministically(walk):
    sim = simulation_body(walk.model, floor_height=float(np.mean(walk.cop_height)))
    ff = np.asarray(ground_truth(walk).tau)
    ref = Reference(walk.time[:41], walk.q[:41], walk.qd[:41], ff[:41])
    cfg = SamconConfig(samples=60, save=12, seed=3, threads=2)
    a = samcon(sim, ref, cfg)
    b = samcon(sim, ref, cfg)
    assert not a.fell and a.tracked_steps == int(round(0.4 / sim.mj.opt.timestep))
    assert a.replay_error == 0.0  # the replay reproduces the sampled end state exactly
    np.testing.assert_array_equal(a.controls, b.controls)
    idx = np.rint((ref.time - ref.time[0]) / sim.mj.opt.timestep).astype(int)
    q = sim.coordinates(a.qpos[idx])
    joints = np.degrees(np.sqrt(np.mean((q[:, sim.actuated] - ref.q[:, sim.actuated]) ** 2)))
    assert joints < 6.0
    root = walk.model.coordinate_index(["pelvis_tx", "pelvis_ty", "pelvis_tz"])
    assert np.max(np.linalg.norm(q[:, root] - ref.q[:, root], axis=1)) < 0.05
    # another seed samples other offsets
    c = samcon(sim, ref, SamconConfig(samples=60, save=12, seed=4, threads=2))
    assert not np.array_equal(a.controls, c.controls)


def test_bad_inputs_fail_with_one_clear_line(walk):
    sim = simulation_body(walk.model, floor_height=0.0)
    na = sim.na
    q = walk.q[:20].copy()
    q[7, 3] = np.nan
    with pytest.raises(InputError, match=r"NaN .*first at frame 7"):
        samcon(sim, Reference(walk.time[:20], q, walk.qd[:20], np.zeros((20, na))), SamconConfig(samples=8, save=2))
    with pytest.raises(InputError, match=r"nSave \(9\) cannot exceed nSample \(8\)"):
        samcon(sim, Reference(walk.time[:20], walk.q[:20], walk.qd[:20], np.zeros((20, na))), SamconConfig(samples=8, save=9))
    with pytest.raises(InputError, match=r"feed-forward torques must be \(20, "):
        samcon(sim, Reference(walk.time[:20], walk.q[:20], walk.qd[:20], np.zeros((20, na + 1))), SamconConfig(samples=8, save=2))
    import dataclasses

    from ddid_jax.model.build import FootPoints

    no_feet = dataclasses.replace(
        walk.model,
        foot_points=tuple(FootPoints(heel=p.heel, toe=p.toe, contact=p.contact[:0]) for p in walk.model.foot_points),
        foot_topology=tuple(dataclasses.replace(t, contact_bodies=()) for t in walk.model.foot_topology),
    )
    with pytest.raises(ModelError, match="no contact points"):
        simulation_body(no_feet)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError, match="friction coefficient"):
            simulation_body(walk.model, mu=bad)


def test_ddid_control_cli(walk_db, tmp_path, capsys):
    from ddid_jax.cli import main

    out, js = tmp_path / "c.h5", tmp_path / "c.json"
    rc = main(["control", "--db", str(walk_db), "--trial", WALK, "--feedforward", "offset", "--samples", "40",
               "--save", "8", "--out", str(out), "--json", str(js)])
    assert rc == 0, capsys.readouterr().err
    s = json.loads(js.read_text())
    for key in ("joint_error_deg_rms", "root_error_cm_rms", "root_orientation_error_deg_rms", "fell", "seconds",
                "steps_per_second", "grf_err_n_per_kg", "estimate_grf_err_n_per_kg"):
        assert key in s["overall"], key
    assert s["windows"] and all("joint_error_deg_rms" in w for w in s["windows"] if not w["fell"])
    assert s["overall"]["steps_per_second"] > 0 and np.isfinite(s["overall"]["joint_error_deg_rms"])
    import h5py

    with h5py.File(out) as f:
        assert f["q"].shape == f["reference_q"].shape and f["forces"].shape[1:] == (2, 3)
    capsys.readouterr()
    rc = main(["control", "--db", str(walk_db), "--trial", WALK, "--samples", "10", "--save", "20", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "cannot exceed nSample" in err[0]
    rc = main(["control", "--db", str(walk_db), "--trial", "no/such/trial", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "no trial" in err[0]


@pytest.mark.shared
@pytest.mark.skipif(not (DATA / "OpenSimGait2354_Walk").is_dir(), reason="needs ../shared/data (the dev walks' OpenSim models)")
@pytest.mark.parametrize("osim", ["OpenSimGait2354_Walk/subject01/subject01_simbody.osim",
                                  "Rajagopal2016_Walk/subject_walk/subject_walk_scaled.osim"])
def test_simulation_body_of_opensim_models(osim):
    from ddid_jax.model.osim import load_osim

    model = load_osim(DATA / osim)
    q = model.default_q()
    # the coupled joints' quartics fitted over a motion's range (here +-0.5 rad about the default pose)
    span = np.stack([q - 0.5, q + 0.5], 1)
    sim = simulation_body(model, floor_height=0.0, fit_range=span)
    assert sim.na == len(model.actuated_index)
    # every coupled joint follows its coordinate through an equality constraint
    assert sim.mj.neq == model.nv - model.nc
    assert any("worst fit error" in n for n in sim.notes)
    qpos, _ = sim.state_of(q, np.zeros_like(q))
    np.testing.assert_allclose(qpos, model.cmap.host_qpos(q[None])[0], atol=2e-3)
    d = mujoco.MjData(sim.mj)
    d.qpos[:] = qpos
    mujoco.mj_forward(sim.mj, d)
    assert np.max(np.abs(d.efc_pos[: sim.mj.neq])) < 1e-12 if d.nefc else True


def test_mjx_engine_matches_the_native_rollout(walk):
    """``jax.vmap`` of ``mjx.step`` and MuJoCo's native rollout give the same states (a batch of
    5: one full MJX chunk of 4 and a padded one)."""
    sim = simulation_body(walk.model, floor_height=float(np.mean(walk.cop_height)))
    steps = 5
    rng = np.random.default_rng(1)
    target = walk.q[None, :1, sim.actuated] + rng.normal(scale=0.05, size=(5, 1, sim.na))
    u = sim.controls(np.repeat(target, steps, 1), None, np.repeat(walk.qd[None, :1, sim.actuated], steps, 1))
    ends = {}
    for engine in ("mjx", "rollout"):
        ro = Rollouts(sim, engine)
        try:
            s = ro.state(*sim.state_of(walk.q[0], walk.qd[0]))
            ends[engine] = ro.run(np.repeat(s[None], 5, 0), u)
        finally:
            ro.close()
    np.testing.assert_allclose(ends["mjx"], ends["rollout"], atol=1e-9)
    assert np.abs(ends["rollout"][:, -1] - ends["rollout"][0, -1]).max() > 1e-6  # the offsets moved the rollouts apart
