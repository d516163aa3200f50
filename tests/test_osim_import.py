"""ddid_jax.model.osim: every real .osim imports, and its kinematics and inverse dynamics agree
with OpenSim 4's own at seeded random states; bad files fail with one clear ModelError."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

from conftest import load_case, osim_params, osim_path, probe_states
from ddid_jax.errors import ModelError
from ddid_jax.model.build import quat_to_mat
from ddid_jax.model.osim import load_osim

MODELS = osim_params()
# Body poses: same kinematics, float64 arithmetic in both engines.
FK_TOL = 1e-9  # m, and for rotation-matrix entries
# Inverse dynamics vs OpenSim, relative to the largest |generalized force|. Models whose patella
# is coupled to the knee agree to ~3e-5, the others to ~1e-14 (see the report in the commit).
ID_RTOL = 1e-3
MASS_RTOL = 1e-9


def _opensim():
    opensim = pytest.importorskip("opensim", reason="opensim python package not installed")
    opensim.Logger.removeFileSink()
    opensim.Logger.setLevelString("error")
    return opensim


def _file_bodies(path) -> dict[str, tuple[float, np.ndarray]]:
    """Body name -> (mass, inertia 3x3 about the com) straight from the XML."""
    out = {}
    for b in ET.parse(path).getroot().iterfind("Model/BodySet/objects/Body"):
        mass = float((b.findtext("mass") or "0").strip())
        ixx, iyy, izz, ixy, ixz, iyz = (float(v) for v in (b.findtext("inertia") or "0 0 0 0 0 0").split())
        out[b.get("name")] = (mass, np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]))
    return out


def opensim_model(path, opensim):
    """The OpenSim model with its forces removed and all coordinates unlocked."""
    m = opensim.Model(str(path))
    m.getForceSet().clearAndDestroy()
    cs = m.getCoordinateSet()
    for i in range(cs.getSize()):
        cs.get(i).setDefaultLocked(False)
    state = m.initSystem()
    return m, state


def set_state(osm, state, names, values, speeds=None) -> None:
    cs = osm.getCoordinateSet()
    for n, v in zip(names, values):
        cs.get(n).setValue(state, float(v), False)
    if speeds is not None:
        for n, v in zip(names, speeds):
            cs.get(n).setSpeedValue(state, float(v))


def _vec3(v) -> np.ndarray:
    return np.array([v.get(i) for i in range(3)])


def _mat33(r) -> np.ndarray:
    return np.array([[r.get(i, j) for j in range(3)] for i in range(3)])


# ------------------------------------------------------------------------------------------------
# Import
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("key", MODELS)
def test_import_counts_masses_notes(key):
    path = osim_path(key)
    model = load_case(key)
    bodies = _file_bodies(path)
    # masses: total and per body
    total = sum(m for m, _ in bodies.values())
    assert abs(model.mass - total) <= MASS_RTOL * total, (model.mass, total)
    for name, (mass, _) in bodies.items():
        assert abs(model.mj_model.body_mass[model.body_id(name)] - mass) <= MASS_RTOL * total, name
    # bodies whose principal moments break A + B >= C are fixed, and each fix is noted
    bad = {n for n, (_, inertia) in bodies.items() if (lambda e: e[2] > e[0] + e[1])(np.linalg.eigvalsh(inertia))}
    noted = {n for n in bodies if any(f"body {n!r}" in note for note in model.notes)}
    assert noted == bad
    # coordinates: independent + dependent = OpenSim's CoordinateSet
    opensim = _opensim()
    osm = opensim.Model(str(path))
    cs = osm.getCoordinateSet()
    names = {cs.get(i).getName() for i in range(cs.getSize())}
    assert len(model.coordinate_names) + len(model.dependent_names) == cs.getSize()
    assert set(model.coordinate_names) | set(model.dependent_names) == names
    assert model.nc == len(model.coordinate_names)


# ------------------------------------------------------------------------------------------------
# Kinematics and inverse dynamics vs OpenSim
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("key", MODELS)
def test_body_poses_match_opensim(key):
    opensim = _opensim()
    model, states = load_case(key), probe_states(key)
    osm, state = opensim_model(osim_path(key), opensim)
    names = model.coordinate_names + model.dependent_names
    data = mujoco.MjData(model.mj_model)
    worst = 0.0
    for s in states:
        set_state(osm, state, names, s.out["all_q"])
        osm.realizePosition(state)
        data.qpos[:] = s.out["qpos"]
        mujoco.mj_kinematics(model.mj_model, data)
        for body in model.spec.bodies:
            t = osm.getBodySet().get(body.name).getTransformInGround(state)
            bid = model.body_id(body.name)
            xmat = data.xmat[bid].reshape(3, 3)
            pos = data.xpos[bid] + xmat @ np.asarray(body.child_pos)
            rot = xmat @ quat_to_mat(body.child_quat)
            worst = max(worst, np.abs(pos - _vec3(t.p())).max(), np.abs(rot - _mat33(t.R())).max())
    assert worst <= FK_TOL, f"{key}: body pose error {worst:.3g}"


def _u_order(osm) -> list[str]:
    """OpenSim's mobility (u) order: coordinates sorted by (body index, mobilizer q index)."""
    cs = osm.getCoordinateSet()
    coords = [cs.get(i) for i in range(cs.getSize())]
    coords.sort(key=lambda c: (c.getBodyIndex(), c.getMobilizerQIndex()))
    return [c.getName() for c in coords]


