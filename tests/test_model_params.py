"""One body model whose physical parameters are runtime data (issue 12).

An edited model (a 10 kg load at ``calcn_r``, the Moon's gravity) is the same model to every
consumer: the MJX engine, the host (MuJoCo C) engine, OpenSim's own inverse dynamics of the same
edit, the prior's feature scaling, the solver's row scales and the body weight. Jitted functions
that take the model as an argument compile once per topology: other masses, other gravity, and
another subject scaled from the same base model reuse one executable.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.test_util
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import load_case, osim_path, probe_states
from ddid_jax import dynamics as dyn
from ddid_jax.dynamics import host
from ddid_jax.model.skeleton import skeleton44
from ddid_jax.prior import features as ft
from ddid_jax.solver.solve import row_scales

ADDED_KG = 10.0
MOON = (0.0, -1.62, 0.0)
HOST_RTOL = 1e-8  # MJX vs MuJoCo C, relative to the largest |generalized force|
OPENSIM_RTOL = 1e-6  # MJX vs OpenSim 4.6's InverseDynamicsSolver on the same edited model
EDITED = ["gait2354", "rajagopal"]

_TRACES: list[str] = []


@eqx.filter_jit
def _inverse(model, q, qd, qdd, wrench):
    _TRACES.append(model.name)  # runs once per trace, i.e. once per compilation
    with_contact = dyn.inverse_dynamics(model, q, qd, qdd, wrench).generalized
    return with_contact, dyn.generalized_force(model, q, qd, qdd)


def _edits(model):
    return {
        "added_mass": model.with_added_mass("calcn_r", ADDED_KG),
        "moon": model.with_gravity(MOON),
    }


def _rel(a, b) -> float:
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max())


# ------------------------------------------------------------------------------------------------
# Editors
# ------------------------------------------------------------------------------------------------
def test_added_mass_is_the_union_of_two_rigid_bodies():
    model = skeleton44(1.75, 70.0)
    i = model.body_id("calcn_r") if "calcn_r" in model.body_names else model.feet[0].body_id
    name = model.body_names[i]
    offset = np.array([0.05, -0.02, 0.01])
    load_inertia = (0.01, 0.02, 0.015, 0.001, 0.0, -0.002)
    edited = model.with_added_mass(name, ADDED_KG, offset=offset, inertia=load_inertia)
    assert edited.mass == pytest.approx(model.mass + ADDED_KG, rel=1e-12)
    # the whole-body inertia about the world origin at the default pose is additive
    q = jnp.asarray(model.default_q())

    def world_inertia(m):
        d = dyn.position_stage(m.mjx_model, m.cmap.qpos(q))
        rot = d.ximat.reshape(-1, 3, 3)
        tot = np.zeros((3, 3))
        for b in range(1, m.mjx_model.nbody):
            r, mass, c = np.asarray(rot[b]), float(m.mjx_model.body_mass[b]), np.asarray(d.xipos[b])
            tot += r @ np.diag(np.asarray(m.mjx_model.body_inertia[b])) @ r.T
            tot += mass * (c @ c * np.eye(3) - np.outer(c, c))
        return tot, d

    base, d = world_inertia(model)
    new, _ = world_inertia(edited)
    spec_body = next(b for b in model.spec.bodies if b.name == name)
    from ddid_jax.model.build import quat_to_mat

    rmb = quat_to_mat(spec_body.child_quat)
    xmat = np.asarray(d.xmat[i]).reshape(3, 3)
    p = np.asarray(d.xpos[i]) + xmat @ (np.asarray(spec_body.child_pos) + rmb @ offset)
    xx, yy, zz, xy, xz, yz = load_inertia
    i_load = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    r = xmat @ rmb
    expected = base + r @ i_load @ r.T + ADDED_KG * (p @ p * np.eye(3) - np.outer(p, p))
    np.testing.assert_allclose(new, expected, rtol=1e-10, atol=1e-10)
    # the subtree masses MJX and the host engine read stay consistent
    assert float(edited.mjx_model.body_subtreemass[0]) == pytest.approx(edited.mass, rel=1e-12)
    np.testing.assert_allclose(edited.mj_model.body_subtreemass, np.asarray(edited.mjx_model.body_subtreemass))


def test_editors_are_differentiable():
    model = skeleton44(1.70, 65.0)
    q = jnp.asarray(model.default_q())
    z = jnp.zeros_like(q)
    name = model.body_names[model.feet[0].body_id]

    def root_force(kg, g):
        m = model.with_added_mass(name, kg, offset=(0.02, 0.0, 0.03)).with_gravity(jnp.stack([0.0, -g, 0.0]))
        return dyn.generalized_force(m, q, z, z)[jnp.asarray(model.root_index)].sum()

    gk, gg = jax.grad(root_force, argnums=(0, 1))(jnp.asarray(5.0), jnp.asarray(9.8))
    assert np.isfinite(gk) and np.isfinite(gg)
    # static pose, no contact: the root force is the weight, linear in load and gravity
    jax.test_util.check_grads(root_force, (jnp.asarray(5.0), jnp.asarray(9.8)), order=1, modes=["fwd", "rev"])


def test_bad_edits_raise():
    model = skeleton44(1.75, 70.0)
    with pytest.raises(KeyError, match="no body"):
        model.with_added_mass("no_such_body", 1.0)
    with pytest.raises(ValueError, match="3-vector"):
        model.with_gravity((0.0, -9.8))
    with pytest.raises(ValueError, match="shape"):
        model.with_body_masses(np.ones(3))


# ------------------------------------------------------------------------------------------------
# Every consumer reads the edited parameters
# ------------------------------------------------------------------------------------------------
def test_scaling_and_body_weight_follow_the_edit():
    model = skeleton44(1.75, 70.0)
    name = model.body_names[model.feet[0].body_id]
    heavy = model.with_added_mass(name, ADDED_KG)
    moon = model.with_gravity(MOON)
    assert heavy.mass == pytest.approx(80.0, rel=1e-12)
    assert heavy.body_weight == pytest.approx(80.0 * 9.80665, rel=1e-12)
    assert moon.body_weight == pytest.approx(70.0 * 1.62, rel=1e-12)
    # the prior's feature scaling (Eq. 14-17) and the solver's row scales
    s0, s1, s2 = (ft.body_scales(m, 1.75) for m in (model, heavy, moon))
    assert s1.mass == pytest.approx(80.0, rel=1e-12) and s0.mass == pytest.approx(70.0, rel=1e-12)
    assert s2.gravity == pytest.approx(1.62, rel=1e-12)
    np.testing.assert_allclose(row_scales(heavy, s1), row_scales(model, s0) * 80.0 / 70.0, rtol=1e-12)
    np.testing.assert_allclose(row_scales(moon, s2), row_scales(model, s0) * 1.62 / 9.80665, rtol=1e-12)
    # the host engine's C model carries the edit
    assert float(np.sum(heavy.mj_model.body_mass)) == pytest.approx(80.0, rel=1e-12)
    np.testing.assert_allclose(moon.mj_model.opt.gravity, MOON)
    assert float(np.sum(model.mj_model.body_mass)) == pytest.approx(70.0, rel=1e-12)  # the original is untouched


@pytest.mark.shared
@pytest.mark.parametrize("key", [pytest.param(k, marks=pytest.mark.xdist_group(name=k)) for k in EDITED])
def test_edited_model_mjx_equals_host_engine(key):
    model = load_case(key)
    for label, edited in _edits(model).items():
        worst = 0.0
        for s in probe_states(key):
            mjx_gen, _ = _inverse(edited, s.q, s.qd, s.qdd, s.wrench)
            w = s.wrench
            ref = host.generalized_forces(
                edited, s.q[None], s.qd[None], s.qdd[None], np.asarray(w.force)[None], np.asarray(w.cop)[None],
                np.asarray(w.free_moment)[None],
            )[0]
            worst = max(worst, _rel(mjx_gen, ref))
        print(f"{key} {label}: MJX vs MuJoCo C, relative {worst:.3g}")
        assert worst <= HOST_RTOL, f"{key} {label}: {worst:.3g}"


def _opensim_edited(path, label: str, opensim):
    from test_osim_import import opensim_model

    osm, _ = opensim_model(path, opensim)
    if label == "added_mass":
        body = osm.getBodySet().get("calcn_r")
        m0 = body.getMass()
        c0 = np.array([body.getMassCenter().get(i) for i in range(3)])
        inertia = body.getInertia()
        mo, pr = inertia.getMoments(), inertia.getProducts()
        xx, yy, zz = (mo.get(i) for i in range(3))
        xy, xz, yz = (pr.get(i) for i in range(3))
        i0 = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
        m1 = m0 + ADDED_KG
        c1 = m0 * c0 / m1  # the load sits at the body origin
        shift = lambda m, d: m * (d @ d * np.eye(3) - np.outer(d, d))  # noqa: E731
        i1 = i0 + shift(m0, c0 - c1) + shift(ADDED_KG, -c1)
        body.setMass(m1)
        body.setMassCenter(opensim.Vec3(*c1))
        body.setInertia(opensim.Inertia(i1[0, 0], i1[1, 1], i1[2, 2], i1[0, 1], i1[0, 2], i1[1, 2]))
    else:
        osm.setGravity(opensim.Vec3(*MOON))
    state = osm.initSystem()
    return osm, state


@pytest.mark.shared
@pytest.mark.opensim
@pytest.mark.parametrize("key", [pytest.param(k, marks=pytest.mark.xdist_group(name=k)) for k in EDITED])
def test_edited_model_mjx_equals_opensim(key):
    """MJX on the edited model against OpenSim's InverseDynamicsSolver on the same edit.

    Two numbers per edit: the whole generalized force, and the *change* the edit makes (edited
    minus unedited, in each engine), both relative to their largest entry. The change isolates
    the edit. Rajagopal's unedited model already differs from OpenSim by a few 1e-6 (its patella
    follows the knee through a coupler; Gait2354, without one, agrees to ~1e-15), so a model that
    agrees before the edit is held to 1e-6 after it, and one that does not is held to its own
    unedited agreement.
    """
    opensim = pytest.importorskip("opensim", reason="opensim python package not installed")
    from test_osim_import import opensim_inverse_dynamics, opensim_model

    opensim.Logger.setLevelString("error")
    model = load_case(key)
    names = model.coordinate_names + model.dependent_names
    base_osm, base_state = opensim_model(osim_path(key), opensim)
    base_ref, base_err = [], 0.0
    for s in probe_states(key):
        o = s.out
        ref = o["all_jac"].T @ opensim_inverse_dynamics(base_osm, base_state, names, o["all_q"], o["all_qd"], o["all_qdd"])
        base_ref.append(ref)
        base_err = max(base_err, _rel(o["generalized"], ref))
    for label, edited in _edits(model).items():
        osm, state = _opensim_edited(osim_path(key), label, opensim)
        worst, worst_change = 0.0, 0.0
        for s, ref0 in zip(probe_states(key), base_ref):
            o = s.out
            _, gen = _inverse(edited, s.q, s.qd, s.qdd, s.wrench)
            ref = o["all_jac"].T @ opensim_inverse_dynamics(osm, state, names, o["all_q"], o["all_qd"], o["all_qdd"])
            worst = max(worst, _rel(gen, ref))
            worst_change = max(worst_change, _rel(np.asarray(gen) - np.asarray(o["generalized"]), ref - ref0))
        print(f"{key} {label}: MJX vs OpenSim InverseDynamicsSolver, relative {worst:.3g} "
              f"(unedited model {base_err:.3g}); the edit's change {worst_change:.3g}")
        if base_err <= OPENSIM_RTOL:  # a model that agrees with OpenSim before the edit agrees after it
            assert worst <= OPENSIM_RTOL, f"{key} {label}: {worst:.3g}"
            assert worst_change <= OPENSIM_RTOL, f"{key} {label}: the edit's change differs by {worst_change:.3g}"
        else:  # the edit adds no disagreement of its own beyond the unedited model's
            assert worst <= 2.0 * base_err, f"{key} {label}: {worst:.3g} (unedited {base_err:.3g})"
            assert worst_change <= 10.0 * base_err, f"{key} {label}: change {worst_change:.3g} (unedited {base_err:.3g})"


# ------------------------------------------------------------------------------------------------
# Compile once per topology
# ------------------------------------------------------------------------------------------------
def _count_traces(models) -> int:
    before = len(_TRACES)
    for m in models:
        q = jnp.asarray(m.default_q())
        z = jnp.zeros_like(q)
        w = dyn.FootWrench(jnp.zeros((2, 3)), jnp.zeros((2, 3)), jnp.zeros(2))
        jax.block_until_ready(_inverse(m, q, z, z, w))
    return len(_TRACES) - before


def test_one_compilation_for_bodies_of_one_topology():
    a, b = skeleton44(1.62, 55.0), skeleton44(1.88, 90.0)
    name = a.body_names[a.feet[0].body_id]
    models = [a, b, a.with_added_mass(name, ADDED_KG), a.with_gravity(MOON), b.with_body_masses(b.body_masses * 1.1)]
    assert _count_traces(models) == 1


@pytest.mark.shared
def test_one_compilation_for_two_subjects_of_one_base_model():
    from ddid_jax.model.osim import load_osim

    s5 = load_osim(osim_path("opencap5"))
    s6 = load_osim(osim_path("opencap6"))
    assert s5.mass != s6.mass
    assert _count_traces([s5, s6, s5.with_added_mass("calcn_r", ADDED_KG)]) == 1


@pytest.mark.shared
@pytest.mark.parametrize("key", [pytest.param("rajagopal", marks=pytest.mark.xdist_group(name="rajagopal"))])
def test_velocity_terms_equal_the_lagrangian_of_the_mass_matrix(key):
    """A third reference for where MJX and OpenSim part on Rajagopal: the velocity-product
    terms ``C(q, qd) qd`` must equal the Lagrangian ``(dM/dq . qd) qd - 1/2 d(qd^T M qd)/dq`` of the
    mass matrix (which agrees with OpenSim to ~1e-16). They do, to ~1e-15, on the unedited model
    and with 10 kg at ``calcn_r``; OpenSim 4.6's InverseDynamicsSolver does not (a few 1e-4 of the
    velocity terms, from the walker knee's polynomial rotation functions), which is why the
    OpenSim comparison above is held to the unedited model's own agreement."""
    model = load_case(key)
    for m in (model.with_gravity((0.0, 0.0, 0.0)), model.with_gravity((0.0, 0.0, 0.0)).with_added_mass("calcn_r", ADDED_KG)):
        q, qd = jnp.asarray(probe_states(key)[0].q), jnp.asarray(probe_states(key)[0].qd)
        coriolis = _inverse(m, q, qd, jnp.zeros_like(q), dyn.FootWrench(jnp.zeros((2, 3)), jnp.zeros((2, 3)), jnp.zeros(2)))[1]
        mass = jax.jit(lambda mm, x: dyn.mass_matrix(mm, x))
        d_mass = jax.jvp(lambda x: mass(m, x), (q,), (qd,))[1]
        grad = jax.grad(lambda x: 0.5 * qd @ mass(m, x) @ qd)(q)
        lagrangian = d_mass @ qd - grad
        assert _rel(coriolis, lagrangian) <= 1e-12, _rel(coriolis, lagrangian)
