"""ddid_jax.dynamics: MJX against MuJoCo's C implementation, coordinate-level identities, vmap,
and gradients.

Every model (the 8 OpenSim models under ../shared/data and the 44-DOF skeleton) is checked at
``N_STATES`` seeded random states. The per-state quantities come from one jitted probe per model
(tests/conftest.py), so each model is compiled once.
"""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from jax.test_util import check_grads

from conftest import jitted, model_params, osim_params, probe_states, run_probe
from ddid_jax import dynamics as dyn

# MJX vs MuJoCo C (and identities between our own functions), float64, relative to the largest
# absolute entry of the reference.
RTOL = 1e-8
# jax.test_util.check_grads: AD against central differences with step GRAD_EPS.
GRAD_TOL = 1e-5
GRAD_EPS = 1e-6

MODELS = model_params()


def rel_err(actual, expected) -> float:
    actual, expected = np.asarray(actual), np.asarray(expected)
    assert actual.shape == expected.shape, (actual.shape, expected.shape)
    scale = float(np.max(np.abs(expected)))
    return float(np.max(np.abs(actual - expected))) / (scale if scale > 0 else 1.0)


def assert_close(actual, expected, what: str, tol: float = RTOL) -> None:
    err = rel_err(actual, expected)
    assert err <= tol, f"{what}: relative error {err:.3g} > {tol:g}"


def mujoco_c(mj_model: mujoco.MjModel, qpos, qvel, qacc, points, bodies) -> dict:
    """The same quantities from MuJoCo's C functions."""
    d = mujoco.MjData(mj_model)
    d.qpos[:] = qpos
    d.qvel[:] = qvel
    mujoco.mj_forward(mj_model, d)
    nv = mj_model.nv
    full = np.zeros((nv, nv))
    if hasattr(d, "qM"):  # MuJoCo < 4: mj_fullM(m, dst, qM)
        mujoco.mj_fullM(mj_model, full, d.qM)
    else:  # MuJoCo >= 4: mj_fullM(m, d, dst)
        mujoco.mj_fullM(mj_model, d, full)
    jacs = []
    for p, b in zip(points, bodies):
        jacp, jacr = np.zeros((3, nv)), np.zeros((3, nv))
        mujoco.mj_jac(mj_model, d, jacp, jacr, np.asarray(p, float), int(b))
        jacs.append((jacp, jacr))
    bias = d.qfrc_bias.copy()
    d.qacc[:] = qacc
    mujoco.mj_inverse(mj_model, d)
    return dict(M=full, bias=bias, jac=jacs, inverse=d.qfrc_inverse.copy())


def _states(models, key):
    return models(key), probe_states(key)


# ------------------------------------------------------------------------------------------------
# MuJoCo level: MJX vs C
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("key", MODELS)
def test_mujoco_level_matches_c(models, key):
    model, states = _states(models, key)
    flags = model.mj_model.opt.disableflags
    assert flags & mujoco.mjtDisableBit.mjDSBL_CONTACT and flags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    for i, s in enumerate(states):
        o = s.out
        ref = mujoco_c(model.mj_model, o["qpos"], s.qvel, s.qacc, s.wrench.cop, [f.body_id for f in model.feet])
        assert_close(o["M_mj"], ref["M"], f"state {i}: mass_matrix_mj vs mj_fullM")
        assert_close(o["bias_mj"], ref["bias"], f"state {i}: bias_force_mj vs qfrc_bias")
        assert_close(o["inverse_mj"], ref["inverse"], f"state {i}: inverse_mj vs mj_inverse")
        for k, ((jp, jr), (rp, rr)) in enumerate(zip(o["jac_mj"], ref["jac"])):
            assert_close(jp.T, rp, f"state {i} foot {k}: point_jacobian_mj (translation) vs mj_jac")
            assert_close(jr.T, rr, f"state {i} foot {k}: point_jacobian_mj (rotation) vs mj_jac")


@pytest.mark.parametrize("key", MODELS)
def test_body_masses_reach_the_engine(models, key):
    """``with_body_masses`` gives the inverse dynamics MuJoCo C computes with those masses."""
    model, states = _states(models, key)
    s = states[0]
    rng = np.random.default_rng(7)
    masses = np.asarray(model.body_masses) * rng.uniform(0.7, 1.3, model.mj_model.nbody)
    # Put the new masses where the model's arrays are: a committed array where the compiled probe
    # saw one keeps the probe's compilation (an uncommitted one would recompile it).
    variant = model.with_body_masses(jax.device_put(masses, model.body_masses.sharding))
    out = run_probe(model, variant, s.q, s.qd, s.qdd, s.wrench, s.qvel, s.qacc)
    mj = copy.deepcopy(model.mj_model)
    mj.body_mass[:] = masses
    ref = mujoco_c(mj, out["qpos"], s.qvel, s.qacc, [], [])
    assert_close(out["inverse_mj"], ref["inverse"], "inverse_mj with new masses vs mj_inverse")
    assert rel_err(out["inverse_mj"], s.out["inverse_mj"]) > 1e-3  # the masses did change it