def opensim_inverse_dynamics(osm, state, names, q, qd, qdd) -> np.ndarray:
    """OpenSim's generalized forces (constraints ignored) on ``names``, given all coordinates."""
    opensim = __import__("opensim")
    set_state(osm, state, names, q, qd)
    osm.realizeVelocity(state)
    order = _u_order(osm)
    index = {n: i for i, n in enumerate(names)}
    udot = opensim.Vector(len(order), 0.0)
    for k, n in enumerate(order):
        udot.set(k, float(qdd[index[n]]))
    tau = opensim.InverseDynamicsSolver(osm).solve(state, udot)
    out = np.zeros(len(names))
    for k, n in enumerate(order):
        out[index[n]] = tau.get(k)
    return out


def inverse_dynamics_error(key: str, osm, state) -> float:
    model, states = load_case(key), probe_states(key)
    names = model.coordinate_names + model.dependent_names
    worst = 0.0
    for s in states:
        o = s.out
        tau_all = opensim_inverse_dynamics(osm, state, names, o["all_q"], o["all_qd"], o["all_qdd"])
        # the dependent coordinates' forces act on their independent one through d(dep)/d(indep)
        expected = o["all_jac"].T @ tau_all
        worst = max(worst, np.abs(o["generalized"] - expected).max() / np.abs(expected).max())
    return worst


@pytest.mark.parametrize("key", MODELS)
def test_inverse_dynamics_matches_opensim(key):
    opensim = _opensim()
    osm, state = opensim_model(osim_path(key), opensim)
    err = inverse_dynamics_error(key, osm, state)
    print(f"{key}: inverse dynamics vs OpenSim, relative error {err:.3g}")
    assert err <= ID_RTOL, f"{key}: inverse dynamics relative error {err:.3g} > {ID_RTOL:g}"


# ------------------------------------------------------------------------------------------------
# Bad input
# ------------------------------------------------------------------------------------------------
_TINY = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="{version}">
  <Model name="tiny">
    <Ground name="ground" />
    <gravity>0 -9.80665 0</gravity>
    <BodySet><objects>
      <Body name="pelvis"><mass>10</mass><mass_center>0 0 0</mass_center><inertia>1 1 1 0 0 0</inertia></Body>
    </objects></BodySet>
    <JointSet><objects>
      <{joint} name="odd_joint">
        <socket_parent_frame>ground_offset</socket_parent_frame>
        <socket_child_frame>pelvis_offset</socket_child_frame>
        <coordinates>
          <Coordinate name="a"><default_value>0</default_value></Coordinate>
          <Coordinate name="b"><default_value>0</default_value></Coordinate>
          <Coordinate name="c"><default_value>0</default_value></Coordinate>
        </coordinates>
        <frames>
          <PhysicalOffsetFrame name="ground_offset"><socket_parent>/ground</socket_parent></PhysicalOffsetFrame>
          <PhysicalOffsetFrame name="pelvis_offset"><socket_parent>/bodyset/pelvis</socket_parent></PhysicalOffsetFrame>
        </frames>
      </{joint}>
    </objects></JointSet>
  </Model>
