"""Host (MuJoCo C) per-frame dynamics against MJX, and the exactness of the inertial regressor.

The 44-DOF skeleton at seeded random states: no shared data needed. One MJX compile (inverse
dynamics of 4 frames) is the reference for the C path.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from ddid_jax import dynamics
from ddid_jax.model.skeleton import skeleton44
from ddid_jax.dynamics import host
from ddid_jax.preprocess import bsp, pipeline

#: Host vs MJX and regressor vs direct evaluation, relative to the largest entry.
RTOL = 1e-9
N = 4


@pytest.fixture(scope="module")
def case():
    model = skeleton44(1.75, 70.0)
    rng = np.random.default_rng(0)
    q = np.tile(model.default_q(), (N, 1)) + rng.normal(0, 0.2, (N, model.nc))
    qd = rng.normal(0, 1.0, (N, model.nc))
    qdd = rng.normal(0, 5.0, (N, model.nc))
    force = rng.normal(0, 200.0, (N, 2, 3))
    cop = rng.normal(0, 0.3, (N, 2, 3))
    tau = rng.normal(0, 5.0, (N, 2))
    init = bsp.segment_init(model)
    mass = bsp.perturbed_masses(init, 0.3, seed=1)
    com = np.asarray(init.com) + rng.normal(0, 0.02, np.shape(init.com))
    inertia = np.asarray(init.inertia) * rng.uniform(0.5, 1.5, np.shape(init.inertia))
    other = bsp.with_segments(model, init, bsp.Segments(jnp.asarray(mass), jnp.asarray(com), jnp.asarray(inertia)))
    return model, other, init, (q, qd, qdd), (force, cop, tau), (mass, com, inertia)


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def test_host_equals_mjx_inverse_dynamics(case):
    _, other, _, (q, qd, qdd), (force, cop, tau), _ = case
    got = host.generalized_forces(other, q, qd, qdd, force, cop, tau)
    w = dynamics.FootWrench(jnp.asarray(force), jnp.asarray(cop), jnp.asarray(tau))
    want = np.asarray(dynamics.inverse_dynamics_sequence(other, jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd), w).generalized)
    assert _rel(got, want) < RTOL


def test_regressor_is_exact_for_other_segment_parameters(case):
    model, other, init, (q, qd, qdd), (force, cop, tau), (mass, com, inertia) = case
    ids = np.asarray(init.body_ids)
    iquat = np.asarray(model.mjx_model.body_iquat)[ids]
    Y = host.inertial_regressor(model, q, qd, qdd, ids)
    pi0 = host.body_pi(np.asarray(init.mass), np.asarray(init.com), np.asarray(init.inertia), iquat)
    pi1 = host.body_pi(mass, com, inertia, iquat)
    g0 = host.generalized_forces(model, q, qd, qdd, force, cop, tau)
    g1 = host.generalized_forces(other, q, qd, qdd, force, cop, tau)
    assert _rel(g1, g0) > 1e-3  # the parameters really changed the forces
    assert _rel(g0 + np.einsum("trje,je->tr", Y, pi1 - pi0), g1) < RTOL
    # the JAX parametrisation gives the same pi as the host one
    rot = np.stack([bsp._quat_mat(x) for x in iquat])
    pj = np.asarray(bsp.segment_pi(bsp.Segments(jnp.asarray(mass), jnp.asarray(com), jnp.asarray(inertia)), jnp.asarray(rot)))
    np.testing.assert_allclose(pj, pi1, rtol=1e-12, atol=1e-12)


def test_scale_mass_scales_both_sides(case):
    model = case[0]
    heavy = pipeline.scale_mass(model, 1.07)
    assert heavy.mass == pytest.approx(1.07 * model.mass, rel=1e-12)
    np.testing.assert_allclose(np.asarray(heavy.mjx_model.body_mass), 1.07 * np.asarray(model.mjx_model.body_mass))
    assert model.mass == pytest.approx(float(np.sum(model.mj_model.body_mass)))  # original untouched
    q, qd, qdd = case[3]
    z = np.zeros((N, 2, 3))
    g0 = host.generalized_forces(model, q, qd, qdd, z, z, np.zeros((N, 2)))
    g1 = host.generalized_forces(heavy, q, qd, qdd, z, z, np.zeros((N, 2)))
    np.testing.assert_allclose(g1, 1.07 * g0, rtol=1e-9, atol=1e-9 * np.abs(g0).max())


def test_host_foot_frames_equal_the_mjx_clip_dynamics(case):
    """The solver's per-clip constants come from host.foot_frames; the jitted MJX
    clip_dynamics gives the same bias, foot origins, wrench Jacobians and contact points, on a
    model with other segment parameters (runtime masses reach the C model too)."""
    from ddid_jax.solver.solve import clip_dynamics

    _, other, _, (q, qd, qdd), _, _ = case
    got = host.foot_frames(other, q, qd, qdd)
    want = clip_dynamics(other, jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd))
    for name, a, b in zip(("bias", "origin", "jac", "points"), got, want):
        assert np.shape(a) == np.shape(b), name
        assert _rel(np.asarray(a), np.asarray(b)) < RTOL, name