# ------------------------------------------------------------------------------------------------
# Coordinate level
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("key", MODELS)
def test_coordinate_mass_matrix(models, key):
    model, states = _states(models, key)
    for i, s in enumerate(states):
        o = s.out
        jac = o["qpos_jac"]
        assert jac.shape == (model.mj_model.nq, model.nc)
        assert_close(o["M"], jac.T @ o["M_mj"] @ jac, f"state {i}: mass_matrix vs J^T M J")
        assert_close(o["M"], o["M"].T, f"state {i}: mass_matrix symmetric")
        assert np.linalg.eigvalsh(o["M"]).min() > 0, f"state {i}: mass_matrix not positive definite"
        assert_close(o["M_mj"], o["M_mj"].T, f"state {i}: mass_matrix_mj symmetric")


@pytest.mark.parametrize("key", MODELS)
def test_lift_and_generalized_force(models, key):
    model, states = _states(models, key)
    for i, s in enumerate(states):
        o = s.out
        jac = o["qpos_jac"]
        assert_close(o["lift_qpos"], o["qpos"], f"state {i}: lift qpos")
        assert_close(o["lift_qvel"], jac @ s.qd, f"state {i}: lift qvel = J qd")
        assert_close(
            o["generalized"], o["M"] @ s.qdd + o["bias"], f"state {i}: generalized_force = M qdd + bias"
        )


@pytest.mark.parametrize("key", MODELS)
def test_contact_and_inverse_dynamics(models, key):
    model, states = _states(models, key)
    for i, s in enumerate(states):
        o = s.out
        for k in range(2):
            assert o["wrench_jac"][k].shape == (model.nc, 4)
        expected = sum(
            o["wrench_jac"][k] @ np.concatenate([s.wrench.force[k], [s.wrench.free_moment[k]]])
            for k in range(2)
        )
        assert_close(o["contact"], expected, f"state {i}: contact_generalized_force vs wrench_jacobian")
        assert_close(
            o["id_generalized"], o["generalized"] - o["contact"], f"state {i}: inverse_dynamics with wrench"
        )
        assert model.root_index == tuple(range(6))
        assert sorted(model.root_index + model.actuated_index) == list(range(model.nc))
        np.testing.assert_array_equal(o["id_root"], o["id_generalized"][list(model.root_index)])
        np.testing.assert_array_equal(o["id_joint"], o["id_generalized"][list(model.actuated_index)])


# The sequence entry point costs one more compilation per model: checked on two models, one of
# them with coupled coordinates.
@pytest.mark.parametrize("key", [p for p in osim_params() if p.values[0] in ("gait2354", "rajagopal")])
def test_sequence_equals_loop(models, key):
    model, states = _states(models, key)
    stack = lambda xs: jnp.asarray(np.stack(xs))  # noqa: E731
    wrench = dyn.FootWrench(*(stack([getattr(s.wrench, f) for s in states]) for f in dyn.FootWrench._fields))
    res = dyn.inverse_dynamics_sequence(
        model, stack([s.q for s in states]), stack([s.qd for s in states]), stack([s.qdd for s in states]), wrench
    )
    assert res.generalized.shape == (len(states), model.nc)
    for i, s in enumerate(states):
        assert_close(res.generalized[i], s.out["id_generalized"], f"frame {i}: sequence vs per-frame")
        assert_close(res.root_residual[i], s.out["id_root"], f"frame {i}: root residual")
        assert_close(res.joint_torques[i], s.out["id_joint"], f"frame {i}: joint torques")


@pytest.mark.parametrize("key", model_params())
def test_host_lift_equals_the_traced_map(models, key):
    """The numpy coordinate map of host code (qpos, qvel, qacc and J) is the jitted one's, coupled
    coordinates included, to rounding."""
    model = models(key)
    rng = np.random.default_rng(3)
    q = model.default_q()[None] + rng.normal(0, 0.3, (7, model.nc))
    qd, qdd = rng.normal(0, 1.0, (2, 7, model.nc))

    def traced(a, b, c):
        return (*model.cmap.lift(a, b, c), jax.jacfwd(model.cmap.qpos)(a))

    want = jax.jit(jax.vmap(traced))(jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd))
    got = model.cmap.host_lift(q, qd, qdd)
    for name, g, w in zip(("qpos", "qvel", "qacc", "J"), got, want):
        assert g.shape == w.shape, name
        assert_close(g, np.asarray(w), f"host {name}")
    assert_close(model.cmap.host_qpos(q), np.asarray(want[0]), "host_qpos")


# ------------------------------------------------------------------------------------------------
# Gradients
# ------------------------------------------------------------------------------------------------
def _id_of_everything(model, masses, q, qd, qdd, force, cop, free_moment):
    return dyn.inverse_dynamics(
        model.with_body_masses(masses), q, qd, qdd, dyn.FootWrench(force, cop, free_moment)
    ).generalized