</OpenSimDocument>
"""


def test_unsupported_joint_names_file_and_joint(tmp_path):
    path = tmp_path / "ellipsoid.osim"
    path.write_text(_TINY.format(version=40000, joint="EllipsoidJoint"))
    with pytest.raises(ModelError) as err:
        load_osim(path)
    msg = str(err.value)
    assert str(path) in msg and "odd_joint" in msg and "EllipsoidJoint" in msg, msg


@pytest.mark.shared
def test_unsupported_joint_in_a_real_model(tmp_path):
    src = osim_path("gait2354")
    text = src.read_text()
    tree = ET.fromstring(text)
    first = tree.find("Model/JointSet/objects")[1]  # the right hip
    name, tag = first.get("name"), first.tag
    edited = text.replace(f'<{tag} name="{name}">', f'<EllipsoidJoint name="{name}">', 1)
    head, tail = edited.split(f'<EllipsoidJoint name="{name}">', 1)
    tail = tail.replace(f"</{tag}>", "</EllipsoidJoint>", 1)
    path = tmp_path / "edited.osim"
    path.write_text(head + f'<EllipsoidJoint name="{name}">' + tail)
    with pytest.raises(ModelError) as err:
        load_osim(path)
    msg = str(err.value)
    assert str(path) in msg and repr(name) in msg and "EllipsoidJoint" in msg, msg


def test_missing_file(tmp_path):
    path = tmp_path / "nothing_here.osim"
    with pytest.raises(ModelError) as err:
        load_osim(path)
    assert str(path) in str(err.value) and "not found" in str(err.value)


def test_old_format_version(tmp_path):
    path = tmp_path / "old.osim"
    path.write_text(_TINY.format(version=30000, joint="GimbalJoint"))
    with pytest.raises(ModelError) as err:
        load_osim(path)
    msg = str(err.value)
    assert str(path) in msg and "30000" in msg and "4.0" in msg, msg


def test_tiny_model_imports(tmp_path):
    """The tiny file itself is valid apart from the joint type (so the tests above are specific)."""
    path = tmp_path / "free.osim"
    path.write_text(_TINY.format(version=40000, joint="GimbalJoint"))
    with pytest.raises(ModelError) as err:  # it has no feet, which a body model needs
        load_osim(path)
    assert "foot" in str(err.value)


def test_sole_outline_has_the_anthropometric_breadths():
    """ddid_jax.model.feet: the importer's four foot points, and the outline built from them (heel
    and ball breadths 0.26 and 0.39 of foot length, the same toe tip); other feet are kept."""
    from ddid_jax.model import feet as F

    model = load_case(MODELS[0].values[0])
    spec = model.spec
    out = F.with_sole_outline(spec)
    for before, after in zip(spec.feet, out.feet):
        pts = {n: np.asarray(p) for n, _, p in before.contact_points}
        assert tuple(pts) == F.POINT_NAMES
        new = {n: np.asarray(p) for n, _, p in after.contact_points}
        assert tuple(new) == F.OUTLINE_NAMES
        length = np.linalg.norm((pts["toe"] - pts["heel"])[[0, 2]])
        np.testing.assert_allclose(new["toe"], pts["toe"])
        np.testing.assert_allclose(abs(new["mtp_lateral"][2] - new["mtp_medial"][2]), F.BALL_BREADTH * length, rtol=1e-12)
        np.testing.assert_allclose(abs(new["heel_lateral"][2] - new["heel_medial"][2]), F.HEEL_BREADTH * length, rtol=1e-12)
        lateral = 1.0 if before.side == "r" else -1.0
        assert lateral * (new["mtp_lateral"][2] - new["mtp_medial"][2]) > 0  # lateral stays lateral
        assert (new["heel_medial"][0] - pts["heel"][0]) == pytest.approx(F.HEEL_FORWARD * length, rel=1e-2)
    assert F.with_sole_outline(out) == out  # an outline is left as it is
    back = F.osim_contact_points(spec.feet[0].body, (0.0, 0.0, 0.0), tuple(0.5 * (
        np.asarray(spec.feet[0].contact_points[1][2]) + np.asarray(spec.feet[0].contact_points[2][2]))), spec.feet[0].side)
    # the importer's own points, from the same pieces
    assert [n for n, _, _ in back[1]] == [n for n, _, _ in spec.feet[0].contact_points]
    np.testing.assert_allclose([p for _, _, p in back[1]], [p for _, _, p in spec.feet[0].contact_points], atol=1e-15)
