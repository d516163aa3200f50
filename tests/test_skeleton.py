"""Tests of the 44-DOF skeleton (ddid_jax.model.skeleton) and the walking demo (ddid_jax.demo).

References: de Leva's table for the segment parameters, MuJoCo's C functions (mj_fullM,
mj_kinematics) for the MJX quantities, and statics (a standing body needs m g from the ground).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from ddid_jax import dynamics
from ddid_jax.demo import run_demo, synthesize_walk
from ddid_jax.errors import ModelError
from ddid_jax.io.tables import read_kinematics
from ddid_jax.model.build import build_model
from ddid_jax.model.skeleton import (
    BODY_SEGMENT,
    DE_LEVA_MALE,
    SHOULDER_GIRDLE_MASS_FRACTION,
    segment_mass_fractions,
    skeleton44,
    skeleton44_spec,
)

# Same quantity, same double arithmetic, different summation order / algorithm.
ROUNDING = 1e-12
# MJX vs MuJoCo C (mj_fullM): different code paths in float64.
MJX_VS_C = 1e-8

OPENSIM_NAMES = (
    "pelvis_tilt", "pelvis_list", "pelvis_rotation", "pelvis_tx", "pelvis_ty", "pelvis_tz",
    "hip_flexion_r", "hip_adduction_r", "hip_rotation_r", "knee_angle_r", "ankle_angle_r", "subtalar_angle_r",
    "hip_flexion_l", "hip_adduction_l", "hip_rotation_l", "knee_angle_l", "ankle_angle_l", "subtalar_angle_l",
    "lumbar_extension", "lumbar_bending", "lumbar_rotation",
    "arm_flex_r", "arm_add_r", "arm_rot_r", "elbow_flex_r", "pro_sup_r", "wrist_flex_r", "wrist_dev_r",
    "arm_flex_l", "arm_add_l", "arm_rot_l", "elbow_flex_l", "pro_sup_l", "wrist_flex_l", "wrist_dev_l",
)


@pytest.fixture(scope="module")
def model():
    return skeleton44()


@pytest.fixture(scope="module")
def demo(model, tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    return out, run_demo(out, model=model, ddid=False, quiet=True)  # step 1 only; the notebook test runs the ddid part


def _c_kinematics(model, q):
    """MuJoCo C data after mj_kinematics at coordinates q."""
    d = mujoco.MjData(model.mj_model)
    d.qpos[:] = np.asarray(model.cmap.qpos(jnp.asarray(q)))
    mujoco.mj_kinematics(model.mj_model, d)
    return d


def _pos(model, d, body):
    return d.xpos[model.body_id(body)].copy()


# ------------------------------------------------------------------------------------------------
# Structure
# ------------------------------------------------------------------------------------------------
def test_44_coordinates_17_joints(model):
    spec = model.spec
    assert model.nc == 44 and len(spec.coordinates) == 44
    assert len(spec.bodies) == 17 and len({b.joint_name for b in spec.bodies}) == 17
    assert model.mj_model.nbody == 18 and model.mj_model.njnt == 44  # world + 17 bodies
    assert spec.root_coordinates == OPENSIM_NAMES[:6]
    assert [model.coordinate_names[i] for i in model.root_index] == list(OPENSIM_NAMES[:6])
    assert len(model.actuated_index) == 38
    missing = set(OPENSIM_NAMES) - set(model.coordinate_names)
    assert not missing
    dofs = {}
    for b in spec.bodies:
        dofs[b.name] = len(b.translations) + len(b.rotations)
    assert dofs["pelvis"] == 6 and dofs["head"] == 3 and dofs["thorax"] == 3
    for s in "rl":
        assert (dofs[f"clavicle_{s}"], dofs[f"humerus_{s}"], dofs[f"radius_{s}"], dofs[f"hand_{s}"]) == (2, 3, 2, 2)
        assert (dofs[f"femur_{s}"], dofs[f"tibia_{s}"], dofs[f"calcn_{s}"]) == (3, 1, 3)
    assert [f.body for f in spec.feet] == ["calcn_r", "calcn_l"]
    assert all(len(f.contact_points) >= 4 for f in spec.feet)
    assert all(b.geoms and b.geoms[0].type == "box" for b in spec.bodies)


@pytest.mark.parametrize("height_m,mass_kg", [(1.75, 70.0), (1.52, 48.3), (1.93, 104.7), (1.0, 17.0)])
def test_total_mass_exact(height_m, mass_kg):
    spec = skeleton44_spec(height_m, mass_kg)
    assert math.fsum(b.mass for b in spec.bodies) == pytest.approx(mass_kg, rel=ROUNDING)
    assert spec.mass == pytest.approx(mass_kg, rel=ROUNDING)
    assert spec.height_m == height_m


def test_built_model_mass_and_height():
    m = skeleton44(1.62, 55.5)
    assert m.mass == pytest.approx(55.5, rel=ROUNDING)
    d = _c_kinematics(m, m.default_q())
    head = m.spec.bodies[[b.name for b in m.spec.bodies].index("head")]
    vertex = _pos(m, d, "head")[1] + 2 * head.geoms[0].size[1]
    assert vertex == pytest.approx(1.62, rel=1e-12)  # sole (y = 0) to vertex = stature


def test_segment_mass_fractions_match_de_leva():
    t = DE_LEVA_MALE
    # de Leva's male fractions sum to 100 % (head + three trunk parts + both limbs).
    limbs = ("upper_arm", "forearm", "hand", "thigh", "shank", "foot")
    total = t["head"].mass_fraction + sum(t[k].mass_fraction for k in ("upper_trunk", "middle_trunk", "lower_trunk"))
    total += 2 * sum(t[k].mass_fraction for k in limbs)
    assert total == pytest.approx(1.0, abs=1e-12)
    # The published values themselves (Table 4, males).
    assert [t[k].mass_fraction for k in ("head", "thigh", "shank", "foot", "upper_arm", "forearm", "hand")] == [
        0.0694, 0.1416, 0.0433, 0.0137, 0.0271, 0.0162, 0.0061
    ]
    mass = 81.3
    spec = skeleton44_spec(1.8, mass)
    frac = segment_mass_fractions()
    for b in spec.bodies:
        assert b.mass / mass == pytest.approx(frac[BODY_SEGMENT[b.name]], rel=ROUNDING), b.name
    by = {b.name: b.mass / mass for b in spec.bodies}
    assert by["femur_r"] == pytest.approx(t["thigh"].mass_fraction, rel=ROUNDING)
    assert by["pelvis"] == pytest.approx(t["lower_trunk"].mass_fraction, rel=ROUNDING)
    assert by["thorax"] + by["clavicle_r"] + by["clavicle_l"] == pytest.approx(
        t["upper_trunk"].mass_fraction + t["middle_trunk"].mass_fraction, rel=ROUNDING
    )
    assert by["clavicle_r"] == pytest.approx(SHOULDER_GIRDLE_MASS_FRACTION, rel=ROUNDING)


def test_segment_lengths_and_com_scale_with_height():
    a, b = skeleton44_spec(1.741, 70.0), skeleton44_spec(1.2 * 1.741, 70.0)
    ta = {x.name: x for x in a.bodies}
    tb = {x.name: x for x in b.bodies}
    # knee at the thigh's length below the hip, de Leva's 422.2 mm at the reference stature
    assert -tb["tibia_r"].pos[1] == pytest.approx(1.2 * 0.4222, rel=ROUNDING)
    assert -ta["tibia_r"].pos[1] == pytest.approx(0.4222, rel=ROUNDING)
    assert -ta["femur_r"].com[1] == pytest.approx(0.4095 * 0.4222, rel=ROUNDING)
    assert ta["calcn_r"].com[0] == pytest.approx(0.4415 * 0.2581, rel=ROUNDING)


def test_inertias_positive_definite_triangle(model):
    for b in model.spec.bodies:
        i = b.inertia
        mat = np.array([[i[0], i[3], i[4]], [i[3], i[1], i[5]], [i[4], i[5], i[2]]])
        ev = np.linalg.eigvalsh(mat)
        assert ev.min() > 0, b.name
        assert ev[2] <= ev[0] + ev[1], b.name
    assert model.notes == ()  # build_model had nothing to fix
    ev = np.asarray(model.mj_model.body_inertia[1:])
    assert (ev > 0).all()
    srt = np.sort(ev, axis=1)
    assert (srt[:, 2] <= srt[:, 0] + srt[:, 1]).all()


def test_invalid_subject_raises():
    with pytest.raises(ModelError, match="height"):
        skeleton44_spec(0.2, 70.0)
    with pytest.raises(ModelError, match="mass"):
        skeleton44_spec(1.75, -3.0)


# ------------------------------------------------------------------------------------------------
# Sign conventions (MuJoCo C kinematics)
# ------------------------------------------------------------------------------------------------
def _moved(model, body, name, angle=0.3):
    q0 = model.default_q()
    q1 = q0.copy()
    q1[model.coordinate_index([name])[0]] = angle
    return _pos(model, _c_kinematics(model, q1), body) - _pos(model, _c_kinematics(model, q0), body)


def test_sign_conventions(model):
    for s, lateral in (("r", 1.0), ("l", -1.0)):
        assert _moved(model, f"tibia_{s}", f"hip_flexion_{s}")[0] > 0.05  # knee forward
        assert lateral * _moved(model, f"tibia_{s}", f"hip_adduction_{s}")[2] < -0.05  # knee medial
        assert _moved(model, f"calcn_{s}", f"knee_angle_{s}")[0] < -0.05  # Rajagopal: + is flexion
        assert _moved(model, f"hand_{s}", f"elbow_flex_{s}")[0] > 0.05
        assert _moved(model, f"radius_{s}", f"arm_flex_{s}")[0] > 0.05
        assert lateral * _moved(model, f"radius_{s}", f"arm_add_{s}")[2] < -0.05
        assert _moved(model, f"humerus_{s}", f"clavicle_elevation_{s}")[1] > 0.02
        assert _moved(model, f"humerus_{s}", f"clavicle_protraction_{s}")[0] > 0.02
    # dorsiflexion lifts the toe; inversion (subtalar) lifts the medial edge of the sole
    for k, s in enumerate("rl"):
        foot = model.feet[k]
        for coord, point in ((f"ankle_angle_{s}", 4), (f"subtalar_angle_{s}", 2)):
            q = model.default_q()
            q[model.coordinate_index([coord])[0]] = 0.2
            d = _c_kinematics(model, q)
            bid, p = foot.contact_points[point]
            y = (d.xpos[bid] + d.xmat[bid].reshape(3, 3) @ np.asarray(p))[1]
            assert y > 0.005, (coord, y)


# ------------------------------------------------------------------------------------------------
# MJX quantities
# ------------------------------------------------------------------------------------------------
def test_standing_soles_on_floor(model):
    feet = tuple(p for f in model.feet for p in (f.heel, f.toe, *f.contact_points))
    pts = np.asarray(jax.jit(lambda q: dynamics.body_points(model, q, feet))(jnp.asarray(model.default_q())))
    segs = pts.reshape(2, -1, 3)[:, :2]  # what dynamics.foot_segments returns: (foot, heel/toe, xyz)
    assert np.abs(pts[:, 1]).max() < 1e-12  # heel, toe and every contact point of both feet on y = 0
    assert (segs[:, 1, 0] > segs[:, 0, 0]).all()  # toes ahead of heels (+X forward)
    assert segs[0, 0, 2] > 0 > segs[1, 0, 2]  # right foot at +Z
    # the same points by MuJoCo C
    d = _c_kinematics(model, model.default_q())
    ref = [d.xpos[b] + d.xmat[b].reshape(3, 3) @ np.asarray(p) for b, p in feet]
    np.testing.assert_allclose(pts, ref, atol=1e-12)


def test_mass_matrix_mjx_vs_c(model):
    rng = np.random.default_rng(7)
    q = model.default_q() + rng.uniform(-0.6, 0.6, model.nc)
    qpos = model.cmap.qpos(jnp.asarray(q))
    m_mjx = np.asarray(jax.jit(dynamics.mass_matrix_mj)(model.mjx_model, qpos))
    mj, d = model.mj_model, mujoco.MjData(model.mj_model)
    d.qpos[:] = np.asarray(qpos)
    mujoco.mj_forward(mj, d)
    m_c = np.zeros((mj.nv, mj.nv))
    mujoco.mj_fullM(mj, d, m_c)  # MuJoCo >= 3.3 signature (m, d, dst)
    assert np.linalg.norm(m_mjx - m_c) <= MJX_VS_C * np.linalg.norm(m_c)
    assert np.linalg.eigvalsh(m_c).min() > 0


def test_static_standing_inverse_dynamics(model, demo):
    # Same model and clip shape as the demo, so the compiled inverse dynamics is reused.
    n = demo[1]["n_frames"]
    q = jnp.tile(jnp.asarray(model.default_q()), (n, 1))
    z = jnp.zeros_like(q)
    res = dynamics.inverse_dynamics_sequence(model, q, z, z)
    tau = np.asarray(res.generalized[0])
    ix = {c: i for i, c in enumerate(model.coordinate_names)}
    weight = model.mass * 9.80665
    assert tau[ix["pelvis_ty"]] == pytest.approx(weight, rel=ROUNDING)
    assert abs(tau[ix["pelvis_tx"]]) < ROUNDING * weight
    assert abs(tau[ix["pelvis_tz"]]) < ROUNDING * weight
    # left-right symmetric body: no list or rotation moment, and mirrored leg torques
    assert abs(tau[ix["pelvis_list"]]) < 1e-9 and abs(tau[ix["pelvis_rotation"]]) < 1e-9
    assert tau[ix["hip_flexion_r"]] == pytest.approx(tau[ix["hip_flexion_l"]], abs=1e-9)


# ------------------------------------------------------------------------------------------------
# Demo
# ------------------------------------------------------------------------------------------------
def test_synthesize_walk(model):
    t, q = synthesize_walk(model, duration_s=1.5, fps=100.0, speed=1.3)
    assert t.shape == (150,) and q.shape == (150, 44)
    ix = {c: i for i, c in enumerate(model.coordinate_names)}
    np.testing.assert_allclose(np.diff(q[:, ix["pelvis_tx"]]), 1.3 / 100.0, rtol=1e-12)
    knee = np.rad2deg(q[:, ix["knee_angle_r"]])
    assert knee.max() > 50 and knee.min() > -3
    hip = np.rad2deg(q[:, ix["hip_flexion_r"]])
    assert 25 < hip.max() < 40 and -15 < hip.min() < -5
    # the lower foot stays near the floor
    d = mujoco.MjData(model.mj_model)
    qpos = np.asarray(jax.vmap(model.cmap.qpos)(jnp.asarray(q)))
    lowest = []
    for row in qpos:
        d.qpos[:] = row
        mujoco.mj_kinematics(model.mj_model, d)
        ys = [(d.xpos[b] + d.xmat[b].reshape(3, 3) @ np.asarray(p))[1] for f in model.feet for b, p in f.contact_points]
        lowest.append(min(ys))
    assert np.abs(lowest).max() < 0.03


def test_run_demo_writes_outputs(model, demo):
    out, summary = demo
    for name in ("motion.mot", "model.xml", "inverse_dynamics.png", "report.md"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert summary["n_dofs"] == 44 and summary["mass_kg"] == pytest.approx(70.0)
    assert summary["n_frames"] == 200
    fy = summary["root_vertical_force_bw"]
    assert 0.9 < fy["mean"] < 1.1 and 0.4 < fy["min"] < 1.0 < fy["max"] < 1.6
    assert summary["peak_torque_n_m"]["hip_flexion_r"] > 5.0
    assert summary["compile_s"] >= 0 and summary["run_s"] > 0
    table = read_kinematics(out / "motion.mot", [c for c, k in zip(model.coordinate_names, model.coordinate_kinds) if k == "rotational"])
    assert table.columns == model.coordinate_names
    _, q = synthesize_walk(model)
    np.testing.assert_allclose(table.data, q, rtol=1e-12, atol=1e-12)
    assert mujoco.MjModel.from_xml_string((out / "model.xml").read_text()).nv == 44
    assert "| knee_angle_r |" in (out / "report.md").read_text()
    # the demo's own model compiles the same skeleton
    assert build_model(skeleton44_spec()).mjcf == model.mjcf