# One check over all inputs at once (one random direction through q, qd, qdd, the wrench and the
# masses): each jvp/vjp of an MJX function is a fresh compilation of 10-30 s on CPU.
@pytest.mark.parametrize("key", [p for p in osim_params() if p.values[0] in ("gait2354", "rajagopal")])
def test_inverse_dynamics_gradients(models, key):
    model, states = _states(models, key)
    s = states[0]
    fn = jitted(model, _id_of_everything)
    args = tuple(
        jnp.asarray(a)
        for a in (model.body_masses, s.q, s.qd, s.qdd, s.wrench.force, s.wrench.cop, s.wrench.free_moment)
    )
    assert_close(fn(model, *args), s.out["id_generalized"], "inverse_dynamics vs the probe")
    check_grads(
        lambda *a: fn(model, *a), args, order=1, modes=("fwd", "rev"), atol=GRAD_TOL, rtol=GRAD_TOL, eps=GRAD_EPS
    )


def _frame_probe(model, q, qd, qdd):
    from ddid_jax.contact import contact_points_world

    f = dyn.frame_dynamics(model, q, qd, qdd)
    origin, jac = dyn.foot_jacobians(model, q)
    return f, dyn.generalized_force(model, q, qd, qdd), origin, jac, contact_points_world(model, q)


@pytest.mark.parametrize("key", [p for p in osim_params() if p.values[0] in ("gait2354", "rajagopal")])
def test_frame_dynamics_is_the_separate_functions(models, key):
    """One kinematics pass (what the solver precomputes and the editor linearizes) gives what the
    separate functions give."""
    model, states = _states(models, key)
    for i, s in enumerate(states[:2]):
        f, gen, origin, jac, points = jax.tree.map(np.asarray, jitted(model, _frame_probe)(model, *map(jnp.asarray, (s.q, s.qd, s.qdd))))
        assert_close(f.generalized, gen, f"state {i}: frame_dynamics generalized")
        assert_close(f.origin, origin, f"state {i}: frame_dynamics origin")
        assert_close(f.jac, jac, f"state {i}: frame_dynamics jac")
        assert_close(f.points, points, f"state {i}: frame_dynamics points")
        assert f.xpos.shape == (model.mj_model.nbody, 3) and f.xmat.shape == (model.mj_model.nbody, 3, 3)


def _points_probe(model, q):
    from mujoco import mjx

    from ddid_jax.dynamics import mjx_engine as me

    d = me.position_stage(model.mjx_model, model.cmap.qpos(q))
    bodies = list(range(1, model.mjx_model.nbody))
    points = d.xpos[jnp.asarray(bodies)] + 0.05 * jnp.sin(jnp.arange(3 * len(bodies)).reshape(-1, 3) + 1.0)
    jacp, jacr = me.point_jacobians(model.mjx_model, d, points, jnp.asarray(bodies))
    ref = [mjx.jac(model.mjx_model, d, p, b) for p, b in zip(points, bodies)]
    return jacp, jacr, jnp.stack([r[0] for r in ref]), jnp.stack([r[1] for r in ref])


@pytest.mark.parametrize("key", [p for p in osim_params() if p.values[0] in ("gait2354", "rajagopal")])
def test_point_jacobians_are_mjx_jac(models, key):
    """``point_jacobians`` (all points at once, dof masks from the topology on the host: what the
    motion editor's linearization uses) equals ``mjx.jac`` point by point on every body."""
    model, states = _states(models, key)
    for s in states[:2]:
        jacp, jacr, ref_p, ref_r = jax.tree.map(np.asarray, jitted(model, _points_probe)(model, jnp.asarray(s.q)))
        assert_close(jacp, ref_p, "point_jacobians translational")
        assert_close(jacr, ref_r, "point_jacobians rotational")


def test_bench_dynamics_engines_agree(tmp_path):
    """``experiments/bench_dynamics.py`` on a few frames of the 44-DOF body: every engine it times
    (ours on the model's coordinates, MJX's RNE, MuJoCo C's ``mj_inverse`` and its RNE stages,
    Pinocchio when installed) gives the same generalized forces, and the JSON has the keys the
    README quotes (per-frame times and their ratios to MuJoCo C)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "experiments" / "bench_dynamics.py"
    out = tmp_path / "bench.json"
    subprocess.run([sys.executable, str(script), "--frames", "40", "--repeats", "1", "--models", "skeleton44",
                    "--json", str(out)], check=True, timeout=600)
    rep = json.loads(out.read_text())
    eng = rep["models"]["skeleton44"]["engines"]
    timed = [e for e, v in eng.items() if "per_frame_us" in v]
    assert {"jax_model", "jax_mjx", "mujoco_c", "mujoco_c_rne"} <= set(timed)
    for e in timed:
        assert eng[e]["per_frame_us"] > 0 and eng[e]["max_abs_diff"] < 1e-7, (e, eng[e])
    assert "pinocchio" in timed or eng["pinocchio"]["absent"]
    assert rep["models"]["skeleton44"]["ratio_to_mujoco_c"]["mujoco_c"] == 1.0
