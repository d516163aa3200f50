"""MJX (our dynamics) vs MuJoCo's C functions, and gradient checks, on every body model."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from jax.test_util import check_grads

from ddid_jax import dynamics
from ddid_jax.model.osim import load_osim
from ddid_jax.model.skeleton import skeleton44

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
#: One tolerance for MJX vs MuJoCo C, relative to the largest magnitude of the reference.
RTOL = 1e-8
MODELS = ["skeleton44"] + sorted(str(p.relative_to(DATA)) for p in DATA.glob("*/*/*.osim")) if DATA.is_dir() else ["skeleton44"]


def _load(name: str):
    if name == "skeleton44":
        return skeleton44()
    return load_osim(DATA / name)


def _rel(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.mark.parametrize("name", MODELS)
def test_mjx_equals_mujoco_c(name):
    model = _load(name)
    mj, mx = model.mj_model, model.mjx_model
    rng = np.random.default_rng(0)
    q = model.default_q() + rng.uniform(-0.3, 0.3, model.nc)
    qpos = np.asarray(model.cmap.qpos(jnp.asarray(q)))
    qvel = rng.uniform(-1, 1, mj.nv)
    qacc = rng.uniform(-3, 3, mj.nv)

    @jax.jit
    def ours(qpos, qvel, qacc, point):
        d = dynamics.position_stage(mx, qpos)
        jacp, jacr = dynamics.point_jacobian_mj(mx, d, point, model.feet[0].body_id)
        return (
            dynamics.mass_matrix_mj(mx, qpos),
            dynamics.bias_force_mj(mx, qpos, qvel),
            jacp,
            jacr,
            dynamics.inverse_mj(mx, qpos, qvel, qacc),
        )

    d = mujoco.MjData(mj)
    d.qpos[:], d.qvel[:], d.qacc[:] = qpos, qvel, qacc
    mujoco.mj_forward(mj, d)
    full = np.zeros((mj.nv, mj.nv))
    mujoco.mj_fullM(mj, full, d.qM) if hasattr(d, "qM") else mujoco.mj_fullM(mj, d, full)
    point = d.xpos[model.feet[0].body_id] + np.array([0.05, -0.03, 0.01])
    jacp = np.zeros((3, mj.nv))
    jacr = np.zeros((3, mj.nv))
    mujoco.mj_jac(mj, d, jacp, jacr, point, model.feet[0].body_id)
    bias = d.qfrc_bias.copy()
    d.qacc[:] = qacc
    mujoco.mj_inverse(mj, d)
    m_ours, b_ours, jp, jr, inv = ours(qpos, qvel, qacc, point)
    errs = {
        "mj_fullM": _rel(m_ours, full),
        "qfrc_bias": _rel(b_ours, bias),
        "mj_jac(p)": _rel(jp.T, jacp),
        "mj_jac(r)": _rel(jr.T, jacr),
        "mj_inverse": _rel(inv, d.qfrc_inverse),
    }
    print(name, {k: f"{v:.1e}" for k, v in errs.items()})
    assert max(errs.values()) <= RTOL, errs


@pytest.mark.parametrize("name", [m for m in MODELS if "Rajagopal" in m] or ["skeleton44"])
def test_coordinate_level_identities_and_gradients(name):
    """M_q = J^T M J (SPD), ID = M qdd + bias - J_c^T w, vmap = loop, and check_grads."""
    model = _load(name)
    rng = np.random.default_rng(1)
    q = jnp.asarray(model.default_q() + rng.uniform(-0.2, 0.2, model.nc))
    qd = jnp.asarray(rng.uniform(-1, 1, model.nc))
    qdd = jnp.asarray(rng.uniform(-2, 2, model.nc))
    w = dynamics.FootWrench(
        force=jnp.asarray([[10.0, 600.0, -5.0], [0.0, 50.0, 2.0]]),
        cop=jnp.asarray([[0.3, 0.0, 0.1], [-0.2, 0.0, -0.1]]),
        free_moment=jnp.asarray([1.5, -0.3]),
    )
    mq = dynamics.mass_matrix(model, q)
    assert np.allclose(mq, mq.T, atol=1e-10) and np.linalg.eigvalsh(np.asarray(mq)).min() > 0
    gf = dynamics.generalized_force(model, q, qd, qdd)
    assert _rel(gf, mq @ qdd + dynamics.bias_force(model, q, qd)) < 1e-9
    jc = sum(dynamics.wrench_jacobian(model, q, k, w.cop[k]) @ jnp.concatenate([w.force[k], w.free_moment[k : k + 1]]) for k in range(2))
    assert _rel(dynamics.contact_generalized_force(model, q, w), jc) < 1e-10
    res = dynamics.inverse_dynamics(model, q, qd, qdd, w)
    assert _rel(res.generalized, gf - jc) < 1e-10
    assert _rel(res.root_residual, res.generalized[jnp.asarray(model.root_index)]) == 0.0
    # vmap equals a loop
    qs = jnp.stack([q, q + 0.05, q - 0.05])
    ws = jax.tree.map(lambda x: jnp.stack([x, x * 1.1, x * 0.9]), w)
    seq = dynamics.inverse_dynamics_sequence(model, qs, jnp.stack([qd] * 3), jnp.stack([qdd] * 3), ws)
    for i in range(3):
        one = dynamics.inverse_dynamics(model, qs[i], qd, qdd, jax.tree.map(lambda x: x[i], ws))
        assert _rel(seq.generalized[i], one.generalized) < 1e-12
    # gradients: q, qd, qdd, the contact wrench, the segment masses
    f = jax.jit(lambda q, qd, qdd, force, cop, tz, mass: dynamics.inverse_dynamics(
        model.with_body_masses(mass), q, qd, qdd, dynamics.FootWrench(force, cop, tz)).generalized[:8])
    args = (q, qd, qdd, w.force, w.cop, w.free_moment, model.body_masses)
    check_grads(f, args, order=1, modes=("fwd", "rev"), atol=1e-5, rtol=1e-5, eps=1e-6)
